"""Reports from runs on disk: ``wm-report study INPUT...`` (the study report, as ``python report.py``),
``wm-report closedloop RUN...`` (the comparison of closed-loop runs) or ``wm-report stats STORE``
(dataset statistics and plots); ``python -m wm_bench.cli.report``.
"""

from __future__ import annotations

import sys
from typing import Sequence

REPORTS = ("study", "closedloop", "stats")


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] not in REPORTS:
        print(f"usage: wm-report {{{'|'.join(REPORTS)}}} ARGS... ('wm-report <report> --help' for its arguments)",
              file=sys.stderr)
        return 2
    if args[0] == "study":
        from wm_bench.report.study import main as run
    elif args[0] == "closedloop":
        from wm_bench.report.closedloop import main as run
    else:
        from wm_bench.report.stats import main as run
    return int(run(args[1:]) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
