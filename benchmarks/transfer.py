"""Robot trials to within 5 % on the next cell: ``run --from`` a finished campaign vs fresh (issue 19).

Run from the repository root::

    nice .venv/bin/python -m benchmarks.transfer --workers 2   # ~8 min a seed on 2 cores shared 3 ways
    nice .venv/bin/python -m benchmarks.transfer --report-only             # tables from the cache

Cases (target problem, hard Td; :mod:`benchmarks.ttt.problems`):

* ``sister_up``: the ``paper`` cell with its frame modes 10 % higher, damping ×0.7 and a 50 %
  heavier payload (modal gains ×1.5); ``sister_down``: modes 10 % lower, damping ×1.5, payload
  +50 %. Both from a finished ``paper`` campaign (``qf-from-paper``).
* ``paper`` from a finished ``stiff_short`` campaign (another frame, 10.5 Hz, and another
  stroke, 200 mm: ``qf-from-stiff_short``): an unrelated source.

Each against the fresh default campaign on the same cell and seed (``qf-physics``). The source
campaigns (12 trials, their own hard Td and the task's seed) are kept in
``runs/bench-campaigns/`` (:mod:`benchmarks.ttt.finished`); every run's trace is cached as the
trials-to-target benchmark's are (same cache, same metric: :mod:`benchmarks.ttt.metrics`).
Results: ``benchmarks/results/transfer.{md,json}``.
"""

from __future__ import annotations

import argparse
import statistics
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from benchmarks.ttt import metrics
from benchmarks.ttt.methods import TRANSFER_SOURCE_BUDGET, Task
from benchmarks.ttt.problems import Problem, all_problems, sister, targets
from benchmarks.ttt.runner import executor, load_cached, run_all, write_json

RESULTS = Path(__file__).resolve().parent / "results"
BUDGET = 10
FRESH = "qf-physics"
# Issue 19's goal: median trials to 5 % on the sister cells, over this many seeds.
GOAL_SISTER = 2
DEFAULT_SEEDS = 10


def problems() -> dict[str, Problem]:
    """The target cells by name."""
    paper = all_problems()["paper"]
    return {
        "sister_up": sister(paper, "sister_up", "paper's cell: modes +10 %, damping ×0.7, payload +50 %",
                            freq_scale=(1.1, 1.1), damping_scale=(0.7, 0.7), gain_scale=1.5),
        "sister_down": sister(paper, "sister_down", "paper's cell: modes −10 %, damping ×1.5, payload +50 %",
                              freq_scale=(0.9, 0.9), damping_scale=(1.5, 1.5), gain_scale=1.5),
        "paper": paper,
    }


# (target, transfer method, what the source is to the target)
CASES = (("sister_up", "qf-from-paper", "sister"), ("sister_down", "qf-from-paper", "sister"),
         ("paper", "qf-from-stiff_short", "unrelated"))


# The (target, method) runs of one seed, in the order they start: the two transfers that build a
# source campaign first, the one that reuses the first one's source last, so that two workers
# never need the same unfinished source (its lock would refuse the second).
SEED_ORDER = (("sister_up", "qf-from-paper"), ("paper", "qf-from-stiff_short"), ("sister_up", FRESH),
              ("sister_down", FRESH), ("paper", FRESH), ("sister_down", "qf-from-paper"))


def tasks(seeds: int) -> list[Task]:
    """Every run, seed by seed (:data:`SEED_ORDER`), so that a run cut short has whole seeds."""
    cells = problems()
    return [Task(cells[target], "hard", targets(cells[target])["hard"], name, seed, BUDGET)
            for seed in range(seeds) for target, name in SEED_ORDER]


def ground_truth(args: argparse.Namespace) -> dict[str, Any]:
    """The hard-Td optimum of every target (the trials-to-target benchmark's cache)."""
    from benchmarks.trials_to_target import _console, ensure_ground_truth

    cells = problems()
    ns = argparse.Namespace(out=args.out, problems=list(cells), tds=["hard"], report_only=args.report_only,
                            workers=args.workers, dask_scheduler=None)
    return ensure_ground_truth(ns, cells, {name: targets(p) for name, p in cells.items()}, _console())


