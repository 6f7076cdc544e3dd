"""Features of a trial from the two IMU signals: arrays in, numbers out (docs/method.md §4).

* cycle time from the moving-platform acceleration (:func:`estimate_cycle_time_s`);
* vibration index from the frame acceleration (:func:`vibration_index`), and the one a
  noise-free signal reads through sensor noise (:func:`expected_vibration_index`);
* mean and standard error over repeats (:func:`summarize_repeats`);
* sensor saturation (:func:`saturation_fraction`, :func:`is_saturated`);
* the frame's frequency response robot → frame and its resonance (docs/method.md §3;
  :func:`frequency_response`, :func:`find_resonance`).

Signals are 1-D arrays of acceleration in m/s² sampled at ``fs_hz`` (200 Hz on the paper's
hardware), as in :class:`adapters.Recording`.

The paper's cycle time ``(t_stop − t_start)/n`` is biased low by one dwell: the last dwell is
rest, so it never shows in the signal. Here the threshold only brackets the motion, and the
period comes from the autocorrelation of the motion segment, whose peaks sit exactly at the
half period (acc(t + T/2) = −acc(t), docs/method.md §2) and at the period.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import signal as sps
from scipy import special

# Ours: window of the moving average that smooths |acc − rest| before the threshold, s.
SMOOTH_WINDOW_S = 0.05
# Ours: motion threshold = max(NOISE_FACTOR·σ_noise, PEAK_FRACTION·max envelope). The smoothed
# |noise| has mean ≈ 0.8σ and a spread ≈ 0.2σ at 200 Hz, so 3σ is far above rest.
NOISE_FACTOR = 3.0
PEAK_FRACTION = 0.1
# Ours: rest kept on either side of the detected motion in the autocorrelation segment, s.
SEGMENT_MARGIN_S = 0.1
# Ours: half-width of the acceleration-autocorrelation search around the velocity estimate, s.
# The nearest competing acceleration peak (accel vs decel pulse of one move, lag L/v_p) lies
# t_acc + dwell >= 2·sqrt(v_p/j) ≈ 40 ms away on the paper's grid.
REFINE_HALF_WIDTH_S = 0.01
# Ours: the acceleration autocorrelation is evaluated at 1/16-sample lags (band-limited
# interpolation through the FFT), so the final parabola sits on a smooth curve; on synthetic
# 200 Hz S-curve signals this lowers the worst error from 0.13 % to 0.09 %.
LAG_UPSAMPLE = 16
# Ours: default saturation test: within 0.5 % of the range, on more than 0.1 % of samples.
SATURATION_TOLERANCE = 0.005
SATURATION_MIN_FRACTION = 0.001
# Physics: half-power (−3 dB) level of a resonance peak.
HALF_POWER = 1.0 / math.sqrt(2.0)
# Ours: a repeat is an outlier beyond this many robust standard deviations of its trial's
# repeats (4: a Gaussian repeat of 4 is flagged about once in 10⁴ trials) ...
OUTLIER_Z = 4.0
# ... and never within this fraction of the median (four repeats that agree to 0.1 % give a
# MAD of almost nothing; the cycle-to-cycle scatter of real cells is a few percent).
OUTLIER_FLOOR = 0.05
# Ours: the rest rest_noise_rms reads: from REST_SKIP_S into the recording (a sensor low-pass
# started at the window's first sample settles within it) to REST_GUARD_S before the motion's
# detected start, and at least REST_MIN_SAMPLES samples of it (0.1 s at 200 Hz).
REST_SKIP_S = 0.05
REST_GUARD_S = 0.05
REST_MIN_SAMPLES = 20
# Ours: zero-padding factor of the FRF (finer frequency grid for the peak search).
FRF_ZERO_PAD = 4
# Ours: a resonance is only looked for where the input PSD is at least this fraction of its
# maximum in the search band; elsewhere (between the harmonics of a single periodic burst)
# H1 = output noise / almost no input, and spurious peaks appear.
MIN_INPUT_FRACTION = 1e-3


# --------------------------------------------------------------------------- input checks


def as_signal(name: str, values: ArrayLike) -> NDArray[np.float64]:
    arr = np.asarray(values, dtype=float)
    if arr.ndim != 1 or arr.size == 0:
        raise ValueError(f"{name} must be a non-empty 1-D array, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} has {int(np.sum(~np.isfinite(arr)))} non-finite samples")
    return arr


def check_fs(fs_hz: float) -> float:
    if not (isinstance(fs_hz, int | float | np.floating | np.integer) and math.isfinite(fs_hz)
            and fs_hz > 0):
        raise ValueError(f"fs_hz must be a positive finite sampling rate, got {fs_hz!r}")
    return float(fs_hz)


def check_band(band_hz: tuple[float, float], fs_hz: float) -> tuple[float, float]:
    lo, hi = (float(x) for x in band_hz)
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 <= lo < hi):
        raise ValueError(f"band_hz must be (lo, hi) with 0 <= lo < hi, got {band_hz!r}")
    if hi > fs_hz / 2:
        raise ValueError(f"band_hz={band_hz!r} exceeds the Nyquist frequency {fs_hz / 2} Hz")
    return lo, hi


# --------------------------------------------------------------------------- cycle time


def _robust_sigma(x: NDArray[np.float64]) -> float:
    """σ of a Gaussian sample from its median absolute deviation, ``1.4826 · MAD``."""
    return float(1.4826 * np.median(np.abs(x - np.median(x))))


def _noise_sigma(x: NDArray[np.float64]) -> float:
    """Robust white-noise σ from the MAD of first differences (rest, cruise and dwell dominate)."""
    d = np.diff(x)
    if d.size == 0:
        return 0.0
    return _robust_sigma(d) / math.sqrt(2.0)


def motion_bounds(x: NDArray[np.float64], fs_hz: float) -> tuple[int, int]:
    """First and last sample where the smoothed ``|x|`` (rest removed) exceeds the threshold."""
    width = max(1, round(SMOOTH_WINDOW_S * fs_hz))
    envelope = np.convolve(np.abs(x), np.ones(width) / width, mode="same")
    floor = NOISE_FACTOR * _noise_sigma(x)
    peak = float(envelope.max())
    if not peak > floor:
        raise ValueError(
            f"no motion found: smoothed |acc| peaks at {peak:.3g} m/s^2, noise floor {floor:.3g}"
        )
    above = np.flatnonzero(envelope > max(floor, PEAK_FRACTION * peak))
    return int(above[0]), int(above[-1])


def _parabolic_peak(r: NDArray[np.float64], lo: int, hi: int) -> float:
    """Fractional index of the maximum of ``r`` within ``[lo, hi]`` (3-point parabola)."""
    lo, hi = max(lo, 1), min(hi, r.size - 2)
    if hi < lo:
        raise ValueError("no motion found: the motion segment is too short for its period")
    k = lo + int(np.argmax(r[lo : hi + 1]))
    left, mid, right = r[k - 1], r[k], r[k + 1]
    curvature = left - 2.0 * mid + right
    shift = 0.5 * (left - right) / curvature if curvature < 0 else 0.0
    return k + float(np.clip(shift, -0.5, 0.5))


def _autocorrelation(x: NDArray[np.float64], upsample: int = 1) -> NDArray[np.float64]:
    """``r(lag) = Σ_t x[t]·x[t + lag]`` at lags ``0, 1/upsample, 2/upsample, …`` samples.

    No normalisation: the motion segment starts and ends at rest, so the sum over the whole
    segment is unbiased. Fractional lags are the band-limited (FFT) interpolation.
    """
    nfft = 2 * x.size
    power = np.abs(np.fft.rfft(x, nfft)) ** 2
    r = np.fft.irfft(power, upsample * nfft) * upsample
    return r[: upsample * x.size]


def rest_to_rest_velocity(acc: NDArray[np.float64], fs_hz: float) -> NDArray[np.float64]:
    """Velocity by integration, with the linear drift removed so that it ends at rest."""
    vel = np.cumsum(acc) / fs_hz
    return vel - vel[-1] * np.arange(1, vel.size + 1) / vel.size


def estimate_cycle_time_s(robot_acc: ArrayLike, fs_hz: float, n_cycles: int) -> float:
    """PPM cycle time from the moving-platform acceleration (docs/method.md §4, refined).

    1. Rest level = median of the signal (rest, cruise and dwells all read it, so sensor bias
       and gravity drop out); a threshold on the smoothed ``|acc − rest|`` brackets the motion.
    2. Coarse half period: the most negative lag of the autocorrelation of the velocity (the
       integrated segment), where every go lobe meets the next, opposite, return lobe. Unlike
       the acceleration, the velocity has no second such lag (accel vs decel pulse of a move).
    3. Fine half period: the most negative lag of the acceleration autocorrelation within
       ±``REFINE_HALF_WIDTH_S`` of the coarse value (``acc(t + T/2) = −acc(t)``, docs/method.md §2);
       for ``n_cycles ≥ 2`` the positive peak near ``T`` likewise. Peaks are located with a
       3-point parabola. Motion that stops early (not ``n_cycles`` full cycles) is not detected.

    Accuracy on synthetic 200 Hz signals (noise up to 1 m/s², any offset, lead-in): < 0.2 %.
    An acceleration with steps (the centripetal term entering a corner blend) sampled with no
    anti-alias filter limits a single cycle (``n_cycles = 1``) to ≈ 1 %; a 40 Hz low-pass
    before sampling, as the IMU's own filter does, brings it back under 0.1 %.

    Parameters
    ----------
    robot_acc : array_like of shape (n_samples,)
        Platform acceleration along the main motion axis, m/s² (any constant offset).
    fs_hz : float
        Sampling rate, Hz.
    n_cycles : int
        PPM cycles executed inside the recording, >= 1.

    Returns
    -------
    float
        Cycle time ``T``, s.

    Raises
    ------
    ValueError
        Bad input, or no motion above the noise.
    """
    x = as_signal("robot_acc", robot_acc)
    fs = check_fs(fs_hz)
    if isinstance(n_cycles, bool) or not isinstance(n_cycles, int | np.integer) or n_cycles < 1:
        raise ValueError(f"n_cycles must be an integer >= 1, got {n_cycles!r}")
    x = x - np.median(x)
    start, stop = motion_bounds(x, fs)
    margin = round(SEGMENT_MARGIN_S * fs)
    seg = x[max(0, start - margin) : stop + margin + 1]
    r_vel = _autocorrelation(rest_to_rest_velocity(seg, fs))
    coarse = _parabolic_peak(-r_vel, 1, r_vel.size - 2)  # half period, samples
    up = LAG_UPSAMPLE
    r_acc = _autocorrelation(seg, up)  # lag index / up = lag in samples
    width = up * max(2, math.ceil(REFINE_HALF_WIDTH_S * fs))
    half = _parabolic_peak(-r_acc, round(up * coarse) - width, round(up * coarse) + width) / up
    if n_cycles == 1:
        return 2.0 * half / fs
    lag = round(2.0 * up * half)
    return _parabolic_peak(r_acc, lag - width, lag + width) / up / fs


# --------------------------------------------------------------------------- vibration, repeats


def vibration_index(frame_acc: ArrayLike) -> float:
    """Vibration index: maximum ``|frame acceleration − bias|`` over the window (docs/method.md §4).

    The bias is the median of the whole signal: the frame oscillates about its rest reading,
    so the median tracks sensor bias and gravity without needing to know where the rest is.

    Parameters
    ----------
    frame_acc : array_like of shape (n_samples,)
        Frame acceleration along the main motion axis, m/s².

    Returns
    -------
    float
        Vibration index ``A``, m/s².
    """
    x = as_signal("frame_acc", frame_acc)
    return float(np.max(np.abs(x - np.median(x))))


def rest_noise_rms(robot_acc: ArrayLike, frame_acc: ArrayLike, fs_hz: float) -> float | None:
    """The frame IMU's noise RMS (m/s²) from the rest before the platform moves (docs/method.md
    §9.9): a robust spread (1.4826 · MAD) of the frame signal from :data:`REST_SKIP_S` into the recording to
    :data:`REST_GUARD_S` before the platform's motion starts (:func:`motion_bounds` of
    ``robot_acc``); None when that rest holds fewer than :data:`REST_MIN_SAMPLES` samples.

    At rest the frame reads its bias and the noise; the skip leaves out a sensor filter's
    start, the guard the motion's onset."""
    robot, frame = as_signal("robot_acc", robot_acc), as_signal("frame_acc", frame_acc)
    fs = check_fs(fs_hz)
    start, _ = motion_bounds(robot, fs)
    rest = frame[round(REST_SKIP_S * fs) : max(0, start - round(REST_GUARD_S * fs))]
    if rest.size < REST_MIN_SAMPLES:
        return None
    return _robust_sigma(rest)


