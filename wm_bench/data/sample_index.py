"""A dataset's flat sample index, built once per store and kept beside its manifest.

Building an index reads every scenario of a split (53 s and 2.5 GB on the 62k-scenario store);
the result is a few int32 arrays. It is saved as ``index/<kind>-<key>.npz`` in the store folder,
where `key` hashes what the index depends on: the dataset kind and its sample-selection settings,
and the checksum of every shard's scenarios and tracks files. A store that gains or rewrites a
shard therefore gets a new key, and an old index is never used for it. The manifest does not list
index files (`verify` ignores them) and a store folder that cannot be written to is only read:
the index is then rebuilt in memory each time. Saving an index removes the indexes of the same
kind built over another set of shards (the store has changed since), so the folder stays small.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
from pathlib import Path
from typing import Any

import numpy as np

from wm_bench.data.parquet_io import write_bytes_atomic

INDEX_DIR = "index"
log = logging.getLogger(__name__)


def _digest(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:12]


def index_key(manifest: dict, kind: str, params: dict[str, Any]) -> str:
    """``<shards>-<params>``: 12 hex digits for the store's current shards, 12 for `params`."""
    shards = {name: [entry["files"][t]["sha256"] for t in ("scenarios", "tracks")]
              for name, entry in sorted(manifest["shards"].items())}
    return f"{_digest(shards)}-{_digest({'kind': kind, 'params': params})}"


def index_path(root: Path, kind: str, key: str) -> Path:
    return Path(root) / INDEX_DIR / f"{kind}-{key}.npz"


def load_index(path: Path) -> dict[str, np.ndarray] | None:
    """The saved arrays, or None when there is no (readable) index at `path`."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as exc:  # a damaged file is rebuilt, not trusted
        log.warning("ignoring unreadable sample index %s (%s); rebuilding it", path, exc)
        return None


def save_index(path: Path, arrays: dict[str, np.ndarray]) -> bool:
    """Write the arrays atomically; False (and a warning) when the store cannot be written to."""
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_bytes_atomic(path, buf.getvalue())
    except OSError as exc:
        log.warning("could not save the sample index at %s (%s); it will be rebuilt next time", path, exc)
        return False
    kind, shards = path.name.split("-")[:2]
    for old in path.parent.glob(f"{kind}-*.npz"):
        if old.name.split("-")[1] != shards:
            old.unlink(missing_ok=True)
    return True
