"""KNN / S-KNN: stored futures come back exactly, the fast index is exact in its reduced space,
exact vs fast recall, the faiss and numba scan backends agree, the protocol (shapes, batching over
S, mode order), checkpoints."""

from __future__ import annotations

import io
import pickle

import numpy as np
import pytest
import torch

from wm_bench.errors import ValidationError
from wm_bench.models.knn import KNearestNeighbors, SocialKNN
from wm_bench.models import knn_index
from wm_bench.models.knn_index import IVFIndex, choose_nprobe, exact_knn, principal_axes, recall, resolve_backend

from tests.models._obs import kinematic_tracks, make_obs, synthetic_batch

T, F, DT = 20, 30, 0.3


def _scenes(S: int, N: int, seed: int = 0) -> np.ndarray:
    """[S, N, 50, 2] tracks clustered so that every pair is within 50 m at the last history frame."""
    rng = np.random.default_rng(seed)
    xy = kinematic_tracks(rng, S * N).reshape(S, N, 50, 2)
    xy = xy - xy[:, :, T - 1 : T] + rng.uniform(-15, 15, (S, N, 1, 2)) + rng.uniform(-1e4, 1e4, (S, 1, 1, 2))
    return xy


def _fit(model, xy: np.ndarray):
    """Fit on every track of scenes xy [S, N, 50, 2]; S-KNN neighbours = the other tracks of the scene."""
    S, N = xy.shape[:2]
    hist, fut = xy[:, :, :T].reshape(S * N, T, 2), xy[:, :, T:].reshape(S * N, F, 2)
    nb = nbv = None
    if model.social:
        others = np.array([[m for m in range(N) if m != n] for n in range(N)])
        nb = xy[:, others, :T].reshape(S * N, N - 1, T, 2)
        nbv = np.ones(nb.shape[:3], bool)
    return model.fit(hist, np.ones((S * N, T), bool), fut, nb, nbv)


@pytest.mark.parametrize("cls", [KNearestNeighbors, SocialKNN])
@pytest.mark.parametrize("exact", [False, True])
def test_a_training_sample_gets_its_own_future_first(cls, exact):
    xy = _scenes(100, 6)
    model = _fit(cls(DT, knn_exact=exact), xy)
    pred = model.predict(make_obs(xy[:4, :, :T]))
    assert pred.trajectories.shape == (4, 6, 6, F, 2)
    np.testing.assert_allclose(pred.trajectories[:, :, 0], xy[:4, :, T:], rtol=0, atol=1e-9)
    # the other modes are other stored futures, mapped through the query's normalisation: not its own
    assert (np.abs(pred.trajectories[:, :, 1:] - xy[:4, :, None, T:]).max(axis=(3, 4)) > 1e-3).all()


def test_fast_index_is_exact_among_the_cells_it_probes():
    rng = np.random.default_rng(1)
    base = (rng.normal(size=(6000, 40)) @ rng.normal(size=(40, 40)) * np.linspace(3, 0.1, 40)).astype(np.float32)
    q = (rng.normal(size=(50, 40)) @ rng.normal(size=(40, 40))).astype(np.float32)
    mean, axes = principal_axes(base)
    centroids, cells = IVFIndex.coarse(base, mean, axes, 30, 16)
    assert centroids.shape == (30, 16) and np.bincount(cells, minlength=30).min() > 0
    index = IVFIndex(base, mean, axes, centroids, cells, nprobe=3)
    # the probed cells are the 3 nearest centres, nearest first
    zq = index.rotate(q)
    dc = ((zq[:, None, :16] - centroids[None]) ** 2).sum(-1)
    probed = index.probe(zq, 3)
    np.testing.assert_array_equal(probed, np.argsort(dc, axis=1)[:, :3])
    idx, dist = index.query(q, 6)
    full = np.sqrt(((q[:, None].astype(np.float64) - base[None].astype(np.float64)) ** 2).sum(-1))
    for i in range(q.shape[0]):
        members = np.flatnonzero(np.isin(cells, probed[i]))
        ref = members[np.argsort(full[i, members], kind="stable")[:6]]
        np.testing.assert_array_equal(idx[i], ref)
        np.testing.assert_allclose(dist[i], full[i, ref], rtol=1e-12)
    # probing every cell is brute force
    np.testing.assert_array_equal(index.query(q, 6, nprobe=30)[0], exact_knn(base, q, 6)[0])
    # cells smaller than the shortlist: more cells are probed until it is full
    tiny = IVFIndex(base[:40], mean, axes, *IVFIndex.coarse(base[:40], mean, axes, 20, 16), nprobe=1)
    i, d = tiny.query(q, 6)
    assert (i >= 0).all() and (np.diff(d, axis=1) >= 0).all()
    assert all(len(set(row)) == 6 for row in i.tolist())


