"""The physics-engine cell on the real engine: MuJoCo integrates, Ruckig plans (issue 18)."""

from __future__ import annotations

import re
import sys

import numpy as np
import pytest
from conftest import ROOT

pytest.importorskip("mujoco", reason='the mujoco extra is not installed (pip install -e ".[mujoco]")')
pytest.importorskip("ruckig", reason='the mujoco extra is not installed (pip install -e ".[mujoco]")')

from adapters import AdapterError, MotionParams, load_adapter
from adapters.delta_kinematics import DeltaGeometry, forward_kinematics, inverse_kinematics
from adapters.mujoco_cell import (
    FRAME_PRESETS,
    MISSING_EXTRA,
    MujocoCell,
    measure_mode,
    parse_options,
)
from agent.campaign import Campaign
from agent.config import load_config
from agent.measure import trial_features
from objectives.path import DoorPath, pick_place_cycle
from objectives.profiles import move_duration_s

CASE_B = MotionParams(2000.0, 50000.0, 2.5e6)
SLOWEST = MotionParams(1000.0, 20000.0, 5e5)


@pytest.fixture(scope="module")
def cell() -> MujocoCell:
    return MujocoCell(seed=0)


@pytest.mark.parametrize("preset", [None, "stiff", "soft"])
def test_frame_modes_measured_from_an_impulse_match_the_configured_ones(preset):
    """The whole cell, robot holding its pose through its drives: frequency and damping ratio of
    every configured mode within 5 % (the drives add up to +20 % damping before calibration)."""
    options = FRAME_PRESETS[preset] if preset else None
    cell = MujocoCell(options)
    shapes, mass = cell.design.shapes, cell.design.mass_matrix
    for k, mode in enumerate(parse_options(options).frame.modes):
        # An impact shaped like mode k; its response projected back on the mode.
        t, frame_q, _ = cell.ring_down(1e-3 * shapes[:, k], duration_s=4.0)
        freq_hz, damping = measure_mode(t[1:], frame_q[1:] @ (mass @ shapes[:, k]))
        assert freq_hz == pytest.approx(mode.freq_hz, rel=0.05), f"mode {k}"
        assert damping == pytest.approx(mode.damping, rel=0.05), f"mode {k}"
    # The calibration is what makes it so: the springs alone are damped less than configured.
    assert np.all(cell.design.spring_damping[:3] < cell.design.damping[:3])


def test_a_damping_below_what_the_drives_give_is_a_one_line_error_naming_the_key():
    frame = {"modes": [{"freq_hz": 14.0, "damping": 0.03}, {"freq_hz": 19.0, "damping": 0.004}]}
    with pytest.raises(ValueError, match=r"^adapter.options.frame.modes\[1\].damping: the robot's drives "
                                         r"alone damp this mode to ζ ≈ 0.00\d+; configure more") as info:
        MujocoCell({"frame": frame})
    assert "\n" not in str(info.value)


def test_a_hammer_blow_on_the_frame_rings_its_sensor_at_the_lowest_mode(cell):
    """A sideways hit along Y (not shaped like a mode): the frame IMU's spectrum peaks at the
    lowest configured mode, the one the robot's Y motion excites."""
    t, _, frame_acc = cell.ring_down([0.0, 1e-3, 0.0, 0.0, 0.0, 0.0], duration_s=8.0)
    freqs = np.fft.rfftfreq(t.size, t[1] - t[0])
    peak = freqs[np.argmax(np.abs(np.fft.rfft(frame_acc * np.hanning(t.size)))[1:]) + 1]
    assert peak == pytest.approx(parse_options(None).frame.modes[0].freq_hz, rel=0.05)


def test_ruckig_plans_the_time_law_and_the_measured_cycle_time_matches_it(cell):
    path = DoorPath()
    for params in (CASE_B, SLOWEST):
        ref = cell.reference(params)
        assert ref.move_s == pytest.approx(float(move_duration_s(path.length_mm, params.v, params.a,
                                                                 params.j)), rel=1e-6)
        law = pick_place_cycle(path, params.v, params.a, params.j, cell.dwell_s).period_s
        features = trial_features(cell.run_trial(params, repeats=2))
        assert features.mean["cycle_time_s"] == pytest.approx(law, rel=0.01)


