"""HiVT: parameter counts against the official code, the graph primitives against dense references,
the loss by hand, rotation / translation invariance, the Observation adapter, a tiny config that
overfits four scenarios, train.py / a checkpoint round trip."""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from tests.models.test_train_evaluate import one_thread  # noqa: F401  (autouse fixture: one torch thread)
from wm_bench.conf import CONF_DIR
from wm_bench.data.dataset import MemorySource
from wm_bench.data.lane_vectors import SceneLanesBatch
from wm_bench.data.scene_batch import SceneGraphBatch, SceneGraphConfig, collate_scene_graphs, extract_scene_graph
from wm_bench.data.scene_dataset import SceneGraphDataset
from wm_bench.data.synthetic import synthetic_scenarios, toy_lane_graph
from wm_bench.models.graph_ops import scene_pairs, segment_softmax, temporal_radius_edges
from wm_bench.models.hivt import HiVT, hivt_loss
from wm_bench.models.module import PredictorModule, agent_frame_metrics
from wm_bench.models.protocol import observation_from_scenarios
from wm_bench.models.registry import build_predictor, register_resolvers

GRAPH = toy_lane_graph()
PUBLISHED = {64: 662_000, 128: 2_529_000}  # the paper's HiVT-64 / HiVT-128 (spec/predictors.md 3.7)
OFFICIAL = {64: 653_369, 128: 2_559_993}  # the official code's modules, counted (spec/predictors.md 3.7, 8)



def model_config(name: str, *overrides: str) -> dict:
    register_resolvers()
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF_DIR)):
        cfg = compose("train", overrides=[f"model={name}", *overrides])
    return OmegaConf.to_container(cfg.model, resolve=True)


def n_params(m: torch.nn.Module) -> int:
    return sum(p.numel() for p in m.parameters())


def tiny(dt: float = 0.3, seed: int = 0) -> HiVT:
    torch.manual_seed(seed)
    return build_predictor(model_config("hivt_tiny"), frame_dt=dt, obs_len=20, fut_len=30)


def batch_of(scen, graph=GRAPH, mode: str = "train", **config) -> SceneGraphBatch:
    cfg = SceneGraphConfig(**config)
    return collate_scene_graphs([extract_scene_graph(s, graph, cfg, mode, scenario_index=i)
                                 for i, s in enumerate(scen)])


# --- sizes ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("size", [64, 128])
def test_parameter_counts_are_the_official_codes_and_within_5_percent_of_the_paper(size):
    official = HiVT(0.1, embed_dim=size, agent_type_embed=False, lane_kind_embed=False)
    assert n_params(official) == OFFICIAL[size]
    ours = build_predictor(model_config(f"hivt{size}"), frame_dt=0.1, obs_len=20, fut_len=30)
    n = n_params(ours)
    print(f"\nHiVT-{size}: {n:,} parameters ({OFFICIAL[size]:,} without the type / lane-kind embeddings; "
          f"paper {PUBLISHED[size]:,})")
    assert ours.embed_dim == size and n == OFFICIAL[size] + (8 + 5) * size  # the two departures' tables
    assert abs(n / PUBLISHED[size] - 1) < 0.05
    assert ours.sample_config == SceneGraphConfig(lane_radius=50.0)
    # Split of the official D = 128 model (spec: local 1.43M = AA 336K + temporal 799K + AL 300K, global 993K).
    if size == 128:
        parts = {k: n_params(getattr(official, k)) for k in ("aa_encoder", "temporal_encoder", "al_encoder",
                                                             "global_interactor", "decoder")}
        spec = {"aa_encoder": 336_000, "temporal_encoder": 799_000, "al_encoder": 300_000,
                "global_interactor": 993_000, "decoder": 132_000}
        assert all(abs(parts[k] - v) < 1_000 for k, v in spec.items()), parts


# --- graph primitives --------------------------------------------------------------------------------


def test_segment_softmax_is_the_softmax_of_each_destinations_edges():
    g = torch.Generator().manual_seed(0)
    scores = torch.randn(40, 3, generator=g) * 30  # large values: the per-segment maximum matters
    index = torch.randint(0, 7, (40,), generator=g)
    out = segment_softmax(scores, index, 9)
    for d in range(9):
        sel = index == d
        if sel.any():
            torch.testing.assert_close(out[sel], torch.softmax(scores[sel], dim=0))
    scores.requires_grad_(True)
    segment_softmax(scores, index, 9)[:, 0].square().sum().backward()
    assert torch.isfinite(scores.grad).all() and scores.grad.abs().sum() > 0


