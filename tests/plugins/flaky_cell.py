"""A third-party adapter for tests (``kind = "python"``): the simulated cell with faults.

It logs every ``run_trial`` call (one JSON line per call) so a test can see exactly what
reached the adapter, and fails the calls it is told to fail with an :class:`AdapterError`, as a
controller that stops answering would.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from adapters import AdapterError, MotionParams, Recording
from adapters.simulated import SimulatedCell


class FlakyCell:
    """``FlakyCell(log=..., fail_calls=[2, 3], always_fail=False, sleep_s=0.0, seed=0)``."""

    def __init__(self, log: str, fail_calls: list[int] | None = None, always_fail: bool = False,
                 sleep_s: float = 0.0, seed: int = 0) -> None:
        self.log = Path(log)
        self.fail_calls = set(fail_calls or [])
        self.always_fail = always_fail
        self.sleep_s = sleep_s
        self.cell = SimulatedCell(seed=seed)
        self.calls = len(self.log.read_text().splitlines()) if self.log.exists() else 0

    def run_trial(self, params: MotionParams, *, repeats: int) -> list[Recording]:
        self.calls += 1
        with self.log.open("a") as handle:
            handle.write(json.dumps({"call": self.calls, **params.as_dict()}) + "\n")
        time.sleep(self.sleep_s)
        if self.always_fail or self.calls in self.fail_calls:
            raise AdapterError(f"controller stopped answering (test fault on call {self.calls})")
        return self.cell.run_trial(params, repeats=repeats)

    def close(self) -> None:
        self.cell.close()


class NoRunTrial:
    """A factory result that is not an adapter (for ``load_adapter``'s error)."""

    def __init__(self, **options: object) -> None:
        self.options = options
