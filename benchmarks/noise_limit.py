"""How close can a campaign get to the noise-free optimum when it measures through heavy noise? (issue 13)

Run from the repository root::

    nice .venv/bin/python -m benchmarks.noise_limit            # ≈ 1 min
    nice .venv/bin/python -m benchmarks.noise_limit --problem noisy_outliers --trials 8
    nice .venv/bin/python -m benchmarks.noise_limit --problem coupled_rocking --td hard \
        --methods qf-physics qf-fused --cache benchmarks/results/cache_speed_warm \
        --cache benchmarks/results/cache_plain_intel --trials 12 --out /tmp/rocking.md

The vibration index is the peak ``|frame acceleration|`` of a window (docs/method.md §4). Under
sensor noise the peak of ``signal + noise`` exceeds the signal's, by more where many samples
come close to the peak (a flat steady state) than where one transient sets it. The bias thus
moves from one ``(v, a, j)`` to another, and the optimum of the *measured* index is not the
optimum of the noise-free one that the benchmark scores against.

Per Td of the problem, this measures (median of ``--trials`` trials of 4 repeats on the simulated
cell, seed 11, and one trial's standard deviation) the true optimum and the final recommendations
of the campaigns of ``--methods`` (default: the default's, ``qf-physics``) found in the benchmark
caches (``--cache``, repeatable: ``<cache>/<problem>/<td>/<method>/``, each method from the first
cache that holds it), and ranks them by the measured index. Where a recommendation several per
cent above the true optimum measures lower than the optimum itself, no method that minimises the
measured index can be expected within that distance, and two methods' recommendations within it
cannot be told apart by measuring them. Results: ``benchmarks/results/noise_limit.md`` (the noisy
cell); ``noise_limit_rocking_hard.md`` and ``noise_limit_servo_hard.md`` (the default against the
plain surrogate at the two cells' hard Td, where the default ends above it after 20 trials on this
CPU's draw; their commands are in the files).

Whether the bias could be told apart from the frame's own vibration: each point is also
recorded by the same cell without sensor noise and outliers, and the frame IMU's noise (the
cell's own model: white at the internal rate through the chip's low-pass, read at the output
rate, :func:`adapters.mpu9250.read_axis`) is added to those recordings :data:`NOISE_DRAWS`
times: the mean peak of signal + noise is the index that noise predicts, and the measured
index times noise-free over predicted is the measurement with that bias divided out. An
oracle check (the noise level and the noise-free waveform are the simulator's), not a method.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray

from adapters import MotionParams
from adapters.mpu9250 import read_axis
from adapters.simulated import SimulatedCell
from agent.measure import trial_features
from benchmarks.ttt.problems import Problem, all_problems
from objectives.features import expected_vibration_index

RESULTS = Path(__file__).resolve().parent / "results"
INPUTS = ("v", "a", "j")
TDS = ("hard", "loose")
# Ours: the simulated cell's seed for these measurements (not one of the campaigns' 0–9).
CELL_SEED = 11
# Ours: noise draws added to each noise-free recording for the index the noise predicts.
NOISE_DRAWS = 100
# Ours: samples of the noise alone whose RMS the formula is given.
NOISE_RMS_SAMPLES = 100_000


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problem", default="noisy_outliers")
    parser.add_argument("--trials", type=int, default=8, help="trials (4 repeats each) per point")
    parser.add_argument("--td", choices=TDS, nargs="+", default=list(TDS))
    parser.add_argument("--methods", nargs="+", default=["qf-physics"],
                        help="methods whose final recommendations are measured")
    parser.add_argument("--cache", type=Path, action="append",
                        help=f"benchmark cache (repeatable; default {RESULTS / 'cache'})")
    parser.add_argument("--out", type=Path, default=RESULTS / "noise_limit.md")
    args = parser.parse_args(argv)
    args.cache = args.cache or [RESULTS / "cache"]
    return args


def noise_free_cell(problem: Problem) -> SimulatedCell:
    """``problem``'s cell with its IMUs' noise and its outlier repeats off, all else as it is."""
    options = copy.deepcopy(dict(problem.options))
    for imu in ("platform_imu", "frame_imu"):
        options[imu] = {**options.get(imu, {}), "noise_ug_rthz": 0.0}
    options["outliers"] = {**options.get("outliers", {}), "probability": 0.0}
    return cast(SimulatedCell, dataclasses.replace(problem, options=options).simulator(seed=CELL_SEED))


def noise_predicted_index(cell: SimulatedCell, clean: SimulatedCell, x: list[float],
                          rng: np.random.Generator) -> tuple[float, float, float]:
    """The vibration index of ``x`` that ``cell``'s frame IMU noise predicts, by drawing and by
    formula, and the noise-free one: over the repeats of one trial on ``clean`` (``cell``
    without noise), the mean of ``max |s + n − median(s + n)|`` over :data:`NOISE_DRAWS` noise
    series ``n``, :func:`objectives.features.expected_vibration_index` of ``s − median(s)`` at
    the noise's RMS, and ``max |s − median(s)|``, m/s²."""
    o = cell.options
    imu, step = o.frame_imu, round(o.internal_fs_hz / o.fs_hz)
    dlpf = imu.dlpf(o.internal_fs_hz)

    def noise(n_samples: int) -> NDArray[np.float64]:
        t_fine = np.arange(n_samples * step) / o.internal_fs_hz
        return read_axis(np.zeros(t_fine.size), t_fine, np.arange(n_samples) / o.fs_hz, imu,
                         o.internal_fs_hz, dlpf, 0.0, rng)[0]

    rms = float(np.std(noise(NOISE_RMS_SAMPLES)))
    drawn, formula, free = [], [], []
    for rec in clean.run_trial(MotionParams(*x), repeats=4):
        s = rec.frame_acc
        drawn.append(float(np.mean([np.max(np.abs(s + n - np.median(s + n)))
                                    for n in (noise(s.size) for _ in range(NOISE_DRAWS))])))
        formula.append(expected_vibration_index(s - np.median(s), rms))
        free.append(float(np.max(np.abs(s - np.median(s)))))
    return float(np.mean(drawn)), float(np.mean(formula)), float(np.mean(free))