def expected_vibration_index(frame_acc: ArrayLike, noise_rms_m_s2: float, *,
                             samples_per_point: float = 1.0, grid: int = 64) -> float:
    """The vibration index (:func:`vibration_index`) that a noise-free frame signal reads through
    additive Gaussian sensor noise, in expectation: ``E[max_k |s_k + n_k|]``, m/s²
    (docs/method.md §9.9).

    The peak of signal + noise exceeds the signal's, by more where many samples come close to
    it (a flat steady state) than where one transient sets it, so the bias moves from one
    ``(v, a, j)`` to another (``benchmarks/results/noise_limit.md``). With the noise independent
    between samples, ``P(max ≤ m) = Π_k P(|s_k + n_k| ≤ m)`` and ``E[max] = ∫ (1 − P(max ≤ m)) dm``,
    integrated over ``grid`` points from 3σ below the signal's peak (where ``P`` ≈ 0) to 7σ above
    it, over the samples within 6σ of the peak (the others' factors are 1 to rounding). The
    MPU9250's low-pass correlates neighbouring output samples (lag-1 ≈ 0.5 at 200 Hz); the
    independent form is within 1 % of the correlated noise's mean peak on the noisy benchmark
    cell (``tests/objectives/test_features.py``).

    Parameters
    ----------
    frame_acc : array_like of shape (n_samples,)
        The noise-free frame acceleration about its rest, m/s², at the sensor's output rate (or
        on a grid of ``samples_per_point`` output samples per point).
    noise_rms_m_s2 : float
        The sensor noise's standard deviation at its output rate, m/s², >= 0.
    samples_per_point : float
        Output samples each point of ``frame_acc`` stands for (its factor's power): 1 for a
        signal at the output rate.
    grid : int
        Points of the integral over the peak, >= 16.

    Returns
    -------
    float
        ``E[max |s + n|]``, m/s²; ``max |s|`` without noise.
    """
    s = as_signal("frame_acc", frame_acc)
    if not (math.isfinite(noise_rms_m_s2) and noise_rms_m_s2 >= 0):
        raise ValueError(f"noise_rms_m_s2 must be finite and >= 0, got {noise_rms_m_s2!r}")
    if not (math.isfinite(samples_per_point) and samples_per_point > 0) or grid < 16:
        raise ValueError(f"samples_per_point must be > 0 and grid >= 16, got {samples_per_point!r}, {grid!r}")
    top = float(np.max(np.abs(s)))
    if noise_rms_m_s2 == 0:
        return top
    sigma = noise_rms_m_s2
    near = s[np.abs(s) > top - 6.0 * sigma]
    m = np.linspace(max(0.0, top - 3.0 * sigma), top + 7.0 * sigma, grid)
    scale = math.sqrt(2.0) * sigma
    inside = 0.5 * (special.erf((m[:, None] - near) / scale) - special.erf((-m[:, None] - near) / scale))
    below = np.exp(samples_per_point * np.log(np.maximum(inside, 1e-300)).sum(axis=1))  # P(max ≤ m)
    return float(m[0] + np.trapezoid(1.0 - below, m))


