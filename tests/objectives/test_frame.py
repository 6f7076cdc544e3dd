"""Modal frame model, its identification from recordings and the vibration it predicts (docs/method.md §3).

Identification and prediction run against the real simulated cell (adapters.simulated): its
recordings carry the IMUs' noise, biases, low-pass, clock offset and the frame's frequency jitter.
"""

import json
import math
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from scipy import fft as sp_fft
from scipy import signal as sps
from scipy.stats import qmc, spearmanr

import objectives.frame as frame_module
from adapters import MotionParams
from adapters.simulated import SimulatedCell
from benchmarks.ttt.problems import all_problems
from objectives.cell_fit import synthetic_platform_acc
from objectives.frame import (
    BURST_RINGING_S,
    FrameMode,
    ModalFrame,
    fit_mode_drive,
    fit_z_gain_to_waveforms,
    identify_frame,
    steady_state_peaks,
)
from objectives.path import DoorPath, pick_place_cycle

FS_HZ = 200.0
GROUND_TRUTH = Path(__file__).resolve().parents[2] / "benchmarks" / "results" / "ground_truth.json"
PROBLEMS = ("paper", "soft_long", "stiff_short")
N_TRIALS = 5  # trials (4 repeats each) the frame is identified from
N_POINTS = 512  # Sobol points of the box for the rank correlation
# The frame IMU's low-pass in the simulator (MPU9250 DLPF, A_DLPFCFG = 3), Hz.
DLPF_HZ = 44.8


def _sobol(problem, n: int, seed: int) -> np.ndarray:
    box = problem.bounds()
    unit = qmc.Sobol(3, scramble=True, seed=seed).random_base2(int(math.log2(n)))
    return box[0] + unit * (box[1] - box[0])


def _recordings(cell, X):
    recs = [r for x in X for r in cell.run_trial(MotionParams(*x), repeats=4)]
    return [r.robot_acc for r in recs], [r.frame_acc for r in recs]


@pytest.fixture(scope="module")
def cells():
    """Per problem: the cell, its true frame and the recordings of N_TRIALS Sobol trials."""
    out = {}
    for name in PROBLEMS:
        problem = all_problems()[name]
        cell = problem.simulator(0)
        robot, frame = _recordings(cell, _sobol(problem, 8, seed=0)[:N_TRIALS])
        out[name] = {"problem": problem, "cell": cell, "robot": robot, "frame": frame,
                     "true": ModalFrame.from_options(cell.options.frame.modes)}
    return out


@pytest.fixture(scope="module")
def identified(cells):
    return {name: identify_frame(c["robot"], c["frame"], FS_HZ) for name, c in cells.items()}


# --------------------------------------------------------------------------- the model


def test_frf_matches_the_modal_formula_and_keeps_the_shape():
    frame = ModalFrame((FrameMode(7.6, 0.02, 0.01), FrameMode(21.0, 0.03, -0.004)))
    f = np.linspace(0.1, 60.0, 36).reshape(3, 12)
    s = 2j * np.pi * f
    expected = sum(-g * s**2 / (s**2 + 2 * z * (2 * np.pi * fm) * s + (2 * np.pi * fm) ** 2)
                   for fm, z, g in ((7.6, 0.02, 0.01), (21.0, 0.03, -0.004)))
    got = frame.frf(f)
    assert got.shape == f.shape and got.dtype == np.complex128
    np.testing.assert_allclose(got, expected, rtol=1e-12)
    assert frame.frf(3.0).shape == ()
    assert frame.frf(0.0) == 0  # no static response to acceleration
    np.testing.assert_allclose(frame.frf(1e5), 0.004 - 0.01, rtol=1e-4)  # −Σg far above the modes


def test_single_mode_peaks_at_its_frequency_with_gain_over_two_zeta():
    mode = FrameMode(7.6, 0.02, 0.01)
    frame = ModalFrame((mode,))
    f = np.linspace(5.0, 10.0, 200001)
    gain = np.abs(frame.frf(f))
    # |r²/(1 − r² + 2iζr)| peaks at r = 1/sqrt(1 − 2ζ²), 0.04 % above f_m for ζ = 0.02.
    assert f[np.argmax(gain)] == pytest.approx(7.6 / math.sqrt(1 - 2 * 0.02**2), rel=1e-5)
    assert abs(frame.frf(7.6)) == pytest.approx(0.01 / (2 * 0.02), rel=1e-12)


def test_options_round_trip_through_json_and_from_the_simulator():
    frame = ModalFrame((FrameMode(5.4, 0.035, 0.012), FrameMode(14.0, 0.025, -0.005)))
    data = json.loads(json.dumps(frame.as_options()))
    assert data == [{"freq_hz": 5.4, "damping": 0.035, "gain": 0.012},
                    {"freq_hz": 14.0, "damping": 0.025, "gain": -0.005}]
    assert ModalFrame.from_options(data) == frame
    cell = SimulatedCell()
    sim = ModalFrame.from_options(cell.options.frame.modes)
    # The linear modal part; rocking and nonlinearity are the simulator's own (adapters.sim_effects).
    linear = {"freq_hz", "damping", "gain"}
    assert sim.as_options() == [m.model_dump(include=linear) for m in cell.options.frame.modes]


@pytest.mark.parametrize("bad", [(0.0, 0.02, 0.01), (7.6, 0.0, 0.01), (7.6, 1.0, 0.01),
                                 (math.nan, 0.02, 0.01), (7.6, 0.02, math.inf)])
def test_bad_modes_are_refused(bad):
    with pytest.raises(ValueError, match="FrameMode"):
        FrameMode(*bad)


def test_bad_frames_and_options_are_refused():
    with pytest.raises(ValueError, match="non-empty"):
        ModalFrame(())
    with pytest.raises(ValueError, match="list of modes"):
        ModalFrame.from_options({"freq_hz": 7.6, "damping": 0.02, "gain": 0.01})
    with pytest.raises(ValueError, match="mode 0 must give"):
        ModalFrame.from_options([{"freq_hz": 7.6, "damping": 0.02}])


# --------------------------------------------------------------------------- identification


