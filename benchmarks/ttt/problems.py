"""Benchmark problems: eleven simulated cells, two required cycle times each, and ground truth.

A *problem* is a simulated robot–frame–IMU cell: its door path (stroke), dwell and frame
modes. Nine are the project's modal cell (:class:`adapters.simulated.SimulatedCell`, ``kind =
"simulated"``), two the physics-engine cell (:class:`adapters.mujoco_cell.MujocoCell`, ``kind
= "mujoco"``, issue 18: the frame's excitation computed by MuJoCo from the Delta robot's
dynamics, the path timed by Ruckig): ``mujoco_stiff`` and ``mujoco_soft``, the paper's door
path on the cell's two :data:`~adapters.mujoco_cell.FRAME_PRESETS`. Of the modal cells, three
are inside the physics prior's model class (the robot runs the configured ``[cell]`` with the
ideal S-curve; a few linear modes driven by the platform's Y acceleration): ``paper``,
``soft_long``, ``stiff_short``. Six are outside it (issue 13), each with one thing a real cell
does that the prior does not know (:mod:`adapters.sim_effects`): the campaign's ``[cell]`` is
the default door path as the engineer wrote it, while ``[adapter.options]`` tells the
simulator what really happens — another executed stroke (``mismatch_stroke``), dwell and blend
(``mismatch_dwell_blend``), a rocking mode seen off-centre (``coupled_rocking``), bolted-joint
nonlinearity (``nonlinear_frame``), servo lag and set-point smoothing (``servo_lag_filter``),
or heavy noise and outlier repeats (``noisy_outliers``).

Each is benchmarked at two required cycle times
``Td`` read off its own noise-free landscape (:func:`targets`):

* ``hard``: the 10 % quantile of the cycle time over the search box (only a tenth of the box
  meets Td; the constraint binds hard, near the fastest achievable cycles);
* ``loose``: the median cycle time over the box (half the box meets Td).

Both quantiles come from :data:`TD_SAMPLES` scrambled-Sobol points (seed 0) of the analytic
cycle time (docs/method.md §1) of the *executed* cell (:func:`cycle_time_s`: the executed path and
dwell; the profile filters are LTI and keep the period; Ruckig's time-optimal rest-to-rest
profile of the MuJoCo cell is the same S-curve), rounded to the millisecond.

The ground truth of a (problem, Td) is the constrained optimum of the noise-free simulator
(:meth:`SimulatedCell.true_features`): ``min A(x)`` subject to ``T(x) <= Td`` over the box, by
scipy's differential evolution with the constraint (feasibility rules, several seeds), each
run polished by a bounded Nelder-Mead on the barrier function, cross-checked against the best
feasible point of a dense Sobol sample; the best of all is the optimum (:func:`ground_truth`).
The simulator is the executed cell, so the truth is what the robot really does, not what the
config says. ``nonlinear_frame`` integrates its main mode in time (≈ 15 ms per evaluation
against ≈ 2 ms), so its ground truth takes a few minutes per Td with the same DE settings.

An *expensive* problem (:attr:`Problem.expensive`: the MuJoCo cells, ≈ 80 ms of CPU per
noise-free evaluation, so the ≈ 27 000 evaluations of DE would take ≈ 35 min per Td) gets a
cheaper procedure, ``"sobol-nm"`` (:data:`TRUTH_PROCEDURES`): the :data:`SOBOL_NM_SAMPLES`
scrambled-Sobol points (seed 0) of the box, their cycle times analytic, the vibration of the
feasible ones (``T <= Td``) by one batched ``true_features_many``; then a bounded Nelder-Mead
on the barrier function from each of the :data:`SOBOL_NM_STARTS` best feasible points, at most
:data:`SOBOL_NM_MAXFEV` simulations each (infeasible points cost none: the barrier rejects
them on the analytic cycle time). The best point of all is the optimum: a few hundred
simulations, a few minutes per Td. Its entries in ``ground_truth.json`` say ``"procedure":
"sobol-nm"`` and keep the polished runs under ``polish_runs``.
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
from typing import Any, Protocol, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from adapters.contract import MotionParams, Recording
from objectives.path import DoorPath, pick_place_cycle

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
DE_POLISH_MAXFEV = 800
# Ours: the optimum "binds" when it lies within this of Td, s.
BINDING_TOL_S = 2e-3
# Ours: bump when the ground-truth procedure changes, so cached optima are recomputed.
GROUND_TRUTH_VERSION = 2
# Ours: bump when the MuJoCo cell's physics changes under the same options, so its problems'
# hashes change and their cached ground truth and task results are recomputed. 2: the frame's
# configured damping is that of the installed frame (robot holding its pose), issue 18.
MUJOCO_CELL_VERSION = 2
# The ground-truth procedures: DE for the cheap cells, Sobol + Nelder-Mead for expensive ones.
TRUTH_PROCEDURES = ("de", "sobol-nm")
# Ours: "sobol-nm" settings: 1024 Sobol points (about 100 feasible at the hard Td, 500 at the
# loose one) locate the basins; 3 polished starts of <= 200 simulations each refine them.
SOBOL_NM_SAMPLES = 1024
SOBOL_NM_STARTS = 3
SOBOL_NM_MAXFEV = 200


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


class Cell(Protocol):
    """What the benchmark needs of a problem's simulator (both cells have it).

    ``path`` and ``dwell_s`` are the *executed* door path and dwell (the analytic cycle time);
    ``true_features`` and ``true_features_many`` give the noise-free ``(cycle time, vibration)``,
    s and m/s², of one point or of rows ``(n, 3)`` of ``(v, a, j)``.
    """

    path: DoorPath
    dwell_s: float

    def run_trial(self, params: MotionParams, *, repeats: int) -> list[Recording]: ...

    def true_features(self, params: MotionParams | Any) -> tuple[float, float]: ...

    def true_features_many(self, params: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]: ...

    def close(self) -> None: ...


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
        ``[adapter.options]`` of the cell (validated by the kind's ``parse_options``); for
        ``kind = "simulated"`` its ``executed`` table, when present, is what the robot really
        runs instead of ``cell`` (the campaign never reads it).
    kind : str
        ``[adapter] kind``: ``"simulated"`` or ``"mujoco"`` (needs the mujoco extra).
    expensive : bool
        Ground truth by the cheaper ``"sobol-nm"`` procedure instead of DE (module docstring).
    """

    name: str
    description: str
    search: dict[str, list[float]]
    cell: dict[str, Any]
    options: dict[str, Any] = field(default_factory=dict)
    kind: str = "simulated"
    expensive: bool = False

    @property
    def truth_procedure(self) -> str:
        """The ground-truth procedure of this problem, one of :data:`TRUTH_PROCEDURES`."""
        return "sobol-nm" if self.expensive else "de"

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
            "adapter": {"kind": self.kind, "options": json.loads(json.dumps(self.options))},
            "cell": json.loads(json.dumps(self.cell)),
        }
        for table, values in (overrides or {}).items():
            config[table] = {**config.get(table, {}), **values}
        return config

    def simulator(self, seed: int = 0) -> Cell:
        """The cell as a campaign of this ``seed`` builds it (:func:`adapters.loading.load_adapter`)."""
        from adapters.loading import load_adapter

        return cast(Cell, load_adapter(self.config(1.0, seed=seed, budget=1)))

    def bounds(self) -> NDArray[np.float64]:
        """The search box, shape (2, 3): ``[[lo_v, lo_a, lo_j], [hi_v, hi_a, hi_j]]``."""
        return np.array([[self.search[k][0] for k in INPUTS], [self.search[k][1] for k in INPUTS]])

    def spec_hash(self) -> str:
        """Short hash of everything that defines the problem (cache keys)."""
        spec: dict[str, Any] = {"search": self.search, "cell": self.cell, "options": self.options}
        if self.kind != "simulated":  # the modal cells keep the hashes of their cached results
            spec["kind"] = self.kind
        if self.kind == "mujoco":
            spec["cell_version"] = MUJOCO_CELL_VERSION
        text = json.dumps(spec, sort_keys=True)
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


