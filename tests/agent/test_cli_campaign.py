"""``quietframe run`` / ``status`` / ``polish`` on a short simulated campaign: JSON shapes."""

import json

import pytest

from agent.cli import main

# Ours: the module's campaign (its first test's set-up) and the polishes run long on a busy machine.
pytestmark = pytest.mark.timeout(300)


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    from conftest import campaign_toml

    folder = tmp_path_factory.mktemp("cli")
    cfg = folder / "c.toml"
    cfg.write_text(campaign_toml(budget=6, initial=4, repeats=2))
    state = folder / "S.json"
    assert main(["run", str(cfg), "--state", str(state), "--json"]) == 0
    return cfg, state


def test_run_json_is_the_documented_object(finished, capsys):
    cfg, state = finished
    assert main(["run", str(cfg), "--state", str(state), "--json"]) == 0  # resume: nothing to do
    out = json.loads(capsys.readouterr().out)
    assert out["trials"] == 6 and out["state"] == str(state)
    rec = out["recommendation"]
    assert {"v", "a", "j", "predicted", "measured"} <= rec.keys()
    assert set(rec["predicted"]) >= {"cycle_time", "vibration"}
    assert set(rec["measured"]) >= {"cycle_time", "vibration"}


def test_status_json_and_table(finished, capsys):
    _, state = finished
    assert main(["status", str(state), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["counts"]["completed"] == 6 and len(out["trials"]) == 6
    assert set(out["model"]["loo"]) == {"cycle_time", "vibration"}
    assert out["incumbent"]["feasible"]
    assert main(["status", str(state)]) == 0
    text = capsys.readouterr().out
    assert "incumbent: trial" in text and "leave-one-out" in text


def test_polish_json_per_target_with_cross_check_and_tradeoff(finished, capsys):
    _, state = finished
    assert main(["polish", str(state), "--target", "0.3", "0.8", "--points", "3", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    infeasible, feasible = out["targets"]
    assert not infeasible["feasible"] and "no parameters" in infeasible["message"]
    assert feasible["feasible"] and feasible["predicted"]["cycle_time"] <= 0.8
    check = feasible["cross_check"]
    assert check["chosen"] == ("ga" if check["ga_not_beaten"] else "lbfgsb")
    assert feasible["fitness"] == min(check["ga_fitness"], check["lbfgsb_fitness"]) or check["ga_not_beaten"]
    assert len(out["tradeoff"]) == 3


def test_status_of_a_missing_state_is_one_line(tmp_path, capsys):
    assert main(["status", str(tmp_path / "none.json")]) == 2
    assert "cannot read state file" in capsys.readouterr().err


def test_report_verb_writes_the_page(finished, tmp_path, capsys):
    _, state = finished
    assert main(["report", str(state), "--out", str(tmp_path / "rep"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert (tmp_path / "rep" / "index.html").is_file() and out["index"].endswith("index.html")
    assert {f["name"] for f in out["figures"] if f["status"] == "ok"} >= {"cycle_vibration", "convergence"}


def test_polish_confirm_runs_the_optimum_on_the_adapter(finished, tmp_path, capsys):
    import shutil

    _, state = finished
    shutil.copytree(state.parent, tmp_path / "copy")
    copy = tmp_path / "copy" / state.name
    assert main(["polish", str(copy), "--target", "0.8", "--points", "2", "--confirm", "--json"]) == 0
    row = json.loads(capsys.readouterr().out)["targets"][0]
    assert row["confirm_trial"]["status"] == "completed"
    assert row["measured"]["cycle_time"] <= 0.8 + 0.01 and row["measured"]["vibration"] > 0
    assert main(["status", str(copy), "--json"]) == 0
    ledger = json.loads(capsys.readouterr().out)["trials"]
    assert len(ledger) == 7 and ledger[-1]["kind"] == "confirm" and ledger[-1]["predicted"]["td_s"] == 0.8


def _group_size(pgid: int) -> int:
    """Processes in process group ``pgid`` (from /proc)."""
    from pathlib import Path

    count = 0
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:  # ended meanwhile
            continue
        count += int(fields[2]) == pgid  # the fields after the command: state, ppid, pgrp
    return count


def test_ctrl_c_during_a_polish_ends_it_and_its_forked_half_in_one_line(finished):
    import os
    import signal
    import subprocess
    import sys
    import time

    _cfg, state = finished
    command = [sys.executable, "-c", "import sys; from agent.cli import main; sys.exit(main())",
               "polish", str(state), "--target", "0.7", "0.75", "0.8", "0.9"]
    proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True,  # its own group, which the Ctrl-C below goes to
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 240  # start-up and the fit, on a busy machine
        while _group_size(proc.pid) < 2 and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)  # until the polish has forked its second process
        assert proc.poll() is None and _group_size(proc.pid) >= 2, "the polish never forked"
        os.killpg(proc.pid, signal.SIGINT)  # as Ctrl-C in a terminal: the whole group
        _out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130
    assert err.decode().strip() == "quietframe: interrupted"  # no traceback, no abort
    assert _group_size(proc.pid) == 0

