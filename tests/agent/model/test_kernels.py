"""TwoScaleRBFKernel: docs/method.md §5 eq. 29, 8 hyperparameters per output."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from agent.model.kernels import (
    TREND_LENGTHSCALE,
    VALLEY_LENGTHSCALE,
    TwoScaleRBFKernel,
    hyperparameter_count,
)


@pytest.mark.parametrize("batch_shape", [torch.Size([]), torch.Size([2])])
def test_eight_hyperparameters_per_output(batch_shape: torch.Size) -> None:
    kernel = TwoScaleRBFKernel(ard_num_dims=3, batch_shape=batch_shape)
    assert hyperparameter_count(kernel) == 8
    n_outputs = max(1, batch_shape.numel())
    assert sum(p.numel() for p in kernel.parameters()) == 8 * n_outputs
    # 2 length-scale vectors (3 each) and 2 amplitudes, each with its own prior
    assert kernel.trend.base_kernel.lengthscale.shape == (*batch_shape, 1, 3)
    assert kernel.valley.outputscale.shape == batch_shape
    assert len(list(kernel.named_priors())) == 4


def _kernel(
    trend: list[float], trend_scale: float, valley: list[float], valley_scale: float
) -> TwoScaleRBFKernel:
    """A float64 kernel with these length-scales (unit cube) and output scales."""
    kernel = TwoScaleRBFKernel(ard_num_dims=3).double()
    kernel.trend.base_kernel.lengthscale = torch.tensor([trend], dtype=torch.float64)
    kernel.valley.base_kernel.lengthscale = torch.tensor([valley], dtype=torch.float64)
    kernel.trend.outputscale = torch.tensor(trend_scale, dtype=torch.float64)
    kernel.valley.outputscale = torch.tensor(valley_scale, dtype=torch.float64)
    return kernel


def test_matches_equation_29() -> None:
    torch.manual_seed(0)
    kernel = _kernel([0.9, 1.3, 2.0], 1.7, [0.1, 0.2, 0.3], 0.3)
    x1, x2 = torch.rand(4, 3, dtype=torch.float64), torch.rand(5, 3, dtype=torch.float64)

    def rbf(ell: np.ndarray) -> np.ndarray:
        d = (x1.numpy()[:, None, :] - x2.numpy()[None, :, :]) / ell
        return np.exp(-0.5 * (d**2).sum(-1))

    expected = 1.7 * rbf(np.array([0.9, 1.3, 2.0])) + 0.3 * rbf(np.array([0.1, 0.2, 0.3]))
    with torch.no_grad():
        np.testing.assert_allclose(kernel(x1, x2).to_dense().numpy(), expected, rtol=1e-12)
        np.testing.assert_allclose(
            kernel(x1, x1, diag=True).numpy(), kernel(x1).to_dense().diagonal().numpy()
        )


def test_frozen_covariance_is_the_kernel_and_its_input_gradient() -> None:
    torch.manual_seed(1)
    kernel = _kernel([0.7, 1.1, 2.4], 1.2, [0.05, 0.3, 0.15], 0.45)
    covariance = kernel.frozen()
    x1 = torch.rand(6, 3, dtype=torch.float64, requires_grad=True)
    x2 = torch.rand(9, 3, dtype=torch.float64)
    got, want = covariance(x1, x2), kernel(x1, x2).to_dense()
    # gpytorch's operations in its order: the same bits, so a gradient search takes the same path.
    np.testing.assert_array_equal(got.detach().numpy(), want.detach().numpy())
    weights = torch.rand(6, 9, dtype=torch.float64)
    (grad_got,) = torch.autograd.grad((got * weights).sum(), x1)
    (grad_want,) = torch.autograd.grad((want * weights).sum(), x1)
    np.testing.assert_array_equal(grad_got.numpy(), grad_want.numpy())
    # Frozen: a later change of the hyperparameters does not reach it.
    kernel.valley.outputscale = torch.tensor(2.0, dtype=torch.float64)
    np.testing.assert_allclose(covariance(x1, x2).detach().numpy(), got.detach().numpy(), rtol=0)
    with pytest.raises(ValueError, match="batch"):
        TwoScaleRBFKernel(ard_num_dims=3, batch_shape=torch.Size([2])).frozen()


def test_initial_scales_separate_trend_from_valleys() -> None:
    kernel = TwoScaleRBFKernel(ard_num_dims=3)
    trend = kernel.trend.base_kernel.lengthscale.detach()
    valley = kernel.valley.base_kernel.lengthscale.detach()
    assert torch.allclose(trend, torch.full_like(trend, TREND_LENGTHSCALE))
    assert torch.allclose(valley, torch.full_like(valley, VALLEY_LENGTHSCALE))
    assert kernel.trend.outputscale.item() > kernel.valley.outputscale.item()


def test_batch_indexing_keeps_both_terms() -> None:
    kernel = TwoScaleRBFKernel(ard_num_dims=3, batch_shape=torch.Size([2]))
    single = kernel[1]
    assert single.batch_shape == torch.Size([])
    assert hyperparameter_count(single) == 8
    assert single(torch.rand(6, 3)).shape == (6, 6)


@pytest.mark.parametrize(
    "kwargs",
    [{"ard_num_dims": 0}, {"ard_num_dims": 3, "trend_lengthscale": 0.1},
     {"ard_num_dims": 3, "valley_lengthscale": 0.9}],
)
def test_bad_arguments_raise(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        TwoScaleRBFKernel(**kwargs)
