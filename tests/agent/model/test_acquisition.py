"""The one acquisition: log-EI of the fused fitness on the surrogate's BoTorch model, and its
search with gradients where the model has them (docs/method.md §6)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch
from scipy.stats import qmc

from agent.model.acquisition import (
    VIB_RANGE_PAD,
    FusedFitnessObjective,
    build_acquisition,
    candidates,
    expected_improvement,
    log_ei_of_unit,
    padded_vibration_range,
    propose,
)
from agent.model.surrogate import TwoKernelGPR
from objectives.fitness import fused_fitness, vibration_range

BOX = {"v": (1000.0, 3000.0), "a": (20000.0, 80000.0), "j": (500000.0, 2500000.0)}
LO = np.array([1000.0, 20000.0, 500000.0])
HI = np.array([3000.0, 80000.0, 2500000.0])
SEM = np.array([0.002, 0.05])  # s, m/s²
TD_S = 0.7


def cell(X: np.ndarray) -> np.ndarray:
    """Cheap analytic stand-in for the robot, (n, 3) -> (n, 2) in s, m/s²."""
    u = (X - LO) / (HI - LO)
    return np.stack([0.5 + 0.4 * (1 - u[:, 0]) ** 2 + 0.1 * (1 - u[:, 1]),
                     2 + 3 * u[:, 0] + 0.8 * np.sin(12 * u[:, 0] + 3 * u[:, 2])], axis=1)


def _sobol(n: int, seed: int) -> np.ndarray:
    return LO + qmc.Sobol(3, seed=seed).random(n) * (HI - LO)


@pytest.fixture(scope="module")
def gp() -> TwoKernelGPR:
    X = _sobol(8, seed=2)
    return TwoKernelGPR(BOX).fit(X, cell(X), np.tile(SEM**2, (len(X), 1)))


def test_objective_is_minus_fused_fitness_on_any_batch_shape() -> None:
    rng = np.random.default_rng(0)
    T = rng.uniform(0.5, 1.0, size=(7, 3, 2))
    A = rng.uniform(1.0, 6.0, size=(7, 3, 2))
    out = FusedFitnessObjective(TD_S, 1.5, 5.5)(torch.as_tensor(np.stack([T, A], axis=-1)))
    assert out.shape == (7, 3, 2)
    np.testing.assert_allclose(out.numpy(), -fused_fitness(T, A, TD_S, 1.5, 5.5), rtol=1e-12)


def test_objective_gradients_follow_the_two_terms() -> None:
    samples = torch.tensor([[[0.6, 3.0], [0.8, 3.0]]], dtype=torch.float64, requires_grad=True)
    FusedFitnessObjective(TD_S, 2.0, 4.0)(samples).sum().backward()
    grad = samples.grad[0]
    # feasible: only the vibration term, −1/(hi − lo); infeasible: also the penalty slope −1/Td
    np.testing.assert_allclose(grad[0].numpy(), [0.0, -0.5])
    np.testing.assert_allclose(grad[1].numpy(), [-1 / TD_S, -0.5])


def test_padded_range() -> None:
    lo, hi = padded_vibration_range([2.0, 3.0, 6.0])
    assert (lo, hi) == pytest.approx((2.0 - 4 * VIB_RANGE_PAD, 6.0 + 4 * VIB_RANGE_PAD))
    assert padded_vibration_range([2.0, 6.0], pad=0.0) == vibration_range([2.0, 6.0])
    with pytest.raises(ValueError, match="pad"):
        padded_vibration_range([2.0, 6.0], pad=-0.1)


def test_the_model_is_in_raw_units_and_the_bar_is_the_posterior_mean(gp) -> None:
    unit = torch.as_tensor((gp.X_train_ - LO) / (HI - LO))
    with torch.no_grad():
        mean = gp.model_.posterior(unit).mean.numpy()
    assert np.all(np.abs(mean - gp.Y_train_) < 3 * SEM)
    acquisition = build_acquisition(gp, TD_S)
    vib_range = padded_vibration_range(gp.Y_train_[:, 1])
    expected = fused_fitness(mean[:, 0], mean[:, 1], TD_S, *vib_range)
    np.testing.assert_allclose(acquisition.trial_scores, expected)
    assert float(acquisition.function.best_f) == pytest.approx(-acquisition.trial_scores.min())


def test_expected_improvement_is_the_monte_carlo_mean_of_the_improvement(gp) -> None:
    X = _sobol(16, seed=7)
    ei = expected_improvement(gp, X, TD_S, seed=3)
    np.testing.assert_array_equal(ei, expected_improvement(gp, X, TD_S, seed=3))  # seeded
    scores = build_acquisition(gp, TD_S).trial_scores
    draws = gp.sample(X, 20000, seed=1)
    fitness = fused_fitness(draws[..., 0], draws[..., 1], TD_S, *padded_vibration_range(gp.Y_train_[:, 1]))
    reference = np.maximum(scores.min() - fitness, 0.0).mean(axis=0)
    big = reference > 1e-3
    assert big.sum() >= 3
    np.testing.assert_allclose(ei[big], reference[big], rtol=0.2)
    assert np.all(ei[~big] < 2e-3)


@pytest.mark.parametrize("objective", ["fused", "constrained"])
def test_the_gradient_search_beats_random_candidates_and_is_seeded(gp, objective) -> None:
    assert gp.model_.differentiable  # no vibration prior: optimize_acqf's L-BFGS-B
    (proposal,) = propose(gp, TD_S, seed=1, objective=objective)
    x = np.array([proposal.params[k] for k in ("v", "a", "j")])
    assert np.all(x >= LO) and np.all(x <= HI)
    assert [proposal] == propose(gp, TD_S, seed=1, objective=objective)
    others = expected_improvement(gp, _sobol(64, seed=9), TD_S, seed=1, objective=objective)
    assert proposal.expected_improvement >= others.max() * (1 - 1e-6)


def test_the_gradient_search_starts_from_the_candidates_near_the_best_trials(gp) -> None:
    # L-BFGS-B from the best of the shared candidates (Sobol + around the best trials) ends no
    # lower than the best of them; a batch keeps its points apart (each pending for the next).
    acquisition = build_acquisition(gp, TD_S, seed=1)
    best = log_ei_of_unit(acquisition, candidates(acquisition, gp, seed=1)).max()
    first, second = propose(gp, TD_S, q=2, seed=1)
    assert np.log(first.expected_improvement) >= best - 1e-9
    alone = propose(gp, TD_S, seed=1)[0]
    assert first.params != second.params and first.params == alone.params
    # The batch's EI is computed for both points in one call: equal to the last digits (how a
    # CPU's vectorised kernels split a batch moves the last bit).
    assert first.expected_improvement == pytest.approx(alone.expected_improvement, rel=1e-12)


def test_the_candidates_hold_the_box_vertices_and_the_search_takes_a_vertex_it_prefers(gp) -> None:
    # A thin feasible sliver at a corner holds no Sobol point; the vertices are always tried.
    acquisition = build_acquisition(gp, TD_S, seed=1)
    unit = candidates(acquisition, gp, seed=1)
    vertices = {tuple(map(float, row)) for row in unit if np.all((row == 0.0) | (row == 1.0))}
    assert vertices == set(itertools.product((0.0, 1.0), repeat=3))
    # Where a vertex is the best of them, no proposal is worse than it.
    values = log_ei_of_unit(acquisition, np.array(sorted(vertices)))
    (proposal,) = propose(gp, TD_S, seed=1)
    assert np.log(proposal.expected_improvement) >= values.max() - 1e-9


def test_the_constrained_objective_is_vibration_under_the_cycle_time_constraint(gp) -> None:
    acquisition = build_acquisition(gp, TD_S, objective="constrained")
    mean, _ = gp.predict(gp.X_train_)
    feasible = mean[:, 0] <= TD_S
    np.testing.assert_array_equal(np.isfinite(acquisition.trial_scores), feasible)
    assert float(acquisition.function.best_f) == pytest.approx(-mean[feasible, 1].min())
    slow = np.array([[1000.0, 20000.0, 500000.0]])  # T ≈ 1.0 s, far above Td
    assert expected_improvement(gp, slow, TD_S, objective="constrained")[0] < 1e-4  # fat tails: not 0
    with pytest.raises(ValueError, match="objective"):
        build_acquisition(gp, TD_S, objective="loud")
