"""Jerk-limited point-to-point time law: the symmetric 7-segment "S-curve" (docs/method.md §1).

Jerk is piecewise constant (+j, 0, −j, 0, −j, 0, +j), acceleration trapezoidal. For a stroke
``L`` and limits ``(v, a, j)`` the reached peaks are

* ``a_p = min(a, sqrt(v_p·j))``; ``t_acc = v_p/a_p + a_p/j``;
* ``v_p = v`` when ``v·t_acc ≤ L``, otherwise the largest ``v_p < v`` with ``v_p·t_acc = L``
  (with a constant-acceleration phase when ``v_p ≥ a²/j``, without one otherwise);
* one move lasts ``T_p2p = L/v_p + t_acc`` in every case.

Units are the paper's: mm, mm/s, mm/s², mm/s³, seconds.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

# Physics: the jerk of the 7 segments in units of j (docs/method.md §1).
JERK_SIGNS = np.array([1.0, 0.0, -1.0, 0.0, -1.0, 0.0, 1.0])


class MoveSamples(NamedTuple):
    """A 1-D motion sampled at given times; every field has the shape of the times."""

    pos_mm: NDArray[np.float64]
    vel_mm_s: NDArray[np.float64]
    acc_mm_s2: NDArray[np.float64]
    jerk_mm_s3: NDArray[np.float64]


def _check_positive(**values: ArrayLike) -> None:
    for name, value in values.items():
        arr = np.asarray(value, dtype=float)
        if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
            raise ValueError(f"{name} must be positive and finite, got {value!r}")


def reached_peaks(
    stroke_mm: ArrayLike, v: ArrayLike, a: ArrayLike, j: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Peak velocity and acceleration a move actually reaches (docs/method.md §1).

    Parameters
    ----------
    stroke_mm, v, a, j : array_like, broadcastable
        Stroke ``L`` (mm) and the velocity (mm/s), acceleration (mm/s²) and jerk (mm/s³)
        limits.

    Returns
    -------
    v_peak, a_peak : ndarray of the broadcast shape
        Reached velocity (mm/s) and acceleration (mm/s²).
    """
    _check_positive(stroke_mm=stroke_mm, v=v, a=a, j=j)
    length, v, a, j = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (stroke_mm, v, a, j)))
    a_full = np.minimum(a, np.sqrt(v * j))
    cruise = v * (v / a_full + a_full / j) <= length
    # Velocity not reached, acceleration reached: v_p²/a + v_p·a/j = L.
    v_with_acc = 0.5 * a * (np.sqrt((a / j) ** 2 + 4.0 * length / a) - a / j)
    # Neither reached: a_p = sqrt(v_p·j), t_acc = 2·sqrt(v_p/j), v_p·t_acc = L.
    v_no_acc = np.cbrt(length**2 * j / 4.0)
    v_short = np.where(v_with_acc >= a**2 / j, v_with_acc, v_no_acc)
    v_peak = np.where(cruise, v, v_short)
    a_peak = np.minimum(a, np.sqrt(v_peak * j))
    return v_peak, a_peak


def move_duration_s(stroke_mm: ArrayLike, v: ArrayLike, a: ArrayLike, j: ArrayLike) -> NDArray:
    """Duration of one move, ``T_p2p = L/v_p + v_p/a_p + a_p/j`` (s; docs/method.md §1)."""
    v_peak, a_peak = reached_peaks(stroke_mm, v, a, j)
    return np.asarray(stroke_mm, dtype=float) / v_peak + v_peak / a_peak + a_peak / np.asarray(j)


def cycle_time_s(
    stroke_mm: ArrayLike, v: ArrayLike, a: ArrayLike, j: ArrayLike, dwell_s: ArrayLike
) -> NDArray:
    """PPM cycle time ``T = 2·(T_p2p + t_dwell)``: go, dwell, return, dwell (s; docs/method.md §1)."""
    dwell = np.asarray(dwell_s, dtype=float)
    if not np.all(np.isfinite(dwell)) or np.any(dwell < 0):
        raise ValueError(f"dwell_s must be finite and >= 0, got {dwell_s!r}")
    return 2.0 * (move_duration_s(stroke_mm, v, a, j) + dwell)


