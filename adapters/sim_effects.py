"""What a real cell does that the ideal simulated cell does not, as small pure functions.

:mod:`adapters.simulated` uses these to build cells *outside* the model class the physics
prior is derived from (the configured door path, the ideal S-curve, a few linear modes driven
by the platform's Y acceleration). Every effect is off by default.

1. **Executed profile** (``[adapter.options.executed]``). The robot runs a set-point that a
   controller smooths with a moving average of ``smoothing_ms`` (an FIR of ``N`` taps of
   ``1/N`` at the simulation clock, as controllers filter their interpolator output), and
   the platform follows it through a servo loop of bandwidth ``f_s`` and damping ``ζ_s``::

       H_servo(s) = ω_s² / (s² + 2 ζ_s ω_s s + ω_s²),   ω_s = 2π f_s

   Both are LTI with unit DC gain, so they act on the Cartesian position, velocity and
   acceleration alike and keep the period of the cyclic motion; they run over the whole
   burst from rest, so the start and stop transients are right (:func:`profile_filters`,
   :func:`apply_profile`).
2. **Rocking modes** (``pivot_mm`` of a mode). A mode is a rigid rotation ``θ`` of the frame
   about an X axis through ``(y_c, z_c)`` (robot base frame, mm). Its coordinate ``x`` is the
   Y displacement at the robot mount (the origin), so ``θ = x / z_c`` and a point ``(y, z)``
   moves by ``φ_Y = 1 − z/z_c`` in Y and ``φ_Z = (y − y_c)/z_c`` in Z per unit ``x``
   (:func:`rocking_shape`). The platform's inertia force ``−m·a_p`` at ``r_p(t)`` (a rigid
   robot carries it to the mount with its moment) drives the mode with
   ``u = φ_Y(r_p)·a_y + (φ_Z(r_p) + c_z)·a_z``, the frame sensor at ``r_s`` reads
   ``φ_Y(r_s)·ẍ`` and the platform sensor ``φ_Y(r_p)·ẍ``. Without a pivot ``φ_Y = 1``,
   ``φ_Z = 0``: the translational mode of docs/method.md §3.
3. **Nonlinear modes** (``stiffness_ratio``, ``damping_growth``): bolted joints that stick at
   small amplitude and micro-slip at large amplitude (:func:`nonlinear_mode_acc`)::

       ẍ + 2ζω ẋ + c₂ ẋ|ẋ| + ω² x (1 + (ρ − 1) r²/(1 + r²)) = −g u,   r = x / x_ref

   ``ρ`` is the large-amplitude over small-amplitude stiffness (``ρ < 1`` softens),
   reached half-way at ``x_ref = A_ref/ω²`` (``A_ref = ref_amplitude_m_s2``, the mode's
   acceleration amplitude). The quadratic damping adds ``Δζ = 4 c₂ X/(3π)`` at amplitude
   ``X`` (harmonic balance), so ``c₂ = 3π·damping_growth/(4 x_ref)`` adds
   ``damping_growth`` to ζ at ``A_ref`` and grows linearly with amplitude. Classical RK4
   at the simulation clock with the drive linearly interpolated between samples.
4. **Outlier repeats** (``[adapter.options.outliers]``): with probability ``p`` a repeat is
   hit by a knock on the frame (the modes ringing from an impulse, peak ``bump_m_s2``, at a
   uniform time in the window; :func:`knock`) and/or a frame-sensor gain error
   ``scale`` (a loosened mount), drawn from a stream of its own (:func:`draw_outlier`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field
from scipy import signal as sps

_Strict = ConfigDict(extra="forbid", strict=True, frozen=True)


class ExecutedOptions(BaseModel):
    """What the robot really runs, when it differs from ``[cell]`` (the simulator only).

    Attributes
    ----------
    path_mm : list of (x, y, z) or None
        Executed path corners, mm; None: ``[cell].path_mm``.
    blend_radius_mm : float or None
        Executed corner blend radius, mm, >= 0; None: ``[cell].blend_radius_mm``.
    dwell_s : float or None
        Executed rest at each end, s, >= 0; None: ``[cell].dwell_s``.
    smoothing_ms : float
        Length of the controller's moving-average set-point filter, ms, >= 0 (0: none).
    servo_bandwidth_hz : float or None
        Natural frequency of the 2nd-order position tracking, Hz; None: ideal tracking.
    servo_damping : float
        Its damping ratio, > 0. Ours: 0.7 (a well-tuned position loop).
    """

    model_config = _Strict
    path_mm: list[list[float]] | None = None
    blend_radius_mm: float | None = Field(None, ge=0)
    dwell_s: float | None = Field(None, ge=0)
    smoothing_ms: float = Field(0.0, ge=0, le=1000)
    servo_bandwidth_hz: float | None = Field(None, gt=0)
    servo_damping: float = Field(0.7, gt=0, le=5)


class OutlierOptions(BaseModel):
    """Repeat-level artefacts (off by default).

    Attributes
    ----------
    probability : float
        Chance that a repeat is hit, in [0, 1].
    bump_m_s2 : float
        Peak of the knock's frame response, m/s², >= 0 (0: no knock).
    scale : float
        Frame-sensor gain of a hit repeat, > 0 (1: no gain error).
    """

    model_config = _Strict
    probability: float = Field(0.0, ge=0, le=1)
    bump_m_s2: float = Field(0.0, ge=0)
    scale: float = Field(1.0, gt=0)

    @property
    def active(self) -> bool:
        """Whether a hit would change anything (and so whether any draw is made)."""
        return self.probability > 0 and (self.bump_m_s2 > 0 or self.scale != 1.0)


# --------------------------------------------------------------------------- executed profile


def profile_filters(executed: ExecutedOptions, fs_hz: float) -> list[tuple[NDArray, NDArray]]:
    """``(b, a)`` of the set-point FIR and the servo loop at ``fs_hz`` (empty: ideal profile)."""
    filters = []
    taps = round(executed.smoothing_ms * 1e-3 * fs_hz)
    if taps > 1:
        filters.append((np.full(taps, 1.0 / taps), np.array([1.0])))
    if executed.servo_bandwidth_hz is not None:
        w = 2.0 * math.pi * executed.servo_bandwidth_hz
        b, a, _ = sps.cont2discrete(([w * w], [1.0, 2.0 * executed.servo_damping * w, w * w]),
                                    1.0 / fs_hz, method="foh")
        filters.append((np.ravel(b), np.asarray(a)))
    return filters


def apply_profile(x: NDArray[np.float64], filters: Sequence[tuple[NDArray, NDArray]]) -> NDArray[np.float64]:
    """Run ``x`` (shape (n, k), at rest before its first sample) through ``filters`` along time.

    For positions pass ``pos − pos[0]`` (unit DC gain: the rest position is kept).
    """
    for b, a in filters:
        x = sps.lfilter(b, a, x, axis=0)
    return x


# --------------------------------------------------------------------------- frame


def rocking_shape(pivot_mm: Sequence[float] | None, pos_mm: NDArray[np.float64]
                  ) -> tuple[NDArray[np.float64] | float, NDArray[np.float64] | float]:
    """Mode shape ``(φ_Y, φ_Z)`` per unit Y displacement at the mount, at points ``pos_mm``.

    Parameters
    ----------
    pivot_mm : (y_c, z_c) or None
        Rocking axis, mm (``z_c != 0``); None: a translational mode, ``(1.0, 0.0)``.
    pos_mm : ndarray of shape (n, 3) or (3,)
        Points (x, y, z), mm.

    Returns
    -------
    phi_y, phi_z : ndarray of shape (n,) (or floats)
        ``1 − z/z_c`` and ``(y − y_c)/z_c``, dimensionless.
    """
    if pivot_mm is None:
        return 1.0, 0.0
    y_c, z_c = pivot_mm
    pos = np.asarray(pos_mm, dtype=float)
    return 1.0 - pos[..., 2] / z_c, (pos[..., 1] - y_c) / z_c


def nonlinear_mode_acc(drive: NDArray[np.float64], fs_hz: float, freq_hz: float, damping: float,
                       gain: float, stiffness_ratio: float, damping_growth: float,
                       ref_amplitude_m_s2: float) -> NDArray[np.float64]:
    """Acceleration ``ẍ`` (m/s², shape (n,)) of one nonlinear mode driven by ``u`` from rest.

    Parameters
    ----------
    drive : ndarray of shape (n,)
        ``u`` on the clock ``fs_hz``, m/s² (piecewise linear between samples).
    fs_hz : float
        Sample rate, Hz (the step of the RK4 integration).
    freq_hz, damping, gain : float
        Small-amplitude ``f``, ``ζ`` and modal gain ``g`` (as a linear mode).
    stiffness_ratio, damping_growth, ref_amplitude_m_s2 : float
        ``ρ``, ``Δζ`` at the reference amplitude, and ``A_ref`` in m/s² (module docstring).
    """
    w = 2.0 * math.pi * freq_hz
    w2, c1 = w * w, 2.0 * damping * w
    x_ref = ref_amplitude_m_s2 / w2
    inv_ref2, kappa = 1.0 / (x_ref * x_ref), stiffness_ratio - 1.0
    c2 = 3.0 * math.pi * damping_growth / (4.0 * x_ref)
    h = 1.0 / fs_hz
    force = (-gain * np.asarray(drive, dtype=float)).tolist()

    def acc(x: float, v: float, f: float) -> float:
        r2 = x * x * inv_ref2
        return f - c1 * v - c2 * v * abs(v) - w2 * x * (1.0 + kappa * r2 / (1.0 + r2))

    out = [0.0] * len(force)
    x = v = 0.0
    for n in range(len(force) - 1):
        f0, f1 = force[n], force[n + 1]
        fm = 0.5 * (f0 + f1)
        a1 = acc(x, v, f0)
        out[n] = a1
        v2 = v + 0.5 * h * a1
        a2 = acc(x + 0.5 * h * v, v2, fm)
        v3 = v + 0.5 * h * a2
        a3 = acc(x + 0.5 * h * v2, v3, fm)
        v4 = v + h * a3
        a4 = acc(x + h * v3, v4, f1)
        x += h / 6.0 * (v + 2.0 * v2 + 2.0 * v3 + v4)
        v += h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
    if force:
        out[-1] = acc(x, v, force[-1])
    return np.asarray(out)


# --------------------------------------------------------------------------- outliers


class Outlier(NamedTuple):
    """The artefact of one hit repeat: knock time (s in the window, or None) and sensor gain."""

    bump_at_s: float | None
    scale: float


def draw_outlier(options: OutlierOptions, window_s: float, rng: np.random.Generator) -> Outlier | None:
    """Whether this repeat is hit, and how; None when it is not (or outliers are off)."""
    if not options.active or rng.random() >= options.probability:
        return None
    bump_at = float(rng.uniform(0.0, window_s)) if options.bump_m_s2 > 0 else None
    return Outlier(bump_at, options.scale)


def knock(t_s: NDArray[np.float64], at_s: float, peak_m_s2: float,
          modes: Sequence[tuple[float, float, float]]) -> NDArray[np.float64]:
    """A knock on the frame at ``at_s``: the modes ring from an impulse, scaled to ``peak_m_s2``.

    ``Σ_i g_i · exp(−ζ_i ω_i τ) · sin(ω_i √(1−ζ_i²) τ)`` for ``τ = t − at_s >= 0`` (an
    impulse gives each mode a velocity in proportion to its gain), 0 before.

    Parameters
    ----------
    t_s : ndarray of shape (n,)
        Times, s.
    at_s : float
        Time of the knock, s.
    peak_m_s2 : float
        Largest absolute value of the result, m/s².
    modes : sequence of (freq_hz, damping, gain)

    Returns
    -------
    ndarray of shape (n,)
        Frame acceleration, m/s².
    """
    tau = np.maximum(np.asarray(t_s, dtype=float) - at_s, 0.0)
    out = np.zeros_like(tau)
    for freq_hz, damping, gain in modes:
        w = 2.0 * math.pi * freq_hz
        out += gain * np.exp(-damping * w * tau) * np.sin(w * math.sqrt(1.0 - damping**2) * tau)
    peak = float(np.max(np.abs(out)))
    return out * (peak_m_s2 / peak) if peak > 0 else out
