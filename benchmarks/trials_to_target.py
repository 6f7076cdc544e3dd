"""Robot trials to good parameters: quietframe against the paper's grid, Ax, Optuna and random.

Run from the repository root (issue 7)::

    .venv/bin/python -m benchmarks.trials_to_target --quick          # ~10 min on 2 cores
    .venv/bin/python -m benchmarks.trials_to_target                  # the full matrix, hours
    .venv/bin/python -m benchmarks.trials_to_target --report-only    # tables from the cache

Every (problem, Td, method, seed) is one task whose result is cached in
``benchmarks/results/cache/`` as soon as it ends, so rerunning the same command resumes an
interrupted run. Tasks run in ``--workers`` local processes, or on a Dask cluster with
``--dask-scheduler ADDR``. The ground truth (noise-free constrained optimum per problem and
Td) is cached in ``benchmarks/results/ground_truth.json``. Results:
``benchmarks/results/trials_to_target.{md,json}`` (``--quick``: ``trials_to_target_quick.*``).
Problems, Td and the metric: :mod:`benchmarks.ttt.problems`, :mod:`benchmarks.ttt.metrics`;
methods: :mod:`benchmarks.ttt.methods`.
"""

from __future__ import annotations

import argparse
import math
import os
import shlex
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from benchmarks.ttt import metrics
from benchmarks.ttt.methods import METHODS, Task
from benchmarks.ttt.problems import TD_QUANTILES, Problem, all_problems, targets, truth_is_current
from benchmarks.ttt.runner import (
    cache_path,
    code_version,
    cpu_model,
    executor,
    load_cached,
    run_all,
    run_ground_truth,
    write_json,
)

RESULTS = Path(__file__).resolve().parent / "results"
DEFAULT_SEEDS = 10  # issue 7: 10 seeds per problem (never fewer than 5)
DEFAULT_BUDGET = 30
QUICK = {"problems": ["paper"], "tds": ["hard"], "seeds": 5, "budget": 20,
         "methods": [m.name for m in METHODS.values() if m.quick]}
# Ours: the headline comparison of the goal check (issue 7).
HEADLINE, RIVALS = "qf-physics", ("ax-default", "optuna-gp", "optuna-tpe")


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m benchmarks.trials_to_target",
                                description=(__doc__ or "").split("\n")[0])
    p.add_argument("--quick", action="store_true",
                   help="one problem, one Td, 5 seeds, the main methods, budget 20")
    p.add_argument("--workers", type=int, default=2, help="local worker processes (default 2)")
    p.add_argument("--seeds", type=int, help=f"seeds 0..N-1 per problem (default {DEFAULT_SEEDS})")
    p.add_argument("--grid-seeds", type=int,
                   help="seeds of the 316-trial grid baseline (default: as --seeds; ~35 s per run here)")
    p.add_argument("--budget", type=int, help=f"trials per campaign (default {DEFAULT_BUDGET})")
    p.add_argument("--problems", nargs="+", choices=sorted(all_problems()), help="default: all")
    p.add_argument("--tds", nargs="+", choices=sorted(TD_QUANTILES), help="default: all")
    p.add_argument("--methods", nargs="+", choices=list(METHODS), help="default: all")
    p.add_argument("--dask-scheduler", metavar="ADDR", help="run tasks on this Dask scheduler")
    p.add_argument("--cache", type=Path, default=RESULTS / "cache", help="per-task result files")
    p.add_argument("--out", type=Path, default=RESULTS, help="where the tables and ground truth go")
    p.add_argument("--report-only", action="store_true", help="no new runs: tables from the cache")
    p.add_argument("--rerun-stale", action="store_true",
                   help="rerun cached tasks that other code or another CPU made (default: reuse them; "
                        "the tables' header counts both)")
    p.add_argument("--note", default="", help="free text for the results header (what was cut, why)")
    p.add_argument("--tag", default="", help="suffix of the result files, e.g. a tuning run's name")
    args = p.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)
    if args.quick:
        args.problems = args.problems or QUICK["problems"]
        args.tds = args.tds or QUICK["tds"]
        args.methods = args.methods or QUICK["methods"]
        args.seeds = args.seeds or QUICK["seeds"]
        args.budget = args.budget or QUICK["budget"]
    args.problems = args.problems or list(all_problems())
    args.tds = args.tds or list(TD_QUANTILES)
    args.methods = args.methods or [m.name for m in METHODS.values() if m.default]
    args.seeds = args.seeds or DEFAULT_SEEDS
    args.budget = args.budget or DEFAULT_BUDGET
    args.grid_seeds = min(args.grid_seeds or args.seeds, args.seeds)
    if args.workers < 1 or args.seeds < 1 or args.budget < 2:
        p.error("--workers and --seeds must be >= 1 and --budget >= 2")
    return args


