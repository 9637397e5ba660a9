"""Closed-loop evaluation: ``python closedloop.py planner=rvo model=<name>`` (see conf/closedloop.yaml).

Resumes the store's validation scenarios in the reactive simulator, drives the ego with the planner
(fed by the predictor), and writes episode logs, Rerun recordings and a summary into the run folder.
"""

from __future__ import annotations

from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from wm_bench.closedloop.runner import register_resolvers

register_resolvers()  # the run folder names the model, the compute setting and the store


@hydra.main(version_base="1.3", config_path="pkg://wm_bench.conf", config_name="closedloop")
def main(cfg: DictConfig) -> None:
    from wm_bench.closedloop.runner import run_config
    from wm_bench.cli.entry import ensure_store
    from wm_bench.exec import make_executor

    root, built = ensure_store(cfg.store, cfg.data_root)
    for line in built:
        print(f"built {line}")
    run = run_config(OmegaConf.to_container(cfg, resolve=True))
    options = {k: v for k, v in OmegaConf.to_container(cfg.exec, resolve=True).items() if k not in ("kind", "workers")}
    out = Path(cfg.out)
    with make_executor(cfg.exec.kind, int(cfg.exec.workers), **options) as executor:
        from wm_bench.closedloop.runner import run_closed_loop

        summary = run_closed_loop(run, root, out, executor if int(cfg.exec.workers) > 0 else None,
                                  progress=bool(cfg.progress))
    print((out / "summary.md").read_text())
    print(f"episodes: {(out / 'episodes').resolve()}")
    if cfg.rerun.enabled:
        print(f"recordings: {(out / 'recordings').resolve()}  (view one with: rerun <file>.rrd)")
    print(f"summary: {(out / 'summary.json').resolve()}  ({summary['finished']} of {summary['episodes']} "
          f"episodes, {len(summary['failed'])} failed)")


if __name__ == "__main__":
    main()
