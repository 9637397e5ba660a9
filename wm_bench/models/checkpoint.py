"""Finding and loading checkpoints: `load_predictor(path)` and `find_checkpoint` behind ``ckpt=auto``.

`train.py` writes ``<runs_root>/<model>/<timestamp>/checkpoints/{best,last}.ckpt`` (runs_root =
``outputs/train`` under the working directory). ``ckpt=auto`` is the newest ``best.ckpt`` (else
``last.ckpt``) of that model; none is an error that names the command that makes one.

Every load is ``weights_only``: torch's restricted unpickler, which rebuilds tensors, numbers,
strings, lists, tuples and dicts and nothing else, so that a checkpoint file cannot run code when
it is read. A train.py checkpoint holds nothing else (`PredictorModule.on_save_checkpoint` turns
the hyper-parameters into plain values); a file that needs any other object is refused
(`CheckpointRefused`, naming the file and the object).
"""

from __future__ import annotations

import pickle
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from wm_bench.errors import DataError

DEFAULT_RUNS_ROOT = Path("outputs") / "train"
CHECKPOINT_DIR = "checkpoints"
BEST, LAST = "best.ckpt", "last.ckpt"


class CheckpointNotFound(DataError):
    """No checkpoint where one was expected (the message names the command that writes one)."""


class CheckpointRefused(DataError):
    """A checkpoint whose pickle needs objects other than tensors and plain values: refused unread,
    because unpickling them could run code."""


def _refusal_reason(path: str | Path, message: str) -> str:
    """What the weights-only unpickler refused: the file's globals other than the allowed ones
    (a scan of the pickle, nothing run), else the line of torch's message that names the object."""
    import torch

    try:
        unsafe = torch.serialization.get_unsafe_globals_in_checkpoint(str(path))
    except Exception:  # noqa: BLE001 - not a zip checkpoint, unreadable: fall back on torch's message
        unsafe = []
    if unsafe:
        return f"its pickle needs {', '.join(unsafe)}"
    lines = [ln.strip() for ln in message.splitlines() if ln.strip()]
    for ln in lines:
        if "GLOBAL" in ln or "WeightsUnpickler error" in ln:
            return ln.rstrip(".")
    return lines[-1].rstrip(".") if lines else "torch's weights-only unpickler refused it"


@contextmanager
def refusing_unsafe(path: str | Path) -> Iterator[None]:
    """Turn the weights-only unpickler's refusal of the checkpoint at `path` into `CheckpointRefused`."""
    try:
        yield
    except pickle.UnpicklingError as exc:
        raise CheckpointRefused(
            f"refused to load the checkpoint: {_refusal_reason(path, str(exc))}, objects other than tensors and "
            f"plain values, whose unpickling could run code", file=str(path),
            expected="a checkpoint written by train.py: tensors, numbers, strings, lists, tuples and dicts; "
                     "nothing of this file was executed") from None


def load_checkpoint(path: str | Path, map_location: Any = "cpu") -> dict[str, Any]:
    """The raw checkpoint dict at `path`, read with torch's weights-only unpickler (see the module doc)."""
    import torch

    with refusing_unsafe(path):
        return torch.load(str(path), map_location=map_location, weights_only=True)


def run_checkpoints(runs_root: str | Path, model_name: str, which: str = "best") -> list[Path]:
    """Checkpoints of a model's runs, newest first; which = "best" (falling back to last per run) or "last"."""
    base = Path(runs_root) / model_name
    found = []
    for run in base.glob("*") if base.is_dir() else ():
        folder = run / CHECKPOINT_DIR
        names = (BEST, LAST) if which == "best" else (LAST,)
        path = next((folder / n for n in names if (folder / n).is_file()), None)
        if path is not None:
            found.append(path)
    return sorted(found, key=lambda p: (p.stat().st_mtime_ns, str(p)), reverse=True)


def find_checkpoint(model_name: str, runs_root: str | Path = DEFAULT_RUNS_ROOT, which: str = "best") -> Path:
    """The newest train.py checkpoint of `model_name` under `runs_root` (see the module doc)."""
    found = run_checkpoints(runs_root, model_name, which)
    if not found:
        where = f"{Path(runs_root).resolve()}/{model_name}/"
        raise CheckpointNotFound(f"no trained {model_name!r} checkpoint under {where}",
                                 file=str(Path(runs_root) / model_name), field="ckpt",
                                 expected=f"a train.py run first: python train.py model={model_name}, "
                                          f"or ckpt=<path to a .ckpt>")
    return found[0]


def resolve_checkpoint(ckpt: str | Path | None, model_name: str, runs_root: str | Path = DEFAULT_RUNS_ROOT,
                       which: str = "best") -> Path | None:
    """``auto`` -> `find_checkpoint`; a path -> that file (checked); None / "none" -> None."""
    if ckpt is None or str(ckpt).lower() in ("none", "null", ""):
        return None
    if str(ckpt) == "auto":
        return find_checkpoint(model_name, runs_root, which)
    path = Path(ckpt)
    if not path.is_file():
        raise CheckpointNotFound(f"checkpoint {path} does not exist", file=str(path), field="ckpt",
                                 expected="a .ckpt written by train.py, or ckpt=auto")
    return path


def load_module(path: str | Path, map_location: Any = "cpu") -> Any:
    """The `PredictorModule` of a checkpoint, in eval mode."""
    import warnings

    from wm_bench.models.module import PredictorModule

    with warnings.catch_warnings():  # analytic models have no parameters, and that is fine
        warnings.filterwarnings("ignore", message=".*contains no parameters.*")
        with refusing_unsafe(path):
            module = PredictorModule.load_from_checkpoint(str(path), map_location=map_location, weights_only=True)
    return module.eval()


def load_predictor(path: str | Path, map_location: Any = "cpu") -> Any:
    """The model of a train.py checkpoint, ready to `predict` (eval mode, on `map_location`)."""
    model = load_module(path, map_location).model
    if hasattr(model, "eval"):
        model.eval()
    return model