def test_scene_pairs_and_temporal_radius_edges_against_loops():
    n = torch.tensor([3, 1, 4])
    src, dst = scene_pairs(n)
    scene = [0, 0, 0, 1, 2, 2, 2, 2]
    want = sorted((j, i) for i in range(8) for j in range(8) if i != j and scene[i] == scene[j])
    assert sorted(zip(src.tolist(), dst.tolist())) == want and len(want) == 6 + 12
    g = torch.Generator().manual_seed(1)
    pos = torch.rand(8, 5, 2, generator=g) * 10
    valid = torch.rand(8, 5, generator=g) > 0.3
    s, d, t = temporal_radius_edges(pos, valid, src, dst, 6.0)
    got = sorted(zip(s.tolist(), d.tolist(), t.tolist()))
    brute = sorted((j, i, k) for j, i in want for k in range(5)
                   if valid[i, k] and valid[j, k] and float((pos[i, k] - pos[j, k]).norm()) < 6.0)
    assert got == brute and 0 < len(brute) < len(want) * 5


# --- loss --------------------------------------------------------------------------------------------


def test_loss_is_the_laplace_nll_of_the_best_mode_plus_the_soft_target_cross_entropy():
    # One agent, two modes, two steps, the second step invalid.
    target = torch.tensor([[[1.0, 0.0], [9.0, 9.0]]])
    mask = torch.tensor([[True, False]])
    loc = torch.tensor([[[[0.0, 0.0], [0.0, 0.0]], [[1.0, 0.5], [5.0, 5.0]]]])  # valid-step errors 1 and 0.5
    scale = torch.full((1, 2, 2, 2), 2.0)
    logits = torch.tensor([[0.3, -0.2]])
    reg = (math.log(4.0) + 0.0 / 2) / 2 + (math.log(4.0) + 0.5 / 2) / 2  # x and y of the one valid step
    soft = torch.softmax(torch.tensor([-1.0, -0.5]), 0)
    cls = -(soft * torch.log_softmax(logits[0], 0)).sum().item()
    assert hivt_loss(loc, scale, logits, target, mask).item() == pytest.approx(reg + cls, rel=1e-6)
    none = hivt_loss(loc.requires_grad_(), scale, logits, target, torch.zeros_like(mask))
    none.backward()
    assert none.item() == 0.0 and loc.grad is not None


# --- invariance --------------------------------------------------------------------------------------


