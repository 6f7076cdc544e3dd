"""Time for the hardware path: the host's monotonic clock, or a paced clock an emulator drives.

The controller client, the IMU readers and the KEBA adapter read time and wait through a
:class:`Clock`. On the rig that is :data:`SYSTEM_CLOCK` (``time.monotonic``). The emulator
(:mod:`adapters.emulator`) drives a :class:`TickClock` instead: it moves one tick at a time,
only when the emulator has done that tick's work, and never while a reader has not yet read
what was sent. A process starved of CPU therefore sees time stand still rather than jump, so
a timeout, a silence check or a sample timestamp depends on what was delivered, not on how
busy the machine was.
"""

from __future__ import annotations

import threading
import time
from typing import Protocol

# Ours: longest a TickClock waiter blocks in real time before it looks again, s.
_WAIT_S = 0.05
# Ours: longest a Pacer holds one tick for a consumer, host s: far beyond any stall of a busy
# machine, short enough that a consumer that went away costs seconds, not a hang.
MAX_HOLD_S = 5.0


class Clock(Protocol):
    """Monotonic time in seconds and a way to wait for it."""

    def now(self) -> float:
        """Seconds on this clock (monotonic; the origin means nothing)."""
        ...

    def sleep(self, seconds: float) -> None:
        """Return once ``seconds`` have passed on this clock (at once for ``seconds <= 0``)."""
        ...


class SystemClock:
    """The host's monotonic clock: what a real rig runs on."""

    def now(self) -> float:
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)


SYSTEM_CLOCK = SystemClock()


class TickClock:
    """A clock that moves only when :meth:`advance` is called (by an emulator's thread, or a test).

    Waiters block in real time until the clock reaches their target. :meth:`release` hands the
    clock over to the host's: from then on it runs on in real time from where it stopped, so
    nobody waits for ticks that no longer come (the emulator was closed).

    Parameters
    ----------
    start_s : float
        The clock's reading before the first tick, s.
    """

    def __init__(self, start_s: float = 0.0) -> None:
        self._now_s = start_s
        self._released_at: float | None = None  # host monotonic s of release()
        self._changed = threading.Condition()

    def now(self) -> float:
        with self._changed:
            if self._released_at is not None:
                return self._now_s + (time.monotonic() - self._released_at)
            return self._now_s

    def advance(self, seconds: float) -> None:
        """Move the clock on by ``seconds`` (> 0) and wake the waiters."""
        with self._changed:
            self._now_s += seconds
            self._changed.notify_all()

    def sleep(self, seconds: float) -> None:
        target = self.now() + seconds
        with self._changed:
            while self._released_at is None and self._now_s < target:
                self._changed.wait(_WAIT_S)
        left = target - self.now()
        if left > 0:  # released while waiting: the rest in real time
            time.sleep(left)

    def release(self) -> None:
        """Run on in real time from now on (the driver stopped); safe to call twice."""
        with self._changed:
            if self._released_at is None:
                self._released_at = time.monotonic()
            self._changed.notify_all()

    @property
    def released(self) -> bool:
        """Whether :meth:`release` was called."""
        with self._changed:
            return self._released_at is not None


class Pacer:
    """Moves a :class:`TickClock` on one tick per :meth:`step`, unless something still waits.

    The driver (an emulator's thread) calls :meth:`step` every ``tick_s`` of host time with
    whether a consumer is behind (an unanswered command, unread bytes on a port a reader has
    read from). A hold lasts at most ``max_hold_s`` of host time, in case that consumer is gone.

    Parameters
    ----------
    clock : TickClock
        The clock driven.
    tick_s : float
        One tick, clock s.
    max_hold_s : float
        Longest hold, host s.
    """

    def __init__(self, clock: TickClock, tick_s: float, max_hold_s: float = MAX_HOLD_S) -> None:
        self.clock = clock
        self.tick_s = tick_s
        self.max_hold_s = max_hold_s
        self._held_since: float | None = None  # host monotonic s

    def step(self, waiting: bool) -> bool:
        """Advance one tick unless ``waiting`` (and not held too long); whether it advanced."""
        now = time.monotonic()
        if waiting and (self._held_since is None or now - self._held_since < self.max_hold_s):
            if self._held_since is None:
                self._held_since = now
            return False
        self._held_since = None
        self.clock.advance(self.tick_s)
        return True
