"""The registry: names -> classes, model configs -> instances, `_target_` plug-ins, run names."""

from __future__ import annotations

import inspect
import warnings
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from wm_bench.conf import CONF_DIR
from wm_bench.errors import ValidationError
from wm_bench.models.protocol import Predictor
from wm_bench.models.registry import (CONTEXT_KEYS, META_KEYS, MODELS, UnknownModelKey, build_predictor,
                                      constructor_keys, import_class, model_kind, model_name, register_resolvers,
                                      run_name, target_of)

CONF = CONF_DIR
EXPECTED_KIND = {"cv": "analytic", "ca": "analytic", "knn": "fitted", "sknn": "fitted", "lstm": "learned",
                 "slstm": "learned", "slstm_features": "learned", "gamma": "analytic", "hivt": "learned",
                 "lanegcn": "learned", "home": "learned", "dsp": "learned"}


def model_config(name: str, *overrides: str) -> dict:
    register_resolvers()
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF)):
        cfg = compose("train", overrides=[f"model={name}", *overrides])
    return OmegaConf.to_container(cfg.model, resolve=True)


def test_the_models_are_registered_with_one_config_each():
    assert sorted(MODELS) == sorted(EXPECTED_KIND)
    files = sorted(p.stem for p in (CONF / "model").glob("*.yaml"))
    assert files == sorted([*EXPECTED_KIND, "custom", "slstm_paper", "none", "hivt64", "hivt128", "hivt_tiny",
                           "lanegcn_tiny", "home_tiny", "home_small", "dsp_tiny", "dsp_2m", "lanegcn_50m"])


def test_slstm_paper_preset_has_the_paper_sizes():
    cfg = model_config("slstm_paper")
    model = build_predictor(cfg, frame_dt=0.1, obs_len=20, fut_len=30)
    assert type(model) is import_class(MODELS["slstm"]) and model_name(cfg) == "slstm_paper"
    assert sum(p.numel() for p in model.parameters()) == 657_285  # spec/predictors.md 3.6 b sizes


@pytest.mark.parametrize("name", sorted(EXPECTED_KIND))
def test_config_builds_its_registered_class_at_the_data_time_base(name):
    cfg = model_config(name)
    assert cfg["name"] == name and target_of(cfg).replace(":", ".") == MODELS[name].replace(":", ".")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model = build_predictor(cfg, frame_dt=0.1, obs_len=20, fut_len=30)
    assert not [w for w in caught if "config key" in str(w.message)]  # every key of its yaml is used
    assert type(model) is import_class(MODELS[name])
    modes = 1 if name == "gamma" else 6  # GAMMA is deterministic: one mode
    assert (model.name, model.frame_dt, model.obs_len, model.fut_len, model.num_modes) == (name, 0.1, 20, 30, modes)
    assert isinstance(model, Predictor) and model_kind(model) == EXPECTED_KIND[name]
    assert model_name(cfg) == name


def test_target_replaces_the_registered_class_and_drops_keys_it_does_not_take():
    cfg = {**model_config("cv"), "_target_": "tests.models.toy_models.ToyStill"}
    with pytest.warns(UserWarning, match=r"\['num_modes', 'windows'\]"):
        model = build_predictor(cfg, frame_dt=0.3, obs_len=20, fut_len=12)
    assert type(model).__name__ == "ToyStill" and (model.frame_dt, model.fut_len, model.obs_len) == (0.3, 12, 20)
    assert model_kind(model) == "analytic"  # a bare Predictor
    assert model_name(cfg) == "toystill"  # its runs are not filed under "cv"
    assert model_name({"name": "custom", "_target_": "my_pkg.Mine"}) == "custom"
    assert run_name("lstm", "wm_bench.models.lstm.LSTMPredictor") == "lstm"  # the registered class: its name


@pytest.mark.parametrize("name", sorted([*EXPECTED_KIND, "slstm_paper"]))
def test_an_unknown_key_in_a_model_config_is_an_error_naming_it_and_the_keys_allowed(name):
    cfg = {**model_config(name), "hiden_size": 64}
    with pytest.raises(UnknownModelKey) as err:
        build_predictor(cfg, frame_dt=0.1, obs_len=20, fut_len=30)
    msg = str(err.value)
    assert f"model {name!r}" in msg and "does not take the config key 'hiden_size'" in msg
    own = sorted(constructor_keys(import_class(target_of(cfg))) - set(CONTEXT_KEYS))
    assert f"its constructor's keys [{', '.join(own)}]" in msg
    assert f"the meta keys [{', '.join(META_KEYS)}]" in msg and "the context keys [frame_dt, obs_len, fut_len]" in msg
    assert "model._target_=<class> over another registered model's config" in msg  # the exception, stated
    assert isinstance(err.value, ValidationError) and isinstance(err.value, ValueError)
    assert err.value.keys == ["hiden_size"] and set(own) <= set(err.value.allowed)


