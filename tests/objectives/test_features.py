"""Features from IMU signals (docs/method.md §3–4) on synthetic 200 Hz recordings."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import signal as sps

from objectives.features import (
    RepeatSummary,
    estimate_cycle_time_s,
    expected_vibration_index,
    find_resonance,
    frequency_response,
    is_saturated,
    rest_noise_rms,
    saturation_fraction,
    summarize_repeats,
    vibration_index,
)
from objectives.path import DoorPath, pick_place_cycle

FS_HZ = 200.0
GRAVITY = 9.81
FN_HZ, ZETA = 7.6, 0.02  # the paper's frame (docs/method.md §3)


def _platform_acc(v, a, j, dwell_s, n_cycles, *, path=None, axis=None, lead_s=0.5,
                  window_s=6.0, phase_s=0.0):
    """Platform acceleration (m/s^2, noise-free, no offset) and the true cycle time (s).

    ``axis=None`` uses the arc-length acceleration of the law; ``axis=1`` the Y component
    along ``path`` (corner blends included).
    """
    path = path or DoorPath(((0.0, 0.0, 0.0), (0.0, 500.0, 0.0)), blend_radius_mm=0.0)
    cycle = pick_place_cycle(path, v, a, j, dwell_s)
    t = np.arange(round(window_s * FS_HZ)) / FS_HZ - lead_s - phase_s
    run = np.clip(t, 0.0, None)
    acc = cycle.arc_motion(run).acc_mm_s2 if axis is None else cycle.sample(run).acc_mm_s2[:, axis]
    moving = (t >= 0.0) & (t < n_cycles * cycle.period_s)
    return np.where(moving, acc, 0.0) / 1000.0, cycle.period_s


def _frame_filter(fs_hz=FS_HZ, fn_hz=FN_HZ, zeta=ZETA):
    """Digital second-order mode (impulse-invariant poles, unit DC gain): (b, a)."""
    wn = 2 * math.pi * fn_hz
    pole = np.exp((-zeta * wn + 1j * wn * math.sqrt(1 - zeta**2)) / fs_hz)
    den = np.array([1.0, -2.0 * pole.real, abs(pole) ** 2])
    return np.array([den.sum()]), den


# --------------------------------------------------------------------------- cycle time


@settings(max_examples=30, deadline=None)
@given(
    v=st.floats(1000.0, 3000.0),
    a=st.floats(20000.0, 80000.0),
    j=st.floats(5e5, 2.5e6),
    dwell=st.floats(0.0, 0.3),
    n_cycles=st.integers(1, 4),
    noise=st.floats(0.0, 1.0),
    bias=st.floats(-2.0, 2.0),
    gravity_share=st.floats(-1.0, 1.0),
    lead_s=st.floats(0.0, 1.0),
    phase_s=st.floats(0.0, 1 / FS_HZ),
    seed=st.integers(0, 2**16),
)
def test_cycle_time_within_one_percent(v, a, j, dwell, n_cycles, noise, bias, gravity_share,
                                       lead_s, phase_s, seed):
    acc, period = _platform_acc(v, a, j, dwell, n_cycles, lead_s=lead_s, phase_s=phase_s,
                                window_s=lead_s + n_cycles * 1.5 + 1.0)
    rng = np.random.default_rng(seed)
    x = acc + bias + gravity_share * GRAVITY + noise * rng.standard_normal(acc.size)
    assert estimate_cycle_time_s(x, FS_HZ, n_cycles) == pytest.approx(period, rel=0.01)


@pytest.mark.parametrize("v, a, j", [(2000.0, 50000.0, 2.5e6), (1000.0, 20000.0, 5e5),
                                     (3000.0, 80000.0, 1.5e6)])
def test_cycle_time_on_the_door_path_y_axis(v, a, j):
    acc, period = _platform_acc(v, a, j, 0.05, 4, path=DoorPath(), axis=1)
    x = acc + 0.4 + 0.3 * np.random.default_rng(0).standard_normal(acc.size)
    assert estimate_cycle_time_s(x, FS_HZ, 4) == pytest.approx(period, rel=0.01)


def test_long_last_dwell_does_not_bias_the_cycle_time():
    # The paper's (t_stop − t_start)/n would be short by dwell/n = 0.075 s here.
    acc, period = _platform_acc(2000.0, 50000.0, 2.5e6, 0.3, 4, window_s=6.0)
    assert estimate_cycle_time_s(acc, FS_HZ, 4) == pytest.approx(period, rel=0.002)


def test_no_motion_raises():
    rng = np.random.default_rng(1)
    with pytest.raises(ValueError, match="no motion"):
        estimate_cycle_time_s(GRAVITY + 0.3 * rng.standard_normal(1200), FS_HZ, 4)
    with pytest.raises(ValueError, match="no motion"):
        estimate_cycle_time_s(np.full(1200, GRAVITY), FS_HZ, 4)


# --------------------------------------------------------------------------- vibration, repeats


@settings(max_examples=30, deadline=None)
@given(
    noise_fraction=st.floats(0.0, 0.004),
    bias=st.floats(-2.0, 2.0),
    lead_s=st.floats(0.0, 1.0),
    v=st.floats(1000.0, 3000.0),
    seed=st.integers(0, 2**16),
)
def test_vibration_index_recovers_the_peak(noise_fraction, bias, lead_s, v, seed):
    robot, _ = _platform_acc(v, 50000.0, 1e6, 0.02, 4, lead_s=lead_s)
    b, a = _frame_filter()
    frame = sps.lfilter(b, a, robot) * 0.05  # frame ringing, m/s^2
    peak = np.max(np.abs(frame))
    rng = np.random.default_rng(seed)
    x = frame + bias + GRAVITY + noise_fraction * peak * rng.standard_normal(frame.size)
    assert vibration_index(x) == pytest.approx(peak, rel=0.02)


def _noisy_peaks(frame, draw, n_draws, rng):
    return np.mean([np.max(np.abs(frame + draw(rng))) for _ in range(n_draws)])


def test_the_noise_is_read_from_the_rest_before_the_motion():
    """A recording with 0.4 s of rest before the motion: the frame's noise RMS within 10 % (the
    frame's bias left out); a recording that moves from its first samples: None."""
    robot, _ = _platform_acc(2000.0, 50000.0, 1e6, 0.02, 4, lead_s=0.4)
    b, a = _frame_filter()
    rng = np.random.default_rng(2)
    frame = sps.lfilter(b, a, robot) * 0.05 + 0.3 + 0.04 * rng.standard_normal(robot.size)
    assert rest_noise_rms(robot, frame, FS_HZ) == pytest.approx(0.04, rel=0.1)
    moving, _ = _platform_acc(2000.0, 50000.0, 1e6, 0.02, 4, lead_s=0.05)
    assert rest_noise_rms(moving, 0.04 * rng.standard_normal(moving.size), FS_HZ) is None


