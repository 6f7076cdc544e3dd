"""Benchmark problems: nine simulated cells, two required cycle times each, and ground truth.

A *problem* is a simulated robot–frame–IMU cell (:class:`adapters.simulated.SimulatedCell`):
its door path (stroke), dwell and frame modes. Three are inside the physics prior's model
class (the robot runs the configured ``[cell]`` with the ideal S-curve; a few linear modes
driven by the platform's Y acceleration): ``paper``, ``soft_long``, ``stiff_short``. Six are
outside it (issue 13), each with one thing a real cell does that the prior does not know
(:mod:`adapters.sim_effects`): the campaign's ``[cell]`` is the default door path as the
engineer wrote it, while ``[adapter.options]`` tells the simulator what really happens —
another executed stroke (``mismatch_stroke``), dwell and blend (``mismatch_dwell_blend``), a
rocking mode seen off-centre (``coupled_rocking``), bolted-joint nonlinearity
(``nonlinear_frame``), servo lag and set-point smoothing (``servo_lag_filter``), or heavy
noise and outlier repeats (``noisy_outliers``).

Each is benchmarked at two required cycle times
``Td`` read off its own noise-free landscape (:func:`targets`):

* ``hard``: the 10 % quantile of the cycle time over the search box (only a tenth of the box
  meets Td; the constraint binds hard, near the fastest achievable cycles);
* ``loose``: the median cycle time over the box (half the box meets Td).

Both quantiles come from :data:`TD_SAMPLES` scrambled-Sobol points (seed 0) of the analytic
cycle time (docs/method.md §1) of the *executed* cell (:meth:`SimulatedCell.true_cycle_time_s`: the
executed path and dwell; the profile filters are LTI and keep the period), rounded to the
millisecond.

The ground truth of a (problem, Td) is the constrained optimum of the noise-free simulator
(:meth:`SimulatedCell.true_features`): ``min A(x)`` subject to ``T(x) <= Td`` over the box, by
scipy's differential evolution with the constraint (feasibility rules, several seeds), each
run polished by a bounded Nelder-Mead on the barrier function, cross-checked against the best
feasible point of a dense Sobol sample; the best of all is the optimum (:func:`ground_truth`).
The simulator is the executed cell, so the truth is what the robot really does, not what the
config says. ``nonlinear_frame`` integrates its main mode in time (≈ 15 ms per evaluation
against ≈ 2 ms), so its ground truth takes a few minutes per Td with the same DE settings.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from adapters.simulated import SimulatedCell

ROOT = Path(__file__).resolve().parents[2]
SIM_TOML = ROOT / "configs" / "sim.toml"
INPUTS = ("v", "a", "j")  # mm/s, mm/s², mm/s³
# Ours: scrambled-Sobol points of the box for the Td quantiles and the dense cross-check of DE.
TD_SAMPLES = 4096
# Ours: the two required cycle times, as quantiles of the cycle time over the box.
TD_QUANTILES = {"hard": 0.10, "loose": 0.50}
# Ours: DE settings of the ground truth (3 inputs: 15 x 3 = 45 individuals per generation).
DE_SEEDS = (0, 1, 2)
DE_POPSIZE = 15
DE_MAXITER = 200
# Ours: the optimum "binds" when it lies within this of Td, s.
BINDING_TOL_S = 2e-3
# Ours: bump when the ground-truth procedure changes, so cached optima are recomputed.
GROUND_TRUTH_VERSION = 1


def _door(half_stroke_mm: float) -> list[list[float]]:
    """The paper's door path (100 mm lift and lower) with a horizontal stroke of ``2·half``, mm."""
    h = float(half_stroke_mm)
    return [[0.0, -h, -960.0], [0.0, -h, -860.0], [0.0, h, -860.0], [0.0, h, -960.0]]


def _modes(*modes: tuple[float, float, float]) -> dict[str, Any]:
    """``[adapter.options.frame]`` with the given ``(freq_hz, damping, gain)`` modes."""
    return {"modes": [{"freq_hz": f, "damping": z, "gain": g} for f, z, g in modes]}


