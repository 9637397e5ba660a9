"""The study report: ``python report.py RUN... EVAL... [--out DIR]`` (see wm_bench/report/study.py).

The command lives in `wm_bench.report.study` (also ``wm-report study``); this file keeps
``python report.py`` working from the repository root.
"""

from wm_bench.report.study import main

if __name__ == "__main__":
    raise SystemExit(main())
