"""The main mode's amplitude law from its free ringing, and φ with it (objectives.backbone,
docs/method.md §9.8).

The gate is tested on the real simulated cells: the bolted-joint benchmark cell (a softening
main mode integrated in time) against linear ones with noise, knocks and a rocking mode.
"""

import json
from dataclasses import replace

import numpy as np
import pytest

from adapters import MotionParams
from benchmarks.ttt.problems import all_problems
from objectives.backbone import (
    MIN_WINDOWS,
    AmplitudeLaw,
    DecayWindows,
    backbone_mode_acc,
    fit_amplitude_law,
    free_decay_windows,
)
from objectives.frame import FrameMode, ModalFrame, steady_state_peaks
from objectives.path import PAPER_PATH_MM, DoorPath

FS_HZ = 200.0


def _ringing(freq_of_amplitude, amp0: float = 0.8, damping: float = 0.02, seconds: float = 3.5,
             noise: float = 0.0, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A platform burst of 1 s, then rest; the frame rings after it with its frequency a function
    of the envelope (integrated phase), exponentially decaying."""
    rng = np.random.default_rng(seed)
    n_move, n_ring = int(FS_HZ), int(seconds * FS_HZ)
    t = np.arange(n_ring) / FS_HZ
    env = amp0 * np.exp(-2 * np.pi * 7.5 * damping * t)
    phase = 2 * np.pi * np.cumsum(freq_of_amplitude(env)) / FS_HZ
    platform = np.concatenate([3.0 * np.sin(2 * np.pi * 1.5 * np.arange(n_move) / FS_HZ), np.zeros(n_ring)])
    frame = np.concatenate([np.zeros(n_move), env * np.cos(phase)])
    return frame + noise * rng.standard_normal(frame.size), platform + noise * rng.standard_normal(frame.size)


def test_a_linear_mode_rings_at_its_frequency_and_damping_and_passes_no_gate():
    frame, platform = _ringing(lambda a: np.full_like(a, 7.5), noise=0.002)
    w = free_decay_windows(frame, platform, FS_HZ, 7.6)
    assert w.amplitude_m_s2.size >= 4 and np.all(w.clean)
    assert np.all(np.diff(w.amplitude_m_s2) < 0)  # a decay, window by window
    assert np.allclose(w.freq_hz, 7.5, rtol=2e-3)
    assert np.allclose(w.damping, 0.02, rtol=0.1)
    law = fit_amplitude_law([w] * 4)
    assert law is not None and abs(law.frequency_change) < 0.005 and not law.significant


def test_a_softening_mode_gives_its_slope_and_passes_the_gate():
    """f = 7.6 − 0.8·A Hz: the fitted slope within 5 %, the change over 0.05–0.7 m/s² ≈ −7 %."""
    records = [_ringing(lambda a: 7.6 - 0.8 * a, amp0=a0, seed=k)
               for k, a0 in enumerate((0.7, 0.5, 0.3, 0.6))]
    law = fit_amplitude_law([free_decay_windows(f, p, FS_HZ, 7.3) for f, p in records])
    assert law is not None and law.n_windows >= MIN_WINDOWS
    assert law.freq_slope_hz == pytest.approx(-0.8, rel=0.05)
    assert law.significant and law.frequency_change < -0.03
    f, _ = law.at([0.0, 10.0])  # held at the ends of the amplitudes fitted
    assert f[0] == law.freq_hz[0] and f[1] == law.freq_hz[-1]


def test_no_motion_or_no_ringing_gives_no_windows_and_too_few_windows_no_law():
    quiet = np.zeros(600)
    assert free_decay_windows(quiet, quiet, FS_HZ, 7.6).amplitude_m_s2.size == 0
    frame, platform = _ringing(lambda a: np.full_like(a, 7.5), seconds=0.5)  # shorter than a window
    assert free_decay_windows(frame, platform, FS_HZ, 7.6).amplitude_m_s2.size == 0
    one = DecayWindows(np.array([0.5, 0.3]), np.array([7.0, 7.2]), np.array([0.02, 0.02]), np.zeros(2))
    assert fit_amplitude_law([one]) is None and fit_amplitude_law([]) is None
    with pytest.raises(ValueError, match="freq_hz must be positive"):
        free_decay_windows(frame, platform, FS_HZ, 90.0)
    with pytest.raises(ValueError, match="samples"):
        free_decay_windows(frame, platform[:-1], FS_HZ, 7.6)


def test_the_law_goes_through_json_and_says_its_ends_in_one_line():
    law = AmplitudeLaw((0.02, 0.4), (7.6, 7.2), (0.02, 0.035), -1.0, -15.0, 60)
    assert AmplitudeLaw.from_record(json.loads(json.dumps(law.as_record()))) == law
    f, z = law.at([0.0, 0.21, 2.0])
    assert np.allclose(f, [7.6, 7.4, 7.2]) and np.allclose(z, [0.02, 0.0275, 0.035])
    assert law.describe() == "7.60 Hz, ζ 0.020 at 0.02 m/s² → 7.20 Hz, ζ 0.035 at 0.4 m/s² (-5.3 %)"


def test_the_gate_counts_the_forced_trials_knot_when_it_continues_the_ringings_trend():
    """A ringing that softens by 2 % (clear slope) passes once the trials, louder, sit 10 % lower;
    not when they sit higher (no monotone trend), nor with an unclear slope."""
    ringing = AmplitudeLaw((0.02, 0.25), (7.0, 6.86), (0.03, 0.05), -0.6, -6.0, 40)
    assert not ringing.significant and ringing.frequency_change == pytest.approx(-0.02)
    softer = ringing.anchored(0.9, 6.3, 0.07)
    assert softer.significant and softer.frequency_change == pytest.approx(-0.1)
    assert "at 0.9 m/s² (-10.0 %)" in softer.describe()
    assert not ringing.anchored(0.9, 7.7, 0.07).significant  # back up: not the ringing's trend
    assert not replace(ringing, freq_t=-4.0).anchored(0.9, 6.3, 0.07).significant
    assert ringing.anchored(0.2, 6.3, 0.07) == ringing  # trials no louder than the ringing: no knot


@pytest.fixture(scope="module")
def laws():
    """The fitted law of four random trials (4 repeats) per benchmark cell, seed 0."""
    out = {}
    for name, freq_hz in (("nonlinear_frame", 7.6), ("paper", 7.6), ("coupled_rocking", 7.6),
                          ("noisy_outliers", 8.4)):
        problem = all_problems()[name]
        cell, box = problem.simulator(0), problem.bounds()
        units = np.random.default_rng(1).random((4, 3))
        windows = [free_decay_windows(r.frame_acc, r.robot_acc, r.fs, freq_hz)
                   for u in units for r in cell.run_trial(MotionParams(*(box[0] + u * np.ptp(box, 0))),
                                                          repeats=4)]
        out[name] = fit_amplitude_law(windows)
    return out


def test_the_gate_opens_on_the_bolted_joint_cell_only(laws):
    """The simulator's joint (ρ = 0.7 reached half-way at 0.5 m/s²) softens 7.6 → ≈ 7.1 Hz over
    the ringing's amplitudes; the linear cells' main modes move by well under 1 %."""
    nonlinear = laws.pop("nonlinear_frame")
    assert nonlinear.significant and -0.09 < nonlinear.frequency_change < -0.03
    assert nonlinear.freq_hz[0] == pytest.approx(7.6, abs=0.1)
    assert nonlinear.damping[-1] > nonlinear.damping[0]  # the joint damps more when it slips
    for name, law in laws.items():
        assert law is not None and abs(law.frequency_change) < 0.015 and not law.significant, name


# --------------------------------------------------------------------------- φ with the law
PATH = DoorPath(PAPER_PATH_MM)
FRAME = ModalFrame((FrameMode(7.6, 0.03, 0.01), FrameMode(21.0, 0.03, 0.004)))
ROWS = np.array([[2000.0, 3e4, 2.5e6], [2800.0, 6e4, 1.5e6], [1500.0, 2e4, 8e5]])
OPTIONS = {"n_cycles": 4, "lowpass_hz": 44.8}


def test_a_mode_integrated_in_time_rings_down_along_its_law():
    """An impulse into backbone_mode_acc, read back by the ringing windows: the law's slope."""
    law = AmplitudeLaw((0.02, 1.0), (7.6, 6.8), (0.02, 0.02), -0.8, -20.0, 40)
    drive = np.zeros((1, 900))
    drive[0, 200:204] = 150.0  # a knock, m/s²
    acc = backbone_mode_acc(drive, np.array([1.0 / FS_HZ]), 0.01, law)[0]
    platform = np.where(np.arange(900) < 204, 1.0, 0.0) * np.sin(np.arange(900))  # "motion" until the knock
    windows = free_decay_windows(acc, platform, FS_HZ, 7.3)
    fitted = fit_amplitude_law([windows] * 3)
    assert fitted is not None and windows.amplitude_m_s2.max() > 0.3
    assert fitted.freq_slope_hz == pytest.approx(-0.8, rel=0.1)
    assert np.allclose(windows.damping[windows.clean], 0.02, atol=0.004)


def test_the_compiled_integration_is_its_python_source_to_the_bit():
    """backbone_mode_acc runs _rk4_rows compiled; the same function run by Python (numba's
    ``py_func``) gives the same numbers bit for bit, on rows of different steps that cross every
    segment of a three-knot law and its ends."""
    from objectives.backbone import _compiled_rk4_rows

    law = AmplitudeLaw((0.05, 0.4, 1.2), (7.6, 7.2, 6.8), (0.02, 0.03, 0.05), -1.0, -15.0, 40)
    step_s = np.array([0.004, 0.005, 0.0045])
    t = np.arange(600) * step_s[:, None]
    drive = np.array([[0.1], [1.5], [25.0]]) * np.sin(2 * np.pi * 7.3 * t)  # m/s², near resonance
    compiled = backbone_mode_acc(drive, step_s, 0.01, law)
    by_python = np.empty_like(compiled)
    _compiled_rk4_rows().py_func(-0.01 * drive, step_s, *(np.array(k) for k in (
        law.amplitude_m_s2, law.freq_hz, law.damping)), by_python)
    assert np.array_equal(compiled, by_python)
    peaks = np.abs(compiled).max(axis=1)
    assert peaks[0] < 0.05 < 1.2 < peaks[2]  # the quiet row below the first knot, the loud above the last


def test_an_amplitude_law_with_knots_out_of_order_is_refused():
    with pytest.raises(ValueError, match="knots must be finite and increasing"):
        AmplitudeLaw((0.4, 0.1), (7.6, 7.2), (0.02, 0.03), -1.0, -15.0, 40)
    with pytest.raises(ValueError, match=">= 2 knots"):
        AmplitudeLaw((0.1, 0.4), (7.6,), (0.02, 0.03), -1.0, -15.0, 40)
    with pytest.raises(ValueError, match="positive finite"):
        AmplitudeLaw.from_record({**AmplitudeLaw((0.1, 0.4), (7.6, 7.2), (0.02, 0.03), -1.0, -15.0, 40)
                                  .as_record(), "damping": [0.02, -0.01]})


def test_phi_with_a_flat_law_is_the_linear_phi():
    """The mode integrated in time against the same mode in the frequency domain: within 0.5 %
    (the burst stepped in time from rest against the circular one; the fine grid agrees within 0.1 %)."""
    flat = AmplitudeLaw((0.1, 1.0), (7.6, 7.6), (0.03, 0.03), 0.0, 0.0, 20)
    linear = steady_state_peaks(PATH, ROWS, 0.05, FRAME, **OPTIONS)
    timed = steady_state_peaks(PATH, ROWS, 0.05, FRAME, amplitude_law=(0, flat), **OPTIONS)
    assert np.allclose(timed, linear, rtol=0.005)


def test_phi_with_a_softening_law_lies_between_its_ends_linear_phis():
    """A mode softening from 7.6 to 6.6 Hz responds as no single linear mode does, but its peak
    lies within the range of the linear modes it passes through."""
    soft = AmplitudeLaw((0.05, 1.5), (7.6, 6.6), (0.03, 0.03), -0.7, -15.0, 40)
    phi = steady_state_peaks(PATH, ROWS, 0.05, FRAME, amplitude_law=(0, soft), **OPTIONS)
    ends = [steady_state_peaks(PATH, ROWS, 0.05, ModalFrame((FrameMode(f, 0.03, 0.01), FRAME.modes[1])),
                               **OPTIONS) for f in np.linspace(6.6, 7.6, 11)]
    assert np.all(phi >= np.min(ends, axis=0) * 0.97) and np.all(phi <= np.max(ends, axis=0) * 1.03)
    with pytest.raises(ValueError, match="needs n_cycles"):
        steady_state_peaks(PATH, ROWS, 0.05, FRAME, amplitude_law=(0, soft), lowpass_hz=44.8)
    with pytest.raises(ValueError, match="mode 2"):
        steady_state_peaks(PATH, ROWS, 0.05, FRAME, amplitude_law=(2, soft), **OPTIONS)


def test_a_rows_phi_with_the_law_does_not_depend_on_the_rows_batched_with_it():
    """Each row integrates and looks for its peak over its own burst and ringing."""
    soft = AmplitudeLaw((0.05, 1.5), (7.6, 6.6), (0.03, 0.03), -0.7, -15.0, 40)
    rows = np.array([[1000.0, 2e4, 5e5], [3000.0, 8e4, 2.5e6], *ROWS])
    options = {**OPTIONS, "amplitude_law": (0, soft)}
    batch = steady_state_peaks(PATH, rows, 0.05, FRAME, **options)
    alone = [steady_state_peaks(PATH, row, 0.05, FRAME, **options)[0] for row in rows]
    assert np.allclose(batch, alone, rtol=1e-12, atol=0)


def test_the_check_moves_a_nonlinear_main_mode_through_its_law():
    """agent.check's frame uncertainty moves the main mode by a few per cent: with an amplitude
    law that is the law's frequencies, which are what φ then uses."""
    from agent.check import _moved
    from agent.model.priors import VibrationPrior

    soft = AmplitudeLaw((0.05, 1.5), (7.6, 6.6), (0.03, 0.03), -0.7, -15.0, 40)
    prior = VibrationPrior(PATH, 0.05, FRAME, 0.05, 4, 44.8, amplitude_law=soft)
    moved = _moved(prior, 1.02)
    assert moved.amplitude_law.freq_hz == pytest.approx((7.752, 6.732))
    assert not np.allclose(moved(ROWS), prior(ROWS), rtol=1e-3)
