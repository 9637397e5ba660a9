"""The study: ``python study.py [study=demo|paper] [dry_run=true] [probe=true] [OVERRIDE...]`` (see
conf/study.yaml). Not a @hydra.main: the study composes every cell's closedloop.py config itself and
runs them in this process, which Hydra's compose API allows only outside a running Hydra app."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Sequence

from omegaconf import OmegaConf


def main(argv: Sequence[str] | None = None) -> int:
    from wm_bench.exec import make_executor
    from wm_bench.study.cells import StudyConfig
    from wm_bench.study.headline import headline
    from wm_bench.study.run import compose, format_plan, load_costs, plan, run_study

    args = list(sys.argv[1:] if argv is None else argv)
    if any(a in ("-h", "--help") for a in args):
        print(__doc__)
        return 0
    cfg = compose("study", args)
    study = StudyConfig.from_dict(OmegaConf.to_container(cfg.study, resolve=True))
    ex = OmegaConf.to_container(cfg.exec, resolve=True)
    workers = int(ex.get("workers", 0))
    exec_overrides = [f"exec={ex['kind']}", f"exec.workers={workers}"]
    costs = Path(cfg.costs)
    if cfg.dry_run:
        print(format_plan(study, plan(study, load_costs(costs), workers, list(cfg.cluster_workers)), workers))
        return 0
    options = {k: v for k, v in ex.items() if k not in ("kind", "workers")}
    with make_executor(ex["kind"], workers, **options) as executor:
        report = run_study(study, str(cfg.data_root), exec_overrides, workers, costs, probe=bool(cfg.probe),
                           max_cells=cfg.max_cells, executor=executor if workers > 0 else None)
    if (report / "report.json").is_file():
        print("\n".join(["", f"study {study.name}: report {(report / 'report.html').resolve()}",
                         f"recordings under {(study.out / 'runs').resolve()}/*/recordings", *headline(report)]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