def test_the_expected_index_through_noise_is_the_mean_noisy_peak():
    """A ringing frame (a single transient's peak) and a steady one (many peaks near the top),
    through the MPU9250's noise (white at 1 kHz, its 44.8 Hz low-pass, read at 200 Hz: lag-1
    correlation ≈ 0.5) and through white noise of the same RMS: the formula is the mean peak of
    2,000 draws within 1 % (white: 0.5 %), the steady signal's bias the larger."""
    from adapters.mpu9250 import ImuOptions, read_axis

    robot, _ = _platform_acc(2000.0, 50000.0, 1e6, 0.02, 4)
    b, a = _frame_filter()
    ringing = sps.lfilter(b, a, robot) * 0.05
    steady = np.max(np.abs(ringing)) * np.sin(2 * np.pi * 7.6 * np.arange(ringing.size) / FS_HZ)
    imu, internal_hz = ImuOptions(noise_ug_rthz=2500.0), 1000.0
    step = round(internal_hz / FS_HZ)
    t_fine, t_read = np.arange(ringing.size * step) / internal_hz, np.arange(ringing.size) / FS_HZ

    dlpf = imu.dlpf(internal_hz)

    def chip(rng):
        return read_axis(np.zeros(t_fine.size), t_fine, t_read, imu, internal_hz, dlpf, 0.0, rng)[0]

    def white(rng):
        return rms * rng.standard_normal(t_read.size)

    rng = np.random.default_rng(4)
    rms = float(np.std(np.concatenate([chip(rng) for _ in range(20)])))
    biases = []
    for frame in (ringing, steady):
        expected = expected_vibration_index(frame, rms)
        assert expected == pytest.approx(_noisy_peaks(frame, chip, 2000, rng), rel=0.01)
        assert expected == pytest.approx(_noisy_peaks(frame, white, 2000, rng), rel=0.005)
        biases.append(expected - np.max(np.abs(frame)))
    assert 0.0 < biases[0] < biases[1]
    assert expected_vibration_index(ringing, 0.0) == np.max(np.abs(ringing))
    doubled = expected_vibration_index(np.repeat(ringing, 2), rms)
    assert expected_vibration_index(ringing, rms, samples_per_point=2.0) == pytest.approx(doubled, rel=1e-9)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-1e3, 1e3), min_size=1, max_size=10))