def final_recommendations(caches: Sequence[Path], problem_name: str, td: str, method: str
                          ) -> list[tuple[int, list[float]]]:
    """``(seed, [v, a, j])`` of each cached run of ``method`` on ``problem_name`` at ``td``, from the
    first of ``caches`` that holds that method's runs; ValueError when none does."""
    for cache in caches:
        runs = sorted((cache / problem_name / td / method).glob("b*-s*.json"))
        if runs:
            found = [json.loads(path.read_text()) for path in runs]
            return sorted((run["spec"]["seed"], run["trace"]["recs"][-1]) for run in found)
    raise ValueError(f"no cached runs of {method} on {problem_name}/{td} in {', '.join(map(str, caches))}")


def measure(problem_name: str, caches: Sequence[Path], n_trials: int, tds: Sequence[str] = TDS,
            methods: Sequence[str] = ("qf-physics",)) -> dict[str, list[dict[str, Any]]]:
    """Per Td: the optimum and each cached recommendation of ``methods``, measured and true, by
    measured index, with the index its noise predicts (:func:`noise_predicted_index`)."""
    problem = all_problems()[problem_name]
    cell = problem.simulator(seed=CELL_SEED)
    clean = noise_free_cell(problem)
    rng = np.random.default_rng(CELL_SEED)
    truth = json.loads((RESULTS / "ground_truth.json").read_text())[problem_name]
    out: dict[str, list[dict[str, Any]]] = {}
    for td in tds:
        optimum = truth[td]
        points: list[tuple[str, str | None, list[float]]] = [
            ("true optimum", None, [optimum["params"][k] for k in INPUTS])]
        for method in methods:
            prefix = f"{method} " if len(methods) > 1 else ""
            points += [(f"{prefix}seed {seed}", method, x)
                       for seed, x in final_recommendations(caches, problem_name, td, method)]
        rows = []
        for label, method, x in points:
            measured = [trial_features(cell.run_trial(MotionParams(*x), repeats=4)).mean["vibration"]
                        for _ in range(n_trials)]
            median = float(np.median(measured))
            true_t, true_a = cell.true_features(x)
            predicted, formula, free = noise_predicted_index(cell, clean, x, rng)
            rows.append({"point": label, "method": method, "params": [float(v) for v in x],
                         "measured": median, "true": float(true_a),
                         "trial_sd": float(np.std(measured, ddof=1)) if n_trials > 1 else float("nan"),
                         "excess": float(true_a / optimum["vibration"] - 1), "cycle_time_s": float(true_t),
                         "noise_predicted": predicted, "noise_formula": formula, "noise_free": free,
                         "debiased": median * free / predicted})
        out[td] = sorted(rows, key=lambda r: r["measured"])
    return out


