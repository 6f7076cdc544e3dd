"""Resuming rebuilds Ax from the ledger: the same proposals as an uninterrupted campaign."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from agent.campaign import Campaign
from agent.config import Config, load_config
from agent.state import load_state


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

