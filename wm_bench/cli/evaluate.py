"""Evaluate a predictor: ``python evaluate.py model=<name> [ckpt=auto|PATH] [split=test]`` (see conf/evaluate.yaml).

Prints the metrics table and writes metrics.json and metrics.md into the run folder.
"""

from __future__ import annotations

import json
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from wm_bench.models.registry import register_resolvers

register_resolvers()  # the run folder is outputs/evaluate/<model name>/<timestamp>


@hydra.main(version_base="1.3", config_path="pkg://wm_bench.conf", config_name="evaluate")
def main(cfg: DictConfig) -> None:
    from hydra.core.hydra_config import HydraConfig

    from wm_bench.cli.entry import ensure_store

    root, built = ensure_store(cfg.store, cfg.data_root)
    for line in built:
        print(f"built {line}")
    import torch

    from wm_bench.data.store import ScenarioStore
    from wm_bench.evaluation import evaluate_predictor, json_safe, markdown_table, predictor_for
    from wm_bench.heap import retain_freed_memory
    from wm_bench.models.registry import model_name

    if cfg.threads:
        torch.set_num_threads(int(cfg.threads))
    retain_freed_memory()
    store = ScenarioStore(root)
    model_cfg = OmegaConf.to_container(cfg.model, resolve=True)
    predictor, source = predictor_for(model_cfg, cfg.ckpt, store, cfg.split, cfg.runs_root, cfg.obs_len, cfg.fut_len)
    res = evaluate_predictor(predictor, store, cfg.split, seed=cfg.seed, fut_len=cfg.fut_len,
                             observed_only=cfg.observed_only, ks=tuple(cfg.ks), miss_threshold=cfg.miss_threshold,
                             max_scenarios=cfg.max_scenarios, warmup=cfg.warmup, progress=cfg.progress)
    name = model_name(model_cfg)
    res = {"model": name, "predictor": getattr(predictor, "name", name), "source": source,
           "store": str(root.resolve()), "threads": torch.get_num_threads(), **res}
    out = Path(HydraConfig.get().runtime.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    table = markdown_table(res, name)
    (out / "metrics.json").write_text(json.dumps(json_safe(res), indent=2))
    (out / "metrics.md").write_text(table + "\n")
    print(f"{name} from {source}, split {cfg.split!r} of {root}")
    print(table)
    print(f"results: {(out / 'metrics.json').resolve()}")


if __name__ == "__main__":
    main()
