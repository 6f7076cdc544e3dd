"""Harmonic content of the cyclic PPM and its proximity to the frame's resonance.

docs/method.md §2 (paper §3.1–3.2, eqs. 2–13) and §3 (eqs. 14–15). The cyclic acceleration obeys
``acc(t + T/2) = −acc(t)``, so only odd harmonics ``k = 1, 3, 5, …`` of ``f0 = 1/T`` exist.
Through the piecewise-constant jerk, the complex Fourier coefficient of order ``k`` is
(reconstruction of eq. 13)::

    |c_k| = (4·v_p/T) · |sinc(k·ω0·a_p/(2j))| · |sinc(k·ω0·v_p/(2a_p))| · |sin(k·ω0·L/(2v_p))|

with ``sinc(x) = sin(x)/x``, ``ω0 = 2π/T``; ``|c_k| = 0`` for even ``k``. The one-sided
amplitude of harmonic ``k`` is ``2|c_k|`` (mm/s²). Each factor's zeros are a residual-
vibration condition: jerk, acceleration or travel time equal to whole natural periods.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from objectives.profiles import cycle_time_s, reached_peaks

# Paper: orders the analysis keeps (its Fig. 4b shows k = 1, 3, 5; resonance sits near k = 5–7).
DEFAULT_ORDERS = (1, 3, 5, 7)


class HarmonicSpectrum(NamedTuple):
    """Harmonics of the cyclic PPM; ``S`` is the broadcast shape of the motion parameters.

    Attributes
    ----------
    orders : ndarray of int, shape (K,)
        Harmonic orders ``1 … max_order``.
    freq_hz : ndarray of shape S + (K,)
        ``k·f0``, Hz.
    amplitude_mm_s2 : ndarray of shape S + (K,)
        One-sided amplitude ``2|c_k|``, mm/s² (0 for even ``k``).
    """

    orders: NDArray[np.int64]
    freq_hz: NDArray[np.float64]
    amplitude_mm_s2: NDArray[np.float64]


class AmplitudeSpectrum(NamedTuple):
    """One-sided amplitude spectrum of a sampled signal.

    Attributes
    ----------
    freq_hz : ndarray of shape (n // 2 + 1,)
        Frequencies from 0 to Nyquist, Hz.
    amplitude : ndarray of shape (n // 2 + 1,)
        Amplitude in the signal's unit: a sinusoid of amplitude ``A`` on a bin gives ``A``.
    """

    freq_hz: NDArray[np.float64]
    amplitude: NDArray[np.float64]


def _check_order(max_order: int) -> int:
    if isinstance(max_order, bool) or not isinstance(max_order, int | np.integer) or max_order < 1:
        raise ValueError(f"max_order must be an integer >= 1, got {max_order!r}")
    return int(max_order)


def _check_positive(name: str, value: ArrayLike) -> NDArray[np.float64]:
    arr = np.asarray(value, dtype=float)
    if arr.size == 0 or not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ValueError(f"{name} must be positive and finite, got {value!r}")
    return arr


def _sinc(x: NDArray[np.float64]) -> NDArray[np.float64]:
    """``sin(x)/x`` (unnormalised; 1 at 0)."""
    return np.sinc(x / np.pi)


def harmonic_amplitudes(
    stroke_mm: ArrayLike,
    v: ArrayLike,
    a: ArrayLike,
    j: ArrayLike,
    dwell_s: ArrayLike,
    max_order: int = 7,
) -> HarmonicSpectrum:
    """Closed-form harmonic amplitudes of the cyclic jerk-limited PPM (docs/method.md §2, eq. 13).

    Parameters
    ----------
    stroke_mm, v, a, j, dwell_s : array_like, broadcastable to a shape ``S``
        Stroke ``L`` (mm), limits ``v`` (mm/s), ``a`` (mm/s²), ``j`` (mm/s³) and the dwell at
        each end (s). Thousands of candidates evaluate in one call.
    max_order : int
        Highest harmonic order ``K``.

    Returns
    -------
    HarmonicSpectrum
        ``orders`` (K,), ``freq_hz`` and ``amplitude_mm_s2`` of shape ``S + (K,)``.

    Examples
    --------
    >>> spec = harmonic_amplitudes(500.0, 2000.0, 50000.0, 2.5e6, 0.02, max_order=3)
    >>> spec.orders.tolist(), spec.amplitude_mm_s2.round(-1).tolist()
    ([1, 2, 3], [22340.0, 0.0, 9400.0])
    """
    orders = np.arange(1, _check_order(max_order) + 1)
    v_p, a_p = reached_peaks(stroke_mm, v, a, j)
    period = cycle_time_s(stroke_mm, v, a, j, dwell_s)
    length = np.asarray(stroke_mm, dtype=float)
    jerk = np.asarray(j, dtype=float)
    shape = np.broadcast_shapes(v_p.shape, period.shape)
    v_p, a_p, period, length, jerk = (
        np.broadcast_to(x, shape)[..., None] for x in (v_p, a_p, period, length, jerk)
    )
    w = orders * (2.0 * np.pi / period)  # k·ω0, rad/s
    c_k = (
        (4.0 * v_p / period)
        * np.abs(_sinc(w * a_p / (2.0 * jerk)))
        * np.abs(_sinc(w * v_p / (2.0 * a_p)))
        * np.abs(np.sin(w * length / (2.0 * v_p)))
    )
    amplitude = np.where(orders % 2 == 1, 2.0 * c_k, 0.0)
    return HarmonicSpectrum(orders, orders / period, amplitude)


def amplitude_spectrum(samples: ArrayLike, fs_hz: float) -> AmplitudeSpectrum:
    """One-sided FFT amplitude spectrum of a sampled signal (no window, no detrend).

    Parameters
    ----------
    samples : array_like of shape (n,)
        Signal, any unit; n >= 1, finite.
    fs_hz : float
        Sampling rate, Hz.

    Returns
    -------
    AmplitudeSpectrum
        ``amplitude[0]`` is the mean; other bins are ``2|X_m|/n`` (the Nyquist bin of an even
        ``n`` is ``|X_m|/n``), so ``A·cos(2π f t)`` with ``f`` on a bin gives ``A``.
    """
    x = np.asarray(samples, dtype=float)
    if x.ndim != 1 or x.size == 0 or not np.all(np.isfinite(x)):
        raise ValueError(f"samples must be a non-empty finite 1-D array, got shape {x.shape}")
    fs = float(_check_positive("fs_hz", fs_hz))
    n = x.size
    amplitude = np.abs(np.fft.rfft(x)) / n
    amplitude[1 : (n + 1) // 2] *= 2.0  # every bin but DC and (even n) Nyquist has a twin
    return AmplitudeSpectrum(np.fft.rfftfreq(n, d=1.0 / fs), amplitude)


def harmonic_proximity(
    base_freq_hz: ArrayLike, natural_freq_hz: float, orders: ArrayLike = DEFAULT_ORDERS
) -> NDArray[np.float64]:
    """Harmonic proximity ``λ_k = |k·f0 − fn| / fn`` (docs/method.md §3, eq. 15).

    ``λ_k = 0`` is resonance; larger is better.

    Parameters
    ----------
    base_freq_hz : array_like of shape S
        Base frequency ``f0 = 1/T``, Hz.
    natural_freq_hz : float
        Frame natural frequency ``fn``, Hz.
    orders : array_like of int, shape (K,)
        Harmonic orders ``k``, >= 1.

    Returns
    -------
    ndarray of shape S + (K,)
        ``λ_k``, dimensionless.
    """
    f0 = _check_positive("base_freq_hz", base_freq_hz)
    fn = float(_check_positive("natural_freq_hz", natural_freq_hz))
    k = np.asarray(orders)
    if k.ndim != 1 or k.size == 0 or not np.issubdtype(k.dtype, np.integer) or np.any(k < 1):
        raise ValueError(f"orders must be a non-empty 1-D array of integers >= 1, got {orders!r}")
    return np.abs(f0[..., None] * k - fn) / fn


def _check_interval(name: str, interval: tuple[float, float]) -> tuple[float, float]:
    try:
        lo, hi = (float(x) for x in interval)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a pair (lo, hi), got {interval!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi):
        raise ValueError(f"{name} must be (lo, hi) with 0 < lo < hi, finite, got {interval!r}")
    return lo, hi


def resonant_cycle_times(
    band_hz: tuple[float, float], max_order: int
) -> list[tuple[float, float]]:
    """Cycle-time intervals that put an odd harmonic ``k ≤ max_order`` in the band (docs/method.md §3).

    Harmonic ``k`` lies in ``[lo, hi]`` Hz exactly when ``T ∈ [k/hi, k/lo]``.

    Parameters
    ----------
    band_hz : (lo, hi)
        Resonance band of the frame, Hz, ``0 < lo < hi``.
    max_order : int
        Highest order considered.

    Returns
    -------
    list of (t_lo_s, t_hi_s)
        Closed intervals, s, sorted and merged where they overlap.
    """
    lo, hi = _check_interval("band_hz", band_hz)
    merged: list[list[float]] = []
    for k in range(1, _check_order(max_order) + 1, 2):
        t_lo, t_hi = k / hi, k / lo
        if merged and t_lo <= merged[-1][1]:
            merged[-1][1] = max(merged[-1][1], t_hi)
        else:
            merged.append([t_lo, t_hi])
    return [(t_lo, t_hi) for t_lo, t_hi in merged]


def safe_cycle_time_windows(
    band_hz: tuple[float, float], max_order: int, t_range_s: tuple[float, float]
) -> list[tuple[float, float]]:
    """Cycle-time windows where no odd harmonic ``k ≤ max_order`` falls in the band (docs/method.md §3).

    The complement, within ``t_range_s``, of :func:`resonant_cycle_times`. For the paper's
    band 6.76–9.2 Hz and ``max_order = 7`` one window is ≈ 0.7396–0.7609 s: the 5th harmonic
    above, the 7th below the band.

    Parameters
    ----------
    band_hz : (lo, hi)
        Resonance band, Hz, ``0 < lo < hi``.
    max_order : int
        Highest harmonic order kept out of the band.
    t_range_s : (t_min, t_max)
        Cycle times considered, s, ``0 < t_min < t_max``.

    Returns
    -------
    list of (t_start_s, t_end_s)
        Open intervals, s, sorted; empty when the whole range is resonant.

    Examples
    --------
    >>> [(round(a, 4), round(b, 4)) for a, b in
    ...  safe_cycle_time_windows((6.76, 9.2), 7, (0.7, 0.8))]
    [(0.7396, 0.7609)]
    """
    t_min, t_max = _check_interval("t_range_s", t_range_s)
    windows: list[tuple[float, float]] = []
    cursor = t_min
    for t_lo, t_hi in resonant_cycle_times(band_hz, max_order):
        if t_lo > cursor:
            windows.append((cursor, min(t_lo, t_max)))
        cursor = max(cursor, t_hi)
        if cursor >= t_max:
            break
    if cursor < t_max:
        windows.append((cursor, t_max))
    return [(a, b) for a, b in windows if b > a]
