"""A third-party adapter for tests (``kind = "python"``): the simulated cell with faults.

It logs every ``run_trial`` call (one JSON line per call) so a test can see exactly what
reached the adapter, and fails the calls it is told to fail with an :class:`AdapterError`, as a
controller that stops answering would, or with another exception (``error = "RuntimeError"``),
as a vendor driver does. ``BrokenFactory`` raises from the factory itself.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from adapters import AdapterError, MotionParams, Recording
from adapters.simulated import SimulatedCell

# What ``error`` may name: the adapter's own report, and what third-party drivers raise.
ERRORS: dict[str, type[Exception]] = {"AdapterError": AdapterError, "RuntimeError": RuntimeError,
                                      "KeyError": KeyError, "OSError": OSError}


class FlakyCell:
    """``FlakyCell(log=..., fail_calls=[2, 3], always_fail=False, sleep_s=0.0, slow_calls=None,
    seed=0, error="AdapterError", close_fails=False)``.

    Calls are numbered across processes (from the log), so a resumed campaign goes on counting;
    ``sleep_s`` delays every call, or only those in ``slow_calls``. Every adapter built appends
    a line to ``<log>.opened``.
    """

    def __init__(self, log: str, fail_calls: list[int] | None = None, always_fail: bool = False,
                 sleep_s: float = 0.0, slow_calls: list[int] | None = None, seed: int = 0,
                 error: str = "AdapterError", close_fails: bool = False) -> None:
        self.log = Path(log)
        self.fail_calls = set(fail_calls or [])
        self.always_fail = always_fail
        self.sleep_s = sleep_s
        self.slow_calls = None if slow_calls is None else set(slow_calls)
        self.error = ERRORS[error]
        self.close_fails = close_fails
        with Path(f"{log}.opened").open("a") as handle:
            handle.write("opened\n")
        self.cell = SimulatedCell(seed=seed)
        self.calls = len(self.log.read_text().splitlines()) if self.log.exists() else 0

    def run_trial(self, params: MotionParams, *, repeats: int) -> list[Recording]:
        self.calls += 1
        with self.log.open("a") as handle:
            handle.write(json.dumps({"call": self.calls, **params.as_dict()}) + "\n")
        if self.slow_calls is None or self.calls in self.slow_calls:
            time.sleep(self.sleep_s)
        if self.always_fail or self.calls in self.fail_calls:
            if self.error is AdapterError:
                raise AdapterError(f"controller stopped answering (test fault on call {self.calls})")
            raise self.error(f"vendor driver: servo amplifier not ready\n(test fault on call {self.calls})")
        return self.cell.run_trial(params, repeats=repeats)

    def close(self) -> None:
        self.cell.close()
        if self.close_fails:
            raise RuntimeError("vendor driver: handle already released")


class BrokenFactory:
    """A factory that raises, as a plug-in whose vendor library cannot start (``missing_sdk``:
    whose vendor SDK is not installed, a real ModuleNotFoundError)."""

    def __init__(self, missing_sdk: bool = False) -> None:
        if missing_sdk:
            import quietframe_test_vendor_sdk  # noqa: F401  (not installed anywhere)
        raise RuntimeError("vendor driver: no licence found")


class NoRunTrial:
    """A factory result that is not an adapter (for ``load_adapter``'s error)."""

    def __init__(self, **options: object) -> None:
        self.options = options
