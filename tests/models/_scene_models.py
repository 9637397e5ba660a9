"""Checks shared by the scene-level model tests (LaneGCN, HOME, DSP): a model's config as train.py
composes it, the world-frame, sorted, scene-independent prediction of two validation scenarios, the
one training batch of a four-scenario store and a training minADE@6 before and after overfitting it,
and train.py's checkpoint predicting what the trained model does."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch

from wm_bench.models.module import agent_frame_metrics


def model_config(name: str, *overrides: str) -> dict:
    """conf/model/<name>.yaml as `python train.py model=<name> <overrides>` composes it (resolved)."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from wm_bench.conf import CONF_DIR
    from wm_bench.models.registry import register_resolvers

    register_resolvers()
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF_DIR)):
        return OmegaConf.to_container(compose("train", overrides=[f"model={name}", *overrides]).model, resolve=True)


def check_scene_prediction(model, store: Path, prob_rtol: float, sorted_tol: float):
    """`model.predict` on the first two validation scenarios of `store`: world-frame float64
    [S, N, 6, 30, 2], probabilities summing to 1 (within `prob_rtol`) and non-increasing (within
    `sorted_tol`), and one call on both scenes equal to a call per scene. Returns (obs, pred)."""
    from wm_bench.data.store import ScenarioStore
    from wm_bench.models.protocol import observation_from_scenarios

    st = ScenarioStore(store)
    scen = [st.load(i) for i in st.scenario_ids("val")[:2]]
    graph = st.map(scen[0].map_id)
    obs = observation_from_scenarios(scen, graph, np.random.default_rng(0))
    pred = model.predict(obs)
    S, N = obs.agent_mask.shape
    assert pred.trajectories.shape == (S, N, 6, 30, 2) and pred.trajectories.dtype == np.float64
    np.testing.assert_allclose(pred.probabilities.sum(-1), 1.0, rtol=prob_rtol)
    assert (np.diff(pred.probabilities, axis=-1) <= sorted_tol).all()
    for s in range(S):  # one call on S scenes = S calls
        alone = model.predict(observation_from_scenarios([scen[s]], graph, np.random.default_rng(0)))
        n = scen[s].num_tracks
        np.testing.assert_allclose(pred.trajectories[s, :n], alone.trajectories[0], rtol=0, atol=1e-3)
    return obs, pred


def four_scenario_batch(name: str, tmp_path: Path):
    """The PredictorModule of config `name` (train.py's composition) and the one collated training
    batch of a fresh four-scenario store: (cfg, module, dataset, batch)."""
    import dataclasses

    from tests.models._store import write_store
    from wm_bench.data.scene_batch import collate_scene_graphs
    from wm_bench.data.scene_dataset import SceneGraphDataset
    from wm_bench.data.store import ScenarioStore
    from wm_bench.models.module import PredictorModule

    cfg = model_config(name)
    module = PredictorModule(cfg, 0.3, 20, 30, sample_overrides=cfg["sample"], optim=cfg["optim"])
    st = ScenarioStore(write_store(tmp_path, n_train=4, n_val=0, n_test=0))
    ds = SceneGraphDataset(st, "train", **dataclasses.asdict(module.sample_config))
    return cfg, module, ds, collate_scene_graphs([ds[i] for i in range(len(ds))])


def min_ade6(model, batch, rows: torch.Tensor) -> float:
    """Mean minADE@6 of `rows` of a scene-graph batch, the model in eval mode without gradients."""
    training = model.training
    model.eval()
    with torch.no_grad():
        traj, prob = model.forward_batch(batch)
    model.train(training)
    return agent_frame_metrics(traj[rows], prob[rows], batch.future[rows],
                               batch.future_mask[rows])["minADE@6"].mean().item()


def overfit(name: str, model, opt, batch, rows: torch.Tensor, steps: int) -> tuple[float, float]:
    """`steps` optimiser steps of the model's loss on one batch; (minADE@6 before, after), printed."""
    start, t0 = min_ade6(model, batch, rows), time.perf_counter()
    for _ in range(steps):
        loss = model.loss(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
    end = min_ade6(model, batch, rows)
    print(f"\n{name} on 4 scenarios: training minADE@6 {start:.2f} -> {end:.2f} m in {steps} steps, "
          f"{time.perf_counter() - t0:.1f} s")
    return start, end


def check_train_py_round_trip(name: str, store: Path, tmp_path: Path) -> None:
    """train.py trains `name` for 2 steps and checkpoints, and the loaded best checkpoint predicts a
    validation scenario as the trained model does."""
    from hydra import compose, initialize_config_dir

    from wm_bench.conf import CONF_DIR
    from wm_bench.data.store import ScenarioStore
    from wm_bench.models.checkpoint import load_predictor
    from wm_bench.models.protocol import observation_from_scenarios
    from wm_bench.models.registry import register_resolvers
    from wm_bench.models.training import train

    runs = tmp_path / "runs"
    register_resolvers()
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF_DIR)):
        cfg = compose("train", overrides=[f"store={store}", f"runs_root={runs}", f"model={name}", "progress=none",
                                          "trainer.enable_model_summary=false", "trainer.max_epochs=1",
                                          "trainer.limit_train_batches=2", "trainer.log_every_n_steps=1"])
    result = train(cfg, runs / name / "a")
    assert result.kind == "learned" and result.best.is_file() and result.last.is_file()
    assert result.module.global_step == 2 and np.isfinite(result.metrics["val/minFDE@6"])
    loaded = load_predictor(result.best)
    st = ScenarioStore(store)
    scen = [st.load(i) for i in st.scenario_ids("val")[:1]]
    obs = observation_from_scenarios(scen, st.map(scen[0].map_id), np.random.default_rng(1))
    trained = result.module.model.eval()
    np.testing.assert_allclose(loaded.predict(obs).trajectories, trained.predict(obs).trajectories, rtol=0, atol=1e-5)
