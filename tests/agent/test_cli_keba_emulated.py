"""``quietframe run configs/keba-emulated.toml``: a real campaign through TCP + pty + pyserial."""

import json

import pytest
from cli_process import run_cli
from conftest import ROOT

from agent.state import load_recordings, load_state


@pytest.mark.timeout(600)
def test_campaign_through_the_emulated_rig(tmp_path):
    text = (ROOT / "configs" / "keba-emulated.toml").read_text()
    text = text.replace("budget = 20", "budget = 4").replace("repeats = 4", "repeats = 1")
    text = text.replace("[campaign]\n", "[campaign]\ninitial_trials = 3\nconfirm_repeats = 1\n", 1)
    cfg = tmp_path / "keba.toml"
    cfg.write_text(text)
    state_path = tmp_path / "S.json"
    proc = run_cli(["run", str(cfg), "--state", str(state_path), "--json"], timeout=300)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["trials"] == 4 and out["recommendation"]["measured"]["cycle_time"] > 0
    state = load_state(state_path)
    assert [t.status for t in state.trials] == ["completed"] * 4
    assert state.trials[-1].kind == "confirm"
    meta = load_recordings(state_path, state.trials[0].recordings)[0].meta
    assert meta["imu"]["robot"]["rate_expected_hz"] <= 1000.0  # the emulated IMUs stream at <= 1 kHz
