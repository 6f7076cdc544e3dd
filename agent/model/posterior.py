"""Independent normal outputs at each point: the one-point posterior's draws without gpytorch.

A search's posterior at ``q = 1`` (every point alone) is, per point and output, a normal
distribution ``N(μ, σ²)`` independent of every other, and a draw from base samples ``ε`` is
``μ + σ·ε``. BoTorch's ``GPyTorchPosterior`` draws it through gpytorch's multitask normal: a
block-diagonal lazy covariance, its Cholesky root (``√σ²`` per 1×1 block) and a matrix product
(one product per entry), ≈ 2 ms a call that the Nelder-Mead search of a proposal pays at every
step. :class:`IndependentNormalPosterior` does the arithmetic alone, to the same numbers bit for
bit (``tests/agent/model/test_posterior.py``): a correctly rounded square root, one product, one
sum, and the base samples in the layout BoTorch's samplers give a ``batch... x 1 x m`` posterior.
Its input gradient is autograd's through those three operations (gpytorch's went through the
Cholesky root and the lazy product: equal to rounding, ≈ 40 % of each of the gradient search's
evaluations; the same test).
"""

from __future__ import annotations

import torch
from botorch.posteriors import Posterior
from torch import Tensor


class IndependentNormalPosterior(Posterior):
    """``N(mean, variance)`` per point and output, all independent (``batch... x 1 x m``).

    Parameters
    ----------
    mean, variance : Tensor of shape (batch..., 1, m)
        Per point (``q = 1``) and output; variances > 0.
    """

    def __init__(self, mean: Tensor, variance: Tensor) -> None:
        if mean.shape != variance.shape or mean.dim() < 2 or mean.shape[-2] != 1:
            raise ValueError(f"mean and variance must have one shape batch... x 1 x m, got "
                             f"{tuple(mean.shape)} and {tuple(variance.shape)}")
        self._mean, self._variance = mean, variance

    @property
    def device(self) -> torch.device:
        return self._mean.device

    @property
    def dtype(self) -> torch.dtype:
        return self._mean.dtype

    @property
    def mean(self) -> Tensor:
        return self._mean

    @property
    def variance(self) -> Tensor:
        return self._variance

    @property
    def base_sample_shape(self) -> torch.Size:
        return self._mean.shape

    @property
    def batch_range(self) -> tuple[int, int]:
        return (0, -2)  # as a multi-output GPyTorchPosterior's: the t-batches before q x m

    def _extended_shape(self, sample_shape: torch.Size = torch.Size()) -> torch.Size:  # noqa: B008
        return sample_shape + self._mean.shape

    def rsample_from_base_samples(self, sample_shape: torch.Size, base_samples: Tensor) -> Tensor:
        """``mean + √variance · base_samples``, shape ``sample_shape x batch... x 1 x m``."""
        if base_samples.shape != self._extended_shape(sample_shape):
            raise RuntimeError(f"base samples of shape {tuple(base_samples.shape)} do not fit "
                               f"{tuple(self._extended_shape(sample_shape))}")
        return self._mean + self._variance.sqrt() * base_samples

    def rsample(self, sample_shape: torch.Size | None = None) -> Tensor:
        shape = self._extended_shape(sample_shape or torch.Size())
        return self.rsample_from_base_samples(
            shape[: len(shape) - self._mean.dim()],
            torch.randn(shape, dtype=self.dtype, device=self.device))
