"""What the entry points (train.py, evaluate.py) share: finding or building the scenario store.

``python train.py`` on a fresh clone has no store yet; when the configured store is the demo store
(``<data_root>/demo``) it is built first, and reused afterwards. Any other missing store is an
error that names the command that writes one.
"""

from __future__ import annotations

from pathlib import Path

from wm_bench.data.store import read_manifest
from wm_bench.errors import DataError

DEMO_NAME = "demo"


def build_demo(root: Path) -> list[str]:
    """The demo store of ``python generate.py data=demo`` (the reactive simulator) plus the
    Argoverse 2 sample when ../shared/realdata is present (`wm_bench.cli.demo`)."""
    from wm_bench.cli.demo import build_demo_store, find_realdata

    return build_demo_store(root, find_realdata())


def has_shards(root: Path) -> bool:
    """A readable store with at least one shard."""
    try:
        return bool(read_manifest(root).get("shards"))
    except DataError:
        return False


def ensure_store(store: str | Path, data_root: str | Path = "data", build: bool = True) -> tuple[Path, list[str]]:
    """The store folder, building the demo store first when `store` is ``<data_root>/demo`` and it
    is missing or unfinished. Returns (path, lines describing what was built; empty when reused)."""
    root = Path(store)
    is_demo = build and root.resolve() == (Path(data_root) / DEMO_NAME).resolve()
    # A generated store records its run in generation.json: generate() again finishes a killed run
    # (and is a no-op on a complete one); other stores are complete once they have shards.
    if has_shards(root) and not (is_demo and (root / "generation.json").exists()):
        return root, []
    if not is_demo:
        raise DataError(f"no scenario store at {root.resolve()}", file=str(root), field="store",
                        expected=f"a store written by `python generate.py data=<name>` (or the demo store "
                                 f"{Path(data_root) / DEMO_NAME}, built on first use)")
    return root, build_demo(root)
