"""Physics-informed cycle-time surrogate (issue 9): T_model as the GP's prior mean (docs/method.md §1, §5)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from scipy.stats import qmc

from adapters.simulated import SimulatedCell
from agent.campaign import Campaign
from agent.config import Cell, Config, ConfigError, load_config, parse_config
from agent.ledger import fit_surrogate, reused_choice
from agent.model.acquisition import propose
from agent.model.priors import (
    FULL_FIT_EVERY,
    FULL_FIT_UNTIL,
    CycleTimePrior,
    cycle_time_prior_for,
    frame_start,
    multistart_record,
)
from agent.model.surrogate import TwoKernelGPR
from agent.state import load_state
from objectives.frame import FrameMode, ModalFrame
from objectives.path import DoorPath
from objectives.profiles import cycle_time_ops, cycle_time_s, reached_peaks, reached_peaks_ops

BOX = {"v": (1000.0, 3000.0), "a": (20000.0, 80000.0), "j": (500000.0, 2500000.0)}
LO = np.array([1000.0, 20000.0, 500000.0])
HI = np.array([3000.0, 80000.0, 2500000.0])
TD_S = 0.8
SEM = {"cycle_time": 5e-4, "vibration": 0.01}
PRIOR = CycleTimePrior.from_cell(Cell())


def _sobol(n: int, seed: int = 0) -> np.ndarray:
    return LO + qmc.Sobol(3, seed=seed).random_base2(4)[:n] * (HI - LO)


# ---------------------------------------------------------------- operator-only cycle time
@pytest.mark.parametrize("stroke_mm", [30.0, 457.08, 3000.0])
def test_operator_only_cycle_time_equals_numpy_in_every_regime(stroke_mm: float) -> None:
    rng = np.random.default_rng(0)
    v, a, j = (rng.uniform(lo, hi, 5000) for lo, hi in ((300, 6000), (5e3, 1.5e5), (1e5, 8e6)))
    np.testing.assert_allclose(cycle_time_ops(stroke_mm, v, a, j, 0.05),
                               cycle_time_s(stroke_mm, v, a, j, 0.05), rtol=1e-12)
    for ops, ref in zip(reached_peaks_ops(stroke_mm, v, a, j), reached_peaks(stroke_mm, v, a, j),
                        strict=True):
        np.testing.assert_allclose(ops, ref, rtol=1e-12)
    assert cycle_time_ops(stroke_mm, 2000.0, 5e4, 2.5e6, 0.05) == pytest.approx(
        float(cycle_time_s(stroke_mm, 2000.0, 5e4, 2.5e6, 0.05)), rel=1e-12)


def test_operator_only_cycle_time_runs_on_torch_with_gradients() -> None:
    X = torch.as_tensor(_sobol(16), dtype=torch.float64).requires_grad_(True)
    T = PRIOR(X)
    np.testing.assert_allclose(T.detach().numpy(),
                               cycle_time_s(PRIOR.stroke_mm, *_sobol(16).T, PRIOR.dwell_s), rtol=1e-12)
    T.sum().backward()
    # Central differences of the numpy version, per input (away from regime kinks: smooth here).
    x0 = _sobol(16)
    for d in range(3):
        h = 1e-6 * x0[:, d]
        up, down = x0.copy(), x0.copy()
        up[:, d] += h
        down[:, d] -= h
        fd = (cycle_time_s(PRIOR.stroke_mm, *up.T, PRIOR.dwell_s)
              - cycle_time_s(PRIOR.stroke_mm, *down.T, PRIOR.dwell_s)) / (2 * h)
        np.testing.assert_allclose(X.grad[:, d].numpy(), fd, rtol=1e-4, atol=1e-14)
    assert torch.all(X.grad[:, 0] < 0)  # faster is shorter


def test_prior_is_the_simulated_cells_cycle_time() -> None:
    assert PRIOR.stroke_mm == pytest.approx(DoorPath().length_mm)
    T, _ = SimulatedCell().true_features_many(_sobol(5))
    np.testing.assert_allclose(PRIOR(_sobol(5)), T, rtol=1e-12)
    assert CycleTimePrior.from_options(json.loads(json.dumps(PRIOR.as_options()))) == PRIOR
    with pytest.raises(ValueError, match="stroke_mm"):
        CycleTimePrior(0.0, 0.05)


# ---------------------------------------------------------------- config
def test_prior_is_on_by_default_with_the_fused_mode_and_needs_it() -> None:
    assert Config().campaign.surrogate == "physics" and cycle_time_prior_for(Config()) == PRIOR
    constrained = parse_config({"campaign": {"acquisition": "constrained"}})
    assert constrained.campaign.surrogate == "plain" and cycle_time_prior_for(constrained) is None
    assert cycle_time_prior_for(parse_config({"campaign": {"surrogate": "plain"}})) is None
    config = parse_config({"campaign": {"surrogate": "cycle_time"}})
    assert cycle_time_prior_for(config) == PRIOR
    with pytest.raises(ConfigError, match=r"surrogate.*fused"):
        parse_config({"campaign": {"surrogate": "cycle_time", "acquisition": "constrained"}})


# ---------------------------------------------------------------- the GP on top
def test_prior_cuts_the_cycle_time_loo_error_on_ten_sobol_points() -> None:
    X = _sobol(10)
    T, A = SimulatedCell().true_features_many(X)
    rng = np.random.default_rng(0)
    Y = np.c_[T + rng.normal(0, SEM["cycle_time"], 10), A + rng.normal(0, SEM["vibration"], 10)]
    Yvar = np.broadcast_to([SEM["cycle_time"] ** 2, SEM["vibration"] ** 2], Y.shape)
    plain = TwoKernelGPR(BOX).fit(X, Y, Yvar).loo_summary()["cycle_time"]
    physics_gp = TwoKernelGPR(BOX, cycle_time_prior=PRIOR).fit(X, Y, Yvar)
    physics = physics_gp.loo_summary()["cycle_time"]
    assert plain["rmse_over_std"] > 0.1  # today: tens of % of the spread
    assert physics["rmse"] < 0.1 * plain["rmse"]
    assert physics["rmse"] < 3 * SEM["cycle_time"]  # the noise, no more
    # Predictions away from the data carry T_model; samples too; vibration untouched.
    X_new = LO + np.random.default_rng(1).random((50, 3)) * (HI - LO)
    T_new, _ = SimulatedCell().true_features_many(X_new)
    mean, std = physics_gp.predict(X_new)
    assert np.max(np.abs(mean[:, 0] - T_new)) < 3e-3
    assert np.all(std[:, 0] < 3e-3)
    draws = physics_gp.sample(X_new[:4], 64, seed=0)
    np.testing.assert_allclose(draws[..., 0].mean(axis=0), mean[:4, 0], atol=1e-3)
    plain_gp = TwoKernelGPR(BOX).fit(X, Y, Yvar)
    np.testing.assert_allclose(physics_gp.predict(X_new)[0][:, 1], plain_gp.predict(X_new)[0][:, 1])


# ---------------------------------------------------------------- inside the BoTorch model
def test_the_model_adds_the_prior_and_its_gradient_and_the_search_uses_it() -> None:
    X = _sobol(6)
    T, A = SimulatedCell().true_features_many(X)
    Yvar = np.broadcast_to([SEM["cycle_time"] ** 2, SEM["vibration"] ** 2], (6, 2))
    gp = TwoKernelGPR(BOX, cycle_time_prior=PRIOR, keep_priors={"cycle_time": True}).fit(X, np.c_[T, A], Yvar)
    assert gp.model_.differentiable  # T_model is torch operators: optimize_acqf's gradients
    unit = torch.tensor([[0.3, 0.6, 0.4]], dtype=torch.float64, requires_grad=True)
    mean = gp.model_.posterior(unit).mean[0, 0]
    mean.backward()
    raw = torch.as_tensor(LO) + unit.detach() * torch.as_tensor(HI - LO)
    step = 1e-6
    numeric = [(PRIOR(raw + step * torch.as_tensor(HI - LO) * torch.eye(3)[d])
                - PRIOR(raw - step * torch.as_tensor(HI - LO) * torch.eye(3)[d])).item() / (2 * step)
               for d in range(3)]
    # The residual GP is flat (the simulated controller follows the time law): T_model's slope.
    np.testing.assert_allclose(unit.grad[0].numpy(), numeric, rtol=0.05, atol=1e-4)
    assert float(mean) == pytest.approx(float(PRIOR(raw)[0]), abs=3e-3)
    (proposal,) = propose(gp, TD_S, seed=2)
    x = np.array([proposal.params[k] for k in ("v", "a", "j")])
    assert np.all(x >= LO) and np.all(x <= HI) and proposal.expected_improvement > 0


# ---------------------------------------------------------------- end to end
def test_short_cycle_time_prior_campaign_completes_and_recommends_a_feasible_point(
        write_config, tmp_path):
    cfg = write_config(budget=8, initial=4, repeats=1, extra="")
    text = cfg.read_text().replace("initial_trials = 4", 'initial_trials = 4\nsurrogate = "cycle_time"')
    cfg.write_text(text)
    config = load_config(cfg)
    assert config.campaign.surrogate == "cycle_time"
    state = Campaign(config, tmp_path / "S.json").run()
    assert len(state.counted()) == 8 and state.recommendation["feasible"]
    rec = state.recommendation
    t_rec, _ = SimulatedCell().true_features([rec["v"], rec["a"], rec["j"]])
    assert t_rec <= TD_S + 0.005
    assert rec["predicted"]["cycle_time"] == pytest.approx(t_rec, abs=3e-3)
    gp = fit_surrogate(load_state(tmp_path / "S.json"))
    assert gp.cycle_time_prior == PRIOR  # polish / status use the same model
    assert gp.loo_summary()["cycle_time"]["rmse"] < 3e-3


def test_the_frame_fit_starts_from_the_last_multistart_only_between_two_full_fits():
    frame = ModalFrame((FrameMode(7.6, 0.02, 0.01), FrameMode(21.0, 0.03, -0.004)))
    m = FULL_FIT_UNTIL
    record = json.loads(json.dumps(multistart_record(frame, m)))  # as the state file holds it
    assert frame_start(record, m + 1) == frame  # exactly: JSON keeps every bit of a float
    assert frame_start(record, m + FULL_FIT_EVERY - 1) == frame
    assert frame_start(record, m + FULL_FIT_EVERY) is None  # the next full fit is due
    assert frame_start(record, m) is None  # a resume at the full fit repeats it
    assert frame_start(record, m - 1) is None  # fewer trials than it saw (a trial was dropped)
    early = multistart_record(frame, m - 1)
    assert frame_start(early, m) is None  # below FULL_FIT_UNTIL every fit is full
    assert frame_start(None, m + 1) is None


def test_the_model_choice_is_reused_between_two_full_fits_only():
    m = FULL_FIT_UNTIL
    record = {"trials": m, "cycle_time": True, "vibration": False}
    assert reused_choice(record, m + 1) == {"cycle_time": True, "vibration": False}
    assert reused_choice(record, m + FULL_FIT_EVERY - 1) == {"cycle_time": True, "vibration": False}
    assert reused_choice({"trials": m, "vibration": True}, m + 1) == {"vibration": True}
    for n in (m - 1, m, m + FULL_FIT_EVERY):  # a dropped trial, a resume at the full fit, the next one
        assert reused_choice(record, n) is None
    assert reused_choice({**record, "trials": m - 1}, m) is None
    assert reused_choice(None, m + 1) is None


BROKEN_FRAMES = [{"trials": 9}, {"trials": "nine", "modes": [[7.6, 0.02, 0.01]]},
                 {"trials": 9, "modes": [[7.6, 0.02]]}, {"trials": 9, "modes": [[-7.6, 0.02, 0.01]]},
                 {"trials": 9, "modes": []}, ["not", "a", "record"]]
BROKEN_CHOICES = [{"vibration": True}, {"trials": "eight", "vibration": True},
                  {"trials": 8, "vibration": "yes"}, ["not", "a", "record"]]


@pytest.mark.parametrize(("reader", "name", "record"),
                         [(frame_start, "cell.frame_multistart", r) for r in BROKEN_FRAMES]
                         + [(reused_choice, "model_fit.choice", r) for r in BROKEN_CHOICES])
def test_a_broken_record_of_the_last_full_fit_is_refused_in_one_line(reader, name, record):
    with pytest.raises(ValueError, match=rf"^{name} is not {{trials") as caught:
        reader(record, 10)
    assert "\n" not in str(caught.value)


def test_a_campaign_with_broken_records_warns_fits_fully_and_records_that_fit(tmp_path, caplog):
    from agent.ledger import choice_record, physics_priors
    from agent.state import load_state
    from benchmarks.bench_speed import simulated_state

    path, n = tmp_path / "S.json", FULL_FIT_UNTIL + 1
    simulated_state(Config(), n, path)
    state = load_state(path)
    state.cell = {"frame_multistart": {"trials": n - 1, "modes": "hand-edited"}}
    state.model_fit = {"choice": {"trials": n - 1, "vibration": "hand-edited"}}
    priors = physics_priors(state, str(path))
    gp = fit_surrogate(state, str(path), priors=priors)
    assert "cell.frame_multistart is not" in caplog.text and "the frame fit multi-starts" in caplog.text
    assert "model_fit.choice is not" in caplog.text and "the model choice is made afresh" in caplog.text
    assert priors.frame_multistart == multistart_record(priors.vibration.identified_frame, n)
    assert set(choice_record(gp, n)) == {"trials", "cycle_time", "vibration"}  # compared: recorded anew


def test_between_full_fits_the_frame_fit_starts_from_the_multistart_and_lands_where_it_would(tmp_path):
    from agent.ledger import physics_priors
    from agent.state import load_state
    from benchmarks.bench_speed import simulated_state

    path, n = tmp_path / "S.json", FULL_FIT_UNTIL + 1
    simulated_state(Config(), n, path)
    state = load_state(path)
    earlier = physics_priors(state.model_copy(update={"trials": state.trials[:-1]}), str(path))
    state.cell = {"frame_multistart": earlier.frame_multistart}
    between = physics_priors(state, str(path))
    assert between.frame_multistart == earlier.frame_multistart  # the record stays the full fit's
    state.cell = None
    full = physics_priors(state, str(path))  # multi-started on all n trials
    assert full.frame_multistart["trials"] == n
    fitted = [prior.vibration.frame.parameters() for prior in (earlier, between, full)]
    assert not np.allclose(fitted[0], fitted[2], rtol=1e-4)  # the n-th trial moves the frame
    np.testing.assert_allclose(fitted[1], fitted[2], rtol=1e-5)  # and the started fit follows it


@pytest.mark.parametrize("variant", ["burst", "profile", "noise", "law"])
def test_phi_over_threads_gives_the_same_numbers(variant: str) -> None:
    """A proposal's candidates' φ in two threads (``phi_threads``): the same chunks of rows, so
    no bit changes, also where a row's last bits depend on its batch (the profile's and the
    amplitude law's products); one chunk, and threads started inside the block, stay in one
    thread."""
    import threading

    import objectives.frame as frame_module
    from agent.model.priors import VibrationPrior, phi_threads
    from objectives.backbone import AmplitudeLaw
    from objectives.cell_fit import ProfileFilter
    from objectives.frame import CHUNK_ROWS, FrameMode, ModalFrame
    from objectives.path import DoorPath

    options = {"burst": {}, "profile": {"profile": ProfileFilter(0.03, 15.0, 0.7)},
               "noise": {"sensor_noise": (0.05, 1000.0)},
               "law": {"amplitude_law": AmplitudeLaw((0.05, 1.5), (7.6, 6.6), (0.03, 0.03), -0.7, -15.0, 40)}}
    frame = ModalFrame((FrameMode(7.6, 0.02, 0.01), FrameMode(21.0, 0.03, 0.004)))
    prior = VibrationPrior(DoorPath(), 0.05, frame, 0.05, 4, 44.8, z_gain=0.1, **options[variant])
    rng = np.random.default_rng(7)
    X = np.array([1000.0, 20000.0, 5e5]) + rng.random((2 * CHUNK_ROWS + 37, 3)) * [2000.0, 6e4, 2e6]
    alone = prior(X)
    callers: list[int] = []
    one_period = frame_module._one_period

    def counted(*args: object) -> object:
        callers.append(threading.get_ident())
        return one_period(*args)

    frame_module._one_period = counted  # type: ignore[assignment]
    try:
        with phi_threads(2):
            split = prior(X)
            assert len(callers) == 3 and len(set(callers)) == 2
            callers.clear()
            prior(X[:CHUNK_ROWS])
            inside = threading.Thread(target=prior, args=(X,))
            inside.start()
            inside.join()
            assert len(callers) == 4 and len(set(callers)) == 2  # the short call, then the thread's
    finally:
        frame_module._one_period = one_period
    assert np.array_equal(split, alone)