def moved(b: SceneGraphBatch, theta: float, shift: tuple[float, float]) -> SceneGraphBatch:
    """The batch with every scene frame rotated by theta and shifted: the same scenes, other frames."""
    c, s = math.cos(theta), math.sin(theta)
    R = torch.tensor([[c, -s], [s, c]], dtype=torch.float64)
    t = torch.tensor(shift, dtype=torch.float64)

    def pts(p: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        q = p.double() @ R.T + t
        return (q if mask is None else torch.where(mask.unsqueeze(-1), q, 0.0)).to(p.dtype)

    pose = b.pose.clone()
    pose[:, :2] = pts(b.pose[:, :2])
    pose[:, 2] = b.pose[:, 2] + theta
    ln = b.lanes
    lanes = SceneLanesBatch(**{**vars(ln), "position": pts(ln.position), "delta": (ln.delta @ R.T)})
    return dataclasses.replace(b, positions=pts(b.positions, b.history_mask), pose=pose, lanes=lanes,
                               future=pts(b.future, b.future_mask))


def test_outputs_rotate_and_translate_with_the_scene():
    model = tiny().eval()
    with torch.no_grad():  # not the initialisation: a trained-looking, asymmetric network
        for p in model.parameters():
            p.add_(0.1 * torch.randn_like(p))
    b = batch_of(synthetic_scenarios(GRAPH, 2, 11))
    theta, shift = 2.1, (-37.0, 55.0)
    with torch.no_grad():
        traj, prob = model.forward_batch(b)
        traj2, prob2 = model.forward_batch(moved(b, theta, shift))
    c, s = math.cos(theta), math.sin(theta)
    R = torch.tensor([[c, -s], [s, c]])
    want = traj @ R.T + torch.tensor(shift)
    err = (traj2 - want).norm(dim=-1)
    assert err.max() < 2e-3 and (traj - traj.mean()).abs().max() > 1.0  # metres; outputs are not constant
    torch.testing.assert_close(prob2, prob, atol=1e-5, rtol=1e-4)
    # The loss is frame-free too; and an input a frame-dependent network would see differently
    # (headings left unrotated) changes the output: the test can fail.
    b2 = moved(b, theta, shift)
    with torch.no_grad():
        assert model.loss(b2).item() == pytest.approx(model.loss(b).item(), rel=1e-4)
        wrong = dataclasses.replace(b2, pose=torch.cat([b2.pose[:, :2], b.pose[:, 2:]], 1))
        assert (model.forward_batch(wrong)[0] - want).norm(dim=-1).max() > 0.5


def transformed_world(scen, graph, theta: float, shift: tuple[float, float], exact_quarter: bool = False):
    """The scenarios and their map rotated by theta about the origin and shifted (`exact_quarter`:
    theta = pi / 2 as (x, y) -> (-y, x), no rounding)."""
    c, s = math.cos(theta), math.sin(theta)
    if exact_quarter:
        c, s = 0.0, 1.0

    def xy(x, y):
        return c * x - s * y + shift[0], s * x + c * y + shift[1]

    out = []
    for sc in scen:
        x, y = xy(sc.x, sc.y)
        vx, vy = c * sc.vx - s * sc.vy, s * sc.vx + c * sc.vy
        out.append(dataclasses.replace(sc, x=x, y=y, vx=vx, vy=vy, heading=sc.heading + theta))
    cx, cy = xy(graph.centerline[:, 0], graph.centerline[:, 1])
    return out, dataclasses.replace(graph, centerline=np.column_stack([cx, cy]))


def test_world_predictions_transform_with_the_world_and_do_not_depend_on_the_scene_centre():
    model = tiny().eval()
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.1 * torch.randn_like(p))
    scen = synthetic_scenarios(GRAPH, 2, 21)
    pred = model.predict(observation_from_scenarios(scen, GRAPH, np.random.default_rng(0)))
    theta, shift = -0.7, (1500.0, -820.0)
    scen2, graph2 = transformed_world(scen, GRAPH, theta, shift)
    pred2 = model.predict(observation_from_scenarios(scen2, graph2, np.random.default_rng(0)))
    c, s = math.cos(theta), math.sin(theta)
    want = pred.trajectories @ np.array([[c, -s], [s, c]]).T + np.array(shift)
    err = np.abs(pred2.trajectories - want)
    # Rounding only, except where the map encoding itself moves by a bit: a lane whose length is a
    # whole number of 2 m steps may gain a vector, or a vector sit on the 50 m boundary (mm effects).
    assert np.median(err) < 1e-4 and err.max() < 0.1
    np.testing.assert_allclose(pred2.probabilities, pred.probabilities, atol=2e-3)
    # A quarter turn about the origin is exact in floats: the same encoding, rounding-level agreement.
    scen4, graph4 = transformed_world(scen, GRAPH, math.pi / 2, (0.0, 0.0), exact_quarter=True)
    pred4 = model.predict(observation_from_scenarios(scen4, graph4, np.random.default_rng(0)))
    want4 = np.stack([-pred.trajectories[..., 1], pred.trajectories[..., 0]], -1)
    assert np.abs(pred4.trajectories - want4).max() < 1e-3
    np.testing.assert_allclose(pred4.probabilities, pred.probabilities, atol=1e-5)
    # Another scene frame (a different ego row: the centre) changes nothing but rounding.
    obs = observation_from_scenarios(scen, GRAPH, np.random.default_rng(0))
    centres = [int(np.flatnonzero(obs.valid[s, :, -1])[3]) for s in range(2)]
    other = dataclasses.replace(obs, ego_row=np.array(centres))
    pred3 = model.predict(other)
    assert np.abs(pred3.trajectories - pred.trajectories).max() < 5e-3