def test_summarize_repeats(values):
    summary = summarize_repeats(values)
    assert isinstance(summary, RepeatSummary)
    assert summary.values == tuple(values)
    assert summary.n == len(values)
    assert summary.mean == pytest.approx(np.mean(values), abs=1e-9)
    expected = np.std(values, ddof=1) / math.sqrt(len(values)) if len(values) > 1 else 0.0
    assert summary.sem == pytest.approx(expected, abs=1e-9)


def test_summarize_repeats_known_values():
    summary = summarize_repeats([1.0, 2.0, 3.0, 4.0])
    assert summary.mean == 2.5
    assert summary.sem == pytest.approx(np.std([1, 2, 3, 4], ddof=1) / 2)
    assert summarize_repeats([0.66]).sem == 0.0


# --------------------------------------------------------------------------- saturation


def test_saturation_flag():
    range_m_s2 = 16 * GRAVITY
    t = np.arange(1200) / FS_HZ
    loud = 1.3 * range_m_s2 * np.sin(2 * np.pi * 2.0 * t)
    clipped = np.clip(loud, -range_m_s2, range_m_s2)
    assert saturation_fraction(clipped, range_m_s2) > 0.3
    assert is_saturated(clipped, range_m_s2)
    quiet = 0.5 * range_m_s2 * np.sin(2 * np.pi * 2.0 * t)
    assert saturation_fraction(quiet, range_m_s2) == 0.0
    assert not is_saturated(quiet, range_m_s2)
    one_sample = quiet.copy()
    one_sample[100] = range_m_s2  # one sample in 1200 is below the 0.1 % default
    assert not is_saturated(one_sample, range_m_s2)
    assert is_saturated(one_sample, range_m_s2, min_fraction=0.0)


# --------------------------------------------------------------------------- frequency response


def _burst_recordings(params, noise=(0.05, 0.02), seed=0):
    b, a = _frame_filter()
    rng = np.random.default_rng(seed)
    robots, frames = [], []
    for v, acc, jerk in params:
        x, _ = _platform_acc(v, acc, jerk, 0.02, 4)
        y = 0.05 * sps.lfilter(b, a, x)
        robots.append(x + 0.3 + noise[0] * rng.standard_normal(x.size))
        frames.append(y - GRAVITY + noise[1] * 0.05 * rng.standard_normal(y.size))
    return robots, frames


@pytest.mark.parametrize("n_recordings", [1, 4])
def test_frf_finds_the_frame_mode_from_motion_bursts(n_recordings):
    params = [(2000.0, 50000.0, 2.5e6), (1500.0, 30000.0, 1e6), (3000.0, 80000.0, 1.5e6),
              (1000.0, 20000.0, 5e5)][:n_recordings]
    robots, frames = _burst_recordings(params)
    response = frequency_response(robots, frames, FS_HZ)
    assert response.n_averages == n_recordings
    assert response.freq_hz.shape == response.h1.shape == response.coherence.shape
    res = find_resonance(response, band_hz=(3.0, 20.0))
    assert res.freq_hz == pytest.approx(FN_HZ, rel=0.02)
    assert res.band_hz[0] < FN_HZ < res.band_hz[1]
    assert res.damping_ratio == pytest.approx(ZETA, rel=0.3)
    assert np.all((response.coherence >= 0) & (response.coherence <= 1))


def test_frf_finds_the_frame_mode_from_white_noise():
    b, a = _frame_filter()
    rng = np.random.default_rng(3)
    x = rng.standard_normal(60000)
    y = sps.lfilter(b, a, x) + 0.01 * rng.standard_normal(x.size)
    response = frequency_response(x, y, FS_HZ, nperseg=4096)
    assert response.n_averages > 10
    res = find_resonance(response, band_hz=(3.0, 20.0))
    assert res.freq_hz == pytest.approx(FN_HZ, rel=0.02)
    near = np.abs(response.freq_hz - FN_HZ) < 0.5
    assert np.all(response.coherence[near] > 0.9)


