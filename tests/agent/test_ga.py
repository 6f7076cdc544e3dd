"""The paper's GA (docs/method.md §7) on standard bounded test functions, its operators, and the
local searches of :mod:`agent.model.search` it shares with the model's proposal search."""

import numpy as np
import pytest

from agent.ga import (
    GASettings,
    feasible_mutation,
    minimize_ga,
    rank_expectation,
    scattered_crossover,
    stochastic_uniform,
)
from agent.model.search import multistart_lbfgsb, nelder_mead_polish, run_in_lockstep

BRANIN_BOX = [[-5.0, 0.0], [10.0, 15.0]]
BRANIN_MIN = 0.397887
HARTMANN3_MIN = -3.86278
_A = np.array([[3.0, 10, 30], [0.1, 10, 35], [3.0, 10, 30], [0.1, 10, 35]])
_C = np.array([1.0, 1.2, 3.0, 3.2])
_P = 1e-4 * np.array([[3689, 1170, 2673], [4699, 4387, 7470], [1091, 8732, 5547], [381, 5743, 8828]])


def branin(X):
    x1, x2 = X[:, 0], X[:, 1]
    return ((x2 - 5.1 / (4 * np.pi**2) * x1**2 + 5 / np.pi * x1 - 6) ** 2
            + 10 * (1 - 1 / (8 * np.pi)) * np.cos(x1) + 10)


def hartmann3(X):
    return -np.sum(_C * np.exp(-np.sum(_A * (X[:, None, :] - _P) ** 2, axis=2)), axis=1)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ga_finds_branin_and_hartmann3_optima(seed):
    calls = []

    def counted(X):
        calls.append(len(X))
        return branin(X)

    res = minimize_ga(counted, BRANIN_BOX, seed=seed)
    assert res.fitness == pytest.approx(BRANIN_MIN, abs=1e-4)
    assert calls[0] == 50 and calls[1] == 47  # whole population (less 3 elites) in one batch
    res3 = minimize_ga(hartmann3, [[0, 0, 0], [1, 1, 1]], seed=seed)
    assert res3.fitness == pytest.approx(HARTMANN3_MIN, abs=1e-4)
    assert res3.x == pytest.approx([0.114614, 0.555649, 0.852547], abs=2e-3)


def test_ga_without_hybrid_still_gets_close_and_history_is_monotone():
    res = minimize_ga(hartmann3, [[0, 0, 0], [1, 1, 1]], GASettings(hybrid=False), seed=3)
    assert res.fitness < HARTMANN3_MIN + 0.2
    assert all(b <= a for a, b in zip(res.history, res.history[1:], strict=False))  # elitism
    assert res.stop_reason in {"stall", "max_generations"}


def test_ga_is_seeded_and_stays_in_bounds():
    seen = []

    def spy(X):
        seen.append(X.copy())
        return branin(X)

    a = minimize_ga(spy, BRANIN_BOX, seed=7)
    b = minimize_ga(branin, BRANIN_BOX, seed=7)
    assert np.array_equal(a.x, b.x) and a.fitness == b.fitness
    allx = np.vstack(seen)
    assert np.all(allx >= np.array(BRANIN_BOX[0]) - 1e-12)
    assert np.all(allx <= np.array(BRANIN_BOX[1]) + 1e-12)


BOWL_CENTRE, WELL_CENTRE, WELL_WIDTH = np.array([0.8, 0.8, 0.8]), np.array([0.15, 0.2, 0.1]), 0.03


def bowl_and_well(X):
    """A broad bowl (minimum 0.02) times a narrow well to 0 far from it: a population drawn to
    the bowl never sees the well."""
    well = np.exp(-np.sum((X - WELL_CENTRE) ** 2, axis=1) / (2 * WELL_WIDTH**2))
    return (0.02 + np.sum((X - BOWL_CENTRE) ** 2, axis=1)) * (1 - well)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_seeded_point_whose_basin_the_population_left_is_polished_too(seed):
    """A seeded point two well widths from the well's bottom scores 1.05, far worse than the
    bowl's 0.02, so the GA's population leaves it and converges on the bowl (the GA alone ends
    there); the hybrid's Nelder-Mead from that seed finds the well (docs/method.md §7)."""
    box = [[0.0] * 3, [1.0] * 3]
    seed_point = WELL_CENTRE + np.array([2 * WELL_WIDTH, 0.0, 0.0])
    alone = minimize_ga(bowl_and_well, box, seed=seed)
    assert alone.fitness == pytest.approx(0.02, abs=1e-6)
    seeded = minimize_ga(bowl_and_well, box, seed=seed, initial=[seed_point])
    assert bowl_and_well(seed_point[None])[0] > 1.0 > 1e-6 > seeded.fitness
    np.testing.assert_allclose(seeded.x, WELL_CENTRE, atol=1e-3)


def test_multistart_lbfgsb_does_not_beat_the_ga():
    ga = minimize_ga(hartmann3, [[0, 0, 0], [1, 1, 1]], seed=0)
    _, lbfgsb = multistart_lbfgsb(hartmann3, [[0, 0, 0], [1, 1, 1]], n_starts=10)
    assert ga.fitness <= lbfgsb + 1e-3


