"""Speed and behaviour of the simulated cells (issues 3, 18): prints tables, writes a Markdown copy.

Run from the repository root::

    .venv/bin/python benchmarks/bench_simulator.py            # -> benchmarks/results/simulator.md

Speed: median wall time of one repeat, of one 4-repeat trial (Case B, the slowest and the
fastest point of the docs/method.md §8 grid) and of one noise-free evaluation
(:meth:`SimulatedCell.true_features`) over the whole 315-point grid. Behaviour: the checks of
``tests/adapters/test_simulated.py`` as numbers (docs/method.md §2–4, §8).

The physics-engine cell (:class:`adapters.mujoco_cell.MujocoCell`, needs the mujoco extra)
beside it: the same trials with their simulated time and real-time factor (issue 18 asks for
at least 10×: a 4-repeat trial of ~6 s windows in <= 2.4 s on 2 cores), and the checks of
``tests/adapters/test_mujoco_cell.py`` as numbers, for the default frame and the two presets.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from collections.abc import Callable
from importlib.metadata import version
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

from adapters import MotionParams
from adapters.mujoco_cell import FRAME_PRESETS, MujocoCell, measure_mode
from adapters.simulated import SimulatedCell
from objectives import features
from objectives.path import pick_place_cycle

RESULTS = Path(__file__).resolve().parent / "results" / "simulator.md"
CASE_B = MotionParams(2000.0, 50000.0, 2.5e6)
SLOWEST = MotionParams(1000.0, 20000.0, 5e5)
FASTEST = MotionParams(3000.0, 80000.0, 2.5e6)
# Ours: timing runs per measurement (median reported); fewer for the physics engine.
RUNS = 20
MUJOCO_RUNS = 5


def grid() -> np.ndarray:
    """The docs/method.md §8 grid, shape (315, 3) of (v mm/s, a mm/s², j mm/s³)."""
    v = np.arange(1000.0, 3001.0, 500.0)
    a = np.arange(20000.0, 80001.0, 10000.0)
    j = np.arange(5e5, 2.5e6 + 1.0, 2.5e5)
    return np.array(np.meshgrid(v, a, j, indexing="ij")).reshape(3, -1).T


def median_ms(func: Callable[[], object], runs: int = RUNS) -> tuple[float, float]:
    """Median wall and CPU time of ``func()`` over ``runs`` calls after one warm-up, ms."""
    func()
    wall, cpu = [], []
    for _ in range(runs):
        start, start_cpu = time.perf_counter(), time.process_time()
        func()
        wall.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    return 1e3 * statistics.median(wall), 1e3 * statistics.median(cpu)


def speed_rows(cell: SimulatedCell) -> list[tuple[str, ...]]:
    """``(what, wall ms, CPU ms)`` rows of the speed table."""
    cases = [("1 repeat, Case B (2000, 50000, 2.5e6)", CASE_B, 1),
             ("4-repeat trial, Case B", CASE_B, 4),
             ("4-repeat trial, slowest grid point", SLOWEST, 4),
             ("4-repeat trial, fastest grid point", FASTEST, 4)]
    rows = []
    for name, params, repeats in cases:
        wall, cpu = median_ms(lambda p=params, n=repeats: cell.run_trial(p, repeats=n))
        rows.append((name, f"{wall:.1f}", f"{cpu:.1f}"))
    points = grid()
    start, start_cpu = time.perf_counter(), time.process_time()
    cell.true_features_many(points)
    wall, cpu = time.perf_counter() - start, time.process_time() - start_cpu
    rows.append(("noise-free evaluation (mean over the 315-point grid)",
                 f"{1e3 * wall / len(points):.2f}", f"{1e3 * cpu / len(points):.2f}"))
    rows.append(("noise-free 315-point grid, total", f"{1e3 * wall:.0f}", f"{1e3 * cpu:.0f}"))
    return rows


def behaviour_rows(cell: SimulatedCell) -> list[tuple[str, str]]:
    """``(check, value)`` rows: the grid trend and spread, the FRF peak, ringing, saturation."""
    cycle, vib = cell.true_features_many(grid())
    spread = max(vib[m].max() / vib[m].min() for m in (np.abs(cycle - c) <= 0.02 * c for c in cycle))
    recs = []
    for params in (CASE_B, FASTEST, SLOWEST, MotionParams(1500.0, 40000.0, 5e5),
                   MotionParams(2500.0, 60000.0, 1e6)):
        recs += cell.run_trial(params, repeats=2)
    n = min(r.robot_acc.size for r in recs)
    peak = features.find_resonance(features.frequency_response(
        [r.robot_acc[:n] for r in recs], [r.frame_acc[:n] for r in recs], recs[0].fs))
    rec = cell.run_trial(CASE_B, repeats=1)[0]
    t, stop = np.arange(rec.frame_acc.size) / rec.fs, rec.meta["motion_stop_s"]
    frame = np.abs(rec.frame_acc - np.median(rec.frame_acc))
    ring = frame[(t >= stop + 2.0) & (t < stop + 2.5)].max() / frame[(t >= stop) & (t < stop + 0.5)].max()
    measured = [features.estimate_cycle_time_s(r.robot_acc, r.fs, r.n_cycles) for r in recs]
    cycle_err = max(abs(m / r.meta["cycle_time_true_s"] - 1.0) for m, r in zip(measured, recs, strict=True))
    saturated = cell.run_trial(FASTEST, repeats=1)[0].meta["saturated"]
    main = cell.options.frame.modes[0]
    return [
        ("grid cycle time range, s", f"{cycle.min():.3f} – {cycle.max():.3f}"),
        ("grid vibration range (noise-free), m/s²", f"{vib.min():.2f} – {vib.max():.2f}"),
        ("Spearman(cycle time, vibration) over the grid", f"{spearmanr(cycle, vib).statistic:.2f}"),
        ("largest vibration ratio at equal cycle time (±2 %)", f"{spread:.2f}×"),
        (f"FRF H1 peak (configured {main.freq_hz} Hz, ζ = {main.damping})",
         f"{peak.freq_hz:.3f} Hz, ζ ≈ {peak.damping_ratio:.3f}"),
        ("frame amplitude 2 s after the stop / at the stop", f"{ring:.2f}"),
        ("worst cycle-time error of objectives.features, 10 repeats", f"{100 * cycle_err:.2f} %"),
        ("fastest grid point at 16 g: saturation flags", str(saturated)),
    ]


def mujoco_speed_rows(cell: MujocoCell) -> list[tuple[str, ...]]:
    """``(what, simulated s, wall ms, CPU ms, × real time by wall and by CPU)`` rows for the
    MuJoCo cell; on a loaded machine the CPU column is the cell's own speed."""
    cases = [("1 repeat, Case B (2000, 50000, 2.5e6)", CASE_B, 1),
             ("4-repeat trial, Case B", CASE_B, 4),
             ("4-repeat trial, slowest grid point", SLOWEST, 4),
             ("4-repeat trial, fastest grid point", FASTEST, 4)]
    rows = []
    for name, params, repeats in cases:
        simulated_s = repeats * cell.window_s(cell.reference(params).period_s)
        wall, cpu = median_ms(lambda p=params, n=repeats: cell.run_trial(p, repeats=n), MUJOCO_RUNS)
        rows.append((name, f"{simulated_s:.1f}", f"{wall:.0f}", f"{cpu:.0f}",
                     f"{1e3 * simulated_s / wall:.0f}×", f"{1e3 * simulated_s / cpu:.0f}×"))
    ref = cell.reference(CASE_B)
    simulated_s = cell.n_cycles * ref.period_s + cell.options.ringing_s
    wall, cpu = median_ms(lambda: cell.true_features(CASE_B), MUJOCO_RUNS)
    rows.append(("noise-free evaluation (true_features), Case B", f"{simulated_s:.1f}", f"{wall:.0f}",
                 f"{cpu:.0f}", f"{1e3 * simulated_s / wall:.0f}×", f"{1e3 * simulated_s / cpu:.0f}×"))
    return rows


