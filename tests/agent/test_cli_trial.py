"""``quietframe trial``: one trial on the config's adapter, features per repeat and mean ± sem."""

import json
import subprocess
import sys

import numpy as np
from conftest import ROOT

from agent.cli import main
from agent.state import read_recordings

SIM = str(ROOT / "configs" / "sim.toml")
CASE_B = ["--v", "2000", "--a", "50000", "--j", "2500000"]


def test_trial_json_on_the_simulated_cell(capsys, tmp_path):
    npz = tmp_path / "case_b.npz"
    assert main(["trial", SIM, *CASE_B, "--repeats", "3", "--save", str(npz), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert {"cycle_time_s", "vibration", "per_repeat", "sem", "flags"} <= out.keys()
    assert 0.60 <= out["cycle_time_s"] <= 0.70 and out["vibration"] > 0
    assert len(out["per_repeat"]["vibration"]) == 3
    assert out["sem"]["vibration"] > 0
    recordings = read_recordings(npz)
    assert len(recordings) == 3 and recordings[0].fs == 200.0
    assert np.isfinite(recordings[0].frame_acc).all()


def test_trial_table_and_saturation_flag(capsys):
    assert main(["trial", SIM, "--v", "3000", "--a", "80000", "--j", "2500000", "--repeats", "1"]) == 0
    out = capsys.readouterr().out
    assert "vibration" in out and "saturated:robot" in out


def test_trial_outside_the_envelope_is_refused_before_the_adapter(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "agent.cli", "trial", SIM, "--v", "9000", "--a", "5e4",
                           "--j", "2.5e6"], capture_output=True, text=True)
    assert proc.returncode == 2 and "safety.v_max" in proc.stderr
    assert proc.stderr.count("\n") == 1
