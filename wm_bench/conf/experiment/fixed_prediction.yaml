# @package _global_
# Fixed prediction ability: the same number of predictor calls per planning step for every predictor,
# whatever each call costs (the paper's first setting). The summary prints the number.
budget:
  kind: calls
  calls: 1000
  clock: ${clock}
