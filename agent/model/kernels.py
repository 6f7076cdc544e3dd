"""The two-scale squared-exponential ARD covariance of the surrogates (docs/method.md §5, eq. 29).

Reference: docs/method.md §5 (reconstruction of the paper's eq. 29)::

    k(x, x') = σ1² exp(−½ Σ_d (x_d − x'_d)²/ℓ1d²) + σ2² exp(−½ Σ_d (x_d − x'_d)²/ℓ2d²)

Two scaled RBF terms with their own automatic-relevance-determination length-scales:
2 × (3 length-scales + 1 amplitude) = 8 hyperparameters per output for the three inputs
``(v, a, j)``. The first term (``trend``) is meant to follow the smooth trend of cycle time and
vibration over the box, the second (``valley``) the narrow harmonic "valleys" where a
residual-vibration zero of docs/method.md §2 lines up with the frame's mode.

The kernel works on inputs normalised to the unit cube (the search box of the campaign maps
to ``[0, 1]^3`` by :mod:`agent.model.surrogate`'s ``Normalize`` input transform),
and on z-scored outputs; every default below is stated in those units.

One class with plain arguments (ints and floats), not ``ScaleKernel(RBFKernel()) +
ScaleKernel(...)``: a model configuration that names it by class and options can be stored as
plain data.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from copy import deepcopy
from typing import Any

import torch
from gpytorch.constraints import GreaterThan, Interval
from gpytorch.kernels import Kernel, RBFKernel, ScaleKernel
from gpytorch.priors import GammaPrior, LogNormalPrior
from linear_operator import to_linear_operator
from linear_operator.operators import LinearOperator
from torch import Tensor

# Defaults, in unit-cube inputs and z-scored outputs. All tuned by us (not from the paper,
# which fits the 8 hyperparameters by maximum likelihood from a 315-point grid with no
# priors); the priors only matter when data are few, as in an active-learning campaign.
#
# Trend term: length-scales around the size of the box (median 1.0, so the term is nearly
# linear-to-quadratic across it) and bounded below by 0.2 so it cannot turn into a second
# valley term; it carries most of the signal variance (outputscale prior mode 0.5, mean 1).
TREND_LENGTHSCALE = 1.0
TREND_LENGTHSCALE_MIN = 0.2
TREND_OUTPUTSCALE_PRIOR = (2.0, 2.0)  # Gamma(concentration, rate)
# Valley term: length-scales about a tenth of the box (median 0.12). Over the paper's box the
# travel time L/v spans ~2.5 natural periods of a 7.6 Hz frame (docs/method.md §2-3), so the
# |sin(kω0 L / 2v)| zeros are ~0.2-0.4 of the box apart and a valley is ~0.1 wide. Kept
# inside [0.02, 0.5]: below 0.02 it would interpolate noise between neighbouring trials.
# Smaller amplitude a priori (mode 0.25, mean 0.5).
VALLEY_LENGTHSCALE = 0.12
VALLEY_LENGTHSCALE_BOUNDS = (0.02, 0.5)
VALLEY_OUTPUTSCALE_PRIOR = (2.0, 4.0)  # Gamma(concentration, rate)
# Spread of both LogNormal length-scale priors (in log units): a factor e^0.75 ≈ 2.1 per σ.
LENGTHSCALE_PRIOR_SCALE = 0.75


def _scaled_rbf(
    ard_num_dims: int,
    batch_shape: torch.Size,
    lengthscale: float,
    lengthscale_constraint: Interval,
    outputscale_prior: tuple[float, float],
) -> ScaleKernel:
    """One ``σ² exp(−½ Σ (Δx_d/ℓ_d)²)`` term with a LogNormal prior centred on ``lengthscale``."""
    rbf = RBFKernel(
        ard_num_dims=ard_num_dims,
        batch_shape=batch_shape,
        lengthscale_prior=LogNormalPrior(math.log(lengthscale), LENGTHSCALE_PRIOR_SCALE),
        lengthscale_constraint=lengthscale_constraint,
    )
    concentration, rate = outputscale_prior
    scaled = ScaleKernel(
        rbf, batch_shape=batch_shape, outputscale_prior=GammaPrior(concentration, rate)
    )
    # Start every fit at the prior's median length-scale and mean amplitude.
    rbf.lengthscale = torch.full_like(rbf.lengthscale, lengthscale)
    scaled.outputscale = torch.full_like(scaled.outputscale, concentration / rate)
    return scaled


class TwoScaleRBFKernel(Kernel):
    r"""Sum of two scaled RBF-ARD kernels, a long-scale trend and a short-scale valley term.

    ``k(x, x') = σ1² k_RBF(x, x'; ℓ1) + σ2² k_RBF(x, x'; ℓ2)`` (docs/method.md §5, eq. 29), with
    ``ℓ1, ℓ2 ∈ R^d`` (ARD). Hyperparameters per output: ``2 (d + 1)``, i.e. 8 for
    ``d = 3``.

    Parameters
    ----------
    ard_num_dims : int
        Number of inputs ``d`` (3 for ``(v, a, j)``).
    batch_shape : torch.Size, default ``torch.Size([])``
        Batch of independent kernels, e.g. ``torch.Size([2])`` for a multi-output
        ``SingleTaskGP`` with one GP per output (cycle time, vibration).
    trend_lengthscale : float, default 1.0
        Prior median and initial value of the trend length-scales, unit-cube units.
    valley_lengthscale : float, default 0.12
        Prior median and initial value of the valley length-scales, unit-cube units.
    **kwargs
        Passed to ``gpytorch.kernels.Kernel`` (e.g. ``active_dims``).

    Attributes
    ----------
    trend, valley : gpytorch.kernels.ScaleKernel
        The two terms; ``trend.base_kernel.lengthscale`` has shape
        ``batch_shape x 1 x d``, ``trend.outputscale`` has shape ``batch_shape``.

    Examples
    --------
    >>> k = TwoScaleRBFKernel(ard_num_dims=3, batch_shape=torch.Size([2]))
    >>> sum(p.numel() for p in k.parameters()) // 2
    8
    >>> k(torch.rand(5, 3)).shape
    torch.Size([2, 5, 5])
    """

    def __init__(
        self,
        ard_num_dims: int,
        batch_shape: torch.Size | None = None,
        trend_lengthscale: float = TREND_LENGTHSCALE,
        valley_lengthscale: float = VALLEY_LENGTHSCALE,
        **kwargs: Any,
    ) -> None:
        if int(ard_num_dims) != ard_num_dims or ard_num_dims < 1:
            raise ValueError(f"ard_num_dims must be a positive integer, got {ard_num_dims!r}")
        lo, hi = VALLEY_LENGTHSCALE_BOUNDS
        if not trend_lengthscale > TREND_LENGTHSCALE_MIN:
            raise ValueError(
                f"trend_lengthscale must be > {TREND_LENGTHSCALE_MIN}, got {trend_lengthscale!r}"
            )
        if not lo < valley_lengthscale < hi:
            raise ValueError(
                f"valley_lengthscale must be in ({lo}, {hi}), got {valley_lengthscale!r}"
            )
        batch_shape = torch.Size([]) if batch_shape is None else torch.Size(batch_shape)
        super().__init__(batch_shape=batch_shape, **kwargs)
        self.trend = _scaled_rbf(
            int(ard_num_dims),
            batch_shape,
            trend_lengthscale,
            GreaterThan(TREND_LENGTHSCALE_MIN),
            TREND_OUTPUTSCALE_PRIOR,
        )
        self.valley = _scaled_rbf(
            int(ard_num_dims),
            batch_shape,
            valley_lengthscale,
            Interval(lo, hi),
            VALLEY_OUTPUTSCALE_PRIOR,
        )

    @property
    def is_stationary(self) -> bool:
        return True

    def forward(
        self, x1: Tensor, x2: Tensor, diag: bool = False, **params: Any
    ) -> Tensor | LinearOperator:
        """Covariance between ``x1`` (``batch x n x d``) and ``x2`` (``batch x m x d``).

        Returns ``batch x n x m`` (or ``batch x n`` with ``diag=True``), in z-scored output
        units².
        """
        trend = self.trend(x1, x2, diag=diag, **params)
        valley = self.valley(x1, x2, diag=diag, **params)
        if diag:
            return trend + valley
        return to_linear_operator(trend) + to_linear_operator(valley)

    def frozen(self) -> Callable[[Tensor, Tensor], Tensor]:
        """The covariance at the current hyperparameters without gpytorch's per-call machinery
        (constraints, lazy tensors, modules: most of a small call's time), for the many
        predictions after a fit (eq. 29, with each ``σ²`` and ``ℓ`` read once).

        Returns ``k(x1, x2)``: ``x1`` (m, d) and ``x2`` (n, d) -> (m, n), z-scored output
        units²; differentiable in the inputs (an acquisition's gradient), constant in the
        hyperparameters. Each term is computed with the operations of gpytorch's scaled RBF, in
        its order (scaled inputs, :meth:`~gpytorch.kernels.Kernel.covar_dist`, ``exp(−d²/2)``,
        times ``σ²``), so the numbers and their gradients are :meth:`forward`'s to the bit.
        """
        if len(self.batch_shape) != 0:
            raise ValueError("frozen() is for a kernel without batch dimensions")
        with torch.no_grad():
            terms = [(term.base_kernel, term.base_kernel.lengthscale.detach().clone(),
                      term.outputscale.detach().clone().view(1, 1))
                     for term in (self.trend, self.valley)]

        def covariance(x1: Tensor, x2: Tensor) -> Tensor:
            out = 0.0
            for rbf, lengthscale, outputscale in terms:
                d2 = rbf.covar_dist(x1.div(lengthscale), x2.div(lengthscale), square_dist=True)
                out = out + d2.div_(-2).exp_().mul(outputscale)
            return out  # type: ignore[return-value]

        return covariance

    def num_outputs_per_input(self, x1: Tensor, x2: Tensor) -> int:
        return 1

    def __getitem__(self, index: Any) -> TwoScaleRBFKernel:
        """Index the batch dimensions of both terms (used when a model subsets outputs)."""
        if len(self.batch_shape) == 0:
            return self
        new_kernel = deepcopy(self)
        new_kernel.trend = self.trend[index]
        new_kernel.valley = self.valley[index]
        new_kernel.batch_shape = new_kernel.trend.batch_shape
        return new_kernel


def hyperparameter_count(kernel: TwoScaleRBFKernel) -> int:
    """Number of free kernel hyperparameters per output (batch element): ``2 (d + 1)``."""
    n_batch = max(1, math.prod(kernel.batch_shape))
    return sum(p.numel() for p in kernel.parameters()) // n_batch