def test_identify_recovers_the_paper_frame(cells, identified):
    true, fit = cells["paper"]["true"].modes, identified["paper"].modes
    assert len(fit) == 2 and fit[0].freq_hz < fit[1].freq_hz
    # Measured on 5 trials (seeds 0–2): main mode within 1.2 %, ζ 1.05–1.2× (the ±0.5 %
    # frequency jitter between repeats widens the peak), g within 10 %; second mode within 2 %.
    assert fit[0].freq_hz == pytest.approx(true[0].freq_hz, rel=0.03)
    assert 1 / 1.6 < fit[0].damping / true[0].damping < 1.6
    assert fit[0].gain == pytest.approx(true[0].gain, rel=0.25)
    assert fit[1].freq_hz == pytest.approx(true[1].freq_hz, rel=0.05)
    assert 1 / 2 < fit[1].damping / true[1].damping < 2
    assert fit[1].gain == pytest.approx(true[1].gain, rel=0.4)


@pytest.mark.parametrize("name", ["soft_long", "stiff_short"])
def test_identify_recovers_the_other_frames(cells, identified, name):
    for true, fit in zip(cells[name]["true"].modes, identified[name].modes, strict=True):
        assert fit.freq_hz == pytest.approx(true.freq_hz, rel=0.03)
        assert 1 / 1.6 < fit.damping / true.damping < 1.6
        assert fit.gain == pytest.approx(true.gain, rel=0.25)


def test_one_mode_in_a_band_below_the_second_mode(cells):
    c = cells["paper"]
    (fit,) = identify_frame(c["robot"], c["frame"], FS_HZ, n_modes=1, band_hz=(1.0, 12.0)).modes
    assert fit.freq_hz == pytest.approx(7.6, rel=0.03)
    assert 1 / 1.6 < fit.damping / 0.02 < 1.6
    assert fit.gain > 0


def test_identify_ignores_bias_and_clock_offset(cells, identified):
    """A 5 ms (one-sample) delay of every frame recording and a 0.3 m/s² bias change nothing much."""
    c = cells["paper"]
    shifted = [np.concatenate([y[:1], y[:-1]]) + 0.3 for y in c["frame"]]
    fit = identify_frame([x - 0.2 for x in c["robot"]], shifted, FS_HZ)
    for a, b in zip(fit.modes, identified["paper"].modes, strict=True):
        assert a.freq_hz == pytest.approx(b.freq_hz, rel=0.01)
        assert a.damping == pytest.approx(b.damping, rel=0.1)


def test_identify_remembers_each_recordings_spectra_by_content(cells, identified, monkeypatch):
    """The spectra come from a cache keyed on each recording's content: identical results, and a
    changed recording is computed afresh."""
    c = cells["paper"]
    monkeypatch.setattr(frame_module, "_RECORDING_RESPONSES", frame_module._ResponseCache(1024))
    cache = frame_module._RECORDING_RESPONSES
    assert identify_frame(c["robot"], c["frame"], FS_HZ) == identified["paper"]  # filled
    assert len(cache.entries) == len(c["robot"])
    assert identify_frame(c["robot"], c["frame"], FS_HZ) == identified["paper"]  # from the cache
    changed = [y.copy() for y in c["frame"]]
    changed[0][100:300] *= 1.5
    remembered = identify_frame(c["robot"], changed, FS_HZ)
    assert len(cache.entries) == len(c["robot"]) + 1 and remembered != identified["paper"]
    monkeypatch.setattr(frame_module, "_RECORDING_RESPONSES", frame_module._ResponseCache(0))
    assert identify_frame(c["robot"], changed, FS_HZ) == remembered  # nothing kept: all computed


# identify_frame at main 393cf21 with finite differences (scipy's 2-point Jacobian), on the
# `cells` fixture's recordings: (freq_hz, damping, gain) per mode.
FRAMES_AT_393CF21 = {
    "paper": [(7.606381668439488, 0.021639123727155755, 0.010482916164714787),
              (20.94445151927031, 0.03047143789579689, 0.00407592290329917)],
    "soft_long": [(5.383572293483341, 0.03921053761425981, 0.012661284460360175),
                  (13.956929869957403, 0.021658581274882904, 0.004994357385871431)],
    "stiff_short": [(10.51251725575027, 0.01054933518852237, 0.00838096044901745),
                    (28.958225655811475, 0.022342250181894667, 0.006172963843312125)],
}
PAPER_ONE_MODE_AT_393CF21 = [(7.589759543496313, 0.020622802622150677, 0.01010583997667433)]


def test_identify_returns_the_frames_of_the_finite_difference_fit(cells, identified):
    """The analytic Jacobian changes the fit's path by round-off only: the frames found with
    finite differences, to 1e-5 (the spread between noisy trial sets is ≈ 1e-2)."""
    for name, expected in FRAMES_AT_393CF21.items():
        got = [(m.freq_hz, m.damping, m.gain) for m in identified[name].modes]
        np.testing.assert_allclose(got, expected, rtol=1e-5, err_msg=name)
    c = cells["paper"]
    one = identify_frame(c["robot"], c["frame"], FS_HZ, n_modes=1, band_hz=(1.0, 12.0))
    np.testing.assert_allclose([(m.freq_hz, m.damping, m.gain) for m in one.modes],
                               PAPER_ONE_MODE_AT_393CF21, rtol=1e-5)


@pytest.mark.parametrize("name", PROBLEMS)
def test_a_fit_from_the_frame_of_fewer_trials_lands_where_the_multistart_does(cells, name):
    """``start``: the frame of the first 4 trials, refitted to all 5 from there alone, is the
    multi-start's frame of the 5 to the solver's tolerance (1e-5 where the trials scatter the
    frames by ≈ 1e-2); a start with another number of modes is ignored."""
    c, repeats = cells[name], 4
    fewer = identify_frame(c["robot"][:-repeats], c["frame"][:-repeats], FS_HZ)
    full = identify_frame(c["robot"], c["frame"], FS_HZ)
    warm = identify_frame(c["robot"], c["frame"], FS_HZ, start=fewer)
    assert not np.allclose(fewer.parameters(), full.parameters(), rtol=1e-4)
    np.testing.assert_allclose(warm.parameters(), full.parameters(), rtol=1e-5)
    one_mode = ModalFrame(fewer.modes[:1])
    assert identify_frame(c["robot"], c["frame"], FS_HZ, start=one_mode) == full