def _console() -> Any:
    from rich.console import Console

    return Console()


# ------------------------------------------------------------------ ground truth


def ensure_ground_truth(args: argparse.Namespace, problems: dict[str, Problem],
                        tds: dict[str, dict[str, Any]], console: Any) -> dict[str, Any]:
    """Load ``ground_truth.json``, compute what is missing or stale, write it back."""
    import json

    path = args.out / "ground_truth.json"
    try:
        truth: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        truth = {}
    todo = [(p, label) for p in args.problems for label in args.tds
            if not truth_is_current(truth.get(p, {}).get(label), problems[p], tds[p][label])]
    if todo and not args.report_only:
        procedures = sorted({problems[p].truth_procedure for p, _ in todo})
        console.print(f"ground truth: {len(todo)} (problem, Td) by {', '.join(procedures)} ...")
        with executor(args.workers, args.dask_scheduler) as pool:
            futures = {(p, label): pool.submit(run_ground_truth, problems[p], tds[p][label])
                       for p, label in todo}
            for (p, label), future in futures.items():
                entry = future.result()
                truth.setdefault(p, {})[label] = entry
                console.print(f"  {p} / {label}: Td = {entry['td_s']} s, A* = {entry['vibration']:.4f} "
                              f"m/s² at T = {entry['cycle_time_s']:.4f} s ({entry['wall_s']:.0f} s)")
        # tds covers only this run's problems; entries of the others stay as they are.
        for p in tds:
            if p in truth:
                truth[p]["landscape"] = tds[p]
        write_json(path, truth, indent=1)
    return truth


# ------------------------------------------------------------------ tasks


def plan(args: argparse.Namespace, problems: dict[str, Problem],
         tds: dict[str, dict[str, Any]]) -> list[Task]:
    """Every task of the run, seed-major so a cut run has the same seeds everywhere."""
    tasks = []
    for seed in range(args.seeds):
        for p in args.problems:
            for label in args.tds:
                for m in args.methods:
                    if METHODS[m].grid and seed >= args.grid_seeds:
                        continue
                    budget = 316 if METHODS[m].grid else args.budget
                    tasks.append(Task(problems[p], label, tds[p][label], m, seed, budget))
    return tasks


def _to_run(cached: dict[str, Any] | None, rerun_stale: bool) -> bool:
    """Whether a task runs: nothing cached, or (``rerun_stale``) its result made by other code
    (:func:`~benchmarks.ttt.runner.code_version`) or on another CPU
    (:func:`~benchmarks.ttt.runner.cpu_model`: a campaign there is another draw)."""
    if cached is None:
        return True
    return rerun_stale and (cached.get("code") != code_version() or cached.get("cpu") != cpu_model())


