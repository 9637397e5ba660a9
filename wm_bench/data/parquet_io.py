"""Atomic, checksummed Parquet files and column checks on read.

Every file wm_bench writes goes through `write_table_atomic`: the table is serialised in memory,
hashed, written under a temporary name, read back and re-hashed, then renamed over the target. An
interrupted write therefore never leaves a half file under the real name, and a disk that corrupts
the bytes is caught at once instead of at training time.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from wm_bench.errors import ChecksumError, DataError, SchemaError, ValidationError

SCHEMA_VERSION = 1
META_VERSION = b"wm_bench.schema_version"
META_TABLE = b"wm_bench.table"


@dataclass(frozen=True)
class FileInfo:
    """What a manifest records about one file."""

    path: str  # relative to the store root
    rows: int
    sha256: str
    bytes: int

    def to_json(self) -> dict:
        return {"path": self.path, "rows": self.rows, "sha256": self.sha256, "bytes": self.bytes}


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _write_tmp(path: Path, data: bytes) -> Path:
    """Write `data` (fsync'd) under a temporary name beside `path`; returns that name."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    return tmp


def write_bytes_atomic(path: Path, data: bytes) -> None:
    """Write `data` to `path` through a temporary file and a rename."""
    os.replace(_write_tmp(path, data), path)


def write_table_atomic(table: pa.Table, path: Path, root: Path, table_name: str,
                       row_group_size: int = 64 * 1024) -> FileInfo:
    """Write a Parquet file atomically, tagging it with the schema version, and verify it.

    Returns the `FileInfo` (path relative to `root`) for the manifest.
    """
    meta = dict(table.schema.metadata or {})
    meta[META_VERSION] = str(SCHEMA_VERSION).encode()
    meta[META_TABLE] = table_name.encode()
    table = table.replace_schema_metadata(meta)
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink, compression="zstd", row_group_size=row_group_size)
    data = sink.getvalue().to_pybytes()
    digest = hashlib.sha256(data).hexdigest()
    tmp = _write_tmp(path, data)
    # Verify on write: what is on disk must hash to what was serialised.
    if sha256_file(tmp) != digest:
        tmp.unlink(missing_ok=True)
        raise ChecksumError("bytes on disk differ from the bytes written", file=path,
                            expected=f"sha256 {digest}")
    os.replace(tmp, path)
    return FileInfo(path=str(path.relative_to(root)), rows=table.num_rows, sha256=digest, bytes=len(data))


def read_table_checked(path: Path, table_name: str, columns: dict[str, pa.DataType],
                       read_dictionary: list[str] | None = None,
                       optional: dict[str, pa.DataType] | None = None) -> pa.Table:
    """Read a wm_bench Parquet file, checking version, presence and type of every column.

    Args:
        columns: required column name -> Arrow type (dictionary-encoded strings are accepted for
            `pa.string()` columns).
        optional: columns read (and type-checked) only where the file has them.
    Raises:
        DataError: the file cannot be read as Parquet (truncated, not Parquet).
        SchemaError: wrong schema version, missing column or wrong type.
    """
    try:
        if optional:
            present = set(pq.read_schema(path).names)
            columns = {**columns, **{k: v for k, v in optional.items() if k in present}}
        table = pq.read_table(path, columns=list(columns), read_dictionary=read_dictionary)
    except FileNotFoundError:
        raise DataError("file is missing", file=path, expected="a shard listed in the manifest") from None
    except (pa.ArrowInvalid, pa.ArrowException, OSError) as exc:
        # A missing column shows up here too; report it as a schema problem with its name.
        try:
            schema = pq.read_schema(path)
        except Exception:
            raise DataError(f"not a readable Parquet file ({exc})", file=path,
                            expected="a complete Parquet file") from None
        for name, typ in columns.items():
            if name not in schema.names:
                raise SchemaError("column is missing", file=path, field=name, expected=str(typ)) from None
        raise DataError(f"cannot read ({exc})", file=path, expected="a complete Parquet file") from None
    meta = table.schema.metadata or {}
    version = meta.get(META_VERSION)
    if version is None or int(version) != SCHEMA_VERSION:
        raise SchemaError(f"schema version {version!r}", file=path, field=META_VERSION.decode(),
                          expected=f"{SCHEMA_VERSION}")
    for name, typ in columns.items():
        got = table.schema.field(name).type
        if pa.types.is_dictionary(got) and typ == pa.string():
            got = got.value_type
        if got != typ:
            raise SchemaError(f"type {got}", file=path, field=name, expected=str(typ))
    return table


def column_numpy(table: pa.Table, name: str) -> np.ndarray:
    """A column as numpy; nulls of float columns become NaN."""
    col = table.column(name)
    return col.to_numpy() if col.num_chunks == 1 and col.null_count == 0 else col.to_numpy(zero_copy_only=False)


def require_finite(values: np.ndarray, path: Path, name: str, where: np.ndarray | None = None) -> None:
    """Raise `ValidationError` naming the first row where a required float field is NaN/inf."""
    bad = ~np.isfinite(values)
    if where is not None:
        bad &= where
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise ValidationError(f"value {values[row]!r} in a required field", file=path, field=name, row=row,
                              expected="a finite number")


def require_range(values: np.ndarray, lo: np.ndarray | int, hi: np.ndarray | int, path: Path, name: str) -> None:
    """Raise `ValidationError` naming the first row where ``lo <= value < hi`` fails."""
    bad = (values < lo) | (values >= hi)
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        lo_r = lo if np.isscalar(lo) else lo[row]
        hi_r = hi if np.isscalar(hi) else hi[row]
        raise ValidationError(f"value {values[row]} out of range", file=path, field=name, row=row,
                              expected=f"{lo_r} <= {name} < {hi_r}")
