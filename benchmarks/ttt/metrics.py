"""Scoring each run against the ground truth, the per-cell summary and the Markdown report.

The figure of merit (issue 7): a method's own recommendation after ``n`` trials, re-evaluated
on the noise-free simulator. It counts only if it truly meets Td (``T <= Td``); then its
score is the relative excess of its vibration over the true optimum, ``(A − A*)/A*``. A
recommendation that misses Td, or no recommendation at all (no trial met Td yet), scores
``inf``.

* ``trials to 5 %`` (*first*): the least ``n`` whose recommendation is within
  :data:`TARGET` of the optimum; ``budget + 1`` when it never is ("not reached": counted as
  budget + 1 in the median and the quartiles, shown as ``>budget``).
* ``trials to 5 %`` (*stays*): the least ``n`` from which every later recommendation, to the
  budget, is within the target (a method that reaches it by luck and then switches to a worse
  point does not count until it comes back for good).
* ``excess after n``: the score of the recommendation after ``n`` trials, n = 10, 20, 30 (the
  grid has a recommendation only after its 316th trial; its ``after 30`` column shows that one).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

TARGET = 0.05  # issue 7: within 5 % of the optimum's vibration
CHECKPOINTS = (10, 20, 30)
_INF = 1e12  # stands for inf inside quantiles


def excess_curve(trace: Mapping[str, Any], optimum: float, td_s: float) -> list[float | None]:
    """Relative excess after each trial; ``inf`` infeasible or none, ``None`` by design (grid)."""
    out: list[float | None] = []
    for rec, truth in zip(trace["recs"], trace["rec_truth"], strict=True):
        if rec is None:
            out.append(None if trace.get("kinds") and "grid" in trace["kinds"] else math.inf)
        elif truth[0] <= td_s:
            out.append((truth[1] - optimum) / optimum)
        else:
            out.append(math.inf)
    return out


def score(trace: Mapping[str, Any], optimum: float, td_s: float) -> dict[str, Any]:
    """The numbers of one run (see the module docstring)."""
    curve = excess_curve(trace, optimum, td_s)
    n_total = len(curve)
    within = [e is not None and e <= TARGET for e in curve]
    first = next((n + 1 for n, ok in enumerate(within) if ok), n_total + 1)
    stays = n_total + 1
    for n in range(n_total, 0, -1):
        if not within[n - 1]:
            break
        stays = n
    at: dict[str, float | None] = {}
    for n in CHECKPOINTS:
        value = curve[n - 1] if n <= n_total else None
        if value is None and n == CHECKPOINTS[-1] and n_total > n:  # the grid: its final one
            value = curve[-1]
        at[str(n)] = value
    proposals = trace.get("propose_s") or []
    return {
        "trials": n_total,
        "first_within": first,
        "stays_within": stays,
        "excess_at": at,
        "final_excess": curve[-1],
        "curve": curve,
        "propose_s_mean": float(np.mean(proposals)) if proposals else None,
        "ga_s": trace.get("ga_s"),
        "fit_s": trace.get("fit_s"),
        "wall_s": trace.get("wall_s"),
    }


def _quartiles(values: Sequence[float]) -> tuple[float, float, float]:
    x = np.array([_INF if math.isinf(v) else v for v in values], dtype=float)
    q = np.quantile(x, [0.25, 0.5, 0.75])
    return tuple(math.inf if v >= _INF / 2 else float(v) for v in q)  # type: ignore[return-value]


def summarize(scores: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Median and quartiles over the seeds of one (problem, Td, method)."""
    out: dict[str, Any] = {"seeds": len(scores), "budget": max(s["trials"] for s in scores)}
    for key in ("first_within", "stays_within"):
        values = [float(s[key]) for s in scores]
        out[key] = dict(zip(("q25", "median", "q75"), _quartiles(values), strict=True))
        out[key]["reached"] = sum(v <= s["trials"] for v, s in zip(values, scores, strict=True))
    out["excess_at"] = {}
    for n in map(str, CHECKPOINTS):
        values = [s["excess_at"][n] for s in scores]
        if any(v is None for v in values):
            out["excess_at"][n] = None
        else:
            out["excess_at"][n] = dict(zip(("q25", "median", "q75"), _quartiles(values), strict=True))
    for key in ("propose_s_mean", "ga_s", "fit_s", "wall_s"):
        values = [s[key] for s in scores if s.get(key) is not None]
        out[key] = float(np.median(values)) if values else None
    return out