@dataclass(frozen=True)
class JerkLimitedMove:
    """One symmetric 7-segment move from 0 to ``stroke_mm`` (docs/method.md §1).

    Attributes
    ----------
    stroke_mm : float
        Travel ``L``, mm.
    v_peak, a_peak : float
        Reached velocity (mm/s) and acceleration (mm/s²).
    jerk_mm_s3 : float
        Jerk magnitude during the jerk phases, mm/s³.
    segment_durations_s : tuple of 7 floats
        Durations of the segments with jerk +j, 0, −j, 0, −j, 0, +j, s.
    """

    stroke_mm: float
    v_peak: float
    a_peak: float
    jerk_mm_s3: float
    segment_durations_s: tuple[float, ...]

    @property
    def t_acc_s(self) -> float:
        """Accelerating time ``v_p/a_p + a_p/j``, s."""
        return self.v_peak / self.a_peak + self.a_peak / self.jerk_mm_s3

    @property
    def duration_s(self) -> float:
        """Duration of the move, ``L/v_p + t_acc``, s."""
        return float(sum(self.segment_durations_s))

    def sample(self, t_s: ArrayLike) -> MoveSamples:
        """Position, velocity, acceleration and jerk at times ``t_s`` (s, any shape).

        Before 0 the axis rests at 0, after :attr:`duration_s` at ``stroke_mm``.
        """
        t = np.asarray(t_s, dtype=float)
        moves = sample_moves(np.asarray([self.segment_durations_s]), np.array([self.jerk_mm_s3]),
                             np.array([self.stroke_mm]), t.reshape(1, -1))
        return MoveSamples(*(part.reshape(t.shape) for part in moves))


def jerk_limited_move(stroke_mm: float, v: float, a: float, j: float) -> JerkLimitedMove:
    """Plan the jerk-limited move of ``stroke_mm`` under limits ``(v, a, j)`` (docs/method.md §1).

    Parameters
    ----------
    stroke_mm : float
        Travel, mm.
    v, a, j : float
        Velocity (mm/s), acceleration (mm/s²) and jerk (mm/s³) limits.

    Examples
    --------
    >>> move = jerk_limited_move(500.0, 2000.0, 50000.0, 2.5e6)   # the paper's Case B
    >>> round(move.duration_s, 3)
    0.31
    """
    v_peak, a_peak = reached_peaks(stroke_mm, v, a, j)
    durations = _segment_durations(stroke_mm, v_peak, a_peak, j)
    if not np.all(np.isfinite(durations)):
        raise ValueError(f"cannot plan a move of stroke {stroke_mm!r} mm")
    return JerkLimitedMove(
        stroke_mm=float(stroke_mm),
        v_peak=float(v_peak),
        a_peak=float(a_peak),
        jerk_mm_s3=float(j),
        segment_durations_s=tuple(float(d) for d in durations),
    )


def move_segments_s(stroke_mm: ArrayLike, v: ArrayLike, a: ArrayLike, j: ArrayLike) -> NDArray[np.float64]:
    """Durations of the 7 segments (jerk +j, 0, −j, 0, −j, 0, +j) of each move (docs/method.md §1).

    Parameters
    ----------
    stroke_mm, v, a, j : array_like, broadcastable
        Stroke (mm) and limits (mm/s, mm/s², mm/s³), as :func:`reached_peaks`.

    Returns
    -------
    ndarray of shape (*broadcast, 7)
        Segment durations, s; the constant-acceleration (1, 5) and cruise (3) segments are 0
        where the move does not reach ``a`` or ``v``.
    """
    return _segment_durations(stroke_mm, *reached_peaks(stroke_mm, v, a, j), j)