def test_a_held_damping_stays_and_the_other_parameters_refit_to_it(cells, identified):
    """``held_damping``: the main mode's damping held at twice its fitted value stays there to the
    bit, the other parameters move (the gain of the main mode up, to keep its flanks where the
    data put them: |G| ≈ g·ω²/|ω_m² − ω²| there); held at the free fit's own value it lands on
    the free fit. A held damping needs a start frame of
    as many modes, and names one of its modes."""
    c, free = cells["paper"], identified["paper"]
    main = free.main_mode
    zeta = 2.0 * free.modes[main].damping
    held = identify_frame(c["robot"], c["frame"], FS_HZ, start=free, held_damping={main: zeta})
    assert held.modes[main].damping == zeta
    assert held.modes[main].gain > free.modes[main].gain
    assert held.modes[1 - main].damping != free.modes[1 - main].damping
    same = identify_frame(c["robot"], c["frame"], FS_HZ, start=free,
                          held_damping={main: free.modes[main].damping})
    np.testing.assert_allclose(same.parameters(), free.parameters(), rtol=1e-6)
    with pytest.raises(ValueError, match="held_damping needs a start frame of 2 modes"):
        identify_frame(c["robot"], c["frame"], FS_HZ, held_damping={0: 0.02})
    with pytest.raises(ValueError, match="held_damping names mode 2"):
        identify_frame(c["robot"], c["frame"], FS_HZ, start=free, held_damping={2: 0.02})


def _random_theta(rng, n_modes):
    """(f, ζ, g) per mode inside identify_frame's bounds over 1–40 Hz: f uniform, ζ and |g|
    log-uniform, either sign."""
    freq = rng.uniform(1.0, 40.0, n_modes)
    damping = np.exp(rng.uniform(*np.log(frame_module.DAMPING_BOUNDS), n_modes))
    gain = rng.choice((-1.0, 1.0), n_modes) * np.exp(rng.uniform(np.log(1e-4), np.log(1.0), n_modes))
    return np.column_stack([freq, damping, gain]).ravel()


THETAS = [
    np.array([7.6, 0.02, 0.01, 21.0, 0.03, -0.004]),  # the paper's frame, a negative second gain
    np.array([1.05, 0.002, 0.5, 39.6, 0.3, -2.0]),  # modes at the band's edges, large gains
    np.array([12.0, 0.05, 3e-12]),  # |M| ≈ _TINY: the floor scales the derivatives by 0.02–0.97
    *[_random_theta(np.random.default_rng(seed), n) for seed, n in ((0, 2), (1, 2), (2, 3), (3, 1))],
]


@pytest.mark.parametrize("s_p", [1.0, 0.0])  # over the platform IMU, over the executed motion
@pytest.mark.parametrize("theta", THETAS)
def test_log_model_jacobian_matches_central_differences(theta, s_p):
    """Each column against a central difference of log(|M| + _TINY) with a step of 1e-6 of the
    parameter (error ∝ step², so ≈ 1e-10 of the column's scale; a wrong term is off by ≥ 1e-3)."""
    f = np.linspace(1.0, 40.0, 400)

    def log_model(th):
        return np.log(frame_module._measured_model(f, th, s_p) + frame_module._TINY)

    jac = frame_module._log_model_jacobian(f, theta, s_p)
    assert jac.shape == (f.size, theta.size)
    for k in range(theta.size):
        step = 1e-6 * abs(theta[k])
        up, down = theta.copy(), theta.copy()
        up[k] += step
        down[k] -= step
        numeric = (log_model(up) - log_model(down)) / (2 * step)
        np.testing.assert_allclose(jac[:, k], numeric, rtol=1e-6, atol=1e-6 * np.max(np.abs(numeric)),
                                   err_msg=f"column {k} at θ = {theta}")


def test_log_model_jacobian_is_finite_where_the_model_vanishes():
    """A zero gain makes G = 0 exactly, the kink of |M|: finite derivatives, not 0/0."""
    for s_p in (1.0, 0.0):
        jac = frame_module._log_model_jacobian(np.linspace(1.0, 40.0, 50), np.array([7.6, 0.02, 0.0]), s_p)
        assert np.all(np.isfinite(jac))


# --------------------------------------------------------------------------- prediction


def _modal_response(frame, u, fs_hz):
    """Time-domain response of the continuous modes to ``u`` (first-order hold, lfilter)."""
    y = np.zeros_like(u)
    for m in frame.modes:
        w = 2 * math.pi * m.freq_hz
        b, a, _ = sps.cont2discrete(([-m.gain, 0, 0], [1, 2 * m.damping * w, w * w]), 1 / fs_hz, method="foh")
        y += sps.lfilter(np.ravel(b), a, u)
    return y


def test_steady_state_matches_a_long_time_domain_run():
    cell = SimulatedCell()
    frame = ModalFrame.from_options(cell.options.frame.modes)
    X = np.array([[2000.0, 50000.0, 2.5e6], [1200.0, 30000.0, 8e5], [2900.0, 75000.0, 1.5e6]])
    phi = steady_state_peaks(cell.path, X, cell.dwell_s, frame, n_samples=1024)
    fs = 2000.0
    for row, p in zip(X, phi, strict=True):
        cycle = pick_place_cycle(cell.path, *row, cell.dwell_s)
        t = np.arange(round(25 * cycle.period_s * fs)) / fs
        y = _modal_response(frame, cycle.sample(t).acc_mm_s2[:, 1] * 1e-3, fs)
        assert p == pytest.approx(np.abs(y[t >= 22 * cycle.period_s]).max(), rel=0.02)