def mujoco_behaviour_rows(cell: MujocoCell) -> list[tuple[str, str]]:
    """``(check, value)`` rows: modes measured back, cycle time, following error, vibration."""
    rows = []
    coarse = grid()[::5]  # every 5th point of the 315-point grid: 63 points spread over v, a and j
    for name in (None, *FRAME_PRESETS):
        frame = cell if name is None else MujocoCell(FRAME_PRESETS[name])
        shapes, mass = frame.design.shapes, frame.design.mass_matrix
        label = f"frame {name or 'default'}"
        for k, mode in enumerate(frame.options.frame.modes):
            t, q, _ = frame.ring_down(1e-3 * shapes[:, k], duration_s=4.0)
            freq, zeta = measure_mode(t[1:], q[1:] @ (mass @ shapes[:, k]))
            rows.append((f"{label}, mode {k}: configured {mode.freq_hz} Hz, ζ = {mode.damping}",
                         f"{freq:.2f} Hz, ζ = {zeta:.4f}"))
        start = time.perf_counter()
        cycle, vib = frame.true_features_many(coarse)
        wall = time.perf_counter() - start
        spread = max(vib[m].max() / vib[m].min() for m in (np.abs(cycle - c) <= 0.02 * c for c in cycle))
        rows.append((f"{label}, {len(coarse)} grid points (noise-free, {wall:.0f} s): vibration range, "
                     "Spearman(T, A), largest ratio at equal T (±2 %)",
                     f"{vib.min():.2f} – {vib.max():.2f} m/s², {spearmanr(cycle, vib).statistic:.2f}, "
                     f"{spread:.2f}×"))
    errors, following = [], []
    for params in (CASE_B, FASTEST, SLOWEST):
        recs = cell.run_trial(params, repeats=2)
        law = pick_place_cycle(cell.path, params.v, params.a, params.j, cell.dwell_s).period_s
        errors += [abs(features.estimate_cycle_time_s(r.robot_acc, r.fs, r.n_cycles) / law - 1) for r in recs]
        following.append(max(r.meta["max_following_error_deg"] for r in recs))
    truth = [cell.true_features(p)[1] for p in (CASE_B, FASTEST, SLOWEST)]
    saturated = cell.run_trial(FASTEST, repeats=1)[0].meta["saturated"]
    rows += [
        ("worst cycle-time error vs the time law (objectives), 6 repeats", f"{100 * max(errors):.3f} %"),
        ("largest following error, Case B / fastest / slowest, deg",
         " / ".join(f"{x:.2f}" for x in following)),
        ("vibration (noise-free), Case B / fastest / slowest, m/s²", " / ".join(f"{x:.2f}" for x in truth)),
        ("fastest grid point at 16 g: saturation flags", str(saturated)),
    ]
    return rows


