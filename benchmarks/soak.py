"""Soak: a long simulated campaign through adapter faults and ``kill -9`` + resumes (issue 14).

Run from the repository root::

    nice .venv/bin/python -m benchmarks.soak                  # 200 trials, 20 kills -> results/soak.md
    .venv/bin/python -m benchmarks.soak --trials 12 --kills 3 --out /tmp/soak.md   # a small one

The campaign is ``quietframe run`` (real processes) on :class:`FaultyCell`, a plug-in adapter
(``kind = "python"``) that wraps the simulated cell and spoils a share of its calls at random:
an exception (RuntimeError, AdapterError or TimeoutError, as vendor drivers raise), NaN samples
in a repeat, or a repeat cut short. The driver kills the run with SIGKILL at random moments —
half of them while the ledger shows a trial's attempt under way, half wherever the run happens
to be — and
resumes it with the same command, until the campaign finishes. It then checks:

* the run ends with exit 0 and a recommendation; no trial is left "running";
* the ledger rebuilds into the Ax experiment a resume would propose from (its Ax indices
  0, 1, 2, ... in ledger order, so no Ax trial is lost or counted twice); Ax keeps nothing
  else, so there is no second record to compare with;
* nothing is lost: every call that reached the adapter is an attempt in the ledger (a kill
  between saving an attempt and the adapter logging the call may leave an attempt without a
  call, never the reverse), and every trial killed mid-run was re-run on resume;
* every injected exception and NaN is a failed attempt in the ledger.

The campaign uses ``[campaign] surrogate = "plain"`` and one repeat per trial, so 200 trials
take minutes rather than hours; the checks concern the loop, not the model.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import platform
import random
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from adapters import AdapterError, MotionParams, Recording
from adapters.simulated import SimulatedCell

ROOT = Path(__file__).resolve().parents[1]
RESULTS = Path(__file__).resolve().parent / "results" / "soak.md"
FAULTS = ("exception", "nan", "short")
EXCEPTIONS: tuple[type[Exception], ...] = (RuntimeError, AdapterError, TimeoutError)
# Ours: robot time per call, s; long enough that a kill can land mid-trial, short for a soak.
CALL_S = 0.2
# Adapters built in this process: the campaign builds a new one after an exception, which must
# not replay the faults of the one before.
_INSTANCES = itertools.count()
# Ours: how long the driver waits for a run to show progress before calling it hung, s.
HANG_S = 900.0
# Ours: how often the driver looks at the ledger, s (a call lasts CALL_S: several looks per call).
POLL_S = 0.05


class FaultyCell:
    """The simulated cell with random faults: ``FaultyCell(log, fault_rate=0.05, seed=0)``.

    Parameters
    ----------
    log : str
        JSON-lines file; one line per ``run_trial`` call (pid, params, the fault injected),
        written before the call returns or raises, so a kill cannot hide a call.
    fault_rate : float
        Share of calls spoiled, each by one of :data:`FAULTS` (equally likely).
    seed : int
        Seed of the cell's noise; the faults are drawn per adapter (``seed``, pid, instance).
    call_s : float
        Robot time each call takes, s.
    """

    def __init__(self, log: str, fault_rate: float = 0.05, seed: int = 0, call_s: float = CALL_S) -> None:
        self.log = Path(log)
        self.fault_rate = fault_rate
        self.call_s = call_s
        self.cell = SimulatedCell(seed=seed)
        self.rng = np.random.default_rng([seed, os.getpid(), next(_INSTANCES)])

    def run_trial(self, params: MotionParams, *, repeats: int) -> list[Recording]:
        fault = str(self.rng.choice(FAULTS)) if self.rng.random() < self.fault_rate else None
        with self.log.open("a") as handle:
            handle.write(json.dumps({"pid": os.getpid(), **params.as_dict(), "fault": fault}) + "\n")
        time.sleep(self.call_s)
        if fault == "exception":
            error = EXCEPTIONS[int(self.rng.integers(len(EXCEPTIONS)))]
            raise error("injected fault: the vendor driver lost the servo link")
        recordings = self.cell.run_trial(params, repeats=repeats)
        k = int(self.rng.integers(len(recordings)))
        rec = recordings[k]
        if fault == "nan":  # a burst of lost samples, delivered as NaN
            frame = rec.frame_acc.copy()
            start = int(self.rng.integers(len(frame) - 20))
            frame[start : start + 20] = np.nan
            recordings[k] = Recording(rec.fs, rec.robot_acc, frame, rec.n_cycles, rec.meta)
        elif fault == "short":  # the stream stopped early
            n = int(len(rec.robot_acc) * self.rng.uniform(0.1, 0.5))
            recordings[k] = Recording(rec.fs, rec.robot_acc[:n], rec.frame_acc[:n], rec.n_cycles, rec.meta)
        return recordings

    def close(self) -> None:
        self.cell.close()


def soak_config(log: Path, trials: int, fault_rate: float, seed: int) -> str:
    """The campaign file: the default box, a plain surrogate, one repeat, the faulty cell."""
    return f"""