def run_tasks(args: argparse.Namespace, tasks: list[Task], console: Any) -> tuple[int, list[dict[str, Any]]]:
    """Run the tasks not in the cache, with a progress bar; returns how many ran and the errors."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    todo = [t for t in tasks if _to_run(load_cached(args.cache, t), args.rerun_stale)]
    console.print(f"{len(tasks)} tasks, {len(tasks) - len(todo)} cached, {len(todo)} to run "
                  f"on {'dask ' + args.dask_scheduler if args.dask_scheduler else f'{args.workers} workers'}")
    if not todo:
        return 0, []
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
               TextColumn("{task.fields[last]}"))
    with Progress(*columns, console=console) as progress, \
            executor(args.workers, args.dask_scheduler) as pool:
        bar = progress.add_task("campaigns", total=len(todo), last="")

        def on_done(task: Task, result: dict[str, Any]) -> None:
            status = "error: " + result["error"] if "error" in result else \
                f"{result['trace']['wall_s']:.0f} s"
            progress.update(bar, advance=1, last=f"{task.key()} ({status})")
            if not console.is_terminal:
                done = int(progress.tasks[0].completed)
                console.print(f"{now()} [{done}/{len(todo)}] {task.key()}: {status}")

        return len(todo), run_all(pool, todo, args.cache, on_done)


def now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


# ------------------------------------------------------------------ report


def _json_safe(value: Any) -> Any:
    if isinstance(value, float) and math.isinf(value):
        return "inf"
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    return value


def _git_commit() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                             cwd=Path(__file__).parent, timeout=10)
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def report(args: argparse.Namespace, tasks: list[Task], truth: dict[str, Any],
           errors: list[dict[str, Any]], wall_s: float) -> str:
    """Score every cached task of the plan; write the Markdown and JSON; return the Markdown."""
    cells: dict[tuple[str, str], dict[str, dict[str, Any]]] = {}
    runs = []
    missing: dict[str, int] = {}
    codes: Counter[str] = Counter()  # the code and the CPU each cached task ran on
    cpus: Counter[str] = Counter()
    for task in tasks:
        cached = load_cached(args.cache, task)
        if cached is None:
            missing[task.method] = missing.get(task.method, 0) + 1
            continue
        codes[cached.get("code", "unrecorded")] += 1
        cpus[cached.get("cpu", "unrecorded")] += 1
        gt = truth[task.problem.name][task.td_label]
        s = metrics.score(cached["trace"], gt["vibration"], task.td_s)
        runs.append({"task": task.key(), "problem": task.problem.name, "td": task.td_label,
                     "td_s": task.td_s, "method": task.method, "seed": task.seed, **s,
                     "cache": str(cache_path(args.cache, task).relative_to(args.out))
                     if args.cache.is_relative_to(args.out) else str(cache_path(args.cache, task))})
        cells.setdefault((task.problem.name, task.td_label), {}).setdefault(task.method, []).append(s)  # type: ignore[arg-type]
    summary = {key: {m: metrics.summarize(v) for m, v in by.items()} for key, by in cells.items()}
    args.codes, args.cpus = codes, cpus
    md = _markdown(args, tasks, truth, summary, missing, errors, wall_s)
    stem = result_stem(args)
    (args.out / f"{stem}.md").write_text(md, encoding="utf-8")
    write_json(args.out / f"{stem}.json", _json_safe({
        "meta": _meta(args, tasks, missing, errors, wall_s),
        "ground_truth": {p: {label: truth[p][label] for label in args.tds} for p in args.problems},
        "summary": [{"problem": p, "td": td, "method": m, **s}
                    for (p, td), by in summary.items() for m, s in by.items()],
        "runs": runs,
        "errors": errors,
    }), indent=None)
    return md


def result_stem(args: argparse.Namespace) -> str:
    """``trials_to_target`` [``_quick``] [``_<tag>``]: the name of this run's result files."""
    return "trials_to_target" + ("_quick" if args.quick else "") + (f"_{args.tag}" if args.tag else "")


