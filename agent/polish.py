"""GA polish on the final surrogate, one required cycle time at a time (docs/method.md §6–7).

The GA minimises the priority-fused fitness ``F = h(T) + Â`` (the very function of
:mod:`objectives.fitness`) of the surrogate's posterior mean. With ``kappa > 0`` the cycle
time that enters ``h`` is ``T_mean + κ·σ_T``, so the recommendation meets Td with margin.
A multi-start L-BFGS-B on the same function cross-checks the GA (:func:`cross_check_search`);
where it reaches a lower ``F`` by more than :data:`CROSS_CHECK_TOLERANCE`, its point is the
optimum returned (``quietframe polish``). A campaign's own final polish is the GA alone.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from functools import partial
from typing import Any

import gpytorch
import linear_operator
import numpy as np
from numpy.typing import NDArray
from scipy.stats import qmc

from agent.forked import run_forked
from agent.ga import GAResult, GASettings, minimize_ga
from agent.model.search import BatchFitness, distinct_starts, multistart_lbfgsb, run_in_lockstep
from agent.model.surrogate import INPUTS, TwoKernelGPR
from objectives.fitness import fused_fitness, vibration_range

# Ours: the GA passes the cross-check when L-BFGS-B beats it by no more than this in F,
# i.e. 0.1 % of the feasible fitness range [0, 1) (docs/method.md §6).
CROSS_CHECK_TOLERANCE = 1e-3
# Ours: the cross-check's L-BFGS-B starts from the best CROSS_CHECK_STARTS of CROSS_CHECK_RAW
# scrambled Sobol points of the box, each at least CROSS_CHECK_SPACING (unit cube) from the others
# (BoTorch's raw-samples-then-restarts recipe). The raw points are the same for every target,
# so a polish of several targets predicts them once. On 10- and 30-trial default campaigns
# (Td 0.7-0.9 s) three such starts reached a lower F than eight random ones on 7 of 8 targets
# (the eighth 0.0014 higher, with the same verdict), at a third of the runs.
CROSS_CHECK_RAW = 512
CROSS_CHECK_STARTS = 3
CROSS_CHECK_SPACING = 0.1
# Ours: the GA of the trade-off curve, without the Nelder-Mead hybrid (~600 one-point surrogate
# calls per Td); the GA alone lands within a few per cent, which a curve for the eye does not show.
TRADEOFF_GA = GASettings(stall_generations=10, hybrid=False)
# Ours: a polish of several targets (and the curve) splits its runs over this many processes, one
# per core of the 2-core machines the tool runs on: the runs are CPU-bound Python, which threads
# cannot spread over cores. A constant, not the machine's core count, so that a polish gives the
# same result on every machine (each lockstep group pools its own points, and pooled predictions
# round differently from a group's to another's).
POLISH_PROCESSES = 2


@dataclass(frozen=True)
class Polished:
    """The surrogate's optimum for one required cycle time, in plain data: the GA's, or its
    cross-check's where that is lower (``cross_check["chosen"]``).

    Attributes
    ----------
    td_s : float
        Required cycle time, s.
    params : dict
        ``{"v": mm/s, "a": mm/s², "j": mm/s³}``.
    predicted : dict
        ``cycle_time`` (s), ``cycle_time_std``, ``vibration`` (m/s²), ``vibration_std``.
    fitness : float
        Fused fitness of the optimum; < 1 when it is predicted to meet Td.
    feasible : bool
        Predicted to meet Td (with the ``kappa`` margin).
    message : str
        Why not, when infeasible everywhere; empty otherwise.
    ga : dict
        ``generations``, ``evaluations``, ``stop_reason``.
    cross_check : dict or None
        ``lbfgsb_fitness``, ``ga_fitness``, ``ga_not_beaten`` (L-BFGS-B no better by more than
        :data:`CROSS_CHECK_TOLERANCE`) and ``chosen`` (``"ga"``, or ``"lbfgsb"`` where it was
        better: then ``params`` and ``fitness`` are its point's).
    """

    td_s: float
    params: dict[str, float]
    predicted: dict[str, float]
    fitness: float
    feasible: bool
    message: str
    ga: dict[str, Any]
    cross_check: dict[str, Any] | None

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


Predict = Callable[[NDArray[np.float64]], tuple[NDArray[np.float64], NDArray[np.float64]]]


def _fitness_of(predict: Predict, td_s: float, vib_lo: float, vib_hi: float, kappa: float) -> BatchFitness:
    def fitness(X: NDArray[np.float64]) -> NDArray[np.float64]:
        mean, std = predict(X)
        cycle_time = mean[:, 0] + kappa * std[:, 0]
        return np.asarray(fused_fitness(cycle_time, mean[:, 1], td_s, vib_lo, vib_hi))

    return fitness


def surrogate_fitness(
    gp: TwoKernelGPR, td_s: float, vib_lo: float, vib_hi: float, kappa: float = 0.0
) -> BatchFitness:
    """``F(x)`` of the posterior mean, batched: ``X`` (n, 3) in paper units → (n,)."""
    return _fitness_of(gp.predict, td_s, vib_lo, vib_hi, kappa)


def _remembering(predict: Predict) -> Predict:
    """``predict`` that computes each distinct row of ``X`` (n, 3) once and remembers it.

    The GA asks again for points it has seen (a converged population repeats its members; the
    targets of :func:`polish_many` start from the same random population, the trade-off curve's
    ten runs from nearly the same): the vibration prior ``φ`` costs per point, so these are
    answered from memory. (A row's value can differ from a fresh batch's in the last digits:
    batched matrix products round differently.)
    """
    memo: dict[bytes, tuple[NDArray[np.float64], NDArray[np.float64]]] = {}

    def cached(X: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        rows = np.ascontiguousarray(X, dtype=float).reshape(-1, len(INPUTS))
        if not len(rows):
            return predict(rows)
        keys = [row.tobytes() for row in rows]
        missing = list({key: i for i, key in enumerate(keys) if key not in memo}.values())
        if missing:
            # gpytorch's and linear_operator's argument checks off: the same numbers, a
            # millisecond less per call (the GA makes hundreds of small calls).
            with gpytorch.settings.debug(False), linear_operator.settings.debug(False):
                mean, std = predict(rows[missing])
            memo.update((keys[i], (m, sd)) for i, m, sd in zip(missing, mean, std, strict=True))
        return np.array([memo[key][0] for key in keys]), np.array([memo[key][1] for key in keys])

    return cached


def cross_check_search(
    fitness: BatchFitness, bounds: NDArray, seed: int = 0
) -> tuple[NDArray[np.float64], float]:
    """The point and the least ``fitness`` that multi-start L-BFGS-B reaches in the box (the
    GA's cross-check).

    ``fitness`` maps ``X`` (n, 3), paper units, to (n,); ``bounds`` (2, 3). One call with
    :data:`CROSS_CHECK_RAW` Sobol points (seeded by ``seed``), then L-BFGS-B from the best
    :data:`CROSS_CHECK_STARTS` of them that lie :data:`CROSS_CHECK_SPACING` apart
    (:func:`agent.model.search.multistart_lbfgsb`). Returns ``(x (3,), F)``.
    """
    lo, width = bounds[0], bounds[1] - bounds[0]
    unit = qmc.Sobol(len(INPUTS), scramble=True, seed=seed).random(CROSS_CHECK_RAW)
    values = np.asarray(fitness(lo + unit * width), dtype=float)
    order = np.argsort(np.where(np.isfinite(values), values, np.inf), kind="stable")
    starts = unit[distinct_starts(unit, order, CROSS_CHECK_STARTS, CROSS_CHECK_SPACING)]
    return multistart_lbfgsb(fitness, bounds, starts=lo + starts * width)


def _infeasible_message(predict: Predict, bounds: NDArray, td_s: float, kappa: float, seed: int) -> str:
    def cycle_time(X: NDArray[np.float64]) -> NDArray[np.float64]:
        mean, std = predict(X)
        return mean[:, 0] + kappa * std[:, 0]

    fastest = minimize_ga(cycle_time, bounds, seed=seed)
    where = ", ".join(f"{n}={x:.4g}" for n, x in zip(INPUTS, fastest.x, strict=True))
    margin = f" + {kappa:g}σ" if kappa else ""
    return (f"no parameters in the search box are predicted to meet Td = {td_s:g} s: the least "
            f"predicted cycle time{margin} is {fastest.fitness:.4f} s (at {where})")


def _polish_one(
    predict: Predict, gp: TwoKernelGPR, td_s: float, vib_lo: float, vib_hi: float, kappa: float,
    settings: GASettings | None, seed: int, cross_check: bool,
) -> Polished:
    """:func:`polish` with every surrogate call through ``predict``."""
    fitness = _fitness_of(predict, td_s, vib_lo, vib_hi, kappa)
    seeds = gp.X_train_[np.argsort(fitness(gp.X_train_))[:5]]  # the best trials join the start

    def ga(request: BatchFitness) -> GAResult:
        return minimize_ga(request, gp.bounds_, settings, seed=seed, initial=seeds)

    def lbfgsb(request: BatchFitness) -> tuple[NDArray[np.float64], float]:
        return cross_check_search(request, gp.bounds_, seed)

    # The cross-check runs beside the GA (one surrogate call per round for both), not after it.
    result, *checked = run_in_lockstep(fitness, [ga, lbfgsb] if cross_check else [ga])
    x, best = result.x, result.fitness
    check = None
    if cross_check:
        lbfgsb_x, lbfgsb_f = checked[0]
        beaten = result.fitness > lbfgsb_f + CROSS_CHECK_TOLERANCE
        check = {"lbfgsb_fitness": lbfgsb_f, "ga_fitness": result.fitness, "ga_not_beaten": not beaten,
                 "chosen": "lbfgsb" if beaten else "ga"}
        if beaten:  # the same function, minimised better: its point is the optimum
            x, best = np.asarray(lbfgsb_x, dtype=float), lbfgsb_f
    mean, std = predict(x[None, :])
    feasible = best < 1.0
    return Polished(
        td_s=td_s,
        params={n: float(v) for n, v in zip(INPUTS, x, strict=True)},
        predicted={"cycle_time": float(mean[0, 0]), "cycle_time_std": float(std[0, 0]),
                   "vibration": float(mean[0, 1]), "vibration_std": float(std[0, 1])},
        fitness=best,
        feasible=feasible,
        message="" if feasible else _infeasible_message(predict, gp.bounds_, td_s, kappa, seed),
        ga={"generations": result.generations, "evaluations": result.evaluations,
            "stop_reason": result.stop_reason},
        cross_check=check,
    )


def polish_many(
    gp: TwoKernelGPR,
    targets_s: Sequence[float],
    vibration_data: Sequence[float],
    *,
    kappa: float = 0.0,
    settings: GASettings | None = None,
    seed: int = 0,
    cross_check: bool = True,
) -> list[Polished]:
    """:func:`polish` for several required cycle times at once, one result per target.

    The targets' searches run side by side: every :data:`POLISH_PROCESSES`-th target in one
    process (:func:`agent.forked.run_forked`), the targets of a process in one lockstep
    (:func:`agent.model.search.run_in_lockstep`: each round, the points all of them ask for are
    predicted in one surrogate call, each distinct point once). Each result is that of
    :func:`polish` for its target alone, up to the last digits of the predictions (batched
    products round differently), which a GA's ranking can amplify.
    """
    return _side_by_side(gp, [(float(td), settings, cross_check) for td in targets_s], vibration_data,
                         kappa, seed)


def polish_with_curve(
    gp: TwoKernelGPR,
    targets_s: Sequence[float],
    vibration_data: Sequence[float],
    *,
    curve_points: int = 10,
    kappa: float = 0.0,
    settings: GASettings | None = None,
    curve_settings: GASettings = TRADEOFF_GA,
    seed: int = 0,
    cross_check: bool = True,
) -> tuple[list[Polished], list[dict[str, Any]]]:
    """:func:`polish_many` of ``targets_s`` and :func:`tradeoff_curve` of ``curve_points``, every
    search side by side (the targets' runs, then the curve's, dealt over the processes as in
    :func:`polish_many`): ``quietframe polish`` (the paper's Table 2 and the curve) pays the
    surrogate's per-call cost once per round in each process for all of its runs, not once for
    the targets and again for the curve.

    Returns
    -------
    polished, curve
        One :class:`Polished` per target, and the curve as :func:`tradeoff_curve` returns it.
    """
    curve_td = _curve_targets(gp, curve_points)
    runs = [(float(td), settings, cross_check) for td in targets_s]
    runs += [(float(td), curve_settings, False) for td in curve_td]
    results = _side_by_side(gp, runs, vibration_data, kappa, seed)
    return results[: len(targets_s)], _monotone_curve(curve_td, results[len(targets_s):])


def _side_by_side(
    gp: TwoKernelGPR, runs: Sequence[tuple[float, GASettings | None, bool]], vibration_data: Sequence[float],
    kappa: float, seed: int,
) -> list[Polished]:
    """One :func:`polish` per ``(td_s, settings, cross_check)`` of ``runs``: every
    :data:`POLISH_PROCESSES`-th run from the first, second, … in one lockstep each, the lockstep
    groups in processes of their own (:func:`agent.forked.run_forked`)."""
    groups = [list(range(first, len(runs), POLISH_PROCESSES)) for first in range(POLISH_PROCESSES)]
    groups = [group for group in groups if group]
    results = run_forked([partial(_in_lockstep, gp, [runs[k] for k in group], vibration_data, kappa, seed)
                          for group in groups])
    by_run = {k: polished for group, part in zip(groups, results, strict=True)
              for k, polished in zip(group, part, strict=True)}
    return [by_run[k] for k in range(len(runs))]


def _in_lockstep(
    gp: TwoKernelGPR, runs: Sequence[tuple[float, GASettings | None, bool]], vibration_data: Sequence[float],
    kappa: float, seed: int,
) -> list[Polished]:
    """One :func:`polish` per ``(td_s, settings, cross_check)`` of ``runs``, all in one lockstep."""
    lo, hi = vibration_range(vibration_data)
    predict = _remembering(gp.predict)

    def pooled(X: NDArray[np.float64]) -> NDArray[np.float64]:
        mean, std = predict(X)
        return np.hstack([mean, std])  # (n, 4): the columns each target splits back

    def task(td: float, settings: GASettings | None, cross_check: bool) -> Callable[[BatchFitness], Polished]:
        def run(request: BatchFitness) -> Polished:
            def predict(X: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
                both = request(X)
                return both[:, :2], both[:, 2:]

            return _polish_one(predict, gp, td, lo, hi, kappa, settings, seed, cross_check)
        return run

    return run_in_lockstep(pooled, [task(*spec) for spec in runs])


def polish(
    gp: TwoKernelGPR,
    td_s: float,
    vibration_data: Sequence[float],
    *,
    kappa: float = 0.0,
    settings: GASettings | None = None,
    seed: int = 0,
    cross_check: bool = True,
) -> Polished:
    """Minimise the fused fitness of the fitted surrogate over its search box (docs/method.md §7).

    Parameters
    ----------
    gp : TwoKernelGPR
        Fitted surrogates of cycle time and vibration.
    td_s : float
        Required cycle time Td, s.
    vibration_data : sequence of float
        Measured vibrations (m/s²) whose range normalises Â (docs/method.md §6).
    kappa : float
        Safety margin in standard deviations of the predicted cycle time.
    settings, seed
        GA settings (paper defaults) and seed.
    cross_check : bool
        Also run :func:`cross_check_search` on the same function, and return its point where
        it is better.
    """
    lo, hi = vibration_range(vibration_data)
    return _polish_one(_remembering(gp.predict), gp, td_s, lo, hi, kappa, settings, seed, cross_check)


def tradeoff_curve(
    gp: TwoKernelGPR, vibration_data: Sequence[float], n_points: int = 12, *, kappa: float = 0.0,
    seed: int = 0, settings: GASettings = TRADEOFF_GA,
) -> list[dict[str, Any]]:
    """Least predicted vibration for each required cycle time across the data's range.

    Td runs over ``n_points`` values between the least and the largest measured cycle time;
    one :func:`polish` each (GA alone by default, :data:`TRADEOFF_GA`), side by side
    (:func:`polish_with_curve`). A larger Td admits
    every point a smaller one did, so the least vibration cannot rise with Td: where a GA run
    came out worse than the previous Td's optimum, that optimum is kept.

    Returns
    -------
    list of dict
        ``{"td_s", "vibration", "cycle_time", "params", "feasible"}`` per Td (s, m/s², s).
    """
    return polish_with_curve(gp, [], vibration_data, curve_points=n_points, kappa=kappa, seed=seed,
                             curve_settings=settings)[1]


def _curve_targets(gp: TwoKernelGPR, n_points: int) -> NDArray[np.float64]:
    """The curve's Td values: ``n_points`` from the least to the largest measured cycle time, s."""
    cycle_times = gp.Y_train_[:, 0]
    return np.linspace(cycle_times.min(), cycle_times.max(), n_points)


def _monotone_curve(targets: NDArray[np.float64], results: Sequence[Polished]) -> list[dict[str, Any]]:
    """The curve's points from its runs, each no louder than the previous Td's (see
    :func:`tradeoff_curve`)."""
    curve: list[dict[str, Any]] = []
    for td, best in zip(targets, results, strict=True):
        point = {"td_s": float(td), "vibration": best.predicted["vibration"],
                 "cycle_time": best.predicted["cycle_time"], "params": best.params,
                 "feasible": best.feasible}
        previous = curve[-1] if curve else None
        if previous and previous["feasible"] and previous["vibration"] < point["vibration"]:
            point = {**previous, "td_s": float(td)}
        curve.append(point)
    return curve
