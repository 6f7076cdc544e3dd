"""The simulated robot–frame–IMU cell behaves like the paper's rig (issue 3; docs/method.md §1–4, §8)."""

from __future__ import annotations

import json
import math
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import spearmanr

from adapters import MotionParams, load_adapter
from adapters.simulated import STANDARD_GRAVITY, SimOptions, SimulatedCell, from_config, parse_options
from objectives import features

CASE_B = MotionParams(2000.0, 50000.0, 2.5e6)  # the paper's Case B (docs/method.md §1)
FASTEST = MotionParams(3000.0, 80000.0, 2.5e6)  # fastest point of the docs/method.md §8 grid
SLOWEST = MotionParams(1000.0, 20000.0, 5e5)
SIM_TOML = Path(__file__).resolve().parents[2] / "configs" / "sim.toml"
# Noise, bias, drift, jitter, lead-in and clock offset all off: the recording is the truth.
QUIET_IMU = {"noise_ug_rthz": 0.0, "bias_mg": 0.0, "bias_drift_mg": 0.0}
QUIET = {"lead_in_s": [0.0, 0.0], "clock_offset_ms": 0.0, "frame": {"frequency_jitter": 0.0},
         "platform_imu": QUIET_IMU, "frame_imu": QUIET_IMU}


def _grid() -> np.ndarray:
    """The docs/method.md §8 grid, shape (315, 3) of (v, a, j)."""
    v = np.arange(1000.0, 3001.0, 500.0)
    a = np.arange(20000.0, 80001.0, 10000.0)
    j = np.arange(5e5, 2.5e6 + 1.0, 2.5e5)
    return np.array(np.meshgrid(v, a, j, indexing="ij")).reshape(3, -1).T


def _time(rec) -> np.ndarray:
    return np.arange(rec.robot_acc.size) / rec.fs


# --------------------------------------------------------------------------- defaults, contract


def test_empty_options_give_the_papers_cell_and_sim_toml_agrees():
    opts = parse_options({})
    assert opts == SimOptions() == parse_options(None)
    main = opts.frame.modes[0]
    assert (main.freq_hz, main.damping) == (7.6, 0.02)
    assert len(opts.frame.modes) >= 2 and opts.frame.modes[1].gain < main.gain
    assert opts.fs_hz == 200.0 and opts.platform_imu.range_g == 16
    if SIM_TOML.exists():  # the embedded default writes the defaults out
        config = tomllib.loads(SIM_TOML.read_text())
        assert parse_options(config["adapter"].get("options", {})) == opts


def test_a_trial_returns_recordings_at_200_hz_with_meta():
    cell = SimulatedCell(seed=1)
    recs = cell.run_trial(CASE_B, repeats=4)
    assert len(recs) == 4
    for k, rec in enumerate(recs):
        assert rec.fs == 200.0 and rec.n_cycles == 4
        assert rec.robot_acc.shape == rec.frame_acc.shape
        meta = rec.meta
        assert rec.robot_acc.size == round(meta["window_s"] * rec.fs)
        assert meta["window_s"] >= max(6.0, 0.8 + 4 * meta["cycle_time_true_s"] + 3.0) - 1 / rec.fs
        assert 0.3 <= meta["lead_in_s"] <= 0.8
        assert abs(meta["clock_offset_s"]) <= 0.005
        assert abs(meta["frame_freq_scale"] - 1.0) <= 0.005
        assert meta["saturated"] == {"robot": False, "frame": False}
        assert (meta["sim_seed"], meta["trial_index"], meta["repeat_index"]) == (1, 0, k)
        json.dumps(meta)  # plain data, storable in the campaign state
        # Features come from objectives, as for every adapter (docs/design.md "Contracts").
        cycle = features.estimate_cycle_time_s(rec.robot_acc, rec.fs, rec.n_cycles)
        assert cycle == pytest.approx(meta["cycle_time_true_s"], rel=5e-3)
    assert cell.trials_run == 1


@pytest.mark.timing
def test_one_four_repeat_trial_is_well_under_a_second():
    cell = SimulatedCell()
    cell.run_trial(CASE_B, repeats=1)  # warm-up
    start = time.perf_counter()
    cell.run_trial(SLOWEST, repeats=4)
    assert time.perf_counter() - start < 0.5


# --------------------------------------------------------------------------- physics


def test_platform_signal_has_only_odd_harmonics():
    # Half-period antisymmetry of the Y motion (docs/method.md §2): even harmonics vanish.
    for params in (CASE_B, SLOWEST, FASTEST):
        rec = SimulatedCell(seed=3).run_trial(params, repeats=1)[0]
        period, lead = rec.meta["cycle_time_true_s"], rec.meta["lead_in_s"]
        t = _time(rec)
        moving = (t >= lead) & (t < lead + rec.n_cycles * period)
        x, tau = rec.robot_acc[moving] - np.median(rec.robot_acc), t[moving] - lead
        c = np.array([abs(np.mean(x * np.exp(-2j * np.pi * k * tau / period))) for k in range(1, 13)])
        odd, even = c[0::2], c[1::2]
        assert even.max() < 0.03 * odd.max()
        assert np.sort(odd)[-3] > 0.3 * odd.max()  # at least three strong odd harmonics