def record_invocation(args: argparse.Namespace, ran: int, errors: int, wall_s: float) -> list[dict[str, Any]]:
    """Append this invocation to ``<stem>_history.json`` (the runs that filled the cache)."""
    import json

    path = args.out / f"{result_stem(args)}_history.json"
    try:
        history: list[dict[str, Any]] = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        history = []
    if ran or errors:
        history.append({"date": now(), "command": _command(args),
                        "tasks_run": ran, "errors": errors, "wall_s": round(wall_s, 1)})
        write_json(path, history, indent=1)
    return history


def _command(args: argparse.Namespace) -> str:
    """This invocation's command line, without ``--note TEXT`` (the header shows the note)."""
    shown, skip = [], False
    for a in args.argv:
        if skip or a == "--note" or a.startswith("--note="):
            skip = a == "--note"
            continue
        shown.append(shlex.quote(a))
    return " ".join(["python -m benchmarks.trials_to_target", *shown])


def _meta(args: argparse.Namespace, tasks: list[Task], missing: dict[str, int],
          errors: list[dict[str, Any]], wall_s: float) -> dict[str, Any]:
    return {"command": _command(args), "date": now(),
            "commit": _git_commit(), "cpus": os.cpu_count(), "workers": args.workers,
            "dask_scheduler": args.dask_scheduler, "seeds": args.seeds, "grid_seeds": args.grid_seeds,
            "budget": args.budget, "problems": args.problems, "tds": args.tds, "methods": args.methods,
            "tasks_planned": len(tasks), "tasks_missing": missing, "errors": len(errors),
            "this_invocation_wall_s": round(wall_s, 1), "note": args.note,
            "code_versions": getattr(args, "codes", {}), "cpu_models": getattr(args, "cpus", {})}


