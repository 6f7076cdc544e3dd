"""``quietframe run --from``: a new campaign starts from an earlier one's model, reproducibly."""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
from dataclasses import replace

import numpy as np
import pytest
from cli_process import run_cli
from conftest import simulated_frame

from agent.cli import main
from agent.model.priors import CycleTimePrior
from agent.state import load_state
from agent.transfer import PriorSurrogate, TransferredPrior

# Ours: the module's two campaigns run long on a busy machine.
pytestmark = pytest.mark.timeout(400)
# The sister cell: main mode +10 %, damping ×0.7, payload +50 % (gains ×1.5).
SISTER = simulated_frame((8.36, 0.014, 0.015), (23.1, 0.021, 0.006))


def test_transferred_prior_broadcasts_and_floors():
    prior = TransferredPrior(lambda X: X[:, 0] - 1500.0, floor_m_s2=0.1, source="old.json")
    X = np.array([[[2000.0, 3e4, 1e6], [1000.0, 3e4, 1e6]]] * 3)  # (3, 2, 3)
    out = prior(X)
    assert out.shape == (3, 2) and out[0, 0] == 500.0 and out[0, 1] == 0.1


def test_a_vibration_prior_survives_the_state_file_and_older_records_keep_their_low_pass():
    """The identified profile filter goes through JSON as its fields, a per-mode drive as its
    gains; a record of before the filter's shape was fitted (``profile_bandwidth_hz``) gives the
    critically damped low-pass."""
    from agent.config import Cell
    from agent.model.priors import CellEstimate, VibrationPrior
    from agent.transfer import _vibration_from_record, _vibration_record
    from objectives.cell_fit import ProfileFilter
    from objectives.frame import FrameMode, ModalFrame

    cell = CellEstimate.from_config(Cell())
    frame = ModalFrame((FrameMode(7.6, 0.02, 0.012), FrameMode(21.0, 0.03, 0.003)))
    prior = VibrationPrior(cell.path, cell.dwell_s, frame, 0.05, cell.n_cycles, cell.lowpass_hz,
                           ProfileFilter(0.03, 15.0, 0.7), 0.1)
    X = np.array([[2000.0, 4e4, 1.5e6], [2800.0, 7e4, 2.4e6]])
    back = _vibration_from_record(json.loads(json.dumps(_vibration_record(prior))))
    assert back.profile == prior.profile and np.array_equal(back(X), prior(X))
    rocking = replace(prior, mode_drive=((0.012, 0.0012, 0.0), (0.004, 0.0004, -0.002)))
    back = _vibration_from_record(json.loads(json.dumps(_vibration_record(rocking))))
    assert back.mode_drive == rocking.mode_drive and np.array_equal(back(X), rocking(X))
    assert not np.allclose(back(X), prior(X))
    old = {**_vibration_record(prior), "profile_bandwidth_hz": 12.0}
    del old["profile"]
    assert _vibration_from_record(old).profile == ProfileFilter(0.0, 12.0, 1.0)
    del old["profile_bandwidth_hz"]
    assert _vibration_from_record(old).profile is None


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
    return run_cli(args, timeout=350)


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
    summary = {k: v for k, v in source.items() if k != "data"}  # without the copy of its data
    assert json.loads(capsys.readouterr().out)["provenance"] == [summary]
    assert main(["status", str(new)]) == 0
    assert f"started from {old.resolve()}" in capsys.readouterr().out
    assert main(["report", str(new), "--out", str(new.parent / "report")]) == 0
    assert "drawing failed" not in capsys.readouterr().out  # every figure knows the kind "transfer"
    page = (new.parent / "report" / "index.html").read_text(encoding="utf-8")
    assert "Priors from earlier campaigns" in page and source["sha256"] in page


def _refused(capsys, *args: str) -> str:
    """stderr of ``quietframe ARGS`` run in this process (a refusal needs no process of its own),
    which must exit with status 2."""
    capsys.readouterr()
    assert main(list(args)) == 2
    return capsys.readouterr().err


def test_resume_keeps_its_sources_and_refuses_another(campaigns, capsys):
    old_cfg, new_cfg, old, new = campaigns
    again = _run("run", str(new_cfg), "--state", str(new), "--json")  # nothing left to do
    assert again.returncode == 0, again.stderr
    assert json.loads(again.stdout)["trials"] == 4

    other = _refused(capsys, "run", str(new_cfg), "--state", str(new), "--from", str(new))
    assert "resume it with the same --from" in other and other.count("\n") == 1

    started = _refused(capsys, "run", str(old_cfg), "--state", str(old), "--from", str(new))
    assert "a transfer can only start a new one" in started


def test_the_state_keeps_what_the_transfer_needs_of_its_source(campaigns):
    from agent.transfer import Source

    _, _, old, new = campaigns
    (entry,) = load_state(new).provenance
    read = Source.load(old)
    kept = Source.from_record(json.loads(json.dumps(entry)), new)  # as the state file holds it
    assert kept.trials == read.trials == tuple(t.index for t in load_state(old).counted())
    assert kept.record() == read.record() and kept.vibration is not None  # the identified frame
    X = read.X + np.array([50.0, 1e3, 2e4])
    assert np.array_equal(kept.fit().predict(X)[0], read.fit().predict(X)[0])


