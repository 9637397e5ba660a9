"""Generate a scenario store by simulation: ``python generate.py data=demo`` (see conf/generate.yaml).

Episodes run in shards on the executor (``exec=local`` processes or ``exec=ray``); a killed run
continues where it stopped when the same command is run again, and the same command with a larger
``data.num_episodes`` grows the store (to the bytes a run at that size would have written).
"""

from __future__ import annotations

from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf


@hydra.main(version_base="1.3", config_path="pkg://wm_bench.conf", config_name="generate")
def main(cfg: DictConfig) -> None:
    from wm_bench.closedloop.collection.generate import GenerateConfig, generate
    from wm_bench.exec import make_executor

    gen = GenerateConfig.from_dict(OmegaConf.to_container(cfg.data, resolve=True))
    root = Path(cfg.store).resolve()
    options = {k: v for k, v in OmegaConf.to_container(cfg.exec, resolve=True).items() if k not in ("kind", "workers")}
    with make_executor(cfg.exec.kind, int(cfg.exec.workers), **options) as executor:
        summary = generate(gen, root, executor, max_shards=cfg.max_shards, progress=bool(cfg.progress))
    state = "complete" if summary.remaining == 0 else f"{summary.remaining} shards left: run again to continue"
    print(f"{summary.written} shards written ({summary.scenarios_written} scenarios), {summary.skipped} already "
          f"there, {summary.num_shards} in all: {state} ({summary.seconds:.1f} s)")
    print(f"store: {root}")


if __name__ == "__main__":
    main()
