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


def test_a_gradient_free_acquisition_gives_the_gradient_paths_values_to_the_bit() -> None:
    """The log-EI of a fitted surrogate with both priors at 50 points alone: through
    IndependentNormalPosterior (no gradient asked for) and through gpytorch's distribution
    (inputs that ask for a gradient), the same numbers."""
    X, Y = data(12, seed=2)
    gp = TwoKernelGPR(BOX, cycle_time_prior=CycleTimePrior(stroke_mm=457.08, dwell_s=0.05),
                      vibration_prior=lambda X: 1.0 + np.asarray(X)[..., 0] / 1000.0,
                      keep_priors={"cycle_time": True, "vibration": True}).fit(X, Y, np.tile(SEM**2, (12, 1)))
    acquisition = build_acquisition(gp, float(np.median(Y[:, 0])), seed=4).function
    unit = torch.rand(50, 1, 3, generator=torch.Generator().manual_seed(5), dtype=torch.float64)
    with torch.no_grad():
        fast = acquisition(unit)
    assert isinstance(gp.model_._latent_posterior(gp.model_.lo + unit * gp.model_.span),
                      IndependentNormalPosterior)
    through_gpytorch = acquisition(unit.clone().requires_grad_(True)).detach()
    assert torch.equal(fast, through_gpytorch)


def test_a_mean_and_variance_of_other_shapes_are_refused() -> None:
    with pytest.raises(ValueError, match=r"batch\.\.\. x 1 x m"):
        IndependentNormalPosterior(torch.zeros(4, 2, 2), torch.ones(4, 2, 2))
    with pytest.raises(ValueError, match="one shape"):
        IndependentNormalPosterior(torch.zeros(4, 1, 2), torch.ones(4, 1, 1))
    with pytest.raises(RuntimeError, match="do not fit"):
        IndependentNormalPosterior(torch.zeros(4, 1, 2), torch.ones(4, 1, 2)).rsample_from_base_samples(
            torch.Size([8]), torch.zeros(8, 4, 2, 1))