def test_faiss_and_numba_backends_find_the_same_neighbours():
    pytest.importorskip("faiss")
    rng = np.random.default_rng(5)
    base = (rng.normal(size=(8000, 40)) @ rng.normal(size=(40, 40)) * np.linspace(3, 0.1, 40)).astype(np.float32)
    q = (rng.normal(size=(63, 40)) @ rng.normal(size=(40, 40))).astype(np.float32)
    mean, axes = principal_axes(base)
    centroids, cells = IVFIndex.coarse(base, mean, axes, 40, 16)
    truth, _ = exact_knn(base, q, 6)
    index = {b: IVFIndex(base, mean, axes, centroids, cells, nprobe=2, backend=b) for b in ("numba", "faiss")}
    assert IVFIndex(base, mean, axes, centroids, cells, nprobe=2).backend == "faiss"  # auto, faiss importable
    recalls = {}
    for p in (1, 2, 4, 40):
        (i_n, d_n), (i_f, d_f) = index["numba"].query(q, 6, nprobe=p), index["faiss"].query(q, 6, nprobe=p)
        np.testing.assert_array_equal(i_f, i_n)
        np.testing.assert_allclose(d_f, d_n, rtol=1e-12)
        recalls[p] = (recall(i_n, truth), recall(i_f, truth))
        assert recalls[p][0] == recalls[p][1]
    assert recalls[1][0] < recalls[4][0] and recalls[40] == (1.0, 1.0), recalls
    assert choose_nprobe(index["faiss"], 6) == choose_nprobe(index["numba"], 6)
    # the shortlist of probed cells (rotated float32 distances) and the fallback for small cells
    cells_q = index["numba"].probe(index["numba"].rotate32(q), 3)
    a, b = index["numba"].query_cells(q, cells_q, 8), index["faiss"].query_cells(q, cells_q, 8)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_allclose(a[1], b[1], rtol=1e-4)
    tiny = [IVFIndex(base[:40], mean, axes, *IVFIndex.coarse(base[:40], mean, axes, 20, 16), nprobe=1, backend=b)
            for b in ("numba", "faiss")]
    np.testing.assert_array_equal(tiny[0].query(q, 6)[0], tiny[1].query(q, 6)[0])
    # a worker's copy (pickle: the faiss object is rebuilt) searches alike
    copy = pickle.loads(pickle.dumps(index["faiss"]))
    np.testing.assert_array_equal(copy.query(q, 6)[0], index["faiss"].query(q, 6)[0])
    # the model: same predictions with either backend, switched after the fit
    xy = _scenes(60, 5)
    model = _fit(SocialKNN(DT, index_backend="faiss"), xy)
    obs = make_obs(_scenes(3, 5, seed=9)[:, :, :T])
    pred = model.predict(obs)
    assert model._state()[4].backend == "faiss"
    model.index_backend = "numba"
    np.testing.assert_array_equal(model.predict(obs).trajectories, pred.trajectories)
    assert model._state()[4].backend == "numba"