def summary(all_tasks: Sequence[Task], cache: Path, truth: dict[str, Any]) -> list[dict[str, Any]]:
    """Per (case, method): the trials-to-5 % of each seed, their median, and the goal check."""
    rows = []
    for target, method, relation in CASES:
        entry = truth[target]["hard"]
        per_method = {}
        for name in (method, FRESH):
            firsts = []
            for task in all_tasks:
                if task.problem.name == target and task.method == name:
                    result = load_cached(cache, task)
                    if result is not None:
                        score = metrics.score(result["trace"], entry["vibration"], task.td_s)
                        firsts.append(score["first_within"])
            per_method[name] = firsts
        rows.append({"target": target, "relation": relation, "method": method, "td_s": entry["td_s"],
                     "optimum": entry["vibration"], "transfer": per_method[method],
                     "fresh": per_method[FRESH]})
    return rows


def _median(values: Sequence[float]) -> float:
    return float(statistics.median(values)) if values else float("nan")


def markdown(rows: Sequence[dict[str, Any]], seeds: int) -> str:
    def fmt(v: float) -> str:
        return f">{BUDGET}" if v > BUDGET else f"{v:g}"

    lines = [
        "# Transfer to the next cell: `run --from` against a fresh campaign (issue 19)",
        "",
        f"`nice .venv/bin/python -m benchmarks.transfer --seeds {seeds}`: robot trials until the "
        "recommendation is within 5 % of the true optimum (hard Td, noise-free simulator; "
        f"`>{BUDGET}`: not within the budget of {BUDGET}). Transfer: the default campaign started "
        f"`--from` a finished {TRANSFER_SOURCE_BUDGET}-trial default campaign of the same seed on the "
        f"source cell; fresh: the default campaign (`{FRESH}`). Per seed, and the median.",
        "",
        "| target (hard Td) | source | transfer, per seed | fresh, per seed | median transfer "
        "| median fresh |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        source = r["method"].removeprefix("qf-from-")
        lines.append(f"| {r['target']} (Td {r['td_s']:g} s) | {source} ({r['relation']}) | "
                     f"{', '.join(map(fmt, r['transfer']))} | {', '.join(map(fmt, r['fresh']))} | "
                     f"{fmt(_median(r['transfer']))} | {fmt(_median(r['fresh']))} |")
    if seeds < DEFAULT_SEEDS:
        lines += ["", f"**{seeds} seeds only**: issue 19 asks for {DEFAULT_SEEDS}; the other "
                  f"{DEFAULT_SEEDS - seeds} remain to be run (CPU was scarce)."]
    lines += ["", "The transfer's start is model-based whatever the source (module docstring of "
              "`agent/transfer.py`): with an unrelated source the first trial is a wrong guess, the "
              "second already uses the frame identified from the first, where the fresh campaign "
              "spends three Sobol trials.",
              "", "Goal (issue 19): sister median ≤ 2 and never worse than fresh; unrelated no worse "
              "than fresh, per seed:", ""]
    for r in rows:
        worse = sum(t > f for t, f in zip(r["transfer"], r["fresh"], strict=False))
        reached = (r["relation"] != "sister" or _median(r["transfer"]) <= GOAL_SISTER) and not worse
        lines.append(f"* {r['target']} from {r['method'].removeprefix('qf-from-')}: "
                     f"{'met' if reached else 'NOT met'} (transfer worse than fresh on {worse} of "
                     f"{len(r['transfer'])} seeds)")
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.transfer", description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=DEFAULT_SEEDS, help="seeds 0..N-1 (default 10, issue 19)")
    p.add_argument("--workers", type=int, default=1, help="local worker processes (default 1)")
    p.add_argument("--cache", type=Path, default=RESULTS / "cache", help="per-task result files")
    p.add_argument("--out", type=Path, default=RESULTS, help="results folder")
    p.add_argument("--report-only", action="store_true", help="no new runs: tables from the cache")
    args = p.parse_args(argv)
    truth = ground_truth(args)
    todo = tasks(args.seeds)
    if not args.report_only:
        missing = [t for t in todo if load_cached(args.cache, t) is None]
        with executor(args.workers) as pool:
            errors = run_all(pool, missing, args.cache, lambda task, result: print(
                f"{task.key()}: {'error ' + result['error'] if 'error' in result else 'done'}", flush=True))
        for error in errors:
            print(f"failed: {error['task']}: {error['error']}")
    rows = summary(todo, args.cache, truth)
    write_json(args.out / "transfer.json", rows, indent=1)
    (args.out / "transfer.md").write_text(markdown(rows, args.seeds), encoding="utf-8")
    print(f"results: {args.out / 'transfer.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
