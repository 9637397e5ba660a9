"""HOME: the network, loss and samplers (`wm_bench.models.home_net`) on hand-made heatmaps and on
synthetic scenes of the toy ring map (rasters from `wm_bench.data.rasters`); the Predictor and
training glue (`wm_bench.models.home`) on the synthetic store of tests/models/_store.py.

References: a focal loss and a Gaussian target computed by hand; a brute-force greedy coverage
(recomputed from scratch after every pick) against the windowed sampler; a per-target loop
against the loop-free neighbour gathering; the rasters module's own pixel convention.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pytest
import torch

from tests.models._scene_models import (check_scene_prediction, check_train_py_round_trip, four_scenario_batch,
                                        model_config, overfit)
from tests.models._store import write_store
from tests.models.test_train_evaluate import one_thread  # noqa: F401  (autouse fixture: one torch thread)
from wm_bench.data.rasters import RASTER_CHANNELS, RasterConfig, frame_to_pixel, pixel_to_frame
from wm_bench.data.scene_batch import SceneGraphBatch, collate_scene_graphs, extract_scene_graph
from wm_bench.data.synthetic import synthetic_scenarios, toy_lane_graph
from wm_bench.models.home import HOME
from wm_bench.models.home_net import (CPU_CHUNK, HOMENet, SamplerConfig, disc_sum, focal_loss,
                                      gaussian_target, heatmap_config, history_features, parameter_split, refine_fde,
                                      sample_endpoints, sample_mr, to_agent_frame, to_scene_frame)
from wm_bench.models.lanegcn_net import count_parameters
from wm_bench.models.module import agent_frame_metrics
from wm_bench.models.protocol import Predictor
from wm_bench.models.registry import build_predictor

DT, T_OBS, T_FUT = 0.3, 20, 30
PUBLISHED = 3_056_781  # home.yaml's network (the paper gives no count)
TINY = 88_469  # home_tiny.yaml's
FAST = ("model.raster_size=112", "model.raster_resolution=1.0", "model.encoder_channels=[16,32,64,128]",
        "model.convs_per_stage=1", "model.decoder_channels=[128,64,32,16]")
TINY_KW = dict(raster_size=64, raster_resolution=3.0, raster_ahead=48.0, raster_max=8,
               encoder_channels=(8, 16, 32, 32), convs_per_stage=1, decoder_channels=(32, 32, 16, 8, 8),
               history_channels=16, history_hidden=16, heads=2, interaction_dim=32, completion_hidden=(64,),
               target_sigma=3.0)


def tiny(**kw) -> HOME:
    return HOME(DT, **{**TINY_KW, **kw})


@pytest.fixture(scope="module")
def graph():
    return toy_lane_graph()


def scene_batch(model: HOME, graph, seeds, n: int = 1, mode: str = "train") -> SceneGraphBatch:
    """Scene-graph batches (with rasters) of synthetic scenarios of the toy map."""
    scen = [s for seed in seeds for s in synthetic_scenarios(graph, n, seed, frame_dt=DT)]
    return collate_scene_graphs([extract_scene_graph(s, graph, model.sample_config, mode) for s in scen])


# --- the network --------------------------------------------------------------------------------------
def test_parameter_count_of_the_published_size():
    net = HOMENet()
    n = count_parameters(net)
    print(f"\nHOME parameters: {n:,} (the WM copy: 4,360,918); split {parameter_split(net)}")
    assert n == PUBLISHED
    split = parameter_split(net)
    assert split["encoder"] + split["decoder"] > 0.95 * n  # the CNNs carry the model
    assert count_parameters(tiny()) == TINY


def test_shapes_sorted_probabilities_and_rows_without_raster(graph):
    torch.manual_seed(0)
    model = tiny().eval()
    b = scene_batch(model, graph, [1, 2])
    A, R = b.total_agents, b.rasters.shape[0]
    assert b.rasters.shape[1:] == (len(RASTER_CHANNELS), 64, 64) and 0 < R < A
    with torch.no_grad():
        traj, prob = model.forward_batch(b)
    assert traj.shape == (A, 6, T_FUT, 2) and prob.shape == (A, 6)
    assert torch.isfinite(traj).all() and torch.isfinite(prob).all()
    torch.testing.assert_close(prob.sum(-1), torch.ones(A))
    assert (prob[:, :-1] >= prob[:, 1:]).all()
    # Rows without a raster (non-targets: the ego, agents absent at the last frame): the last
    # position repeated, uniform probabilities.
    none = torch.ones(A, dtype=torch.bool)
    none[b.raster_agent] = False
    assert none.any()
    torch.testing.assert_close(traj[none], b.pose[none, None, None, :2].expand(-1, 6, T_FUT, 2))
    torch.testing.assert_close(prob[none], torch.full((int(none.sum()), 6), 1 / 6))
    # Rasterised rows: six sampled endpoints, each pair farther apart than the MR radius.
    with torch.no_grad():
        ends = sample_endpoints(model.heatmap(b)[1], model.grid, 6)[0]
    d = torch.cdist(ends, ends) + torch.eye(6) * 1e3
    assert (d > 2.0 - 1e-3).all()
    # A batch without rasters at all: every row is a constant.
    empty = dataclasses.replace(b, rasters=None, raster_agent=None)
    with torch.no_grad():
        t2, p2 = model.forward_batch(empty)
    torch.testing.assert_close(t2, b.pose[:, None, None, :2].expand(-1, 6, T_FUT, 2))
    assert model.loss(empty).item() == 0.0


def test_history_features_equal_a_per_target_loop():
    g = torch.Generator().manual_seed(0)
    A, T = 9, 5
    pos = torch.randn(A, T, 2, generator=g) * 10
    mask = torch.rand(A, T, generator=g) > 0.3
    mask[4] = False  # no history: never a neighbour
    pose = torch.cat([torch.randn(A, 2, generator=g) * 10, torch.rand(A, 1, generator=g) * 6], dim=1)
    which = torch.tensor([0, 0, 0, 0, 0, 1, 1, 2, 2])
    rows = torch.tensor([0, 3, 5, 8])
    tgt, oth, ok = history_features(pos, mask, pose, which, rows, 3, 10.0)
    assert tgt.shape == (4, T, 3) and oth.shape == (4, 3, T, 3) and ok.shape == (4, 3)

    def local(p, q):  # p [.., 2] into the frame q (x, y, heading)
        c, s = math.cos(q[2]), math.sin(q[2])
        d = p - q[:2]
        return torch.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], -1)

    for k, r in enumerate(rows.tolist()):
        want = local(pos[r], pose[r]) * mask[r, :, None] / 10.0
        torch.testing.assert_close(tgt[k, :, :2], want, rtol=0, atol=1e-5)
        torch.testing.assert_close(tgt[k, :, 2], mask[r].float())
        cand = [j for j in range(A) if j != r and which[j] == which[r] and mask[j].any()]
        cand.sort(key=lambda j: float(torch.dist(pose[j, :2], pose[r, :2])))
        cand = cand[:3]
        assert ok[k].sum() == len(cand)
        for n, j in enumerate(cand):
            torch.testing.assert_close(oth[k, n, :, :2], local(pos[j], pose[r]) * mask[j, :, None] / 10.0,
                                       rtol=0, atol=1e-5)
            torch.testing.assert_close(oth[k, n, :, 2], mask[j].float())
        assert (oth[k, len(cand):] == 0).all()
    # Frames: to_agent_frame and to_scene_frame are inverses.
    xy = torch.randn(3, 4, 7, 2, generator=g)
    torch.testing.assert_close(to_scene_frame(to_agent_frame(xy, pose[:3]), pose[:3]), xy, rtol=0, atol=1e-5)


def test_a_scene_is_not_influenced_by_another(graph):
    torch.manual_seed(0)
    model = tiny().eval()
    items = [extract_scene_graph(synthetic_scenarios(graph, 1, seed, frame_dt=DT)[0], graph, model.sample_config,
                                 "train") for seed in (3, 4, 5)]
    b0 = collate_scene_graphs(items[:1])
    with torch.no_grad():
        alone = model.forward_batch(b0)
        a = model.forward_batch(collate_scene_graphs([items[0], items[1]]))
        c = model.forward_batch(collate_scene_graphs([items[2], items[0]]))  # scene 0 second: rows shift
    n0, n2 = items[0].num_agents, items[2].num_agents
    for got in (a[0][:n0], c[0][n2:]):
        torch.testing.assert_close(got, alone[0], rtol=0, atol=1e-4)
    torch.testing.assert_close(c[1][n2:], alone[1], rtol=0, atol=1e-5)
    assert (a[0][n0:] - c[0][:n2][: a[0].shape[0] - n0]).abs().max() > 1e-2  # the other scenes differ


def test_every_block_is_wired_and_neighbours_matter(graph):
    torch.manual_seed(0)
    model = tiny()
    b = scene_batch(model, graph, [6])
    model.loss(b).backward()
    for name, block in model.net.named_children():
        assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in block.parameters()), name
    # The interaction vector reads the neighbours' histories (attention), the heatmap the raster,
    # and the completion model the endpoint (in training mode: an untrained network's BatchNorm
    # running statistics would shrink every signal to its biases).
    rows = b.raster_agent
    feats = history_features(b.positions, b.history_mask, b.pose, b.agent_batch, rows, 20, 10.0)
    with torch.no_grad():
        base = model.heatmap(b)[1]
        moved = b.positions.clone()
        first = rows[0].item()
        other = [j for j in range(b.total_agents) if j != first and b.agent_batch[j] == b.agent_batch[first]
                 and b.history_mask[j].any()]
        moved[other[0]] += 3.0
        f2 = history_features(moved, b.history_mask, b.pose, b.agent_batch, rows, 20, 10.0)
        assert (model.net.interaction(*f2)[0] - model.net.interaction(*feats)[0]).abs().max() > 1e-5
        blank = model.heatmap(dataclasses.replace(b, rasters=torch.zeros_like(b.rasters)))[1]
        assert (blank - base).abs().max() > 1e-4
        tgt = feats[0]
        e = torch.zeros(rows.shape[0], 2, 2)
        e[:, 1, 0] = 20.0
        tr = model.net.completion(tgt, e)
        assert (tr[:, 1] - tr[:, 0]).abs().max() > 1e-3


def test_inference_in_chunks_equals_one_pass():
    # On a CPU in eval mode the CNNs take CPU_CHUNK rasters at a time: the same numbers as one pass.
    torch.manual_seed(0)
    net = HOMENet(encoder_channels=(8, 8), decoder_channels=(8, 8, 8), history_channels=8, history_hidden=8,
                  heads=2, interaction_dim=8, completion_hidden=(8,)).eval()
    g = torch.Generator().manual_seed(0)
    R = 3 * CPU_CHUNK + 1
    x, t = torch.rand(R, 8, 16, 16, generator=g), torch.rand(R, T_OBS, 3, generator=g)
    o, v = torch.rand(R, 5, T_OBS, 3, generator=g), torch.rand(R, 5, generator=g) > 0.3
    with torch.no_grad():
        whole = net.heatmap(x, t, o, v)
        each = torch.cat([net.heatmap(x[i:i + 1], t[i:i + 1], o[i:i + 1], v[i:i + 1]) for i in range(R)])
    assert whole.shape == (R, 16, 16)
    torch.testing.assert_close(whole, each, rtol=0, atol=1e-5)


# --- the loss -----------------------------------------------------------------------------------------
def test_focal_loss_and_gaussian_target_match_a_hand_computation():
    # Two pixels: a positive (Y = 1, P = 0.5) and a negative (Y = 0.5, P = 0.75).
    logits = torch.tensor([[[0.0, math.log(3.0)]]])
    y = torch.tensor([[[1.0, 0.5]]])
    pos = (1 - 0.5) ** 2 * math.log(0.5)
    neg = (0.5 - 0.75) ** 2 * (1 - 0.5) ** 4 * math.log(1 - 0.75)
    assert focal_loss(logits, y).item() == pytest.approx(-(pos + neg), rel=1e-6)
    # Other exponents (alpha on |Y - P|, beta on 1 - Y).
    neg3 = abs(0.5 - 0.75) ** 3 * (1 - 0.5) ** 1 * math.log(0.25)
    assert focal_loss(logits, y, alpha=3.0, beta=1.0).item() == pytest.approx(-(0.5 ** 3 * math.log(0.5) + neg3),
                                                                               rel=1e-6)
    # Summed over each heatmap's pixels, averaged over heatmaps.
    two = torch.cat([logits, torch.zeros(1, 1, 2)]), torch.cat([y, torch.zeros(1, 1, 2)])
    zero_term = 2 * 0.5 ** 2 * math.log(0.5)  # Y = 0, P = 0.5 at both pixels
    assert focal_loss(*two).item() == pytest.approx(-(pos + neg + zero_term) / 2, rel=1e-6)
    # The target: the pixel nearest the endpoint holds 1, the others exp(-d^2 / (2 sigma^2)).
    g = gaussian_target(torch.tensor([[1.2, 2.6]]), 4, sigma_px=1.5)[0]
    assert g.shape == (4, 4) and g[1, 3] == 1.0 and (g < 1).sum() == 15
    assert g[3, 0].item() == pytest.approx(math.exp(-(2 ** 2 + 3 ** 2) / (2 * 1.5 ** 2)), rel=1e-6)
    # An endpoint outside the image: no pixel at 1 (no positive), the loss is all negatives.
    out = gaussian_target(torch.tensor([[-3.0, 1.0]]), 4, sigma_px=1.5)
    assert out.max() < 1 and out.max().item() == pytest.approx(math.exp(-9 / 4.5), rel=1e-6)
    # A perfect prediction of the positive and zero elsewhere costs almost nothing.
    t = gaussian_target(torch.tensor([[2.0, 2.0]]), 5, 1.0)
    good = torch.where(t >= 1, torch.tensor(20.0), torch.tensor(-20.0))
    assert focal_loss(good, t).item() < 1e-6 < focal_loss(-good, t).item()


# --- the samplers -------------------------------------------------------------------------------------
def blobs(size: int, centres, heights, sigma: float = 1.5) -> torch.Tensor:
    i = torch.arange(size, dtype=torch.float32)
    h = torch.zeros(size, size)
    for (r, c), a in zip(centres, heights):
        h += a * torch.exp(-((i[:, None] - r) ** 2 + (i[None, :] - c) ** 2) / (2 * sigma ** 2))
    return h


def greedy_by_brute_force(heat: torch.Tensor, k: int, radius: float):
    """The greedy coverage recomputed from scratch after every pick."""
    H, W = heat.shape
    h = heat.double().clone()
    banned = torch.zeros(H, W, dtype=torch.bool)
    ii, jj = torch.meshgrid(torch.arange(H), torch.arange(W), indexing="ij")
    picks, masses = [], []
    for _ in range(k):
        cover = torch.zeros(H, W, dtype=torch.float64)
        for i in range(H):
            for j in range(W):
                cover[i, j] = h[((ii - i) ** 2 + (jj - j) ** 2) <= radius ** 2].sum()
        cover[banned] = -1
        f = int(cover.argmax())
        pi, pj = divmod(f, W)
        picks.append((pi, pj))
        masses.append(float(cover[pi, pj]))
        inside = ((ii - pi) ** 2 + (jj - pj) ** 2) <= radius ** 2
        h[inside] = 0
        banned |= inside
    return picks, masses


def test_mr_sampler_picks_the_peaks_and_never_a_window_twice():
    centres, heights = [(6, 20), (25, 8), (15, 15)], [1.0, 0.8, 0.5]
    heat = torch.stack([blobs(32, centres, heights), blobs(32, centres[::-1], heights)])
    rc, mass = sample_mr(heat, 6, radius_px=4.0)
    assert rc.shape == (2, 6, 2) and mass.shape == (2, 6)
    assert [tuple(p) for p in rc[0, :3].tolist()] == centres
    assert [tuple(p) for p in rc[1, :3].tolist()] == centres[::-1]
    assert (mass[:, :-1] >= mass[:, 1:] - 1e-6).all()  # greedy coverage gains only fall
    d = torch.cdist(rc.double(), rc.double()) + torch.eye(6) * 1e3
    assert (d > 4.0).all()  # no pick within the radius of another: never the same window twice
    # The windowed updates equal the from-scratch greedy, on a rough random heatmap.
    g = torch.Generator().manual_seed(1)
    rough = torch.rand(1, 20, 24, generator=g) ** 6
    for radius in (0.6, 1.0, 2.5):  # 0.6: a one-pixel disc
        picks, masses = greedy_by_brute_force(rough[0], 6, radius)
        rc, mass = sample_mr(rough, 6, radius)
        assert [tuple(p) for p in rc[0].tolist()] == picks
        np.testing.assert_allclose(mass[0].numpy(), masses, rtol=1e-5, atol=1e-6)
    # disc_sum is the sum over the disc (zero outside the image).
    s = disc_sum(rough.double(), 2.5)
    ii, jj = torch.meshgrid(torch.arange(20), torch.arange(24), indexing="ij")
    assert s[0, 0, 5].item() == pytest.approx(rough[0][((ii - 0) ** 2 + (jj - 5) ** 2) <= 6.25].sum().item(), rel=1e-6)
    # A flat heatmap still gives K distinct windows; an empty one, uniform probabilities.
    cfg = RasterConfig(size=16, resolution=1.0)
    ends, prob = sample_endpoints(torch.full((1, 16, 16), -50.0), cfg, 6)
    assert (torch.cdist(ends[0], ends[0]) + torch.eye(6) * 1e3 > 2.0).all()
    torch.testing.assert_close(prob.sum(-1), torch.ones(1))
    ends, prob = sample_endpoints(torch.full((1, 16, 16), -math.inf), cfg, 6)
    assert (torch.cdist(ends[0], ends[0]) + torch.eye(6) * 1e3 > 2.0).all()
    torch.testing.assert_close(prob, torch.full((1, 6), 1 / 6))


def test_endpoints_and_probabilities_come_from_the_heatmap_mass():
    cfg = RasterConfig(size=32, resolution=0.5)
    heat = blobs(32, [(6, 20), (25, 8)], [0.9, 0.3], sigma=1.0)[None].clamp(1e-6, 1 - 1e-6)
    logits = torch.log(heat) - torch.log1p(-heat)
    ends, prob = sample_endpoints(logits, cfg, 6)
    torch.testing.assert_close(ends[0, 0], pixel_to_frame(torch.tensor([6.0, 20.0]), cfg))
    torch.testing.assert_close(ends[0, 1], pixel_to_frame(torch.tensor([25.0, 8.0]), cfg))
    assert prob[0, 0] / prob[0, 1] == pytest.approx(3.0, rel=0.05)  # the blobs' masses
    assert prob[0, 2:].sum() < 0.05 and (prob[:, :-1] >= prob[:, 1:]).all()


def fde_pts(heat, points, grid):
    return refine_fde(heat, points, grid, iters=10)[0]


def test_fde_sampler_lowers_the_expected_endpoint_error():
    # One blob wider than the MR disc: the six MR windows tile it, and the iterations move them to
    # lower the heat-weighted distance from a pixel to its nearest endpoint (the expected minFDE),
    # at every iteration.
    cfg = RasterConfig(size=40, resolution=0.5)
    heat = (blobs(40, [(15.5, 20.5)], [1.0], sigma=3.0)[None] * 0.9).clamp(1e-6, 1 - 1e-6)
    logits = torch.log(heat) - torch.log1p(-heat)
    i, j = torch.meshgrid(torch.arange(40), torch.arange(40), indexing="ij")
    grid = pixel_to_frame(torch.stack([i, j], -1).reshape(-1, 2).float(), cfg)
    w = heat.flatten(1) / heat.sum()

    def expected_fde(ends):
        return float((w[0] * torch.cdist(grid, ends[0]).min(dim=1).values).sum())

    mr, p_mr = sample_endpoints(logits, cfg, 6, SamplerConfig("mr"))
    fde, p_fde = sample_endpoints(logits, cfg, 6, SamplerConfig("fde", fde_iters=10))
    assert expected_fde(fde) < 0.9 * expected_fde(mr)
    torch.testing.assert_close(p_fde.sum(-1), torch.ones(1))
    assert (p_fde[:, :-1] >= p_fde[:, 1:]).all()
    errs = [expected_fde(refine_fde(heat, mr, grid, n)[0]) for n in range(8)]
    assert all(b <= a + 1e-6 for a, b in zip(errs, errs[1:]))
    # Only the hottest pixels: almost the same endpoints.
    few = refine_fde(heat, mr, grid, iters=10, max_pixels=600)[0]
    assert (few - fde_pts(heat, mr, grid)).norm(dim=-1).max() < 0.25
    # With no iteration the points stay, with their Voronoi shares of the mass.
    same, share = refine_fde(heat, mr, grid, iters=0)
    torch.testing.assert_close(same, mr)
    torch.testing.assert_close(share.sum(-1), torch.ones(1))


def test_pixel_and_frame_round_trip_of_endpoints():
    cfg = RasterConfig(size=224, resolution=0.5, ahead=10.0)
    g = torch.Generator().manual_seed(0)
    xy = (torch.rand(50, 2, generator=g) - 0.5) * 100 + torch.tensor([10.0, 0.0])
    rc = frame_to_pixel(xy, cfg)
    torch.testing.assert_close(pixel_to_frame(rc, cfg), xy, rtol=0, atol=1e-4)
    # The Gaussian's peak pixel decodes to within half a pixel diagonal of the endpoint.
    peak = gaussian_target(rc, 224, 2.0).flatten(1).argmax(1)
    back = pixel_to_frame(torch.stack([peak // 224, peak % 224], -1).float(), cfg)
    assert (back - xy).norm(dim=-1).max() <= 0.5 * math.sqrt(0.5) + 1e-5
    # A heatmap decoded at stride 4: its pixel centres are the centres of the raster's 4 x 4 blocks.
    coarse = heatmap_config(cfg, 4)
    assert (coarse.size, coarse.resolution, coarse.ahead) == (56, 2.0, 10.0)
    block = pixel_to_frame(torch.tensor([[4 * 3 + 1.5, 4 * 7 + 1.5]]), cfg)
    torch.testing.assert_close(pixel_to_frame(torch.tensor([[3.0, 7.0]]), coarse), block)
    # The pixel convention of the rasters module: +x to the right of the agent, +y up.
    c0 = frame_to_pixel(torch.tensor([10.0, 0.0]), cfg)
    assert c0.tolist() == [111.5, 111.5]
    assert frame_to_pixel(torch.tensor([11.0, 1.0]), cfg).tolist() == [109.5, 113.5]


def test_tiny_network_overfits_a_fixed_batch(graph):
    torch.manual_seed(0)
    model = tiny()
    b = scene_batch(model, graph, [3], n=2)
    targets = torch.zeros(b.total_agents, dtype=torch.bool)
    targets[b.raster_agent] = True
    targets &= b.future_mask[:, -1]
    assert targets.sum() >= 10
    opt = torch.optim.Adam(model.parameters(), lr=5e-3)

    def min_ade() -> float:
        with torch.no_grad():
            traj, prob = model.forward_batch(b)
        return agent_frame_metrics(traj[targets], prob[targets], b.future[targets],
                                   b.future_mask[targets])["minADE@6"].mean().item()

    start, t0 = min_ade(), time.perf_counter()
    for _ in range(100):
        loss = model.loss(b)
        opt.zero_grad()
        loss.backward()
        opt.step()
    end = min_ade()
    print(f"\ntiny HOME ({count_parameters(model):,} parameters): minADE@6 {start:.2f} -> {end:.2f} m in 100 steps, "
          f"{time.perf_counter() - t0:.1f} s")
    assert end < start / 5


# --- the Predictor and the training glue (wm_bench.models.home) ------------------------------------
@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return write_store(tmp_path_factory.mktemp("store"))


def test_configs_build_the_published_and_the_tiny_model():
    big = build_predictor(model_config("home"), frame_dt=0.3, obs_len=20, fut_len=30)
    small = build_predictor(model_config("home_tiny"), frame_dt=0.3, obs_len=20, fut_len=30)
    assert isinstance(big, HOME) and isinstance(big, Predictor) and big.kind == "learned"
    assert count_parameters(big) == PUBLISHED and count_parameters(small) == TINY
    assert (small.name, small.num_modes, small.obs_len, small.fut_len) == ("home", 6, 20, 30)
    sc = big.sample_config
    assert (sc.raster_size, sc.raster_resolution, sc.raster_ahead, sc.raster_max) == (224, 0.5, 0.0, 2)
    assert sc.lane_radius == 0.0 and not sc.lane_nodes
    assert big.grid.size == 224 and small.grid.size == 64 and big.sampler.kind == "mr"
    assert build_predictor(model_config("home_tiny", "model.sampler=fde"), frame_dt=0.3).sampler.kind == "fde"
    # home_small.yaml (the same 112 m square at 1 m/px, one conv per stage, half the widths, the heatmap
    # at 2 m/px): about 0.11 s per 21-agent scene on one CPU thread. It is home.yaml with FAST's overrides.
    for fast in (build_predictor(model_config("home_small"), frame_dt=0.1),
                 build_predictor(model_config("home", *FAST), frame_dt=0.1)):
        assert count_parameters(fast) == 718_189 and fast.sample_config.raster_size == 112
        assert (fast.grid.size, fast.grid.resolution) == (56, 2.0)
        assert (fast.sample_config.raster_resolution, fast.sample_config.raster_max) == (1.0, 2)


def test_predict_is_world_frame_sorted_and_scenes_are_independent(store):
    torch.manual_seed(0)
    model = tiny(sampler="fde").eval()
    obs, pred = check_scene_prediction(model, store, prob_rtol=1e-6, sorted_tol=0.0)
    # Every row with history has a raster in prediction ("eval_all"): its endpoints differ.
    has = (obs.valid & obs.agent_mask[..., None]).any(-1)
    ends = pred.trajectories[..., -1, :][has]  # [B, K, 2]
    assert (np.ptp(ends, axis=1).max(axis=-1) > 1.0).all()


def test_tiny_config_overfits_four_scenarios(tmp_path):
    torch.manual_seed(0)
    cfg, module, ds, b = four_scenario_batch("home_tiny", tmp_path)
    model, opt = module.model, module.configure_optimizers()
    targets = torch.zeros(b.total_agents, dtype=torch.bool)
    targets[b.raster_agent] = True
    targets &= b.future_mask[:, -1]
    assert len(ds) == 4 and targets.sum() >= 16 and b.rasters.shape[1:] == (8, 64, 64)
    assert (np.bincount(b.agent_batch[b.raster_agent].numpy()) <= 8).all()  # raster_max per scene

    start, end = overfit("home_tiny", model, opt, b, targets, 100)
    assert end < start / 5


def test_train_py_trains_checkpoints_and_the_checkpoint_predicts(store, tmp_path):
    check_train_py_round_trip("home_tiny", store, tmp_path)
