"""The adapter contract (docs/design.md "Contracts"): what a trial takes and what it returns.

Adapters deliver raw signals only; every feature (cycle time, vibration) is computed by
:mod:`objectives.features` from these signals, so all adapters are measured the same way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np


class AdapterError(RuntimeError):
    """A trial could not be run or its signals are unusable; the message says why."""


@dataclass(frozen=True)
class MotionParams:
    """The three tuned dynamic parameters of the pick-and-place motion, paper units.

    Attributes
    ----------
    v : float
        Maximum velocity along the path, mm/s.
    a : float
        Maximum acceleration along the path, mm/s^2.
    j : float
        Maximum jerk along the path, mm/s^3.
    """

    v: float
    a: float
    j: float

    def __post_init__(self) -> None:
        for name in ("v", "a", "j"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not math.isfinite(value) or value <= 0:
                raise ValueError(f"MotionParams.{name} must be a positive finite number, got {value!r}")

    def as_dict(self) -> dict[str, float]:
        """``{"v": mm/s, "a": mm/s^2, "j": mm/s^3}`` as plain floats."""
        return {"v": float(self.v), "a": float(self.a), "j": float(self.j)}


@dataclass
class Recording:
    """One repeat of one trial, as the two IMUs saw it.

    Attributes
    ----------
    fs : float
        Sampling rate of both signals, Hz (200 on the paper's hardware).
    robot_acc : ndarray of shape (n_samples,)
        Moving-platform IMU, primary motion axis (Y), m/s^2.
    frame_acc : ndarray of shape (n_samples,)
        Frame IMU, same axis, same length and clock as ``robot_acc``, m/s^2.
    n_cycles : int
        PPM cycles executed inside the window.
    meta : dict
        Free-form: timestamps, saturation flags, dropped packets, ...
    """

    fs: float
    robot_acc: np.ndarray
    frame_acc: np.ndarray
    n_cycles: int
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.robot_acc = np.asarray(self.robot_acc, dtype=float)
        self.frame_acc = np.asarray(self.frame_acc, dtype=float)
        if not (math.isfinite(self.fs) and self.fs > 0):
            raise ValueError(f"Recording.fs must be a positive sampling rate in Hz, got {self.fs!r}")
        if self.robot_acc.ndim != 1 or self.robot_acc.shape != self.frame_acc.shape:
            raise ValueError(
                "Recording.robot_acc and frame_acc must be 1-D arrays of equal length, got "
                f"shapes {self.robot_acc.shape} and {self.frame_acc.shape}"
            )
        if self.n_cycles < 1:
            raise ValueError(f"Recording.n_cycles must be >= 1, got {self.n_cycles!r}")


@runtime_checkable
class Adapter(Protocol):
    """Where trials run: a simulated cell, the real rig, or a third party's plug-in."""

    def run_trial(self, params: MotionParams, *, repeats: int) -> list[Recording]:
        """Run ``repeats`` repeats of one trial and return one :class:`Recording` each."""
        ...

    def close(self) -> None:
        """Release connections and ports; safe to call twice."""
        ...
