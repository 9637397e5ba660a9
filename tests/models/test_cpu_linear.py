"""wm_bench.models.cpu_linear: oneDNN's float32 products at CPU inference, torch's elsewhere."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

import wm_bench.models.cpu_linear as cl
from wm_bench.errors import ValidationError
from wm_bench.models.cpu_linear import MIN_WORK, Dense, linear, onednn_applies, row_bucket

needs_onednn = pytest.mark.skipif(cl._OP is None, reason="this torch build has no oneDNN linear")


@pytest.fixture
def spy(monkeypatch):
    """Counts the calls that reach oneDNN (the routing enabled where the build has the op, whatever
    the environment says)."""
    calls = []
    op = cl._OP

    def counted(*args):
        calls.append(tuple(args[0].shape))
        return op(*args)

    monkeypatch.setattr(cl, "_OP", counted)
    monkeypatch.setattr(cl, "ENABLED", op is not None)
    return calls


def test_row_bucket_pads_by_at_most_an_eighth_with_eight_sizes_an_octave():
    sizes = [row_bucket(r) for r in range(1, 5000)]
    assert all(r <= b <= max(r, 16) * 1.125 for r, b in zip(range(1, 5000), sizes))
    assert sizes == sorted(sizes)  # monotone: a larger input never computes fewer rows
    assert len({row_bucket(r) for r in range(1025, 2049)}) == 8  # 1152, 1280, ..., 2048
    assert row_bucket(800) == 832 and row_bucket(832) == 832 and row_bucket(16) == 16


@needs_onednn
@pytest.mark.parametrize("rows", [800, 801, 832, 1000, 3])  # 832: a bucket, no padding
def test_linear_matches_torch_on_strided_weights_and_padded_rows(spy, rows):
    g = torch.Generator().manual_seed(0)
    wide = torch.randn(128, 3 * 128, generator=g)
    w = wide[:, 128:256]  # a column block: a strided view, as LaneGCN's Att passes
    x = torch.randn(rows, 128, generator=g)
    b = torch.randn(128, generator=g)
    with torch.inference_mode():
        got = linear(x, w, b)
    want = F.linear(x, w, b)
    assert got.shape == (rows, 128) and got.is_contiguous()
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-4)
    assert len(spy) == (1 if rows * 128 * 128 >= MIN_WORK else 0)
    if spy:
        assert spy[0] == (row_bucket(rows), 128)  # padded to its bucket


@needs_onednn
def test_linear_keeps_leading_dimensions(spy):
    x = torch.randn(4, 300, 64)
    w = torch.randn(96, 64)
    with torch.no_grad():
        got = linear(x, w)
    assert got.shape == (4, 300, 96) and len(spy) == 1
    torch.testing.assert_close(got, x @ w.t(), rtol=1e-5, atol=1e-4)


@needs_onednn
def test_padding_rows_never_reach_the_result(spy):
    """833 rows are padded with zeros to 896; the same rows followed by 63 rows of NaN (896, no
    padding) run the same kernel: the first 833 rows agree bit for bit and hold no NaN."""
    x = torch.randn(833, 128)
    w = torch.randn(256, 128)
    with torch.inference_mode():
        padded = linear(x, w)
        junk = linear(torch.cat([x, torch.full((63, 128), float("nan"))]), w)
    assert spy == [(896, 128), (896, 128)]
    assert not padded.isnan().any()
    torch.testing.assert_close(padded, junk[:833], rtol=0, atol=0)


def test_training_small_products_and_other_dtypes_stay_on_torch(spy):
    x = torch.randn(800, 128)
    w = torch.randn(128, 128)
    assert not onednn_applies(x, w)  # grad mode is on
    with torch.no_grad():
        assert not onednn_applies(x[:8], w)  # 8 x 128 x 128 < MIN_WORK
        assert not onednn_applies(x, w[0])  # a 1-D weight: F.linear's case
        assert not onednn_applies(x.double(), w.double())
        with torch.autocast("cpu", dtype=torch.bfloat16):
            assert not onednn_applies(x, w)
    layer = Dense(128, 128)
    layer(x).square().sum().backward()  # autograd through torch's F.linear
    assert layer.weight.grad is not None and not spy


@needs_onednn
def test_enabled_where_it_applies(spy):
    x, w = torch.randn(800, 128), torch.randn(128, 128)
    with torch.no_grad():
        assert onednn_applies(x, w)
    with torch.inference_mode():
        assert onednn_applies(x, w)
        Dense(128, 128)(x)
    assert spy == [(832, 128)]  # the module's forward took oneDNN


def test_the_environment_switch_and_the_default_by_cpu():
    for cpu in ("AVX2", "AVX512", "DEFAULT"):
        assert cl.enabled_by({"WM_BENCH_ONEDNN_LINEAR": "1"}, cpu)
        assert not cl.enabled_by({"WM_BENCH_ONEDNN_LINEAR": "0"}, cpu)
        assert not cl.enabled_by({"WM_BENCH_ONEDNN_LINEAR": " 0 "}, cpu)
    # by default only with AVX-512, where oneDNN's kernel beat MKL; on AVX2 it lost (module doc)
    assert cl.enabled_by({}, "AVX512") and cl.enabled_by({"WM_BENCH_ONEDNN_LINEAR": "auto"}, "AVX512")
    assert not cl.enabled_by({}, "AVX2") and not cl.enabled_by({"WM_BENCH_ONEDNN_LINEAR": "Auto"}, "AVX2")
    assert not cl.enabled_by({}, "DEFAULT") and not cl.enabled_by({}, "VSX")
    with pytest.raises(ValidationError, match=r"environment: WM_BENCH_ONEDNN_LINEAR='yes' \(expected 0 "):
        cl.enabled_by({"WM_BENCH_ONEDNN_LINEAR": "yes"}, "AVX512")


def test_disabled_routing_stays_on_torch(spy, monkeypatch):
    monkeypatch.setattr(cl, "ENABLED", False)
    with torch.inference_mode():
        linear(torch.randn(800, 128), torch.randn(128, 128))
    assert not spy


@needs_onednn
def test_a_width_mismatch_names_both_shapes(spy):
    with torch.inference_mode(), pytest.raises(ValueError, match=r"\(800, 128\).*\(64, 96\)"):
        linear(torch.randn(800, 128), torch.randn(64, 96))


def test_dense_loads_a_linear_state_dict_and_computes_the_same(spy):
    ref = torch.nn.Linear(128, 64)
    dense = Dense(128, 64)
    dense.load_state_dict(ref.state_dict())
    x = torch.randn(500, 128)
    with torch.inference_mode():
        torch.testing.assert_close(dense(x), ref(x), rtol=1e-5, atol=1e-4)
    assert isinstance(dense, torch.nn.Linear)  # init rules written for nn.Linear still apply
    assert len(spy) == (1 if cl._OP is not None else 0)  # the comparison ran oneDNN against MKL


@needs_onednn
@pytest.mark.parametrize("name", ["lanegcn", "hivt64", "dsp_2m"])
def test_a_model_predicts_the_same_routed_or_not(spy, monkeypatch, name):
    """The models' products reach oneDNN when routed (on AVX2 hosts they are not by default, so
    only this keeps the routed path tested there) and predict the same positions either way."""
    from tests.models._scene_models import model_config
    from wm_bench.models.profile import build_for_timing, scene_observation

    torch.manual_seed(0)
    model, _ = build_for_timing(model_config(name), ckpt=None)
    obs = scene_observation(21, model.obs_len, model.fut_len, model.frame_dt, seed=0)
    routed = model.predict(obs).trajectories
    assert spy, "no product reached oneDNN"
    monkeypatch.setattr(cl, "ENABLED", False)
    calls = len(spy)
    plain = model.predict(obs).trajectories
    assert len(spy) == calls
    np.testing.assert_allclose(routed, plain, rtol=0, atol=1e-3)