def _segment_durations(stroke_mm: ArrayLike, v_peak: NDArray, a_peak: NDArray, j: ArrayLike) -> NDArray:
    """Segment durations (..., 7), s, of moves that reach ``v_peak``, ``a_peak``."""
    t_jerk = a_peak / np.asarray(j, dtype=float)
    t_const_acc = np.maximum(v_peak / a_peak - t_jerk, 0.0)
    t_cruise = np.maximum(np.asarray(stroke_mm, dtype=float) / v_peak - v_peak / a_peak - t_jerk, 0.0)
    return np.stack([t_jerk, t_const_acc, t_jerk, t_cruise, t_jerk, t_const_acc, t_jerk], axis=-1)


class _SegmentStates(NamedTuple):
    """Where each sample of ``n`` 7-segment moves lies: fields of shape (n, m)."""

    tau_s: NDArray[np.float64]  # time into the segment holding the sample, s
    jerk_mm_s3: NDArray[np.float64]  # that segment's jerk
    acc0: NDArray[np.float64]  # the state at its start: mm/s², mm/s, mm
    vel0: NDArray[np.float64]
    pos0: NDArray[np.float64]
    before: NDArray[np.bool_]  # t < 0
    moving: NDArray[np.bool_]  # 0 <= t <= the move's end
    after: NDArray[np.bool_]  # t > the move's end


