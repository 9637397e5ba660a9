# @package data
# The release's data-collection planner: DESPOT whose transition model is GAMMA itself (model=gamma), in the
# ego's seat during generation (wm_bench/closedloop/planning/driver.py), so the static dataset's ego drives differently
# from the closed loop's RVO ego. Budget on the virtual clock (reproducible data, exact logging replay).
# Cost: a GAMMA call per tree step; see docs/closedloop.md for generation times before using it at scale.
ego_policy: despot_gamma
ego_planner:
  planner:
    name: despot
    num_scenarios: 5
    # The trees the release's single-thread GAMMA DESPOT actually built (gamma_1threads, protocol 7.3:
    # depth 6.09, 20.4 trials, 43 expanded / 111 total nodes per tree), not a larger cap.
    search_depth: 6
    max_trials: 20
    node_cap: 400
  model:
    name: gamma
    # One GAMMA step per search step, as the release's DESPOT world model (InitGamma: setTimeStep(1 /
    # CONTROL_FREQ), one doStep per step); model=gamma elsewhere keeps 3 substeps per frame.
    substeps: 1
  budget:
    kind: time           # the release's time per move at 30 Hz: 0.3 s per planning step ...
    tick_rate: 30
  profile: paper         # ... charged at the paper's per-call latencies (gamma: 1 ms)
