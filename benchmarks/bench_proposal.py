"""Time to propose a candidate at 10, 30 and 100 completed trials (issue 4's speed target).

Run: ``.venv/bin/python -m benchmarks.bench_proposal``. Fills an Ax client (as the campaign
makes it) with noise-free simulated trials at Sobol points, then times ``propose`` in both
acquisition modes. Prints a table and writes ``benchmarks/results/proposal.md``.
"""

from __future__ import annotations

import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np

from adapters.simulated import SimulatedCell
from agent import ax_engine
from agent.config import Config
from agent.logs import quiet_libraries

SIZES = (10, 30, 100)
REPEATS = 5  # proposals timed per size and mode (median reported)
RESULTS = Path(__file__).parent / "results" / "proposal.md"


def filled_client(mode: str, n: int, seed: int = 0) -> ax_engine.AxCampaign:
    """An Ax client of the default config, made as the campaign makes it, holding ``n``
    noise-free simulated trials at seeded uniform random points."""
    config = Config()
    client = ax_engine.make_client(config.search.bounds(), config.objective.cycle_time_max_s,
                                     mode=mode, n_sobol=5, seed=seed)
    cell = SimulatedCell(seed=seed)
    rng = np.random.default_rng(seed)
    box = np.array([config.search.v, config.search.a, config.search.j]).T
    for _ in range(n):
        x = box[0] + rng.random(3) * (box[1] - box[0])
        index = ax_engine.attach(client, dict(zip(("v", "a", "j"), map(float, x), strict=True)))
        t, a = cell.true_features(x)
        ax_engine.complete(client, index, {"cycle_time": t, "vibration": a},
                             {"cycle_time": 5e-4, "vibration": 0.01})
    return client


def time_proposals(mode: str, n: int) -> list[float]:
    """Wall seconds of ``REPEATS`` proposals at ``n`` completed trials (first one warms up)."""
    ax_engine.propose(filled_client(mode, n), 1)  # warm-up: first BoTorch proposal in the process
    times = []
    for _ in range(REPEATS):
        fresh = filled_client(mode, n)  # as a resumed campaign rebuilds its own from the ledger
        start = time.perf_counter()
        ax_engine.propose(fresh, 1)
        times.append(time.perf_counter() - start)
    return times


def main() -> None:
    quiet_libraries(load_ax=True)
    rows = []
    for n in SIZES:
        row = [str(n)]
        for mode in ("fused", "constrained"):
            times = time_proposals(mode, n)
            row.append(f"{statistics.median(times):.2f} ({min(times):.2f}–{max(times):.2f})")
        rows.append(row)
        print(f"{n:>4} trials: fused {row[1]} s, constrained {row[2]} s", flush=True)
    load = os.getloadavg()[0]
    lines = [
        "# Time to propose one candidate",
        "",
        f"`python -m benchmarks.bench_proposal`; {platform.python_version()}, {os.cpu_count()} cores, "
        f"load average {load:.1f} when it ran. Median (min–max) of {REPEATS} proposals, seconds, "
        "each on a client freshly filled with the trials (as a resumed campaign rebuilds its own).",
        "",
        "| completed trials | fused (qLogNEI on −F) | constrained (qLogNEI, T ≤ Td) |",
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
