"""Train a predictor: ``python train.py model=<name>`` (see conf/train.yaml).

Builds the demo store first when the default store is missing, trains (fits, or for analytic
models just checkpoints) the model, and prints where the checkpoint went; ``ckpt=auto`` in later
commands finds it.
"""

from __future__ import annotations

from pathlib import Path

import hydra
from omegaconf import DictConfig

from wm_bench.models.registry import register_resolvers

register_resolvers()  # the run folder is outputs/train/<model name>/<timestamp>


@hydra.main(version_base="1.3", config_path="pkg://wm_bench.conf", config_name="train")
def main(cfg: DictConfig) -> None:
    from hydra.core.hydra_config import HydraConfig

    from wm_bench.cli.entry import ensure_store

    _, built = ensure_store(cfg.store, cfg.data_root)
    for line in built:
        print(f"built {line}")
    from wm_bench.models.training import train

    result = train(cfg, Path(HydraConfig.get().runtime.output_dir))
    if not result.global_zero:
        return  # a DDP worker: rank 0 reports the run
    shown = {k: round(v, 4) for k, v in sorted(result.metrics.items()) if k.startswith("val/")}
    print(f"{result.model_name} ({result.kind}): {result.epochs} epochs in {result.seconds:.1f} s; {shown}")
    print(f"checkpoint: {result.best.resolve()}")
    print(f"run folder: {result.run_dir.resolve()}")


if __name__ == "__main__":
    main()
