"""The cell as the trials measured it: stroke, dwell and the platform's Y excursion.

The physics priors (docs/method.md §1, §3) need the path the robot *executes* and its dwell. The
config's ``[cell]`` says what the engineer believes; the trials measure the truth anyway:

* **Time law** (docs/method.md §1). Every trial's cycle time obeys ``T = 2·(L/v_p + v_p/a_p +
  a_p/j + t_dwell)`` with the stroke ``L`` and the dwell unknown. At different ``(v, a, j)``
  they are identifiable: where the peaks are reached, ``T/2 − v/a − a/j = L·(1/v) + t_dwell``
  is linear in ``(L, t_dwell)``. :func:`fit_time_law` solves the weighted least squares of the
  full law (:func:`objectives.profiles.cycle_time_s`) from that linear start. A constant
  controller overhead per cycle is indistinguishable from the dwell and is folded into it.
* **Y excursion**. The platform IMU's Y signal, integrated twice over the motion, swings by
  the path's Y span every move (:func:`y_excursion_mm`).
* **Effective path** (:func:`effective_path`): the configured polyline with its Y coordinates
  scaled to the measured excursion and its lift (Z) scaled until its arc length is the fitted
  stroke; a straight Y stroke when the data show no lift.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import optimize
from scipy import signal as sps

from objectives.features import SEGMENT_MARGIN_S, as_signal, check_fs, motion_bounds, rest_to_rest_velocity
from objectives.path import DoorPath, blend_fits, pick_place_cycle
from objectives.profiles import cycle_time_s

# Ours: least relative spread of 1/v over the trials for the stroke to be identifiable from
# their cycle times (below it, L/v and the dwell are one constant).
MIN_INV_SPEED_SPREAD = 0.05
# Ours: a Y span within this fraction of the stroke is a straight stroke: the lift that would
# make up the difference is within the span's measuring error (1-3 %), and a blend small enough
# to fit such legs would put absurd centripetal accelerations into the model.
STRAIGHT_FRACTION = 0.05
# Ours: rate of the synthetic platform signal before it is read at the IMU's rate, Hz, and the
# rest simulated around the motion, s.
SYNTHETIC_FS_HZ = 1000.0
SYNTHETIC_REST_S = 0.5
# The columns of the path's (x, y, z) acceleration that synthetic_platform_acc reads.
_AXES = {"y": 1, "z": 2}
# Ours: fixed-point passes of identify_y_span (the estimator's bias depends on the path's shape;
# two passes settle it to < 0.1 % on the door path and on straight strokes).
SPAN_PASSES = 3
# Ours: band and least relative synthetic amplitude where the executed profile's low-pass is
# fitted (the harmonics that drive the frame's modes; above 40 Hz the IMU's own filter rules),
# and the bandwidths searched, Hz (500: no filter the 200 Hz IMU could see).
PROFILE_BAND_HZ = (2.0, 40.0)
PROFILE_MIN_FRACTION = 0.05
PROFILE_BANDWIDTH_BOUNDS_HZ = (2.0, 500.0)
# Ours: the shapes searched once a filter is seen (fit_profile_filter): moving averages up to
# 200 ms (a controller's jerk filter; longer would be the profile itself), servo damping from
# a resonant loop to one that acts as a first-order lag; grid points per parameter (T by 5 ms,
# the servo's frequency and damping log-spaced) and the frequency bins the spectra are pooled in.
PROFILE_SMOOTHING_BOUNDS_S = (0.0, 0.2)
PROFILE_DAMPING_BOUNDS = (0.3, 5.0)
PROFILE_GRID_POINTS = (41, 40, 12)
PROFILE_BIN_HZ = 0.25
# Ours: the least |H| the fit compares in logs (a moving average's zeros; −60 dB is below
# what the platform IMU resolves).
PROFILE_MIN_GAIN = 1e-3


@dataclass(frozen=True)
class TimeLawFit:
    """Stroke and dwell fitted to measured cycle times (docs/method.md §1).

    Attributes
    ----------
    stroke_mm, dwell_s : float
        Path length ``L`` (mm) and dwell (s, any constant per-cycle overhead included).
    stroke_sd_mm, dwell_sd_s : float
        Their standard errors (mm, s): the least-squares covariance, scaled up by the reduced
        chi-square when the residuals exceed the stated errors.
    rms_residual_s : float
        Root mean square of the measured minus fitted cycle times, s.
    n_trials : int
    """

    stroke_mm: float
    dwell_s: float
    stroke_sd_mm: float
    dwell_sd_s: float
    rms_residual_s: float
    n_trials: int


def _check_trials(
    X: ArrayLike, cycle_times_s: ArrayLike, sem_s: ArrayLike
) -> tuple[NDArray, NDArray, NDArray]:
    rows = np.asarray(X, dtype=float)
    if rows.ndim != 2 or rows.shape[1] != 3 or not np.all(np.isfinite(rows)) or np.any(rows <= 0):
        raise ValueError(f"X must be (n, 3) positive finite (v, a, j) rows, got shape {np.shape(X)}")
    T = np.asarray(cycle_times_s, dtype=float).reshape(-1)
    sem = np.asarray(sem_s, dtype=float).reshape(-1)
    if T.shape != (rows.shape[0],) or sem.shape != T.shape:
        raise ValueError(f"cycle_times_s and sem_s must hold {rows.shape[0]} values each")
    if not (np.all(np.isfinite(T)) and np.all(T > 0) and np.all(np.isfinite(sem)) and np.all(sem > 0)):
        raise ValueError("cycle_times_s and sem_s must be positive and finite")
    return rows, T, sem


def fit_time_law(X: ArrayLike, cycle_times_s: ArrayLike, sem_s: ArrayLike) -> TimeLawFit:
    """Stroke ``L`` and dwell from the trials' cycle times (docs/method.md §1).

    Parameters
    ----------
    X : array_like of shape (n, 3)
        Trial limits ``(v, a, j)``, mm/s, mm/s², mm/s³; ``n >= 2`` with distinct speeds.
    cycle_times_s, sem_s : array_like of shape (n,)
        Measured mean cycle times and their standard errors, s.

    Returns
    -------
    TimeLawFit

    Raises
    ------
    ValueError
        Malformed input, fewer than 2 trials, or speeds too alike to tell ``L`` from the dwell.
    """
    rows, T, sem = _check_trials(X, cycle_times_s, sem_s)
    if rows.shape[0] < 2:
        raise ValueError(f"the time law needs the cycle times of >= 2 trials, got {rows.shape[0]}")
    inv_v = 1.0 / rows[:, 0]
    if (inv_v.max() - inv_v.min()) / inv_v.mean() < MIN_INV_SPEED_SPREAD:
        raise ValueError("the trials' speeds are too alike to separate the stroke from the dwell")
    v, a, j = rows.T
    # Linear start (peaks reached): T/2 − v/a − a/j = L/v + dwell, weighted by 1/sem.
    design = np.column_stack([inv_v, np.ones_like(inv_v)]) / sem[:, None]
    (stroke0, dwell0), *_ = np.linalg.lstsq(design, (T / 2 - v / a - a / j) / sem, rcond=None)

    def residuals(theta: NDArray) -> NDArray:
        return (cycle_time_s(theta[0], v, a, j, theta[1]) - T) / sem

    start = np.array([max(float(stroke0), 1.0), max(float(dwell0), 0.0)])
    fit = optimize.least_squares(residuals, start, bounds=([1e-3, 0.0], [np.inf, np.inf]),
                                 x_scale=np.array([100.0, 0.01]))
    dof = rows.shape[0] - 2
    chi2 = float(np.sum(fit.fun**2) / dof) if dof > 0 else 1.0
    try:
        cov = np.linalg.inv(fit.jac.T @ fit.jac) * max(1.0, chi2)
        sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    except np.linalg.LinAlgError:
        sd = np.array([np.inf, np.inf])
    resid_s = fit.fun * sem
    return TimeLawFit(float(fit.x[0]), float(fit.x[1]), float(sd[0]), float(sd[1]),
                      float(np.sqrt(np.mean(resid_s**2))), int(rows.shape[0]))


def y_excursion_mm(robot_acc: ArrayLike, fs_hz: float) -> float:
    """Peak-to-peak Y displacement of the platform over a recording, mm (docs/method.md §9.5).

    The signal minus its median (the rest level: bias) is cut to the motion with
    ``SEGMENT_MARGIN_S`` of rest at each end, integrated to a velocity that ends at rest (a
    linear term removes what is left of the bias) and to a displacement that ends where it
    started (whole cycles return to P0; a linear term removes the bias' second integral). The
    frame's own acceleration in the platform signal moves it by well under a millimetre.

    Parameters
    ----------
    robot_acc : array_like of shape (n_samples,)
        Platform Y acceleration, m/s².
    fs_hz : float
        Sampling rate, Hz.

    Returns
    -------
    float
        The Y span of the executed path, mm.
    """
    x = as_signal("robot_acc", robot_acc)
    fs = check_fs(fs_hz)
    x = x - np.median(x)
    start, stop = motion_bounds(x, fs)  # raises a clear error when no motion is found
    margin = round(SEGMENT_MARGIN_S * fs)
    seg = x[max(0, start - margin) : stop + margin + 1]
    disp = np.cumsum(rest_to_rest_velocity(seg, fs)) / fs
    disp = disp - disp[-1] * np.arange(1, disp.size + 1) / disp.size
    return float(1000.0 * (disp.max() - disp.min()))


def _y_span(points: NDArray) -> float:
    return float(points[:, 1].max() - points[:, 1].min())


def effective_path(configured: DoorPath, stroke_mm: float, y_span_mm: float) -> DoorPath:
    """The configured path reshaped to the measured stroke and Y span, mm (docs/method.md §9.5).

    Y coordinates (about the path's first point) are scaled to ``y_span_mm``, then the Z
    coordinates (the lift) are scaled until the arc length is ``stroke_mm``, with the blend
    radius shrunk where the shorter legs need it. When the span is within ``STRAIGHT_FRACTION``
    of the stroke (or the configured path has no lift), the result is a straight Y stroke of
    ``stroke_mm``.

    Parameters
    ----------
    configured : DoorPath
        The ``[cell]`` path.
    stroke_mm, y_span_mm : float
        Fitted arc length and measured Y span of the executed path, mm, > 0.

    Returns
    -------
    DoorPath
    """
    if not (math.isfinite(stroke_mm) and stroke_mm > 0 and math.isfinite(y_span_mm) and y_span_mm > 0):
        raise ValueError(f"stroke_mm and y_span_mm must be positive, got {stroke_mm!r}, {y_span_mm!r}")
    points = np.asarray(configured.points_mm, dtype=float)
    origin = points[0]
    span = _y_span(points)
    shaped = points.copy()
    if span > 0:
        shaped[:, 1] = origin[1] + (points[:, 1] - origin[1]) * (y_span_mm / span)
    lift = np.abs(points[:, 2] - origin[2]).max()

    def path_with(z_scale: float) -> DoorPath:
        p = shaped.copy()
        p[:, 2] = origin[2] + (points[:, 2] - origin[2]) * z_scale
        radius = configured.blend_radius_mm
        for _ in range(200):  # shrink the blend until it fits the shorter legs
            if blend_fits(p, radius):
                return DoorPath(p, radius)
            radius *= 0.97
        return DoorPath(p, 0.0)

    def straight() -> DoorPath:
        direction = np.sign(points[-1, 1] - origin[1]) or 1.0
        return DoorPath([origin, origin + np.array([0.0, direction * stroke_mm, 0.0])], 0.0)

    if lift <= 0 or y_span_mm >= (1.0 - STRAIGHT_FRACTION) * stroke_mm:
        return straight()
    lo = 1e-3
    while path_with(lo).length_mm >= stroke_mm:  # a span near the stroke: almost no lift
        lo /= 10.0
        if lo < 1e-9:
            return straight()
    hi = 1.0
    while path_with(hi).length_mm < stroke_mm:
        hi *= 2.0
        if hi > 1e4:
            raise ValueError(f"stroke_mm={stroke_mm!r} is out of reach of the configured path's shape")
    z_scale = optimize.brentq(lambda s: path_with(s).length_mm - stroke_mm, lo, hi, xtol=1e-9)
    return path_with(z_scale)


def synthetic_platform_acc(
    path: DoorPath, params: ArrayLike, dwell_s: float, n_cycles: int, fs_hz: float, lowpass_hz: float,
    axis: Literal["y", "z", "w"] = "y",
) -> NDArray[np.float64]:
    """The platform Y acceleration a trial of ``params`` would record, noise-free, m/s²; with
    ``axis="z"`` its vertical acceleration on the same clock (no sensor reads it: the drive of
    the frame's ``κ``, docs/method.md §3); with ``axis="w"`` the moment drive ``w = y·a_Z − z·a_Y``
    of the platform at ``(y, z)`` (m, the path's coordinates) on that clock, m²/s² (the drive of a
    mode that rocks about an axis, :func:`objectives.frame.fit_mode_drive`, docs/method.md §9.11).

    ``n_cycles`` cycles along ``path`` (docs/method.md §1) between ``SYNTHETIC_REST_S`` of rest,
    computed at ``SYNTHETIC_FS_HZ``, through a 2nd-order Butterworth low-pass at
    ``lowpass_hz`` (the IMU's filter) and read every ``1/fs_hz`` s. Shape (n_samples,).
    """
    v, a, j = (float(x) for x in np.asarray(params, dtype=float).reshape(3))
    cycle = pick_place_cycle(path, v, a, j, dwell_s)
    span_s = n_cycles * cycle.period_s
    t = np.arange(-SYNTHETIC_REST_S, span_s + 2 * SYNTHETIC_REST_S, 1.0 / SYNTHETIC_FS_HZ)
    acc = np.zeros_like(t)
    moving = (t >= 0.0) & (t < span_s)
    if axis == "w":  # at rest the platform sits at the path's start, unaccelerated: w = 0
        mean_acc = cycle.mean_acc_mm_s2(t[moving], 1.0 / SYNTHETIC_FS_HZ) * 1e-3
        pos_m = cycle.sample(t[moving]).pos_mm * 1e-3
        acc[moving] = pos_m[:, 1] * mean_acc[:, 2] - pos_m[:, 2] * mean_acc[:, 1]
    else:
        acc[moving] = cycle.mean_acc_mm_s2(t[moving], 1.0 / SYNTHETIC_FS_HZ)[:, _AXES[axis]] * 1e-3
    b, a_coef = sps.butter(2, min(lowpass_hz, 0.45 * SYNTHETIC_FS_HZ), fs=SYNTHETIC_FS_HZ)
    filtered = sps.lfilter(b, a_coef, acc)
    return np.interp(np.arange(0.0, t[-1] - t[0], 1.0 / fs_hz) + t[0], t, filtered)


def identify_y_span(
    configured: DoorPath,
    stroke_mm: float,
    params: ArrayLike,
    measured_span_mm: ArrayLike,
    *,
    dwell_s: float,
    n_cycles: int,
    fs_hz: float,
    lowpass_hz: float,
) -> tuple[float, DoorPath]:
    """The executed path's Y span, mm, with the bias of :func:`y_excursion_mm` taken out
    (docs/method.md §9.5).

    Double integration of a sampled, filtered acceleration with steps (the blends) misreads
    the span by a few percent, differently for each path shape. So the same estimator is run
    on the synthetic signal of the current effective path (:func:`synthetic_platform_acc`) and
    the span is scaled by measured over synthetic, then the path is rebuilt
    (:func:`effective_path`); ``SPAN_PASSES`` passes.

    Parameters
    ----------
    configured : DoorPath
        The ``[cell]`` path (its shape is kept).
    stroke_mm : float
        Fitted arc length (:func:`fit_time_law`), mm.
    params : array_like of shape (n, 3)
        The trials' ``(v, a, j)``.
    measured_span_mm : array_like of shape (n,)
        :func:`y_excursion_mm` of each trial (median over its repeats), mm.
    dwell_s : float
        Fitted dwell, s.
    n_cycles : int
        Cycles per recording.
    fs_hz, lowpass_hz : float
        The platform IMU's rate and bandwidth, Hz.

    Returns
    -------
    span_mm : float
        Y span of the executed path, mm.
    path : DoorPath
        The effective path of that span and ``stroke_mm``.
    """
    rows = np.asarray(params, dtype=float).reshape(-1, 3)
    measured = np.asarray(measured_span_mm, dtype=float).reshape(-1)
    if measured.shape != (rows.shape[0],) or not np.all(np.isfinite(measured) & (measured > 0)):
        raise ValueError(f"measured_span_mm must hold {rows.shape[0]} positive spans")
    span = _y_span(np.asarray(configured.points_mm, dtype=float))
    path = effective_path(configured, stroke_mm, span if span > 0 else stroke_mm)
    for _ in range(SPAN_PASSES):
        synthetic = np.array([
            y_excursion_mm(synthetic_platform_acc(path, x, dwell_s, n_cycles, fs_hz, lowpass_hz),
                           fs_hz) for x in rows])
        span = _y_span(np.asarray(path.points_mm, dtype=float)) * float(np.median(measured / synthetic))
        path = effective_path(configured, stroke_mm, span)
    return span, path


def servo_lowpass(freq_hz: ArrayLike, bandwidth_hz: float) -> NDArray[np.complex128]:
    """``H(f) = 1/(1 + i f/f_b)²`` at ``freq_hz`` (Hz), dimensionless: a critically damped position
    loop of bandwidth ``f_b`` (Hz; docs/method.md §9.5).

    The executed platform motion is the commanded one through this filter (a servo's following
    lag, or a controller's set-point smoothing, which has the same low-pass magnitude).
    """
    return 1.0 / (1.0 + 1j * np.asarray(freq_hz, dtype=float) / float(bandwidth_hz)) ** 2


@dataclass(frozen=True)
class ProfileFilter:
    """The filter between the commanded and the executed profile (docs/method.md §9.5): a
    controller's moving-average set-point smoothing of ``smoothing_s`` followed by a servo's
    2nd-order position loop, ``H(f) = sinc(f·T)·e^{−iπfT} · ω²/(s² + 2ζωs + ω²)``,
    ``s = 2πif``, ``ω = 2π·servo_hz``. Unit DC gain, so the period of the cycle is kept.

    Attributes
    ----------
    smoothing_s : float
        Length ``T`` of the moving average, s, >= 0 (0: none).
    servo_hz : float
        The servo loop's natural frequency, Hz, > 0.
    servo_damping : float
        Its damping ratio ``ζ``, > 0 (1: critically damped, :func:`servo_lowpass`; large: a
        first-order lag).
    """

    smoothing_s: float
    servo_hz: float
    servo_damping: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.smoothing_s) and self.smoothing_s >= 0):
            raise ValueError(f"smoothing_s must be finite and >= 0, got {self.smoothing_s!r}")
        for name in ("servo_hz", "servo_damping"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive and finite, got {value!r}")

    def response(self, freq_hz: ArrayLike) -> NDArray[np.complex128]:
        """``H(f)`` at ``freq_hz`` (Hz, any shape), dimensionless, the same shape."""
        return _profile_response(np.asarray(freq_hz, dtype=float), self.smoothing_s, self.servo_hz,
                                 self.servo_damping)

    def as_record(self) -> dict[str, float]:
        """Plain data for the state file: ms, Hz, ratio."""
        return {"smoothing_ms": round(1e3 * self.smoothing_s, 2), "servo_hz": round(self.servo_hz, 2),
                "servo_damping": round(self.servo_damping, 3)}

    def describe(self) -> str:
        """One phrase for messages, e.g. ``a 30 ms moving average and a 15 Hz servo (ζ 0.70)``."""
        servo = f"a {self.servo_hz:.0f} Hz servo (ζ {self.servo_damping:.2f})"
        if self.smoothing_s == 0:
            return servo
        return f"a {1e3 * self.smoothing_s:.0f} ms moving average and {servo}"


def _profile_response(
    freq_hz: NDArray, smoothing_s: float | NDArray, servo_hz: float | NDArray, damping: float | NDArray
) -> NDArray[np.complex128]:
    """:meth:`ProfileFilter.response`, broadcast over the parameters as well."""
    s = 2j * np.pi * freq_hz
    w = 2.0 * np.pi * servo_hz
    smoothing = np.sinc(freq_hz * smoothing_s) * np.exp(-1j * np.pi * freq_hz * smoothing_s)
    return smoothing * w * w / (s * s + 2.0 * damping * w * s + w * w)


def executed_platform_acc(
    synthetic: ArrayLike, fs_hz: float, profile: ProfileFilter | None
) -> NDArray[np.float64]:
    """The synthetic platform acceleration (:func:`synthetic_platform_acc`, m/s², shape
    (n_samples,), at ``fs_hz``) of the executed profile: through ``profile``'s
    :meth:`ProfileFilter.response` (None: the ideal S-curve, unchanged); m/s², the same shape
    (docs/method.md §9.2, §9.5). The IMU's filter is already in ``synthetic``; both filters are
    linear and time-invariant, so their order does not matter."""
    signal = as_signal("synthetic", synthetic)
    if profile is None:
        return signal
    n_fft = 2 * signal.size  # zero-padded: the filter's lag must not wrap round to the start
    freq = np.fft.rfftfreq(n_fft, 1.0 / check_fs(fs_hz))
    return np.fft.irfft(np.fft.rfft(signal, n_fft) * profile.response(freq), n_fft)[: signal.size]


def _log_spectral_ratio(
    measured: list[ArrayLike], synthetic: list[ArrayLike], fs_hz: float,
) -> tuple[NDArray, NDArray, NDArray]:
    """``log(|R|/|S|)``, its weights ``|S|²`` and frequencies (Hz), pooled over the pairs, where
    the synthetic spectrum matters (see :func:`fit_profile_bandwidth`)."""
    if len(measured) != len(synthetic) or not measured:
        raise ValueError("give one synthetic recording per measured one, at least one pair")
    fs = check_fs(fs_hz)
    n_fft = 2 * max(max(np.size(r), np.size(s)) for r, s in zip(measured, synthetic, strict=True))
    freq = np.fft.rfftfreq(n_fft, 1.0 / fs)
    band = (freq >= PROFILE_BAND_HZ[0]) & (freq <= min(PROFILE_BAND_HZ[1], 0.45 * fs))
    logs, weights, freqs = [], [], []
    for r, s in zip(measured, synthetic, strict=True):
        r = as_signal("measured", r)
        s = as_signal("synthetic", s)
        R = np.abs(np.fft.rfft(r - np.median(r), n_fft))
        S = np.abs(np.fft.rfft(s - np.median(s), n_fft))
        use = band & (PROFILE_MIN_FRACTION * S[band].max() <= S) & (R > 0)
        logs.append(np.log(R[use] / S[use]))
        weights.append(S[use] ** 2)
        freqs.append(freq[use])
    return tuple(np.concatenate(x) for x in (logs, weights, freqs))  # type: ignore[return-value]



def profile_mismatch(
    measured: list[ArrayLike], synthetic: list[ArrayLike], fs_hz: float,
) -> float:
    """Weighted mean square of the log spectral ratio measured/synthetic platform signals
    (:func:`fit_profile_bandwidth`'s residual with no filter): 0 when the model's motion has
    the measured harmonics; used to tell candidate paths apart."""
    log_ratio, w, _ = _log_spectral_ratio(measured, synthetic, fs_hz)
    return float(np.sum(w * log_ratio**2) / np.sum(w))


def blended_path(configured: DoorPath, stroke_mm: float, y_span_mm: float) -> DoorPath | None:
    """The configured corners, Y scaled to ``y_span_mm``, with the blend radius that makes the
    arc length ``stroke_mm`` (the other way than :func:`effective_path` to explain a stroke
    that differs: another blend, not another lift; all in mm, docs/method.md §9.5); None when
    no radius does."""
    points = np.asarray(configured.points_mm, dtype=float).copy()
    span = _y_span(points)
    if span > 0:
        points[:, 1] = points[0, 1] + (points[:, 1] - points[0, 1]) * (y_span_mm / span)

    def length(radius: float) -> float:
        return DoorPath(points, radius).length_mm - stroke_mm

    if len(points) < 3 or length(0.0) < 0:
        return None
    lo, hi = 0.0, max(configured.blend_radius_mm, 1.0)
    while blend_fits(points, hi) and length(hi) > 0:  # grow until the length is met or the legs refuse
        lo, hi = hi, 1.5 * hi
    if not blend_fits(points, hi):  # the largest radius the legs allow lies in (lo, hi)
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if blend_fits(points, mid) else (lo, mid)
        hi = lo
    if length(hi) > 0:
        return None
    return DoorPath(points, optimize.brentq(length, 0.0, hi, xtol=1e-6))


def fit_profile_bandwidth(measured: list[ArrayLike], synthetic: list[ArrayLike], fs_hz: float) -> float:
    """Bandwidth ``f_b`` of the low-pass between the commanded and the executed profile, Hz
    (docs/method.md §9.5).

    Each measured platform recording and the synthetic one of its trial
    (:func:`synthetic_platform_acc`, the ideal S-curve through the sensor's filter) are both
    bursts of the same cycles, so their magnitude spectra differ by ``|H(f)|·|1 + G(f)|``: the
    executed profile's filter and the frame's motion the platform sensor also reads. ``G`` is
    left out (it is fitted against the executed motion this returns, and the weights sit on the
    low harmonics, below the frame's modes): ``log|H_{f_b}|`` of :func:`servo_lowpass` is fitted
    to ``log(|R|/|S|)`` over ``PROFILE_BAND_HZ`` where ``|S|`` reaches ``PROFILE_MIN_FRACTION``
    of its peak, weighted by ``|S|²``.

    Parameters
    ----------
    measured, synthetic : list of array_like of shape (n_samples_r,)
        Pairs of platform Y accelerations, m/s², at ``fs_hz`` (lengths may differ).
    fs_hz : float
        Sampling rate, Hz.

    Returns
    -------
    float
        ``f_b`` in Hz, within ``PROFILE_BANDWIDTH_BOUNDS_HZ`` (the upper bound: no filter seen).
    """
    log_ratio, w, f = _log_spectral_ratio(measured, synthetic, fs_hz)

    def cost(log_fb: float) -> float:
        model = np.log(np.abs(servo_lowpass(f, math.exp(log_fb))))
        return float(np.sum(w * (log_ratio - model) ** 2))

    lo, hi = (math.log(b) for b in PROFILE_BANDWIDTH_BOUNDS_HZ)
    best = optimize.minimize_scalar(cost, bounds=(lo, hi), method="bounded", options={"xatol": 1e-4})
    return float(math.exp(best.x))


def fit_profile_filter(
    measured: list[ArrayLike], synthetic: list[ArrayLike], fs_hz: float
) -> ProfileFilter:
    """The shape of the executed profile's filter, once :func:`fit_profile_bandwidth` has seen
    one (docs/method.md §9.5).

    The critically damped low-pass of :func:`servo_lowpass` tells that a filter is there, not
    its shape: a set-point moving average and a servo of another damping keep the low harmonics
    and cut the high ones far more steeply (the servo cell's 30 ms moving average and 15 Hz servo
    pass 15 % of 20–25 Hz where the 12 Hz low-pass that fits them passes 23 %, and 4 % of
    25–30 Hz against 16 %), and those are the harmonics with which the high-jerk candidates
    drive the frame's upper modes and its feed-through. ``log|H|`` of :class:`ProfileFilter` is
    fitted to the same weighted ``log(|R|/|S|)`` as the bandwidth, pooled in
    :data:`PROFILE_BIN_HZ` bins: a grid over :data:`PROFILE_SMOOTHING_BOUNDS_S`,
    :data:`PROFILE_BANDWIDTH_BOUNDS_HZ` and :data:`PROFILE_DAMPING_BOUNDS` (the moving
    average's zeros make the misfit ripple in ``T``), then a bounded polish of the best point.

    Parameters
    ----------
    measured, synthetic : list of array_like of shape (n_samples_r,)
        Pairs of platform Y accelerations, m/s², at ``fs_hz`` (lengths may differ).
    fs_hz : float
        Sampling rate, Hz.

    Returns
    -------
    ProfileFilter
    """
    log_ratio, w, f = _log_spectral_ratio(measured, synthetic, fs_hz)
    index = np.floor(f / PROFILE_BIN_HZ).astype(int)
    weight = np.bincount(index, w)
    used = weight > 0
    freq = np.bincount(index, w * f)[used] / weight[used]
    target = np.bincount(index, w * log_ratio)[used] / weight[used]
    weight = weight[used]

    def log_gain(smoothing_s: NDArray, log_hz: NDArray, log_damping: NDArray) -> NDArray:
        """``log|H|`` at the bins' ``freq``, floored at ``PROFILE_MIN_GAIN``; the parameters
        broadcast, shape theirs + (n_bins,)."""
        smoothing = np.abs(np.sinc(freq * smoothing_s[..., None]))
        servo = np.abs(_profile_response(freq, 0.0, np.exp(log_hz)[..., None],
                                         np.exp(log_damping)[..., None]))
        return np.log(np.maximum(smoothing * servo, PROFILE_MIN_GAIN))

    def misfit(log_h: NDArray) -> NDArray:
        return np.sum(weight * (target - np.maximum(log_h, math.log(PROFILE_MIN_GAIN))) ** 2, axis=-1)

    lo, hi = zip(PROFILE_SMOOTHING_BOUNDS_S, *(np.log(b) for b in (PROFILE_BANDWIDTH_BOUNDS_HZ,
                                                                    PROFILE_DAMPING_BOUNDS)), strict=True)
    axes = [np.linspace(a, b, n) for a, b, n in zip(lo, hi, PROFILE_GRID_POINTS, strict=True)]
    # |H| is the product of the two stages' gains: on the grid their logs are made apart and summed.
    smoothing = np.log(np.maximum(np.abs(np.sinc(freq * axes[0][:, None])), PROFILE_MIN_GAIN))  # (T, bins)
    log_hz, log_damping = np.meshgrid(axes[1], axes[2], indexing="ij")
    servo = log_gain(np.zeros(log_hz.shape), log_hz, log_damping)  # (f_s, ζ, bins)
    costs = misfit(smoothing[:, None, None, :] + servo[None])
    i, k, m = np.unravel_index(int(np.argmin(costs)), costs.shape)
    start = np.array([axes[0][i], axes[1][k], axes[2][m]])
    best = optimize.minimize(lambda p: float(misfit(log_gain(*(np.asarray(v) for v in p)))), start,
                             method="L-BFGS-B", bounds=list(zip(lo, hi, strict=True)))
    x = best.x if best.fun <= costs.min() else start
    return ProfileFilter(float(x[0]), math.exp(x[1]), math.exp(x[2]))
