"""The self-calibrating prior: the cell identified from the trials, the mismatch line, the
model choice between the physics prior and the plain GP (issue 13)."""

from __future__ import annotations

import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from adapters import MotionParams
from adapters.simulated import SimulatedCell
from agent.config import Cell, parse_config
from agent.measure import trial_features
from agent.model.priors import CellEstimate, CycleTimePrior, VibrationPrior, identify_cell
from agent.model.surrogate import PRIOR_LPD_MARGIN, TwoKernelGPR
from objectives.cell_fit import effective_path, fit_time_law
from objectives.frame import FrameMode, ModalFrame
from objectives.path import DoorPath
from objectives.profiles import cycle_time_s

BOX = {"v": (1000.0, 3000.0), "a": (20000.0, 80000.0), "j": (500000.0, 2500000.0)}
# Three Sobol-like trials spread over the box (the campaign's start).
THREE = np.array([[1950.0, 55600.0, 1.489e6], [2271.0, 30300.0, 2.21e6], [2847.0, 65300.0, 0.73e6]])
STRAIGHT_512 = ((0.0, -256.0, -900.0), (0.0, 256.0, -900.0))


def _measure(cell: SimulatedCell, X: np.ndarray) -> tuple[np.ndarray, np.ndarray, list]:
    T, sem, recordings = [], [], []
    for x in X:
        recs = cell.run_trial(MotionParams(*x), repeats=4)
        features = trial_features(recs)
        T.append(features.mean["cycle_time_s"])
        sem.append(features.sem["cycle_time_s"])
        recordings.append(recs)
    return np.array(T), np.array(sem), recordings


@pytest.mark.parametrize(("path_mm", "blend_mm", "dwell_s"), [
    (DoorPath().points_mm, 50.0, 0.05),  # the paper's door path
    (STRAIGHT_512, 0.0, 0.08),  # a straight 512 mm stroke with another dwell
    (((0.0, -200.0, -960.0), (0.0, -200.0, -900.0), (0.0, 200.0, -900.0), (0.0, 200.0, -960.0)), 30.0, 0.03),
])
def test_stroke_and_dwell_are_recovered_within_one_percent_from_three_trials(
    path_mm, blend_mm, dwell_s
) -> None:
    cell = SimulatedCell(seed=3, path_mm=path_mm, blend_radius_mm=blend_mm, dwell_s=dwell_s)
    T, sem, _ = _measure(cell, THREE)
    fit = fit_time_law(THREE, T, sem)
    assert fit.stroke_mm == pytest.approx(cell.path.length_mm, rel=0.01)
    assert fit.dwell_s == pytest.approx(dwell_s, rel=0.01)
    assert fit.n_trials == 3 and fit.rms_residual_s < 1e-3


def test_time_law_fit_refuses_what_it_cannot_separate() -> None:
    X = np.array([[2000.0, 5e4, 1e6], [2000.0, 6e4, 2e6]])  # one speed: L/v and the dwell are one
    T = cycle_time_s(457.0, X[:, 0], X[:, 1], X[:, 2], 0.05)
    with pytest.raises(ValueError, match="too alike"):
        fit_time_law(X, T, [5e-4, 5e-4])
    with pytest.raises(ValueError, match=">= 2 trials"):
        fit_time_law(X[:1], T[:1], [5e-4])


def test_effective_path_keeps_the_shape_and_meets_the_stroke() -> None:
    door = DoorPath()
    longer = effective_path(door, 520.0, 300.0)  # same span, more lift
    assert longer.length_mm == pytest.approx(520.0, rel=1e-6)
    assert np.ptp(np.asarray(longer.points_mm)[:, 1]) == pytest.approx(300.0)
    straight = effective_path(door, 512.0, 505.0)  # the span is the stroke: no lift
    assert len(straight.points_mm) == 2 and straight.length_mm == pytest.approx(512.0)


def test_a_right_config_keeps_its_cell_and_a_wrong_one_is_named() -> None:
    right = SimulatedCell(seed=1)
    T, sem, recs = _measure(right, THREE)
    kept = identify_cell(Cell(), THREE, T, sem, recs)
    assert kept.mismatches == () and kept.path == CellEstimate.from_config(Cell()).path
    assert kept.measured["stroke_mm"]["value"] == pytest.approx(right.path.length_mm, rel=0.01)

    wrong = SimulatedCell(seed=1, path_mm=STRAIGHT_512, blend_radius_mm=0.0, dwell_s=0.08)
    T, sem, recs = _measure(wrong, THREE)
    found = identify_cell(Cell(), THREE, T, sem, recs)
    assert {m.split()[0] for m in found.mismatches} >= {"stroke", "dwell"}
    assert "457 mm vs 512" in found.mismatches[0]
    assert found.path.length_mm == pytest.approx(512.0, rel=0.01)
    assert found.dwell_s == pytest.approx(0.08, rel=0.01)
    assert np.ptp(np.asarray(found.path.points_mm)[:, 1]) == pytest.approx(512.0, rel=0.03)


