"""``quietframe imu setup`` / ``imu check`` against a real pseudo-terminal module.

The commands run on the host's clock, so the module streams in real time; only the test
marked ``timing`` checks the rate they report.
"""

import json
import os

import numpy as np
import pytest

from adapters.clock import SYSTEM_CLOCK
from adapters.imu import encode_acc_frame
from agent.cli import main
from tests.adapters.test_imu import PtySource


@pytest.fixture
def module():
    rng = np.random.default_rng(0)
    src = PtySource(lambda k: encode_acc_frame([0.002 * rng.standard_normal(), 0.0, 1.0]), rate_hz=200.0,
                    clock=SYSTEM_CLOCK)
    yield src
    src.close()


def test_imu_check_json_shows_rate_noise_and_gravity(module, capsys):
    assert main(["imu", "check", module.path, "--seconds", "0.6", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["samples"] > 0 and out["rate_hz"] > 0 and out["expected_rate_hz"] == 200.0
    assert out["gravity"]["axis"] == "+z" and set(out["noise_g"]) == {"x", "y", "z"}


@pytest.mark.timing
def test_imu_check_reports_the_real_rate(module, capsys):
    assert main(["imu", "check", module.path, "--seconds", "0.6", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["rate_hz"] == pytest.approx(200.0, rel=0.1) and out["rate_ok"]


def test_imu_check_table_for_people(module, capsys):
    assert main(["imu", "check", module.path, "--seconds", "0.5"]) == 0
    assert "gravity along +z" in capsys.readouterr().out


def test_imu_setup_sends_the_vendor_commands(module, capsys):
    assert main(["imu", "setup", module.path, "--json"]) == 0
    os.set_blocking(module.master, False)
    sent = os.read(module.master, 4096)
    assert sent == bytes.fromhex("FFAA6988B5 FFAA030B00 FFAA040600 FFAA6988B5 FFAA000000")
    assert json.loads(capsys.readouterr().out)["verified_rate_hz"] > 0


def test_imu_setup_refuses_9600_baud_for_200_hz(capsys):
    assert main(["imu", "setup", "/dev/ttyUSB0", "--target-baud", "9600", "--dry-run"]) == 2
    assert "9600" in capsys.readouterr().err
