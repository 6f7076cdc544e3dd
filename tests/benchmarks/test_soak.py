"""The soak benchmark: its faulty adapter, its checks (they must catch a lost or doubled trial),
and a small soak (8 trials, 2 kills; 12 and 3 with -m slow) of real processes killed with SIGKILL."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from adapters import AdapterError, MotionParams
from agent.campaign import Campaign
from agent.config import load_config
from agent.measure import BadSignal, trial_features
from agent.state import load_state, save_state
from benchmarks import soak

CASE_B = MotionParams(2000.0, 50000.0, 2.5e6)


def test_the_faulty_cell_spoils_calls_in_every_way(tmp_path: Path) -> None:
    cell = soak.FaultyCell(str(tmp_path / "calls.jsonl"), fault_rate=1.0, call_s=0.0)
    seen = set()
    for _ in range(30):
        try:
            trial_features(cell.run_trial(CASE_B, repeats=2))
        except (RuntimeError, AdapterError, TimeoutError) as exc:
            assert "injected fault" in str(exc)
            seen.add("exception")
        except BadSignal as exc:
            seen.add("nan" if "non-finite" in str(exc) else "short")
    logged = [json.loads(line)["fault"] for line in (tmp_path / "calls.jsonl").read_text().splitlines()]
    assert len(logged) == 30 and set(logged) == set(soak.FAULTS) == seen
    assert soak.FaultyCell(str(tmp_path / "quiet.jsonl"), fault_rate=0.0, call_s=0.0).run_trial(
        CASE_B, repeats=1)[0].robot_acc.size > 0


@pytest.fixture
def small_campaign(tmp_path: Path) -> dict:
    log = tmp_path / "calls.jsonl"
    config = tmp_path / "soak.toml"
    config.write_text(soak.soak_config(log, trials=3, fault_rate=0.0, seed=0).replace(
        "initial_trials = 5", "initial_trials = 3"))
    state = Campaign(load_config(config), tmp_path / "S.json").run()
    calls = [json.loads(line) for line in log.read_text().splitlines()]
    return {"returncode": 0, "stdout": json.dumps({"recommendation": state.recommendation}),
            "stderr": "", "kills": [], "calls": calls, "state_path": tmp_path / "S.json", "wall_s": 1.0}


def test_the_checks_pass_a_sound_campaign_and_catch_a_lost_or_doubled_trial(small_campaign: dict) -> None:
    assert soak.check(small_campaign, trials=3)["problems"] == []
    path = small_campaign["state_path"]
    state = load_state(path)
    state.trials[1].status = "running"  # a completed trial lost
    save_state(path, state)
    assert any("running" in p for p in soak.check(small_campaign, trials=3)["problems"])
    state.trials[1].status = "completed"
    state.trials[2].ax_index = state.trials[1].ax_index  # one Ax trial counted twice
    save_state(path, state)
    assert any("different trials" in p for p in soak.check(small_campaign, trials=3)["problems"])
    small_campaign["calls"] = small_campaign["calls"] * 2  # calls the ledger never saw
    assert any("adapter calls" in p for p in soak.check(small_campaign, trials=3)["problems"])


@pytest.mark.timeout(900)  # ~25 s alone on 2 cores (the slow one ~40 s); minutes on a loaded machine
@pytest.mark.parametrize(("trials", "kills"), [(8, 2), pytest.param(12, 3, marks=pytest.mark.slow)])
def test_a_small_soak_of_killed_and_resumed_processes(tmp_path: Path, trials: int, kills: int) -> None:
    out = tmp_path / "soak.md"
    assert soak.main(["--trials", str(trials), "--kills", str(kills), "--out", str(out), "--workdir",
                      str(tmp_path / "run")]) == 0
    page = out.read_text()
    assert "**all checks passed**" in page and f"| kill -9 (mid-trial) | {kills} (" in page
    state = load_state(tmp_path / "run" / "S.json")
    assert len(state.counted()) == trials and state.recommendation is not None
    assert np.all([t.status == "completed" or t.error for t in state.trials])