def test_frame_rings_for_seconds_after_the_last_cycle():
    rec = SimulatedCell(seed=4).run_trial(CASE_B, repeats=1)[0]
    t, stop = _time(rec), rec.meta["motion_stop_s"]
    frame = rec.frame_acc - np.median(rec.frame_acc)
    at_stop = np.abs(frame[(t >= stop) & (t < stop + 0.5)]).max()
    after_2s = np.abs(frame[(t >= stop + 2.0) & (t < stop + 2.5)]).max()
    noise = np.std(frame[t < rec.meta["lead_in_s"] - 0.05])
    # ζ = 0.02 at 7.6 Hz leaves exp(−ζω·2 s) ≈ 15 % after 2 s (paper: rings ≈ 3 s).
    assert after_2s > 0.08 * at_stop
    assert after_2s > 5 * noise
    assert t[-1] - stop >= 3.0 - 1 / rec.fs


@pytest.mark.parametrize("resonance_hz", [7.6, 10.0])
def test_frf_from_simulated_trials_finds_the_configured_resonance(resonance_hz):
    modes = [{"freq_hz": resonance_hz, "damping": 0.02, "gain": 0.01},
             {"freq_hz": 21.0, "damping": 0.03, "gain": 0.004}]
    cell = SimulatedCell({"frame": {"modes": modes}}, seed=5)
    recs = []
    # Several parameter sets, as on the rig: one motion alone has spectral zeros (docs/method.md §2).
    for params in (CASE_B, FASTEST, MotionParams(1500.0, 40000.0, 5e5),
                   MotionParams(2500.0, 60000.0, 1e6), MotionParams(1000.0, 30000.0, 1.5e6)):
        recs += cell.run_trial(params, repeats=2)
    n = min(r.robot_acc.size for r in recs)
    response = features.frequency_response([r.robot_acc[:n] for r in recs],
                                           [r.frame_acc[:n] for r in recs], 200.0)
    peak = features.find_resonance(response)
    assert peak.freq_hz == pytest.approx(resonance_hz, rel=0.03)
    assert peak.damping_ratio == pytest.approx(0.02, rel=0.5)


def test_vibration_falls_with_cycle_time_but_varies_at_equal_cycle_time():
    cycle, vib = SimulatedCell().true_features_many(_grid())
    assert cycle.min() == pytest.approx(0.54, abs=0.03) and cycle.max() == pytest.approx(1.2, abs=0.03)
    assert vib.min() > 0.2 and vib.max() < 20.0  # plausible frame accelerations, m/s²
    assert spearmanr(cycle, vib).statistic < -0.5
    spread = [vib[m].max() / vib[m].min() for m in (np.abs(cycle - c) <= 0.02 * c for c in cycle)]
    assert max(spread) >= 1.5  # paper, Fig. 12: up to 2×


def test_true_vibration_is_continuous_in_the_limits():
    """A 1e-7 relative change of v moves the vibration by a matching tiny amount: the blends'
    centripetal steps are not rounded to the simulation clock (objectives.path.interval_mean_acc);
    with point samples this point jumped by 4.8 % between 2.3416 and 2.4538 m/s²."""
    cell = SimulatedCell({"executed": {"dwell_s": 0.1, "blend_radius_mm": 30.0}})
    v, a, j = 2381.9488123432147, 63757.03736004604, 2343479.3470537197
    values = [cell.true_features((v * (1 + dv), a, j))[1] for dv in (0.0, 1e-7, 1e-6, -1e-6)]
    assert max(values) / min(values) - 1 < 1e-4


def test_true_features_are_the_recordings_without_noise():
    cell = SimulatedCell(QUIET)
    for params in (CASE_B, SLOWEST):
        rec = cell.run_trial(params, repeats=1)[0]
        cycle, vib = cell.true_features(params)
        assert cycle == rec.meta["cycle_time_true_s"]
        # 200 Hz sampling of a 7.6 Hz peak and 16-bit steps: within 1 %.
        assert features.vibration_index(rec.frame_acc) == pytest.approx(vib, rel=0.01)
    noisy = SimulatedCell(seed=2).run_trial(CASE_B, repeats=4)
    measured = np.mean([features.vibration_index(r.frame_acc) for r in noisy])
    assert measured == pytest.approx(cell.true_features(CASE_B)[1], rel=0.1)


# --------------------------------------------------------------------------- sensor range


