"""The study: ``python study.py study=demo|paper [dry_run=true] [probe=true]`` (see conf/study.yaml)."""

from __future__ import annotations

from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf


@hydra.main(version_base="1.3", config_path="pkg://wm_bench.conf", config_name="study")
def main(cfg: DictConfig) -> None:
    from wm_bench.study.cells import StudyConfig
    from wm_bench.study.headline import headline
    from wm_bench.study.run import format_plan, load_costs, plan, run_study

    study = StudyConfig.from_dict(OmegaConf.to_container(cfg.study, resolve=True))
    ex = OmegaConf.to_container(cfg.exec, resolve=True)
    workers = int(ex.get("workers", 0))
    exec_overrides = [f"exec={ex['kind']}", f"exec.workers={workers}"]
    costs = Path(cfg.costs)
    if cfg.dry_run:
        print(format_plan(study, plan(study, load_costs(costs), workers, list(cfg.cluster_workers)), workers))
        return
    report = run_study(study, str(cfg.data_root), exec_overrides, workers, costs, probe=bool(cfg.probe),
                       max_cells=cfg.max_cells)
    if (report / "report.json").is_file():
        print("\n".join(["", f"study {study.name}: report {(report / 'report.html').resolve()}",
                         f"recordings under {(study.out / 'runs').resolve()}/*/recordings", *headline(report)]))


if __name__ == "__main__":
    main()