# --- the Observation adapter -------------------------------------------------------------------------


def test_predict_shapes_sorted_probabilities_padding_and_batched_scenes():
    model = tiny().eval()
    scen = [synthetic_scenarios(GRAPH, 1, 30 + i, num_agents=n)[0] for i, n in enumerate((9, 14))]
    obs = observation_from_scenarios(scen, GRAPH, np.random.default_rng(0))
    obs = dataclasses.replace(obs, agent_mask=obs.agent_mask.copy())
    obs.agent_mask[1, 2] = False  # a padding row
    pred = model.predict(obs)
    S, N = obs.agent_mask.shape
    assert pred.trajectories.shape == (S, N, 6, 30, 2) and pred.probabilities.shape == (S, N, 6)
    p = pred.probabilities
    np.testing.assert_allclose(p.sum(-1), 1.0, atol=1e-9)
    assert (np.diff(p, axis=-1) <= 0).all()
    assert np.array_equal(p[0, 9:], np.full((N - 9, 6), 1 / 6)) and np.array_equal(p[1, 2], np.full(6, 1 / 6))
    assert not pred.trajectories[0, 9:].any() and not pred.trajectories[1, 2].any()
    predicted = obs.agent_mask & obs.valid.any(-1)
    assert np.isfinite(pred.trajectories).all() and (np.abs(pred.trajectories[predicted]).max(axis=(1, 2, 3)) > 0).all()
    # Not uniform, and sorted: the top mode is the most likely of the network's own order.
    assert (p[predicted][:, 0] > p[predicted][:, -1]).all()
    # Predictions start near each agent's last position (the adapter's frames line up).
    last = obs.xy[0, :9, -1]
    assert np.median(np.hypot(*(pred.trajectories[0, :9, :, 0] - last[:, None]).transpose(2, 0, 1))) < 30.0
    # One call on two scenes equals two calls.
    for s in range(2):
        one = model.predict(dataclasses.replace(obs, xy=obs.xy[s:s + 1], valid=obs.valid[s:s + 1],
                                                heading=obs.heading[s:s + 1], velocity=obs.velocity[s:s + 1],
                                                object_type=obs.object_type[s:s + 1],
                                                agent_mask=obs.agent_mask[s:s + 1], ego_row=obs.ego_row[s:s + 1]))
        np.testing.assert_allclose(one.trajectories[0], pred.trajectories[s], atol=1e-3)
        np.testing.assert_allclose(one.probabilities[0], pred.probabilities[s], atol=1e-5)


def test_predict_equals_forward_batch_on_the_training_sample():
    model = tiny().eval()
    scen = synthetic_scenarios(GRAPH, 2, 40)
    b = batch_of(scen, mode="eval_all")
    with torch.no_grad():
        traj, prob = model.forward_batch(b)
    W = b.world_from_scene.numpy()[b.agent_batch.numpy()]
    world = np.einsum("aij,aktj->akti", W[:, :2, :2], traj.double().numpy()) + W[:, None, None, :2, 2]
    pred = model.predict(observation_from_scenarios(scen, GRAPH, np.random.default_rng(0)))
    order = np.argsort(-prob.double().numpy(), axis=1, kind="stable")
    scene = b.agent_batch.numpy()
    rows = b.agent_row.numpy()
    got = pred.trajectories[scene, rows]
    want = np.take_along_axis(world, order[:, :, None, None], axis=1)
    assert np.abs(got - want).max() < 1e-6  # the same sample, the same forward pass


def test_predict_in_train_mode_is_deterministic_and_restores_the_mode():
    model = tiny()
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.1 * torch.randn_like(p))
    model.train()
    model.aa_encoder.attn_drop.p = 0.5  # dropout would show if predict ran in train mode
    obs = observation_from_scenarios(synthetic_scenarios(GRAPH, 1, 50), GRAPH, np.random.default_rng(0))
    a, b = model.predict(obs), model.predict(obs)
    assert a.trajectories.tobytes() == b.trajectories.tobytes() and model.training


# --- training ----------------------------------------------------------------------------------------


