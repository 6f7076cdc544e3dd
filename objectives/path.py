"""The door-shaped pick-and-place path and the cyclic motion along it (docs/method.md §1).

The path P0 → P1 → P2 → P3 (lift, horizontal move, lower) is a polyline whose inner corners
are rounded with circular blends of radius ``blend_radius_mm``. It is parameterised by arc
length ``s`` (mm); the jerk-limited time law of :mod:`objectives.profiles` runs along ``s``.
One PPM cycle is: go (0 → L), dwell, return (L → 0), dwell.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from objectives.profiles import (
    JerkLimitedMove,
    MoveSamples,
    jerk_limited_move,
    move_segments_s,
    sample_moves,
)

# The paper's cell (docs/method.md §1), mm in the robot base frame: 100 mm lift, 300 mm along Y,
# 100 mm lower.
PAPER_PATH_MM: tuple[tuple[float, float, float], ...] = (
    (0.0, -150.0, -960.0),
    (0.0, -150.0, -860.0),
    (0.0, 150.0, -860.0),
    (0.0, 150.0, -960.0),
)
# Ours: the largest blend the 100 mm legs allow, so the corner (centripetal v²/r) acceleration
# stays near the robot's 100 m/s² at the paper's speeds (v²/r = 80 m/s² at 2 m/s); 10 mm gives 40 g.
DEFAULT_BLEND_RADIUS_MM = 50.0
# Ours: settle time at each end; with the 50 mm blend it reproduces the paper's cycle times
# (Case B 0.68 s vs 0.65 s, slowest grid point 1.19 s vs 1.2 s; docs/method.md §1 checks).
DEFAULT_DWELL_S = 0.05


class CartesianSamples(NamedTuple):
    """Platform motion in Cartesian space; each field has shape ``(n, 3)`` (x, y, z)."""

    pos_mm: NDArray[np.float64]
    vel_mm_s: NDArray[np.float64]
    acc_mm_s2: NDArray[np.float64]


@dataclass(frozen=True)
class _Piece:
    """A line (``radius == 0``) or a circular arc of the path, from arc length ``s0_mm``."""

    s0_mm: float
    length_mm: float
    start: NDArray[np.float64]  # (3,) mm
    tangent: NDArray[np.float64]  # (3,) unit tangent at the start
    radius_mm: float = 0.0
    inward: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))  # (3,) unit normal


class _PieceTable(NamedTuple):
    """The pieces of a path as arrays, one row per piece (lines: radius 0, centre unused)."""

    s0_mm: NDArray[np.float64]  # (P,) mm
    start: NDArray[np.float64]  # (P, 3) mm
    tangent: NDArray[np.float64]  # (P, 3) unit tangent at the start
    radius_mm: NDArray[np.float64]  # (P,) mm
    outward: NDArray[np.float64]  # (P, 3) unit normal away from the centre at the start
    center: NDArray[np.float64]  # (P, 3) mm

    @classmethod
    def of(cls, pieces: Sequence[_Piece]) -> _PieceTable:
        outward = [-p.inward for p in pieces]
        return cls(np.array([p.s0_mm for p in pieces]), np.array([p.start for p in pieces]),
                   np.array([p.tangent for p in pieces]), np.array([p.radius_mm for p in pieces]),
                   np.array(outward),
                   np.array([p.start - p.radius_mm * o for p, o in zip(pieces, outward, strict=True)]))


def _unit(vec: NDArray[np.float64]) -> NDArray[np.float64]:
    return vec / np.linalg.norm(vec)


class _Corners(NamedTuple):
    """A polyline's legs and the tangent cuts a blend of one radius makes at its inner corners."""

    dirs: list[NDArray[np.float64]]  # (3,) unit direction of each leg
    lengths: list[float]  # mm, each leg
    turns: list[float]  # rad, the turn at each inner corner
    cuts: list[float]  # mm, how far the blend starts before (and ends after) each inner corner


