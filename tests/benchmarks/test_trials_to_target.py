"""Smoke run of the trials-to-target benchmark (issue 7): one seed, tiny budget, cheap methods.

The full run is not part of the suite; this checks the command end to end (ground truth from
the recorded cache, worker process, cache files, resume, Markdown and JSON) and the metric.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import shutil
from pathlib import Path

import pytest
from rich.console import Console

from benchmarks import trials_to_target
from benchmarks.ttt import metrics
from benchmarks.ttt.methods import METHODS, Task, best_feasible_prefix
from benchmarks.ttt.problems import all_problems, targets, truth_is_current

RECORDED_TRUTH = Path(trials_to_target.__file__).parent / "results" / "ground_truth.json"


def _args(tmp_path: Path) -> list[str]:
    return ["--problems", "paper", "--tds", "hard", "--methods", "random", "sobol", "--seeds", "1",
            "--budget", "6", "--workers", "1", "--cache", str(tmp_path / "cache"),
            "--out", str(tmp_path / "out")]


def test_smoke_run_writes_cache_tables_and_resumes(tmp_path: Path) -> None:
    (tmp_path / "out").mkdir()
    if RECORDED_TRUTH.exists():  # skips the ~20 s differential evolution when it is current
        shutil.copy(RECORDED_TRUTH, tmp_path / "out" / "ground_truth.json")
    assert trials_to_target.main(_args(tmp_path)) == 0
    out = tmp_path / "out"
    truth = json.loads((out / "ground_truth.json").read_text())["paper"]["hard"]
    assert truth["cycle_time_s"] <= truth["td_s"] and truth["vibration"] > 0
    data = json.loads((out / "trials_to_target.json").read_text())
    assert data["meta"]["seeds"] == 1 and data["meta"]["budget"] == 6
    assert {r["method"] for r in data["summary"]} == {"random", "sobol"}
    for run in data["runs"]:
        assert run["trials"] == 6 and len(run["curve"]) == 6
        assert 1 <= run["first_within"] <= 7 and set(run["excess_at"]) == {"10", "20", "30"}
    caches = sorted((tmp_path / "cache").rglob("*.json"))
    assert [c.name for c in caches] == ["b6-s0.json", "b6-s0.json"]
    trace = json.loads(caches[0].read_text())["trace"]
    assert len(trace["trials"]) == len(trace["recs"]) == len(trace["rec_truth"]) == 6
    md = (out / "trials_to_target.md").read_text()
    assert "| method | seeds | trials to 5 % (first)" in md and "| random | 1 |" in md
    cpu = json.loads(caches[0].read_text())["cpu"]  # where it ran: another CPU is another draw
    assert cpu and f"* CPU the campaigns ran on: {cpu} (2 runs)" in md
    assert data["meta"]["cpu_models"] == {cpu: 2}
    stamps = [c.stat().st_mtime_ns for c in caches]
    assert trials_to_target.main(_args(tmp_path)) == 0  # resumes: nothing re-run
    assert [c.stat().st_mtime_ns for c in caches] == stamps


def test_a_cached_result_of_other_code_is_rerun_only_when_asked(tmp_path: Path) -> None:
    (tmp_path / "out").mkdir()
    if RECORDED_TRUTH.exists():
        shutil.copy(RECORDED_TRUTH, tmp_path / "out" / "ground_truth.json")
    assert trials_to_target.main(_args(tmp_path)) == 0
    stale, kept = sorted((tmp_path / "cache").rglob("*.json"))
    data = json.loads(stale.read_text())
    current = data["code"]
    stale.write_text(json.dumps({**data, "code": "0" * 12}))  # as if another version had made it
    stamps = [stale.stat().st_mtime_ns, kept.stat().st_mtime_ns]
    assert trials_to_target.main(_args(tmp_path)) == 0  # the default: reused
    assert [stale.stat().st_mtime_ns, kept.stat().st_mtime_ns] == stamps
    assert trials_to_target.main([*_args(tmp_path), "--rerun-stale"]) == 0
    assert json.loads(stale.read_text())["code"] == current  # rerun by this code
    assert kept.stat().st_mtime_ns == stamps[1]  # current already: not rerun


def test_score_counts_first_and_stays_and_infeasible() -> None:
    td, best = 0.6, 1.0
    truth = [[0.61, 0.9], [0.59, 1.2], [0.59, 1.04], [0.59, 1.2], [0.59, 1.03]]
    trace = {"recs": [None, [1, 2, 3], [1, 2, 3], [1, 2, 3], [1, 2, 3]],
             "rec_truth": [None, *truth[1:]], "propose_s": [0.1] * 5}
    s = metrics.score(trace, best, td)
    assert math.isinf(s["curve"][0]) and s["curve"][1] == pytest.approx(0.2)
    assert s["first_within"] == 3 and s["stays_within"] == 5
    trace["rec_truth"][4] = [0.61, 1.0]  # the last recommendation misses Td
    s = metrics.score(trace, best, td)
    assert s["stays_within"] == 6 and math.isinf(s["final_excess"])
    summary = metrics.summarize([s, s])
    assert summary["first_within"]["median"] == 3 and summary["excess_at"]["10"] is None  # budget 5


def test_best_feasible_prefix_uses_measured_means() -> None:
    rows = [[1.0, 2.0, 3.0, 0.7, 1.0], [2.0, 2.0, 3.0, 0.5, 2.0], [3.0, 2.0, 3.0, 0.55, 1.5]]
    recs = best_feasible_prefix(rows, 0.6)
    assert recs[0] is None and recs[1]["v"] == 2.0 and recs[2]["v"] == 3.0


def test_optuna_tpe_runs_with_the_constraint() -> None:
    pytest.importorskip("optuna")
    problem = all_problems()["paper"]
    td = targets(problem)["hard"]
    trace = METHODS["optuna-tpe"].run(Task(problem, "hard", td, "optuna-tpe", 0, 4))
    assert len(trace["trials"]) == 4 and len(trace["propose_s"]) == 4


def test_quietframe_default_method_runs_a_short_physics_campaign() -> None:
    problem = all_problems()["paper"]
    td = targets(problem)["hard"]
    trace = METHODS["qf-physics"].run(Task(problem, "hard", td, "qf-physics", 0, 6))
    assert trace["kinds"] == ["initial"] * 3 + ["model"] * 2 + ["confirm"]
    assert len(trace["trials"]) == len(trace["recs"]) == len(trace["rec_truth"]) == 6
    assert len(trace["propose_s"]) == 5 and trace["ga_s"] is not None
    final_cycle_time, _ = trace["rec_truth"][-1]
    assert final_cycle_time <= td + 0.005  # the confirmed recommendation meets Td on the truth


def test_ground_truth_for_a_subset_keeps_the_other_problems_entries(tmp_path: Path) -> None:
    # ground_truth.json holds another problem; the run computes one new entry (the paper's cell
    # with the cheap Sobol + Nelder-Mead procedure, ~1 s) and must leave the other as it was.
    other = {"hard": {"td_s": 1.0, "vibration": 1.0}, "landscape": {"hard": 1.0}}
    (tmp_path / "ground_truth.json").write_text(json.dumps({"noisy_outliers": other}))
    problem = dataclasses.replace(all_problems()["paper"], expensive=True)
    args = argparse.Namespace(out=tmp_path, problems=["paper"], tds=["hard"], report_only=False,
                              workers=1, dask_scheduler=None)
    tds = {"paper": targets(problem)}
    problems = {**all_problems(), "paper": problem}  # as main() passes them: every problem
    truth = trials_to_target.ensure_ground_truth(args, problems, tds, Console(quiet=True))
    stored = json.loads((tmp_path / "ground_truth.json").read_text())
    assert stored == truth and stored["noisy_outliers"] == other
    entry = stored["paper"]["hard"]
    assert truth_is_current(entry, problem, tds["paper"]["hard"]) and entry["procedure"] == "sobol-nm"
    assert entry["cycle_time_s"] <= entry["td_s"] and stored["paper"]["landscape"] == tds["paper"]
    assert len(entry["polish_runs"]) == 3 and entry["evaluations"] < 1000


_ORPHANED_WORKER = """
import multiprocessing, os, sys, time
from benchmarks.ttt.runner import exit_with_parent

def work():
    exit_with_parent(poll_s=0.05)
    print(os.getpid(), flush=True)  # watching: the parent may go now
    time.sleep(600)

if __name__ == "__main__":
    multiprocessing.get_context("spawn").Process(target=work).start()
    time.sleep(600)
"""


def _running(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie has exited: its new parent may not reap it at once)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (FileNotFoundError, ProcessLookupError):
        return False


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")
def test_a_worker_leaves_when_its_benchmark_is_killed(tmp_path: Path) -> None:
    """A spawned worker whose parent is killed (SIGKILL: no clean-up runs) exits by itself."""
    import os
    import signal
    import subprocess
    import sys
    import time

    script = tmp_path / "parent.py"
    script.write_text(_ORPHANED_WORKER)
    root = Path(__file__).resolve().parents[2]
    parent = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True, cwd=root,
                              env={**os.environ, "PYTHONPATH": str(root)})
    worker = int(parent.stdout.readline())  # type: ignore[union-attr]
    try:
        parent.send_signal(signal.SIGKILL)
        parent.wait()
        deadline = time.monotonic() + 60.0  # a bound for a loaded machine, not a speed
        while _running(worker) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not _running(worker)
    finally:
        if _running(worker):
            os.kill(worker, signal.SIGKILL)
