"""The simulated cell's options beyond the ideal model (issue 13 part 3; adapters.sim_effects)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from adapters import MotionParams
from adapters.sim_effects import nonlinear_mode_acc
from adapters.simulated import SimulatedCell
from objectives import features
from objectives.path import DoorPath, pick_place_cycle

CASE_B = MotionParams(2000.0, 50000.0, 2.5e6)
GENTLE = MotionParams(1000.0, 20000.0, 5e5)
# Recorded with the default options (commit after the blends' centripetal steps were sampled as
# interval means, objectives.path.interval_mean_acc): the options must not change the defaults.
MAIN_RECORDING = Path(__file__).resolve().parent / "data" / "simulated_main.npz"
QUIET_IMU = {"noise_ug_rthz": 0.0, "bias_mg": 0.0, "bias_drift_mg": 0.0}
QUIET = {"lead_in_s": [0.0, 0.0], "clock_offset_ms": 0.0, "frame": {"frequency_jitter": 0.0},
         "platform_imu": QUIET_IMU, "frame_imu": QUIET_IMU}
MAIN_MODE = {"freq_hz": 7.6, "damping": 0.02, "gain": 0.01}
STRAIGHT_400 = [[0.0, -200.0, -900.0], [0.0, 200.0, -900.0]]  # a stroke with no lift


def _measured_cycle_time_s(cell: SimulatedCell, params: MotionParams, repeats: int = 2) -> float:
    recs = cell.run_trial(params, repeats=repeats)
    return float(np.mean([features.estimate_cycle_time_s(r.robot_acc, r.fs, r.n_cycles) for r in recs]))


def _ringing_freq_hz(x: np.ndarray, fs_hz: float) -> float:
    """Mean frequency of a free decay from its upward zero crossings (interpolated), Hz."""
    up = np.flatnonzero((x[:-1] < 0) & (x[1:] >= 0))
    t = (up + x[up] / (x[up] - x[up + 1])) / fs_hz
    return (len(t) - 1) / (t[-1] - t[0])


# --------------------------------------------------------------------------- defaults


def test_defaults_reproduce_mains_recordings_bit_for_bit():
    main = np.load(MAIN_RECORDING)
    cell = SimulatedCell(seed=3)
    recs = cell.run_trial(CASE_B, repeats=2)
    assert np.array_equal(np.stack([r.robot_acc for r in recs]), main["robot_acc"])
    assert np.array_equal(np.stack([r.frame_acc for r in recs]), main["frame_acc"])
    # The noise-free frame response agrees to the last digits only: numpy's vectorised kernels
    # round differently on different CPUs (AVX-512 or AVX2: 1.5e-14 m/s² seen); the recordings
    # above are quantised to the IMUs' steps, which hides that, and come out bit for bit.
    cycle_time, vibration = cell.true_features_many(main["points"])
    assert np.array_equal(cycle_time, main["cycle_time_s"])
    np.testing.assert_allclose(vibration, main["vibration"], rtol=1e-12, atol=0)
    truth = cell.true_signals(main["points"][0])
    np.testing.assert_allclose(truth.frame_acc, main["true_frame"], rtol=0, atol=1e-12)
    assert np.array_equal(truth.platform_acc, main["true_platform"])
    short = SimulatedCell(seed=4, path_mm=[[0, -100, -960], [0, -100, -860], [0, 100, -860], [0, 100, -960]],
                          dwell_s=0.1, n_cycles=3)
    rec = short.run_trial(MotionParams(1500.0, 40000.0, 1e6), repeats=1)[0]
    assert np.array_equal(rec.robot_acc, main["short_robot"])
    assert np.array_equal(rec.frame_acc, main["short_frame"])
    assert rec.meta["outlier"] is None


# --------------------------------------------------------------------------- executed motion


def test_executed_dwell_changes_the_measured_cycle_time_by_twice_the_change():
    configured = SimulatedCell(seed=1)
    executed = SimulatedCell({"executed": {"dwell_s": 0.15}}, seed=1)
    assert executed.dwell_s == 0.15 and executed.path == configured.path
    for params in (CASE_B, GENTLE):
        diff = _measured_cycle_time_s(executed, params) - _measured_cycle_time_s(configured, params)
        assert diff == pytest.approx(2 * (0.15 - 0.05), abs=2e-3)
        assert executed.true_cycle_time_s(params) - configured.true_cycle_time_s(params) == pytest.approx(0.2)
        assert executed.true_features(params)[0] == executed.true_cycle_time_s(params)


def test_executed_straight_stroke_and_blend_override_the_configured_path():
    cell = SimulatedCell({"executed": {"path_mm": STRAIGHT_400}}, seed=0)
    assert cell.path.length_mm == pytest.approx(400.0)
    expected = pick_place_cycle(DoorPath(STRAIGHT_400), *CASE_B.__dict__.values(), 0.05).period_s
    assert cell.true_cycle_time_s(CASE_B) == pytest.approx(expected)
    assert _measured_cycle_time_s(cell, CASE_B) == pytest.approx(expected, rel=2e-3)
    # No lift: the frame sees no Z drive, so z_coupling no longer matters.
    no_z = SimulatedCell({"executed": {"path_mm": STRAIGHT_400}, "frame": {"z_coupling": 0.0}})
    assert no_z.true_features(CASE_B) == cell.true_features(CASE_B)
    sharp = SimulatedCell({"executed": {"blend_radius_mm": 10.0}})
    assert sharp.path.blend_radius_mm == 10.0 and sharp.path.length_mm > SimulatedCell().path.length_mm
    with pytest.raises(ValueError, match=r"^adapter\.options\.executed: blend_radius_mm=80\.0 is too large"):
        SimulatedCell({"executed": {"blend_radius_mm": 80.0}})


@pytest.mark.parametrize("executed", [{"smoothing_ms": 40.0}, {"servo_bandwidth_hz": 8.0},
                                      {"smoothing_ms": 24.0, "servo_bandwidth_hz": 12.0}])
def test_profile_filters_keep_the_period_but_lower_and_delay_the_acceleration(executed):
    ideal, filtered = SimulatedCell(seed=2), SimulatedCell({"executed": executed}, seed=2)
    period_s = ideal.true_cycle_time_s(CASE_B)
    assert _measured_cycle_time_s(filtered, CASE_B) == pytest.approx(period_s, rel=1e-3)
    a_ideal, a_exec = ideal.true_signals(CASE_B).platform_acc, filtered.true_signals(CASE_B).platform_acc
    assert np.abs(a_exec).max() < 0.85 * np.abs(a_ideal).max()
    lag = np.argmax(np.correlate(a_exec, a_ideal, "full")) - (a_ideal.size - 1)
    assert lag > 0  # the executed motion follows the set-point
    # Unit DC gain: the same velocity change as the set-point (back to rest).
    assert np.sum(a_exec) == pytest.approx(np.sum(a_ideal), abs=1e-9 * np.abs(a_ideal).sum())


# --------------------------------------------------------------------------- frame


def test_rocking_mode_is_driven_through_z_and_read_in_proportion_to_the_lever_arm():
    pivot = [0.0, -1500.0]  # rocking about the floor, 1.5 m below the robot mount
    rocking = {"freq_hz": 9.0, "damping": 0.02, "gain": 0.01, "pivot_mm": pivot}
    at_mount = SimulatedCell({**QUIET, "frame": {"modes": [rocking], "frequency_jitter": 0.0}})
    high = SimulatedCell({**QUIET, "frame": {"modes": [rocking], "frequency_jitter": 0.0,
                                             "sensor_mm": [0.0, 750.0]}})
    at_axis = SimulatedCell({**QUIET, "frame": {"modes": [rocking], "frequency_jitter": 0.0,
                                                "sensor_mm": [0.0, -1500.0]}})
    base = at_mount.true_signals(CASE_B).frame_acc
    # φ_Y(r_s) = 1 − z_s/z_c: 1.5 at 750 mm above the mount, 0 on the axis.
    np.testing.assert_allclose(high.true_signals(CASE_B).frame_acc, 1.5 * base, rtol=1e-12, atol=1e-12)
    assert np.abs(at_axis.true_signals(CASE_B).frame_acc).max() < 1e-12
    # A vertical stroke beside the axis drives the rocking mode (moment y·F_z), a translational
    # mode without z_coupling not at all.
    vertical = {"path_mm": [[0.0, 300.0, -960.0], [0.0, 300.0, -860.0]]}
    rock_z = SimulatedCell({**QUIET, "executed": vertical,
                            "frame": {"modes": [rocking], "z_coupling": 0.0, "frequency_jitter": 0.0}})
    trans_z = SimulatedCell({**QUIET, "executed": vertical,
                             "frame": {"modes": [MAIN_MODE], "z_coupling": 0.0, "frequency_jitter": 0.0}})
    assert rock_z.true_features(CASE_B)[1] > 0.05
    assert trans_z.true_features(CASE_B)[1] == 0.0
    # The platform sensor sees the frame at the platform (φ_Y ≈ 0.36 at z = −960 mm).
    rec = rock_z.run_trial(CASE_B, repeats=1)[0]
    assert np.abs(rec.robot_acc).max() > 0.0


def test_nonlinear_mode_frequency_and_damping_change_with_amplitude():
    fs = 1000.0
    impulse = np.zeros(6000)
    impulse[:20] = 1.0
    mode = {"freq_hz": 7.6, "damping": 0.01, "gain": 1.0}

    def ring(scale: float, ratio: float, growth: float) -> np.ndarray:
        return nonlinear_mode_acc(scale * impulse, fs, **mode, stiffness_ratio=ratio,
                                  damping_growth=growth, ref_amplitude_m_s2=1.0)

    small, large = ring(0.01, 0.7, 0.0)[500:], ring(3.0, 0.7, 0.0)[500:]
    assert _ringing_freq_hz(small, fs) == pytest.approx(7.6 * math.sqrt(1 - 0.01**2), rel=2e-3)
    assert _ringing_freq_hz(large, fs) < 0.97 * _ringing_freq_hz(small, fs)  # softening
    stiff = ring(3.0, 1.5, 0.0)[500:]
    assert _ringing_freq_hz(stiff, fs) > 1.03 * _ringing_freq_hz(small, fs)  # hardening
    # Linear settings: the same mode as the exact (first-order-hold) filter.
    linear = ring(3.0, 1.0, 0.0)
    assert _ringing_freq_hz(linear[500:], fs) == pytest.approx(_ringing_freq_hz(small, fs), rel=1e-4)
    # Amplitude-dependent damping: a large ring decays faster than a small one, relatively.
    def decay(x: np.ndarray) -> float:
        return np.abs(x[4000:5000]).max() / np.abs(x[:1000]).max()

    assert decay(ring(3.0, 1.0, 0.05)) < 0.5 * decay(ring(0.01, 1.0, 0.05))
    assert decay(ring(0.01, 1.0, 0.05)) == pytest.approx(decay(ring(0.01, 1.0, 0.0)), rel=0.05)


def test_nonlinear_frame_in_the_cell_matches_linear_settings_and_shifts_with_amplitude():
    linear = SimulatedCell(QUIET)
    same = SimulatedCell({**QUIET, "frame": {"frequency_jitter": 0.0, "modes": [
        {**MAIN_MODE, "damping_growth": 0.0, "stiffness_ratio": 1.0},
        {"freq_hz": 21.0, "damping": 0.03, "gain": 0.004, "stiffness_ratio": 1.0 + 1e-12}]}})
    assert same.true_features(CASE_B)[1] == pytest.approx(linear.true_features(CASE_B)[1], rel=1e-4)
    soft = SimulatedCell({**QUIET, "frame": {"frequency_jitter": 0.0, "modes": [
        {**MAIN_MODE, "stiffness_ratio": 0.6, "ref_amplitude_m_s2": 0.5}]}})
    only_main = SimulatedCell({**QUIET, "frame": {"frequency_jitter": 0.0, "modes": [MAIN_MODE]}})

    def ringing(cell: SimulatedCell, params: MotionParams) -> tuple[float, float]:
        """Peak and frequency of the first second of free ringing after the motion."""
        start = math.ceil(cell.n_cycles * cell.true_cycle_time_s(params) * 1000.0)
        x = cell.true_signals(params).frame_acc[start:start + 1000]
        return float(np.abs(x).max()), _ringing_freq_hz(x, 1000.0)

    (peak_b, f_b), (peak_g, f_g) = ringing(soft, CASE_B), ringing(soft, GENTLE)
    f_lin = ringing(only_main, CASE_B)[1]
    assert f_lin == pytest.approx(7.6, rel=1e-3)
    assert max(f_b, f_g) < 0.998 * f_lin  # softer than the small-amplitude mode
    assert (f_b < f_g) == (peak_b > peak_g)  # the larger ring is the slower one
    # Recordings use the same integration (repeat frequency scale included).
    rec = soft.run_trial(CASE_B, repeats=1)[0]
    assert features.vibration_index(rec.frame_acc) == pytest.approx(soft.true_features(CASE_B)[1], rel=0.02)


# --------------------------------------------------------------------------- outliers


def test_outlier_repeats_are_seeded_hit_only_the_frame_and_leave_other_draws_alone():
    options = {"outliers": {"probability": 0.5, "bump_m_s2": 4.0}}
    clean = SimulatedCell(seed=5).run_trial(CASE_B, repeats=8)
    hit = SimulatedCell(options, seed=5).run_trial(CASE_B, repeats=8)
    again = SimulatedCell(options, seed=5).run_trial(CASE_B, repeats=8)
    flags = [r.meta["outlier"] is not None for r in hit]
    assert 0 < sum(flags) < 8 and flags == [r.meta["outlier"] is not None for r in again]
    for c, h, g, flagged in zip(clean, hit, again, flags, strict=True):
        assert np.array_equal(h.frame_acc, g.frame_acc)
        assert np.array_equal(c.robot_acc, h.robot_acc)  # same noise, lead-in, clock
        assert np.array_equal(c.frame_acc, h.frame_acc) != flagged
        if flagged:
            assert features.vibration_index(h.frame_acc) > 0.6 * 4.0
    loose_mount = SimulatedCell({"outliers": {"probability": 1.0, "scale": 2.0}, **QUIET})
    scaled = loose_mount.run_trial(CASE_B, repeats=1)
    quiet = SimulatedCell(QUIET).run_trial(CASE_B, repeats=1)
    assert scaled[0].meta["outlier"] == {"bump_at_s": None, "scale": 2.0}
    assert features.vibration_index(scaled[0].frame_acc) == pytest.approx(
        2.0 * features.vibration_index(quiet[0].frame_acc), rel=1e-3)


@pytest.mark.parametrize(("options", "key"), [
    ({"frame": {"modes": [{**MAIN_MODE, "pivot_mm": [0.0, 0.0]}]}},
     "adapter.options.frame.modes[0].pivot_mm"),
    ({"frame": {"modes": [{**MAIN_MODE, "stiffness_ratio": 0.1}]}},
     "adapter.options.frame.modes[0].stiffness_ratio"),
    ({"executed": {"dwell_s": -1.0}}, "adapter.options.executed.dwell_s"),
    ({"executed": {"path": []}}, "adapter.options.executed.path: unknown key"),
    ({"outliers": {"probability": 1.5}}, "adapter.options.outliers.probability"),
])
def test_bad_effect_options_are_one_line_errors_naming_the_key(options, key):
    with pytest.raises(ValueError) as info:
        SimulatedCell(options)
    assert str(info.value).startswith(key) and "\n" not in str(info.value)