def _corners(points: NDArray[np.float64], radius: float) -> _Corners:
    """The legs of the polyline ``points`` (k, 3), mm, and the cuts of blends of ``radius``, mm."""
    dirs = [_unit(q - p) for p, q in itertools.pairwise(points)]
    lengths = [float(np.linalg.norm(q - p)) for p, q in itertools.pairwise(points)]
    turns = [math.acos(float(np.clip(dirs[k - 1] @ dirs[k], -1.0, 1.0))) for k in range(1, len(points) - 1)]
    return _Corners(dirs, lengths, turns, [radius * math.tan(turn / 2.0) for turn in turns])


def _misfit_corner(corners: _Corners) -> int | None:
    """The first inner corner (index into the points) whose cut takes more than half of a leg
    beside it: the blend does not fit there. None when it fits everywhere."""
    for k, cut in enumerate(corners.cuts, start=1):
        if cut > min(corners.lengths[k - 1], corners.lengths[k]) / 2.0 + 1e-9:
            return k
    return None


def blend_fits(points_mm: ArrayLike, blend_radius_mm: float) -> bool:
    """Whether a :class:`DoorPath` of these (valid) corner points, mm, takes blends of this
    radius, mm (each blend's cut ``r·tan(turn/2)`` at most half of either leg; docs/method.md §1):
    what a search over radii asks, without building the path (or its error) each time."""
    return _misfit_corner(_corners(np.asarray(points_mm, dtype=float), float(blend_radius_mm))) is None


def _build_pieces(points: NDArray[np.float64], radius: float) -> list[_Piece]:
    corners = _corners(points, radius)
    misfit = _misfit_corner(corners)
    if misfit is not None:
        raise ValueError(f"blend_radius_mm={radius!r} is too large for the corner at {points[misfit]}")
    dirs = corners.dirs
    pieces: list[_Piece] = []
    cursor, s = points[0], 0.0
    for k in range(1, len(points) - 1):
        u_in, u_out = dirs[k - 1], dirs[k]
        turn, cut = corners.turns[k - 1], corners.cuts[k - 1]
        entry = points[k] - cut * u_in
        line = float(np.linalg.norm(entry - cursor))
        pieces.append(_Piece(s, line, cursor, u_in))
        s += line
        if cut > 0.0:
            inward = _unit(u_out - u_in)
            inward = _unit(inward - (inward @ u_in) * u_in)
            pieces.append(_Piece(s, radius * turn, entry, u_in, radius, inward))
            s += radius * turn
        cursor = points[k] + cut * u_out
    pieces.append(_Piece(s, float(np.linalg.norm(points[-1] - cursor)), cursor, dirs[-1]))
    return pieces


