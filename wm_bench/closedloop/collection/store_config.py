"""What a generated store's generation.json says, read as data that names no code.

A closed-loop run on a store resumes its scenarios with the store's simulator and parameters, and
``planner=logging`` rebuilds its planner-driven logging policy. All of that comes from
generation.json, a file anyone can edit or hand over: it is read here, once, and checked before
anything is built. The simulator and its parameter loader are names of `wm_bench.sim.registry`;
the simulator overrides are a mapping; the logging policy's predictor is a registered model name,
never a ``_target_``. A store that breaks a rule is refused with the file and field named, before
any of its values reach code.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path
from typing import Any, Mapping

from wm_bench.errors import ValidationError
from wm_bench.models.registry import MODELS
from wm_bench.sim.params import load_sim_params
from wm_bench.sim.registry import canonical, params_loader_named, simulator_named
from wm_bench.sim.simulator import Simulator

CONFIG_FILE = "generation.json"


def _targets(obj: Any, path: str) -> list[str]:
    """Dotted paths of every ``_target_`` key in a nested mapping / list."""
    found = []
    if isinstance(obj, Mapping):
        for k, v in obj.items():
            key = f"{path}.{k}" if path else str(k)
            if k == "_target_":
                found.append(key)
            found += _targets(v, key)
    elif isinstance(obj, (list, tuple)):
        for i, v in enumerate(obj):
            found += _targets(v, f"{path}[{i}]")
    return found


def check_generation(gen: Any, file: str) -> dict[str, Any]:
    """`gen` with its code-naming fields checked and the legacy ones read as names.

    Raises:
        ValidationError: naming the file and field, when a field names code or has the wrong type.
    """
    if not isinstance(gen, Mapping):
        raise ValidationError("not a JSON object", file=file, expected="the generation config of a store")
    gen = dict(gen)
    for field in ("simulator", "params_loader"):
        if field in gen:
            gen[field] = canonical(gen[field], field, file)
    sim = gen.get("sim")
    if sim is not None and not isinstance(sim, Mapping):
        raise ValidationError(f"simulator overrides are {type(sim).__name__} {sim!r}", file=file, field="sim",
                              expected="a mapping of conf/sim keys (or null)")
    driver = (gen.get("collect") or {}).get("ego_planner")
    if driver is not None:
        if not isinstance(driver, Mapping):
            raise ValidationError(f"{driver!r}", file=file, field="collect.ego_planner",
                                  expected="a mapping {planner, model, budget, profile} (or null)")
        bad = _targets(driver, "collect.ego_planner")
        if bad:
            raise ValidationError("a stored logging policy names code to build", file=file, field=bad[0],
                                  expected="a registered model name (model.name), never a _target_")
        name = (driver.get("model") or {}).get("name")
        if name not in MODELS:
            raise ValidationError(f"unknown model {name!r}", file=file, field="collect.ego_planner.model.name",
                                  expected=f"a registered model {sorted(MODELS)}")
    return gen


def read_generation(root: str | Path) -> dict[str, Any] | None:
    """The checked generation config of the store at `root` (None: the store was not generated)."""
    path = Path(root) / CONFIG_FILE
    if not path.exists():
        return None
    try:
        gen = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValidationError(f"not JSON ({exc})", file=str(path), expected="the generation config of a store") from exc
    return check_generation(gen, str(path))


def sim_params_of(store: Any) -> tuple[Any, Any, bool]:
    """(SimParams, Simulator class, whether conf/sim still gives the parameters the store was generated with)."""
    gen = read_generation(store.root)
    if gen is None:
        return load_sim_params(), Simulator, False
    file = str(Path(store.root) / CONFIG_FILE)
    params = params_loader_named(gen.get("params_loader", "gamma"), file)(gen.get("sim") or None)
    simulator = simulator_named(gen.get("simulator", "gamma"), file)
    return params, simulator, params_digest(params) == gen.get("sim_params_sha256")


def store_driver(store: Any) -> dict[str, Any] | None:
    """The planner-driven logging policy a store was collected with (None: the ego was a GAMMA agent)."""
    gen = read_generation(store.root)
    return None if gen is None else (gen.get("collect") or {}).get("ego_planner")


# Keys removed from conf/sim because nothing read them, hashed as the value they always had so that
# stores generated before keep their digest (and keep resuming): (path in the parameters, value).
RETIRED_SIM_KEYS: tuple[tuple[tuple[str, ...], Any], ...] = (
    (("gamma", "control", "pedestrian", "clip_to_preferred_speed"), True),
)


def params_digest(params: Any) -> str:
    """sha256 of the resolved simulator parameters (conf/sim after the run's overrides)."""
    def plain(o: Any) -> Any:
        return o.tolist() if hasattr(o, "tolist") else str(o)

    d = dataclasses.asdict(params)
    for path, value in RETIRED_SIM_KEYS:
        node = d
        for key in path[:-1]:
            node = node.setdefault(key, {})
        node.setdefault(path[-1], value)
    text = json.dumps(d, sort_keys=True, default=plain)
    return hashlib.sha256(text.encode()).hexdigest()
