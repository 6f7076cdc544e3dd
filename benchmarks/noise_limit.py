"""How close can a campaign get to the noise-free optimum when it measures through heavy noise? (issue 13)

Run from the repository root::

    nice .venv/bin/python -m benchmarks.noise_limit            # ≈ 1 min
    nice .venv/bin/python -m benchmarks.noise_limit --problem noisy_outliers --trials 8

The vibration index is the peak ``|frame acceleration|`` of a window (docs/method.md §4). Under
sensor noise the peak of ``signal + noise`` exceeds the signal's, by more where many samples
come close to the peak (a flat steady state) than where one transient sets it. The bias thus
moves from one ``(v, a, j)`` to another, and the optimum of the *measured* index is not the
optimum of the noise-free one that the benchmark scores against.

Per Td of the problem, this measures (median of ``--trials`` trials of 4 repeats on the simulated
cell, seed 11) the true optimum and the default campaigns' final recommendations found in the
benchmark cache (``benchmarks/results/cache/<problem>/<td>/qf-physics/``), and ranks them by the
measured index. Where a recommendation several per cent above the true optimum measures lower
than the optimum itself, no method that minimises the measured index can be expected within
that distance. Results: ``benchmarks/results/noise_limit.md``.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from adapters import MotionParams
from agent.measure import trial_features
from benchmarks.ttt.problems import all_problems

RESULTS = Path(__file__).resolve().parent / "results"
INPUTS = ("v", "a", "j")
# Ours: the simulated cell's seed for these measurements (not one of the campaigns' 0–9).
CELL_SEED = 11


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problem", default="noisy_outliers")
    parser.add_argument("--trials", type=int, default=8, help="trials (4 repeats each) per point")
    parser.add_argument("--cache", type=Path, default=RESULTS / "cache")
    parser.add_argument("--out", type=Path, default=RESULTS / "noise_limit.md")
    return parser.parse_args(argv)


def measure(problem_name: str, cache: Path, n_trials: int) -> dict[str, list[dict[str, Any]]]:
    """Per Td: the optimum and each cached recommendation, measured and true, by measured index."""
    problem = all_problems()[problem_name]
    cell = problem.simulator(seed=CELL_SEED)
    truth = json.loads((RESULTS / "ground_truth.json").read_text())[problem_name]
    out: dict[str, list[dict[str, Any]]] = {}
    for td in ("hard", "loose"):
        optimum = truth[td]
        points = [("true optimum", [optimum["params"][k] for k in INPUTS])]
        for path in sorted((cache / problem_name / td / "qf-physics").glob("b*-s*.json")):
            run = json.loads(path.read_text())
            points.append((f"seed {run['spec']['seed']}", run["trace"]["recs"][-1]))
        rows = []
        for label, x in points:
            measured = [trial_features(cell.run_trial(MotionParams(*x), repeats=4)).mean["vibration"]
                        for _ in range(n_trials)]
            true_t, true_a = cell.true_features(x)
            rows.append({"point": label, "params": [float(v) for v in x],
                         "measured": float(np.median(measured)), "true": float(true_a),
                         "excess": float(true_a / optimum["vibration"] - 1), "cycle_time_s": float(true_t)})
        out[td] = sorted(rows, key=lambda r: r["measured"])
    return out


def markdown(problem_name: str, n_trials: int, results: dict[str, list[dict[str, Any]]]) -> str:
    command = f"nice .venv/bin/python -m benchmarks.noise_limit --problem {problem_name} --trials {n_trials}"
    lines = [f"# The measured index against the true one under heavy noise: `{problem_name}` (issue 13)", "",
             f"`{command}`. "
             "Points: the true optimum and the default campaigns' final recommendations (benchmark cache), "
             f"each measured in {n_trials} trials of 4 repeats on the simulated cell; sorted by the median "
             "measured vibration index. *excess*: the true vibration above the true optimum's.", ""]
    for td, rows in results.items():
        lines += [f"## {td} Td", "", "| point | measured index m/s² | true m/s² | excess |",
                  "|---|---|---|---|"]
        lines += [f"| {r['point']} | {r['measured']:.3f} | {r['true']:.3f} | {100 * r['excess']:.1f} % |"
                  for r in rows]
        rank = [r["point"] for r in rows].index("true optimum")
        below = rows[:rank]
        worst = max((r["excess"] for r in below), default=0.0)
        lines += ["", f"{rank} of {len(rows) - 1} recommendations measure lower than the true optimum"
                  + (f"; the worst of them is {100 * worst:.1f} % above it." if below else "."), ""]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    results = measure(args.problem, args.cache, args.trials)
    text = markdown(args.problem, args.trials, results)
    args.out.write_text(text)
    args.out.with_suffix(".json").write_text(json.dumps(results, indent=1))
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
