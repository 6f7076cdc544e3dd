"""``quietframe profile``: the physics of one (v, a, j), as a table and as JSON."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from agent.cli import main

ROOT = Path(__file__).resolve().parents[2]
CASE_B = ["--v", "2000", "--a", "50000", "--j", "2500000"]


def test_profile_json_has_the_documented_keys(capsys):
    assert main(["profile", *CASE_B, "--config", str(ROOT / "configs" / "sim.toml"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert {"cycle_time_s", "harmonics", "peak_velocity", "peak_acceleration"} <= out.keys()
    assert 0.60 <= out["cycle_time_s"] <= 0.70
    assert [h["order"] for h in out["harmonics"]][:4] == [1, 3, 5, 7]
    assert all({"order", "freq_hz", "amplitude", "proximity"} <= h.keys() for h in out["harmonics"])
    assert any(lo <= 0.745 and hi >= 0.755 for lo, hi in out["safe_cycle_time_windows_s"])


def test_profile_table_for_people(capsys):
    assert main(["profile", *CASE_B]) == 0
    out = capsys.readouterr().out
    assert "cycle time" in out and "odd harmonics" in out


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["profile", "--v", "-1", "--a", "5e4", "--j", "2.5e6"], "v must be positive"),
        (["profile", "--v", "2000"], "required"),
        (["profile", *CASE_B, "--config", "/nonexistent.toml"], "cannot read config"),
    ],
)
def test_profile_errors_are_one_line_with_status_2(argv, needle):
    proc = subprocess.run([sys.executable, "-m", "agent.cli", *argv], capture_output=True, text=True)
    assert proc.returncode == 2
    assert needle in proc.stderr and proc.stderr.count("\n") == 1