def test_operators():
    rng = np.random.default_rng(0)
    f = np.array([3.0, 1.0, 2.0, 10.0])
    e = rank_expectation(f)
    assert e.sum() == pytest.approx(4.0) and np.argmax(e) == 1 and np.argmin(e) == 3
    picks = stochastic_uniform(e, 400, rng)
    counts = np.bincount(picks, minlength=4) / 400
    assert counts == pytest.approx(e / 4, abs=0.01)  # stochastic uniform: nearly exact shares
    a, b = np.zeros((100, 3)), np.ones((100, 3))
    child = scattered_crossover(a, b, rng)
    assert set(np.unique(child)) == {0.0, 1.0} and 0.3 < child.mean() < 0.7
    corner = np.full((200, 3), 0.999)
    moved = feasible_mutation(corner, 0.5, rng)
    assert np.all((moved >= 0) & (moved <= 1)) and not np.allclose(moved, corner)


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [({"population": 2}, "population"), ({"crossover_fraction": 1.5}, "crossover_fraction"),
     ({"elite_count": 60}, "elite_count"), ({"hybrid_xtol": 0.0}, "hybrid_xtol")],
)
def test_bad_settings(kwargs, needle):
    with pytest.raises(ValueError, match=needle):
        GASettings(**kwargs)


def test_bad_bounds_and_shape():
    with pytest.raises(ValueError, match="bounds"):
        minimize_ga(branin, [[0, 0], [0, 1]])
    with pytest.raises(ValueError, match="shape"):
        minimize_ga(lambda X: np.zeros(3), BRANIN_BOX)


class _Counting:
    """A batched fitness that records the size of every call."""

    def __init__(self, fitness):
        self.fitness, self.sizes = fitness, []

    def __call__(self, X):
        self.sizes.append(len(X))
        return self.fitness(np.atleast_2d(X))


def test_lockstep_searches_give_the_sequential_results_in_fewer_calls():
    starts = np.random.default_rng(0).random((4, 3))
    alone = [nelder_mead_polish(lambda u: float(hartmann3(u[None, :])[0]), x, 0.0) for x in starts]
    counting = _Counting(hartmann3)
    tasks = [lambda request, x=x: nelder_mead_polish(lambda u: float(request(u[None, :])[0]), x, 0.0)
             for x in starts]
    together = run_in_lockstep(counting, tasks)
    for (u1, f1, n1), (u2, f2, n2) in zip(alone, together, strict=True):
        np.testing.assert_array_equal(u1, u2)
        assert (f1, n1) == (f2, n2)
    assert sum(counting.sizes) == sum(n for *_, n in alone)  # every point asked for, once
    assert len(counting.sizes) == max(n for *_, n in alone)  # one call per round
    assert max(counting.sizes) == len(starts)


def test_lockstep_lbfgsb_pools_its_gradient_points():
    counting = _Counting(hartmann3)
    _x, f = multistart_lbfgsb(counting, [[0, 0, 0], [1, 1, 1]], n_starts=6, seed=3)
    assert f == pytest.approx(HARTMANN3_MIN, abs=1e-4)
    assert max(counting.sizes) > 6  # several starts' finite-difference points in one call


def test_lockstep_raises_the_first_error_after_every_task_ends():
    def broken(request):
        request(np.zeros((1, 3)))
        raise ValueError("task broke")

    def fine(request):
        return [float(request(np.full((1, 3), 0.5))[0]) for _ in range(3)]

    with pytest.raises(ValueError, match="task broke"):
        run_in_lockstep(hartmann3, [fine, broken, fine])

    def failing_fitness(X):
        raise ZeroDivisionError("surrogate failed")

    with pytest.raises(ZeroDivisionError, match="surrogate failed"):
        run_in_lockstep(failing_fitness, [fine, fine])
    assert run_in_lockstep(hartmann3, []) == []


def test_ctrl_c_in_the_caller_ends_every_task_before_it_is_raised():
    import _thread
    import signal
    import threading

    running: set[str] = set()

    def forever(request, interrupt: bool = False):
        running.add(threading.current_thread().name)
        try:
            if interrupt:  # Ctrl-C while the caller may still be starting the other tasks
                _thread.interrupt_main()
            while True:  # a search that would run for ever
                request(np.full((1, 3), 0.5))
        finally:
            running.discard(threading.current_thread().name)

    # interrupt_main acts only where SIGINT has Python's handler: a process started in the
    # background (as a CI job may be) inherits SIGINT ignored.
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        for first in (0, 2):  # the interrupting task first (the others not started yet) or last
            tasks = [forever, forever, forever]
            tasks[first] = lambda request: forever(request, interrupt=True)
            with pytest.raises(KeyboardInterrupt):
                run_in_lockstep(hartmann3, tasks)
            assert not running  # every task that ran has left, none still running
    finally:
        signal.signal(signal.SIGINT, previous)