@dataclass(frozen=True)
class RepeatSummary:
    """One feature over the repeats of a trial.

    Attributes
    ----------
    values : tuple of float, length n_repeats
        Per-repeat values, in the feature's unit.
    mean : float
        Mean over repeats.
    sem : float
        Standard error of the mean, ``std(ddof=1)/sqrt(n)``; 0 for a single repeat.
    """

    values: tuple[float, ...]
    mean: float
    sem: float

    @property
    def n(self) -> int:
        """Number of repeats."""
        return len(self.values)


def summarize_repeats(values: ArrayLike) -> RepeatSummary:
    """Mean and standard error of one feature over repeats (docs/method.md §4).

    Parameters
    ----------
    values : array_like of shape (n_repeats,)
        Per-repeat values (e.g. cycle time in s or vibration in m/s²), finite, n >= 1.

    Returns
    -------
    RepeatSummary
    """
    arr = as_signal("values", np.atleast_1d(np.asarray(values, dtype=float)))
    sem = float(np.std(arr, ddof=1) / math.sqrt(arr.size)) if arr.size > 1 else 0.0
    return RepeatSummary(tuple(float(v) for v in arr), float(arr.mean()), sem)


def outlier_repeats(values: ArrayLike) -> NDArray[np.bool_]:
    """Repeats that disagree with the others beyond repeat-to-repeat scatter (a knock on the
    frame, a loose sensor): ``|x − median| > OUTLIER_Z · max(1.4826·MAD, OUTLIER_FLOOR·|median|)``.

    At most ``(n − 1) // 2`` repeats, the farthest, are flagged, so the rest is always a
    majority; fewer than 3 repeats flag none.

    Parameters
    ----------
    values : array_like of shape (n_repeats,)
        One feature per repeat, finite.

    Returns
    -------
    ndarray of bool, shape (n_repeats,)
        True for an outlier.
    """
    arr = as_signal("values", np.atleast_1d(np.asarray(values, dtype=float)))
    out = np.zeros(arr.size, dtype=bool)
    if arr.size < 3:
        return out
    centre = float(np.median(arr))
    spread = max(_robust_sigma(arr), OUTLIER_FLOOR * abs(centre))
    distance = np.abs(arr - centre)
    for k in np.argsort(-distance)[: (arr.size - 1) // 2]:
        out[k] = distance[k] > OUTLIER_Z * spread
    return out


# --------------------------------------------------------------------------- saturation


def saturation_fraction(
    acc: ArrayLike, range_m_s2: float, tolerance_m_s2: float | None = None
) -> float:
    """Fraction of samples at the sensor's full scale (docs/method.md §4: some readings clipped).

    Parameters
    ----------
    acc : array_like of shape (n_samples,)
        Raw sensor reading, m/s² (offsets included: the range applies to the raw value).
    range_m_s2 : float
        Sensor full scale, m/s² (e.g. 16 g = 156.9 m/s²).
    tolerance_m_s2 : float, optional
        A sample counts as saturated when ``|acc| ≥ range − tolerance``; default 0.5 % of range.

    Returns
    -------
    float
        Fraction in ``[0, 1]``.
    """
    x = as_signal("acc", acc)
    if not (math.isfinite(range_m_s2) and range_m_s2 > 0):
        raise ValueError(f"range_m_s2 must be positive and finite, got {range_m_s2!r}")
    tol = SATURATION_TOLERANCE * range_m_s2 if tolerance_m_s2 is None else tolerance_m_s2
    if not (math.isfinite(tol) and 0 <= tol < range_m_s2):
        raise ValueError(f"tolerance_m_s2 must be in [0, range_m_s2), got {tolerance_m_s2!r}")
    return float(np.mean(np.abs(x) >= range_m_s2 - tol))


def is_saturated(
    acc: ArrayLike,
    range_m_s2: float,
    tolerance_m_s2: float | None = None,
    min_fraction: float = SATURATION_MIN_FRACTION,
) -> bool:
    """True when more than ``min_fraction`` of the samples sit at full scale (see
    :func:`saturation_fraction` for the arguments; ``min_fraction`` in ``[0, 1)``)."""
    if not (math.isfinite(min_fraction) and 0 <= min_fraction < 1):
        raise ValueError(f"min_fraction must be in [0, 1), got {min_fraction!r}")
    return saturation_fraction(acc, range_m_s2, tolerance_m_s2) > min_fraction


# --------------------------------------------------------------------------- frequency response


@dataclass(frozen=True, eq=False)
class FrequencyResponse:
    """H1 estimate of the robot → frame transfer function (docs/method.md §3, eq. 14).

    Attributes
    ----------
    freq_hz : ndarray of shape (n_freq,)
        Frequencies, Hz, from 0 to Nyquist.
    h1 : ndarray of complex, shape (n_freq,)
        ``H1 = Pxy/Pxx``, frame acceleration per robot acceleration (dimensionless).
    coherence : ndarray of shape (n_freq,)
        ``|Pxy|²/(Pxx·Pyy)`` in ``[0, 1]``; identically 1 with a single segment.
    input_psd : ndarray of shape (n_freq,)
        ``Pxx``, the robot acceleration PSD averaged over recordings, (m/s²)²/Hz.
    fs_hz : float
        Sampling rate of the signals, Hz.
    n_averages : int
        Segments averaged (over all recordings).
    """

    freq_hz: NDArray[np.float64]
    h1: NDArray[np.complex128]
    coherence: NDArray[np.float64]
    input_psd: NDArray[np.float64]
    fs_hz: float
    n_averages: int

    @property
    def gain(self) -> NDArray[np.float64]:
        """``|H1|``, shape (n_freq,)."""
        return np.abs(self.h1)


@dataclass(frozen=True)
class Resonance:
    """A resonance peak of ``|H1|`` and its half-power band (docs/method.md §3).

    Attributes
    ----------
    freq_hz : float
        Peak frequency, Hz (parabolic interpolation between grid points).
    gain : float
        ``|H1|`` at the peak grid point.
    band_hz : tuple of float
        ``(f1, f2)``, Hz: the contiguous band around the peak with ``|H1| ≥ gain/√2``, edges
        interpolated linearly (clamped to the search band when the gain stays above).
    """

    freq_hz: float
    gain: float
    band_hz: tuple[float, float]

    @property
    def damping_ratio(self) -> float:
        """Half-power estimate ``ζ ≈ (f2 − f1)/(2·fn)`` (lightly damped second-order mode)."""
        return (self.band_hz[1] - self.band_hz[0]) / (2.0 * self.freq_hz)


def _as_recordings(name: str, signals: ArrayLike | Sequence[ArrayLike]) -> list[NDArray]:
    if isinstance(signals, np.ndarray) and signals.ndim == 1:
        return [as_signal(name, signals)]
    if isinstance(signals, Sequence | np.ndarray) and len(signals) > 0 and np.ndim(signals[0]) == 1:
        return [as_signal(f"{name}[{k}]", s) for k, s in enumerate(signals)]
    return [as_signal(name, signals)]


def frequency_response(
    robot_acc: ArrayLike | Sequence[ArrayLike],
    frame_acc: ArrayLike | Sequence[ArrayLike],
    fs_hz: float,
    *,
    nperseg: int | None = None,
    window: str | None = None,
) -> FrequencyResponse:
    """Frame frequency response from robot (input) and frame (output) accelerations.

    ``H1 = Pxy/Pxx`` and the coherence, with the cross and auto spectra Welch-averaged over the
    segments of every recording and then over the recordings (docs/method.md §3). The default
    segment is the whole (shortest) recording with no taper, zero-padded ×4: a trial is a
    finite motion burst that starts and ends at rest, whose spectrum is continuous, and a taper
    would weight input and output unequally. Give ``nperseg`` (default window Hann) for long
    stationary records.

    Parameters
    ----------
    robot_acc, frame_acc : array_like of shape (n_samples,), or a sequence of them
        One or several recordings, m/s²; the two signals of a recording have equal length.
    fs_hz : float
        Sampling rate, Hz.
    nperseg : int, optional
        Welch segment length, samples; default the shortest recording.
    window : str, optional
        scipy window name; default ``"boxcar"`` for whole-recording segments, else ``"hann"``.

    Returns
    -------
    FrequencyResponse
    """
    fs = check_fs(fs_hz)
    xs, ys = _as_recordings("robot_acc", robot_acc), _as_recordings("frame_acc", frame_acc)
    if len(xs) != len(ys):
        raise ValueError(f"got {len(xs)} robot and {len(ys)} frame recordings")
    for k, (x, y) in enumerate(zip(xs, ys, strict=True)):
        if x.size != y.size:
            raise ValueError(f"recording {k}: robot_acc has {x.size} samples, frame_acc {y.size}")
    shortest = min(x.size for x in xs)
    seg = shortest if nperseg is None else int(nperseg)
    if not 2 <= seg <= shortest:
        raise ValueError(f"nperseg must be in [2, {shortest}] samples, got {nperseg!r}")
    win = window or ("boxcar" if nperseg is None else "hann")
    opts = {"fs": fs, "window": win, "nperseg": seg, "noverlap": seg // 2,
            "nfft": FRF_ZERO_PAD * seg, "detrend": "constant"}
    pxx = pyy = pxy = 0.0
    for x, y in zip(xs, ys, strict=True):
        freq, sxx = sps.welch(x, **opts)
        pxx = pxx + sxx
        pyy = pyy + sps.welch(y, **opts)[1]
        pxy = pxy + sps.csd(x, y, **opts)[1]
    with np.errstate(divide="ignore", invalid="ignore"):
        h1 = np.where(pxx > 0, pxy / pxx, 0.0)
        coh = np.where(pxx * pyy > 0, np.abs(pxy) ** 2 / (pxx * pyy), 0.0)
    n_avg = sum(1 + max(0, (x.size - seg) // (seg - seg // 2)) for x in xs)
    return FrequencyResponse(
        freq, h1.astype(complex), np.clip(coh, 0.0, 1.0), pxx / len(xs), fs, n_avg
    )


def _crossing(f: NDArray, g: NDArray, i_in: int, i_out: int, level: float) -> float:
    """Frequency between points ``i_in`` (gain ≥ level) and ``i_out`` (< level) at ``level``."""
    w = (g[i_in] - level) / (g[i_in] - g[i_out])
    return float(f[i_in] + w * (f[i_out] - f[i_in]))


def _peak_freq(f: NDArray, g: NDArray, k: int, df: float) -> float:
    """Peak frequency by a parabola through ``k`` and its neighbours when they are grid-adjacent."""
    if not 0 < k < f.size - 1 or not np.allclose(np.diff(f[k - 1 : k + 2]), df):
        return float(f[k])
    left, mid, right = g[k - 1], g[k], g[k + 1]
    curvature = left - 2.0 * mid + right
    return float(f[k] + (0.5 * (left - right) / curvature * df if curvature < 0 else 0.0))


def find_resonance(
    response: FrequencyResponse,
    band_hz: tuple[float, float] | None = None,
    min_input_fraction: float = MIN_INPUT_FRACTION,
) -> Resonance:
    """Highest peak of ``|H1|`` in ``band_hz`` and its half-power band (docs/method.md §3).

    Only frequencies whose input PSD reaches ``min_input_fraction`` of its maximum in the band
    are considered (the others are skipped, also when walking out to the half-power points).

    Parameters
    ----------
    response : FrequencyResponse
        From :func:`frequency_response`.
    band_hz : (lo, hi), optional
        Search band, Hz, ``hi ≤ fs/2``; default all frequencies above 0.
    min_input_fraction : float
        In ``[0, 1)``.

    Returns
    -------
    Resonance
    """
    if not (math.isfinite(min_input_fraction) and 0 <= min_input_fraction < 1):
        raise ValueError(f"min_input_fraction must be in [0, 1), got {min_input_fraction!r}")
    f_all = response.freq_hz
    lo, hi = (f_all[1], f_all[-1]) if band_hz is None else check_band(band_hz, response.fs_hz)
    in_band = (f_all >= lo) & (f_all <= hi)
    if not np.any(in_band):
        raise ValueError(f"band_hz={band_hz!r} holds no frequency of the response grid")
    pxx = response.input_psd
    keep = in_band & (pxx >= min_input_fraction * pxx[in_band].max()) & (pxx > 0)
    if not np.any(keep):
        raise ValueError(f"the robot signal has no power in band_hz={band_hz!r}")
    f, g = f_all[keep], response.gain[keep]
    k = int(np.argmax(g))
    peak, level = float(g[k]), float(g[k]) * HALF_POWER
    i1 = k
    while i1 > 0 and g[i1 - 1] >= level:
        i1 -= 1
    i2 = k
    while i2 < g.size - 1 and g[i2 + 1] >= level:
        i2 += 1
    f1 = _crossing(f, g, i1, i1 - 1, level) if i1 > 0 else float(f[i1])
    f2 = _crossing(f, g, i2, i2 + 1, level) if i2 < g.size - 1 else float(f[i2])
    return Resonance(_peak_freq(f, g, k, float(f_all[1] - f_all[0])), peak, (f1, f2))
