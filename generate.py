"""Generate a scenario store by simulation: ``python generate.py data=demo`` (see conf/generate.yaml).

The command lives in `wm_bench.cli.generate` (installed as ``wm-generate``, or ``python -m wm_bench.cli.generate``);
this file keeps ``python generate.py`` working from the repository root.
"""

from wm_bench.cli.generate import main

if __name__ == "__main__":
    main()
