"""The issue-19 benchmarks' tables, from hand-made results (the runs themselves take hours)."""

from __future__ import annotations

from benchmarks import check_drift, transfer
from benchmarks.ttt.problems import all_problems, sister


def test_sister_scales_the_frame_mode_by_mode_and_keeps_the_config():
    paper = all_problems()["paper"]
    moved = sister(paper, "m", "d", freq_scale=(1.1,), damping_scale=(1.0, 2.0), gain_scale=1.5)
    modes = moved.options["frame"]["modes"]
    assert modes[0]["freq_hz"] == 7.6 * 1.1 and modes[1]["freq_hz"] == 21.0
    assert modes[1]["damping"] == 0.03 * 2.0 and modes[0]["gain"] == 0.01 * 1.5
    assert moved.cell == paper.cell and moved.search == paper.search
    assert moved.spec_hash() != paper.spec_hash()


def _check(passed: bool, outside: float) -> dict:
    comparison = {"quantity": "vibration", "inside": outside == 0, "outside": outside, "predicted": 1.0}
    return {"passed": passed, "comparisons": [comparison]}


def test_check_drift_table_counts_passes_and_flags():
    rows = [{"seed": 0, "checks": {"unchanged": _check(True, 0.0), "mode +10 %": _check(False, 0.5),
                                   "mode −10 %": _check(False, -0.2)}}]
    text = check_drift.markdown(rows, extra_points=1)
    assert "| 0 | pass (—) | FLAG (+50.0 % A) | FLAG (-20.0 % A) |" in text
    assert "| of 1 seeds | 1 pass, 0 flagged | 0 pass, 1 flagged | 0 pass, 1 flagged |" in text


def test_transfer_table_says_whether_the_goal_is_met_and_how_many_seeds_are_missing():
    rows = [{"target": "sister_up", "relation": "sister", "method": "qf-from-paper", "td_s": 0.615,
             "optimum": 2.0, "transfer": [1, 2, 11], "fresh": [5, 9, 5]},
            {"target": "paper", "relation": "unrelated", "method": "qf-from-stiff_short", "td_s": 0.615,
             "optimum": 2.0, "transfer": [3, 6], "fresh": [4, 5]}]
    text = transfer.markdown(rows, seeds=3)
    assert "| sister_up (Td 0.615 s) | paper (sister) | 1, 2, >10 | 5, 9, 5 | 2 | 5 |" in text
    assert "sister_up from paper: NOT met (transfer worse than fresh on 1 of 3 seeds)" in text
    assert "paper from stiff_short: NOT met (transfer worse than fresh on 1 of 2 seeds)" in text
    assert "**3 seeds only**" in text


def test_transfer_runs_every_case_and_its_fresh_baseline_seed_by_seed():
    runs = transfer.tasks(2)
    expected = {(t, m) for t, m, _ in transfer.CASES} | {(t, transfer.FRESH) for t, _, _ in transfer.CASES}
    assert [t.seed for t in runs] == [0] * len(expected) + [1] * len(expected)
    assert {(t.problem.name, t.method) for t in runs[:len(expected)]} == expected
