"""The physics-informed surrogate's vibration prior and its proposals (issue 9; docs/method.md §2-3, §6)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import qmc

from adapters import MotionParams
from adapters.simulated import SimulatedCell
from agent.campaign import Campaign
from agent.config import Cell, ConfigError, load_config, parse_config
from agent.ledger import fit_surrogate
from agent.measure import trial_features
from agent.model.acquisition import expected_improvement, propose
from agent.model.priors import CellEstimate, CycleTimePrior, VibrationPrior
from agent.model.surrogate import TwoKernelGPR
from agent.state import load_state

BOX = {"v": (1000.0, 3000.0), "a": (20000.0, 80000.0), "j": (500000.0, 2500000.0)}
LO = np.array([1000.0, 20000.0, 500000.0])
HI = np.array([3000.0, 80000.0, 2500000.0])
TD_S = 0.7


def _sobol(n: int, seed: int) -> np.ndarray:
    return LO + qmc.Sobol(3, seed=seed).random(n) * (HI - LO)


@pytest.fixture(scope="module")
def trials() -> dict[str, object]:
    """12 Sobol trials of the default simulated cell (2 repeats each) and 64 test points."""
    cell = SimulatedCell(seed=3)
    X = _sobol(12, seed=5)
    recordings, Y, Yvar = [], [], []
    for x in X:
        reps = cell.run_trial(MotionParams(*x), repeats=2)
        features = trial_features(reps)
        recordings.append(reps)
        Y.append([features.mean["cycle_time_s"], features.mean["vibration"]])
        Yvar.append([features.sem["cycle_time_s"] ** 2, features.sem["vibration"] ** 2])
    X_test = _sobol(64, seed=11)
    return {"X": X, "Y": np.array(Y), "Yvar": np.array(Yvar), "recordings": recordings,
            "X_test": X_test, "A_test": cell.true_features_many(X_test)[1]}


def _models(trials: dict) -> tuple[TwoKernelGPR, TwoKernelGPR]:
    prior = VibrationPrior.identify(CellEstimate.from_config(Cell()), trials["recordings"], trials["X"],
                                    trials["Y"][:, 1])
    plain = TwoKernelGPR(BOX).fit(trials["X"], trials["Y"], trials["Yvar"])
    physics = TwoKernelGPR(BOX, cycle_time_prior=CycleTimePrior.from_cell(Cell()),
                           vibration_prior=prior).fit(trials["X"], trials["Y"], trials["Yvar"])
    return plain, physics


def test_vibration_prior_predicts_unseen_points_better_than_the_plain_gp(trials) -> None:
    plain, physics = _models(trials)
    truth = trials["A_test"]
    err_plain = plain.predict(trials["X_test"])[0][:, 1] - truth
    err_physics = physics.predict(trials["X_test"])[0][:, 1] - truth
    rmse_plain, rmse_physics = np.sqrt(np.mean(err_plain**2)), np.sqrt(np.mean(err_physics**2))
    assert rmse_physics < 0.8 * rmse_plain, (rmse_physics, rmse_plain)


def test_physics_posterior_is_lognormal_in_vibration_and_loo_is_in_raw_units(trials) -> None:
    _, physics = _models(trials)
    mean, std = physics.predict(trials["X_test"][:8])
    draws = physics.sample(trials["X_test"][:8], 4000, seed=0)
    assert np.all(draws[..., 1] > 0)  # A = φ·exp(z) is positive in every draw
    np.testing.assert_allclose(draws[..., 1].mean(0), mean[:, 1], rtol=0.05)
    np.testing.assert_allclose(draws[..., 1].std(0), std[:, 1], rtol=0.15)
    errors = physics.loo_errors()
    assert errors.shape == (12, 2) and np.all(np.abs(errors[:, 1]) < trials["Y"][:, 1])


def test_expected_improvement_is_deterministic_and_maximised_by_the_gradient_free_search(trials) -> None:
    _, physics = _models(trials)
    assert not physics.model_.differentiable  # φ is numpy code: Sobol + Nelder-Mead
    X = _sobol(32, seed=2)
    ei = expected_improvement(physics, X, TD_S, seed=4)
    np.testing.assert_array_equal(ei, expected_improvement(physics, X, TD_S, seed=4))
    assert np.all(ei >= 0) and np.any(ei > 0)
    # Points far slower than Td hardly ever improve: F >= 1 there.
    slow = np.array([[1000.0, 20000.0, 500000.0]])
    assert expected_improvement(physics, slow, TD_S)[0] < 1e-4
    (proposal,) = propose(physics, TD_S, seed=1)
    x = np.array([proposal.params[k] for k in ("v", "a", "j")])
    assert np.all(x >= LO) and np.all(x <= HI)
    assert [proposal] == propose(physics, TD_S, seed=1)  # a resumed campaign proposes it again
    assert proposal.expected_improvement > 0
    # Its EI is at least that of every candidate tried at random.
    others = expected_improvement(physics, _sobol(64, seed=9), TD_S, seed=1)
    assert proposal.expected_improvement >= others.max() * (1 - 1e-9)


def test_a_points_expected_improvement_does_not_depend_on_its_batch(trials) -> None:
    _, physics = _models(trials)
    X = _sobol(5, seed=2)
    alone = [expected_improvement(physics, x[None, :], TD_S, seed=4)[0] for x in X]
    np.testing.assert_allclose(expected_improvement(physics, X, TD_S, seed=4), alone, rtol=1e-9)


def test_a_batch_is_distinct_and_led_by_the_single_proposal(trials) -> None:
    _, physics = _models(trials)
    batch = propose(physics, TD_S, q=3, seed=1)
    assert len(batch) == 3 and batch[0] == propose(physics, TD_S, seed=1)[0]
    unit = [(np.array([p.params[k] for k in ("v", "a", "j")]) - LO) / (HI - LO) for p in batch]
    assert min(np.linalg.norm(u - w) for i, u in enumerate(unit) for w in unit[i + 1:]) >= 0.05
    assert [p.expected_improvement for p in batch] == sorted((p.expected_improvement for p in batch),
                                                             reverse=True)


def test_physics_needs_the_fused_mode() -> None:
    assert parse_config({"campaign": {"surrogate": "physics"}}).campaign.surrogate == "physics"
    with pytest.raises(ConfigError, match="fused"):
        parse_config({"campaign": {"surrogate": "physics", "acquisition": "constrained"}})


def test_short_physics_campaign_reopens_extends_and_recommends_a_feasible_point(write_config, tmp_path):
    cfg = write_config(budget=9, initial=5, repeats=2, td=0.75)
    cfg.write_text(cfg.read_text().replace("initial_trials = 5", 'initial_trials = 5\nsurrogate = "physics"'))
    config = load_config(cfg)
    Campaign(config, tmp_path / "S.json").run(budget=7)  # a first campaign of 7 trials ...
    state = Campaign(config, tmp_path / "S.json").run()  # ... reopened from its file and extended
    done = state.counted()
    assert [t.kind for t in done] == ["initial"] * 5 + ["model", "confirm", "model", "confirm"]
    assert all(t.expected_improvement is not None for t in done if t.kind == "model")
    rec = state.recommendation
    assert rec["feasible"]
    assert SimulatedCell().true_features([rec["v"], rec["a"], rec["j"]])[0] <= 0.75 + 0.005
    # status / report refit the same model from the state file and the recordings beside it.
    gp = fit_surrogate(load_state(tmp_path / "S.json"), str(tmp_path / "S.json"))
    assert gp.vibration_prior is not None and gp.cycle_time_prior is not None
