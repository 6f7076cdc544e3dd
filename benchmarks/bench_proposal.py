"""Time to propose a candidate at 10, 30 and 100 completed trials (issue 4's speed target).

Run: ``.venv/bin/python -m benchmarks.bench_proposal``. Simulates noise-free trials of the
default cell at seeded random points, then times one plain-surrogate proposal as a campaign
makes it — the two GPs fitted to the trials, then :func:`agent.model.acquisition.propose`
(log-EI, gradient search) — for both objectives. Prints a table and writes
``benchmarks/results/proposal.md``.
"""

from __future__ import annotations

import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np

from adapters.simulated import SimulatedCell
from agent.config import Config
from agent.logs import quiet_libraries

SIZES = (10, 30, 100)
REPEATS = 5  # proposals timed per size and objective (median reported)
RESULTS = Path(__file__).parent / "results" / "proposal.md"
SEM = (5e-4, 0.01)  # s, m/s²: the standard errors the trials are given


def simulated_trials(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``X`` (n, 3), ``Y`` and ``Yvar`` (n, 2) of ``n`` noise-free trials of the default cell
    at seeded uniform random points."""
    config = Config()
    box = np.array([config.search.v, config.search.a, config.search.j]).T
    X = box[0] + np.random.default_rng(seed).random((n, 3)) * (box[1] - box[0])
    Y = np.array([SimulatedCell(seed=seed).true_features(x) for x in X])
    return X, Y, np.tile(np.square(SEM), (n, 1))


def plain_proposal(objective: str, n: int, seed: int = 0) -> None:
    """One plain-surrogate proposal at ``n`` trials, its GP fit included."""
    from agent.model.acquisition import propose
    from agent.model.surrogate import TwoKernelGPR

    config = Config()
    gp = TwoKernelGPR(config.search.bounds(), seed=seed).fit(*simulated_trials(n, seed))
    propose(gp, config.objective.cycle_time_max_s, seed=seed, objective=objective)


def time_proposals(objective: str, n: int) -> tuple[list[float], list[float]]:
    """Wall and CPU seconds of ``REPEATS`` proposals at ``n`` completed trials (first one warms
    up); on a shared machine the CPU seconds are close to an idle machine's wall."""
    plain_proposal(objective, n)
    walls, cpus = [], []
    for _ in range(REPEATS):
        start, start_cpu = time.perf_counter(), time.process_time()
        plain_proposal(objective, n)
        walls.append(time.perf_counter() - start)
        cpus.append(time.process_time() - start_cpu)
    return walls, cpus


def main() -> None:
    quiet_libraries(load_ax=False)
    rows = []
    for n in SIZES:
        row = [str(n)]
        for objective in ("fused", "constrained"):
            walls, cpus = time_proposals(objective, n)
            row.append(f"{statistics.median(walls):.2f} ({min(walls):.2f}–{max(walls):.2f}) / "
                       f"{statistics.median(cpus):.2f}")
        rows.append(row)
        print(f"{n:>4} trials: fused {row[1]} s, constrained {row[2]} s", flush=True)
    load = os.getloadavg()[0]
    lines = [
        "# Time to propose one candidate",
        "",
        f"`python -m benchmarks.bench_proposal`; {platform.python_version()}, {os.cpu_count()} cores, "
        f"load average {load:.1f} when it ran. Median (min–max) wall seconds of {REPEATS} proposals "
        "/ median CPU seconds (close to an idle machine's wall); plain surrogate, the GP fit included "
        "(as a campaign refits before each proposal), the search of agent/model/acquisition.py "
        "(L-BFGS-B from the best of 768 candidates).",
        "",
        "| completed trials | fused (log-EI of −F) | constrained (log-EI of −A, T ≤ Td) |",
        "| ---: | ---: | ---: |",
        *[f"| {' | '.join(r)} |" for r in rows],
        "",
        "Target (issue 4): under 1 s at 30 trials, far below the ≈ 6 s a real trial takes.",
    ]
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
