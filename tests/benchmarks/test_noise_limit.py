"""benchmarks.noise_limit: the noise's bias of the vibration index, predicted from noise-free trials."""

from __future__ import annotations

import json

import numpy as np
import pytest

from adapters import MotionParams
from agent.measure import trial_features
from benchmarks import noise_limit
from benchmarks.ttt.problems import all_problems


def test_the_frame_imus_noise_model_predicts_the_noisy_cells_index() -> None:
    """At the noisy cell's optimum (loose Td), where the noise's bias is largest: the index its
    noise model predicts from a noise-free trial is what the noisy cell measures (within 5 %),
    the formula from the noise's RMS that prediction (1 %), and the noise-free trial's own index
    the true vibration (2 %)."""
    problem = all_problems()["noisy_outliers"]
    cell, clean = problem.simulator(seed=noise_limit.CELL_SEED), noise_limit.noise_free_cell(problem)
    assert clean.options.frame_imu.noise_ug_rthz == 0.0 and clean.options.outliers.probability == 0.0
    assert cell.options.frame_imu.noise_ug_rthz > 0.0  # the cell itself keeps its noise
    optimum = json.loads((noise_limit.RESULTS / "ground_truth.json").read_text())["noisy_outliers"]["loose"]
    x = [optimum["params"][k] for k in noise_limit.INPUTS]
    predicted, formula, free = noise_limit.noise_predicted_index(cell, clean, x, np.random.default_rng(0))
    measured = np.median([trial_features(cell.run_trial(MotionParams(*x), repeats=4)).mean["vibration"]
                          for _ in range(3)])
    assert free < 0.85 * predicted  # the bias: more than 15 % of the index here
    assert predicted == pytest.approx(measured, rel=0.05)
    assert formula == pytest.approx(predicted, rel=0.01)  # the expected peak, without drawing
    assert free == pytest.approx(cell.true_features(x)[1], rel=0.02)


def _cached_run(cache, problem: str, td: str, method: str, seed: int, x: list[float]) -> None:
    folder = cache / problem / td / method
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"b20-s{seed}.json").write_text(json.dumps({"spec": {"seed": seed}, "trace": {"recs": [x]}}))


def test_each_method_s_recommendations_come_from_the_first_cache_that_holds_them(tmp_path) -> None:
    first, second = tmp_path / "a", tmp_path / "b"
    _cached_run(first, "paper", "hard", "qf-physics", 1, [2000.0, 40000.0, 1e6])
    _cached_run(first, "paper", "hard", "qf-physics", 0, [2100.0, 40000.0, 1e6])
    _cached_run(second, "paper", "hard", "qf-physics", 0, [1.0, 2.0, 3.0])  # shadowed by the first
    _cached_run(second, "paper", "hard", "qf-fused", 0, [2200.0, 50000.0, 2e6])
    assert noise_limit.final_recommendations([first, second], "paper", "hard", "qf-physics") == [
        (0, [2100.0, 40000.0, 1e6]), (1, [2000.0, 40000.0, 1e6])]
    assert noise_limit.final_recommendations([first, second], "paper", "hard", "qf-fused") == [
        (0, [2200.0, 50000.0, 2e6])]
    with pytest.raises(ValueError, match="no cached runs of grid on paper/hard"):
        noise_limit.final_recommendations([first, second], "paper", "hard", "grid")


def test_two_methods_measured_beside_the_optimum_with_one_trial_s_spread(tmp_path) -> None:
    optimum = json.loads((noise_limit.RESULTS / "ground_truth.json").read_text())["paper"]["hard"]
    x = [optimum["params"][k] for k in noise_limit.INPUTS]
    _cached_run(tmp_path, "paper", "hard", "qf-physics", 0, x)
    _cached_run(tmp_path, "paper", "hard", "qf-fused", 0, [x[0] - 300.0, x[1], x[2]])
    out = tmp_path / "out.md"
    argv = ["--problem", "paper", "--td", "hard", "--methods", "qf-physics", "qf-fused",
            "--cache", str(tmp_path), "--trials", "3", "--out", str(out)]
    assert noise_limit.main(argv) == 0
    rows = {r["point"]: r for r in json.loads(out.with_suffix(".json").read_text())["hard"]}
    assert set(rows) == {"true optimum", "qf-physics seed 0", "qf-fused seed 0"}
    assert all(r["trial_sd"] > 0 for r in rows.values())  # three noisy trials differ
    assert rows["qf-physics seed 0"]["excess"] == pytest.approx(0.0, abs=1e-12)  # the optimum itself
    assert rows["qf-fused seed 0"]["excess"] > 0.05
    text = out.read_text()
    assert "--methods qf-physics qf-fused" in text and "one trial's sd" in text
    assert "qf-fused: median true excess" in text and "qf-physics: median true excess" in text