def test_burst_with_sensor_lowpass_reproduces_the_simulator():
    """Four cycles from rest through the true frame and the IMU low-pass is the simulator's index
    (Z coupling off: the prediction drives the frame with Y only)."""
    cell = SimulatedCell({"frame": {"z_coupling": 0.0}})
    frame = ModalFrame.from_options(cell.options.frame.modes)
    X = _sobol(all_problems()["paper"], 16, seed=3)
    phi = steady_state_peaks(cell.path, X, cell.dwell_s, frame, n_cycles=cell.n_cycles, lowpass_hz=DLPF_HZ)
    np.testing.assert_allclose(phi, cell.true_features_many(X)[1], rtol=0.04)


def test_with_the_sensors_noise_the_burst_is_the_noisy_simulators_measured_index():
    """Through 8× the datasheet's IMU noise (the noisy benchmark cell's), the simulator's measured
    index is its noise-free one plus a bias that moves from point to point; with the noise RMS
    read from the recordings' rest, φ predicts the measured index (4 %), without it not (8 %)."""
    from agent.measure import trial_features
    from objectives.features import rest_noise_rms

    noisy = {"noise_ug_rthz": 2500.0}
    cell = SimulatedCell({"frame": {"z_coupling": 0.0}, "frame_imu": noisy, "platform_imu": noisy}, seed=5)
    frame = ModalFrame.from_options(cell.options.frame.modes)
    X = _sobol(all_problems()["paper"], 6, seed=3)
    trials = [[cell.run_trial(MotionParams(*x), repeats=4) for _ in range(4)] for x in X]
    measured = np.array([np.mean([trial_features(t).mean["vibration"] for t in four]) for four in trials])
    rms = float(np.median([rest_noise_rms(r.robot_acc, r.frame_acc, r.fs)
                           for four in trials for t in four for r in t]))
    kw = {"n_cycles": cell.n_cycles, "lowpass_hz": DLPF_HZ}
    with_noise = steady_state_peaks(cell.path, X, cell.dwell_s, frame, noise=(rms, FS_HZ), **kw)
    np.testing.assert_allclose(with_noise, measured, rtol=0.04)
    alone = steady_state_peaks(cell.path, X, cell.dwell_s, frame, **kw)
    assert np.max(np.abs(alone / measured - 1)) > 0.08
    no_noise = steady_state_peaks(cell.path, X, cell.dwell_s, frame, noise=(0.0, FS_HZ), **kw)
    np.testing.assert_array_equal(no_noise, alone)


def test_vertical_drive_reproduces_the_simulators_z_coupling():
    """With ``z_gain`` = the simulator's Z coupling, the burst through the true frame is the
    simulator's index; without it, it is not (the lift and lower push the frame too)."""
    cell = SimulatedCell({"frame": {"z_coupling": 0.2}})
    frame = ModalFrame.from_options(cell.options.frame.modes)
    X = _sobol(all_problems()["paper"], 16, seed=3)
    truth = cell.true_features_many(X)[1]
    kw = {"n_cycles": cell.n_cycles, "lowpass_hz": DLPF_HZ}
    np.testing.assert_allclose(steady_state_peaks(cell.path, X, cell.dwell_s, frame, z_gain=0.2, **kw),
                               truth, rtol=0.04)
    y_only = steady_state_peaks(cell.path, X, cell.dwell_s, frame, **kw)
    assert np.max(np.abs(y_only / truth - 1)) > 0.1


def _drives(cell, X):
    """Per repeat of _recordings: the modelled Y and Z drives (the ideal S-curve through the IMU's
    low-pass), cut to each recording's length."""
    ys, zs = [], []
    for x in X:
        y, z = (synthetic_platform_acc(cell.path, x, cell.dwell_s, cell.n_cycles, FS_HZ, DLPF_HZ, axis)
                for axis in "yz")
        ys += [y] * 4
        zs += [z] * 4
    return ys, zs


def _cut(signals, lengths):
    out = []
    for s, n in zip(signals, lengths, strict=True):
        padded = np.zeros(n)
        padded[: min(n, s.size)] = s[:n]
        out.append(padded)
    return out


@pytest.mark.parametrize("z_coupling", [0.0, 0.1, 0.3])
def test_the_waveforms_recover_the_simulators_coupling_from_three_trials(z_coupling):
    """Recordings of three Sobol trials (IMU noise, clock offsets, frequency jitter and all),
    the simulator's true frame: κ within 0.03 of its mount coupling."""
    cell = SimulatedCell({"frame": {"z_coupling": z_coupling}}, seed=2)
    frame = ModalFrame.from_options(cell.options.frame.modes)
    X = _sobol(all_problems()["paper"], 4, seed=1)[:3]
    _, frame_acc = _recordings(cell, X)
    lengths = [y.size for y in frame_acc]
    ys, zs = (_cut(d, lengths) for d in _drives(cell, X))
    assert fit_z_gain_to_waveforms(frame, ys, zs, frame_acc, FS_HZ) == pytest.approx(z_coupling, abs=0.03)


def test_the_lags_kept_for_the_waveform_fit_hold_every_peak_within_its_bounds():
    """Three trials' repeats (two lengths): for every κ of the bounds, the peak over the few lags
    kept is the peak over all lags of the cross-correlation computed recording by recording."""
    cell = SimulatedCell({"frame": {"z_coupling": 0.1}}, seed=2)
    frame = ModalFrame.from_options(cell.options.frame.modes)
    X = _sobol(all_problems()["paper"], 4, seed=1)[:3]
    _, frame_acc = _recordings(cell, X)
    ys, zs = (_cut(d, [y.size for y in frame_acc]) for d in _drives(cell, X))
    bounds = (-0.3, 0.5)
    xcorr_y, xcorr_z, starts, _ = frame_module._waveform_correlations(frame, ys, zs, frame_acc, FS_HZ, bounds)
    ends = [*starts[1:], xcorr_y.size]
    assert xcorr_y.size < 0.1 * sum(2 * y.size for y in ys)  # few lags kept
    for k, (u_y, u_z, reading) in enumerate(zip(ys, zs, frame_acc, strict=True)):
        n_fft = sp_fft.next_fast_len(2 * u_y.size, real=True)
        transfer = frame.frf(sp_fft.rfftfreq(n_fft, 1.0 / FS_HZ))
        spec = sp_fft.rfft(reading - np.median(reading), n_fft)
        full = []
        for u in (u_y, u_z):
            model = sp_fft.irfft(sp_fft.rfft(u, n_fft) * transfer, n_fft)[: u.size]
            full.append(sp_fft.irfft(spec * np.conj(sp_fft.rfft(model - model.mean(), n_fft)), n_fft))
        kept = slice(starts[k], ends[k])
        for z_gain in np.linspace(*bounds, 33):
            assert np.max(xcorr_y[kept] + z_gain * xcorr_z[kept]) == np.max(full[0] + z_gain * full[1])