def test_frf_accepts_a_2d_array_of_recordings():
    robots, frames = _burst_recordings([(2000.0, 50000.0, 2.5e6), (1500.0, 30000.0, 1e6)])
    a = frequency_response(np.stack(robots), np.stack(frames), FS_HZ)
    b = frequency_response(robots, frames, FS_HZ)
    np.testing.assert_allclose(a.h1, b.h1)


# --------------------------------------------------------------------------- bad input

_OK = np.sin(np.arange(1200) / 10.0)


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: estimate_cycle_time_s([], FS_HZ, 4), "robot_acc"),
        (lambda: estimate_cycle_time_s(np.r_[_OK, np.nan], FS_HZ, 4), "non-finite"),
        (lambda: estimate_cycle_time_s(_OK, 0.0, 4), "fs_hz"),
        (lambda: estimate_cycle_time_s(_OK, np.inf, 4), "fs_hz"),
        (lambda: estimate_cycle_time_s(_OK, FS_HZ, 0), "n_cycles"),
        (lambda: estimate_cycle_time_s(_OK, FS_HZ, 2.5), "n_cycles"),
        (lambda: vibration_index([]), "frame_acc"),
        (lambda: vibration_index([1.0, np.inf]), "non-finite"),
        (lambda: expected_vibration_index(_OK, -0.1), "noise_rms_m_s2"),
        (lambda: expected_vibration_index(_OK, 0.1, samples_per_point=0.0), "samples_per_point"),
        (lambda: expected_vibration_index(_OK, 0.1, grid=8), "grid"),
        (lambda: summarize_repeats([]), "values"),
        (lambda: summarize_repeats([1.0, np.nan]), "non-finite"),
        (lambda: saturation_fraction(_OK, 0.0), "range_m_s2"),
        (lambda: saturation_fraction(_OK, 10.0, tolerance_m_s2=20.0), "tolerance_m_s2"),
        (lambda: is_saturated(_OK, 10.0, min_fraction=1.5), "min_fraction"),
        (lambda: frequency_response(_OK, _OK[:-1], FS_HZ), "samples"),
        (lambda: frequency_response([_OK, _OK], [_OK], FS_HZ), "recordings"),
        (lambda: frequency_response([], [], FS_HZ), "robot_acc"),
        (lambda: frequency_response(_OK, np.r_[_OK[:-1], np.nan], FS_HZ), "non-finite"),
        (lambda: frequency_response(_OK, _OK, -1.0), "fs_hz"),
        (lambda: frequency_response(_OK, _OK, FS_HZ, nperseg=5000), "nperseg"),
        (lambda: find_resonance(frequency_response(_OK, _OK, FS_HZ), (5.0, 150.0)), "Nyquist"),
        (lambda: find_resonance(frequency_response(_OK, _OK, FS_HZ), (9.0, 6.0)), "band_hz"),
    ],
)
def test_bad_input_raises_value_error(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_outlier_repeats_flags_a_knocked_repeat_and_never_a_majority() -> None:
    from objectives.features import outlier_repeats

    assert not outlier_repeats([1.00, 1.02, 0.99, 1.01]).any()  # ordinary scatter
    assert outlier_repeats([1.00, 1.02, 2.90, 1.01]).tolist() == [False, False, True, False]
    assert not outlier_repeats([1.0, 3.0]).any()  # two repeats: no majority to judge by
    assert outlier_repeats([1.0, 1.0, 5.0, 9.0, 1.0]).sum() == 2  # at most (n - 1) // 2
    assert not outlier_repeats([0.7000, 0.7001, 0.7003, 0.7000]).any()  # tight, within the floor


def test_trial_features_leave_an_outlier_repeat_out_of_the_mean_and_flag_it() -> None:
    from adapters import MotionParams
    from adapters.simulated import SimulatedCell
    from agent.measure import trial_features

    recs = SimulatedCell(seed=0).run_trial(MotionParams(2000.0, 50000.0, 2.5e6), repeats=4)
    clean = trial_features(recs)
    recs[2].frame_acc[300] += 20.0  # a knock on the frame in repeat 3
    knocked = trial_features(recs)
    assert "outlier:vibration:repeat 3" in knocked.flags
    assert knocked.per_repeat["vibration"][2] > 10.0  # kept in the ledger's per-repeat data
    assert knocked.mean["vibration"] == pytest.approx(
        np.mean([v for k, v in enumerate(clean.per_repeat["vibration"]) if k != 2]))