@dataclass(frozen=True)
class DoorPath:
    """A polyline path with circular corner blends, parameterised by arc length.

    Parameters
    ----------
    points_mm : sequence of (x, y, z), mm
        Corner points P0 … P3 (any polyline of ≥ 2 points works).
    blend_radius_mm : float
        Radius of the circular blend at each inner corner, mm (0 for sharp corners).
    """

    points_mm: Sequence[Sequence[float]] = PAPER_PATH_MM
    blend_radius_mm: float = DEFAULT_BLEND_RADIUS_MM

    def __post_init__(self) -> None:
        points = np.asarray(self.points_mm, dtype=float)
        if points.ndim != 2 or points.shape[1] != 3 or len(points) < 2:
            raise ValueError(f"points_mm must be a list of >= 2 (x, y, z) points, got {self.points_mm!r}")
        if not np.all(np.isfinite(points)) or np.any(np.linalg.norm(np.diff(points, axis=0), axis=1) == 0):
            raise ValueError(f"points_mm must be finite and distinct, got {self.points_mm!r}")
        if not (math.isfinite(self.blend_radius_mm) and self.blend_radius_mm >= 0):
            raise ValueError(f"blend_radius_mm must be >= 0, got {self.blend_radius_mm!r}")
        pieces = _build_pieces(points, float(self.blend_radius_mm))
        object.__setattr__(self, "_pieces", pieces)
        object.__setattr__(self, "_table", _PieceTable.of(pieces))

    @property
    def pieces(self) -> _PieceTable:
        """The lines and arcs as arrays, one row per piece (what the compiled cycle loop of
        :func:`cycle_velocities` reads)."""
        return self._table  # type: ignore[attr-defined]

    @property
    def length_mm(self) -> float:
        """Arc length of the whole path, mm: the stroke ``L`` of the time law."""
        last = self._pieces[-1]  # type: ignore[attr-defined]
        return last.s0_mm + last.length_mm

    def geometry(self, s_mm: ArrayLike) -> tuple[NDArray, NDArray, NDArray]:
        """Position and its first two arc-length derivatives at arc lengths ``s_mm``.

        Parameters
        ----------
        s_mm : array_like of shape (n,)
            Arc length, mm; clipped to ``[0, length_mm]``.

        Returns
        -------
        pos_mm, dpos_ds, d2pos_ds2 : ndarray of shape (n, 3)
            Position (mm), unit tangent (1) and curvature vector (1/mm).
        """
        at = self._locate(s_mm)
        table: _PieceTable = self._table  # type: ignore[attr-defined]
        # Every sample as on a line, then the samples on arcs replaced: gathers, not one masked
        # assignment per piece (φ samples tens of thousands of arc lengths per call).
        pos, d1, d2 = table.start[at.index] + at.ds * at.tangent, at.tangent, np.zeros((len(at.ds), 3))
        if at.on_arc.size:
            k = at.index[at.on_arc]
            r = table.radius_mm[k][:, None]
            outward, along = table.outward[k], at.tangent[at.on_arc]
            pos[at.on_arc] = table.center[k] + r * (at.cos * outward + at.sin * along)
            d1[at.on_arc] = -at.sin * outward + at.cos * along
            d2[at.on_arc] = -(at.cos * outward + at.sin * along) / r
        return pos, d1, d2

    def _locate(self, s_mm: ArrayLike) -> _Location:
        """The piece holding each arc length (clipped to the path) and the angles on arcs."""
        s = np.clip(np.atleast_1d(np.asarray(s_mm, dtype=float)), 0.0, self.length_mm)
        table: _PieceTable = self._table  # type: ignore[attr-defined]
        index = np.clip(np.searchsorted(table.s0_mm, s, side="right") - 1, 0, len(table.s0_mm) - 1)
        ds = (s - table.s0_mm[index])[:, None]
        on_arc = np.flatnonzero(table.radius_mm[index] > 0.0)
        theta = ds[on_arc] / table.radius_mm[index[on_arc]][:, None]
        return _Location(index, ds, table.tangent[index], on_arc, np.cos(theta), np.sin(theta))


class _Location(NamedTuple):
    """Arc lengths located on a path's pieces (:meth:`DoorPath._locate`), n samples."""

    index: NDArray[np.intp]  # (n,) piece
    ds: NDArray[np.float64]  # (n, 1) mm into it
    tangent: NDArray[np.float64]  # (n, 3) the piece's start tangent (a fresh array)
    on_arc: NDArray[np.intp]  # (k,) samples on arcs
    cos: NDArray[np.float64]  # (k, 1) of the angle turned on the arc
    sin: NDArray[np.float64]


