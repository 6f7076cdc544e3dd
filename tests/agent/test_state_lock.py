"""One writer per state file: an OS lock that dies with its process; readers go on meanwhile."""

from __future__ import annotations

import json
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from cli_process import CliProcess, run_cli

from agent.cli import main
from agent.state import StateLock, StateLocked, load_state

# One line naming the holder: pid, host and since when (UTC, ISO 8601).
REFUSAL = re.compile(r"^quietframe: error: \S+: in use by another quietframe \(pid (\d+) on (\S+) "
                     r"since (\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\+00:00): quietframe (run|grid|polish) .*\); "
                     r"wait for it")


def _wait_for(predicate, what: str, timeout_s: float = 300.0) -> None:
    deadline = time.monotonic() + timeout_s  # a hang guard only; nothing is asserted on time
    while not predicate():
        assert time.monotonic() < deadline, f"gave up waiting for {what}"
        time.sleep(0.05)


def _holds_lock_forever(state: Path) -> subprocess.Popen:
    code = ("import sys, time; from agent.state import StateLock; lock = StateLock(sys.argv[1]).acquire(); "
            "print('locked', flush=True); time.sleep(600)")
    proc = subprocess.Popen([sys.executable, "-c", code, str(state)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None and proc.stdout.readline().strip() == "locked"
    return proc


def test_a_second_lock_is_refused_naming_the_holder(tmp_path):
    state = tmp_path / "S.json"
    with StateLock(state):
        info = json.loads((tmp_path / "S.json.lock.info").read_text())
        assert info["host"] == socket.gethostname() and isinstance(info["pid"], int)
        with pytest.raises(StateLocked, match=rf"in use by another quietframe \(pid {info['pid']} on "):
            StateLock(state).acquire()
    assert not (tmp_path / "S.json.lock.info").exists()  # released: no holder recorded
    with StateLock(state):  # and free again
        pass


def test_kill_minus_9_leaves_no_stale_lock(tmp_path):
    state = tmp_path / "S.json"
    holder = _holds_lock_forever(state)
    with pytest.raises(StateLocked, match=rf"pid {holder.pid} on "):
        StateLock(state).acquire()
    holder.send_signal(signal.SIGKILL)
    holder.wait()
    assert (tmp_path / "S.json.lock.info").exists()  # the dead holder's note is left ...
    with StateLock(state):  # ... but the kernel dropped its lock
        assert json.loads((tmp_path / "S.json.lock.info").read_text())["pid"] != holder.pid


@pytest.mark.timeout(600)
def test_two_runs_on_one_state_file_the_second_is_refused_readers_go_on(write_config, tmp_path, capsys):
    log = tmp_path / "calls.jsonl"
    # The third adapter call stalls, so the first run is mid-trial with two trials completed.
    options = f'{{ log = "{log}", sleep_s = 600.0, slow_calls = [3] }}'
    cfg = write_config(budget=4, initial=4, repeats=1,
                       adapter=f'kind = "python"\ntarget = "flaky_cell:FlakyCell"\noptions = {options}')
    state = tmp_path / "S.json"
    run = ["run", str(cfg), "--state", str(state), "--json"]
    first = CliProcess(run)

    def stalled() -> bool:
        if first.poll() is not None:
            return True
        calls = log.read_text().splitlines() if log.exists() else []
        return len(calls) == 3 and state.exists() and load_state(state).trials[-1].status == "running"

    _wait_for(stalled, "the first run to be mid-trial")
    assert first.poll() is None, first.communicate()[1]

    # The refused writers run in this process: a process of its own each would only add imports.
    capsys.readouterr()
    assert main(run) == 2
    second = capsys.readouterr()
    assert second.out == "" and second.err.count("\n") == 1, second.err
    pid, host, _since, verb = REFUSAL.match(second.err).groups()
    assert (int(pid), host, verb) == (first.pid, socket.gethostname(), "run")
    assert main(["polish", str(state), "--confirm"]) == 2
    confirm = capsys.readouterr().err
    assert REFUSAL.match(confirm), confirm
    assert len(log.read_text().splitlines()) == 3  # neither refused writer reached the adapter

    # Readers need no lock: they read the last complete snapshot (in this process too: the lock
    # is the first run's, and a reader never asks for it).
    assert main(["status", str(state), "--json"]) == 0
    status = capsys.readouterr()
    assert json.loads(status.out)["counts"] == {"completed": 2, "failed": 0, "abandoned": 0,
                                                "running": 1, "rerun": 0, "check": 0}, status.err
    assert main(["polish", str(state), "--points", "2", "--json"]) == 0, capsys.readouterr().err

    first.send_signal(signal.SIGKILL)
    first.communicate()
    resumed = run_cli(run)
    assert resumed.returncode == 0, resumed.stderr  # no stale lock after kill -9
    assert json.loads(resumed.stdout)["trials"] == 4
