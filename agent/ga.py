"""Real-coded genetic algorithm with the paper's settings (docs/method.md §7, MATLAB ``ga``).

Reference: the paper optimises its fused fitness with MATLAB's ``ga``: population 50,
stochastic-uniform selection, scattered crossover, adaptive-feasible mutation, crossover
fraction 0.8, function tolerance 1e-6; it converged in about 10 generations. This module
reproduces those operators on a box:

* **fitness scaling** by rank (expectation ∝ 1/√rank), as MATLAB's default;
* **stochastic uniform selection**: parents laid on a line in proportion to their
  expectation, one random start, equal steps;
* **elitism**: the best ``elite_count`` pass unchanged;
* **scattered crossover**: each gene from one of two parents by a random mask;
* **adaptive feasible mutation**: a random direction with a step that doubles after a
  generation that improved the best fitness and halves otherwise, shortened so the child
  stays inside the bounds;
* **stop** when the best fitness changed by less than ``function_tolerance`` (relative,
  averaged) over ``stall_generations``, or at ``max_generations``.

The whole population is evaluated in one call, so a surrogate predicts it in one batch; the
local searches that ask for one point at a time (the Nelder-Mead hybrid from several starts,
the multi-start L-BFGS-B) run side by side and pool their points into one call per round
(:func:`agent.model.search.run_in_lockstep`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agent.model.search import BatchFitness, distinct_starts, nelder_mead_polish, run_in_lockstep

# Ours: mutation step (fraction of the box edge) grows after a generation that improved the best
# fitness and shrinks otherwise; the floor keeps some exploration alive during a stall.
STEP_GROW = 2.0
STEP_SHRINK = 0.75
MIN_STEP = 1e-4
# Ours: the hybrid polish starts from this many of the best, mutually distant, individuals: a
# population that has not fully converged may hold the best basin in its second member.
HYBRID_STARTS = 3


@dataclass(frozen=True)
class GASettings:
    """GA options; defaults are the paper's (docs/method.md §7) unless marked otherwise."""

    population: int = 50  # paper
    crossover_fraction: float = 0.8  # paper
    elite_count: int = 3  # MATLAB default: ceil(0.05 · population)
    function_tolerance: float = 1e-6  # paper
    stall_generations: int = 20  # ours: twice the ~10 generations the paper needed
    max_generations: int = 300  # MATLAB default: 100 · number of variables
    initial_step: float = 0.25  # ours: mutation step as a fraction of the box edge
    hybrid: bool = True  # ours, like MATLAB's HybridFcn: bounded Nelder-Mead from the GA's best
    hybrid_xtol: float = 1e-4  # MATLAB fminsearch's TolX, on the unit cube (0.2 mm/s of a 2000 mm/s edge)

    def __post_init__(self) -> None:
        if self.population < 4:
            raise ValueError(f"population must be >= 4, got {self.population}")
        if not 0.0 <= self.crossover_fraction <= 1.0:
            raise ValueError(f"crossover_fraction must be in [0, 1], got {self.crossover_fraction}")
        if not 0 <= self.elite_count < self.population:
            raise ValueError(f"elite_count must be in [0, population), got {self.elite_count}")
        if self.stall_generations < 1 or self.max_generations < 1:
            raise ValueError("stall_generations and max_generations must be >= 1")
        if not self.hybrid_xtol > 0:
            raise ValueError(f"hybrid_xtol must be > 0, got {self.hybrid_xtol}")


@dataclass(frozen=True)
class GAResult:
    """Outcome of :func:`minimize_ga`.

    Attributes
    ----------
    x : ndarray of shape (d,)
        Best point found, in the caller's units.
    fitness : float
        Its fitness.
    generations, evaluations : int
        Generations run and fitness evaluations spent.
    history : list of float
        Best fitness after each generation.
    stop_reason : str
        ``"stall"`` or ``"max_generations"``.
    """

    x: NDArray[np.float64]
    fitness: float
    generations: int
    evaluations: int
    history: list[float] = field(default_factory=list)
    stop_reason: str = "stall"