@dataclass(frozen=True)
class PickPlaceCycle:
    """The cyclic PPM: go, dwell, return, dwell, repeating from ``t = 0`` (docs/method.md §1).

    Parameters
    ----------
    path : DoorPath
        The path; its length is the stroke of ``move``.
    move : JerkLimitedMove
        The time law of one move along the path.
    dwell_s : float
        Rest at each end of the path, s.
    """

    path: DoorPath
    move: JerkLimitedMove
    dwell_s: float

    @property
    def period_s(self) -> float:
        """Cycle time ``T = 2·(T_p2p + t_dwell)``, s."""
        return 2.0 * (self.move.duration_s + self.dwell_s)

    def arc_motion(self, t_s: ArrayLike) -> MoveSamples:
        """Arc-length motion (mm, mm/s, mm/s², mm/s³) at times ``t_s``; rest at 0 before 0."""
        t = np.asarray(t_s, dtype=float)
        move = self.move
        arc = _arc_motions(np.array([move.segment_durations_s]), np.array([move.jerk_mm_s3]),
                           np.array([move.stroke_mm]), np.array([self.period_s]), t.reshape(1, -1))
        return MoveSamples(*(part.reshape(t.shape) for part in arc))

    def sample(self, t_s: ArrayLike) -> CartesianSamples:
        """Platform position, velocity and acceleration at times ``t_s`` (shape (n,)).

        Velocity is ``p'(s)·ṡ`` and acceleration ``p''(s)·ṡ² + p'(s)·s̈`` (chain rule).
        """
        return _cartesian(self.path, self.arc_motion(np.atleast_1d(t_s)))

    def mean_acc_mm_s2(self, t_s: ArrayLike, dt_s: float) -> NDArray[np.float64]:
        """Mean platform acceleration over ``[t − dt/2, t + dt/2]`` at times ``t_s`` (n,), s -> mm/s²
        (docs/method.md §1, *Sampled acceleration*).

        Shape (n, 3): ``(ṗ(t + dt/2) − ṗ(t − dt/2)) / dt``, what a system that runs every
        ``dt_s`` sees of the motion (why: :func:`interval_mean_acc`).
        """
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise ValueError(f"dt_s must be > 0, got {dt_s!r}")
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        edges = self.sample(np.concatenate([t - dt_s / 2, t + dt_s / 2])).vel_mm_s.reshape(2, t.size, 3)
        return interval_mean_acc(edges.swapaxes(0, 1), dt_s)[:, 0, :]


def _move_times(t_s: NDArray, period_s: NDArray) -> tuple[NDArray, NDArray]:
    """Whether each time (n, m) of ``n`` cycles is on the way back, and the time into its move."""
    half = period_s[:, None] / 2.0
    phase = np.mod(t_s, period_s[:, None])
    back = phase >= half
    return back, np.where(back, phase - half, phase)


def _into_cycle(back: NDArray, t_s: NDArray, stroke_mm: NDArray, pos: NDArray, *rates: NDArray
                ) -> tuple[NDArray, ...]:
    """A move's position and its time derivatives as the cycle's: mirrored on the way back,
    rest at 0 before 0."""
    before = t_s < 0.0
    pos = np.where(back, stroke_mm[:, None] - pos, pos)
    sign = np.where(back, -1.0, 1.0)
    return (np.where(before, 0.0, pos), *(np.where(before, 0.0, sign * rate) for rate in rates))


def _arc_motions(
    durations_s: NDArray, jerk_mm_s3: NDArray, stroke_mm: NDArray, period_s: NDArray, t_s: NDArray
) -> MoveSamples:
    """Arc-length motion of ``n`` cycles (go, dwell, return, dwell) at times ``t_s`` (n, m), s.

    Moves as :func:`objectives.profiles.sample_moves` (``durations_s`` (n, 7), the rest (n,));
    ``period_s`` (n,) is each cycle's period. Fields of shape (n, m); rest at 0 before 0.
    """
    back, t_move = _move_times(t_s, period_s)
    f = sample_moves(durations_s, jerk_mm_s3, stroke_mm, t_move)
    return MoveSamples(*_into_cycle(back, t_s, stroke_mm, *f))


def _cartesian(path: DoorPath, arc: MoveSamples) -> CartesianSamples:
    """Platform motion of arc-length samples of any shape: fields of that shape + (3,)."""
    shape = (*arc.pos_mm.shape, 3)
    pos, d1, d2 = (part.reshape(shape) for part in path.geometry(arc.pos_mm.reshape(-1)))
    sdot, sddot = arc.vel_mm_s[..., None], arc.acc_mm_s2[..., None]
    return CartesianSamples(pos, d1 * sdot, d2 * sdot**2 + d1 * sddot)