def test_the_true_cycle_time_is_the_time_law_of_the_executed_path():
    path_mm = [[0.0, -200.0, -950.0], [0.0, -200.0, -880.0], [0.0, 200.0, -880.0], [0.0, 200.0, -950.0]]
    cell = MujocoCell(path_mm=path_mm, blend_radius_mm=30.0, dwell_s=0.1)
    path = DoorPath(path_mm, 30.0)
    for params in (CASE_B, SLOWEST, MotionParams(3000.0, 80000.0, 2.5e6)):
        law = pick_place_cycle(path, params.v, params.a, params.j, 0.1).period_s
        assert cell.true_cycle_time_s(params) == pytest.approx(law, rel=0.01)
        assert cell.true_cycle_time_s([params.v, params.a, params.j]) == cell.reference(params).period_s


def test_ruckig_plans_every_point_of_a_fine_grid_of_the_box(cell):
    """(2500, 30000, 2.25e6) and 175 more of these points fail in Ruckig when planned in mm."""
    import ruckig

    from adapters.delta_motion import ruckig_move

    v, a, j = np.meshgrid(np.arange(1000.0, 3001.0, 250.0), np.arange(20000.0, 80001.0, 5000.0),
                          np.arange(5e5, 2.5e6 + 1.0, 1.25e5), indexing="ij")
    stroke = DoorPath().length_mm
    for point in np.column_stack([v.ravel(), a.ravel(), j.ravel()]):
        traj = ruckig_move(ruckig, stroke, MotionParams(*point))
        assert traj.duration == pytest.approx(float(move_duration_s(stroke, *point)), rel=1e-9)


def test_the_reference_follows_the_door_path_with_its_blends(cell):
    ref = cell.reference(CASE_B)
    path = DoorPath()
    half = round(ref.period_s / 2 * 1000)
    assert ref.pos_mm[0] == pytest.approx(path.geometry([0.0])[0][0])
    assert ref.pos_mm[half - 10] == pytest.approx(path.geometry([path.length_mm])[0][0], abs=1e-6)
    assert ref.pos_mm[:, 2].max() == pytest.approx(-860.0, abs=1e-6)
    # The rounded corners: the path never reaches the polyline's corner P1.
    assert np.min(np.linalg.norm(ref.pos_mm - [0.0, -150.0, -860.0], axis=1)) > 10.0


def test_inverse_kinematics_round_trips_through_forward_kinematics():
    geo = DeltaGeometry()
    rng = np.random.default_rng(0)
    points = np.column_stack([rng.uniform(-250, 250, 500), rng.uniform(-250, 250, 500),
                              rng.uniform(-1000, -800, 500)])
    theta = inverse_kinematics(geo, points)
    np.testing.assert_allclose(forward_kinematics(geo, theta), points, atol=1e-8)
    elbows = geo.elbows_mm(theta)
    rods = np.linalg.norm(elbows - (points[:, None, :] + geo.platform_radius_mm * geo.radial()), axis=2)
    np.testing.assert_allclose(rods, geo.forearm_mm, atol=1e-8)


def test_the_model_closes_its_chains_where_the_kinematics_put_the_platform(cell):
    import mujoco

    data = mujoco.MjData(cell.model)
    mujoco.mj_forward(cell.model, data)
    platform = data.site("platform_imu").xpos * 1e3
    assert platform == pytest.approx(cell.home_mm, abs=1e-6)
    assert np.max(np.abs(data.efc_pos[data.efc_type == mujoco.mjtConstraint.mjCNSTR_EQUALITY])) < 1e-9


