"""Independent jobs side by side in forked processes: one core each.

A polish of several required cycle times is a dozen searches on one fitted surrogate, CPU-bound
Python whose threads share one core under the GIL. A forked child inherits the surrogate as it
is in memory (nothing is pickled on the way in; a fork of a process with torch loaded and its
exit cost 20–40 ms on the 2-core machine, against seconds of polish); only each job's result
comes back, pickled through a pipe. Where the platform cannot fork (Windows), and inside a
forked job itself, the jobs run one after the other in that process, with the same results.

A fork copies only the thread that forks: a lock that another thread of the parent held at that
moment (a test runner's I/O thread, a numeric library's pool) stays locked in the child, and a
child that needs it hangs. That happened once in the suite (a polish's child never answered, in
a pytest-xdist worker). So a child that has not answered long after this process's own job
ended (:data:`PATIENCE_FACTOR` times that job's time, at least :data:`PATIENCE_MIN_S`) is
stopped and its job run here instead: the same result (the jobs are pure), later, and a warning.
"""

from __future__ import annotations

import logging
import multiprocessing
import signal
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from multiprocessing.connection import Connection
from typing import Any, TypeVar

T = TypeVar("T")
log = logging.getLogger(__name__)
# Ours: how long a child may take beyond this process's own job before its job is run here: the
# jobs are of one size (a polish splits its searches evenly), so a child that is ten times slower
# than the parent's own job is stuck, not slow; but never less than a minute (a loaded machine).
PATIENCE_FACTOR = 10.0
PATIENCE_MIN_S = 60.0
_in_forked_job = False  # set in a child: a job's own run_forked runs its jobs there, one by one


class ForkedJobError(RuntimeError):
    """A job's process ended without an answer (killed, or its result could not be pickled)."""


def run_forked(jobs: Sequence[Callable[[], T]]) -> list[T]:
    """The results of ``jobs``, in order: each but the last in a forked child process, the last
    in this one meanwhile.

    A job sees the memory of this process as it was at the fork; what it changes there stays
    in its child. The first exception of a job (in job order) is raised here once every job
    has ended; a child that dies without an answer raises :class:`ForkedJobError`, one that has
    not answered long after this process's own job ended is stopped and its job run here (the
    module docstring). Ctrl-C (or an exit) in this process stops the children.
    """
    if len(jobs) < 2 or _in_forked_job or "fork" not in multiprocessing.get_all_start_methods():
        return [job() for job in jobs]
    context = multiprocessing.get_context("fork")
    children: list[tuple[multiprocessing.process.BaseProcess, Connection]] = []
    try:
        with _interrupts_after_forking():
            for job in jobs[:-1]:
                receive, send = context.Pipe(duplex=False)
                child = context.Process(target=_answer, args=(job, send), daemon=True)
                child.start()
                send.close()  # the child holds the sending end: its exit closes the pipe
                children.append((child, receive))
        started = time.monotonic()
        own: tuple[str, Any] = _outcome(jobs[-1])
        deadline = time.monotonic() + max(PATIENCE_MIN_S, PATIENCE_FACTOR * (time.monotonic() - started))
        outcomes = [_collected(child, receive, job, deadline)
                    for (child, receive), job in zip(children, jobs[:-1], strict=True)] + [own]
    finally:
        for child, receive in children:
            if child.is_alive():
                child.terminate()
            child.join()
            receive.close()
    for kind, value in outcomes:
        if kind == "error":
            raise value
    return [value for _, value in outcomes]


@contextmanager
def _interrupts_after_forking() -> Iterator[None]:
    """Hold a Ctrl-C that arrives in the block until its end, then raise it as the handler
    before would have (in the main thread; elsewhere signals are not delivered to Python).

    ``os.fork`` runs the at-fork handlers that libraries register (logging's, filelock's, …) as
    Python code, and an exception raised in one is printed as "Exception ignored" and dropped:
    a Ctrl-C that landed there was lost, and the polish ran on to its end."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    held: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, _frame: held.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if held:
        if callable(previous):
            previous(signal.SIGINT, None)  # Python's default handler raises KeyboardInterrupt
        elif previous == signal.SIG_DFL:
            signal.raise_signal(signal.SIGINT)


def _outcome(job: Callable[[], T]) -> tuple[str, Any]:
    """``("result", value)``, or ``("error", exception)`` for an exception (not for Ctrl-C or
    an exit, which end the caller)."""
    try:
        return "result", job()
    except Exception as exc:
        return "error", exc


def _answer(job: Callable[[], Any], send: Connection) -> None:
    """The child's whole life: run ``job`` and send its outcome."""
    global _in_forked_job
    _in_forked_job = True  # a daemonic process may not start processes of its own
    # Ctrl-C reaches the whole process group: the parent stops its children itself (SIGTERM,
    # run_forked's finally), so a child must not print a KeyboardInterrupt traceback of its own.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    outcome = _outcome(job)
    try:
        send.send(outcome)
    except Exception as exc:  # the result or the exception does not pickle
        send.send(("error", ForkedJobError(f"a forked job's {outcome[0]} could not be sent back: "
                                           f"{type(exc).__name__}: {exc}")))
    finally:
        send.close()


def _collected(child: multiprocessing.process.BaseProcess, receive: Connection, job: Callable[[], Any],
               deadline: float) -> tuple[str, Any]:
    """The outcome a child sent, or an error naming how it ended without one; where it has sent
    nothing by ``deadline`` (``time.monotonic``), ``job``'s outcome computed here."""
    try:
        if not receive.poll(max(0.0, deadline - time.monotonic())):
            child.terminate()
            log.warning("a forked job's process (pid %d) did not answer in time; its job runs here instead",
                        child.pid)
            return _outcome(job)
        return receive.recv()
    except EOFError:
        child.join()
        return "error", ForkedJobError(f"a forked job's process (pid {child.pid}) ended with exit code "
                                       f"{child.exitcode} before sending its result")
    except Exception as exc:  # what it sent does not unpickle here (an exception's own arguments)
        return "error", ForkedJobError(f"a forked job's answer could not be read: "
                                       f"{type(exc).__name__}: {exc}")