def _markdown(args: argparse.Namespace, tasks: list[Task], truth: dict[str, Any],
              summary: dict[tuple[str, str], dict[str, dict[str, Any]]], missing: dict[str, int],
              errors: list[dict[str, Any]], wall_s: float) -> str:
    meta = _meta(args, tasks, missing, errors, wall_s)
    problems = all_problems()
    done = meta["tasks_planned"] - sum(missing.values())
    where = f"Dask {args.dask_scheduler}" if args.dask_scheduler else f"{args.workers} worker processes"
    grid_seeds = min(args.grid_seeds, args.seeds)
    lines = [
        "# Robot trials to good parameters" + (" (quick)" if args.quick else ""),
        "",
        f"* Tables written by: `{meta['command']}` (`--report-only` rewrites them from the cache)",
        f"* Date: {meta['date']}, commit {meta['commit']}, {meta['cpus']} CPUs, "
        f"{where}",
        f"* Seeds 0..{args.seeds - 1} per (problem, Td) for every method"
        + (f"; the 316-trial grid: seeds 0..{grid_seeds - 1}" if "grid" in args.methods else "")
        + f". Budget {args.budget} trials (quietframe: the last is the GA-polished "
        "confirmation). Every trial: the problem's cell (SimulatedCell or MujocoCell) with the seed, "
        "4 repeats, agent.measure.trial_features.",
        f"* Tasks: {done} of {meta['tasks_planned']} done"
        + (f"; missing: {', '.join(f'{m} {n}' for m, n in missing.items())}" if missing else "")
        + (f"; {len(errors)} failed in this invocation (see JSON)" if errors else ""),
    ]
    codes = getattr(args, "codes", {})
    if codes:
        lines.append("* Code (sha256 of agent/, adapters/, objectives/, benchmarks/ttt/ sources when the "
                     "worker started): " + ", ".join(f"{c} ({n} runs)" for c, n in codes.items()))
    cpus = getattr(args, "cpus", {})
    if cpus:  # another CPU rounds the last bit otherwise: its campaigns are another draw
        lines.append("* CPU the campaigns ran on: " + ", ".join(f"{c} ({n} runs)" for c, n in cpus.items()))
    for run in getattr(args, "history", []):
        lines.append(f"* Run {run['date']}: `{run['command']}` — {run['tasks_run']} tasks, "
                     f"{run['errors']} errors, {run['wall_s'] / 60:.0f} min")
    if args.note:
        lines.append(f"* Note: {args.note}")
    lines += [
        "",
        "Metric: each method's own recommendation after n trials (quietframe: its incumbent as the "
        "campaign saw it after trial n — from code of 2026-12-16 on, by the surrogate's posterior mean "
        "once the model phase begins — and at the budget its confirmed GA-polished recommendation; "
        "the others: best observed feasible by "
        "measured means; grid: only after trial 316), re-evaluated on the noise-free simulator. It counts "
        "only if its true cycle time meets Td; then excess = (A − A*)/A* against the ground truth A* "
        "(differential evolution + polish; MuJoCo cells: Sobol + Nelder-Mead; `ground_truth.json`). "
        "*Trials to 5 %*: first n with excess <= 5 % (*first*), or from which it stays <= 5 % to the "
        "budget (*stays*); never → counted as budget + 1, shown `>budget`. Cells: median [25 %–75 %] "
        "over seeds; *reached*: seeds that got there; *infeas.*: no feasible recommendation. "
        "s/proposal: wall time of one proposal (median over seeds of the per-run mean); GA s: GA "
        "polish on the final surrogate (fit excluded).",
        "",
        "## Overview: median trials to within 5 % (first), (seeds)",
        "",
        *metrics.overview_table(summary, [m for m in args.methods if any(m in b for b in summary.values())]),
        "",
    ]
    rivals = [r for r in RIVALS if r in args.methods]
    if HEADLINE in args.methods and rivals:
        lines += [*metrics.goal_check(summary, HEADLINE, rivals), ""]
    for (p, td), by in summary.items():
        gt = truth[p][td]
        x = gt["params"]
        binding = "binding" if gt["binding"] else "not binding"
        best_dense = gt.get("dense_best")
        dense = (f"; best of {gt.get('dense_points', 4096)} Sobol points {best_dense['vibration']:.4f}"
                 if best_dense else "")
        runs = ("DE seeds", gt["de_runs"]) if "de_runs" in gt else \
            ("Nelder-Mead from the best Sobol points", gt["polish_runs"])
        lines += [
            f"## {p} / {td}: Td = {gt['td_s']} s — {problems[p].description}",
            "",
            f"Ground truth A* = {gt['vibration']:.4f} m/s² at v = {x['v']:.0f}, a = {x['a']:.0f}, "
            f"j = {x['j']:.4g} (T = {gt['cycle_time_s']:.4f} s, {binding}; "
            f"{100 * gt['feasible_fraction']:.0f} % of the box meets Td; {runs[0]} "
            + ", ".join(f"{r['vibration']:.4f}" for r in runs[1])
            + dense + ").",
            "",
            *metrics.method_table((m, by[m]) for m in args.methods if m in by),
            "",
        ]
    lines += ["## Methods", ""] + [f"* `{m}`: {METHODS[m].label}" for m in args.methods] + [""]
    return "\n".join(lines)


# ------------------------------------------------------------------ main


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    console = _console()
    started = time.perf_counter()
    problems = all_problems()
    tds = {p: targets(problems[p]) for p in args.problems}
    truth = ensure_ground_truth(args, problems, tds, console)
    tasks = plan(args, problems, tds)
    ran, errors = (0, []) if args.report_only else run_tasks(args, tasks, console)
    args.history = record_invocation(args, ran, len(errors), time.perf_counter() - started)
    if any(label not in truth.get(p, {}) for p in args.problems for label in args.tds):
        console.print("no ground truth yet: run without --report-only first")
        return 1
    md = report(args, tasks, truth, errors, time.perf_counter() - started)
    print(md)
    return 1 if errors else 0


if __name__ == "__main__":
    sys.exit(main())
