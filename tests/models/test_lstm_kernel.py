"""The LSTM's inference kernel against torch's forward, and the row invariance the search relies on."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from wm_bench.models import lstm_kernel as lk
from wm_bench.models.lstm import LSTMPredictor
from wm_bench.models.slstm import SocialFeaturesLSTM


def _model(cls, seed=0):
    torch.manual_seed(seed)
    m = cls(0.3)
    for p in m.parameters():  # weights of trained size (default init is too small to saturate a gate)
        p.data.normal_(0.0, 0.4)
    return m.eval()


def _inputs(F, R=37, K=6, T=20, seed=1):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(R, T, F, generator=g) * 2, torch.randn(R, K, 8, generator=g)


@pytest.mark.parametrize("cls, F", [(LSTMPredictor, 2), (SocialFeaturesLSTM, 5)])
@pytest.mark.parametrize("steps", [1, 7, 30])
def test_kernel_equals_torchs_rollout_to_float32_rounding(cls, F, steps):
    m = _model(cls)
    x, noise = _inputs(F)
    with torch.inference_mode():
        ref = m.rollout(x, noise, steps).numpy()
    out = lk.rollout(lk.kernel_weights(m), x.numpy(), noise.numpy(), steps)
    assert out.shape == ref.shape == (37, 6, steps, 2) and out.dtype == np.float32
    np.testing.assert_allclose(out, ref, rtol=0, atol=5e-6 * max(1.0, np.abs(ref).max()))
    assert not np.array_equal(out, np.zeros_like(out))


def test_tanh_and_sigmoid_are_within_a_few_ulps_of_libm():
    x = np.linspace(-12, 12, 200_001, dtype=np.float32)
    t = np.array([lk.tanh32(v) for v in x[::97]], np.float32)
    s = np.array([lk.sigmoid32(v) for v in x[::97]], np.float32)
    np.testing.assert_allclose(t, np.tanh(x[::97].astype(np.float64)), rtol=0, atol=4e-7)
    np.testing.assert_allclose(s, 1 / (1 + np.exp(-x[::97].astype(np.float64))), rtol=0, atol=4e-7)
    assert lk.tanh32(np.float32(30.0)) == 1.0 and lk.tanh32(np.float32(-30.0)) == -1.0


def test_a_rows_output_does_not_depend_on_its_neighbours_or_the_modes_decoded():
    """What lets DESPOT decode the top mode alone and equal `predict`'s top mode bit for bit: any
    subset of rows, anywhere in the call, with fewer modes, gives the same bits."""
    m = _model(SocialFeaturesLSTM, seed=3)
    x, noise = _inputs(5, R=53)
    W = lk.kernel_weights(m)
    full = lk.rollout(W, x.numpy(), noise.numpy(), 4)
    for rows in (slice(0, 1), slice(5, 22), slice(17, 53), [40, 3, 3, 9]):
        for modes in (1, 2, 6):
            part = lk.rollout(W, x.numpy()[rows], noise.numpy()[rows], 4, modes)
            assert part.tobytes() == full[rows][:, :modes].tobytes()
    # Two steps are the first two of thirty.
    assert lk.rollout(W, x.numpy(), noise.numpy(), 2).tobytes() == full[:, :, :2].tobytes()


def test_weights_follow_the_parameters():
    """An optimiser step or a loaded state dict changes what `predict` decodes."""
    m = _model(LSTMPredictor)
    x, noise = _inputs(2, R=5)
    before = m.decode(x.numpy().astype(np.float64), noise.numpy(), 3)
    assert m.kernel_weights() is m.kernel_weights()  # cached while nothing changes
    with torch.no_grad():
        m.head.bias.add_(1.0)
    after = m.decode(x.numpy().astype(np.float64), noise.numpy(), 3)
    assert not np.array_equal(before, after)
    other = _model(LSTMPredictor, seed=9)
    m.load_state_dict(other.state_dict())
    np.testing.assert_array_equal(m.decode(x.numpy().astype(np.float64), noise.numpy(), 3),
                                  other.decode(x.numpy().astype(np.float64), noise.numpy(), 3))


def test_bad_shapes_are_named():
    W = lk.kernel_weights(_model(LSTMPredictor))
    x, noise = _inputs(2, R=4)
    with pytest.raises(ValueError, match="features 2"):
        lk.rollout(W, np.zeros((4, 20, 5), np.float32), noise.numpy(), 1)
    with pytest.raises(ValueError, match="modes 7"):
        lk.rollout(W, x.numpy(), noise.numpy(), 1, 7)
    with pytest.raises(ValueError, match="noise size 3"):
        lk.rollout(W, x.numpy(), np.zeros((4, 6, 3), np.float32), 1)
    assert lk.rollout(W, x.numpy()[:0], noise.numpy()[:0], 1).shape == (0, 6, 1, 2)