def sister(base: Problem, name: str, description: str, *, freq_scale: tuple[float, ...] = (),
           damping_scale: tuple[float, ...] = (), gain_scale: float = 1.0) -> Problem:
    """``base`` with its frame changed mode by mode (issue 19: a sister cell, a moved mode).

    Mode ``m``'s frequency is multiplied by ``freq_scale[m]`` and its damping ratio by
    ``damping_scale[m]`` (missing entries: 1); every gain by ``gain_scale``. Physics: a mode's
    gain is about moving mass over modal mass, so a payload 50 % heavier is ``gain_scale =
    1.5`` (the platform is most of the moving mass; its own frequency shift is left out).
    The campaign's ``[cell]`` and box stay the base's.
    """
    from adapters.simulated import parse_options

    modes = []
    for m, mode in enumerate(parse_options(base.options).frame.modes):
        f = freq_scale[m] if m < len(freq_scale) else 1.0
        z = damping_scale[m] if m < len(damping_scale) else 1.0
        modes.append((mode.freq_hz * f, mode.damping * z, mode.gain * gain_scale))
    options = _merged(base.options, {"frame": _modes(*modes)})
    return Problem(name, description, base.search, dict(base.cell), options)


def _mujoco(frame: str, description: str) -> Problem:
    """The MuJoCo cell on one of its :data:`~adapters.mujoco_cell.FRAME_PRESETS`, running the
    paper's door path (the default config's box and ``[cell]``, told the frame's lowest mode)."""
    from adapters.mujoco_cell import FRAME_PRESETS

    base = _default_problem()
    options = json.loads(json.dumps(FRAME_PRESETS[frame]))
    cell = {**base.cell, "resonance_hz": float(options["frame"]["modes"][0]["freq_hz"])}
    cell.pop("resonance_band_hz", None)
    return Problem(f"mujoco_{frame}", description, base.search, cell, options, kind="mujoco", expensive=True)


