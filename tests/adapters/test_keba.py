"""The KEBA adapter end to end against the emulator: real TCP on 127.0.0.1, real ptys, pyserial.

Every fault of the issue ends as an AdapterError with a clear reason; afterwards the adapter
runs the next trial again (the campaign goes on). Link, readers and waits run on the
emulator's paced clock, so the checks are on what was delivered; the one run on the host's
clock is marked ``timing``.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest

from adapters import load_adapter
from adapters.contract import AdapterError, MotionParams, Recording
from adapters.controller import EchoMismatch
from adapters.emulator import EmulatorFaults, RigEmulator
from adapters.envelope import EnvelopeViolation, SafetyEnvelope
from adapters.keba import KebaAdapter, from_config, parse_options, xcorr_lag
from adapters.simulated import SimulatedCell
from objectives.features import estimate_cycle_time_s, vibration_index
from objectives.path import DoorPath

CASE_B = MotionParams(2000.0, 50000.0, 2.5e6)
SPEEDUP = 10.0  # 2 kHz streams: a 6.5 s repeat in 0.65 s of the emulator's clock


def _config(faults: dict[str, Any] | None = None, **options: Any) -> dict[str, Any]:
    opts: dict[str, Any] = {"emulate": True, "reply_timeout_s": 0.5, "done_margin_s": 0.5,
                            "emulator": {"speedup": SPEEDUP, "faults": faults or {}}}
    opts.update(options)
    return {"cell": {"n_cycles": 4, "dwell_s": 0.05}, "campaign": {"seed": 3},
            "safety": {"v_max": 5000.0, "a_max": 100000.0, "j_max": 5e6},
            "adapter": {"kind": "keba", "options": opts}}


@pytest.fixture
def rig() -> Iterator[Callable[..., KebaAdapter]]:
    made: list[KebaAdapter] = []
    fds_before = len(os.listdir("/proc/self/fd"))

    def make(faults: dict[str, Any] | None = None, **options: Any) -> KebaAdapter:
        adapter = from_config(_config(faults, **options))
        made.append(adapter)
        return adapter

    yield make
    for adapter in made:
        readers = list(adapter._readers.values())
        adapter.close()
        adapter.close()  # twice is fine
        assert adapter.emulator is not None and adapter.emulator.threads_alive == 0  # joined
        assert all(reader._thread is None for reader in readers)
    assert len(os.listdir("/proc/self/fd")) <= fds_before  # sockets and ptys closed


def test_a_trial_through_tcp_and_ptys_measures_like_the_simulator(rig: Callable[..., KebaAdapter]) -> None:
    adapter = rig()
    recs = adapter.run_trial(CASE_B, repeats=2)
    assert len(recs) == 2 and all(isinstance(r, Recording) for r in recs)
    truth_t, truth_a = SimulatedCell(seed=3).true_features(CASE_B)
    for rec in recs:
        assert rec.fs == 200.0 and rec.n_cycles == 4 and rec.robot_acc.shape == rec.frame_acc.shape
        assert rec.meta["window_s"] >= 6.0
        assert estimate_cycle_time_s(rec.robot_acc, rec.fs, rec.n_cycles) == pytest.approx(truth_t, rel=0.01)
        assert vibration_index(rec.frame_acc) == pytest.approx(truth_a, rel=0.1)
        assert abs(rec.meta["platform_lag_s"]) <= 0.03 and rec.meta["platform_corr"] > 0.9
        assert rec.meta["imu"]["robot"]["corrupt"] == 0 and rec.meta["emulator"]["emulated"]
    sent = adapter.emulator.received  # type: ignore[union-attr]
    assert [line.split()[1] for line in sent if "STATUS" not in line] == ["SET", "RUN", "RUN"]


def test_ten_percent_garbage_costs_no_frames(rig: Callable[..., KebaAdapter]) -> None:
    adapter = rig({"garbage_fraction": 0.1})
    rec = adapter.run_trial(CASE_B, repeats=1)[0]
    for name in ("robot", "frame"):
        imu = rec.meta["imu"][name]
        assert imu["skipped_bytes"] / imu["bytes"] == pytest.approx(0.1, abs=0.02)
        assert imu["dropped"] == 0
    truth_t, truth_a = SimulatedCell(seed=3).true_features(CASE_B)
    assert estimate_cycle_time_s(rec.robot_acc, rec.fs, rec.n_cycles) == pytest.approx(truth_t, rel=0.01)
    assert vibration_index(rec.frame_acc) == pytest.approx(truth_a, rel=0.1)


@pytest.mark.parametrize("fault", ["truncate_fraction", "bad_checksum_fraction"])
def test_few_corrupt_frames_counted_many_fail(rig: Callable[..., KebaAdapter], fault: str) -> None:
    adapter = rig({fault: 0.01})
    rec = adapter.run_trial(CASE_B, repeats=1)[0]
    assert rec.meta["imu"]["robot"]["corrupt"] > 0
    adapter.emulator.faults = EmulatorFaults(**{fault: 0.2})  # type: ignore[union-attr]
    with pytest.raises(AdapterError, match=r"repeat 1/1: IMU (robot|frame): \d+\.\d % corrupt frames"):
        adapter.run_trial(CASE_B, repeats=1)


@pytest.mark.parametrize(
    ("faults", "match"),
    [
        ({"imu_silent_after_s": 1.0, "imu_fault": "robot"}, r"IMU robot .*no valid sample for"),
        ({"imu_close_after_s": 1.0, "imu_fault": "frame"}, r"IMU frame: port .* failed"),
        ({"silent_from": "RUN"}, r"link lost while starting RUN .*reply timed out.*; sent STOP"),
        ({"silent_from": "DONE"}, r"no DONE for RUN \d+ within .*; sent STOP"),
        ({"silent_from": "SET"}, r"SET .*reply timed out .* after one reconnection"),
        ({"err_on": "DONE", "err_reason": "drive fault"}, r"RUN \d+ failed: ERR drive fault"),
        ({"err_on": "SET", "err_reason": "not in automatic mode"}, "ERR not in automatic mode"),
        ({"refuse_connection": True}, r"cannot connect: .*[Rr]efused"),
    ],
)
def test_faults_fail_the_trial_with_a_clear_reason(
    rig: Callable[..., KebaAdapter], faults: dict[str, Any], match: str
) -> None:
    adapter = rig(faults)
    with pytest.raises(AdapterError, match=match):
        adapter.run_trial(CASE_B, repeats=1)


def test_different_echo_aborts_before_run(rig: Callable[..., KebaAdapter]) -> None:
    adapter = rig({"echo_factor": 0.9})
    with pytest.raises(EchoMismatch, match=r"accepted v=1800\.0"):
        adapter.run_trial(CASE_B, repeats=1)
    assert not any(" RUN " in line for line in adapter.emulator.received)  # type: ignore[union-attr]


def test_envelope_violation_sends_nothing(rig: Callable[..., KebaAdapter]) -> None:
    adapter = rig()
    with pytest.raises(EnvelopeViolation, match=r"j = 6e\+06 mm/s\^3 exceeds the robot limit safety\.j_max"):
        adapter.run_trial(MotionParams(2000.0, 50000.0, 6e6), repeats=1)
    assert adapter.emulator.received == [] and adapter.emulator.connections == 0  # type: ignore[union-attr]


def test_the_campaign_goes_on_after_a_failed_trial(rig: Callable[..., KebaAdapter]) -> None:
    adapter = rig({"silent_from": "DONE"})
    with pytest.raises(AdapterError, match="no DONE"):
        adapter.run_trial(CASE_B, repeats=1)
    adapter.emulator.faults = EmulatorFaults()  # type: ignore[union-attr]
    assert len(adapter.run_trial(MotionParams(1500.0, 40000.0, 2e6), repeats=1)) == 1
    adapter.emulator.faults = EmulatorFaults(imu_silent_after_s=0.5, imu_fault="frame")  # type: ignore[union-attr]
    with pytest.raises(AdapterError, match="IMU frame"):
        adapter.run_trial(CASE_B, repeats=1)
    adapter.emulator.faults = EmulatorFaults()  # type: ignore[union-attr]
    with pytest.raises(AdapterError, match="IMU frame"):  # that module stays silent (unplugged)
        adapter.run_trial(CASE_B, repeats=1)


def test_text_mode_and_factory_frames(rig: Callable[..., KebaAdapter]) -> None:
    adapter = rig({"other_frames": True}, imu_robot={"mode": "text"})
    rec = adapter.run_trial(CASE_B, repeats=1)[0]
    assert rec.meta["imu"]["frame"]["other_frames"] > 0
    assert rec.meta["platform_corr"] > 0.9


def test_inverted_mounting_is_detected() -> None:
    options = parse_options({"emulate": True, "reply_timeout_s": 0.5})
    match = r"sign is inverted \(set adapter\.options\.imu_robot\.sign = -1\)"
    with RigEmulator(speedup=SPEEDUP, mount_sign={"robot": -1}).start() as emu, KebaAdapter(
        options, envelope=SafetyEnvelope(), path=DoorPath(), emulator=emu
    ) as adapter, pytest.raises(AdapterError, match=match):
        adapter.run_trial(CASE_B, repeats=1)


@pytest.mark.timing
def test_a_trial_on_the_host_clock() -> None:
    from adapters.clock import SYSTEM_CLOCK

    options = parse_options({"emulate": True, "reply_timeout_s": 0.5})
    with RigEmulator(speedup=2.0, clock=SYSTEM_CLOCK).start() as emu, KebaAdapter(
        options, envelope=SafetyEnvelope(), path=DoorPath(), emulator=emu
    ) as adapter:
        (rec,) = adapter.run_trial(CASE_B, repeats=1)
    assert rec.meta["platform_corr"] > 0.9 and rec.meta["window_s"] >= 6.0


def test_load_adapter_builds_it() -> None:
    adapter = load_adapter(_config())
    try:
        assert isinstance(adapter, KebaAdapter) and adapter.emulator is not None
    finally:
        adapter.close()


@pytest.mark.parametrize(
    ("options", "match"),
    [
        ({"emulate": False}, r"adapter\.options\.host: required key is missing"),
        ({"host": "10.0.0.2", "imu_frame": {"port": "/dev/ttyUSB0"}}, r"imu_robot\.port: required key"),
        ({"emulate": True, "bogus": 1}, r"adapter\.options\.bogus: unknown key"),
        ({"emulate": True, "imu_robot": {"sign": 2}}, r"adapter\.options\.imu_robot\.sign: .*got 2"),
        ({"emulate": True, "port": "5050"}, r"adapter\.options\.port: .*integer"),
        ({"emulate": True, "emulator": {"faults": {"junk": 0.1}}}, r"emulator\.faults\.junk: unknown key"),
    ],
)
def test_option_errors_name_the_key(options: dict[str, Any], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        parse_options(options)


def test_site_template_parses() -> None:
    import tomllib
    from pathlib import Path

    for name in ("keba.toml", "keba-emulated.toml"):
        data = tomllib.loads((Path(__file__).parents[2] / "configs" / name).read_text())
        opts = parse_options(data["adapter"]["options"])
        assert opts.fs_hz == 200.0 and opts.imu_robot.axis == "y"


def test_xcorr_lag() -> None:
    t = np.arange(400) / 200.0
    x = np.sin(2 * np.pi * 1.3 * t) * np.exp(-t)
    assert xcorr_lag(np.roll(x, 7), x, 20) == (7, pytest.approx(1.0, abs=0.1))
    lag, corr = xcorr_lag(-x, x, 20)
    assert lag == 0 and corr < -0.99
