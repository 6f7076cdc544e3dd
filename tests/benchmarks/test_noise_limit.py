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
