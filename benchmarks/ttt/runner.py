"""Tasks, their cache files and the executors that run them.

One task is one (problem, Td, method, seed, budget). Its result is one small JSON file under
the cache directory (``<problem>/<td>/<method>/b<budget>-s<seed>.json``), written atomically
by the parent process as soon as the task ends, so an interrupted run resumes where it
stopped: a task whose file exists and matches the task's spec is not run again.

Tasks run in worker processes: :class:`concurrent.futures.ProcessPoolExecutor` (spawned, one
torch thread each), or, with a Dask scheduler address, Dask's ``concurrent.futures`` executor
(``distributed.Client(...).get_executor()``); the same submit/as_completed code drives both.
"""

from __future__ import annotations

import functools
import hashlib
import json
import multiprocessing
import os
import platform
import tempfile
import threading
import time
import traceback
import warnings
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Executor, Future, ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from benchmarks.ttt.methods import METHODS, REPEATS, Task
from benchmarks.ttt.problems import Problem, ground_truth

# Ours: bump when a trace's meaning changes, so cached results are recomputed.
TRACE_VERSION = 1
ROOT = Path(__file__).resolve().parents[2]
# The code a result depends on: hashed into every result (not into the cache key, so editing
# the agent does not throw hours of results away; the report lists the versions it mixes).
CODE_DIRS = ("agent", "adapters", "objectives", "benchmarks/ttt")
_CODE_VERSION: str | None = None
# Ours: how often a worker checks that its parent is alive (exit_with_parent).
PARENT_POLL_S = 1.0


def code_version() -> str:
    """Short sha256 of the sources in :data:`CODE_DIRS`, taken once per process (at its first
    task, i.e. about when the process imported them)."""
    global _CODE_VERSION
    if _CODE_VERSION is None:
        digest = hashlib.sha256()
        for folder in CODE_DIRS:
            for path in sorted((ROOT / folder).rglob("*.py")):
                digest.update(str(path.relative_to(ROOT)).encode())
                digest.update(path.read_bytes())
        _CODE_VERSION = digest.hexdigest()[:12]
    return _CODE_VERSION


@functools.cache
def cpu_model() -> str:
    """The CPU the campaigns run on (``/proc/cpuinfo``'s model name, else ``platform``'s; read
    once per process): the
    same code on another CPU rounds its vector maths otherwise in the last bit, and a
    campaign's search amplifies that, so a run elsewhere is another draw of each campaign."""
    try:
        for line in Path("/proc/cpuinfo").read_text(encoding="utf-8", errors="replace").splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def task_spec(task: Task) -> dict[str, Any]:
    """What a cached result must match to be reused."""
    return {"version": TRACE_VERSION, "problem": task.problem.name,
            "problem_hash": task.problem.spec_hash(), "td_label": task.td_label,
            "td_s": task.td_s, "method": task.method, "seed": task.seed,
            "budget": task.budget, "repeats": REPEATS}


def cache_path(cache_dir: Path, task: Task) -> Path:
    return cache_dir / f"{task.key()}.json"


def load_cached(cache_dir: Path, task: Task) -> dict[str, Any] | None:
    """The cached result of ``task``, or None if absent, unreadable or for another spec."""
    path = cache_path(cache_dir, task)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if data.get("spec") == task_spec(task) else None