def test_the_waveforms_tell_a_negative_drive_and_the_fit_keeps_its_bounds():
    """A frame IMU that reads ``G·(a_Y − 0.2·a_Z)``, 35 ms late, biased and noisy: κ = −0.2,
    which the peaks tell poorly (the return move's ``−a_Y + κ·a_Z`` swaps the moves' peaks)."""
    frame = ModalFrame((FrameMode(7.6, 0.02, 0.01), FrameMode(21.0, 0.03, 0.004)))
    params = (2200.0, 40000.0, 1.5e6)
    u_y, u_z = (synthetic_platform_acc(DoorPath(), params, 0.05, 2, FS_HZ, DLPF_HZ, axis) for axis in "yz")
    n_fft = 4 * u_y.size
    transfer = frame.frf(sp_fft.rfftfreq(n_fft, 1.0 / FS_HZ))
    reading = sp_fft.irfft(sp_fft.rfft(u_y - 0.2 * u_z, n_fft) * transfer, n_fft)[: u_y.size]
    reading = np.roll(reading, 7) + 0.4 + np.random.default_rng(0).normal(0.0, 0.02, u_y.size)
    assert fit_z_gain_to_waveforms(frame, [u_y], [u_z], [reading], FS_HZ) == pytest.approx(-0.2, abs=0.01)
    assert fit_z_gain_to_waveforms(frame, [u_y], [u_z], [reading], FS_HZ, bounds=(0.0, 0.5)) < 0.01
    with pytest.raises(ValueError, match="bounds"):
        fit_z_gain_to_waveforms(frame, [u_y], [u_z], [reading], FS_HZ, bounds=(0.2, 0.1))
    with pytest.raises(ValueError, match="bounds"):
        fit_z_gain_to_waveforms(frame, [u_y], [u_z], [reading], FS_HZ, bounds=(-1.0, 0.0))
    with pytest.raises(ValueError, match="samples"):
        fit_z_gain_to_waveforms(frame, [u_y], [u_z], [reading[:-1]], FS_HZ)


# The rocking cell's drive per mode (benchmarks/ttt/problems.py:_ROCKING_FRAME): mode 1 translates,
# ``a_Y + 0.1·a_Z``; mode 2 rocks about (y, z) = (0, −1.8 m), ``φ_Y·a_Y + (φ_Z + 0.1)·a_Z`` with
# ``φ_Y = 1 − z/z_c``, ``φ_Z = y/z_c``: ``a_Y + 0.1·a_Z + w/z_c`` (w = y·a_Z − z·a_Y, m²/s²), read
# by a sensor 0.6 m up, where the mode's shape is 1 − 0.6/(−1.8) = 4/3. Gains 0.008.
ROCKING_DRIVE = np.array([[0.008, 0.0008, 0.0], [0.008 * 4 / 3, 0.0008 * 4 / 3, -0.008 * 4 / 3 / 1.8]])


def _unit_modes(cell):
    return ModalFrame.from_options(cell.options.frame.modes).with_gains([1.0] * len(cell.options.frame.modes))


def test_the_moment_drive_of_a_period_is_the_paths_position_times_its_acceleration():
    """φ's third channel: ``y·a_Z − z·a_Y`` with the position from the edge velocities, against the
    path's own positions (PickPlaceCycle.sample) at the intervals' middles."""
    path, rows, n = DoorPath(), np.array([[2000.0, 40000.0, 1.5e6], [1200.0, 25000.0, 8e5]]), 512
    acc, period = frame_module._one_period(path, rows, 0.05, n, moment=True)
    plain, _ = frame_module._one_period(path, rows, 0.05, n)
    np.testing.assert_array_equal(acc[..., :2], plain)
    for row, row_acc, t_s in zip(rows, acc, period, strict=True):
        pos_m = pick_place_cycle(path, *row, 0.05).sample(np.arange(n) * t_s / n).pos_mm * 1e-3
        expected = pos_m[:, 1] * row_acc[:, 1] - pos_m[:, 2] * row_acc[:, 0]
        assert np.max(np.abs(row_acc[:, 2] - expected)) < 1e-3 * np.max(np.abs(expected))


def test_a_mode_drive_of_the_shared_mix_is_the_shared_drive():
    """Rows ``(g_m, κ·g_m, 0)`` are ``z_gain = κ`` to rounding, steady and burst; a moment gain moves φ."""
    cell = SimulatedCell()
    frame = ModalFrame.from_options(cell.options.frame.modes)
    gains = frame.parameters()[:, 2]
    X = _sobol(all_problems()["paper"], 8, seed=3)
    for kw in ({}, {"n_cycles": 4, "lowpass_hz": DLPF_HZ}):
        shared = steady_state_peaks(cell.path, X, cell.dwell_s, frame, z_gain=0.15, **kw)
        mixed = steady_state_peaks(cell.path, X, cell.dwell_s, frame, **kw,
                                   mode_drive=np.stack([gains, 0.15 * gains, 0 * gains], axis=1))
        np.testing.assert_allclose(mixed, shared, rtol=1e-12)
        rocked = steady_state_peaks(cell.path, X, cell.dwell_s, frame, **kw,
                                    mode_drive=np.stack([gains, 0.15 * gains, -0.5 * gains], axis=1))
        assert np.max(np.abs(rocked / shared - 1)) > 0.01