def rank_expectation(fitness: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rank fitness scaling: expectation ∝ 1/√rank, summing to the population size."""
    ranks = np.empty(fitness.size)
    ranks[np.argsort(fitness, kind="stable")] = np.arange(1, fitness.size + 1)
    raw = 1.0 / np.sqrt(ranks)
    return raw * fitness.size / raw.sum()


def stochastic_uniform(expectation: NDArray[np.float64], n: int, rng: np.random.Generator) -> NDArray:
    """Indices of ``n`` parents: equal steps along the line of expectations, one random start."""
    edges = np.cumsum(expectation)
    step = edges[-1] / n
    pointers = rng.uniform(0.0, step) + step * np.arange(n)
    return np.minimum(np.searchsorted(edges, pointers, side="right"), expectation.size - 1)


def scattered_crossover(parents_a: NDArray, parents_b: NDArray, rng: np.random.Generator) -> NDArray:
    """Children taking each gene from parent a or b by a random binary mask (shape (n, d))."""
    mask = rng.random(parents_a.shape) < 0.5
    return np.where(mask, parents_a, parents_b)


def feasible_mutation(parents: NDArray, step: float, rng: np.random.Generator) -> NDArray:
    """Move each parent (unit cube, shape (n, d)) by ``step`` along a random direction.

    The step is shortened where needed so every child stays in ``[0, 1]^d``.
    """
    direction = rng.normal(size=parents.shape)
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    step = step * rng.exponential(size=(parents.shape[0], 1))  # a spread of scales around step
    with np.errstate(divide="ignore", invalid="ignore"):
        room = np.where(direction > 0, (1.0 - parents) / direction,
                        np.where(direction < 0, -parents / direction, np.inf))
    length = np.minimum(step, room.min(axis=1, initial=np.inf)[:, None])
    return np.clip(parents + length * direction, 0.0, 1.0)


def _stalled(history: list[float], window: int, tol: float) -> bool:
    if len(history) <= window:
        return False
    old, new = history[-window - 1], history[-1]
    change = abs(old - new) / max(1.0, abs(old))  # relative change, averaged over the window
    return change / window <= tol


def minimize_ga(
    fitness: BatchFitness,
    bounds: ArrayLike,
    settings: GASettings | None = None,
    seed: int = 0,
    initial: ArrayLike | None = None,
) -> GAResult:
    """Minimise a batched fitness over a box with the paper's GA (docs/method.md §7).

    Parameters
    ----------
    fitness : callable
        ``fitness(X)`` with ``X`` of shape ``(n, d)`` in the caller's units returns shape
        ``(n,)``; called once per generation with the whole population.
    bounds : array_like of shape (2, d)
        Lower and upper bounds.
    settings : GASettings, optional
        Defaults to the paper's settings.
    seed : int
        Seed of the generator; the same seed gives the same result.
    initial : array_like of shape (m, d), optional
        Points seeded into the first population (e.g. the best trials), clipped to the box.

    Returns
    -------
    GAResult
    """
    settings = settings or GASettings()
    box = np.asarray(bounds, dtype=float)
    if box.ndim != 2 or box.shape[0] != 2 or not np.all(box[0] < box[1]):
        raise ValueError(f"bounds must have shape (2, d) with lower < upper, got {box.tolist()}")
    lo, width = box[0], box[1] - box[0]
    rng = np.random.default_rng(seed)
    n, d = settings.population, box.shape[1]

    def evaluate(unit: NDArray) -> NDArray:
        values = np.asarray(fitness(lo + unit * width), dtype=float).reshape(-1)
        if values.shape != (unit.shape[0],):
            raise ValueError(f"fitness returned shape {values.shape}, expected ({unit.shape[0]},)")
        return np.where(np.isfinite(values), values, np.inf)

    pop = rng.random((n, d))
    n_seeded = 0
    if initial is not None:
        seeds = np.clip((np.atleast_2d(np.asarray(initial, dtype=float)) - lo) / width, 0.0, 1.0)
        n_seeded = min(len(seeds), n)
        pop[:n_seeded] = seeds[:n]
    scores = evaluate(pop)
    seeded, seeded_scores = pop[:n_seeded].copy(), scores[:n_seeded].copy()
    evaluations, step = n, settings.initial_step
    n_cross = round(settings.crossover_fraction * (n - settings.elite_count))
    n_mut = n - settings.elite_count - n_cross
    history = [float(scores.min())]
    stop = "max_generations"
    for _ in range(settings.max_generations):
        order = np.argsort(scores, kind="stable")
        parents = pop[stochastic_uniform(rank_expectation(scores), 2 * n_cross + n_mut, rng)]
        children = np.vstack([
            pop[order[: settings.elite_count]],
            scattered_crossover(parents[:n_cross], parents[n_cross : 2 * n_cross], rng),
            feasible_mutation(parents[2 * n_cross :], step, rng),
        ])
        child_scores = evaluate(children[settings.elite_count :])
        evaluations += child_scores.size
        pop = children
        scores = np.concatenate([scores[order[: settings.elite_count]], child_scores])
        best = float(scores.min())
        step = min(step * STEP_GROW, 1.0) if best < history[-1] else max(step * STEP_SHRINK, MIN_STEP)
        history.append(best)
        if _stalled(history, settings.stall_generations, settings.function_tolerance):
            stop = "stall"
            break
    order = np.argsort(scores, kind="stable")
    best_u, best_f = pop[order[0]], float(scores[order[0]])
    if settings.hybrid:
        def hybrid(start: NDArray, start_f: float) -> Callable[[BatchFitness], tuple[NDArray, float, int]]:
            # It stops when the simplex is within hybrid_xtol and its values within the GA's own
            # function tolerance: tighter, it crawls along the fitness' step at T = Td for
            # hundreds of calls that improve F by < 1e-5.
            return lambda request: nelder_mead_polish(lambda u: float(request(u[None, :])[0]), start,
                                                      start_f, xatol=settings.hybrid_xtol,
                                                      fatol=settings.function_tolerance)

        chosen = distinct_starts(pop, order, HYBRID_STARTS)
        # The seeded points start a polish too where the population left their basin: a GA drawn
        # to the basin of many good trials can lose a better one beside the constraint that one
        # trial found (docs/method.md §7).
        away = distinct_starts(seeded, np.argsort(seeded_scores, kind="stable"), n_seeded,
                               taken=[pop[k] for k in chosen])
        starts = [(pop[k], float(scores[k])) for k in chosen]
        starts += [(seeded[k], float(seeded_scores[k])) for k in away]
        polished = run_in_lockstep(evaluate, [hybrid(u, f) for u, f in starts])
        for u, f, used in polished:
            evaluations += used
            if f < best_f:
                best_u, best_f = u, f
    return GAResult(lo + best_u * width, best_f, len(history) - 1, evaluations, history, stop)