def _segment_states(durations_s: NDArray[np.float64], jerk_mm_s3: NDArray[np.float64],
                    t_s: NDArray[np.float64]) -> _SegmentStates:
    """Each sample's segment and the exactly integrated state at the segment's start."""
    n = durations_s.shape[0]
    starts = np.concatenate([np.zeros((n, 1)), np.cumsum(durations_s, axis=1)], axis=1)  # (n, 8)
    jerks = jerk_mm_s3[:, None] * JERK_SIGNS  # (n, 7)
    # State (p, v, a) at each segment start, integrated exactly segment by segment.
    p0, v0, a0 = np.zeros((n, 8)), np.zeros((n, 8)), np.zeros((n, 8))
    for k in range(7):
        dt, jk = durations_s[:, k], jerks[:, k]
        a0[:, k + 1] = a0[:, k] + jk * dt
        v0[:, k + 1] = v0[:, k] + a0[:, k] * dt + jk * dt**2 / 2
        p0[:, k + 1] = p0[:, k] + v0[:, k] * dt + a0[:, k] * dt**2 / 2 + jk * dt**3 / 6
    end = starts[:, -1:]
    # The segment holding t: the last whose start is <= t (searchsorted "right", per row),
    # counted one boundary at a time (no (n, m, 8) comparison array: φ asks for ~10⁵ samples).
    count = np.zeros(t_s.shape, dtype=np.intp)
    for k in range(starts.shape[1]):
        count += starts[:, k : k + 1] <= t_s
    seg = np.clip(count - 1, 0, 6)

    def at_seg(table: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.take_along_axis(table, seg, axis=1)

    tau = np.clip(t_s, 0.0, end) - at_seg(starts)
    return _SegmentStates(tau, at_seg(jerks), at_seg(a0), at_seg(v0), at_seg(p0),
                          t_s < 0.0, (t_s >= 0.0) & (t_s <= end), t_s > end)


def _position_velocity(states: _SegmentStates, stroke_mm: NDArray[np.float64]
                       ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Position (mm) and velocity (mm/s) at the samples of :func:`_segment_states`."""
    tau, jk, a_s, v_s, p_s = states.tau_s, states.jerk_mm_s3, states.acc0, states.vel0, states.pos0
    tau2 = tau**2
    vel = v_s + a_s * tau + jk * tau2 / 2
    pos = p_s + v_s * tau + a_s * tau2 / 2 + jk * tau**3 / 6
    pos = np.where(states.after, stroke_mm[:, None], np.where(states.before, 0.0, pos))
    return pos, np.where(states.moving, vel, 0.0)


def sample_moves(
    durations_s: NDArray[np.float64], jerk_mm_s3: NDArray[np.float64], stroke_mm: NDArray[np.float64],
    t_s: NDArray[np.float64],
) -> MoveSamples:
    """Sample ``n`` 7-segment moves at once (the batched :meth:`JerkLimitedMove.sample`).

    Parameters
    ----------
    durations_s : ndarray of shape (n, 7)
        Segment durations of each move, s (:func:`move_segments_s`).
    jerk_mm_s3, stroke_mm : ndarray of shape (n,)
        Jerk magnitude (mm/s³) and travel (mm) of each move.
    t_s : ndarray of shape (n, m)
        Times of move ``i`` in row ``i``, s; before 0 the axis rests at 0, after the move's
        end at its stroke.

    Returns
    -------
    MoveSamples
        Fields of shape (n, m): mm, mm/s, mm/s², mm/s³.
    """
    states = _segment_states(durations_s, jerk_mm_s3, t_s)
    pos, vel = _position_velocity(states, stroke_mm)
    acc = states.acc0 + states.jerk_mm_s3 * states.tau_s
    return MoveSamples(pos, vel, np.where(states.moving, acc, 0.0),
                       np.where(states.moving, states.jerk_mm_s3, 0.0))


# ---------------------------------------------------------------- operator-only twins
# The agent's acquisition needs the analytic cycle time on torch tensors with gradients with
# respect to (v, a, j). The functions below restate reached_peaks / cycle_time_s with
# operators only (+ - * / ** abs <=), no np./torch. calls, as objectives.fitness does, so the
# same code runs on Python floats, numpy arrays and torch tensors. They do not validate
# (they run inside an optimiser's inner loop); tests/objectives check them equal to the
# validated numpy versions above.


def _min_ops(x: Any, y: Any) -> Any:
    """``min(x, y)`` with operators only."""
    return (x + y - abs(x - y)) / 2


def _where_ops(condition: Any, x: Any, y: Any) -> Any:
    """``x`` where ``condition`` else ``y``; both branches must be finite."""
    mask = condition * 1.0  # bool -> float for floats, numpy arrays and torch tensors alike
    return mask * x + (1.0 - mask) * y


def reached_peaks_ops(stroke_mm: Any, v: Any, a: Any, j: Any) -> tuple[Any, Any]:
    """:func:`reached_peaks` with operators only (floats, numpy arrays, torch tensors).

    Parameters
    ----------
    stroke_mm, v, a, j : float, ndarray or torch.Tensor, broadcastable, positive
        Stroke ``L`` (mm), velocity (mm/s), acceleration (mm/s²) and jerk (mm/s³) limits.
        Not validated.

    Returns
    -------
    v_peak, a_peak : same type, broadcast shape
        Reached velocity (mm/s) and acceleration (mm/s²) (docs/method.md §1).
    """
    a_full = _min_ops(a, (v * j) ** 0.5)
    cruise = v * (v / a_full + a_full / j) <= stroke_mm
    v_with_acc = 0.5 * a * (((a / j) ** 2 + 4.0 * stroke_mm / a) ** 0.5 - a / j)
    v_no_acc = (stroke_mm**2 * j / 4.0) ** (1.0 / 3.0)
    v_short = _where_ops(v_with_acc >= a**2 / j, v_with_acc, v_no_acc)
    v_peak = _where_ops(cruise, v, v_short)
    return v_peak, _min_ops(a, (v_peak * j) ** 0.5)


def cycle_time_ops(stroke_mm: Any, v: Any, a: Any, j: Any, dwell_s: Any) -> Any:
    """:func:`cycle_time_s` with operators only: ``2·(L/v_p + v_p/a_p + a_p/j + dwell)``, s.

    Differentiable almost everywhere in ``(v, a, j)`` on torch tensors (kinks where the
    reached regime changes). Inputs as :func:`reached_peaks_ops`, ``dwell_s`` >= 0 (s).
    """
    v_peak, a_peak = reached_peaks_ops(stroke_mm, v, a, j)
    return 2.0 * (stroke_mm / v_peak + v_peak / a_peak + a_peak / j + dwell_s)
