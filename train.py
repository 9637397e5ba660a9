"""Train a predictor: ``python train.py model=<name>`` (see conf/train.yaml).

The command lives in `wm_bench.cli.train` (installed as ``wm-train``, or ``python -m wm_bench.cli.train``);
this file keeps ``python train.py`` working from the repository root.
"""

from wm_bench.cli.train import main

if __name__ == "__main__":
    main()
