"""The MuJoCo cell's problems (issue 18): valid campaigns on the physics engine, with ground truth."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mujoco", reason='the mujoco extra is not installed (pip install -e ".[mujoco]")')
pytest.importorskip("ruckig", reason='the mujoco extra is not installed (pip install -e ".[mujoco]")')

from adapters.mujoco_cell import FRAME_PRESETS, MujocoCell
from agent.config import parse_config
from benchmarks.ttt.methods import METHODS, Task
from benchmarks.ttt.problems import (
    SOBOL_NM_SAMPLES,
    all_problems,
    cycle_time_s,
    targets,
    truth_is_current,
)

GROUND_TRUTH = Path(__file__).resolve().parents[2] / "benchmarks" / "results" / "ground_truth.json"
MUJOCO = {"mujoco_stiff": "stiff", "mujoco_soft": "soft"}


@pytest.mark.parametrize(("name", "frame"), MUJOCO.items())
def test_mujoco_problem_is_a_valid_campaign_on_a_mujoco_cell(name: str, frame: str) -> None:
    problems = all_problems()
    problem, paper = problems[name], problems["paper"]
    config = problem.config(0.7, seed=3, budget=5)
    assert config["adapter"] == {"kind": "mujoco", "options": FRAME_PRESETS[frame]}
    assert config["cell"]["path_mm"] == paper.cell["path_mm"]  # the paper's door path
    assert config["cell"]["resonance_hz"] == FRAME_PRESETS[frame]["frame"]["modes"][0]["freq_hz"]
    parsed = parse_config(config, name)
    assert parsed.adapter.kind == "mujoco"
    cell = problem.simulator(seed=3)
    assert isinstance(cell, MujocoCell) and cell.seed == 3
    assert cell.design.freq_hz[0] == pytest.approx(FRAME_PRESETS[frame]["frame"]["modes"][0]["freq_hz"])
    assert problem.expensive and problem.truth_procedure == "sobol-nm"
    assert problem.spec_hash() not in {p.spec_hash() for n, p in problems.items() if n != name}


def test_the_analytic_cycle_time_is_the_mujoco_cells_ruckig_time_law() -> None:
    cell = all_problems()["mujoco_stiff"].simulator()
    X = np.array([[1000.0, 20000.0, 5e5], [2000.0, 50000.0, 2.5e6], [3000.0, 80000.0, 2.5e6]])
    assert cycle_time_s(cell, X) == pytest.approx(cell.true_features_many(X)[0], rel=1e-9)


@pytest.mark.parametrize("name", MUJOCO)
def test_stored_mujoco_ground_truth_is_current_and_feasible(name: str) -> None:
    problem = all_problems()[name]
    entries = json.loads(GROUND_TRUTH.read_text(encoding="utf-8"))[name]
    tds = targets(problem)
    cell = problem.simulator()
    for label in ("hard", "loose"):
        entry = entries[label]
        assert truth_is_current(entry, problem, tds[label]), label
        assert entry["procedure"] == "sobol-nm" and entry["dense_points"] == SOBOL_NM_SAMPLES
        x = [entry["params"][k] for k in ("v", "a", "j")]
        assert np.all(problem.bounds()[0] <= x) and np.all(x <= problem.bounds()[1])
        cycle, vibration = cell.true_features(x)
        assert cycle <= tds[label] and cycle == pytest.approx(entry["cycle_time_s"], rel=1e-9)
        assert vibration == pytest.approx(entry["vibration"], rel=1e-6)
        # The polish never loses to the Sobol points it starts from.
        assert entry["vibration"] <= entry["dense_best"]["vibration"]
    assert entries["loose"]["vibration"] <= entries["hard"]["vibration"]  # a looser Td never costs


def test_an_ask_tell_method_runs_on_the_mujoco_cell() -> None:
    problem = all_problems()["mujoco_soft"]
    td = targets(problem)["loose"]
    trace = METHODS["random"].run(Task(problem, "loose", td, "random", 0, 2))
    assert len(trace["trials"]) == len(trace["recs"]) == len(trace["rec_truth"]) == 2
    for row, rec, truth in zip(trace["trials"], trace["recs"], trace["rec_truth"], strict=True):
        assert np.isfinite(row[3]) and row[4] > 0
        if rec is not None:  # the best feasible so far, scored on the noise-free cell
            assert truth == pytest.approx(list(problem.simulator().true_features(rec)))