def test_the_moment_drive_reproduces_the_simulators_rocking_mode():
    """The rocking cell's true modes driven per mode (ROCKING_DRIVE) give the simulator's index
    within 4 %; the best shared drive does not rank it as well."""
    problem = all_problems()["coupled_rocking"]
    cell = problem.simulator(0)
    X = _sobol(problem, 16, seed=3)
    truth = cell.true_features_many(X)[1]
    kw = {"n_cycles": cell.n_cycles, "lowpass_hz": DLPF_HZ}
    per_mode = steady_state_peaks(cell.path, X, cell.dwell_s, _unit_modes(cell), mode_drive=ROCKING_DRIVE,
                                  **kw)
    np.testing.assert_allclose(per_mode, truth, rtol=0.04)
    shared = ModalFrame.from_options(cell.options.frame.modes).with_gains(ROCKING_DRIVE[:, 0])
    errors = [steady_state_peaks(cell.path, X, cell.dwell_s, shared, z_gain=k, **kw) / truth - 1
              for k in np.linspace(-0.3, 0.5, 17)]
    best = min(np.max(np.abs(error)) for error in errors)
    assert best > 0.05


def _three_drives(cell, X, lengths):
    ys, zs, ws = [], [], []
    for x in X:
        y, z, w = (synthetic_platform_acc(cell.path, x, cell.dwell_s, cell.n_cycles, FS_HZ, DLPF_HZ, axis)
                   for axis in "yzw")
        ys, zs, ws = ys + [y] * 4, zs + [z] * 4, ws + [w] * 4
    return [_cut(d, lengths) for d in (ys, zs, ws)]


def test_the_waveforms_recover_each_modes_drive_on_the_rocking_cell():
    """Recordings of four Sobol trials of the rocking cell (noise, clock offsets and all), its true
    modes' frequencies and dampings: every gain of ROCKING_DRIVE within 5 % of its mode's Y gain, and
    the misfit well below the shared drive's; on the paper's cell (one drive for all modes) the
    per-mode drives fit no better and come out shared."""
    problem = all_problems()["coupled_rocking"]
    cell = problem.simulator(2)
    X = _sobol(problem, 4, seed=1)
    _, frame_acc = _recordings(cell, X)
    ys, zs, ws = _three_drives(cell, X, [y.size for y in frame_acc])
    fit = fit_mode_drive(_unit_modes(cell), ys, zs, ws, frame_acc, FS_HZ, z_gain=0.1)
    scale = np.abs(ROCKING_DRIVE[:, :1])
    assert np.max(np.abs(fit.mode_drive - ROCKING_DRIVE) / scale) < 0.05
    assert fit.residual < 0.8 * fit.shared_residual
    paper = SimulatedCell(seed=2)
    _, frame_acc = _recordings(paper, X)
    ys, zs, ws = _three_drives(paper, X, [y.size for y in frame_acc])
    paper_frame = ModalFrame.from_options(paper.options.frame.modes)
    fit = fit_mode_drive(paper_frame, ys, zs, ws, frame_acc, FS_HZ, 0.1)
    assert fit.residual > 0.97 * fit.shared_residual
    kappa = fit.mode_drive[:, 1] / fit.mode_drive[:, 0]
    np.testing.assert_allclose(kappa, 0.1, atol=0.03)


def test_the_waveforms_refit_a_rocking_modes_frequency_that_one_drive_misread():
    """Four Sobol trials of the rocking cell, its 10.5 Hz mode started where one drive for all modes
    reads it (≈ 10.1 Hz) and both dampings off by a third: the refit with each mode's own drive
    puts both modes within 1 % of 7.6 and 10.5 Hz, their dampings within a fifth of 0.02 and 0.025;
    on the refitted modes the per-mode misfit is below 0.6 of the misread modes' and below 0.9 of the
    shared drive's (on the misread ones the per-mode drive barely helps); on the paper's cell,
    started at its own modes, the frequencies stay within 0.5 %."""
    problem = all_problems()["coupled_rocking"]
    cell = problem.simulator(2)
    X = _sobol(problem, 4, seed=1)
    _, frame_acc = _recordings(cell, X)
    ys, zs, ws = _three_drives(cell, X, [y.size for y in frame_acc])
    misread = ModalFrame((FrameMode(7.6, 0.027, 0.008), FrameMode(10.1, 0.033, 0.006)))
    after = fit_mode_drive(misread, ys, zs, ws, frame_acc, FS_HZ, z_gain=0.1, refit_modes=True)
    refitted = after.frame
    np.testing.assert_allclose(refitted.parameters()[:, 0], [7.6, 10.5], rtol=0.01)
    np.testing.assert_allclose(refitted.parameters()[:, 1], [0.02, 0.025], rtol=0.2)
    np.testing.assert_array_equal(refitted.parameters()[:, 2], misread.parameters()[:, 2])
    before = fit_mode_drive(misread, ys, zs, ws, frame_acc, FS_HZ, z_gain=0.1)
    assert before.frame == misread
    assert before.residual > 0.9 * before.shared_residual  # one drive's modes: the mix is not found
    assert after.residual < 0.9 * after.shared_residual and after.residual < 0.6 * before.residual
    paper = SimulatedCell(seed=2)
    _, frame_acc = _recordings(paper, X)
    ys, zs, ws = _three_drives(paper, X, [y.size for y in frame_acc])
    own = ModalFrame.from_options(paper.options.frame.modes)
    kept = fit_mode_drive(own, ys, zs, ws, frame_acc, FS_HZ, 0.1, refit_modes=True).frame
    np.testing.assert_allclose(kept.parameters()[:, 0], own.parameters()[:, 0], rtol=0.005)


def test_steady_state_peaks_refuses_a_bad_mode_drive():
    cell = SimulatedCell()
    frame = ModalFrame.from_options(cell.options.frame.modes)
    X = _sobol(all_problems()["paper"], 4, seed=1)
    with pytest.raises(ValueError, match=r"mode_drive must be finite gains .* shape \(2, 3\)"):
        steady_state_peaks(cell.path, X, cell.dwell_s, frame, mode_drive=np.ones((3, 3)))
    with pytest.raises(ValueError, match="mode_drive must be finite"):
        steady_state_peaks(cell.path, X, cell.dwell_s, frame, mode_drive=np.full((2, 3), np.nan))
    with pytest.raises(ValueError, match="replaces z_gain"):
        steady_state_peaks(cell.path, X, cell.dwell_s, frame, z_gain=0.1, mode_drive=np.ones((2, 3)))