def all_problems() -> dict[str, Problem]:
    """The benchmark's problems by name (ours: the two variants bracket the paper's cell; the
    six of issue 13 leave the prior's model class one way each; the two of issue 18 leave the
    modal model for a multibody engine)."""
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
        # Issue 18: the physics-engine cell, its frame's excitation from the robot's dynamics.
        _mujoco("stiff", "MuJoCo Delta, paper's door path; stiff frame 14 Hz ζ=0.03 + 19, 26 Hz"),
        _mujoco("soft", "MuJoCo Delta, paper's door path; soft frame 6.5 Hz ζ=0.015 + 9, 13 Hz"),
    ]
    return {p.name: p for p in problems}


# ------------------------------------------------------------------ noise-free landscape


def cycle_time_s(cell: Cell, X: NDArray[np.float64]) -> NDArray[np.float64]:
    """Analytic cycle time (docs/method.md §1) of the executed cell (its ``path`` and ``dwell_s``) at
    rows ``X`` (n, 3) of (v, a, j), s, shape (n,)."""
    return np.array([pick_place_cycle(cell.path, *map(float, row), cell.dwell_s).period_s for row in X])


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


class _Landscape:
    """The noise-free landscape of one (problem, Td) in the unit cube, counting simulations."""

    def __init__(self, problem: Problem, td_s: float) -> None:
        self.problem, self.td_s = problem, float(td_s)
        self.cell = problem.simulator()
        box = problem.bounds()
        self.lo, self.width = box[0], box[1] - box[0]
        self.evaluations = 0

    def to_x(self, u: NDArray[np.float64]) -> NDArray[np.float64]:
        """Box point (v, a, j) of a unit-cube point, clipped to the box."""
        return self.lo + np.clip(u, 0.0, 1.0) * self.width

    def period(self, u: NDArray[np.float64]) -> float:
        """Analytic cycle time, s (no simulation)."""
        return float(cycle_time_s(self.cell, self.to_x(u)[None, :])[0])

    def vibration(self, u: NDArray[np.float64]) -> float:
        """Noise-free vibration, m/s² (one simulation)."""
        self.evaluations += 1
        return float(self.cell.true_features(self.to_x(u))[1])

    def barrier(self, u: NDArray[np.float64]) -> float:
        """Vibration where ``T <= Td``, else ``1e6·(1 + violation)`` (no simulation there)."""
        violation = self.period(u) - self.td_s
        return self.vibration(u) if violation <= 0 else 1e6 * (1.0 + violation)

    def polish(self, start: NDArray[np.float64], maxfev: int) -> dict[str, Any]:
        """Bounded Nelder-Mead on :meth:`barrier` from ``start`` (unit cube, shape (3,)), its
        simplex 1 % of the box wide; the better of start and result as :func:`_point`."""
        from scipy.optimize import minimize

        start = np.clip(start, 0.0, 1.0)
        steps = [0.01 * np.eye(3)[d] * (1 if start[d] < 0.99 else -1) for d in range(3)]
        simplex = np.vstack([start] + [np.clip(start + step, 0, 1) for step in steps])
        pol = minimize(self.barrier, start, method="Nelder-Mead", bounds=[(0.0, 1.0)] * 3,
                       options={"initial_simplex": simplex, "xatol": 1e-7, "fatol": 1e-9, "maxfev": maxfev})
        best_u = pol.x if pol.fun < self.barrier(start) else start
        return _point(self.to_x(best_u), self.period(best_u), self.vibration(best_u))

    def dense(self, n: int) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """``n`` Sobol points (seed 0) of the box: the feasible ones (k, 3), their cycle times (k,)
        and vibrations (k,) by one batched ``true_features_many``, and the feasible fraction."""
        X = _sobol_box(self.problem, n)
        periods = cycle_time_s(self.cell, X)
        feasible = periods <= self.td_s
        vib = self.cell.true_features_many(X[feasible])[1] if feasible.any() else np.empty(0)
        self.evaluations += int(feasible.sum())
        return X[feasible], periods[feasible], np.asarray(vib, dtype=float)


