"""Does ``quietframe check`` flag a moved frame mode and pass an unchanged cell? (issue 19)

Run from the repository root::

    nice .venv/bin/python -m benchmarks.check_drift              # 10 seeds, ~25 min on 2 busy cores
    nice .venv/bin/python -m benchmarks.check_drift --seeds 3

Per seed: a finished campaign on the ``paper`` problem (:mod:`benchmarks.ttt.finished`,
budget 10, Td 0.8 s), then three checks of it (:func:`agent.check.run_check`, the
recommendation and one informative point), each on a copy of the campaign: on the same
cell, on the cell with its main mode 10 % higher and 10 % lower
(:func:`benchmarks.ttt.problems.sister`). Results: ``benchmarks/results/check_drift.{md,json}``.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from benchmarks.ttt.finished import campaign_config, copy_campaign, finished_campaign
from benchmarks.ttt.problems import Problem, all_problems, sister
from benchmarks.ttt.runner import init_worker, write_json

RESULTS = Path(__file__).resolve().parent / "results"
TD_S = 0.8  # configs/sim.toml's Td
BUDGET = 10
# Issue 19: the check must flag a main mode moved by 10 %.
SHIFT = 0.10


def cells() -> dict[str, Problem]:
    """The cell as the campaign learned it, and with its main mode moved up and down."""
    paper = all_problems()["paper"]
    return {
        "unchanged": paper,
        "mode +10 %": sister(paper, "paper_mode_up", "main mode +10 %", freq_scale=(1 + SHIFT,)),
        "mode −10 %": sister(paper, "paper_mode_down", "main mode −10 %", freq_scale=(1 - SHIFT,)),
    }


def check_on(state_path: Path, cell: Problem, seed: int, extra_points: int) -> dict[str, Any]:
    """One check of a copy of the campaign at ``state_path``, its trials run on ``cell``."""
    from agent.campaign import Campaign
    from agent.check import adapter_elsewhere, run_check

    paper = all_problems()["paper"]
    with tempfile.TemporaryDirectory(prefix="qf-check-") as tmp:
        copy = copy_campaign(state_path, Path(tmp))
        cell_config = cell.config(TD_S, seed=seed, budget=BUDGET)
        campaign = Campaign(campaign_config(paper, TD_S, seed, BUDGET), copy,
                            adapter_factory=adapter_elsewhere(cell_config["adapter"]))
        return run_check(campaign, extra_points=extra_points).as_record()


def run(seeds: int, extra_points: int) -> list[dict[str, Any]]:
    init_worker()
    paper = all_problems()["paper"]
    rows = []
    for seed in range(seeds):
        source = finished_campaign(paper, TD_S, seed, BUDGET)
        row: dict[str, Any] = {"seed": seed, "checks": {}}
        for label, cell in cells().items():
            row["checks"][label] = check_on(source, cell, seed, extra_points)
            print(f"seed {seed} {label}: {row['checks'][label]['line']}", flush=True)
        rows.append(row)
    return rows


def _worst(record: dict[str, Any]) -> str:
    """The largest relative excursion beyond an interval, e.g. ``+55 % A``."""
    outside = [c for c in record["comparisons"] if not c["inside"]]
    if not outside:
        return "—"
    c = max(outside, key=lambda c: abs(c["outside"]) / c["predicted"])
    return f"{100 * c['outside'] / c['predicted']:+.1f} % {'T' if c['quantity'] == 'cycle_time' else 'A'}"


def markdown(rows: Sequence[dict[str, Any]], extra_points: int) -> str:
    labels = list(cells())
    lines = [
        "# `quietframe check` against a moved frame mode (issue 19)",
        "",
        f"`nice .venv/bin/python -m benchmarks.check_drift --seeds {len(rows)}`. Per seed: a finished "
        f"campaign on `paper` (budget {BUDGET}, Td {TD_S} s, the default physics surrogate), then "
        f"`check` (the recommendation + {extra_points} informative point(s), 4 repeats each) on copies "
        "of it: on the same cell and with the main mode (7.6 Hz) moved by ±10 %. A cell passes when "
        "every measured cycle time and vibration lies inside the model's predictive interval (95 % "
        "jointly); "
        "the cell column shows *pass* / *FLAG* and the largest excursion beyond an interval.",
        "",
        "| seed | " + " | ".join(labels) + " |",
        "|---|" + "---|" * len(labels),
    ]
    for row in rows:
        cells_md = []
        for label in labels:
            record = row["checks"][label]
            verdict = {True: "pass", False: "FLAG", None: "no data"}[record["passed"]]
            cells_md.append(f"{verdict} ({_worst(record)})")
        lines.append(f"| {row['seed']} | " + " | ".join(cells_md) + " |")
    lines += ["", "| | " + " | ".join(labels) + " |", "|---|" + "---|" * len(labels)]
    summary = []
    for label in labels:
        passed = sum(r["checks"][label]["passed"] is True for r in rows)
        flagged = sum(r["checks"][label]["passed"] is False for r in rows)
        summary.append(f"{passed} pass, {flagged} flagged")
    lines.append(f"| of {len(rows)} seeds | " + " | ".join(summary) + " |")
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.check_drift", description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=10, help="seeds 0..N-1 (default 10, issue 19)")
    p.add_argument("--points", type=int, default=1, help="informative points per check (default 1)")
    p.add_argument("--out", type=Path, default=RESULTS, help="results folder")
    args = p.parse_args(argv)
    rows = run(args.seeds, args.points)
    write_json(args.out / "check_drift.json", rows, indent=1)
    (args.out / "check_drift.md").write_text(markdown(rows, args.points), encoding="utf-8")
    print(json.dumps({"results": str(args.out / "check_drift.md")}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
