# The release's GAMMA/RVO ego planner (spec/protocol.md 3; wm_bench/closedloop/planning/rvo.py).
name: rvo
solve_radius: 30.0     # m: agents in the ego's one GAMMA solve
max_speed: 6.0         # m/s: the ego's preferred speed and command cap (gamma_max_speed)
vel_index: 2           # preferred velocity = mean velocity to this predicted point (3rd: 0.9 s ahead)
path_index: 0          # path direction = unit vector to this predicted point (the release's path1_vel3)
observe_radius: 100.0  # m: the observed set (predicted agents) is the observe_max nearest within this
observe_max: 20
apply_after_latency: false  # true: the command takes effect only after the planning time the budget's clock
                            # charged (needs an experiment with a budget); false: synchronous (the paper)