[search]
v = [1000.0, 3000.0]
a = [20000.0, 80000.0]
j = [500000.0, 2500000.0]
[objective]
cycle_time_max_s = 0.8
[campaign]
budget = {trials}
repeats = 1
confirm_repeats = 1
seed = {seed}
initial_trials = 5
surrogate = "plain"
[adapter]
kind = "python"
target = "benchmarks.soak:FaultyCell"
[adapter.options]
log = "{log}"
fault_rate = {fault_rate}
seed = {seed}
"""


class _Ledger:
    """The trials of the saved state as plain dicts, re-read only when the file changed (the
    state of a long campaign is megabytes; parsing it at every poll would starve the run)."""

    def __init__(self, state_path: Path) -> None:
        self.state_path = state_path
        self._stamp: tuple[int, int] | None = None
        self._trials: list[dict[str, Any]] = []

    def trials(self) -> list[dict[str, Any]]:
        try:
            stat = self.state_path.stat()
        except FileNotFoundError:
            return []
        if (stat.st_mtime_ns, stat.st_ino) != self._stamp:  # replaced atomically: a new inode
            self._trials = json.loads(self.state_path.read_text())["trials"]
            self._stamp = (stat.st_mtime_ns, stat.st_ino)
        return self._trials


def _wait(predicate: Callable[[], bool], proc: subprocess.Popen) -> bool:
    """Poll until ``predicate()`` (True) or the process ended (False)."""
    deadline = time.monotonic() + HANG_S
    while proc.poll() is None:
        if predicate():
            return True
        if time.monotonic() > deadline:
            raise RuntimeError(f"soak: no progress within {HANG_S:g} s")
        time.sleep(POLL_S)
    return False


def drive(workdir: Path, trials: int, kills: int, fault_rate: float, seed: int) -> dict[str, Any]:
    """Run the campaign to its end through ``kills`` random SIGKILLs; return what happened."""
    log, state_path = workdir / "calls.jsonl", workdir / "S.json"
    config = workdir / "soak.toml"
    config.write_text(soak_config(log, trials, fault_rate, seed))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    run = [sys.executable, "-m", "agent.cli", "run", str(config), "--state", str(state_path), "--json"]
    rng = random.Random(seed)
    # Kill after these many completed trials (several kills may fall on one count).
    marks = sorted(rng.randint(1, trials - 1) for _ in range(kills))
    events: list[dict[str, Any]] = []
    ledger = _Ledger(state_path)
    started = time.monotonic()
    for mark in marks:
        proc = subprocess.Popen(run, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)

        def done_enough(mark: int = mark) -> bool:
            return sum(t["status"] == "completed" for t in ledger.trials()) >= mark

        mid_trial = rng.random() < 0.5
        reached = _wait(done_enough, proc)
        if reached and mid_trial:
            reached = _wait(lambda: any(t["status"] == "running" and t["attempts"]  # on the adapter
                                        for t in ledger.trials()), proc)
        elif reached:
            time.sleep(rng.uniform(0.0, 2.0))  # wherever the run is now
        if not reached or proc.poll() is not None:
            raise RuntimeError(f"soak: the run ended before kill {len(events) + 1}: {proc.communicate()[1]}")
        proc.send_signal(signal.SIGKILL)
        proc.communicate()
        trials = ledger.trials()
        running = [t["index"] for t in trials if t["status"] == "running"]
        events.append({"after_completed": sum(t["status"] == "completed" for t in trials),
                       "aimed_mid_trial": mid_trial, "running": running})
    final = subprocess.run(run, env=env, capture_output=True, text=True, timeout=HANG_S)
    wall_s = time.monotonic() - started
    calls = [json.loads(line) for line in log.read_text().splitlines()]
    return {"returncode": final.returncode, "stdout": final.stdout, "stderr": final.stderr,
            "kills": events, "calls": calls, "state_path": state_path, "wall_s": wall_s}


def check(result: dict[str, Any], trials: int) -> dict[str, Any]:
    """The soak's verdicts (see the module docstring) and the numbers behind them."""
    from agent.ax_engine import Optimizer
    from agent.ledger import load_campaign_config
    from agent.state import StateError, load_state

    problems: list[str] = []
    if result["returncode"] != 0:
        problems.append(f"final run exit {result['returncode']}: {result['stderr'].strip()[-300:]}")
    state = load_state(result["state_path"])
    out = json.loads(result["stdout"]) if result["returncode"] == 0 else {}
    if not out.get("recommendation"):
        problems.append("no recommendation")
    completed = state.counted()
    if len(completed) != trials:
        problems.append(f"{len(completed)} completed trials, budget {trials}")
    if any(t.status == "running" for t in state.trials):
        problems.append("a trial is left running")
    try:
        Optimizer.rebuild(load_campaign_config(state, str(result["state_path"])), state.trials)
    except StateError as exc:
        problems.append(f"ledger and Ax hold different trials: {exc}")
    attempts = sum(len(t.attempts) for t in state.trials)
    calls = result["calls"]
    if not 0 <= attempts - len(calls) <= len(result["kills"]):
        problems.append(f"{len(calls)} adapter calls but {attempts} attempts in the ledger")
    killed = {i for event in result["kills"] for i in event["running"]}
    rerun = {t.index for t in state.trials if t.note and "interrupted" in t.note}
    if not killed <= rerun:
        problems.append(f"trials killed mid-run but not re-run: {sorted(killed - rerun)}")
    errors = [a.error or "" for t in state.trials for a in t.attempts if a.error]
    faults = Counter(c["fault"] for c in calls if c["fault"])
    caught = {"exception": sum("injected fault" in e for e in errors),
              "nan": sum("non-finite" in e for e in errors),
              "short": sum("cut short" in e or "no motion found" in e for e in errors)}
    for kind in ("exception", "nan"):  # a kill may cost a logged fault its ledger entry
        if not faults[kind] - len(result["kills"]) <= caught[kind] <= faults[kind]:
            problems.append(f"{faults[kind]} injected {kind} faults, {caught[kind]} failed attempts")
    return {"problems": problems, "trials": len(state.trials), "completed": len(completed),
            "failed": sum(t.status == "failed" for t in state.trials), "attempts": attempts,
            "calls": len(calls), "faults": dict(faults), "caught": caught,
            "kills": len(result["kills"]),
            "kills_mid_trial": sum(bool(e["running"]) for e in result["kills"]),
            "rerun": len(rerun), "recommendation": out.get("recommendation"), "wall_s": result["wall_s"]}


