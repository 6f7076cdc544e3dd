"""qLogNEI on the fused fitness inside Ax: the objective sees raw units (docs/method.md §6)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from agent import ax_engine
from agent.model.acquisition import (
    VIB_RANGE_PAD,
    FusedFitnessAcquisition,
    FusedFitnessObjective,
    padded_vibration_range,
)
from objectives.fitness import fused_fitness, vibration_range

BOX = {"v": (1000.0, 3000.0), "a": (20000.0, 80000.0), "j": (500000.0, 2500000.0)}
LO = np.array([1000.0, 20000.0, 500000.0])
HI = np.array([3000.0, 80000.0, 2500000.0])
SEM = {"cycle_time": 0.002, "vibration": 0.05}
TD_S = 0.7


def cell(params: dict[str, float]) -> dict[str, float]:
    """Cheap analytic stand-in for the robot (s, m/s²)."""
    u = (np.array([params["v"], params["a"], params["j"]]) - LO) / (HI - LO)
    return {
        "cycle_time": 0.5 + 0.4 * (1 - u[0]) ** 2 + 0.1 * (1 - u[1]),
        "vibration": 2 + 3 * u[0] + 0.8 * np.sin(12 * u[0] + 3 * u[2]),
    }


def test_objective_is_minus_fused_fitness_on_any_batch_shape() -> None:
    rng = np.random.default_rng(0)
    T = rng.uniform(0.5, 1.0, size=(7, 3, 2))
    A = rng.uniform(1.0, 6.0, size=(7, 3, 2))
    samples = torch.as_tensor(np.stack([A, T], axis=-1))  # columns swapped on purpose
    obj = FusedFitnessObjective(TD_S, 1.5, 5.5, cycle_time_index=1, vibration_index=0)
    out = obj(samples)
    assert out.shape == (7, 3, 2)
    np.testing.assert_allclose(out.numpy(), -fused_fitness(T, A, TD_S, 1.5, 5.5), rtol=1e-12)


def test_objective_gradients_follow_the_two_terms() -> None:
    samples = torch.tensor([[[0.6, 3.0], [0.8, 3.0]]], dtype=torch.float64, requires_grad=True)
    obj = FusedFitnessObjective(TD_S, 2.0, 4.0)
    obj(samples).sum().backward()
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


def _campaign_after_one_bo_step(**kwargs: object) -> tuple[object, np.ndarray]:
    client = ax_engine.make_client(BOX, TD_S, mode="fused", n_sobol=5, seed=2, **kwargs)
    observed = []
    for _ in range(6):  # 5 Sobol + 1 BoTorch
        for index, params in ax_engine.propose(client).items():
            result = cell(params)
            observed.append([result["cycle_time"], result["vibration"]])
            ax_engine.complete(client, index, result, SEM)
    ax_engine.propose(client)  # fits the GPs on the 6 and builds the acquisition
    return client, np.array(observed)


def _fitted_acquisition(client: object) -> FusedFitnessAcquisition:
    spec = client.strategy._curr.generator_specs[0]
    return spec._fitted_adapter.generator._acquisition


def test_fitness_inside_ax_equals_fitness_on_raw_data() -> None:
    client, observed = _campaign_after_one_bo_step()
    acq = _fitted_acquisition(client)
    assert isinstance(acq, FusedFitnessAcquisition)
    obj = acq.acqf.objective
    assert isinstance(obj, FusedFitnessObjective)
    assert acq.acqf._constraints is None  # the constraint lives in h(T), not twice
    outcomes = acq.surrogate.outcomes
    assert (outcomes[obj.cycle_time_index], outcomes[obj.vibration_index]) == (
        "cycle_time",
        "vibration",
    )
    assert (obj.vib_lo, obj.vib_hi) == pytest.approx(padded_vibration_range(observed[:, 1]))
    assert obj.td_s == TD_S

    # The model Ax fitted lives in raw outcome units: its mean at the trials is the data.
    X_train = acq.surrogate.Xs[0]
    assert float(X_train.min()) >= 0.0 and float(X_train.max()) <= 1.0  # Ax's UnitX inputs
    with torch.no_grad():
        mean = acq.surrogate.model.posterior(X_train).mean
    mean = mean[:, [obj.cycle_time_index, obj.vibration_index]].numpy()
    sem = np.array([SEM["cycle_time"], SEM["vibration"]])
    assert np.all(np.abs(mean - observed) < 3 * sem)
    # ... so F inside Ax is F on raw values, to within what the noise allows.
    with torch.no_grad():
        f_inside = -obj(acq.surrogate.model.posterior(X_train).mean.unsqueeze(0))[0].numpy()
    f_raw = fused_fitness(observed[:, 0], observed[:, 1], TD_S, obj.vib_lo, obj.vib_hi)
    f_tol = 3 * SEM["vibration"] / (obj.vib_hi - obj.vib_lo) + 3 * SEM["cycle_time"] / TD_S
    assert np.all(np.abs(f_inside - f_raw) < f_tol)


def test_fixed_vibration_range_is_used() -> None:
    client, _ = _campaign_after_one_bo_step(vib_range=(1.0, 9.0))
    obj = _fitted_acquisition(client).acqf.objective
    assert (obj.vib_lo, obj.vib_hi) == (1.0, 9.0)