def _merged(base: Mapping[str, Any], update: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` with ``update`` merged into it, nested tables key by key (lists replaced)."""
    out = dict(base)
    for key, value in update.items():
        old = out.get(key)
        out[key] = _merged(old, value) if isinstance(old, Mapping) and isinstance(value, Mapping) else value
    return out


@dataclass(frozen=True)
class Problem:
    """One simulated cell of the benchmark.

    Attributes
    ----------
    name : str
        Short identifier (file names, ``--problems``).
    description : str
        One line for the results table.
    search : dict
        ``[search]``: ``{"v": [lo, hi], "a": ..., "j": ...}``, mm/s, mm/s², mm/s³.
    cell : dict
        ``[cell]``: path, blend radius, dwell, cycles, resonance (plain TOML data) — what the
        campaign is told.
    options : dict
        ``[adapter.options]`` of the simulated cell (validated by
        :func:`adapters.simulated.parse_options`); its ``executed`` table, when present, is
        what the robot really runs instead of ``cell`` (the campaign never reads it).
    """

    name: str
    description: str
    search: dict[str, list[float]]
    cell: dict[str, Any]
    options: dict[str, Any] = field(default_factory=dict)

    def config(self, td_s: float, *, seed: int, budget: int, repeats: int = 4,
               overrides: Mapping[str, Mapping[str, Any]] | None = None) -> dict[str, Any]:
        """The campaign config (plain data for :func:`agent.config.parse_config`).

        ``overrides`` is merged table by table, e.g. ``{"campaign": {"acquisition": "constrained"}}``.
        """
        config: dict[str, Any] = {
            "search": {k: list(v) for k, v in self.search.items()},
            "objective": {"cycle_time_max_s": float(td_s)},
            "campaign": {"budget": int(budget), "repeats": int(repeats), "seed": int(seed),
                         "confirm_repeats": int(repeats)},
            "adapter": {"kind": "simulated", "options": json.loads(json.dumps(self.options))},
            "cell": json.loads(json.dumps(self.cell)),
        }
        for table, values in (overrides or {}).items():
            config[table] = {**config.get(table, {}), **values}
        return config

    def simulator(self, seed: int = 0) -> SimulatedCell:
        """The cell as :mod:`adapters.simulated` builds it for a campaign of this ``seed``."""
        from adapters.simulated import from_config

        return from_config(self.config(1.0, seed=seed, budget=1))

    def bounds(self) -> NDArray[np.float64]:
        """The search box, shape (2, 3): ``[[lo_v, lo_a, lo_j], [hi_v, hi_a, hi_j]]``."""
        return np.array([[self.search[k][0] for k in INPUTS], [self.search[k][1] for k in INPUTS]])

    def spec_hash(self) -> str:
        """Short hash of everything that defines the problem (cache keys)."""
        text = json.dumps({"search": self.search, "cell": self.cell, "options": self.options},
                          sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:12]


def _default_problem() -> Problem:
    """The embedded default: ``configs/sim.toml``'s box, cell and simulator options."""
    data = tomllib.loads(SIM_TOML.read_text(encoding="utf-8"))
    return Problem(
        name="paper",
        description="configs/sim.toml: paper's cell, 300 mm stroke, 7.6 Hz ζ=0.02 + 21 Hz",
        search={k: list(map(float, data["search"][k])) for k in INPUTS},
        cell=dict(data["cell"]),
        options=dict(data["adapter"].get("options", {})),
    )


def _variant(name: str, description: str, half_stroke_mm: float, resonance_hz: float,
             *modes: tuple[float, float, float]) -> Problem:
    """A cell like the default with another stroke and other frame modes."""
    base = _default_problem()
    cell = {**base.cell, "path_mm": _door(half_stroke_mm), "resonance_hz": resonance_hz}
    cell.pop("resonance_band_hz", None)
    options = {**base.options, "frame": {**base.options.get("frame", {}), **_modes(*modes)}}
    return Problem(name, description, base.search, cell, options)


def _outside(name: str, description: str, options: Mapping[str, Any],
             cell: Mapping[str, Any] | None = None) -> Problem:
    """A cell outside the prior's model class: the default config, ``options`` merged into the
    simulator's (``cell`` into ``[cell]``: what the engineer measured and wrote)."""
    base = _default_problem()
    return Problem(name, description, base.search, {**base.cell, **(cell or {})},
                   _merged(base.options, options))


# Ours: the rocking cell's frame. The robot hangs 1.8 m above the floor, about which the frame's
# second mode rocks (φ_Y = 0.47 at the platform, 1.33 at the sensor 0.6 m above the mount).
_ROCKING_FRAME = {
    "modes": [{"freq_hz": 7.6, "damping": 0.02, "gain": 0.008},
              {"freq_hz": 10.5, "damping": 0.025, "gain": 0.008, "pivot_mm": [0.0, -1800.0]}],
    "sensor_mm": [0.0, 600.0],
}
# Ours: bolted joints in the main mode, 70 % of the stiffness and +0.02 damping ratio at large
# amplitude (half-way at 0.5 m/s²): free ringing is 3 % slower at 0.35 m/s², 10 % at 1 m/s².
_NONLINEAR_FRAME = {
    "modes": [{"freq_hz": 7.6, "damping": 0.02, "gain": 0.01, "stiffness_ratio": 0.7,
               "damping_growth": 0.02, "ref_amplitude_m_s2": 0.5},
              {"freq_hz": 21.0, "damping": 0.03, "gain": 0.004}],
}
# Ours: ≈ 8× the datasheet's noise density on both sensors; 8 % of repeats knocked (peak 3 m/s²,
# about twice the vibration at the hard Td), on a cell with a 360 mm stroke and an 8.4 Hz frame.
_NOISY_IMU = {"noise_ug_rthz": 2500.0}
_NOISY = {
    "platform_imu": _NOISY_IMU, "frame_imu": _NOISY_IMU,
    "outliers": {"probability": 0.08, "bump_m_s2": 3.0},
    "frame": _modes((8.4, 0.025, 0.01), (23.0, 0.03, 0.004)),
}


def all_problems() -> dict[str, Problem]:
    """The benchmark's problems by name (ours: the two variants bracket the paper's cell; the
    six of issue 13 leave the prior's model class one way each)."""
    problems = [
        _default_problem(),
        # A softer, better-damped frame with a strong low second mode and a longer stroke.
        _variant("soft_long", "450 mm stroke, 5.4 Hz ζ=0.035 + strong 14 Hz",
                 225.0, 5.4, (5.4, 0.035, 0.012), (14.0, 0.025, 0.005)),
        # A stiffer, lightly damped frame with a strong second mode and a short stroke.
        _variant("stiff_short", "200 mm stroke, 10.5 Hz ζ=0.012 + strong 29 Hz",
                 100.0, 10.5, (10.5, 0.012, 0.008), (29.0, 0.02, 0.006)),
        _outside("mismatch_stroke", "config: paper's door path (457 mm); runs a straight 520 mm stroke",
                 {"executed": {"path_mm": [[0.0, -260.0, -900.0], [0.0, 260.0, -900.0]]}}),
        _outside("mismatch_dwell_blend", "config: paper's cell; runs dwell 0.10 s (not 0.05), blend 30 mm",
                 {"executed": {"dwell_s": 0.10, "blend_radius_mm": 30.0}}),
        _outside("coupled_rocking", "7.6 Hz + 10.5 Hz rocking about the floor, frame sensor 0.6 m up",
                 {"frame": _ROCKING_FRAME}),
        _outside("nonlinear_frame", "paper's modes, 7.6 Hz softening (ρ=0.7), damping grows with amplitude",
                 {"frame": _NONLINEAR_FRAME}),
        _outside("servo_lag_filter", "paper's cell; runs through a 30 ms set-point FIR and a 15 Hz servo",
                 {"executed": {"smoothing_ms": 30.0, "servo_bandwidth_hz": 15.0}}),
        _outside("noisy_outliers", "360 mm stroke, 8.4 Hz; 2500 µg/√Hz noise, 8 % of repeats knocked",
                 _NOISY, {"path_mm": _door(180.0), "resonance_hz": 8.4}),
    ]
    return {p.name: p for p in problems}


# ------------------------------------------------------------------ noise-free landscape


def cycle_time_s(cell: SimulatedCell, X: NDArray[np.float64]) -> NDArray[np.float64]:
    """Analytic cycle time (docs/method.md §1) of the executed cell at rows ``X`` (n, 3) of (v, a, j),
    s, shape (n,)."""
    return np.array([cell.true_cycle_time_s(row) for row in X])


def _sobol_box(problem: Problem, n: int, seed: int = 0) -> NDArray[np.float64]:
    from scipy.stats import qmc

    box = problem.bounds()
    unit = qmc.Sobol(3, scramble=True, seed=seed).random_base2(int(math.log2(n)))
    return box[0] + unit * (box[1] - box[0])


def targets(problem: Problem) -> dict[str, Any]:
    """The two required cycle times of a problem and the landscape numbers they come from.

    Returns
    -------
    dict
        ``{"hard": Td_s, "loose": Td_s, "cycle_time_quantiles": {"0": ..., "0.1": ..., "0.5":
        ..., "1": ...}}``, all in s.
    """
    cell = problem.simulator()
    periods = cycle_time_s(cell, _sobol_box(problem, TD_SAMPLES))
    out: dict[str, Any] = {label: round(float(np.quantile(periods, q)), 3)
                           for label, q in TD_QUANTILES.items()}
    out["cycle_time_quantiles"] = {str(q): float(np.quantile(periods, q)) for q in (0.0, 0.1, 0.5, 1.0)}
    return out


def ground_truth(problem: Problem, td_s: float) -> dict[str, Any]:
    """The constrained optimum ``min A s.t. T <= Td`` of the noise-free simulator.

    Parameters
    ----------
    problem : Problem
    td_s : float
        Required cycle time, s.

    Returns
    -------
    dict
        ``params`` ({"v", "a", "j"}), ``cycle_time_s``, ``vibration`` (m/s²), ``binding``
        (T* within :data:`BINDING_TOL_S` of Td), ``de_runs`` (each seed's polished result),
        ``dense_best`` (best feasible of :data:`TD_SAMPLES` Sobol points), ``feasible_fraction``,
        ``evaluations`` and ``wall_s``.
    """
    from scipy.optimize import NonlinearConstraint, differential_evolution, minimize

    started = time.perf_counter()
    cell = problem.simulator()
    box = problem.bounds()
    lo, width = box[0], box[1] - box[0]
    evaluations = 0

    def to_x(u: NDArray[np.float64]) -> NDArray[np.float64]:
        return lo + np.clip(u, 0.0, 1.0) * width

    def period(u: NDArray[np.float64]) -> float:
        return cell.true_cycle_time_s(to_x(u))

    def vibration(u: NDArray[np.float64]) -> float:
        nonlocal evaluations
        evaluations += 1
        return cell.true_features(to_x(u))[1]

    def barrier(u: NDArray[np.float64]) -> float:
        violation = period(u) - td_s
        return vibration(u) if violation <= 0 else 1e6 * (1.0 + violation)

    candidates: list[dict[str, Any]] = []
    runs = []
    for seed in DE_SEEDS:
        res = differential_evolution(
            vibration, [(0.0, 1.0)] * 3, constraints=NonlinearConstraint(period, -np.inf, td_s),
            seed=seed, popsize=DE_POPSIZE, maxiter=DE_MAXITER, tol=1e-8, init="sobol", polish=False)
        start = np.clip(res.x, 0.0, 1.0)
        simplex = np.vstack([start] + [np.clip(start + 0.01 * np.eye(3)[d] * (1 if start[d] < 0.99 else -1),
                                               0, 1) for d in range(3)])
        pol = minimize(barrier, start, method="Nelder-Mead", bounds=[(0.0, 1.0)] * 3,
                       options={"initial_simplex": simplex, "xatol": 1e-7, "fatol": 1e-9, "maxfev": 800})
        best_u = pol.x if pol.fun < barrier(start) else start
        run = _point(to_x(best_u), period(best_u), vibration(best_u))
        run.update(seed=seed, de_vibration=float(res.fun), de_nit=int(res.nit))
        runs.append(run)
        candidates.append(run)
    X = _sobol_box(problem, TD_SAMPLES)
    periods = cycle_time_s(cell, X)
    feasible = np.flatnonzero(periods <= td_s)
    dense = None
    if feasible.size:
        A = np.array([cell.true_features(X[i])[1] for i in feasible])
        evaluations += feasible.size
        k = feasible[int(np.argmin(A))]
        dense = _point(X[k], float(periods[k]), float(A.min()))
        candidates.append(dense)
    ok = [c for c in candidates if c["cycle_time_s"] <= td_s]
    if not ok:
        raise ValueError(f"{problem.name}: no point of the box meets Td = {td_s} s")
    best = min(ok, key=lambda c: c["vibration"])
    return {
        **best,
        "td_s": float(td_s),
        "binding": bool(td_s - best["cycle_time_s"] < BINDING_TOL_S),
        "de_runs": runs,
        "dense_best": dense,
        "feasible_fraction": float(feasible.size / X.shape[0]),
        "evaluations": int(evaluations),
        "wall_s": time.perf_counter() - started,
        "version": GROUND_TRUTH_VERSION,
        "problem_hash": problem.spec_hash(),
    }


def _point(x: NDArray[np.float64], cycle_time: float, vib: float) -> dict[str, Any]:
    return {"params": {k: float(v) for k, v in zip(INPUTS, x, strict=True)},
            "cycle_time_s": float(cycle_time), "vibration": float(vib)}


def truth_is_current(entry: Mapping[str, Any] | None, problem: Problem, td_s: float) -> bool:
    """Whether a cached ground-truth entry belongs to this problem, Td and procedure."""
    return bool(entry) and entry.get("version") == GROUND_TRUTH_VERSION \
        and entry.get("problem_hash") == problem.spec_hash() \
        and math.isclose(entry.get("td_s", -1.0), td_s)
