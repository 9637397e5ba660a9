"""The study in one command: ``python study.py study=demo|paper [dry_run=true]`` (see wm_bench/cli/study.py).

The command lives in `wm_bench.cli.study`; this file keeps ``python study.py`` working from the
repository root.
"""

from wm_bench.cli.study import main

if __name__ == "__main__":
    raise SystemExit(main())
