"""The numba row norm against torch's ops: same values within float32 ulps, row-invariant, and only
where autograd is off."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from wm_bench.models.lanegcn_net import GroupNorm1
from wm_bench.models.norm_kernels import fast_rows, layer_norm_rows


def _torch(y, w, b, relu, res):
    out = F.layer_norm(y, (y.shape[1],), w, b, 1e-5)
    out = out if res is None else out + res
    return F.relu(out) if relu else out


@pytest.mark.parametrize("C", [32, 128, 7])
@pytest.mark.parametrize("relu", [False, True])
@pytest.mark.parametrize("with_res", [False, True])
def test_the_kernel_matches_torch(C, relu, with_res):
    g = torch.Generator().manual_seed(C)
    y = torch.randn(301, C, generator=g) * 4 + 3
    w, b = torch.randn(C, generator=g), torch.randn(C, generator=g)
    res = torch.randn(301, C, generator=g) if with_res else None
    with torch.no_grad():
        assert fast_rows(y, res)
        got = layer_norm_rows(y, w, b, 1e-5, relu, res)
    want = _torch(y, w, b, relu, res)
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)
    if relu:
        assert bool((got >= 0).all())


def test_a_row_does_not_depend_on_the_rows_beside_it():
    g = torch.Generator().manual_seed(1)
    y, w, b = torch.randn(500, 32, generator=g), torch.randn(32, generator=g), torch.randn(32, generator=g)
    with torch.no_grad():
        whole = layer_norm_rows(y, w, b, 1e-5, True)
        some = layer_norm_rows(y[123:130].clone(), w, b, 1e-5, True)
    assert torch.equal(whole[123:130], some)


def test_autograd_and_other_dtypes_keep_torch():
    norm = GroupNorm1(16)
    y = torch.randn(9, 16, requires_grad=True)
    assert not fast_rows(y)  # grad enabled
    out = norm.rows(y, relu=True, residual=torch.ones(9, 16))
    out.sum().backward()
    assert y.grad is not None and norm.weight.grad is not None
    with torch.no_grad():
        assert not fast_rows(y.double()) and not fast_rows(y[None])
        wide = GroupNorm1(16).double()
        torch.testing.assert_close(wide.rows(y.double()), F.layer_norm(y.double(), (16,), wide.weight, wide.bias,
                                                                       wide.eps))


def test_a_residual_of_another_shape_is_an_error():
    with torch.no_grad(), pytest.raises(ValueError, match="residual"):
        layer_norm_rows(torch.randn(4, 8), torch.ones(8), torch.zeros(8), 1e-5, residual=torch.randn(4, 9))