def test_steady_state_peaks_rejects_a_non_finite_drive():
    cell = SimulatedCell()
    frame = ModalFrame.from_options(cell.options.frame.modes)
    X = _sobol(all_problems()["paper"], 4, seed=1)
    with pytest.raises(ValueError, match="z_gain must be finite"):
        steady_state_peaks(cell.path, X, cell.dwell_s, frame, z_gain=float("nan"))


def test_steady_state_peaks_shapes_and_scaling():
    cell = SimulatedCell()
    frame = ModalFrame.from_options(cell.options.frame.modes)
    X = np.array([[2000.0, 50000.0, 2.5e6], [1500.0, 40000.0, 1e6]])
    phi = steady_state_peaks(cell.path, X, cell.dwell_s, frame)
    assert phi.shape == (2,) and phi.dtype == np.float64 and np.all(phi > 0)
    assert steady_state_peaks(cell.path, X[0], cell.dwell_s, frame) == pytest.approx(phi[:1])
    assert steady_state_peaks(cell.path, np.empty((0, 3)), cell.dwell_s, frame).shape == (0,)
    double = ModalFrame(tuple(FrameMode(m.freq_hz, m.damping, 2 * m.gain) for m in frame.modes))
    np.testing.assert_allclose(steady_state_peaks(cell.path, X, cell.dwell_s, double), 2 * phi)
    flipped = ModalFrame(tuple(FrameMode(m.freq_hz, m.damping, -m.gain) for m in frame.modes))
    np.testing.assert_allclose(steady_state_peaks(cell.path, X, cell.dwell_s, flipped), phi)


@pytest.mark.parametrize("burst", [False, True])
def test_batched_peaks_match_a_row_by_row_reference(burst):
    """φ of many rows at once equals one row at a time with the textbook complex formulas (so a
    row's φ does not depend on the rows evaluated with it)."""
    cell = SimulatedCell()
    frame = ModalFrame.from_options(cell.options.frame.modes)
    rng = np.random.default_rng(5)
    box = all_problems()["paper"].bounds()
    X = np.vstack([[[1000.0, 80000.0, 5e5], [3000.0, 20000.0, 5e5], [3000.0, 80000.0, 5e5]],
                   box[0] + rng.random((40, 3)) * (box[1] - box[0])])
    n_samples, n_cycles, lowpass_hz = 256, (3 if burst else None), (44.8 if burst else None)
    got = steady_state_peaks(cell.path, X, cell.dwell_s, frame, n_samples=n_samples,
                             n_cycles=n_cycles, lowpass_hz=lowpass_hz)
    for row, phi in zip(X, got, strict=True):
        cycle = pick_place_cycle(cell.path, *row, cell.dwell_s)
        period = cycle.period_s
        rest = math.ceil(BURST_RINGING_S * n_samples / period)  # ≥ 3 s of ringing at its own period
        n_fft = n_samples if not burst else sp_fft.next_fast_len(n_cycles * n_samples + rest, real=True)
        acc = cycle.mean_acc_mm_s2(np.arange(n_samples) / n_samples * period, period / n_samples)[:, 1] * 1e-3
        u = acc if not burst else np.r_[np.tile(acc, n_cycles), np.zeros(n_fft - n_cycles * n_samples)]
        f = np.fft.rfftfreq(n_fft, d=period / n_samples)
        s = 2j * np.pi * f
        transfer = sum(-m.gain * s**2 / (s**2 + 2 * m.damping * (2 * np.pi * m.freq_hz) * s
                                         + (2 * np.pi * m.freq_hz) ** 2) for m in frame.modes)
        if burst:
            wc = 2 * np.pi * lowpass_hz
            transfer = transfer * wc**2 / (s**2 + math.sqrt(2) * wc * s + wc**2)
        want = np.abs(np.fft.irfft(np.fft.rfft(u) * transfer, n=n_fft)).max()
        assert phi == pytest.approx(want, rel=1e-9)


# Spearman ρ(φ(x), true vibration) over the Sobol points with T ≤ Td, identified frame. Measured
# (N_POINTS = 512, seed 1; ~50 points at "hard", ~255 at "loose"): steady state paper 0.78/0.95,
# soft_long 0.90/0.82, stiff_short 0.97/0.90; burst + low-pass 0.98/0.99, 0.84/0.94, 0.98/0.91.
# The thresholds leave ≈ 0.1 of margin.
MIN_SPEARMAN = {
    ("steady", "paper"): (0.65, 0.85), ("steady", "soft_long"): (0.75, 0.7),
    ("steady", "stiff_short"): (0.85, 0.8),
    ("burst", "paper"): (0.9, 0.9), ("burst", "soft_long"): (0.7, 0.85),
    ("burst", "stiff_short"): (0.9, 0.8),
}


@pytest.fixture(scope="module")
def landscapes(cells):
    """Per problem and Td label: feasible Sobol points and their true vibration (m/s²)."""
    targets = json.loads(GROUND_TRUTH.read_text())
    out = {}
    for name, c in cells.items():
        cell = c["cell"]
        X = _sobol(c["problem"], N_POINTS, seed=1)
        periods = np.array([pick_place_cycle(cell.path, *x, cell.dwell_s).period_s for x in X])
        for label in ("hard", "loose"):
            td_s = targets[name]["landscape"][label]
            Xf = X[periods <= td_s]
            out[name, label] = (Xf, cell.true_features_many(Xf)[1])
    return out


@pytest.mark.parametrize("mode", ["steady", "burst"])
@pytest.mark.parametrize("name", PROBLEMS)
def test_identified_prediction_ranks_true_vibration(cells, identified, landscapes, name, mode):
    cell = cells[name]["cell"]
    kwargs = {} if mode == "steady" else {"n_cycles": cell.n_cycles, "lowpass_hz": DLPF_HZ}
    for label, threshold in zip(("hard", "loose"), MIN_SPEARMAN[mode, name], strict=True):
        X, vib = landscapes[name, label]
        assert len(X) >= 40
        rho_fit, rho_true = (
            spearmanr(steady_state_peaks(cell.path, X, cell.dwell_s, frame, **kwargs), vib)[0]
            for frame in (identified[name], cells[name]["true"])
        )
        assert rho_fit >= threshold, (label, rho_fit, rho_true)
        assert abs(rho_fit - rho_true) < 0.1, (label, rho_fit, rho_true)


