"""Resuming rebuilds Ax from the ledger: the same proposals as an uninterrupted campaign, and
state files of schema 1 (with the Ax snapshot they used to carry) still open and resume."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from cli_process import run_cli

from agent import ledger
from agent.campaign import Campaign
from agent.cli import main
from agent.config import Config, load_config
from agent.model import priors
from agent.state import SCHEMA, StateError, load_state

ROOT = Path(__file__).resolve().parents[2]
SCHEMA_1 = Path(__file__).parent / "data" / "schema1"


def _config(write_config, campaign: str, **options) -> Config:
    """A campaign file with extra ``[campaign]`` lines."""
    path = write_config(**options)
    path.write_text(path.read_text().replace("[adapter]", f"{campaign}\n[adapter]"))
    return load_config(path)


def _flaky(log: Path, **options) -> str:
    opts = ", ".join(f"{k} = {json.dumps(v)}" for k, v in {"log": str(log), **options}.items())
    return f'kind = "python"\ntarget = "flaky_cell:FlakyCell"\noptions = {{ {opts} }}'


def _params(trials) -> np.ndarray:
    return np.array([[t.params[k] for k in "vaj"] for t in trials])


def _live_and_resumed(config_of, tmp_path: Path, budgets: tuple[int, int]):
    """The ledger of one process that keeps its Ax experiment between two runs, and of two
    processes, the second rebuilding Ax from the first's ledger (the simulated cell draws the
    same noise for both: every run builds its adapter afresh)."""
    live = Campaign(config_of("live"), tmp_path / "live.json")
    live.run(budget=budgets[0])
    live.run(budget=budgets[1])
    Campaign(config_of("resumed"), tmp_path / "resumed.json").run(budget=budgets[0])
    Campaign(config_of("resumed"), tmp_path / "resumed.json").run(budget=budgets[1])
    return load_state(tmp_path / "live.json").trials, load_state(tmp_path / "resumed.json").trials


@pytest.mark.timeout(600)
def test_a_rebuilt_experiment_proposes_what_the_live_one_would(write_config, tmp_path):
    # Ax's own proposals (Sobol, then BoTorch on the cycle-time prior's residuals), resumed in
    # the middle of the Sobol sequence.
    config = _config(write_config, 'surrogate = "cycle_time"', budget=2, initial=3, repeats=1)
    live, resumed = _live_and_resumed(lambda _: config, tmp_path, (2, 6))
    kinds = ["initial"] * 3 + ["model"] * 2 + ["confirm"]
    assert [t.kind for t in resumed] == [t.kind for t in live] == kinds
    assert np.allclose(_params(resumed), _params(live), rtol=1e-6)


@pytest.mark.timeout(600)
def test_a_resumed_physics_campaign_fits_the_models_the_live_one_did(write_config, tmp_path, monkeypatch):
    # Between two full fits the physics prior reuses the state's records of the last one: its
    # multi-start frame (cell.frame_multistart) and its model choice (model_fit.choice;
    # agent.model.priors.between_full_fits; here from the first fit on, not from trial 8).
    # Resumed at trial 5, two trials after the full fit, the fit must reuse those records as the
    # live one's did: multi-started there instead, its frame (and the next trial, by 45 % in a)
    # is another; compared afresh, the ledger's choice record says so. The records are renewed by
    # the next full fit only (trial 7's). Each fit starts its GPs from the last fit's
    # hyperparameters (model_fit.hyperparameters; agent.ledger.warm_start, here from the first
    # fit on): a fit the resumed process repeats (the recommendation's fit to 5 trials) starts
    # from where the live one's did, not from where it ended.
    monkeypatch.setattr(priors, "FULL_FIT_UNTIL", 3)
    monkeypatch.setattr(ledger, "WARM_START_FROM", 3)
    config = _config(write_config, "explore_every = 0", budget=3, initial=3, repeats=2)
    live, resumed = _live_and_resumed(lambda _: config, tmp_path, (5, 7))
    kinds = ["initial"] * 3 + ["model", "confirm"] * 2
    assert [t.kind for t in resumed] == [t.kind for t in live] == kinds
    assert np.array_equal(_params(resumed), _params(live))
    assert [t.surrogate for t in resumed] == [t.surrogate for t in live]
    # trial 3 chosen by the full fit to 3 trials, trial 5 by the fit to 5, between full fits
    assert [bool(t.surrogate["vibration"].get("reused")) for t in live if t.kind == "model"] == [False, True]
    states = [load_state(tmp_path / f"{name}.json") for name in ("live", "resumed")]
    assert states[0].cell["frame_multistart"] == states[1].cell["frame_multistart"]
    assert states[0].cell["frame_multistart"]["trials"] == 7
    assert states[0].model_fit["choice"] == states[1].model_fit["choice"]
    assert states[0].model_fit["choice"]["trials"] == 7
    assert states[0].model_fit["hyperparameters"] == states[1].model_fit["hyperparameters"]
    warm = states[0].model_fit["hyperparameters"]
    assert warm["trials"] == 7 and set(warm["start"]) == set(warm["fitted"]) == {
        "cycle_time/prior", "cycle_time/plain", "vibration/prior", "vibration/plain"}


def test_the_sobol_sequence_goes_on_after_a_failed_initial_trial(write_config, tmp_path):
    # Ax drops a FAILED trial's point from its Sobol de-duplication: only the position the
    # ledger's Sobol trials reached keeps the rebuilt sequence from drawing that point again.
    def config_of(name: str) -> Config:
        adapter = _flaky(tmp_path / f"{name}.jsonl", fail_calls=[1])
        return _config(write_config, "max_retries = 0", budget=1, initial=3, repeats=1, adapter=adapter)

    live, resumed = _live_and_resumed(config_of, tmp_path, (1, 2))
    assert [t.status for t in resumed] == [t.status for t in live] == ["failed", "completed", "completed"]
    assert np.array_equal(_params(resumed), _params(live))
    assert len({tuple(p) for p in _params(resumed)}) == 3


# ---------------------------------------------------------------- schema 1 files
# tests/agent/data/schema1: `quietframe run campaign.toml --state schema1.json --budget 2` by
# quietframe at commit a569c3f (schema 1, with its Ax snapshot under "ax"), and the third Sobol
# point that version proposed on resuming it to budget 5.
SCHEMA_1_NEXT_SOBOL = {"v": 2739.5448964089155, "a": 48121.05229124427, "j": 2367638.8636231422}


@pytest.fixture
def schema_1(tmp_path: Path) -> Path:
    """A copy of the schema 1 campaign (its state, recordings and config) in ``tmp_path``."""
    shutil.copytree(SCHEMA_1, tmp_path / "old")
    return tmp_path / "old"


def _cli(*args: str) -> subprocess.CompletedProcess:
    return run_cli(args, timeout=300, cwd=ROOT)


def test_a_schema_1_file_opens_and_shows_its_status(schema_1):
    assert "ax" in json.loads((schema_1 / "schema1.json").read_text())
    state = load_state(schema_1 / "schema1.json")
    assert state.schema_ == SCHEMA and [t.status for t in state.trials] == ["completed"] * 2
    shown = _cli("status", str(schema_1 / "schema1.json"), "--json")
    assert shown.returncode == 0, shown.stderr
    assert json.loads(shown.stdout)["counts"]["completed"] == 2


@pytest.mark.timeout(600)
def test_a_schema_1_file_resumes_where_it_stopped_and_is_written_back_as_the_current_schema(schema_1):
    state_path = schema_1 / "schema1.json"
    done = _cli("run", str(schema_1 / "campaign.toml"), "--state", str(state_path), "--budget", "5", "--json")
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["trials"] == 5
    state = load_state(state_path)
    assert [t.kind for t in state.trials] == ["initial"] * 3 + ["model", "confirm"]
    assert [t.status for t in state.trials] == ["completed"] * 5
    assert state.trials[2].params == SCHEMA_1_NEXT_SOBOL  # the Sobol sequence went on, as before
    written = json.loads(state_path.read_text())
    assert written["schema"] == SCHEMA and "ax" not in written  # the snapshot is gone, not carried


def test_a_file_of_a_newer_schema_is_refused_in_one_line_and_left_untouched(schema_1, capsys):
    state_path = schema_1 / "schema1.json"
    data = json.loads(state_path.read_text())
    state_path.write_text(json.dumps({**data, "schema": SCHEMA + 1}))
    before = state_path.read_bytes()
    with pytest.raises(StateError, match=rf"newer quietframe \(schema {SCHEMA + 1}"):
        load_state(state_path)
    capsys.readouterr()
    assert main(["run", str(schema_1 / "campaign.toml"), "--state", str(state_path)]) == 2  # in this process
    refused = capsys.readouterr().err
    assert refused.strip().count("\n") == 0 and f"schema {SCHEMA + 1}, this version reads {SCHEMA}" in refused
    assert state_path.read_bytes() == before


# ---------------------------------------------------------------- files of main before one proposal path
# tests/agent/data/main_3249cb0: a finished 5-trial default campaign written by quietframe at
# 3249cb0 (schema 2, the physics proposals then made outside the acquisition of today).
MAIN_3249CB0 = Path(__file__).parent / "data" / "main_3249cb0"


@pytest.mark.timeout(600)
def test_a_campaign_written_before_the_one_proposal_path_opens_and_goes_on(tmp_path):
    folder = shutil.copytree(MAIN_3249CB0, tmp_path / "old")
    state_path = folder / "main.json"
    before = load_state(state_path)
    assert [t.kind for t in before.trials] == ["initial"] * 3 + ["model", "confirm"]
    shown = _cli("status", str(state_path), "--json")
    assert shown.returncode == 0, shown.stderr
    assert json.loads(shown.stdout)["counts"]["completed"] == 5
    done = _cli("run", str(folder / "campaign.toml"), "--state", str(state_path), "--budget", "7", "--json")
    assert done.returncode == 0, done.stderr
    after = load_state(state_path)
    assert [t.kind for t in after.trials] == [t.kind for t in before.trials] + ["model", "confirm"]
    assert [t.status for t in after.trials] == ["completed"] * 7
    for old, new in zip(before.trials, after.trials, strict=False):  # the old rows as they were
        assert new.model_dump() == old.model_dump()
    assert after.trials[5].expected_improvement > 0
