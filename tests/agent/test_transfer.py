"""``quietframe run --from``: a new campaign starts from an earlier one's model, reproducibly."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import simulated_frame

from agent.cli import main
from agent.model.priors import CycleTimePrior
from agent.state import load_state
from agent.transfer import PriorSurrogate, TransferredPrior

CLI = [sys.executable, "-m", "agent.cli"]
# Ours: the module's two campaigns run long on a busy machine.
pytestmark = pytest.mark.timeout(400)
# The sister cell: main mode +10 %, damping ×0.7, payload +50 % (gains ×1.5).
SISTER = simulated_frame((8.36, 0.014, 0.015), (23.1, 0.021, 0.006))


def test_transferred_prior_broadcasts_and_floors():
    prior = TransferredPrior(lambda X: X[:, 0] - 1500.0, floor_m_s2=0.1, source="old.json")
    X = np.array([[[2000.0, 3e4, 1e6], [1000.0, 3e4, 1e6]]] * 3)  # (3, 2, 3)
    out = prior(X)
    assert out.shape == (3, 2) and out[0, 0] == 500.0 and out[0, 1] == 0.1


def test_prior_surrogate_predicts_time_law_plus_offset_and_scaled_vibration():
    law = CycleTimePrior(stroke_mm=457.08, dwell_s=0.05)
    box = np.array([[1000.0, 2e4, 5e5], [3000.0, 8e4, 2.5e6]])
    model = PriorSurrogate(law, 0.01, lambda X: np.ones(len(X)), 2.0, box, box, np.ones((2, 2)))
    mean, std = model.predict([[2000.0, 50000.0, 2.5e6]])
    assert mean[0, 0] == pytest.approx(0.6771 + 0.01, abs=1e-4) and mean[0, 1] == 2.0
    assert std[0, 0] == 5e-4 and std[0, 1] == 0.0  # the polish keeps κ·σ_T inside Td


@pytest.fixture(scope="module")
def campaigns(tmp_path_factory):
    from conftest import campaign_toml

    folder = tmp_path_factory.mktemp("transfer")
    old_cfg, new_cfg = folder / "old.toml", folder / "new.toml"
    old_cfg.write_text(campaign_toml(budget=6, initial=3, repeats=2))
    new_cfg.write_text(campaign_toml(budget=4, initial=3, repeats=2, adapter=SISTER))
    old, new = folder / "old.json", folder / "new.json"
    assert main(["run", str(old_cfg), "--state", str(old), "--json"]) == 0
    assert main(["run", str(new_cfg), "--state", str(new), "--from", str(old), "--json"]) == 0
    return old_cfg, new_cfg, old, new


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=350)


def test_the_new_campaign_starts_model_based_and_records_its_source(campaigns, capsys):
    _, _, old, new = campaigns
    state = load_state(new)
    kinds = [t.kind for t in state.trials]
    assert kinds[:2] == ["transfer", "transfer"] and "initial" not in kinds  # no Sobol start
    assert len(state.counted()) == 4 and state.recommendation is not None
    (source,) = state.provenance
    assert source["path"] == str(old.resolve()) and source["trials"] == 6
    assert source["sha256"] == hashlib.sha256(old.read_bytes()).hexdigest()
    assert main(["status", str(new), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["provenance"] == state.provenance
    assert main(["status", str(new)]) == 0
    assert f"started from {old.resolve()}" in capsys.readouterr().out
    assert main(["report", str(new), "--out", str(new.parent / "report")]) == 0
    page = (new.parent / "report" / "index.html").read_text(encoding="utf-8")
    assert "Priors from earlier campaigns" in page and source["sha256"] in page


def test_resume_rereads_the_source_and_refuses_another_or_a_changed_one(campaigns, tmp_path):
    old_cfg, new_cfg, old, new = campaigns
    again = _run("run", str(new_cfg), "--state", str(new), "--json")  # nothing left to do
    assert again.returncode == 0, again.stderr
    assert json.loads(again.stdout)["trials"] == 4

    other = _run("run", str(new_cfg), "--state", str(new), "--from", str(new))
    assert other.returncode == 2 and "resume it with the same --from" in other.stderr
    assert other.stderr.count("\n") == 1

    copy = tmp_path / "new.json"
    copy.write_bytes(new.read_bytes())
    (tmp_path / "new.recordings").symlink_to(new.with_name("new.recordings"))
    original = old.read_bytes()
    try:
        edited = json.loads(original)
        edited["events"].append("edited by hand")
        old.write_text(json.dumps(edited))
        changed = _run("run", str(new_cfg), "--state", str(copy), "--budget", "5")
        assert changed.returncode == 2 and "changed since this campaign started from it" in changed.stderr
    finally:
        old.write_bytes(original)

    started = _run("run", str(old_cfg), "--state", str(old), "--from", str(new))
    assert started.returncode == 2 and "a transfer can only start a new one" in started.stderr


def test_from_needs_the_physics_surrogate(campaigns, tmp_path, write_config):
    _, _, old, _ = campaigns
    plain = "initial_trials = 4\nsurrogate = \"plain\""
    cfg = write_config(budget=4).read_text().replace("initial_trials = 4", plain)
    path = tmp_path / "plain.toml"
    path.write_text(cfg)
    refused = _run("run", str(path), "--state", str(tmp_path / "p.json"), "--from", str(old))
    assert refused.returncode == 2 and 'surrogate = "physics"' in refused.stderr


def test_a_new_td_on_the_same_cell_costs_one_trial(campaigns, tmp_path):
    import shutil

    old_cfg, _, old, _ = campaigns
    shutil.copytree(old.parent, tmp_path / "copy", ignore=shutil.ignore_patterns("new*"))
    copy = tmp_path / "copy" / old.name
    before = load_state(copy)
    polished = _run("polish", str(copy), "--target", "0.7", "--confirm", "--points", "2", "--json")
    assert polished.returncode == 0, polished.stderr
    (row,) = json.loads(polished.stdout)["targets"]
    assert row["confirm_trial"]["status"] == "completed" and row["measured"]["cycle_time"] <= 0.7 + 0.01
    after = load_state(copy)
    assert len(after.trials) == len(before.trials) + 1 and after.trials[-1].predicted["td_s"] == 0.7
    # The config's Td was confirmed before: a run to the new total spends nothing more.
    rerun = _run("run", str(old_cfg), "--state", str(copy), "--budget", "7", "--json")
    assert rerun.returncode == 0, rerun.stderr
    assert len(load_state(copy).trials) == len(after.trials)