def write_json(path: Path, data: Any, indent: int | None = None) -> None:
    """Write JSON atomically (temporary file in the same folder, then rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as handle:
            json.dump(data, handle, indent=indent, allow_nan=False)
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; these are results to share
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


# ------------------------------------------------------------------ work in a worker


def exit_with_parent(poll_s: float = PARENT_POLL_S) -> threading.Thread:
    """Leave this process (``os._exit``) once its parent has gone, checked every ``poll_s``.

    A benchmark stopped by a signal (``kill``, a closed terminal) ends without shutting its
    pool down: its spawned workers would finish their task and then wait for the next one
    forever, each holding the hundreds of MB a campaign left behind. The parent's death
    re-parents them, which changes ``os.getppid()``. Returns the (daemon) watching thread.
    """
    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(poll_s)
        os._exit(1)

    watcher = threading.Thread(target=watch, name="exit-with-parent", daemon=True)
    watcher.start()
    return watcher


def init_worker() -> None:
    """Per-process set-up: one BLAS/torch thread (2 workers on 2 cores), quiet libraries, and
    an exit when the parent has gone (:func:`exit_with_parent`).

    Warnings are silenced too: BoTorch's "ABNORMAL line search" and jitter warnings fire on
    most proposals (see agent.ax_engine) and would bury the progress log.
    """
    exit_with_parent()
    warnings.filterwarnings("ignore")
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("MKL_NUM_THREADS", "1")
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
    # numpy's and scipy's OpenBLAS were loaded with the worker's imports, before the variables
    # above: limit their pools now. Two threads per worker on a machine the other worker keeps
    # busy made the frame fit's small SVDs twice as slow (60 against 31 µs, 200 × 6).
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)
    from agent.allocator import keep_freed_memory
    from benchmarks.ttt.methods import quiet_libraries

    quiet_libraries()
    keep_freed_memory()  # as the quietframe command does


def run_task(task: Task) -> dict[str, Any]:
    """Run one task; returns ``{"spec", "trace"}`` or ``{"spec", "error"}`` (never raises)."""
    init_worker()
    started = time.perf_counter()
    code = code_version()
    try:
        trace = METHODS[task.method].run(task)
        return {"spec": task_spec(task), "code": code, "cpu": cpu_model(), "trace": trace}
    except Exception as exc:  # a failed task is reported, the others go on
        return {"spec": task_spec(task), "error": f"{type(exc).__name__}: {exc}",
                "traceback": traceback.format_exc(limit=8),
                "wall_s": time.perf_counter() - started}


def run_ground_truth(problem: Problem, td_s: float) -> dict[str, Any]:
    """:func:`benchmarks.ttt.problems.ground_truth` in a worker."""
    init_worker()
    return ground_truth(problem, td_s)


# ------------------------------------------------------------------ executors


@contextmanager
def executor(workers: int, dask_scheduler: str | None = None) -> Iterator[Executor]:
    """A ``concurrent.futures`` executor: local processes, or a Dask cluster's workers.

    Parameters
    ----------
    workers : int
        Local worker processes (ignored with Dask: the cluster decides).
    dask_scheduler : str, optional
        Address of a running ``dask.distributed`` scheduler, e.g. ``tcp://10.0.0.5:8786``.
        Dask is imported only then (``pip install distributed``).
    """
    if dask_scheduler:
        try:
            from distributed import Client
        except ImportError as exc:
            raise SystemExit("--dask-scheduler needs dask.distributed: pip install distributed") from exc
        client = Client(dask_scheduler)
        try:
            client.run(init_worker)
            yield client.get_executor(pure=False)
        finally:
            client.close()
        return
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                               initializer=init_worker)
    try:
        yield pool
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def run_all(pool: Executor, tasks: Iterable[Task], cache_dir: Path,
            on_done: Callable[[Task, dict[str, Any]], None]) -> list[dict[str, Any]]:
    """Submit every task, write each result to its cache file as it ends, call ``on_done``.

    Returns the error records of failed tasks (they are not cached, so a rerun retries them).
    """
    futures: dict[Future[dict[str, Any]], Task] = {pool.submit(run_task, task): task for task in tasks}
    errors = []
    for future in as_completed(futures):
        task = futures[future]
        try:
            result = future.result()
        except Exception as exc:  # the worker process died
            result = {"spec": task_spec(task), "error": f"{type(exc).__name__}: {exc}"}
        if "trace" in result:
            write_json(cache_path(cache_dir, task), result)
        else:
            errors.append({"task": task.key(), **{k: v for k, v in result.items() if k != "spec"}})
        on_done(task, result)
    return errors
