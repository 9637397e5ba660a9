# @package _global_
# Fixed planning ability: the same time per planning step, 0.3 s x 30 / tick_rate (the release's time per
# move: 0.3 s at 30 Hz, 3 s at 3 Hz, 9 s at 1 Hz), so a slow predictor buys fewer calls. tick_rate=30|3|1.
budget:
  kind: time
  tick_rate: ${tick_rate}
  base_seconds: 0.3
  clock: ${clock}
