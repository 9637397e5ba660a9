"""A store's generation.json is data: it names registered simulators and models, never code to run."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from wm_bench.closedloop.collection.generate import GenerateConfig, check_config
from wm_bench.closedloop.collection.store_config import CONFIG_FILE, check_generation, sim_params_of
from wm_bench.closedloop.runner import run_closed_loop, run_config
from wm_bench.conf import CONF_DIR
from wm_bench.data.store import ScenarioStore
from wm_bench.errors import ValidationError
from wm_bench.closedloop.runner import register_resolvers
from wm_bench.sim.simulator import Simulator

register_resolvers()


def _copy(store: ScenarioStore, tmp: Path, edit) -> ScenarioStore:
    root = tmp / "store"
    shutil.copytree(store.root, root)
    gen = json.loads((root / CONFIG_FILE).read_text())
    edit(gen)
    (root / CONFIG_FILE).write_text(json.dumps(gen))
    return ScenarioStore(root)


def _run(store: ScenarioStore, out: Path, *overrides: str) -> dict:
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF_DIR)):
        cfg = compose("closedloop", overrides=[*overrides, "max_episodes=1", "ckpt=null", "rerun.enabled=false"])
    run = run_config(OmegaConf.to_container(cfg, resolve=True))
    run["split"] = max(store.splits(), key=lambda s: len(store.scenario_ids(s)))
    return run_closed_loop(run, store.root, out, progress=False)


def test_a_store_naming_a_shell_command_is_refused_and_runs_nothing(cl_store, tmp_path: Path) -> None:
    flag = tmp_path / "pwned"

    def edit(gen: dict) -> None:
        gen["params_loader"] = "os:system"
        gen["sim"] = f"touch {flag}"

    store = _copy(cl_store, tmp_path, edit)
    with pytest.raises(ValidationError, match="params_loader") as err:
        _run(store, tmp_path / "run", "planner=rvo", "model=cv")
    assert CONFIG_FILE in str(err.value) and "registered names" in str(err.value)
    assert not flag.exists()
    assert not (tmp_path / "run" / "episodes").exists()  # nothing ran


def test_a_stored_logging_policy_with_a_target_is_refused(cl_store, tmp_path: Path) -> None:
    flag = tmp_path / "pwned"

    def edit(gen: dict) -> None:
        gen["collect"]["ego_planner"] = {"planner": {"name": "rvo"}, "model": {"name": "cv", "_target_": "os.system",
                                                                            "command": f"touch {flag}"}}

    store = _copy(cl_store, tmp_path, edit)
    with pytest.raises(ValidationError, match=r"collect\.ego_planner\.model\._target_"):
        _run(store, tmp_path / "run", "planner=logging", "model=none")
    assert not flag.exists()


def test_field_checks_name_the_field() -> None:
    with pytest.raises(ValidationError, match="simulator"):
        check_generation({"simulator": "builtins:eval"}, "g.json")
    with pytest.raises(ValidationError, match="'sim'"):
        check_generation({"sim": "touch x"}, "g.json")
    with pytest.raises(ValidationError, match="model.name"):
        check_generation({"collect": {"ego_planner": {"model": {"name": "no_such_model"}}}}, "g.json")
    with pytest.raises(ValidationError, match="not a JSON object"):
        check_generation(["gamma"], "g.json")


def test_stores_written_with_import_paths_still_open_and_resume(cl_store, tmp_path: Path) -> None:
    def edit(gen: dict) -> None:  # what generation.json held before names
        gen["simulator"] = "wm_bench.closedloop.sim:Simulator"
        gen["params_loader"] = "wm_bench.closedloop.params:load_sim_params"

    store = _copy(cl_store, tmp_path, edit)
    params, simulator, same = sim_params_of(store)
    assert simulator is Simulator and same
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF_DIR)):  # the config cl_store was made with
        data = compose("generate", overrides=["data=tiny", "data.num_episodes=6", "data.episodes_per_shard=3"]).data
    cfg = GenerateConfig.from_dict(OmegaConf.to_container(data, resolve=True))
    assert cfg.simulator == "gamma"
    check_config(Path(store.root), cfg, json.loads((Path(store.root) / CONFIG_FILE).read_text())["sim_params_sha256"])


def test_default_parameters_keep_the_digest_of_stores_generated_before() -> None:
    # The digest the default conf/sim gave before the configs moved into the package and the dead
    # key control.pedestrian.clip_to_preferred_speed was removed (stores from then still resume).
    # A deliberate change to conf/sim changes it: update the value and say so in the change.
    from wm_bench.closedloop.collection.store_config import params_digest
    from wm_bench.sim.params import load_sim_params

    assert params_digest(load_sim_params()) == "8ea206062d648a2609b6759a387f2777447eb7dfd7070e21458446ed821c5722"
