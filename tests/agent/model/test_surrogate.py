"""TwoKernelGPR: one two-kernel GP per output, raw units in and out (docs/method.md §5)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from agent.model.priors import CycleTimePrior
from agent.model.surrogate import OUTPUTS, TwoKernelGPR, search_bounds

BOX = {"v": (1000.0, 3000.0), "a": (20000.0, 80000.0), "j": (500000.0, 2500000.0)}
LO, HI = search_bounds(BOX)
SEM = np.array([0.002, 0.05])  # s, m/s²


def cell(X: np.ndarray) -> np.ndarray:
    """Cheap analytic stand-in for the robot: smooth cycle time, vibration with a valley."""
    u = (X - LO) / (HI - LO)
    cycle_time = 0.5 + 0.4 * (1 - u[:, 0]) ** 2 + 0.1 * (1 - u[:, 1])
    vibration = 2 + 3 * u[:, 0] + 0.8 * np.sin(12 * u[:, 0] + 3 * u[:, 2])
    return np.column_stack([cycle_time, vibration])


def data(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    X = LO + rng.random((n, 3)) * (HI - LO)
    return X, cell(X) + rng.normal(size=(n, 2)) * SEM


@pytest.fixture(scope="module")
def fitted() -> TwoKernelGPR:
    X, Y = data(30)
    return TwoKernelGPR(BOX, seed=0).fit(X, Y, np.tile(SEM**2, (30, 1)))


def test_reproduces_training_data_within_noise(fitted: TwoKernelGPR) -> None:
    mean, std = fitted.predict(fitted.X_train_)
    z = (mean - fitted.Y_train_) / SEM
    assert np.all(np.abs(z) < 3.0), np.abs(z).max(axis=0)
    assert np.all(std < 2 * SEM)  # the mean is pinned down at the data, to noise level


def test_learned_noise_also_fits_the_data() -> None:
    X, Y = data(15, seed=1)
    gp = TwoKernelGPR(BOX).fit(X, Y)  # no SEM: noise is learned per output
    mean, _ = gp.predict(X)
    rms = np.sqrt(np.mean((mean - Y) ** 2, axis=0))
    assert np.all(rms < 0.1 * Y.std(axis=0))


def test_generalises_and_is_uncertain_away_from_data(fitted: TwoKernelGPR) -> None:
    X_test, _ = data(200, seed=7)
    mean, std = fitted.predict(X_test)
    rmse = np.sqrt(np.mean((mean - cell(X_test)) ** 2, axis=0))
    assert rmse[0] < 0.05 * fitted.Y_train_[:, 0].std()  # smooth cycle time: near exact
    assert rmse[1] < 0.5 * fitted.Y_train_[:, 1].std()  # valley-shaped vibration: learned
    assert np.all(std.mean(axis=0) > fitted.predict(fitted.X_train_)[1].mean(axis=0))


def test_population_in_one_call_matches_pointwise(fitted: TwoKernelGPR) -> None:
    X_pop, _ = data(50, seed=3)
    mean, std = fitted.predict(X_pop)
    assert mean.shape == std.shape == (50, len(OUTPUTS))
    for i in (0, 17, 49):
        m_i, s_i = fitted.predict(X_pop[i : i + 1])
        np.testing.assert_allclose(m_i[0], mean[i], rtol=1e-9)
        np.testing.assert_allclose(s_i[0], std[i], rtol=1e-6)
    post = fitted.posterior(torch.as_tensor(X_pop.reshape(5, 10, 3)))
    np.testing.assert_allclose(post.mean.detach().numpy().reshape(50, 2), mean, rtol=1e-9)


@pytest.mark.parametrize("noise", ["fixed", "learned"])
@pytest.mark.parametrize("with_priors", [False, True])
def test_closed_form_gives_the_botorch_posteriors_numbers(noise: str, with_priors: bool) -> None:
    # The closed form (R&W Algorithm 2.1) must give the BoTorch posterior's numbers.
    X, Y = data(12, seed=2)
    priors = {"cycle_time_prior": CycleTimePrior(stroke_mm=457.08, dwell_s=0.05),
              "vibration_prior": lambda X: 1.0 + np.asarray(X)[..., 0] / 1000.0,
              "keep_priors": {"cycle_time": True, "vibration": True}} if with_priors else {}
    gp = TwoKernelGPR(BOX, **priors).fit(X, Y, np.tile(SEM**2, (12, 1)) if noise == "fixed" else None)
    X_new = np.vstack([data(40, seed=9)[0], X[:3]])  # new points and training points
    mean, std = gp.predict(X_new)
    with torch.no_grad():
        post = gp.posterior(torch.as_tensor(X_new))
        np.testing.assert_allclose(mean, post.mean.numpy(), rtol=1e-10)
        np.testing.assert_allclose(std, post.variance.clamp_min(0.0).sqrt().numpy(), rtol=1e-6)
        # Each row's own posterior (q = 1, the closed form) draws what the GPs' posterior
        # through the same priors draws from the same standard-normal numbers.
        rows = torch.as_tensor(X_new[:, None, :])
        base = torch.randn(64, len(X_new), 1, 2, generator=torch.Generator().manual_seed(0),
                           dtype=torch.float64)
        alone = gp.posterior(rows).rsample_from_base_samples(torch.Size([64]), base)
        to_sample, _, _ = gp.model_.raw_maps(rows)
        reference = to_sample(gp.model_.gps.posterior(rows).rsample_from_base_samples(torch.Size([64]), base))
    np.testing.assert_allclose(alone.numpy(), reference.numpy(), rtol=1e-9)


def test_samples_are_joint_and_raw_units(fitted: TwoKernelGPR) -> None:
    X_new, _ = data(4, seed=5)
    samples = fitted.sample(X_new, n_samples=2000, seed=1)
    assert samples.shape == (2000, 4, 2)
    mean, std = fitted.predict(X_new)
    np.testing.assert_allclose(samples.mean(axis=0), mean, atol=4 * std.max() / np.sqrt(2000) + 1e-9)
    np.testing.assert_array_equal(samples, fitted.sample(X_new, n_samples=2000, seed=1))


def test_loo_matches_brute_force(fitted: TwoKernelGPR) -> None:
    errors, std = fitted.loo_errors(return_std=True)
    assert errors.shape == std.shape == (30, 2)
    # Brute force at fixed hyperparameters: condition on n-1 points, predict the left-out one.
    for k, gp in enumerate(fitted.model_.gps.models):
        gp.train()
        with torch.no_grad():
            x = gp.train_inputs[0]
            prior = gp.likelihood(gp(x), x)
            K, m = prior.covariance_matrix.numpy(), prior.mean.numpy()
            y = gp.train_targets.numpy()
            scale = float(gp.outcome_transform.stdvs.squeeze())
        gp.eval()
        for i in (0, 11, 29):
            keep = np.arange(30) != i
            w = np.linalg.solve(K[np.ix_(keep, keep)], K[keep, i])
            mu = m[i] + w @ (y[keep] - m[keep])
            var = K[i, i] - K[i, keep] @ w
            assert errors[i, k] == pytest.approx((y[i] - mu) * scale, rel=1e-6, abs=1e-12)
            assert std[i, k] == pytest.approx(np.sqrt(var) * scale, rel=1e-6)


def test_loo_summary_is_sane(fitted: TwoKernelGPR) -> None:
    summary = fitted.loo_summary()
    assert set(summary) == set(OUTPUTS)
    assert summary["cycle_time"]["rmse_over_std"] < 0.1
    assert summary["vibration"]["rmse_over_std"] < 0.7
    for name in OUTPUTS:
        assert 0.2 < summary[name]["mean_abs_z"] < 2.0  # calibrated to within a factor ~2.5
    in_sample = np.abs(fitted.predict(fitted.X_train_)[0] - fitted.Y_train_).mean(axis=0)
    assert np.all(np.abs(fitted.loo_errors()).mean(axis=0) > in_sample)


def test_hyperparameters_are_plain_and_scales_separate(fitted: TwoKernelGPR) -> None:
    hp = fitted.hyperparameters()
    for name in OUTPUTS:
        assert len(hp[name]["trend_lengthscale"]) == 3
        assert min(hp[name]["valley_lengthscale"]) < min(hp[name]["trend_lengthscale"])
        assert isinstance(hp[name]["valley_outputscale"], float)
    # the cycle time is smooth: its valley term carries (almost) nothing
    assert hp["cycle_time"]["valley_outputscale"] < 0.1 * hp["cycle_time"]["trend_outputscale"]


def test_fit_is_deterministic() -> None:
    X, Y = data(12, seed=2)
    Yvar = np.tile(SEM**2, (12, 1))
    a = TwoKernelGPR(BOX, seed=4).fit(X, Y, Yvar).predict(X[:3])
    b = TwoKernelGPR(BOX, seed=4).fit(X, Y, Yvar).predict(X[:3])
    np.testing.assert_array_equal(a[0], b[0])


@pytest.mark.parametrize(
    ("X", "Y", "Yvar"),
    [
        (np.zeros((3, 2)), np.zeros((3, 2)), None),  # wrong input width
        (np.ones((3, 3)), np.zeros((4, 2)), None),  # row mismatch
        (np.ones((1, 3)), np.zeros((1, 2)), None),  # one trial
        (np.ones((3, 3)), np.full((3, 2), np.nan), None),  # non-finite outputs
        (np.ones((3, 3)), np.zeros((3, 2)), -np.ones((3, 2))),  # negative variance
    ],
)
def test_bad_data_raise(X: np.ndarray, Y: np.ndarray, Yvar: np.ndarray | None) -> None:
    with pytest.raises(ValueError):
        TwoKernelGPR(BOX).fit(X, Y, Yvar)


def test_bad_bounds_and_unfitted_raise() -> None:
    with pytest.raises(ValueError, match="bounds"):
        search_bounds({"v": (1, 2), "a": (1, 2)})
    with pytest.raises(ValueError, match="bounds\\['j'\\]"):
        search_bounds({"v": (1, 2), "a": (1, 2), "j": (3, 2)})
    with pytest.raises(ValueError, match="not fitted"):
        TwoKernelGPR(BOX).predict(np.ones((1, 3)))


def test_closed_form_gradients_are_the_gps(fitted: TwoKernelGPR) -> None:
    # The gradient search (optimize_acqf, q = 1) differentiates the closed form.
    rows = torch.as_tensor(data(6, seed=4)[0][:, None, :]).requires_grad_(True)
    grads = []
    for post in (lambda X: fitted.posterior(X), lambda X: fitted.model_.gps.posterior(X)):
        (X,) = torch.autograd.grad(post(rows).rsample_from_base_samples(
            torch.Size([8]), torch.ones(8, 6, 1, 2, dtype=torch.float64)).sum(), rows)
        grads.append(X.numpy())
    np.testing.assert_allclose(grads[0], grads[1], rtol=1e-7)