def test_the_parallelograms_keep_the_platform_level_at_the_fastest_corner_of_the_box(cell):
    """Stepping the engine with the drives' commands: the platform turns by less than 0.5°
    against the frame and the chains stay closed within 0.5 mm (the constraints' compliance)."""
    import mujoco

    ref = cell.reference(MotionParams(3000.0, 80000.0, 2.5e6))
    n = len(ref.t_s) // 2  # one go and one return
    commands = cell.drive_commands(ref, n)
    data = mujoco.MjData(cell.model)
    mujoco.mj_resetData(cell.model, data)
    platform, frame = cell.model.body("platform").id, cell.model.body("frame").id
    tilt_deg, gap_mm = 0.0, 0.0
    for k in range(n):
        data.ctrl[:] = commands[k]
        mujoco.mj_step(cell.model, data)
        relative, inverse = np.empty(4), np.empty(4)
        mujoco.mju_negQuat(inverse, data.xquat[frame])
        mujoco.mju_mulQuat(relative, inverse, data.xquat[platform])
        tilt_deg = max(tilt_deg, 2 * np.degrees(np.arccos(min(1.0, abs(relative[0])))))
        chains = data.efc_pos[data.efc_type == mujoco.mjtConstraint.mjCNSTR_EQUALITY]
        gap_mm = max(gap_mm, 1e3 * np.max(np.abs(chains)))
    assert tilt_deg < 0.5 and gap_mm < 0.5


def test_an_unreachable_point_or_path_is_a_one_line_error():
    with pytest.raises(ValueError, match=r"out of the Delta robot's reach"):
        inverse_kinematics(DeltaGeometry(), [[0.0, 0.0, -2000.0]])
    far = [[0.0, -150.0, -1400.0], [0.0, 150.0, -1400.0]]
    with pytest.raises(ValueError, match=r"^cell.path_mm: platform position .* out of the Delta robot"):
        MujocoCell(path_mm=far, blend_radius_mm=0.0)


def test_jerk_far_beyond_the_motors_is_a_clean_adapter_error(cell):
    with pytest.raises(AdapterError, match=r"drives cannot follow .* lags its reference by .* deg"):
        cell.run_trial(MotionParams(5000.0, 1e6, 1e9), repeats=1)
    # The cell is still usable afterwards, and the search box's fastest corner is within the drives.
    rec = cell.run_trial(MotionParams(3000.0, 80000.0, 2.5e6), repeats=1)[0]
    assert 0 < rec.meta["max_following_error_deg"] < parse_options(None).servo.max_following_error_deg


def test_a_frame_driven_beyond_its_elastic_range_is_an_adapter_error(cell):
    with pytest.raises(AdapterError, match=r"simulation went unstable: .*frame beyond"):
        cell.ring_down([0.0, 10.0, 0.0, 0.0, 0.0, 0.0], duration_s=0.1)  # a 10 m/s blow
    assert cell.true_features(CASE_B)[0] == pytest.approx(0.677, abs=1e-3)  # still usable


def test_mujoco_going_unstable_is_one_line_naming_the_cause_and_writes_no_log(cell, tmp_path, monkeypatch,
                                                                              capfd):
    """A 1000 m/s blow: MuJoCo's own warning (non-finite accelerations), which it would print
    and append to MUJOCO_LOG.TXT in the working directory, becomes the AdapterError."""
    monkeypatch.chdir(tmp_path)
    with pytest.raises(AdapterError) as info:
        cell.ring_down([0.0, 1e3, 0.0, 0.0, 0.0, 0.0], duration_s=0.1)
    assert re.fullmatch(r"the MuJoCo simulation went unstable: Nan, Inf or huge value in QACC at DOF \d+ "
                        r"\(joint \w+\); try a smaller adapter.options.timestep_s", str(info.value))
    assert list(tmp_path.iterdir()) == []
    assert "QACC" not in "".join(capfd.readouterr())
    assert cell.true_features(CASE_B)[0] == pytest.approx(0.677, abs=1e-3)  # still usable