def table(title: str, header: tuple[str, ...], rows: list[tuple[str, ...]]) -> str:
    """A Markdown table with a heading; every column after the first is right-aligned."""
    lines = [f"## {title}", "", "| " + " | ".join(header) + " |",
             "| --- |" + " ---: |" * (len(header) - 1)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=RESULTS, help="Markdown file to write")
    args = parser.parse_args()
    cell = SimulatedCell(seed=0)
    mujoco_cell = MujocoCell(seed=0)
    text = "\n".join([
        "# Simulated cell: speed and behaviour",
        "",
        f"Default options (the paper's cell), seed 0. Python {platform.python_version()}, "
        f"numpy {np.__version__}, {platform.machine()}, {platform.processor() or 'cpu'}; "
        f"median of {RUNS} runs; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs "
        "(other jobs slow the timings). Written by `benchmarks/bench_simulator.py`.",
        "",
        table("Speed", ("what", "wall ms", "CPU ms"), speed_rows(cell)),
        table("Behaviour", ("check", "value"), behaviour_rows(cell)),
        "# Physics-engine cell (MuJoCo + Ruckig): speed and behaviour",
        "",
        f"Default options (configs/mujoco.toml), seed 0; mujoco {version('mujoco')}, ruckig "
        f"{version('ruckig')}; median of {MUJOCO_RUNS} runs, one thread. "
        "Simulated time counts every repeat's whole window.",
        "",
        table("Speed", ("what", "simulated s", "wall ms", "CPU ms", "× real time", "× real time (CPU)"),
              mujoco_speed_rows(mujoco_cell)),
        table("Behaviour", ("check", "value"), mujoco_behaviour_rows(mujoco_cell)),
    ])
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