def test_backend_choice_without_faiss(monkeypatch):
    monkeypatch.setattr(knn_index, "_FAISS", [None])  # as if `import faiss` failed
    assert resolve_backend("auto") == "numba" and resolve_backend("numba") == "numba"
    with pytest.raises(ImportError, match="faiss-cpu"):
        resolve_backend("faiss")
    with pytest.raises(ValueError, match="annoy"):
        resolve_backend("annoy")
    with pytest.raises(ValueError, match="index_backend"):
        KNearestNeighbors(DT, index_backend="annoy")
    xy = kinematic_tracks(np.random.default_rng(6), 300)
    model = KNearestNeighbors(DT).fit(xy[:, :T], np.ones((300, T), bool), xy[:, T:])
    assert model._state()[4].backend == "numba"


def test_exact_search_matches_a_full_sort_and_fast_recall():
    rng = np.random.default_rng(2)
    xy = kinematic_tracks(rng, 20_000)
    model = KNearestNeighbors(DT).fit(xy[:, :T], np.ones((20_000, T), bool), xy[:, T:])
    qxy = kinematic_tracks(np.random.default_rng(3), 200)
    x, _ = model.inputs(qxy[:, :T], np.ones((200, T), bool))
    base = model.train_inputs.numpy().astype(np.float64)
    d = np.sqrt(((x[:, None].astype(np.float64) - base[None]) ** 2).sum(-1))
    ref = np.argsort(d, axis=1, kind="stable")[:, :6]
    idx, dist = model.search(x, exact=True)
    np.testing.assert_array_equal(idx, ref)
    np.testing.assert_allclose(dist, np.take_along_axis(d, ref, 1), rtol=1e-9)
    fast, _ = model.search(x, exact=False)
    r = recall(fast, idx)
    assert 0.8 <= r <= 1.0, r
    assert 1 <= int(model.ivf_nprobe) <= 100 and float(model.index_recall) >= model.target_recall


def test_ties_keep_nearest_first_and_distance_probabilities():
    rng = np.random.default_rng(4)
    xy = kinematic_tracks(rng, 40)
    fut = xy[:, T:].copy()
    hist = np.concatenate([xy[:, :T], xy[:1, :T], xy[:1, :T]])  # sample 0 stored three times...
    fut = np.concatenate([fut, fut[:1] + 1.0, fut[:1] + 2.0])  # ...with three different futures
    for probs in ("uniform", "distance"):
        for exact in (True, False):
            model = KNearestNeighbors(DT, probabilities=probs, knn_exact=exact).fit(hist, np.ones((42, T), bool), fut)
            pred = model.predict(make_obs(xy[None, :1, :T]))
            traj, p = pred.trajectories[0, 0], pred.probabilities[0, 0]
            for k, shift in enumerate((0.0, 1.0, 2.0)):  # equal distance 0: stored order
                np.testing.assert_allclose(traj[k], xy[0, T:] + shift, atol=1e-9)
            if probs == "uniform":
                np.testing.assert_allclose(p, 1 / 6)
            else:
                np.testing.assert_allclose(p, [1 / 3] * 3 + [0.0] * 3)
    # away from a stored sample: 1/d weights, descending, nearest first
    model = KNearestNeighbors(DT, probabilities="distance").fit(xy[:, :T], np.ones((40, T), bool), xy[:, T:])
    q = xy[None, 5:6, :T] + 0.05 * np.sin(np.arange(T))[:, None]  # a translation would not do: invariant
    x, _ = model.inputs(q[0], np.ones((1, T), bool))
    _, dist = model.search(x)
    p = model.predict(make_obs(q)).probabilities[0, 0]
    np.testing.assert_allclose(p, (1 / dist[0]) / (1 / dist[0]).sum(), rtol=1e-12)
    assert (np.diff(p) <= 0).all()