def _true_trials(cell: SimulatedCell, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``n`` random points of the box with the cell's noise-free features and small noise."""
    rng = np.random.default_rng(seed)
    lo, hi = np.array([v[0] for v in BOX.values()]), np.array([v[1] for v in BOX.values()])
    X = lo + rng.random((n, 3)) * (hi - lo)
    T, A = cell.true_features_many(X)
    Y = np.column_stack([T + 2e-4 * rng.standard_normal(n), A * (1 + 0.01 * rng.standard_normal(n))])
    return X, Y, np.column_stack([np.full(n, 4e-8), (0.01 * A) ** 2])


def _vibration_prior(modes: list[tuple[float, float, float]]) -> VibrationPrior:
    frame = ModalFrame(tuple(FrameMode(*m) for m in modes))
    return VibrationPrior(DoorPath(), 0.05, frame, floor_m_s2=0.05, n_cycles=4, lowpass_hz=44.8)


def test_model_choice_follows_the_prior_where_it_is_right_and_drops_it_where_it_is_wrong() -> None:
    cell = SimulatedCell(seed=0)
    X, Y, Yvar = _true_trials(cell, 20)
    true_modes = [(m.freq_hz, m.damping, m.gain) for m in cell.options.frame.modes]
    right = TwoKernelGPR(BOX, cycle_time_prior=CycleTimePrior.from_cell(Cell()),
                         vibration_prior=_vibration_prior(true_modes)).fit(X, Y, Yvar)
    for name in ("cycle_time", "vibration"):
        assert right.prior_choice_[name]["prior"], (name, right.prior_choice_[name])
    assert right.vibration_prior_ is not None and right.cycle_time_prior_ is not None

    # A frame model of another cell (its resonance at 4 Hz, not 7.6): φ's valleys are in the
    # wrong places and log(A/φ) is rougher than A itself.
    wrong = TwoKernelGPR(BOX, vibration_prior=_vibration_prior([(4.0, 0.02, 0.01)])).fit(X, Y, Yvar)
    choice = wrong.prior_choice_["vibration"]
    assert choice["lpd_plain"] > choice["lpd_prior"] + PRIOR_LPD_MARGIN, choice
    assert not choice["prior"] and wrong.vibration_prior_ is None
    plain = TwoKernelGPR(BOX).fit(X, Y, Yvar)  # what the campaign then follows
    np.testing.assert_allclose(wrong.predict(X[:3])[0], plain.predict(X[:3])[0], rtol=1e-6)


def test_a_kept_choice_fits_only_the_chosen_gp_and_is_the_comparing_fit() -> None:
    """``keep_priors`` (a campaign between two full fits): the output follows the given choice,
    even against what a comparison would choose, without the GP it would be compared with; the
    GP it fits is the comparing fit's own (same seed, same data)."""
    cell = SimulatedCell(seed=0)
    X, Y, Yvar = _true_trials(cell, 20)
    wrong_phi = _vibration_prior([(4.0, 0.02, 0.01)])
    compared = TwoKernelGPR(BOX, cycle_time_prior=CycleTimePrior.from_cell(Cell()),
                            vibration_prior=wrong_phi).fit(X, Y, Yvar)
    assert compared.prior_choice_["cycle_time"]["prior"] and not compared.prior_choice_["vibration"]["prior"]
    same = TwoKernelGPR(BOX, cycle_time_prior=CycleTimePrior.from_cell(Cell()), vibration_prior=wrong_phi,
                        keep_priors={"cycle_time": True, "vibration": False}).fit(X, Y, Yvar)
    assert same.prior_choice_ == {"cycle_time": {"prior": True, "reused": True},
                                  "vibration": {"prior": False, "reused": True}}
    assert same.vibration_prior_ is None and same.cycle_time_prior_ is not None
    assert same.hyperparameters() == compared.hyperparameters()
    np.testing.assert_array_equal(same.predict(X)[0], compared.predict(X)[0])

    followed = TwoKernelGPR(BOX, vibration_prior=wrong_phi, keep_priors={"vibration": True}).fit(X, Y, Yvar)
    assert followed.vibration_prior_ is wrong_phi  # the given choice, not the comparison's


def _mismatched_campaign(tmp_path: Path, budget: int, warnings: list[str]):
    from agent.campaign import Campaign

    config = parse_config({
        "campaign": {"budget": budget, "repeats": 2, "confirm_repeats": 2, "seed": 0},
        "objective": {"cycle_time_max_s": 0.8},
    })  # no [cell]: the default door path is assumed

    def executed_cell(_: dict) -> SimulatedCell:  # the robot runs a straight stroke instead
        return SimulatedCell(seed=0, path_mm=STRAIGHT_512, blend_radius_mm=0.0, dwell_s=0.08)

    return Campaign(config, tmp_path / "S.json", adapter_factory=executed_cell, warn=warnings.append)


def test_the_mismatch_line_appears_once_lands_in_the_state_and_the_ledger_records_the_choice(
    tmp_path,
) -> None:
    from agent.state import load_state

    warnings: list[str] = []
    _mismatched_campaign(tmp_path, 5, warnings).run()
    _mismatched_campaign(tmp_path, 6, warnings).run()  # resumed with a larger budget
    assert len(warnings) == 1, warnings
    assert "stroke 457 mm vs 512" in warnings[0] and "\n" not in warnings[0]
    state = load_state(tmp_path / "S.json")
    assert state.cell["warned"] and any(m.startswith("dwell 50 ms vs 80") for m in state.cell["mismatches"])
    assert state.cell["measured"]["stroke_mm"]["value"] == pytest.approx(512.0, rel=0.01)
    assert -0.5 <= state.cell["z_gain"] <= 0.5  # the vertical drive the prior used (0: none)
    assert not state.cell["frame_law"]["significant"]  # a linear frame: nothing said of it
    assert state.cell["sensor_noise"] is None  # the datasheet's noise: nothing said of it either
    model_trials = [t for t in state.trials if t.kind == "model"]
    assert model_trials and all(t.surrogate and t.surrogate["cycle_time"]["used"] in ("physics", "plain")
                                for t in model_trials)


def test_blended_path_meets_the_stroke_with_another_radius() -> None:
    from objectives.cell_fit import blended_path

    door = DoorPath()
    tighter = DoorPath(door.points_mm, 30.0)
    found = blended_path(door, tighter.length_mm, 300.0)
    assert found is not None and found.blend_radius_mm == pytest.approx(30.0, rel=1e-4)
    assert blended_path(door, 800.0, 300.0) is None  # longer than any blend of these corners
    assert blended_path(DoorPath(STRAIGHT_512, 0.0), 600.0, 512.0) is None  # no corner to blend


def test_another_blend_is_told_from_another_lift_by_the_platform_signal() -> None:
    cell = SimulatedCell(seed=2, blend_radius_mm=30.0, dwell_s=0.10)
    T, sem, recs = _measure(cell, THREE)
    found = identify_cell(Cell(), THREE, T, sem, recs)
    assert found.path.blend_radius_mm == pytest.approx(30.0, rel=0.1)
    assert np.asarray(found.path.points_mm)[1, 2] == pytest.approx(-860.0, abs=1.0)  # the lift kept
    assert any(m.startswith("blend 50 mm vs 30") for m in found.mismatches)


def test_status_names_the_vertical_drive_the_prior_uses() -> None:
    from agent.cli import _cell_line

    cell = {"measured": {"stroke_mm": {"value": 457.0, "sd": 1.0}}, "configured": {"stroke_mm": 457.0},
            "mismatches": [], "z_gain": -0.15}
    assert _cell_line(cell).endswith("as configured; frame driven by a_Y − 0.15·a_Z")
    del cell["z_gain"]  # a state from before the vertical drive
    assert _cell_line(cell).endswith("as configured")


def test_status_says_the_mismatch_as_the_warning_does() -> None:
    from rich.text import Text

    from agent.cli import _cell_line

    cell = SimulatedCell(seed=1, path_mm=STRAIGHT_512)
    T, sem, recs = _measure(cell, THREE)
    found = identify_cell(Cell(), THREE, T, sem, recs)
    stroke = next(m for m in found.mismatches if m.startswith("stroke"))
    markup = _cell_line({"configured": found.configured, "measured": found.measured,
                         "mismatches": list(found.mismatches)})
    line = Text.from_markup(markup).plain  # as the console prints it
    assert stroke in line
    assert line.endswith("differs from the config's [cell]; the prior uses the measured one")


# --------------------------------------------------------------------------- vertical drive's sign
SHORT_DOOR = ((0.0, -100.0, -960.0), (0.0, -100.0, -860.0), (0.0, 100.0, -860.0), (0.0, 100.0, -960.0))
STIFF_SHORT = {"frame": {"modes": [{"freq_hz": 10.5, "damping": 0.012, "gain": 0.008},
                                   {"freq_hz": 29.0, "damping": 0.02, "gain": 0.006}]}}
# The first six trials of a campaign on that cell (benchmark stiff_short, loose Td, seed 5): the
# later ones crowd the ridge T = Td, where the peaks of κ and −κ are nearly alike.
CROWDED = np.array([[1961.0, 27036.0, 747979.0], [2823.0, 72120.0, 1578157.0], [2070.0, 36291.0, 1115734.0],
                    [2132.0, 30705.0, 943600.0], [2125.0, 27340.0, 1154859.0], [2122.0, 26994.0, 1200950.0]])


def test_the_frame_imu_waveforms_give_the_vertical_drive_on_crowded_trials() -> None:
    """The simulator pushes the frame with +0.1·a_Z through the mount. On these trials the peaks
    of the vibration index alone fitted κ < 0 (−0.16 on 5 of 6 cell seeds: κ and −κ swap the two
    moves' peaks); the frame IMU's waveforms give the mount's coupling."""
    cell = SimulatedCell(STIFF_SHORT, path_mm=SHORT_DOOR, seed=0)
    recordings = [cell.run_trial(MotionParams(*x), repeats=4) for x in CROWDED]
    vibrations = [trial_features(r).mean["vibration"] for r in recordings]
    prior = VibrationPrior.identify(CellEstimate.from_config(Cell(path_mm=SHORT_DOOR)), recordings, CROWDED,
                                    vibrations)
    assert prior.z_gain == pytest.approx(0.1, abs=0.03)


# --------------------------------------------------------------------------- executed profile
# A controller's set-point smoothing and a servo's lag (the servo_lag_filter benchmark cell).
LAGGED = {"executed": {"smoothing_ms": 30.0, "servo_bandwidth_hz": 15.0}}
LO, HI = (np.array([BOX[k][i] for k in "vaj"]) for i in (0, 1))


def test_the_executed_profile_is_the_modelled_one_through_its_filter() -> None:
    from objectives.cell_fit import SYNTHETIC_FS_HZ, ProfileFilter, executed_platform_acc

    fs, f0 = SYNTHETIC_FS_HZ, 12.5
    t = np.arange(0.0, 4.0, 1.0 / fs)
    burst = np.where(t < 2.0, np.sin(2 * np.pi * f0 * t), 0.0)  # 25 cycles, then rest
    profile = ProfileFilter(0.03, 10.0, 0.7)
    out = executed_platform_acc(burst, fs, profile)
    steady = (t > 1.0) & (t < 2.0)  # the filter's transient (< 0.1 s) long gone
    assert np.abs(out[steady]).max() == pytest.approx(abs(profile.response(f0)), rel=2e-3)
    assert np.abs(out[t > 3.0]).max() < 1e-6  # the lag rings out in the rest, not wrapped round
    np.testing.assert_array_equal(executed_platform_acc(burst, fs, None), burst)


def test_the_profile_filter_is_the_simulators_and_the_critically_damped_low_pass() -> None:
    """ProfileFilter's response against scipy's discretised filters of the simulator
    (adapters/sim_effects.py) and against servo_lowpass at ζ = 1, T = 0."""
    from scipy import signal as sps

    from adapters.sim_effects import ExecutedOptions, profile_filters
    from objectives.cell_fit import ProfileFilter, servo_lowpass

    fs = 2000.0
    f = np.array([1.0, 5.0, 10.0, 20.0, 30.0])
    h = np.ones(f.size, dtype=complex)
    for b, a in profile_filters(ExecutedOptions(smoothing_ms=30.0, servo_bandwidth_hz=15.0), fs):
        h *= sps.freqz(b, a, worN=f, fs=fs)[1]
    np.testing.assert_allclose(np.abs(ProfileFilter(0.03, 15.0, 0.7).response(f)), np.abs(h),
                               rtol=0.02, atol=1e-3)
    np.testing.assert_allclose(ProfileFilter(0.0, 12.0, 1.0).response(f), servo_lowpass(f, 12.0), rtol=1e-12)
    for bad in ((-0.01, 10.0, 0.7), (0.0, 0.0, 0.7), (0.0, 10.0, float("nan"))):
        with pytest.raises(ValueError, match=r"smoothing_s|servo_hz|servo_damping"):
            ProfileFilter(*bad)


def _profile_pairs(shape: object, seed: int = 0) -> tuple[list, list, float]:
    """Ideal S-curve platform signals of three trials and the same through ``shape`` (a
    ProfileFilter or scipy's (b, a) at the signals' rate), with the platform IMU's noise."""
    from scipy import signal as sps

    from objectives.cell_fit import executed_platform_acc, synthetic_platform_acc

    fs, rng, cell = 200.0, np.random.default_rng(seed), CellEstimate.from_config(Cell())
    commanded = [synthetic_platform_acc(cell.path, x, cell.dwell_s, cell.n_cycles, fs, cell.lowpass_hz)
                 for x in THREE]
    if isinstance(shape, tuple):
        executed = [sps.lfilter(*shape, s) for s in commanded]
    else:
        executed = [executed_platform_acc(s, fs, shape) for s in commanded]
    return [e + rng.normal(0.0, 0.02, e.size) for e in executed], commanded, fs


@pytest.mark.parametrize("truth", [(0.03, 15.0, 0.7), (0.0, 9.0, 0.4), (0.06, 40.0, 0.7), (0.0, 6.0, 3.0)])
def test_the_profile_filters_shape_is_recovered_from_three_trials(truth: tuple[float, float, float]) -> None:
    """A set-point moving average and a servo (the simulator's), a resonant servo, a long moving
    average alone, an overdamped servo that acts as a first-order lag: the fitted magnitude
    within 5 % of the true one up to 25 Hz, where the harmonics that drive the frame lie."""
    from objectives.cell_fit import ProfileFilter, fit_profile_filter

    measured, commanded, fs = _profile_pairs(ProfileFilter(*truth))
    fitted = fit_profile_filter(measured, commanded, fs)
    f = np.linspace(1.0, 25.0, 49)
    true_gain = np.abs(ProfileFilter(*truth).response(f))
    np.testing.assert_allclose(np.abs(fitted.response(f)), true_gain, rtol=0.0, atol=0.05 * true_gain.max())


def test_a_filter_outside_the_family_is_fitted_closer_than_the_critically_damped_low_pass() -> None:
    """A 4th-order Butterworth at 12 Hz (no moving average, no 2nd-order servo): the fitted
    shape's magnitude within 0.15 of the true one up to 25 Hz (0.11, a 10 % bump at 9 Hz
    bought for the steep fall after 12 Hz), less than half the error of the critically damped
    low-pass of the bandwidth fit alone (0.35)."""
    from scipy import signal as sps

    from objectives.cell_fit import fit_profile_bandwidth, fit_profile_filter, servo_lowpass

    b, a = sps.butter(4, 12.0, fs=200.0)
    measured, commanded, fs = _profile_pairs((b, a))
    bandwidth = fit_profile_bandwidth(measured, commanded, fs)
    fitted = fit_profile_filter(measured, commanded, fs)
    f = np.linspace(1.0, 25.0, 49)
    true_gain = np.abs(sps.freqz(b, a, worN=f, fs=fs)[1])
    shape_error = np.abs(np.abs(fitted.response(f)) - true_gain).max()
    assert shape_error < 0.15
    assert shape_error < 0.5 * np.abs(np.abs(servo_lowpass(f, bandwidth)) - true_gain).max()


@pytest.mark.parametrize("seed", [0, 1])
def test_a_cell_that_runs_the_s_curve_gets_no_profile_filter(seed: int) -> None:
    """The bandwidth gate: the simulator's ideal profile (only the IMUs' own filters and noise)
    gives no filter, so φ drives the frame with the S-curve itself."""
    cell = SimulatedCell(seed=seed)
    recordings = [cell.run_trial(MotionParams(*x), repeats=2) for x in THREE]
    vibrations = [trial_features(r).mean["vibration"] for r in recordings]
    prior = VibrationPrior.identify(CellEstimate.from_config(Cell()), recordings, THREE, vibrations)
    assert prior.profile is None


def test_a_lagged_cells_filter_is_said_once_and_kept_in_the_state(tmp_path) -> None:
    """The campaign names the fitted filter in its one mismatch line and stores its shape."""
    import re
    import warnings as _warnings

    from agent.campaign import Campaign
    from agent.state import load_state

    config = parse_config({"campaign": {"budget": 4, "repeats": 2, "confirm_repeats": 2, "seed": 0},
                           "objective": {"cycle_time_max_s": 0.8}})
    said: list[str] = []
    with _warnings.catch_warnings():
        _warnings.simplefilter("ignore")
        Campaign(config, tmp_path / "S.json", adapter_factory=lambda _: SimulatedCell(LAGGED, seed=0),
                 warn=said.append).run()
    assert len(said) == 1, said
    assert re.search(r"through a (29|30|31) ms moving average and a 1[45] Hz servo \(ζ 0\.[67]\d\)", said[0])
    profile = load_state(tmp_path / "S.json").cell["profile"]
    assert profile["smoothing_ms"] == pytest.approx(30.0, abs=3.0)
    assert profile["servo_hz"] == pytest.approx(15.0, rel=0.1)
    assert profile["servo_damping"] == pytest.approx(0.7, rel=0.15)


def test_the_frame_is_fitted_against_the_motion_the_prior_drives_it_with() -> None:
    """On a cell whose executed motion lags the S-curve, the prior fits the profile's filter and
    the frame against the filtered S-curve; φ then ranks the better half of the box as the cell's
    true vibration does. Measured over cell seeds 3–5: Spearman 0.98–0.996; with the critically
    damped low-pass of the bandwidth alone 0.90–0.95, with the frame fitted over the unfiltered
    S-curve (the low-pass counted twice) 0.73–0.76."""
    from scipy.stats import qmc, spearmanr

    cell = SimulatedCell(LAGGED, seed=3)
    X = LO + qmc.Sobol(3, seed=5).random_base2(4)[:10] * (HI - LO)
    recordings = [cell.run_trial(MotionParams(*x), repeats=2) for x in X]
    vibrations = [trial_features(r).mean["vibration"] for r in recordings]
    prior = VibrationPrior.identify(CellEstimate.from_config(Cell()), recordings, X, vibrations)
    assert prior.profile is not None  # the FIR and the servo (30 ms, 15 Hz, ζ 0.7)
    assert prior.profile.smoothing_s == pytest.approx(0.03, abs=0.005)
    assert prior.profile.servo_hz == pytest.approx(15.0, rel=0.1)
    assert prior.profile.servo_damping == pytest.approx(0.7, rel=0.15)
    main = prior.frame.modes[0]
    assert main.freq_hz == pytest.approx(7.6, rel=0.02) and 0.5 < main.damping / 0.02 < 1.5
    X_test = LO + qmc.Sobol(3, seed=11).random_base2(8) * (HI - LO)
    truth = cell.true_features_many(X_test)[1]
    better = truth <= np.median(truth)
    assert spearmanr(prior(X_test[better]), truth[better]).statistic > 0.95  # low-pass alone: 0.90


# --------------------------------------------------------------------------- a frame that is not linear
# The bolted-joint frame of the benchmark (benchmarks/ttt/problems.py, nonlinear_frame).
BOLTED = {"frame": {"modes": [{"freq_hz": 7.6, "damping": 0.02, "gain": 0.01, "stiffness_ratio": 0.7,
                               "damping_growth": 0.02, "ref_amplitude_m_s2": 0.5},
                              {"freq_hz": 21.0, "damping": 0.03, "gain": 0.004}]}}


def _frame_campaign(tmp_path: Path, budget: int, options: dict, said: list[str]):
    from agent.campaign import Campaign

    config = parse_config({"campaign": {"budget": budget, "repeats": 2, "confirm_repeats": 2, "seed": 0},
                           "objective": {"cycle_time_max_s": 0.8}})
    return Campaign(config, tmp_path / "S.json", adapter_factory=lambda _: SimulatedCell(options, seed=0),
                    warn=said.append)


def test_a_bolted_joint_frame_is_said_once_kept_in_the_state_and_shown_by_status(tmp_path) -> None:
    """The ringing after the stops shows the main mode softening: one line, across a resume."""
    from rich.text import Text

    from agent.cli import _cell_line
    from agent.state import load_state

    said: list[str] = []
    _frame_campaign(tmp_path, 4, BOLTED, said).run()
    _frame_campaign(tmp_path, 5, BOLTED, said).run()  # resumed with a larger budget
    assert len(said) == 1 and "\n" not in said[0], said
    assert "the frame's main mode changes with its amplitude (7.6" in said[0]
    law = load_state(tmp_path / "S.json").cell["frame_law"]
    assert law["significant"] and law["freq_hz"][0] == pytest.approx(7.6, abs=0.1)
    # the prior's law: the ringing's two knots, then the forced trials' own, louder and softer still
    assert len(law["freq_hz"]) == 3 and law["freq_hz"][2] < law["freq_hz"][1] < law["freq_hz"][0]
    assert -0.09 < law["freq_hz"][1] / law["freq_hz"][0] - 1 < -0.01
    assert law["amplitude_m_s2"][2] > 2 * law["amplitude_m_s2"][1]
    cell = load_state(tmp_path / "S.json").cell
    assert Text.from_markup(_cell_line(cell)).plain.endswith(f"main frame mode not linear: {law['summary']}")



def test_the_ringing_of_each_recording_is_read_once_while_the_mode_moves_little() -> None:
    from agent.model import priors

    cell = SimulatedCell(BOLTED, seed=0)
    _, _, recordings = _measure(cell, THREE)
    law = priors.frame_amplitude_law(FrameMode(7.0, 0.05, 0.01), recordings)
    assert law is not None and law.significant
    known = len(priors._DECAY_WINDOWS)
    moved = FrameMode(7.01, 0.05, 0.01)
    assert priors.frame_amplitude_law(moved, recordings) == law and len(priors._DECAY_WINDOWS) == known


def test_the_prior_of_a_bolted_joint_frame_follows_its_law_and_a_linear_frames_does_not() -> None:
    """The law anchored at the trials' amplitude by the linear mode; φ is then the mode integrated
    in time, and through the state file the same."""
    import json

    from agent.transfer import _vibration_from_record, _vibration_record

    found = {}
    for name, options in (("bolted", BOLTED), ("linear", {})):
        *_, recs = _measure(SimulatedCell(options, seed=0), THREE)
        vibrations = [np.median([np.max(np.abs(r.frame_acc)) for r in rr]) for rr in recs]
        found[name] = VibrationPrior.identify(CellEstimate.from_config(Cell()), recs, THREE, vibrations)
    assert found["linear"].amplitude_law is None
    prior = found["bolted"]
    law, main = prior.amplitude_law, prior.frame.modes[prior.law_mode]
    assert law is not None and main.freq_hz == pytest.approx(7.2, abs=0.5)
    assert len(law.amplitude_m_s2) == 3 and (law.freq_hz[-1], law.damping[-1]) == (main.freq_hz, main.damping)
    assert law.freq_hz[0] == pytest.approx(7.6, abs=0.1) and law.significant
    linear = VibrationPrior(**{**prior.__dict__, "amplitude_law": None})
    assert not np.allclose(prior(THREE), linear(THREE), rtol=0.01)
    back = _vibration_from_record(json.loads(json.dumps(_vibration_record(prior))))
    assert back.amplitude_law == law and np.array_equal(back(THREE), prior(THREE))


def test_the_knot_at_the_trials_amplitude_is_fitted_to_them_from_five_trials_on() -> None:
    """Eight trials of the bolted-joint cell: the law's knot at their amplitude, fitted to their
    vibrations, explains them better than the linear mode does (a smaller spread of log(A/φ)), is
    softer than that average mode, and ranks the cell's true vibration better over the box."""
    from scipy import stats

    from agent.model import priors

    cell = SimulatedCell(BOLTED, seed=0)
    unit = np.random.default_rng(1).random((8, 3))
    box = np.array([[1000.0, 2e4, 5e5], [3000.0, 8e4, 2.5e6]])
    X = box[0] + unit * (box[1] - box[0])
    *_, recs = _measure(cell, X)
    vibrations = np.array([trial_features(rr).mean["vibration"] for rr in recs])
    estimate = CellEstimate.from_config(Cell())
    fitted = VibrationPrior.identify(estimate, recs, X, vibrations)
    anchored = VibrationPrior.identify(estimate, recs[:4], X[:4], vibrations[:4])  # below 5: the linear mode
    main = anchored.frame.modes[anchored.law_mode]
    assert priors.LAW_KNOT_MIN_TRIALS == 5
    assert anchored.amplitude_law.freq_hz[-1] == main.freq_hz
    assert anchored.amplitude_law.damping[-1] == main.damping
    law, mode = fitted.amplitude_law, fitted.frame.modes[fitted.law_mode]
    ringing = replace(law, **{k: getattr(law, k)[:2] for k in ("amplitude_m_s2", "freq_hz", "damping")})
    linear_knot = replace(fitted, amplitude_law=ringing.anchored(law.amplitude_m_s2[-1], mode.freq_hz,
                                                                 mode.damping))
    assert len(law.freq_hz) == 3 and law.freq_hz[-1] < 0.98 * mode.freq_hz

    def spread(prior: VibrationPrior) -> float:
        return float(np.std(np.log(vibrations) - np.log(prior(X))))

    assert spread(fitted) < 0.8 * spread(linear_knot)
    candidates = box[0] + np.random.default_rng(2).random((256, 3)) * (box[1] - box[0])
    true = cell.true_features_many(candidates)[1]
    better = true <= np.quantile(true, 0.25)

    def rank(prior: VibrationPrior) -> float:
        return stats.spearmanr(prior(candidates)[better], true[better])[0]

    assert rank(fitted) > rank(linear_knot) + 0.005  # 0.971 against 0.963


def test_the_law_is_read_for_the_mode_that_dominates_the_trials_response() -> None:
    """A heavily damped 6.8 Hz mode outweighs a sharp 21 Hz one in the trials' response although
    the 21 Hz one has the higher resonance peak |g|/2ζ: its ringing is the one read for a law."""
    frame = ModalFrame((FrameMode(6.8, 0.08, 0.01), FrameMode(21.0, 0.03, 0.004)))
    cell = CellEstimate.from_config(Cell())
    prior = VibrationPrior(cell.path, cell.dwell_s, frame, 0.01, cell.n_cycles, cell.lowpass_hz)
    amplitudes = prior.mode_amplitudes(THREE)
    assert frame.main_mode == 1 and int(np.argmax(amplitudes)) == 0
    assert amplitudes[0] > 1.2 * amplitudes[1]
    one = replace(prior, frame=ModalFrame(frame.modes[:1]))  # a mode's amplitude is its own response
    assert one.mode_amplitudes(THREE)[0] == amplitudes[0]


def test_a_mode_whose_ringing_shows_no_law_hands_over_to_the_next() -> None:
    """The bolted cell's 21 Hz mode is linear: read first, it passes no gate and the law is the
    7.6 Hz mode's; read alone, there is none (the prior stays linear, its law_mode that mode)."""
    from agent.model import priors

    *_, recs = _measure(SimulatedCell(BOLTED, seed=0), THREE)
    vibrations = np.array([trial_features(rr).mean["vibration"] for rr in recs])
    found = VibrationPrior.identify(CellEstimate.from_config(Cell()), recs, THREE, vibrations)
    linear = replace(found, amplitude_law=None)
    high = int(np.argmax([m.freq_hz for m in linear.frame.modes]))
    low = 1 - high
    assert linear.frame.modes[high].freq_hz > 15 > linear.frame.modes[low].freq_hz
    amplitudes = linear.mode_amplitudes(THREE)
    handed = priors._with_amplitude_law(linear, linear, (high, low), amplitudes, recs, THREE, vibrations)
    assert handed.law_mode == low and handed.amplitude_law is not None and handed.amplitude_law.significant
    alone = priors._with_amplitude_law(linear, linear, (high,), amplitudes, recs, THREE, vibrations)
    assert alone.amplitude_law is None and alone.law_mode == high


# ---------------------------------------------------------------- the sensor's noise (method §9.9)
_NOISY_IMU = {"noise_ug_rthz": 2500.0}


def _measured_trials(cell: SimulatedCell, n: int) -> tuple[np.ndarray, np.ndarray, list[list]]:
    lo, hi = BOX_LO_HI
    X = lo + np.random.default_rng(1).random((n, 3)) * (hi - lo)
    recordings = [cell.run_trial(MotionParams(*x), repeats=4) for x in X]
    return X, np.array([trial_features(r).mean["vibration"] for r in recordings]), recordings


BOX_LO_HI = (np.array([BOX[k][0] for k in ("v", "a", "j")]), np.array([BOX[k][1] for k in ("v", "a", "j")]))


def test_the_prior_reads_a_noisy_sensor_and_a_quiet_one_not() -> None:
    """8× the datasheet's IMU noise: the identified prior carries the noise RMS read at rest
    (within 10 % of the chip's, 0.172 m/s² at 200 Hz), its φ is the index that sensor reads
    (above the noise-free φ, which ``noise_free`` gives back, and with half the spread of
    ``log(A/φ)`` over the trials); the datasheet's noise: none."""
    from agent.model.priors import sensor_noise

    noisy = SimulatedCell({"frame_imu": _NOISY_IMU, "platform_imu": _NOISY_IMU}, seed=3)
    X, vib, recordings = _measured_trials(noisy, 5)
    prior = VibrationPrior.identify(CellEstimate.from_config(Cell()), recordings, X, vib)
    assert prior.sensor_noise is not None
    rms, fs = prior.sensor_noise
    assert fs == 200.0 and rms == pytest.approx(0.172, rel=0.1)
    free = prior.noise_free()
    assert free.sensor_noise is None and free.frame == prior.frame
    assert np.all(prior(X) > free(X))
    # what the vibration GP has to learn, log(A/φ), the flatter with the noise in φ
    assert np.std(np.log(vib / prior(X))) < 0.5 * np.std(np.log(vib / free(X)))

    quiet = SimulatedCell(seed=3)
    X, vib, recordings = _measured_trials(quiet, 3)
    assert sensor_noise([r for recs in recordings for r in recs], 200.0, vib) is None
    prior = VibrationPrior.identify(CellEstimate.from_config(Cell()), recordings, X, vib)
    assert prior.sensor_noise is None and prior.noise_free() is prior


def test_the_noise_free_surrogate_divides_the_noises_bias_out_of_the_trials() -> None:
    """``TwoKernelGPR.noise_free``: the same GPs through the noise-free φ, the trials' vibrations
    times ``φ_free/φ`` (nearer the true vibration than the measured ones); without the sensor's
    noise in its prior, the surrogate itself."""
    noisy = SimulatedCell({"frame_imu": _NOISY_IMU, "platform_imu": _NOISY_IMU}, seed=4)
    X, vib, recordings = _measured_trials(noisy, 8)
    T = noisy.true_features_many(X)[0]
    Y, Yvar = np.column_stack([T, vib]), np.column_stack([np.full(8, 4e-8), (0.02 * vib) ** 2])
    prior = VibrationPrior.identify(CellEstimate.from_config(Cell()), recordings, X, vib)
    gp = TwoKernelGPR(BOX, vibration_prior=prior, keep_priors={"vibration": True}).fit(X, Y, Yvar)
    free = gp.noise_free()
    share = prior.noise_free()(X) / prior(X)
    np.testing.assert_allclose(free.Y_train_[:, 1], vib * share)
    np.testing.assert_allclose(free.Yvar_train_[:, 1], Yvar[:, 1] * share**2)
    np.testing.assert_array_equal(free.Y_train_[:, 0], gp.Y_train_[:, 0])
    truth = noisy.true_features_many(X)[1]
    assert np.median(np.abs(free.Y_train_[:, 1] / truth - 1)) < 0.5 * np.median(np.abs(vib / truth - 1))
    np.testing.assert_allclose(free.predict(X)[0][:, 1] / gp.predict(X)[0][:, 1], share, rtol=1e-9)
    assert gp.Y_train_[0, 1] == vib[0]  # the surrogate itself keeps the measurements
    plain = TwoKernelGPR(BOX).fit(X, Y, Yvar)
    assert plain.noise_free() is plain


def _near_the_loose_optimum(cell: SimulatedCell, seed: int) -> tuple[np.ndarray, np.ndarray, list[list]]:
    """3 trials anywhere in the box and 5 where a campaign on the noisy cell at its loose Td runs
    them (v at the top, a and j low: motions that leave the 8.4 Hz mode almost no input)."""
    rng = np.random.default_rng(seed)
    lo, hi = BOX_LO_HI
    anywhere = lo + rng.random((3, 3)) * (hi - lo)
    near = np.column_stack([np.full(5, 3000.0), rng.uniform(20000, 23000, 5), rng.uniform(6e5, 2.5e6, 5)])
    X = np.vstack([anywhere, near])
    recordings = [cell.run_trial(MotionParams(*x), repeats=4) for x in X]
    return X, np.array([trial_features(r).mean["vibration"] for r in recordings]), recordings


def test_a_damping_the_trials_leave_at_the_bound_is_read_from_the_ringing(monkeypatch) -> None:
    """The benchmark's noisy cell (8.4 Hz, ζ 0.025; 8× the datasheet's IMU noise, knocks), 8
    trials mostly near its loose optimum: the frame fit alone puts the main mode's damping at
    the lower bound, the prior's frame has the damping the free ringing shows (within 30 % of
    the cell's: the ringing of motions this quiet is weak) and its noise-free φ follows the
    cell's own vibration over the trials far better (docs/method.md §9.10). Where the fit
    leaves the damping inside the bounds (another draw), the frame is the fit's. (The modes'
    refit to the waveforms after the identification, §9.11, finds that damping too.)"""
    from agent.model import priors
    from benchmarks.ttt.problems import all_problems

    problem = all_problems()["noisy_outliers"]
    cell_estimate = CellEstimate.from_config(parse_config(problem.config(0.792, seed=0, budget=5)).cell)

    def identified(seed: int, refit: bool = False) -> tuple[VibrationPrior, VibrationPrior, np.ndarray,
                                                            np.ndarray]:
        simulator = problem.simulator(seed)
        X, vib, recordings = _near_the_loose_optimum(simulator, seed)
        with monkeypatch.context() as patched:
            if not refit:  # the identification alone, not the modes refitted to the waveforms after it
                patched.setattr(priors, "MODE_REFIT_MIN_TRIALS", 10**6)
            found = VibrationPrior.identify(cell_estimate, recordings, X, vib)
            patched.setattr(priors, "_ringing_damped", lambda frame, *_: frame)
            bare = VibrationPrior.identify(cell_estimate, recordings, X, vib)
        return found, bare, X, simulator.true_features_many(X)[1]

    # refitted to the waveforms with each mode's own drive (§9.11), the damping leaves the bound too
    _, refitted, *_ = identified(7, refit=True)
    assert refitted.frame.modes[refitted.frame.main_mode].damping == pytest.approx(0.025, rel=0.3)
    found, bare, X, truth = identified(7)
    main = bare.frame.main_mode
    at_bound = priors.DAMPING_BOUNDS[0] * (1 + priors.DAMPING_AT_BOUND)
    assert bare.frame.modes[main].damping <= at_bound
    assert found.frame.modes[main].damping == pytest.approx(0.025, rel=0.3)
    spread = [np.std(np.log(truth / prior.noise_free()(X))) for prior in (found, bare)]
    assert spread[0] < 0.25 * spread[1]

    found, bare, *_ = identified(0)
    assert bare.frame.modes[main].damping > 2 * at_bound and found.frame == bare.frame


def test_a_noisy_frame_imu_is_said_once_recorded_and_the_recommendation_is_the_frames(tmp_path) -> None:
    """A campaign through 8× the datasheet's IMU noise: one line on stderr (twice run), the noise
    RMS in the state and in ``status``' cell line, and a recommendation whose predicted vibration
    is the frame's own: below what the sensor then reads there."""
    from agent.campaign import Campaign
    from agent.ledger import cell_summary, is_feasible
    from agent.state import load_state

    def noisy(_: dict) -> SimulatedCell:
        return SimulatedCell({"frame_imu": _NOISY_IMU, "platform_imu": _NOISY_IMU}, seed=0)

    warnings: list[str] = []
    for budget in (5, 6):  # the second run resumes the first with a larger budget
        config = parse_config({"campaign": {"budget": budget, "repeats": 2, "confirm_repeats": 2, "seed": 0},
                               "objective": {"cycle_time_max_s": 0.8}})
        Campaign(config, tmp_path / "S.json", adapter_factory=noisy, warn=warnings.append).run()
    noise_lines = [w for w in warnings if "frame IMU reads" in w]
    assert len(noise_lines) == 1 and "\n" not in noise_lines[0], warnings
    state = load_state(tmp_path / "S.json")
    assert state.cell["sensor_noise"]["rms_m_s2"] == pytest.approx(0.172, rel=0.15)
    assert state.cell["sensor_noise_warned"] and "frame IMU noise 0.1" in cell_summary(state.cell)
    rec = state.recommendation
    assert rec["measured"] and rec["predicted"]["vibration"] < rec["measured"]["vibration"]

    # The confirmation is weighed against the best trial with the noise's bias divided out of both.
    campaign = Campaign(config, tmp_path / "S.json", adapter_factory=noisy)
    gp = campaign.surrogate()
    frame = campaign._frame_vibrations()
    done = campaign.state.counted()
    share = gp.noise_free().Y_train_[:, 1] / gp.Y_train_[:, 1]
    assert np.all(share < 1.0)
    np.testing.assert_allclose([frame[t.index] for t in done],
                               [(t.mean["vibration"] * k, t.sem["vibration"] * k)
                                for t, k in zip(done, share, strict=True)])
    confirm = done[-1]
    other = min((t for t in done[:-1] if is_feasible(t, 0.8)), key=lambda t: frame[t.index][0])
    assert confirm.kind == "confirm" and is_feasible(confirm, 0.8)
    campaign.incumbent = lambda: other  # type: ignore[method-assign]
    vib, sem = frame[other.index]
    for confirm_vib, chosen in ((vib + 10 * sem + 1.0, other.index), (0.5 * vib, confirm.index)):
        campaign._frame_vibrations = lambda v=confirm_vib: {**frame, confirm.index: (v, sem)}  # type: ignore
        assert campaign.recommend()["trial"] == chosen


def _rocking_options() -> dict:
    from benchmarks.ttt.problems import _ROCKING_FRAME

    return {"frame": _ROCKING_FRAME}


def test_a_rocking_modes_own_drive_is_kept_and_a_shared_drive_frame_keeps_one() -> None:
    """Eight trials: on the rocking cell the prior drives each mode by its own mix (docs/method.md
    §9.11), on modes refitted with it, which explains the cell's vibration over the trials better
    than the shared drive; on the paper's cell the shared drive stays and φ is the one of
    ``z_gain``."""
    cell_estimate = CellEstimate.from_config(Cell())
    rocking = SimulatedCell(_rocking_options(), seed=0)
    X, vib, recordings = _measured_trials(rocking, 8)
    prior = VibrationPrior.identify(cell_estimate, recordings, X, vib)
    assert prior.mode_drive is not None and len(prior.mode_drive) == 2
    # its modes refitted with the drives: the rocking one where the cell has it, not where one drive
    # for all reads it; the identification's own frame kept for the next fit to start from
    np.testing.assert_allclose([m.freq_hz for m in prior.frame.modes], [7.6, 10.5], rtol=0.01)
    assert prior.identified_frame is not None and prior.identified_frame != prior.frame
    lever = [b_w / b_y for b_y, _, b_w in prior.mode_drive]  # 1/z_c of each mode's axis, 1/m
    assert abs(lever[0]) < 0.1 and lever[1] == pytest.approx(-1 / 1.8, rel=0.2)
    truth = rocking.true_features_many(X)[1]
    shared = replace(prior, mode_drive=None)
    spread = [np.std(np.log(truth / p.noise_free()(X))) for p in (prior, shared)]
    assert spread[0] < 0.7 * spread[1]
    paper = SimulatedCell(seed=0)
    X, vib, recordings = _measured_trials(paper, 8)
    assert VibrationPrior.identify(cell_estimate, recordings, X, vib).mode_drive is None


def test_a_rocking_frame_is_said_once_kept_in_the_state_and_shown_by_status(tmp_path) -> None:
    """The per-mode drive: one line on stderr across a resume, the gains in the state, the
    rocking mode's axis in ``status``' cell line."""
    from rich.text import Text

    from agent.cli import _cell_line
    from agent.state import load_state

    said: list[str] = []
    _frame_campaign(tmp_path, 8, _rocking_options(), said).run()
    _frame_campaign(tmp_path, 9, _rocking_options(), said).run()  # resumed with a larger budget
    lines = [s for s in said if "driven by where the platform is" in s]
    assert len(lines) == 1 and "\n" not in lines[0], said
    cell = load_state(tmp_path / "S.json").cell
    assert cell["mode_drive_warned"] and len(cell["mode_drive"]) == 2
    line = Text.from_markup(_cell_line(cell)).plain
    assert "frame modes driven each by its own mix: 7.6 Hz a_Y + 0.1" in line
    axes = re.findall(r"rocking about an axis ([0-9.]+) m below the path's origin", line)
    assert len(axes) == 1 and float(axes[0]) == pytest.approx(1.8, rel=0.2), line  # the 10.5 Hz mode's
