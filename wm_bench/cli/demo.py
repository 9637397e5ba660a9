"""`make demo`: build (or reuse) the demo store and print what it holds.

The demo store is what ``python generate.py data=demo`` writes: about 1,000 scenarios simulated by
the reactive GAMMA simulator on the built-in maps (no external files needed). When
../shared/realdata is present, the Argoverse 2 sample scenario and its map are imported too, in a
split of their own ("av2": 10 Hz with 50 + 60 frames, unlike the 0.3 s, 20 + 30 frame windows).
The store is then verified, summarised with its dataset statistics, and one training batch is read
back through the DataModule. Later work grows this into the full closed-loop demo.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from wm_bench.data.store import ScenarioStore, StoreWriter

DEFAULT_ROOT = Path("data") / "demo"
AV2_SHARD = "av2-00000"


def find_realdata(start: Path | None = None) -> Path | None:
    """../shared/realdata beside the repository (or beside the current directory), if present."""
    here = Path(__file__).resolve().parents[2]  # the source checkout (wm_bench/cli/demo.py)
    for base in (here, (start or Path.cwd()).resolve()):
        cand = base.parent / "shared" / "realdata"
        if cand.is_dir():
            return cand
    return None


def build_demo_store(root: Path, realdata: Path | None) -> list[str]:
    """Simulate the demo store into `root` (continuing a killed run; a no-op when complete) and add
    the Argoverse 2 sample; returns one line per thing done."""
    from omegaconf import OmegaConf

    from wm_bench.closedloop.collection.generate import GenerateConfig, generate
    from wm_bench.conf import CONF_DIR

    # Read the preset file directly (not Hydra's compose): this runs inside train.py's @hydra.main too.
    data = OmegaConf.to_container(OmegaConf.load(CONF_DIR / "data" / "demo.yaml"), resolve=True)
    summary = generate(GenerateConfig.from_dict(data), root)
    done = [f"{summary.written} shards simulated ({summary.scenarios_written} scenarios), "
            f"{summary.skipped} already there"]
    writer = StoreWriter(root)
    if realdata is None:
        done.append("../shared/realdata not found: Argoverse 2 sample skipped")
    elif not writer.has_shard(AV2_SHARD):
        from wm_bench.data.importers import read_av2_map, read_av2_scenario

        folder = next((realdata / "av2_motion_forecasting").glob("scenario_*"), None)
        if folder is not None:
            sc = read_av2_scenario(next(folder.glob("scenario_*.parquet")), split="av2")
            graph = read_av2_map(next(folder.glob("log_map_archive_*.json")), map_id=sc.map_id)
            writer.write_map(graph)
            writer.write_shard(AV2_SHARD, [sc])
            done.append(f"shard {AV2_SHARD}: Argoverse 2 scenario {sc.source_id} ({sc.num_tracks} tracks) "
                        f"with its map ({graph.num_lanes} lanes), split 'av2'")
    return done


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m wm_bench.cli.demo", description=__doc__)
    parser.add_argument("--data-root", type=Path, default=DEFAULT_ROOT)
    args = parser.parse_args(argv)
    from wm_bench.data.__main__ import store_summary
    from wm_bench.report.stats import main as stats_main

    t0 = time.perf_counter()
    lines = build_demo_store(args.data_root, find_realdata())
    store = ScenarioStore(args.data_root)
    problems = store.verify()
    for line in lines:
        print(f"built {line}")
    print(store_summary(store))
    print(f"verify: {'ok' if not problems else problems}")
    stats_main([str(args.data_root), "--no-progress"])  # dataset statistics, per map and type
    print(batch_summary(args.data_root))
    print(f"demo store written to {args.data_root.resolve()} in {time.perf_counter() - t0:.1f} s")
    return 0 if not problems else 1


def batch_summary(root: Path) -> str:
    """Read one training batch through the DataModule and describe its tensors."""
    from wm_bench.data.datamodule import ScenarioDataModule

    dm = ScenarioDataModule(root, batch_size=16, num_workers=0)
    dm.setup("fit")
    batch = next(iter(dm.train_dataloader()))
    shapes = ", ".join(f"{k} {tuple(v.shape)}" for k, v in batch.__dict__.items() if hasattr(v, "shape"))
    return f"one training batch: {shapes}"


if __name__ == "__main__":
    sys.exit(main())