def test_an_extra_key_on_the_command_line_is_an_error_with_a_suggestion():
    cfg = model_config("cv", "+model.k=6")  # cv has no k: it used to be dropped silently
    with pytest.raises(ValueError, match=r"model 'cv' \(wm_bench\.models\.cv\.ConstantVelocity\) does not take the "
                                         r"config key 'k' \(expected one of its constructor's keys "
                                         r"\[num_modes, windows\]"):
        build_predictor(cfg, frame_dt=0.1, obs_len=20, fut_len=30)
    with pytest.raises(UnknownModelKey, match=r"'window' \(did you mean 'windows'\?\), 'k'"):
        build_predictor({**model_config("ca"), "window": [3] * 6, "k": 1}, frame_dt=0.1)
    with pytest.raises(UnknownModelKey, match="model 'sknn' .*'substeps'"):  # S-KNN checks KNN's keywords
        build_predictor({**model_config("sknn"), "substeps": 3}, frame_dt=0.1)


def test_context_keys_pass_for_every_model_and_override_the_config():
    # in the config, for a constructor that takes them (cv) and one that takes only some (ToyStill)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        cv = build_predictor({**model_config("cv"), "frame_dt": 0.5, "obs_len": 15, "fut_len": 12}, fut_len=10)
        still = build_predictor({"name": "custom", "_target_": "tests.models.toy_models.ToyStill", "obs_len": 8,
                                 "fut_len": 12}, frame_dt=0.2)
    assert (cv.frame_dt, cv.obs_len, cv.fut_len) == (0.5, 15, 10)  # the arguments override the config's
    assert (still.frame_dt, still.fut_len, still.obs_len) == (0.2, 12, 20)  # obs_len: its own class attribute


def test_a_plugin_over_another_models_config_drops_only_that_models_keys():
    cfg = {**model_config("cv"), "_target_": "tests.models.toy_models.ToyStill", "k": 6}
    with pytest.raises(UnknownModelKey, match=r"model 'toystill' .*config key 'k'; it is not a key of 'cv' either"):
        build_predictor(cfg, frame_dt=0.3)
    # a plug-in over the custom config (no registered class to replace): every key must be its own
    with pytest.raises(UnknownModelKey, match="'hidden'"):
        build_predictor({**model_config("custom", "model._target_=tests.models.toy_models.ToyStill"), "hidden": 64},
                        frame_dt=0.3)


def test_a_retired_key_of_old_checkpoints_is_dropped_with_a_warning():
    for name in ("knn", "sknn"):
        with pytest.warns(UserWarning, match="retired config key 'index_dims'"):
            model = build_predictor({**model_config(name), "index_dims": 0}, frame_dt=0.1)
        assert type(model) is import_class(MODELS[name])
    with pytest.raises(UnknownModelKey, match="'index_dims'"):  # retired for the KNNs only
        build_predictor({**model_config("cv"), "index_dims": 0}, frame_dt=0.1)


@pytest.mark.parametrize("name", ["cv", "ca", "knn", "sknn", "gamma"])
def test_constructors_take_no_unused_keywords(name):
    with pytest.raises(TypeError, match="bogus"):  # they used to swallow any keyword with **unused
        import_class(MODELS[name])(frame_dt=0.1, bogus=1)


def test_sknn_declares_the_knn_keywords():
    sknn, knn = (inspect.signature(import_class(MODELS[n])).parameters for n in ("sknn", "knn"))
    assert list(sknn) == list(knn) and sknn["social"].default is True and knn["social"].default is False
    assert constructor_keys(import_class(MODELS["sknn"])) == constructor_keys(import_class(MODELS["knn"]))


def test_unknown_names_and_targets_are_clear_errors():
    with pytest.raises(ValueError, match="unknown model 'nope'.*_target_"):
        build_predictor({"name": "nope"})
    with pytest.raises(ValueError, match="cannot import 'no_such_pkg'"):
        build_predictor({"name": "x", "_target_": "no_such_pkg.Model"})
    with pytest.raises(ValueError, match="has no 'Nope'"):
        import_class("wm_bench.models.cv:Nope")


def test_run_folder_resolver():
    register_resolvers()
    cfg = OmegaConf.create({"model": {"name": "cv", "_target_": "my_pkg.MyPredictor"},
                            "dir": "${wm_run_name:${model.name},${oc.select:model._target_,''}}"})
    assert cfg.dir == "mypredictor"
    cfg.model._target_ = "wm_bench.models.cv.ConstantVelocity"
    assert cfg.dir == "cv"


def test_models_import_only_data_and_the_registry_no_torch():
    import subprocess
    import sys

    code = ("import sys, wm_bench.models.registry; assert 'torch' not in sys.modules, 'registry imports torch';"
            "import wm_bench.models.adapt, wm_bench.models.module, wm_bench.models.checkpoint, "
            "wm_bench.models.training, wm_bench.models.profile;"
            "bad = [m for m in sys.modules if m.startswith(('wm_bench.metrics', 'wm_bench.closedloop', "
            "'wm_bench.report', 'lightning.pytorch'))]; assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=Path(__file__).resolve().parents[2])
