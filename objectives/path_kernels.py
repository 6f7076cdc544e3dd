"""Compiled loop of φ's input, the velocity of many PPM cycles (:func:`objectives.path.cycle_velocities`),
imported when φ first runs.

numba compiles it on first use and caches the machine code beside this module. It performs the
floating-point operations of the numpy motion the simulator samples
(:func:`objectives.profiles.sample_moves` in :func:`objectives.path._arc_motions`, then the
tangent of :meth:`objectives.path.DoorPath.geometry`), in the same order, with the C library's
``pow``, ``cos`` and ``sin``: its velocities are that code's to the bit where numpy calls the
same library, and within 1e-12 relative where numpy has its own SIMD ``pow`` (AVX-512 CPUs: a
last-bit difference in one ``τ³`` in twenty; tests/objectives/test_path.py), in one pass over
φ's (cycles × samples) grid instead of some forty numpy passes (2.3 → 0.8 ms for 15 cycles of
513 samples).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

from objectives.profiles import JERK_SIGNS


@numba.njit(cache=True, nogil=True)
def cycle_velocity_rows(durations_s: NDArray[np.float64], jerk_mm_s3: NDArray[np.float64],
                        stroke_mm: NDArray[np.float64], period_s: NDArray[np.float64],
                        phase: NDArray[np.float64], s0_mm: NDArray[np.float64], tangent: NDArray[np.float64],
                        radius_mm: NDArray[np.float64], outward: NDArray[np.float64], length_mm: float,
                        out: NDArray[np.float64]) -> None:
    """``out[i, k]`` (n, m, 3), mm/s: the platform velocity ``p'(s)·ṡ`` of cycle ``i`` (its
    7-segment move's ``durations_s`` (n, 7), s, and ``jerk_mm_s3``, ``stroke_mm``, ``period_s``
    (n,)) at ``t = phase[k]·T`` (docs/method.md §1): go, dwell, return mirrored, dwell; rest at 0
    before 0. The path is the piece table of a :class:`objectives.path.DoorPath` (``s0_mm`` (P,),
    ``tangent`` (P, 3), ``radius_mm`` (P,), ``outward`` (P, 3)) of arc length ``length_mm``."""
    n_pieces = s0_mm.size
    starts, a0, v0, p0, jerks = np.zeros(8), np.zeros(8), np.zeros(8), np.zeros(8), np.zeros(7)
    for i in range(durations_s.shape[0]):
        # The state (p, v, a) at each segment start, integrated exactly segment by segment.
        for seg in range(7):
            dt, jk = durations_s[i, seg], jerk_mm_s3[i] * JERK_SIGNS[seg]
            jerks[seg] = jk
            starts[seg + 1] = starts[seg] + dt
            a0[seg + 1] = a0[seg] + jk * dt
            v0[seg + 1] = v0[seg] + a0[seg] * dt + jk * (dt * dt) / 2
            p0[seg + 1] = p0[seg] + v0[seg] * dt + a0[seg] * (dt * dt) / 2 + jk * math.pow(dt, 3.0) / 6
        end, period, half = starts[7], period_s[i], period_s[i] / 2.0
        for k in range(phase.size):
            t = phase[k] * period
            in_cycle = t % period
            back = in_cycle >= half
            t_move = in_cycle - half if back else in_cycle
            count = 0
            for seg in range(8):
                count += starts[seg] <= t_move
            seg = min(max(count - 1, 0), 6)
            tau = min(max(t_move, 0.0), end) - starts[seg]
            tau2 = tau * tau
            vel = v0[seg] + a0[seg] * tau + jerks[seg] * tau2 / 2
            pos = p0[seg] + v0[seg] * tau + a0[seg] * tau2 / 2 + jerks[seg] * math.pow(tau, 3.0) / 6
            if t_move > end:
                pos = stroke_mm[i]
            elif t_move < 0.0:
                pos = 0.0
            if not (t_move >= 0.0 and t_move <= end):
                vel = 0.0
            if back:  # the way back: mirrored
                pos, vel = stroke_mm[i] - pos, -1.0 * vel
            if t < 0.0:
                pos, vel = 0.0, 0.0
            # The unit tangent at arc length pos (clipped to the path).
            s = min(max(pos, 0.0), length_mm)
            piece = min(max(np.searchsorted(s0_mm, s, side="right") - 1, 0), n_pieces - 1)
            if radius_mm[piece] > 0.0:
                theta = (s - s0_mm[piece]) / radius_mm[piece]
                cos, sin = math.cos(theta), math.sin(theta)
                for axis in range(3):
                    out[i, k, axis] = (-sin * outward[piece, axis] + cos * tangent[piece, axis]) * vel
            else:
                for axis in range(3):
                    out[i, k, axis] = tangent[piece, axis] * vel
