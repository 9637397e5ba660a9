"""Closed-loop evaluation: ``python closedloop.py planner=rvo model=<name>`` (see conf/closedloop.yaml).

The command lives in `wm_bench.cli.closedloop` (installed as ``wm-closedloop``, or ``python -m wm_bench.cli.closedloop``);
this file keeps ``python closedloop.py`` working from the repository root.
"""

from wm_bench.cli.closedloop import main

if __name__ == "__main__":
    main()