def interval_mean_acc(vel_edges_mm_s: NDArray[np.float64], dt_s: float | NDArray[np.float64]
                      ) -> NDArray[np.float64]:
    """Mean acceleration of each interval between consecutive velocity samples, mm/s²
    (docs/method.md §1, *Sampled acceleration*).

    ``vel_edges_mm_s`` (..., m + 1, 3) are velocities at the ``m + 1`` edges of ``m`` intervals
    of ``dt_s`` (s; a float or an array that broadcasts against the result); the result
    (..., m, 3) is ``Δv/dt`` per interval. Why not point samples of
    the acceleration: where a blend starts or ends, the curvature of the line–arc path jumps
    and the centripetal acceleration ``v²/r`` steps (190 m/s² at 2.4 m/s on a 30 mm blend). A
    point sample puts that step on the nearest sample instant, so a simulated frame's response
    to it (and every optimum of it) jumps by a few percent with a 1e-5 change of ``(v, a, j)``;
    the interval mean weighs the step by the part of the interval after it, which keeps the
    response continuous in the limits.
    """
    return np.diff(vel_edges_mm_s, axis=-2) / dt_s


def _check_dwell(dwell_s: float) -> None:
    if not (math.isfinite(dwell_s) and dwell_s >= 0):
        raise ValueError(f"dwell_s must be >= 0, got {dwell_s!r}")


def cycle_velocities(
    path: DoorPath, v: ArrayLike, a: ArrayLike, j: ArrayLike, dwell_s: float, phase: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Platform velocity of many PPM cycles at once: the batched :func:`pick_place_cycle` +
    ``PickPlaceCycle.sample(t).vel_mm_s`` (φ's input, docs/method.md §1), in one compiled pass
    over the (cycles × samples) grid (:func:`objectives.path_kernels.cycle_velocity_rows`: the
    floating-point operations of :func:`objectives.profiles.sample_moves` and
    :meth:`DoorPath.geometry`, to the bit).

    Parameters
    ----------
    path : DoorPath
        The path of every cycle.
    v, a, j : array_like of shape (n,)
        Limits of each cycle, mm/s, mm/s², mm/s³.
    dwell_s : float
        Rest at each end of the path, s.
    phase : array_like of shape (m,)
        Sample times as fractions of each cycle's period (``t = phase · T``).

    Returns
    -------
    vel_mm_s : ndarray of shape (n, m, 3)
        ``p'(s)·ṡ``, mm/s.
    period_s : ndarray of shape (n,)
        Cycle times ``T``, s.
    """
    from objectives.path_kernels import cycle_velocity_rows

    _check_dwell(dwell_s)
    stroke = np.full(np.shape(v), path.length_mm)
    durations = move_segments_s(stroke, v, a, j)
    period = 2.0 * (np.cumsum(durations, axis=1)[:, -1] + float(dwell_s))  # summed as duration_s
    phase = np.ascontiguousarray(phase, dtype=float)
    jerk = np.ascontiguousarray(np.broadcast_to(np.asarray(j, dtype=float), period.shape))
    pieces, vel = path.pieces, np.empty((len(period), phase.size, 3))
    cycle_velocity_rows(np.ascontiguousarray(durations), jerk, stroke, period, phase, pieces.s0_mm,
                        pieces.tangent, pieces.radius_mm, pieces.outward, path.length_mm, vel)
    return vel, period


def pick_place_cycle(path: DoorPath, v: float, a: float, j: float, dwell_s: float) -> PickPlaceCycle:
    """The PPM along ``path`` under limits ``(v, a, j)`` (mm/s, mm/s², mm/s³), dwell in s."""
    _check_dwell(dwell_s)
    return PickPlaceCycle(path, jerk_limited_move(path.length_mm, v, a, j), float(dwell_s))
