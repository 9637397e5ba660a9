"""Evaluate a predictor: ``python evaluate.py model=<name> [ckpt=auto|PATH] [split=test]`` (see conf/evaluate.yaml).

The command lives in `wm_bench.cli.evaluate` (installed as ``wm-evaluate``, or ``python -m wm_bench.cli.evaluate``);
this file keeps ``python evaluate.py`` working from the repository root.
"""

from wm_bench.cli.evaluate import main

if __name__ == "__main__":
    main()
