"""Benchmark problems: the cells outside the prior's model class are scored on what really runs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from agent.config import parse_config
from benchmarks.ttt.problems import all_problems, cycle_time_s, targets, truth_is_current
from objectives.path import DoorPath, pick_place_cycle

GROUND_TRUTH = Path(__file__).resolve().parents[2] / "benchmarks" / "results" / "ground_truth.json"
OUTSIDE = ("mismatch_stroke", "mismatch_dwell_blend", "coupled_rocking", "nonlinear_frame",
           "servo_lag_filter", "noisy_outliers")


def test_every_problem_is_a_valid_campaign_with_its_own_cell():
    problems = all_problems()
    assert set(OUTSIDE) < set(problems)
    for name, problem in problems.items():
        parse_config(problem.config(0.7, seed=0, budget=5), name)
        problem.simulator(seed=1).close()
    assert len({p.spec_hash() for p in problems.values()}) == len(problems)


def test_the_campaign_is_told_the_default_cell_while_the_simulator_runs_another():
    problems = all_problems()
    configured = DoorPath(problems["paper"].cell["path_mm"], problems["paper"].cell["blend_radius_mm"])
    stroke = problems["mismatch_stroke"]
    assert stroke.cell == problems["paper"].cell
    assert "executed" not in stroke.config(0.7, seed=0, budget=5)["cell"]
    assert stroke.simulator().path.length_mm == pytest.approx(520.0)
    assert configured.length_mm == pytest.approx(457.08, abs=0.01)


def test_td_targets_come_from_the_executed_cycle_time_law():
    problem = all_problems()["mismatch_dwell_blend"]
    cell = problem.simulator()
    assert cell.dwell_s == 0.10 and cell.path.blend_radius_mm == 30.0
    X = np.array([[2000.0, 50000.0, 2.5e6], [1000.0, 20000.0, 5e5]])
    configured = [pick_place_cycle(DoorPath(problem.cell["path_mm"], 50.0), *x, 0.05).period_s for x in X]
    executed = cycle_time_s(cell, X)
    assert np.all(executed - configured > 2 * 0.05)  # longer dwell, and a longer path
    assert executed == pytest.approx([cell.true_features(x)[0] for x in X])
    assert targets(problem)["hard"] > targets(all_problems()["paper"])["hard"] + 0.1


def test_the_stored_ground_truth_is_current_for_every_problem_and_td():
    truth = json.loads(GROUND_TRUTH.read_text(encoding="utf-8"))
    for name, problem in all_problems().items():
        tds = targets(problem)
        for label in ("hard", "loose"):
            assert truth_is_current(truth.get(name, {}).get(label), problem, tds[label]), (name, label)