def test_the_tiny_config_overfits_four_scenarios():
    """minADE@6 over the training targets falls at least 5x (Argoverse-like 0.1 s frames: 3 s horizon)."""
    dt = 0.1
    model = tiny(dt, seed=0)
    scen = synthetic_scenarios(GRAPH, 4, 0, frame_dt=dt)
    ds = SceneGraphDataset(MemorySource(scen, [GRAPH]), split=None, **dataclasses.asdict(model.sample_config))
    b = collate_scene_graphs([ds[i] for i in range(len(ds))])
    opt = model.configure_optimizers(model_config("hivt_tiny")["optim"])

    def min_ade() -> float:
        with torch.no_grad():
            traj, prob = model.forward_batch(b)
        s = b.scored
        return float(agent_frame_metrics(traj[s], prob[s], b.future[s], b.future_mask[s])["minADE@6"].mean())

    t0 = time.perf_counter()
    start = min_ade()
    best, steps = start, 0
    while steps < 300 and best > start / 5:
        loss = model.loss(b)
        opt.zero_grad()
        loss.backward()
        opt.step()
        steps += 1
        if steps % 25 == 0:
            best = min(best, min_ade())
    print(f"\nhivt_tiny on 4 scenarios ({int(b.scored.sum())} targets): minADE@6 {start:.2f} -> {best:.2f} m "
          f"in {steps} steps, {time.perf_counter() - t0:.1f} s")
    assert int(b.scored.sum()) > 40 and start > 3.0
    assert best <= start / 5


def test_train_py_checkpoint_round_trip_predicts_the_same_bytes(tmp_path):
    from tests.models._store import write_store
    from wm_bench.models.checkpoint import load_predictor
    from wm_bench.models.training import train

    store = write_store(tmp_path / "store", n_train=4, n_val=2, n_test=0)
    runs = tmp_path / "runs"
    register_resolvers()
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF_DIR)):
        cfg = compose("train", overrides=[f"store={store}", f"runs_root={runs}", "progress=none", "model=hivt_tiny",
                                          "trainer.enable_model_summary=false", "trainer.max_epochs=1",
                                          "trainer.limit_train_batches=2", "trainer.num_sanity_val_steps=0",
                                          "trainer.log_every_n_steps=1", "loader.batch_size=2"])
    res = train(cfg, runs / "hivt_tiny" / "a")
    assert res.kind == "learned" and res.model_name == "hivt_tiny" and res.best.is_file()
    assert {"val/minFDE@6", "val/loss", "train/loss_epoch"} <= set(res.metrics)
    assert math.isfinite(res.metrics["val/minFDE@6"]) and res.module.global_step == 2
    assert isinstance(res.module.model, HiVT) and res.module.model.embed_dim == 16
    loaded = load_predictor(res.best)
    assert isinstance(loaded, HiVT) and not loaded.training
    trained = res.module.model.eval()
    obs = observation_from_scenarios(synthetic_scenarios(GRAPH, 1, 60), GRAPH, np.random.default_rng(0))
    a, b = trained.predict(obs), loaded.predict(obs)
    assert a.trajectories.tobytes() == b.trajectories.tobytes()
    assert a.probabilities.tobytes() == b.probabilities.tobytes()
    for (k, v), w in zip(trained.state_dict().items(), loaded.state_dict().values()):
        assert torch.equal(v, w), k


def test_validation_scores_the_focal_agent_only():
    """PredictorModule's validation on scene-graph batches uses the `scored` rows."""
    module = PredictorModule(model_config("hivt_tiny"), frame_dt=0.3, obs_len=20, fut_len=30)
    scen = synthetic_scenarios(GRAPH, 3, 70)
    logged: dict[str, tuple[float, int]] = {}
    module.log = lambda name, value, batch_size=None, **kw: logged.__setitem__(name, (float(value), batch_size))
    module.on_validation_epoch_start()
    b = batch_of(scen, mode="eval_focal")
    module.model.eval()
    module.validation_step(b, 0)
    assert logged["val/minFDE@6"][1] == int(b.scored.sum()) == 3  # one focal per scene
    with torch.no_grad():
        traj, prob = module.model.forward_batch(b)
    s = b.scored
    want = agent_frame_metrics(traj[s], prob[s], b.future[s], b.future_mask[s])["minFDE@6"].mean()
    assert logged["val/minFDE@6"][0] == pytest.approx(float(want), rel=1e-6)
