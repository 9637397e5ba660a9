"""LaneGCN: the network and loss (`wm_bench.models.lanegcn_net`) on synthetic scenes over the built-in
four-way junction's lane-node graph (965 nodes within +-111 m); the Predictor and training glue
(`wm_bench.models.lanegcn`) on the synthetic store of tests/models/_store.py.

References: the published parameter count (3,701,161, spec/predictors.md 3.8) and split; the
official layer formulas written out plainly (per edge set, per pair) against the fused ones;
brute-force per-scene distance tests against the loop-free pair builder; a loss computed by hand.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from tests.models._scene_models import (check_scene_prediction, check_train_py_round_trip, four_scenario_batch,
                                        model_config, overfit)
from tests.models._store import write_store
from tests.models.test_train_evaluate import one_thread  # noqa: F401  (autouse fixture: one torch thread)
from wm_bench.data.lane_nodes import LaneNodes, collate_lane_nodes, crop_lane_nodes, lane_nodes
from wm_bench.data.maps.builtin import four_way
from wm_bench.data.types import LaneKind
from wm_bench.models.lanegcn import LaneGCN
from wm_bench.models.lanegcn_net import (Att, LaneConv, LaneGCNNet, LossConfig, actor_features, count_parameters,
                                         lanegcn_loss, needed_rows, parameter_split, scene_radius_pairs,
                                         stacked_edges)
from wm_bench.models.protocol import Predictor
from wm_bench.models.registry import build_predictor

DT, T_OBS, T_FUT = 0.1, 20, 30
STEPS = 120  # of the tiny overfit



@pytest.fixture(scope="module")
def nodes() -> LaneNodes:
    return lane_nodes(four_way())


def scene(nodes: LaneNodes, num_actors: int, seed: int, radius: float = 100.0, shift=(0.0, 0.0), center=(0.0, 0.0)):
    """A scene: actors on random lane nodes moving along them at 3-12 m/s (history and future on a
    straight line), and the nodes within `radius` of `center`, all moved by `shift`."""
    rng = np.random.default_rng(seed)
    crop = crop_lane_nodes(nodes, np.asarray(center, float), radius)
    crop = dataclasses.replace(crop, ctrs=crop.ctrs + np.asarray(shift))
    moving = np.flatnonzero(np.hypot(*crop.feats.T) > 0)
    pick = rng.choice(moving, num_actors, replace=False)
    d = crop.feats[pick] / np.hypot(*crop.feats[pick].T)[:, None]
    v = rng.uniform(3.0, 12.0, num_actors)[:, None]
    t = np.arange(-T_OBS + 1, T_FUT + 1) * DT
    xy = crop.ctrs[pick][:, None] + (v * d)[:, None] * t[None, :, None]
    mask = np.ones((num_actors, T_OBS), bool)
    mask[0, :5] = False  # one short history
    return xy[:, :T_OBS], mask, xy[:, T_OBS:], crop


def batch(scenes):
    """Flat network inputs of several scenes (float32 actors; lanes collated)."""
    pos = torch.from_numpy(np.concatenate([s[0] for s in scenes])).float()
    mask = torch.from_numpy(np.concatenate([s[1] for s in scenes]))
    fut = torch.from_numpy(np.concatenate([s[2] for s in scenes])).float()
    feats, ctrs = actor_features(pos, mask)
    which = torch.from_numpy(np.repeat(np.arange(len(scenes)), [s[0].shape[0] for s in scenes]))
    return feats, ctrs, which, collate_lane_nodes([s[3] for s in scenes]), fut


def test_parameter_count_is_the_published_one():
    net = LaneGCNNet()
    n = count_parameters(net)
    print(f"\nLaneGCN parameters: {n:,} (published 3,701,161); split {parameter_split(net)}")
    assert abs(n - 3.70e6) / 3.70e6 < 0.05
    assert n == 3_701_161  # the released model's exact count
    split = parameter_split(net)  # the spec's split, in thousands
    for name, k in {"ActorNet": 423, "MapNet": 1085, "A2M": 283, "M2M": 1051, "M2A": 265, "A2A": 265,
                    "PredNet": 330}.items():
        assert abs(split[name] / 1e3 - k) < 1.0, (name, split[name])


def test_shapes_sorted_scores_and_frames(nodes):
    torch.manual_seed(0)
    net = LaneGCNNet(n_actor=32, n_map=32).eval()
    feats, ctrs, which, lanes, _ = batch([scene(nodes, 7, 1), scene(nodes, 4, 2, radius=60.0)])
    with torch.no_grad():
        reg, cls = net(feats, ctrs, which, lanes)
    assert reg.shape == (11, 6, T_FUT, 2) and cls.shape == (11, 6)
    assert torch.isfinite(reg).all() and torch.isfinite(cls).all()
    assert (cls[:, :-1] >= cls[:, 1:]).all()
    # Regression heads predict offsets from the actor's position: an untrained net stays near it.
    assert (reg[:, :, 0] - ctrs[:, None]).norm(dim=-1).max() < 5.0


def test_a_scene_is_not_influenced_by_another(nodes):
    torch.manual_seed(0)
    net = LaneGCNNet(n_actor=32, n_map=32).eval()
    s0 = scene(nodes, 6, 3)
    # Scene 1 shares scene 0's coordinates (every scene is in its own frame): a pair test that
    # ignored scenes would link them. Then perturb it: actors, lanes and their number.
    s1 = scene(nodes, 5, 4)
    s1b = scene(nodes, 9, 5, radius=40.0, shift=(1.0, -2.0))
    with torch.no_grad():
        alone = net(*batch([s0])[:4])
        a = net(*batch([s0, s1])[:4])
        b = net(*batch([s0, s1b])[:4])
        c = net(*batch([s1b, s0])[:4])  # scene 0 second: offsets shift
    for out in (a, b):
        torch.testing.assert_close(out.reg[:6], alone.reg, rtol=0, atol=1e-4)
        torch.testing.assert_close(out.cls[:6], alone.cls, rtol=0, atol=1e-4)
    torch.testing.assert_close(c.reg[9:], alone.reg, rtol=0, atol=1e-4)
    assert (a.reg[6:] - b.reg[6:11]).abs().max() > 1e-2  # scene 1 itself did change
    # An empty scene (no lane nodes) in the batch, before scene 0, changes nothing either.
    empty = (s0[0][:2], s0[1][:2], s0[2][:2], crop_lane_nodes(nodes, np.array([1e4, 1e4]), 1.0))
    with torch.no_grad():
        d = net(*batch([empty, s0])[:4])
    torch.testing.assert_close(d.reg[2:], alone.reg, rtol=0, atol=1e-4)


def test_fused_lane_conv_equals_the_official_formula(nodes):
    torch.manual_seed(0)
    conv = LaneConv(16, 6, 2)
    lanes = collate_lane_nodes([crop_lane_nodes(nodes, np.zeros(2), 50.0), crop_lane_nodes(nodes, np.ones(2), 30.0)])
    x = torch.randn(lanes.ctrs.shape[0], 16)
    res = ref = x
    for i in range(2):  # the official MapNet / M2M loop
        temp = conv.fuse["ctr"][i](ref)
        for k in range(6):
            for name, e in (("pre", lanes.pre[k]), ("suc", lanes.suc[k])):
                temp.index_add_(0, e[0], conv.fuse[f"{name}{k}"][i](ref[e[1]]))
        for name, e in (("left", lanes.left), ("right", lanes.right)):
            temp.index_add_(0, e[0], conv.fuse[name][i](ref[e[1]]))
        ref = F.relu(conv.fuse["ctr2"][i](F.relu(conv.fuse["norm"][i](temp))) + res)
        res = ref
    assert lanes.left.shape[1] > 0 and lanes.suc[5].shape[1] > 0
    torch.testing.assert_close(conv(x, stacked_edges(lanes)), ref, rtol=1e-5, atol=1e-5)
    with torch.no_grad():  # the inference path: one sparse product per layer
        torch.testing.assert_close(conv(x, stacked_edges(lanes, sparse=True)), ref, rtol=1e-5, atol=1e-5)


def test_lane_conv_on_kept_rows_equals_the_full_layers(nodes):
    torch.manual_seed(0)
    conv = LaneConv(16, 6, 3).eval()
    lanes = collate_lane_nodes([crop_lane_nodes(nodes, np.zeros(2), 60.0), crop_lane_nodes(nodes, np.ones(2), 30.0)])
    N = lanes.ctrs.shape[0]
    x = torch.randn(N, 16)
    edges = stacked_edges(lanes, sparse=True)
    with torch.no_grad():
        full = conv(x, edges)
        for keep in (torch.tensor([0]), torch.arange(0, N, 37), torch.arange(N)):
            plan = needed_rows(edges, keep, 3)
            if keep.numel() < 3:  # a few rows: the last layers run on subsets, the last on `keep` itself
                assert plan[-1] is not None and torch.equal(plan[-1], keep) and plan[-2].numel() < N
            torch.testing.assert_close(conv(x, edges, keep), full[keep], rtol=1e-5, atol=1e-5)
        keep = torch.tensor([0, 5])  # without the CSR edges every row is computed, `keep`'s returned
        torch.testing.assert_close(conv(x, stacked_edges(lanes), keep), full[keep], rtol=1e-5, atol=1e-5)
        with pytest.raises(ValueError, match="sorted"):
            conv(x, edges, torch.tensor([5, 0]))


def test_inference_path_equals_the_training_path(nodes):
    """Under no_grad on the CPU the network prunes M2M to the rows M2A reads and `Att` to the rows
    with pairs; with autograd it runs every row. Same outputs, also after the weights change."""
    torch.manual_seed(0)
    net = LaneGCNNet(n_actor=32, n_map=32)
    feats, ctrs, which, lanes, _ = batch([scene(nodes, 7, 1), scene(nodes, 4, 2, radius=60.0)])
    for step in range(2):
        with torch.no_grad():
            fast = net(feats, ctrs, which, lanes)
        slow = net(feats, ctrs, which, lanes)
        torch.testing.assert_close(fast.reg, slow.reg.detach(), rtol=1e-4, atol=1e-4)
        torch.testing.assert_close(fast.cls, slow.cls.detach(), rtol=1e-4, atol=1e-4)
        with torch.no_grad():  # an in-place update, as an optimiser step makes: the cached stacks follow it
            for p in net.m2m.parameters():
                p.add_(0.05 * torch.randn_like(p))
    far = ctrs + 1000.0  # no actor near a lane node: M2A has no pairs, M2M no row to compute
    with torch.no_grad():
        fast = net(feats, far, which, lanes)
    torch.testing.assert_close(fast.reg, net(feats, far, which, lanes).reg.detach(), rtol=1e-4, atol=1e-4)


def test_fused_att_equals_the_official_formula():
    torch.manual_seed(0)
    att = Att(8, 12)
    agts, ctx = torch.randn(5, 8), torch.randn(9, 12)
    pa, pc = torch.randn(5, 2) * 3, torch.randn(9, 2) * 3
    hi, wi = scene_radius_pairs(pa, torch.zeros(5, dtype=torch.long), pc, torch.zeros(9, dtype=torch.long), 1, 4.0)
    assert 0 < hi.numel() < 45
    msg = att.ctx(torch.cat([att.dist(pa[hi] - pc[wi]), att.query(agts[hi]), ctx[wi]], 1))
    ref = att.agt(agts).index_add_(0, hi, msg)
    ref = F.relu(att.linear(F.relu(att.norm(ref))) + agts)
    torch.testing.assert_close(att(agts, pa, ctx, pc, hi, wi), ref, rtol=1e-5, atol=1e-5)


def test_scene_radius_pairs_equal_a_brute_force_search():
    g = torch.Generator().manual_seed(0)
    sa = torch.tensor([2, 0, 0, 3, 2, 2, 0])  # any order, scene 1 without a rows
    sb = torch.tensor([0, 0, 0, 2, 2, 3, 3, 3, 3])  # sorted, scene 1 without b rows
    a, b = torch.rand(7, 2, generator=g) * 4, torch.rand(9, 2, generator=g) * 4
    i, j = scene_radius_pairs(a, sa, b, sb, 4, 2.0)
    want = [(p, q) for p in range(7) for q in range(9) if sa[p] == sb[q] and torch.dist(a[p], b[q]) <= 2.0]
    assert list(zip(i.tolist(), j.tolist())) == want and len(want) > 3
    # A point exactly at the radius is in (LaneGCN's <=).
    i, j = scene_radius_pairs(torch.zeros(1, 2), torch.zeros(1, dtype=torch.long), torch.tensor([[3.0, 4.0]]),
                              torch.zeros(1, dtype=torch.long), 1, 5.0)
    assert i.tolist() == [0] and j.tolist() == [0]
    with pytest.raises(ValueError, match="non-decreasing"):
        scene_radius_pairs(a, sa, b, sb.flip(0), 4, 2.0)


def test_actor_features_are_laneGCNs():
    pos = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [9.0, 9.0], [3.0, 1.0], [4.0, 3.0]],
                        [[5.0, 5.0], [6.0, 5.0], [7.0, 5.0], [8.0, 6.0], [0.0, 0.0]]])
    mask = torch.tensor([[True, True, False, True, True], [True, True, True, True, False]])
    feats, ctrs = actor_features(pos, mask)
    # Row 0: the last run is steps 3-4 (the hole at 2 cuts 0-1 off); row 1: run 0-3, not present at 4.
    want0 = [[0, 0, 0, 0, 1], [0, 0, 0, 0, 2], [0, 0, 0, 1, 1]]
    want1 = [[0, 1, 1, 1, 0], [0, 0, 0, 1, 0], [1, 1, 1, 1, 0]]
    torch.testing.assert_close(feats, torch.tensor([want0, want1], dtype=torch.float32))
    torch.testing.assert_close(ctrs, torch.tensor([[4.0, 3.0], [8.0, 6.0]]))


def test_loss_matches_a_hand_computation():
    # One actor, 3 modes, 3 steps, the last step without ground truth (its values must not count).
    gt = torch.tensor([[[0.5, 0.0], [1.5, 0.0], [100.0, 100.0]]])
    has = torch.tensor([[True, True, False]])
    reg = torch.tensor([[[[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]],  # endpoint error at step 1: 0.5
                         [[0.0, 0.0], [3.0, 0.0], [0.0, 0.0]],  # 1.5
                         [[0.4, 0.0], [1.6, 0.0], [9.0, 9.0]]]])  # 0.1: the best mode
    cls = torch.tensor([[0.5, -1.0, 0.4]])
    out = lanegcn_loss(reg, cls, gt, has)
    # cls: mode 0 (0.4 m worse than the best, > 0.2) has s_best - s = -0.1 < 0.2 -> 0.2 + 0.1 = 0.3;
    # mode 1 has 1.4 >= 0.2 -> nothing. reg: SmoothL1 of (-0.1, 0), (0.1, 0): 2 * 0.5 * 0.01 = 0.01
    # over 2 valid steps.
    assert out.num_cls == 1 and out.num_reg == 2
    assert out.cls_loss.item() == pytest.approx(0.3, abs=1e-6)
    assert out.reg_loss.item() == pytest.approx(0.01, abs=1e-6)
    assert out.loss.item() == pytest.approx(0.3 / 1 + 0.01 / 2, abs=1e-6)
    # Shifted 3 m: the best mode is mode 0 (2.5 m off), 2 m or more: no classification term; the
    # errors (2.5, 0) at both steps are in SmoothL1's linear part: 2.5 - 0.5 each.
    far = lanegcn_loss(reg + torch.tensor([3.0, 0.0]), cls, gt, has)
    assert far.num_cls == 0 and far.cls_loss.item() == 0.0
    assert far.loss.item() == pytest.approx((2.0 + 2.0) / 2, abs=1e-5)
    # An actor without any valid future is ignored; a custom margin is honoured.
    both = lanegcn_loss(torch.cat([reg, reg]), torch.cat([cls, cls]), torch.cat([gt, gt]),
                        torch.cat([has, torch.zeros_like(has)]), LossConfig(mgn=1.5))
    assert both.num_cls == 2 and both.cls_loss.item() == pytest.approx(1.6 + 0.1, abs=1e-6)


def test_tiny_network_overfits_a_fixed_batch(nodes):
    torch.manual_seed(0)
    net = LaneGCNNet(n_actor=16, n_map=16, actor_channels=(8, 16, 16))
    # Two scenes on the junction's east arm (about 150 nodes each).
    feats, ctrs, which, lanes, fut = batch([scene(nodes, 5, 6, radius=30.0, center=(70.0, 0.0)),
                                            scene(nodes, 4, 7, radius=30.0, center=(70.0, 0.0))])
    assert lanes.ctrs.shape[0] < 400
    has = torch.ones(fut.shape[:2], dtype=torch.bool)
    opt = torch.optim.Adam(net.parameters(), lr=5e-3)
    losses, t0 = [], time.perf_counter()
    for _ in range(STEPS):
        out = net(feats, ctrs, which, lanes)
        loss = lanegcn_loss(out.reg, out.cls, fut, has).loss
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    print(f"\ntiny LaneGCN ({count_parameters(net):,} parameters): loss {losses[0]:.3f} -> {min(losses[-20:]):.3f} "
          f"in {STEPS} steps, {time.perf_counter() - t0:.1f} s")
    assert min(losses[-20:]) < losses[0] / 5


def test_bfloat16_autocast_trains_and_predicts(nodes):
    # The dtype plumbing of trainer=gpu's bf16 mixed precision, checked on the CPU's autocast.
    torch.manual_seed(0)
    net = LaneGCNNet(n_actor=16, n_map=16, actor_channels=(8, 16, 16))
    feats, ctrs, which, lanes, fut = batch([scene(nodes, 5, 9, radius=40.0), scene(nodes, 3, 10, radius=30.0)])
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = net(feats, ctrs, which, lanes)
        loss = lanegcn_loss(out.reg, out.cls, fut, torch.ones(fut.shape[:2], dtype=torch.bool)).loss
    loss.backward()
    assert loss.dtype == torch.float32 and torch.isfinite(loss)
    assert all(torch.isfinite(p.grad).all() for p in net.parameters() if p.grad is not None)
    with torch.no_grad():
        ref = net(feats, ctrs, which, lanes).reg
        with torch.autocast("cpu", dtype=torch.bfloat16):  # inference: the sparse path steps aside
            low = net(feats, ctrs, which, lanes).reg
    # The same trajectories (bf16 scores may order near-equal modes differently): each mode has a
    # match within 0.5 m at every step.
    A, K = ref.shape[:2]
    err = (low.float()[:, None] - ref[:, :, None]).norm(dim=-1).amax(-1)  # [A, K ref, K low]
    assert err.amin(-1).max() < 0.5


def test_every_block_is_wired(nodes):
    torch.manual_seed(0)
    net = LaneGCNNet(n_actor=16, n_map=16, actor_channels=(8, 16, 16))
    feats, ctrs, which, lanes, _ = batch([scene(nodes, 6, 8, radius=60.0)])
    out = net(feats, ctrs, which, lanes)
    ((out.reg - ctrs[:, None, None]) ** 2).sum().add(out.cls.sum()).backward()
    for name, block in net.named_children():
        assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in block.parameters()), name
    # Lanes reach the actors (M2A) and actors each other (A2A): moving one lane node or one actor
    # changes another actor's prediction.
    with torch.no_grad():
        base = net(feats, ctrs, which, lanes).reg
        near = torch.cdist(ctrs, lanes.ctrs.float()).argmin(1)[1]
        moved = dataclasses.replace(lanes, ctrs=lanes.ctrs.clone().index_add_(0, near[None], torch.ones(1, 2).double()))
        assert (net(feats, ctrs, which, moved).reg[1] - base[1]).abs().max() > 1e-4
        f2 = feats.clone()
        f2[0, :2, -3:] += 0.5
        assert (net(f2, ctrs, which, lanes).reg[3] - base[3]).abs().max() > 1e-4


# --- the Predictor and the training glue (wm_bench.models.lanegcn) ---------------------------------
@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return write_store(tmp_path_factory.mktemp("store"))


def test_configs_build_the_published_and_the_tiny_model():
    big = build_predictor(model_config("lanegcn"), frame_dt=0.3, obs_len=20, fut_len=30)
    tiny = build_predictor(model_config("lanegcn_tiny"), frame_dt=0.3, obs_len=20, fut_len=30)
    assert isinstance(big, LaneGCN) and isinstance(big, Predictor) and big.kind == "learned"
    assert count_parameters(big) == 3_701_161 and count_parameters(tiny) == 69_721
    assert (tiny.name, tiny.num_modes, tiny.obs_len, tiny.fut_len) == ("lanegcn", 6, 20, 30)
    sc = big.sample_config
    assert sc.lane_nodes and sc.node_radius == 100.0 and sc.num_scales == 6 and sc.lane_radius == 0.0
    assert set(sc.lane_kinds) == {LaneKind.DRIVING, LaneKind.BIKE, LaneKind.BUS}
    near = build_predictor(model_config("lanegcn_50m"), frame_dt=0.3, obs_len=20, fut_len=30)
    assert count_parameters(near) == 3_701_161  # the same network, on the nodes within 50 m
    assert near.sample_config == dataclasses.replace(sc, node_radius=50.0)


def test_predict_is_world_frame_sorted_and_scenes_are_independent(store):
    torch.manual_seed(0)
    model = LaneGCN(0.3, n_actor=16, n_map=16, actor_channels=(8, 16, 16)).eval()
    obs, pred = check_scene_prediction(model, store, prob_rtol=1e-9, sorted_tol=0.0)
    # Untrained heads predict small offsets from each agent's last position, in the world frame.
    present = obs.valid[:, :, -1]
    assert np.abs(pred.trajectories[:, :, :, 0] - obs.xy[:, :, -1][:, :, None])[present].max() < 5.0


def test_tiny_config_overfits_four_scenarios(tmp_path):
    torch.manual_seed(0)
    cfg, module, ds, b = four_scenario_batch("lanegcn_tiny", tmp_path)
    model, opt = module.model, module.configure_optimizers()
    targets = b.future_mask.any(1)
    assert cfg["sample"]["node_radius"] == 50.0  # the tiny config's crop
    assert len(ds) == 4 and targets.sum() > 40 and b.nodes.ctrs.shape[0] > 100

    start, end = overfit("lanegcn_tiny", model, opt, b, targets, 160)
    assert end < start / 5


def test_train_py_trains_checkpoints_and_the_checkpoint_predicts(store, tmp_path):
    check_train_py_round_trip("lanegcn_tiny", store, tmp_path)
