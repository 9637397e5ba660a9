"""Simulators by name: the only way a stored generation config chooses the code that resumes it.

A store's generation.json records which simulator and parameter loader made it. Those fields are
data, read back by every closed-loop run on the store, so they hold names from this table, never
import paths: a file must not be able to name code to run. A user's own simulator is added by
their code (`register_simulator`), not by a file.
"""

from __future__ import annotations

from typing import Any, Callable

from wm_bench.errors import ValidationError
from wm_bench.sim.params import load_sim_params
from wm_bench.sim.simulator import Simulator

DEFAULT = "gamma"
SIMULATORS: dict[str, type] = {DEFAULT: Simulator}
PARAMS_LOADERS: dict[str, Callable[..., Any]] = {DEFAULT: load_sim_params}
# The ``module:attr`` strings stores written before names held; they read as the names they meant.
LEGACY: dict[str, str] = {
    "wm_bench.closedloop.sim:Simulator": DEFAULT,
    "wm_bench.closedloop.params:load_sim_params": DEFAULT,
}


def register_simulator(name: str, simulator: type, params_loader: Callable[..., Any]) -> None:
    """Add (or replace) a simulator and its `SimParams` loader under `name`."""
    SIMULATORS[name] = simulator
    PARAMS_LOADERS[name] = params_loader


def canonical(value: Any, field: str, file: str | None = None) -> str:
    """The registered name a stored ``simulator`` / ``params_loader`` field means.

    Raises:
        ValidationError: not a registered name (nor a legacy path of one); nothing is imported.
    """
    table = SIMULATORS if field == "simulator" else PARAMS_LOADERS
    name = LEGACY.get(value, value) if isinstance(value, str) else value
    if not isinstance(name, str) or name not in table:
        raise ValidationError(f"unknown {field} {value!r}", file=file, field=field,
                              expected=f"one of the registered names {sorted(table)} (a stored config names no code)")
    return name


def simulator_named(value: Any, file: str | None = None) -> type:
    """The Simulator class of a stored ``simulator`` field."""
    return SIMULATORS[canonical(value, "simulator", file)]


def params_loader_named(value: Any, file: str | None = None) -> Callable[..., Any]:
    """The SimParams loader of a stored ``params_loader`` field."""
    return PARAMS_LOADERS[canonical(value, "params_loader", file)]
