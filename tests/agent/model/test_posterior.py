"""IndependentNormalPosterior: the one-point posterior's draws, gpytorch's numbers bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from botorch.posteriors import GPyTorchPosterior
from gpytorch.distributions import MultitaskMultivariateNormal, MultivariateNormal
from linear_operator.operators import DiagLinearOperator

from agent.model.acquisition import build_acquisition
from agent.model.posterior import IndependentNormalPosterior
from agent.model.priors import CycleTimePrior
from agent.model.surrogate import TwoKernelGPR
from tests.agent.model.test_surrogate import BOX, SEM, data


def _gpytorch_posterior(mean: torch.Tensor, var: torch.Tensor) -> GPyTorchPosterior:
    """What the surrogate built before: one diagonal normal per output, as a multitask normal."""
    mvns = [MultivariateNormal(mean[..., k], DiagLinearOperator(var[..., k])) for k in range(mean.shape[-1])]
    return GPyTorchPosterior(MultitaskMultivariateNormal.from_independent_mvns(mvns))


def test_draws_are_gpytorchs_to_the_bit() -> None:
    gen = torch.Generator().manual_seed(3)
    mean = torch.randn(40, 1, 2, generator=gen, dtype=torch.float64) * 5.0
    var = torch.rand(40, 1, 2, generator=gen, dtype=torch.float64) ** 4 + 1e-18  # down to the floor
    base = torch.randn(128, 40, 1, 2, generator=gen, dtype=torch.float64)
    ours, theirs = IndependentNormalPosterior(mean, var), _gpytorch_posterior(mean, var)
    assert ours.base_sample_shape == theirs.base_sample_shape and ours.batch_range == theirs.batch_range
    assert ours._extended_shape(torch.Size([128])) == theirs._extended_shape(torch.Size([128]))
    assert torch.equal(ours.rsample_from_base_samples(torch.Size([128]), base),
                       theirs.rsample_from_base_samples(torch.Size([128]), base))
    assert ours.rsample(torch.Size([7])).shape == (7, 40, 1, 2)


def _surrogate() -> TwoKernelGPR:
    X, Y = data(12, seed=2)
    return TwoKernelGPR(BOX, cycle_time_prior=CycleTimePrior(stroke_mm=457.08, dwell_s=0.05),
                        keep_priors={"cycle_time": True}).fit(X, Y, np.tile(SEM**2, (12, 1)))


def test_the_gradient_search_gets_gpytorchs_values_and_their_gradient() -> None:
    """The log-EI of a fitted surrogate (cycle-time prior: differentiable) at 50 points alone,
    through IndependentNormalPosterior with and without a gradient asked for, and through
    gpytorch's distribution (what the gradient search used before): the same values bit for
    bit, and autograd's input gradient equal to gpytorch's to rounding — and to the central
    difference of the values, so neither is wrong the same way."""
    gp = _surrogate()
    acquisition = build_acquisition(gp, float(np.median(gp.Y_train_[:, 0])), seed=4).function
    unit = torch.rand(50, 1, 3, generator=torch.Generator().manual_seed(5), dtype=torch.float64) * 0.9 + 0.05
    with torch.no_grad():
        fast = acquisition(unit)
    ours = unit.clone().requires_grad_(True)
    values = acquisition(ours)
    assert isinstance(gp.model_._latent_posterior(gp.model_.lo + ours * gp.model_.span),
                      IndependentNormalPosterior)
    assert torch.equal(fast, values.detach())
    (gradient,) = torch.autograd.grad(values.sum(), ours)

    model = gp.model_
    latent = model._latent_posterior

    def through_gpytorch(raw: torch.Tensor) -> GPyTorchPosterior:
        post = latent(raw)
        return _gpytorch_posterior(post.mean, post.variance)

    model._latent_posterior = through_gpytorch  # type: ignore[method-assign]
    try:
        theirs = unit.clone().requires_grad_(True)
        their_values = acquisition(theirs)
        (their_gradient,) = torch.autograd.grad(their_values.sum(), theirs)
    finally:
        del model._latent_posterior
    assert torch.equal(their_values.detach(), fast)
    assert torch.isfinite(gradient).all() and gradient.abs().max() > 0
    torch.testing.assert_close(gradient, their_gradient, rtol=1e-9, atol=1e-12)
    step = 1e-6
    with torch.no_grad():
        central = torch.stack([(acquisition(unit + step * e) - acquisition(unit - step * e)) / (2 * step)
                               for e in torch.eye(3, dtype=torch.float64)], -1)
    torch.testing.assert_close(gradient.squeeze(1), central, rtol=1e-4, atol=1e-6)


def test_a_mean_and_variance_of_other_shapes_are_refused() -> None:
    with pytest.raises(ValueError, match=r"batch\.\.\. x 1 x m"):
        IndependentNormalPosterior(torch.zeros(4, 2, 2), torch.ones(4, 2, 2))
    with pytest.raises(ValueError, match="one shape"):
        IndependentNormalPosterior(torch.zeros(4, 1, 2), torch.ones(4, 1, 1))
    with pytest.raises(RuntimeError, match="do not fit"):
        IndependentNormalPosterior(torch.zeros(4, 1, 2), torch.ones(4, 1, 2)).rsample_from_base_samples(
            torch.Size([8]), torch.zeros(8, 4, 2, 1))