# ------------------------------------------------------------------ formatting


def _n(value: float, budget: int) -> str:
    return f">{budget}" if value > budget else f"{value:g}"


def fmt_trials(cell: Mapping[str, Any], budget: int) -> str:
    """``median [q25–q75] (reached/seeds)``."""
    return (f"{_n(cell['median'], budget)} [{_n(cell['q25'], budget)}–{_n(cell['q75'], budget)}]")


def _pct(value: float) -> str:
    if math.isinf(value):
        return "infeas."
    return f"{100 * value:.1f}"


def fmt_excess(cell: Mapping[str, Any] | None) -> str:
    """``median [q25–q75]`` in percent; ``infeas.`` for infeasible / no recommendation."""
    if cell is None:
        return "—"
    return f"{_pct(cell['median'])} [{_pct(cell['q25'])}–{_pct(cell['q75'])}]"


def _s(value: float | None, digits: int = 2) -> str:
    return "—" if value is None else f"{value:.{digits}f}"


def method_table(rows: Iterable[tuple[str, Mapping[str, Any]]]) -> list[str]:
    """The Markdown table of one (problem, Td): one row per method."""
    lines = ["| method | seeds | trials to 5 % (first) | reached | trials to 5 % (stays) "
             "| excess % @10 | excess % @20 | excess % @30 (grid: @316) | s/proposal | GA s |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for name, summ in rows:
        b = summ["budget"]
        ex = summ["excess_at"]
        lines.append(
            f"| {name} | {summ['seeds']} | {fmt_trials(summ['first_within'], b)} "
            f"| {summ['first_within']['reached']}/{summ['seeds']} "
            f"| {fmt_trials(summ['stays_within'], b)} | {fmt_excess(ex['10'])} | {fmt_excess(ex['20'])} "
            f"| {fmt_excess(ex['30'])} | {_s(summ['propose_s_mean'], 3)} | {_s(summ['ga_s'])} |")
    return lines


def overview_table(cells: Mapping[tuple[str, str], Mapping[str, Mapping[str, Any]]],
                   methods: Sequence[str]) -> list[str]:
    """Median trials to 5 % (first), problems × methods."""
    lines = ["| problem / Td | " + " | ".join(methods) + " |",
             "|---|" + "---|" * len(methods)]
    for (problem, td), by_method in cells.items():
        row = []
        for m in methods:
            summ = by_method.get(m)
            row.append("—" if summ is None else
                       f"{_n(summ['first_within']['median'], summ['budget'])} ({summ['seeds']})")
        lines.append(f"| {problem} / {td} | " + " | ".join(row) + " |")
    return lines


def goal_check(cells: Mapping[tuple[str, str], Mapping[str, Mapping[str, Any]]], method: str,
               rivals: Sequence[str], goal: float = 15.0) -> list[str]:
    """Issue 7's goal for ``method``: median trials to 5 % <= ``goal`` everywhere, ahead of rivals."""
    lines = []
    met_all = True
    for (problem, td), by_method in cells.items():
        mine = by_method.get(method)
        if mine is None:
            continue
        m = mine["first_within"]["median"]
        parts = [f"{method} {_n(m, mine['budget'])}"]
        ok = m <= goal
        for rival in rivals:
            other = by_method.get(rival)
            if other is None:
                continue
            o = other["first_within"]["median"]
            parts.append(f"{rival} {_n(o, other['budget'])}")
            ok = ok and m < o
        met_all = met_all and ok
        lines.append(f"* {problem} / {td}: {', '.join(parts)} → {'met' if ok else 'NOT met'}")
    verdict = "met on every problem" if met_all and lines else "NOT met"
    return [f"Goal (median trials to 5 % <= {goal:g} and ahead of {', '.join(rivals)}): "
            f"**{verdict}**", "", *lines]