def test_a_transferred_campaign_works_without_its_source_file(campaigns, tmp_path, capsys):
    """Resume, status, report, polish and check of a copy of the new campaign, the earlier
    state file moved away: what they need of it is in the new state."""
    _, new_cfg, old, new = campaigns
    copy = tmp_path / "new.json"
    copy.write_bytes(new.read_bytes())
    shutil.copytree(new.with_name("new.recordings"), tmp_path / "new.recordings")
    stored = load_state(copy)
    moved = old.with_name("old.moved.json")
    old.rename(moved)
    try:
        assert main(["status", str(copy), "--json"]) == 0
        shown = json.loads(capsys.readouterr().out)
        assert shown["provenance"][0]["sha256"] == stored.provenance[0]["sha256"]
        assert "data" not in shown["provenance"][0]  # the copy of the source is not news
        assert main(["report", str(copy), "--out", str(tmp_path / "report")]) == 0
        polished = _run("polish", str(copy), "--target", "0.7", "--json")
        assert polished.returncode == 0, polished.stderr
        checked = _run("check", str(copy), "--points", "0", "--json")
        assert checked.returncode == 0, checked.stderr
        assert json.loads(checked.stdout)["passed"] is not None
        resumed = _run("run", str(new_cfg), "--state", str(copy), "--json")  # nothing left to do
        assert resumed.returncode == 0, resumed.stderr
        assert json.loads(resumed.stdout)["trials"] == 4
    finally:
        moved.rename(old)


def test_status_refits_the_model_the_campaign_used(campaigns, tmp_path, capsys):
    """A stale stored fit: ``status`` refits with the transferred prior, as the campaign does.
    The copy's source is its own ledger (so that the transferred prior is the better one: its
    posterior mean has seen every trial), and it has no stored fit."""
    from agent.campaign import Campaign
    from agent.ledger import load_campaign_config
    from agent.state import save_state
    from agent.transfer import Source

    _, _, _, new = campaigns
    state = load_state(new)
    state.provenance, state.model_fit = [Source.load(new).record()], None
    copy = tmp_path / "new.json"
    save_state(copy, state)
    (tmp_path / "new.recordings").symlink_to(new.with_name("new.recordings"))
    campaign_fit = Campaign(load_campaign_config(state, str(copy)), copy).surrogate()
    assert isinstance(campaign_fit.vibration_prior_, TransferredPrior)
    assert main(["status", str(copy), "--json"]) == 0
    loo = json.loads(capsys.readouterr().out)["model"]["loo"]
    expected = campaign_fit.loo_summary()
    assert [loo[k]["rmse"] for k in expected] == pytest.approx([expected[k]["rmse"] for k in expected])


def test_from_needs_the_physics_surrogate(campaigns, tmp_path, write_config, capsys):
    _, _, old, _ = campaigns
    plain = "initial_trials = 4\nsurrogate = \"plain\""
    cfg = write_config(budget=4).read_text().replace("initial_trials = 4", plain)
    path = tmp_path / "plain.toml"
    path.write_text(cfg)
    refused = _refused(capsys, "run", str(path), "--state", str(tmp_path / "p.json"), "--from", str(old))
    assert 'surrogate = "physics"' in refused


def test_a_new_td_on_the_same_cell_costs_one_trial(campaigns, tmp_path):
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


def test_the_second_proposal_drives_the_new_frame_with_the_earlier_vertical_drive(campaigns):
    """At the second trial the frame identified from the first takes the earlier campaign's
    vertical drive κ (fitted from all its trials), and keeps everything else the new cell's
    recordings say."""
    from dataclasses import replace

    from agent.config import parse_config
    from agent.ledger import training_data, trial_recordings
    from agent.model.priors import CellEstimate, VibrationPrior
    from agent.transfer import Source, Transfer

    _, _, old, new = campaigns
    read = Source.load(old)
    source = replace(read, vibration=replace(read.vibration, z_gain=0.1))
    state = load_state(new)
    config = parse_config(state.config, str(new))
    X, Y, _ = training_data(state)
    phi = VibrationPrior.identify(CellEstimate.from_config(config.cell), trial_recordings(state, new)[:1],
                                  X[:1], Y[:1, 1])
    assert abs(phi.z_gain - 0.1) > 0.05  # its own, from one trial's repeats
    driven = Transfer([source], config)._with_earlier_drive(phi)
    assert driven.z_gain == 0.1 and driven == replace(phi, z_gain=0.1)
    assert not np.allclose(driven(X), phi(X))  # the lift and the lower push the frame too
    without = replace(read, vibration=None)  # an earlier campaign without a frame of its own
    assert Transfer([without], config)._with_earlier_drive(phi) is phi