def test_recordings_follow_the_contract_and_are_deterministic(cell):
    recs = MujocoCell(seed=3).run_trial(CASE_B, repeats=2)
    again = MujocoCell(seed=3).run_trial(CASE_B, repeats=2)
    for a, b in zip(recs, again, strict=True):
        np.testing.assert_array_equal(a.robot_acc, b.robot_acc)
        np.testing.assert_array_equal(a.frame_acc, b.frame_acc)
    first, second = recs
    assert first.fs == 200.0 and first.n_cycles == 4 and first.robot_acc.shape == first.frame_acc.shape
    assert first.meta["engine"] == "mujoco" and first.meta["repeat_index"] == 0
    assert first.meta["lead_in_s"] != second.meta["lead_in_s"]
    assert first.meta["frame_freq_scale"] != second.meta["frame_freq_scale"]
    lsb = 16 * 9.80665 / 32768
    np.testing.assert_allclose(np.round(first.frame_acc / lsb) * lsb, first.frame_acc)
    # At rest before the lead-in ends, after the ringing has died: quiet; moving: loud.
    t = np.arange(first.robot_acc.size) / first.fs
    quiet = first.robot_acc[t < first.meta["lead_in_s"] - 0.05]
    assert np.std(quiet) < 0.05 and np.ptp(first.robot_acc) > 50.0


def test_true_features_agree_with_the_measured_ones(cell):
    cycle_time_s, vibration = cell.true_features(CASE_B)
    measured = trial_features(cell.run_trial(CASE_B, repeats=4))
    assert measured.mean["cycle_time_s"] == pytest.approx(cycle_time_s, rel=0.01)
    assert measured.mean["vibration"] == pytest.approx(vibration, rel=0.15)


def test_true_features_many_is_true_features_per_point_whatever_the_threads(cell):
    points = [[2000.0, 50000.0, 2.5e6], [1000.0, 20000.0, 5e5], [3000.0, 80000.0, 2.5e6]]
    cycle, vibration = cell.true_features_many(points, threads=2)
    for k, point in enumerate(points):
        assert (cycle[k], vibration[k]) == cell.true_features(point)
    with pytest.raises(ValueError, match=r"shape \(n, 3\)"):
        cell.true_features_many([1.0, 2.0, 3.0])


def test_options_are_checked_with_one_line_errors_naming_the_key():
    cases = [
        ({"frame": {"modes": [{"freq_hz": 10.0, "damping": 1.5}]}},
         r"^adapter.options.frame.modes\[0\].damping: must be < 1"),
        ({"frame": {"modes": [{"freq_hz": 10.0, "damping": 0.02}, {"freq_hz": 9.0, "damping": 0.02}]}},
         r"^adapter.options.frame.modes: frequencies must be strictly ascending"),
        ({"frame": {"modes": [{"freq_hz": 40.0, "damping": 0.02}]}},
         r"^adapter.options.frame.modes: the highest"),
        ({"control_rate_hz": 300.0}, r"^adapter.options.control_rate_hz: "),
        ({"robot": {"forearm_mm": -1.0}}, r"^adapter.options.robot.forearm_mm: must be > 0"),
        ({"servo": {"typo": 1}}, r"^adapter.options.servo.typo: unknown key$"),
    ]
    for options, pattern in cases:
        with pytest.raises(ValueError, match=pattern) as info:
            parse_options(options)
        assert "\n" not in str(info.value)


def test_a_missing_extra_is_one_line_naming_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "mujoco", None)  # what an uninstalled package looks like
    with pytest.raises(ValueError) as info:
        load_adapter({"adapter": {"kind": "mujoco"}})
    assert str(info.value) == MISSING_EXTRA


def test_load_adapter_builds_it_from_the_example_config():
    config = load_config(ROOT / "configs" / "mujoco.toml")
    adapter = load_adapter(config.as_plain())
    assert isinstance(adapter, MujocoCell) and adapter.options == parse_options(None)


def test_a_short_campaign_on_the_physics_engine_ends_feasible(write_config, tmp_path):
    config = load_config(write_config(budget=6, initial=3, repeats=2, adapter='kind = "mujoco"'))
    state = Campaign(config, tmp_path / "S.json").run()
    rec = state.recommendation
    assert len(state.counted()) == 6 and rec["feasible"]
    assert MujocoCell().true_features([rec["v"], rec["a"], rec["j"]])[0] <= 0.8 + 0.005