@pytest.mark.parametrize("cls", [KNearestNeighbors, SocialKNN])
def test_batching_over_scenes_equals_one_call_per_scene(cls):
    xy = _scenes(60, 5)
    model = _fit(cls(DT), xy)
    q = _scenes(3, 5, seed=9)[:, :, :T]
    valid = np.random.default_rng(0).random((3, 5, T)) > 0.2
    valid[:, :, -1] = True
    valid[1, 4] = False  # a padding row: zeros, uniform
    pred = model.predict(make_obs(q, valid))
    for s in range(3):
        one = model.predict(make_obs(q[s : s + 1], valid[s : s + 1]))
        np.testing.assert_array_equal(one.trajectories[0], pred.trajectories[s])
        np.testing.assert_array_equal(one.probabilities[0], pred.probabilities[s])
    assert (pred.trajectories[1, 4] == 0).all()
    np.testing.assert_allclose(pred.probabilities.sum(-1), 1.0)


def test_the_index_rotation_of_a_query_does_not_depend_on_its_batch():
    # BLAS's product gives a row other bits alone than among 105 rows (every row, measured here), and
    # among exactly tied stored samples those bits chose the neighbours.
    model = _fit(KNearestNeighbors(DT), _scenes(40, 5))
    index = model._state()[4]
    x = np.random.default_rng(2).normal(size=(105, model.input_dim))
    both = index.rotate32(x)
    for i in (0, 1, 7, 50, 104):
        assert index.rotate32(x[i : i + 1]).tobytes() == both[i : i + 1].tobytes()
    np.testing.assert_allclose(both, index.rotate(x), rtol=0, atol=1e-3)


@pytest.mark.parametrize("backend", ["faiss", "numba"])
def test_a_rows_prediction_is_its_own_history_alone_bit_for_bit(backend):
    # `rows_independent` (what DESPOT's search relies on to predict a repeated history once): a row
    # alone, among others, or in another scene gives the same bits. Not S-KNN: its rows see each other.
    # Stored standing tracks tie exactly with a query seen at one frame (all features zero): which of
    # them it gets must not depend on its place in the batch (BLAS's rotation made it, 2026-12-24).
    assert not SocialKNN(DT).rows_independent
    scen = _scenes(80, 5)
    scen[:10] = scen[:10, :, -1:]  # 50 standing tracks
    model = _fit(KNearestNeighbors(DT, index_backend=backend), scen)
    assert model.rows_independent
    q = _scenes(5, 21, seed=3)[:, :, :T]
    valid = np.random.default_rng(1).random((5, 21, T)) > 0.15
    valid[:, :, -1] = True
    valid[:, 2:20:3, :-1] = False  # one frame: ties
    q[:, 2:20:3] = q[0, 2:20:3]  # the same histories in every scene
    together = model.predict(make_obs(q, valid)).trajectories
    flat = model.predict(make_obs(q.reshape(1, 105, T, 2), valid.reshape(1, 105, T))).trajectories
    assert flat.reshape(together.shape).tobytes() == together.tobytes()
    for n in range(2, 20, 3):  # the same history, the same answer
        assert len({together[s, n].tobytes() for s in range(5)}) == 1
    for s, n in ((0, 0), (2, 5), (3, 6), (1, 2), (4, 17)):
        alone = model.predict(make_obs(q[s : s + 1, n : n + 1], valid[s : s + 1, n : n + 1])).trajectories
        assert alone[0, 0].tobytes() == together[s, n].tobytes()


@pytest.mark.parametrize("cls", [KNearestNeighbors, SocialKNN])
def test_repeated_queries_are_searched_once_with_the_same_answer(cls, monkeypatch):
    model = _fit(cls(DT), _scenes(60, 5))
    q = _scenes(3, 5, seed=4)[:, :, :T]
    once = model.predict(make_obs(q, np.ones((3, 5, T), bool)))
    many = model.predict(make_obs(np.concatenate([q] * 4), np.ones((12, 5, T), bool)))  # every scene 4 times
    searched = []
    real = model.search
    monkeypatch.setattr(model, "search", lambda x, **kw: searched.append(len(x)) or real(x, **kw))
    again = model.predict(make_obs(np.concatenate([q] * 4), np.ones((12, 5, T), bool)))
    assert searched == [15]  # 60 rows, 15 distinct
    for k in range(4):
        assert many.trajectories[3 * k : 3 * k + 3].tobytes() == once.trajectories.tobytes()
    assert again.trajectories.tobytes() == many.trajectories.tobytes()


