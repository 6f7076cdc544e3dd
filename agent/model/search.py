"""Local searches on the unit cube shared by the GA polish and the model's proposal search.

Nelder-Mead from distinct starts (derivative-free: the fused fitness steps at ``T = Td``,
docs/method.md §6), multi-start L-BFGS-B with numerical gradients (the GA's cross-check), and
:func:`run_in_lockstep`, which runs such sequential searches side by side and pools the
points they ask for into one batched call per round, so a surrogate's per-call overhead is
paid once for all of them.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import threading
from collections.abc import Callable, Sequence
from typing import TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

BatchFitness = Callable[[NDArray[np.float64]], NDArray[np.float64]]
T = TypeVar("T")
# Ours: run_in_lockstep's caller wakes this often while its tasks run, to see a Ctrl-C (a signal
# that the OS hands to a task's thread leaves a plain join asleep until that task ends).
JOIN_POLL_S = 0.1


def distinct_starts(pop: NDArray, order: NDArray, n: int, min_distance: float = 0.05,
                    taken: Sequence[NDArray] = ()) -> list[int]:
    """Up to ``n`` of the best individuals, each at least ``min_distance`` (unit cube) from the
    others and from the points ``taken`` (starts chosen elsewhere)."""
    chosen: list[int] = []
    for k in order:
        if all(np.linalg.norm(pop[k] - other) >= min_distance
               for other in itertools.chain(taken, (pop[c] for c in chosen))):
            chosen.append(int(k))
            if len(chosen) == n:
                break
    return chosen


def nelder_mead_polish(
    scalar: Callable[[NDArray], float], start: NDArray, start_f: float, maxfev: int | None = None,
    *, xatol: float = 1e-7, fatol: float = 1e-9,
) -> tuple[NDArray, float, int]:
    """Bounded Nelder-Mead polish in the unit cube; keeps the start if it does not improve.

    Derivative-free, so it copes with the fused fitness' step at ``T = Td`` (docs/method.md §6).
    ``maxfev`` defaults to 400 calls per input; it stops earlier when the simplex spans less
    than ``xatol`` (unit cube) and its values less than ``fatol`` (scipy's criteria). Returns
    ``(x, f, calls)``.
    """
    from scipy.optimize import minimize

    res = minimize(scalar, start, method="Nelder-Mead", bounds=[(0.0, 1.0)] * start.size,
                   options={"xatol": xatol, "fatol": fatol, "maxfev": maxfev or 400 * start.size,
                            "initial_simplex": _simplex(start)})
    if res.fun < start_f:
        return np.clip(res.x, 0.0, 1.0), float(res.fun), int(res.nfev)
    return start, start_f, int(res.nfev)


def _simplex(start: NDArray, size: float = 0.02) -> NDArray:
    """A small simplex around ``start`` that stays inside the unit cube."""
    vertices = [start]
    for d in range(start.size):
        vertex = start.copy()
        vertex[d] = vertex[d] + size if vertex[d] + size <= 1.0 else vertex[d] - size
        vertices.append(vertex)
    return np.array(vertices)


def multistart_lbfgsb(
    fitness: BatchFitness, bounds: ArrayLike, n_starts: int = 20, seed: int = 0,
    starts: ArrayLike | None = None,
) -> tuple[NDArray[np.float64], float]:
    """Best of ``n_starts`` L-BFGS-B runs (numerical gradients) from random points in the box,
    or from ``starts`` (k, d), in the caller's units, when given.

    The cross-check of the GA (issue: the GA must not be beaten by more than 0.1 %).
    """
    from scipy.optimize import minimize

    box = np.asarray(bounds, dtype=float)
    lo, width = box[0], box[1] - box[0]
    rng = np.random.default_rng(seed)
    unit_starts = (rng.random((n_starts, box.shape[1])) if starts is None
                   else np.clip((np.atleast_2d(np.asarray(starts, dtype=float)) - lo) / width, 0.0, 1.0))

    def finite(values: NDArray) -> NDArray:
        return np.where(np.isfinite(values), values, 1e12)

    def batch(unit: NDArray) -> NDArray:
        return finite(np.asarray(fitness(lo + unit * width), dtype=float).reshape(-1))

    def run(start: NDArray) -> Callable[[BatchFitness], object]:
        def task(request: BatchFitness) -> object:
            # The finite-difference points of each gradient go to ``request`` together.
            return minimize(lambda u: float(request(u[None, :])[0]), start, method="L-BFGS-B",
                            bounds=[(0.0, 1.0)] * box.shape[1],
                            options={"workers": lambda _fun, points: list(request(np.array(list(points))))})
        return task

    best_u, best_f = None, math.inf
    for res in run_in_lockstep(batch, [run(start) for start in unit_starts]):
        if res.fun < best_f:
            best_u, best_f = res.x, float(res.fun)
    assert best_u is not None
    return lo + best_u * width, best_f


class LockstepStopped(RuntimeError):
    """Raised by a task's ``request`` once :func:`run_in_lockstep`'s caller was interrupted."""


class _Lockstep:
    """Pools the points of tasks in threads: a round ends when every running task waits.

    One lock; each task waits on its own condition of it, so an answer wakes only its task
    (one shared condition woke every waiting thread at every request: with tens of tasks, most
    of a polish's CPU). The thread that completes a round (the last task to ask, or a task
    that finishes while all the others wait) evaluates it itself: handing each round to a
    serving thread and back cost about a millisecond of thread wake-ups per round, and the
    tail of a polish is hundreds of rounds of one or two Nelder-Mead points.
    """

    def __init__(self, fitness: BatchFitness, n_tasks: int) -> None:
        self.fitness = fitness
        self.running = n_tasks
        self.asked: dict[int, NDArray[np.float64]] = {}
        self.answers: dict[int, NDArray[np.float64]] = {}
        self.error: BaseException | None = None  # the fitness's: answers no task, raised to the caller
        self.stopped = False  # the caller was interrupted: every request raises from now on
        self.lock = threading.Lock()
        self.tasks = [threading.Condition(self.lock) for _ in range(n_tasks)]

    def _evaluate_if_round_complete(self) -> None:
        """With the lock held: evaluate the round when every running task has asked, and
        wake the tasks it answers."""
        if not self.asked or len(self.asked) < self.running:
            return
        tasks = sorted(self.asked)
        points = [self.asked.pop(k) for k in tasks]
        try:
            values = np.asarray(self.fitness(np.vstack(points)), dtype=float)
        except BaseException as exc:
            self.error = exc
            for waiting in self.tasks:
                waiting.notify()
            raise
        for k, part in zip(tasks, np.split(values, np.cumsum([len(x) for x in points])[:-1]), strict=True):
            self.answers[k] = part
            self.tasks[k].notify()

    def request(self, task: int, points: NDArray[np.float64]) -> NDArray[np.float64]:
        with self.lock:
            if self.stopped:
                raise LockstepStopped("the searches were stopped")
            self.asked[task] = np.atleast_2d(points)
            self._evaluate_if_round_complete()
            while task not in self.answers and self.error is None and not self.stopped:
                self.tasks[task].wait()
            if self.error is not None:
                raise RuntimeError("the pooled fitness evaluation failed")
            if self.stopped:
                raise LockstepStopped("the searches were stopped")
            return self.answers.pop(task)

    def stop(self) -> None:
        """End every task at its next request (or now, where it waits for one)."""
        with self.lock:
            self.stopped = True
            for waiting in self.tasks:
                waiting.notify()

    def finished(self) -> None:
        with self.lock:
            self.running -= 1
            self._evaluate_if_round_complete()


def run_in_lockstep(fitness: BatchFitness, tasks: Sequence[Callable[[BatchFitness], T]]) -> list[T]:
    """Run sequential searches side by side, pooling the points they ask for.

    Each task gets ``request(X) -> values`` (``X`` of shape (k, d); values of shape (k, ...),
    the rows of ``fitness`` for its points) and calls it as often as it likes, e.g. inside a
    scipy optimiser. The tasks run in threads; once every unfinished task is waiting for its
    values, all their points are evaluated in one ``fitness`` call (by the thread that
    completed the round) and answered. A task sees exactly the values it would see alone (for
    a ``fitness`` whose value at a point does not depend on the batch), so results are those
    of running the tasks one after the other, with one batched call per round instead of one
    call per point: a surrogate's per-call overhead is paid once for all tasks.

    Returns
    -------
    list
        The tasks' results, in order. The first exception of a task (or of ``fitness``) is
        raised after every task has ended. An interruption of the caller (Ctrl-C) ends every
        task at its next request (:class:`LockstepStopped`) and is raised once they all have.
    """
    pool = _Lockstep(fitness, len(tasks))
    results: list[T | None] = [None] * len(tasks)
    errors: list[BaseException] = []

    def work(k: int, task: Callable[[BatchFitness], T]) -> None:
        try:
            results[k] = task(lambda X: pool.request(k, X))
        except BaseException as exc:  # re-raised in the caller's thread below
            errors.append(exc)
        finally:
            try:
                pool.finished()  # may evaluate the round the others wait on
            except BaseException as exc:
                errors.append(exc)

    threads = [threading.Thread(target=work, args=(k, task), daemon=True) for k, task in enumerate(tasks)]
    starting: list[threading.Thread] = []
    try:
        for thread in threads:
            starting.append(thread)  # before start(): a Ctrl-C can land inside it, the thread running
            thread.start()
        for thread in threads:
            while thread.is_alive():  # a join with a timeout wakes for Ctrl-C; a plain one may not
                thread.join(JOIN_POLL_S)
    except BaseException:
        # Ctrl-C in the caller's thread, while it starts the tasks or waits for them: the
        # started ones end at their next request (the others never run), before the interpreter
        # may shut down under them (threads left inside torch abort the process).
        pool.stop()
        for thread in starting:
            # RuntimeError: its start() was interrupted before it ran; it ends at its first request.
            with contextlib.suppress(RuntimeError):
                thread.join()
        raise
    if pool.error is not None:
        raise pool.error
    if errors:
        raise errors[0]
    return results  # type: ignore[return-value]
