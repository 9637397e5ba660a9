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
    # Sized to the trees the release's single-thread GAMMA DESPOT actually built (gamma_1threads,
    # protocol 7.3: depth 6.09, 20.4 trials, 43.2 expanded / 111.3 total nodes per tree), not a larger
    # cap: the release's search depth (12; its trees reached ~6 in the time they had), its trial
    # count, and a node cap at ~3.5x their size. Ours measured 44.6 expanded / 146 nodes / depth 6.2 /
    # 14.9 trials per step (bench/ego_cost.py notes; docs/closedloop.md).
    search_depth: 12
    max_trials: 20
    node_cap: 400
    # Rollouts follow the GAMMA prediction made at the node (one multi-step GAMMA solve per expansion)
    # instead of a GAMMA call per rollout step: the release's rollouts re-predicted every step
    # (docs/fidelity.md), at 3-5x the cost.
    rollout_exo: hold_prediction
  model:
    name: gamma
    # One GAMMA step per search step, as the release's DESPOT world model (InitGamma: setTimeStep(1 /
    # CONTROL_FREQ), one doStep per step); model=gamma elsewhere keeps 3 substeps per frame.
    substeps: 1
  budget:
    kind: time           # the release's time per move at 30 Hz: 0.3 s per planning step ...
    tick_rate: 30
  profile: paper         # ... charged at the paper's per-call latencies (gamma: 1 ms)