def _ranked_below_optimum(rows: list[dict[str, Any]], key: str) -> tuple[int, float]:
    """How many recommendations read lower than the true optimum by ``key``, and the largest true
    excess among them."""
    ranked = sorted(rows, key=lambda r: r[key])
    below = ranked[: [r["point"] for r in ranked].index("true optimum")]
    return len(below), max((r["excess"] for r in below), default=0.0)


def _per_method(rows: list[dict[str, Any]]) -> list[str]:
    """Per method, where the rows hold several: the median true excess of its recommendations and
    the median of their measured index above the true optimum's."""
    measured_optimum = next(r["measured"] for r in rows if r["method"] is None)
    methods = sorted({r["method"] for r in rows if r["method"] is not None})
    lines = []
    for method in methods if len(methods) > 1 else []:
        own = [r for r in rows if r["method"] == method]
        true = 100 * float(np.median([r["excess"] for r in own]))
        read = 100 * float(np.median([r["measured"] / measured_optimum - 1 for r in own]))
        lines.append(f"{method}: median true excess {true:.2f} %, measured {read:+.2f} % against the "
                     "true optimum's measurement.")
    return lines


def markdown(problem_name: str, n_trials: int, results: dict[str, list[dict[str, Any]]], command: str) -> str:
    lines = [f"# The measured index against the true one: `{problem_name}` (issue 13)", "",
             f"`{command}`. "
             "Points: the true optimum and the campaigns' final recommendations (benchmark cache), "
             f"each measured in {n_trials} trials of 4 repeats on the simulated cell; sorted by the median "
             "measured vibration index. *one trial's sd*: the standard deviation of one trial's index over "
             f"the {n_trials}, relative to the true optimum's vibration. "
             "*excess*: the true vibration above the true optimum's. "
             "*noise predicts*: the index of one noise-free trial of the point with the frame IMU's noise "
             f"model added, mean of {NOISE_DRAWS} draws per repeat; *formula*: the same from the noise's RMS "
             "(objectives.features.expected_vibration_index); *noise-free*: that trial's own index; "
             "*bias divided out*: measured × noise-free / noise predicts (an oracle check: the simulator's "
             "noise level and waveforms).", ""]
    for td, rows in results.items():
        lines += [f"## {td} Td", "",
                  "| point | measured index m/s² | one trial's sd | true m/s² | excess | noise predicts m/s² "
                  "| formula m/s² | noise-free m/s² | bias divided out m/s² |", "|---" * 9 + "|"]
        optimum = next(r["true"] for r in rows if r["point"] == "true optimum")
        lines += [f"| {r['point']} | {r['measured']:.3f} | {100 * r['trial_sd'] / optimum:.2f} % "
                  f"| {r['true']:.3f} | {100 * r['excess']:.2f} % "
                  f"| {r['noise_predicted']:.3f} | {r['noise_formula']:.3f} | {r['noise_free']:.3f} "
                  f"| {r['debiased']:.3f} |"
                  for r in rows]
        n_low, worst = _ranked_below_optimum(rows, "measured")
        lines += ["", f"{n_low} of {len(rows) - 1} recommendations measure lower than the true optimum"
                  + (f"; the worst of them is {100 * worst:.1f} % above it." if n_low else ".")]
        lines += _per_method(rows)
        n_low, worst = _ranked_below_optimum(rows, "debiased")
        lines += [f"With the noise's bias divided out, {n_low} read lower"
                  + (f", the worst of them {100 * worst:.1f} % above it." if n_low else "."), ""]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    results = measure(args.problem, args.cache, args.trials, args.td, args.methods)
    given = sys.argv[1:] if argv is None else list(argv)
    command = " ".join(["nice .venv/bin/python -m benchmarks.noise_limit", *given])
    text = markdown(args.problem, args.trials, results, command)
    args.out.write_text(text)
    args.out.with_suffix(".json").write_text(json.dumps(results, indent=1))
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