def test_checkpoint_round_trip_and_mismatch():
    xy = _scenes(40, 5)
    model = _fit(SocialKNN(DT, standardize=True), xy)
    buf = io.BytesIO()
    torch.save(model.state_dict(), buf)
    buf.seek(0)
    state = torch.load(buf)
    assert state["train_inputs"].shape == (200, 100) and state["train_futures"].dtype == torch.float64
    fresh = SocialKNN(DT, standardize=True)
    fresh.load_state_dict(state)
    obs = make_obs(xy[:2, :, :T])
    np.testing.assert_array_equal(fresh.predict(obs).trajectories, model.predict(obs).trajectories)
    assert int(fresh.ivf_nprobe) == int(model.ivf_nprobe) and fresh.train_cells.shape == (200,)
    with pytest.raises(RuntimeError, match="100"):
        KNearestNeighbors(DT).load_state_dict(state)
    with pytest.raises(ValidationError, match="python train.py model=knn"):
        KNearestNeighbors(DT).predict(obs)
    with pytest.raises(ValidationError, match="frame_dt"):
        model.predict(make_obs(xy[:1, :, :T], frame_dt=0.1))


def test_fit_batch_forward_batch_and_predict_agree():
    batch, _, obs = synthetic_batch(n=4, max_lanes=0)
    complete = batch.future_mask.all(-1).numpy()
    model = SocialKNN(DT)
    model.fit_batch(batch)
    model.fit_end()
    assert model.num_stored == int(complete.sum()) > 20
    traj, prob = model.forward_batch(batch)
    assert traj.shape == (batch.batch_size, 6, F, 2) and traj.dtype == torch.float32
    np.testing.assert_allclose(traj[complete, 0].numpy(), batch.future[complete].numpy(), atol=1e-4)
    # predict (world frame, float64, its own neighbour selection) finds the same training samples
    pred = model.predict(obs)
    W = batch.world_from_agent.numpy()
    world = np.einsum("bij,bktj->bkti", W[:, :2, :2], traj.double().numpy()) + W[:, None, None, :2, 2]
    ref = pred.trajectories[batch.scenario_index.numpy(), batch.agent_row.numpy()]
    np.testing.assert_allclose(world[complete, 0], ref[complete, 0], atol=1e-3)


@pytest.mark.parametrize("probs", ["uniform", "distance"])
def test_sknn_top_rows_are_the_top_mode_of_predict_bit_for_bit(probs):
    """DESPOT's search (exo_mode=top) asks S-KNN for its top mode's first points on the gathered
    histories: every row an agent, some partly or never observed, histories shorter and longer than
    the model's 20 frames."""
    model = _fit(SocialKNN(DT, probabilities=probs), _scenes(60, 5))
    base = _scenes(4, 6, seed=7)
    rng = np.random.default_rng(3)
    for frames in (slice(0, T), slice(6, T), slice(0, 26)):
        q = base[:, :, frames]
        valid = rng.random(q.shape[:3]) > 0.15
        valid[:, :, -1] = True
        valid[2, 1, : q.shape[2] // 2] = False
        valid[3, 5] = False  # never observed: zeros
        obs = make_obs(q, valid, agent_mask=np.ones((4, 6), bool))
        full = model.predict(obs).trajectories[:, :, 0]
        for steps in (1, 5, F):
            top = model.predict_top_rows(obs.xy, obs.valid, obs.heading, steps, np.random.default_rng(0), DT)
            assert top.shape == (4, 6, steps, 2) and top.dtype == np.float64
            assert top.tobytes() == np.ascontiguousarray(full[:, :, :steps]).tobytes()
        assert not top[3, 5].any() and top[0, 0].any()
    with pytest.raises(ValueError, match="frame_dt"):
        model.predict_top_rows(obs.xy, obs.valid, obs.heading, 1, np.random.default_rng(0), 0.1)
    assert not hasattr(KNearestNeighbors(DT), "predict_top_rows")  # KNN keeps its distinct rows