def markdown(summary: dict[str, Any], args: argparse.Namespace) -> str:
    """The results page."""
    rec = summary["recommendation"] or {}
    faults, caught = summary["faults"], summary["caught"]
    verdict = "**all checks passed**" if not summary["problems"] else "**FAILED**: " + "; ".join(
        summary["problems"])
    rows = [
        ("trials in the ledger", summary["trials"]),
        ("completed (the budget)", summary["completed"]),
        ("failed after retries", summary["failed"]),
        ("attempts in the ledger / adapter calls", f"{summary['attempts']} / {summary['calls']}"),
        ("faults injected: exception / NaN / short",
         f"{faults.get('exception', 0)} / {faults.get('nan', 0)} / {faults.get('short', 0)}"),
        ("failed attempts from them: exception / NaN / short",
         f"{caught['exception']} / {caught['nan']} / {caught['short']}"),
        ("kill -9 (mid-trial)", f"{summary['kills']} ({summary['kills_mid_trial']})"),
        ("trials re-run after a kill", summary["rerun"]),
        ("recommendation", f"trial {rec.get('trial')}: v={rec.get('v', 0):.0f} mm/s, a={rec.get('a', 0):.0f} "
                           f"mm/s², j={rec.get('j', 0):.0f} mm/s³, feasible {rec.get('feasible')}"),
        ("wall time", f"{summary['wall_s'] / 60:.1f} min"),
    ]
    table = "\n".join(f"| {k} | {v} |" for k, v in rows)
    return f"""# Soak: faults and kill -9 through a long campaign

`nice .venv/bin/python -m benchmarks.soak --trials {args.trials} --kills {args.kills} --fault-rate \
{args.fault_rate} --seed {args.seed}` (Python {platform.python_version()}, {os.cpu_count()} cores shared
with other work).
A simulated campaign (`surrogate = "plain"`, 1 repeat) run by `quietframe run` on a plug-in adapter
that spoils {100 * args.fault_rate:g} % of its calls (an exception, NaN samples or a repeat cut short)
and killed with SIGKILL {args.kills} times at random moments, each time resumed with the same
command. Checks: exit 0 with a recommendation, no trial left running, every completed trial once in
the ledger and once in Ax with the same means, every adapter call an attempt in the ledger, every
trial killed mid-run re-run, every injected exception and NaN a failed attempt.

Result: {verdict}.

| what | count |
| --- | --- |
{table}

A repeat cut short is refused when its cycles do not fit in it (`agent/measure.py`); one cut
after the motion still holds every cycle and is measured as it is, so not every short
recording is a failed attempt.
"""


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=200, help="the campaign's budget (default 200)")
    parser.add_argument("--kills", type=int, default=20, help="kill -9 + resume cycles (default 20)")
    parser.add_argument("--fault-rate", type=float, default=0.05, help="share of spoiled calls")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=RESULTS, help=f"results page (default {RESULTS})")
    parser.add_argument("--workdir", type=Path, help="keep the campaign here (default: a temporary folder)")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="soak-") as tmp:
        workdir = args.workdir or Path(tmp)
        workdir.mkdir(parents=True, exist_ok=True)
        summary = check(drive(workdir, args.trials, args.kills, args.fault_rate, args.seed), args.trials)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(markdown(summary, args))
    print(json.dumps({k: v for k, v in summary.items() if k != "recommendation"}, indent=1))
    return 0 if not summary["problems"] else 1


if __name__ == "__main__":
    sys.exit(main())