def test_a_wrong_frame_ranks_worse(cells, identified, landscapes):
    """The ranking comes from the frame: the paper's modes moved up by 40 % lose most of it."""
    cell = cells["paper"]["cell"]
    X, vib = landscapes["paper", "loose"]
    modes = identified["paper"].modes
    wrong = ModalFrame(tuple(FrameMode(1.4 * m.freq_hz, m.damping, m.gain) for m in modes))
    rho = spearmanr(steady_state_peaks(cell.path, X, cell.dwell_s, wrong), vib)[0]
    assert rho < 0.7


# --------------------------------------------------------------------------- bad input


def _noise(n, seed=0):
    return np.random.default_rng(seed).standard_normal(n)


@pytest.mark.parametrize(
    ("robot", "frame", "kwargs", "match"),
    [
        ([], [], {}, "non-empty"),
        ([_noise(600)], [], {}, "non-empty"),
        ([_noise(600), _noise(600)], [_noise(600)], {}, "2 robot and 1 frame"),
        ([_noise(600)], [_noise(599)], {}, "600 samples, frame_acc 599"),
        ([np.r_[_noise(599), np.nan]], [_noise(600)], {}, "non-finite"),
        ([_noise(600)], [_noise(600)], {"band_hz": (1.0, 150.0)}, "Nyquist"),
        ([_noise(600)], [_noise(600)], {"band_hz": (0.0, 40.0)}, "above 0 Hz"),
        ([_noise(600)], [_noise(600)], {"n_modes": 0}, "n_modes"),
        ([np.zeros(600)], [_noise(600)], {}, "usable frequencies"),
        ([_noise(600)], [_noise(600)], {"band_hz": (7.5, 7.6)}, "usable frequencies"),
    ],
)
def test_identify_refuses_bad_input(robot, frame, kwargs, match):
    with pytest.raises(ValueError, match=match):
        identify_frame(robot, frame, FS_HZ, **kwargs)


@pytest.mark.parametrize(
    ("X", "kwargs", "match"),
    [
        (np.ones((2, 2)), {}, "shape"),
        ([[2000.0, -1.0, 1e6]], {}, "positive finite"),
        ([[2000.0, 5e4, np.nan]], {}, "positive finite"),
        ([[2000.0, 5e4, 1e6]], {"n_samples": 4}, "n_samples"),
        ([[2000.0, 5e4, 1e6]], {"n_cycles": 0}, "n_cycles"),
        ([[2000.0, 5e4, 1e6]], {"lowpass_hz": -5.0}, "lowpass_hz"),
        ([[2000.0, 5e4, 1e6]], {"noise": (-0.1, 200.0)}, "noise"),
        ([[2000.0, 5e4, 1e6]], {"noise": (0.1, 0.0)}, "noise"),
        ([[2000.0, 5e4, 1e6]], {"threads": 0}, "threads"),
        ([[2000.0, 5e4, 1e6]], {"threads": 1.5}, "threads"),
    ],
)
def test_steady_state_peaks_refuses_bad_input(X, kwargs, match):
    cell = SimulatedCell()
    frame = ModalFrame.from_options(cell.options.frame.modes)
    with pytest.raises(ValueError, match=match):
        steady_state_peaks(cell.path, X, cell.dwell_s, frame, **kwargs)
    with pytest.raises(ValueError, match="ModalFrame"):
        steady_state_peaks(cell.path, [[2000.0, 5e4, 1e6]], cell.dwell_s, cell.options.frame)


def _fused(x: float, y: float, z: float) -> float:
    """``x·y + z`` rounded once (exact rational arithmetic, then one rounding)."""
    return float(Fraction(x) * Fraction(y) + Fraction(z))


@pytest.mark.parametrize("lowpass_hz", [None, 44.8])
def test_the_compiled_frame_and_sensor_product_is_the_fused_complex_product(lowpass_hz):
    """φ's inner product ``G(f)·L(f)`` in one compiled pass: ``G`` is numpy's ``frame.frf`` to the
    bit, and the product with the low-pass is the complex product with fused multiply-adds,
    ``fma(g_r, l_r, −g_i·l_i) + i·fma(g_r, l_i, g_i·l_r)``, at every point; what numpy's own
    ``*`` gives depends on the arrays' layout (its FMA loop or not), within one rounding of it.
    Grids of burst frequencies, one to three modes, the zero frequency included."""
    rng = np.random.default_rng(3)
    for _ in range(12):
        modes = [FrameMode(float(rng.uniform(2.0, 40.0)), float(rng.uniform(0.005, 0.2)),
                           float(rng.uniform(-0.05, 0.05))) for _ in range(rng.integers(1, 4))]
        frame = ModalFrame(tuple(modes))
        rows, bins, n_fft = (int(rng.integers(lo, hi)) for lo, hi in ((1, 16), (1, 2600), (2048, 5120)))
        freq = np.arange(bins)[None, :] / (n_fft * rng.uniform(0.4, 1.4, (rows, 1)) / 512)
        got = frame_module._frame_and_sensor(freq, frame, lowpass_hz)
        frf = frame.frf(freq)
        if lowpass_hz is None:
            np.testing.assert_array_equal(got.view(np.float64), frf.view(np.float64))
            continue
        low = frame_module._butterworth2(freq, lowpass_hz)
        for i, k in zip(rng.integers(0, rows, 60), rng.integers(0, bins, 60), strict=True):
            g, lp = frf[i, k], low[i, k]
            assert got[i, k] == complex(_fused(g.real, lp.real, -(g.imag * lp.imag)),
                                        _fused(g.real, lp.imag, g.imag * lp.real))
        product = frf * low
        for part in ("real", "imag"):
            assert np.all(np.abs(getattr(got, part) - getattr(product, part))
                          <= np.spacing(np.abs(getattr(product, part))))