def test_parameters_at_the_edge_of_the_sensor_range_flag_saturation():
    at_2g = SimulatedCell({"platform_imu": {"range_g": 2}}).run_trial(CASE_B, repeats=1)[0]
    assert at_2g.meta["saturated"] == {"robot": True, "frame": False}
    full_scale = 2 * STANDARD_GRAVITY
    assert np.abs(at_2g.robot_acc).max() == pytest.approx(full_scale, rel=1e-3)
    assert features.is_saturated(at_2g.robot_acc, full_scale)
    # At 16 g the blends of the fastest grid point (≈ 16.2 g along Y) still clip.
    fastest = SimulatedCell(seed=6).run_trial(FASTEST, repeats=2)
    assert all(r.meta["saturated"]["robot"] for r in fastest)
    assert not SimulatedCell(seed=6).run_trial(SLOWEST, repeats=1)[0].meta["saturated"]["robot"]


# --------------------------------------------------------------------------- seeds


def _signals(recs) -> list[np.ndarray]:
    return [np.concatenate([r.robot_acc, r.frame_acc]) for r in recs]


def test_same_seed_same_calls_give_identical_recordings():
    first, second = SimulatedCell(seed=7), SimulatedCell(seed=7)
    for params in (CASE_B, SLOWEST, CASE_B):
        a, b = first.run_trial(params, repeats=2), second.run_trial(params, repeats=2)
        for x, y in zip(a, b, strict=True):
            assert np.array_equal(x.robot_acc, y.robot_acc) and np.array_equal(x.frame_acc, y.frame_acc)
            assert x.meta == y.meta


def test_different_seeds_trials_and_repeats_give_different_noise():
    a = _signals(SimulatedCell(seed=8).run_trial(CASE_B, repeats=2))
    b = _signals(SimulatedCell(seed=9).run_trial(CASE_B, repeats=2))
    assert not np.array_equal(a[0], b[0])
    assert a[0].shape != a[1].shape or not np.array_equal(a[0], a[1])  # repeats differ
    cell = SimulatedCell(seed=8)
    once, again = cell.run_trial(CASE_B, repeats=1)[0], cell.run_trial(CASE_B, repeats=1)[0]
    assert once.meta["lead_in_s"] != again.meta["lead_in_s"]  # trial 0 vs trial 1
    # Same draws but the noise: only the noise differs, at the datasheet's level.
    quiet = {**QUIET, "platform_imu": {"bias_mg": 0.0}, "frame_imu": {"bias_mg": 0.0}}
    x = SimulatedCell(quiet, seed=1).run_trial(CASE_B, repeats=1)[0].frame_acc
    y = SimulatedCell(quiet, seed=2).run_trial(CASE_B, repeats=1)[0].frame_acc
    sigma = 300e-6 * STANDARD_GRAVITY * math.sqrt(1.11 * 44.8)  # density · √(noise bandwidth)
    assert np.std(x - y) / math.sqrt(2) == pytest.approx(sigma, rel=0.25)


# --------------------------------------------------------------------------- config


@pytest.mark.parametrize(
    ("options", "key"),
    [
        ({"frame": {"modes": [{"freq_hz": 7.6, "damping": 0.02, "gain": 0.01},
                              {"freq_hz": 21.0, "damping": -0.1, "gain": 0.004}]}},
         "adapter.options.frame.modes[1].damping: must be > 0"),
        ({"platform_imu": {"range_g": 3}}, "adapter.options.platform_imu.range_g"),
        ({"frame_imu": {"dlpf_hz": 600.0}}, "adapter.options.frame_imu.dlpf_hz"),
        ({"lead_in_s": [0.8, 0.3]}, "adapter.options.lead_in_s"),
        ({"fs_hz": "200"}, "adapter.options.fs_hz"),
        ({"frame": {"modes": []}}, "adapter.options.frame.modes"),
        ({"frame": {"modes": [{"freq_hz": 7.6}]}}, "adapter.options.frame.modes[0].damping"),
        ({"imu": {}}, "adapter.options.imu: unknown key"),
        ({"seed": -1}, "adapter.options.seed"),
    ],
)
def test_bad_options_are_one_line_errors_naming_the_key(options, key):
    with pytest.raises(ValueError) as info:
        SimulatedCell(options)
    message = str(info.value)
    assert message.startswith(key) and "\n" not in message


def test_load_adapter_builds_the_cell_from_the_whole_config():
    config = {
        "cell": {"path_mm": [[0, -150, -960], [0, -150, -860], [0, 150, -860], [0, 150, -960]],
                 "blend_radius_mm": 50.0, "dwell_s": 0.05, "n_cycles": 3},
        "campaign": {"seed": 11, "repeats": 4},
        "adapter": {"kind": "simulated", "options": {"frame_imu": {"range_g": 8}}},
    }
    cell = load_adapter(config)
    assert isinstance(cell, SimulatedCell)
    assert (cell.seed, cell.n_cycles, cell.options.frame_imu.range_g) == (11, 3, 8)
    rec = cell.run_trial(CASE_B, repeats=1)[0]
    assert rec.n_cycles == 3 and rec.meta["range_m_s2"]["frame"] == pytest.approx(8 * STANDARD_GRAVITY)
    cell.close()
    cell.close()
    assert from_config({"adapter": {"kind": "simulated", "options": {"seed": 5}}}).seed == 5
    assert from_config({}).n_cycles == 4