def ground_truth(problem: Problem, td_s: float) -> dict[str, Any]:
    """The constrained optimum ``min A s.t. T <= Td`` of the noise-free simulator.

    By the problem's :attr:`Problem.truth_procedure` (module docstring).

    Parameters
    ----------
    problem : Problem
    td_s : float
        Required cycle time, s.

    Returns
    -------
    dict
        ``params`` ({"v", "a", "j"}), ``cycle_time_s``, ``vibration`` (m/s²), ``binding``
        (T* within :data:`BINDING_TOL_S` of Td), ``procedure``, ``de_runs`` (``"de"``: each
        seed's polished result) or ``polish_runs`` (``"sobol-nm"``: each start's), ``dense_best``
        (best feasible of the ``dense_points`` Sobol points), ``feasible_fraction``,
        ``evaluations`` (simulations) and ``wall_s``.
    """
    started = time.perf_counter()
    land = _Landscape(problem, td_s)
    n_dense = SOBOL_NM_SAMPLES if problem.expensive else TD_SAMPLES
    X, periods, vib = land.dense(n_dense)
    order = np.argsort(vib)
    dense = _point(X[order[0]], float(periods[order[0]]), float(vib[order[0]])) if vib.size else None
    if problem.expensive:
        runs_key = "polish_runs"
        runs = []
        for rank, k in enumerate(order[:SOBOL_NM_STARTS]):
            run = land.polish((X[k] - land.lo) / land.width, SOBOL_NM_MAXFEV)
            run.update(start_rank=rank, start_vibration=float(vib[k]))
            runs.append(run)
    else:
        runs_key, runs = "de_runs", _de_runs(land)
    candidates = [*runs, *([dense] if dense else [])]
    ok = [c for c in candidates if c["cycle_time_s"] <= td_s]
    if not ok:
        raise ValueError(f"{problem.name}: no point of the box meets Td = {td_s} s")
    best = min(ok, key=lambda c: c["vibration"])
    return {
        **best,
        "td_s": float(td_s),
        "binding": bool(td_s - best["cycle_time_s"] < BINDING_TOL_S),
        "procedure": problem.truth_procedure,
        runs_key: runs,
        "dense_best": dense,
        "dense_points": n_dense,
        "feasible_fraction": float(X.shape[0] / n_dense),
        "evaluations": int(land.evaluations),
        "wall_s": time.perf_counter() - started,
        "version": GROUND_TRUTH_VERSION,
        "problem_hash": problem.spec_hash(),
    }


def _de_runs(land: _Landscape) -> list[dict[str, Any]]:
    """Differential evolution with the constraint, one run per :data:`DE_SEEDS`, each polished."""
    from scipy.optimize import NonlinearConstraint, differential_evolution

    runs = []
    for seed in DE_SEEDS:
        constraint = NonlinearConstraint(land.period, -np.inf, land.td_s)
        res = differential_evolution(
            land.vibration, [(0.0, 1.0)] * 3, constraints=constraint, seed=seed, popsize=DE_POPSIZE,
            maxiter=DE_MAXITER, tol=1e-8, init="sobol", polish=False)
        run = land.polish(res.x, DE_POLISH_MAXFEV)
        run.update(seed=seed, de_vibration=float(res.fun), de_nit=int(res.nit))
        runs.append(run)
    return runs


def _point(x: NDArray[np.float64], cycle_time: float, vib: float) -> dict[str, Any]:
    return {"params": {k: float(v) for k, v in zip(INPUTS, x, strict=True)},
            "cycle_time_s": float(cycle_time), "vibration": float(vib)}


def truth_is_current(entry: Mapping[str, Any] | None, problem: Problem, td_s: float) -> bool:
    """Whether a cached ground-truth entry belongs to this problem, Td and procedure (entries
    without ``procedure`` predate it and were computed by ``"de"``)."""
    return bool(entry) and entry.get("version") == GROUND_TRUTH_VERSION \
        and entry.get("problem_hash") == problem.spec_hash() \
        and entry.get("procedure", "de") == problem.truth_procedure \
        and math.isclose(entry.get("td_s", -1.0), td_s)
