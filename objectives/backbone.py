"""The main frame mode's frequency and damping against its amplitude, from the free ringing.

docs/method.md §3 models the frame as linear modes. A frame held by bolted joints is not: the
joints stick at small amplitude and slip at large, so the frame softens and damps more the
harder it shakes. A linear mode fitted to such trials takes their average frequency and
damping (the nonlinear benchmark cell: ζ 0.06 where the joint has 0.02 when quiet), and
places the quiet valleys that a campaign looks for where they are not (docs/method.md §9.8).

Every recording shows the law directly: after the robot stops, the frame rings freely for
≈ 3 s (docs/method.md §4), through every amplitude from its last peak down to the noise. Cut
into windows, the main mode's ringing gives one (amplitude, frequency, damping) sample per
window — the mode's *backbone*:

* :func:`free_decay_windows`: one recording's samples. The frame IMU after the stop,
  band-passed around the mode, its analytic signal (Hilbert; both in one FFT pair); per window
  the frequency is the slope of the unwrapped phase, the damping that of the log-envelope, the
  amplitude the envelope's geometric mean, and the phase fit's residual says whether the
  window is one clean decaying tone (noise or a neighbouring mode's beating make it wander).
* :func:`fit_amplitude_law`: straight lines ``f(A) = f₀ + f₁·A`` and ``ζ(A) = ζ₀ + ζ₁·A``
  fitted to the clean windows of all recordings (ordinary least squares), used only within the
  amplitudes the windows cover; :meth:`AmplitudeLaw.anchored` adds a knot at the forced
  trials' amplitude, above the ringing's, with the linear mode identified from them.
  :attr:`AmplitudeLaw.significant` is the gate: a frequency that changes by at least
  :data:`MIN_FREQUENCY_CHANGE` from the quietest knot to the loudest, monotonically, with the
  ringing's slope :data:`MIN_T_STATISTIC` standard errors from zero. The slope's t carries the
  evidence (the linear mode alone may sit a few % off the ringing where the model of the motion
  is not the cell's); the forced trials' knot says how far the trend goes: on the bolted-joint
  cell the ringing, which only reaches 0.2–0.4 m/s², may change by 2 % while the trials, at
  0.8–1.6 m/s², sit 9–11 % below its quiet frequency. On the linear benchmark cells (the
  project's modes, rocking, heavy noise and knocks, MuJoCo's frame) the main mode's ringing
  changes by under 1 % with |t| < 3; on the bolted-joint cell by 1–7 % with |t| 3–19.
* :func:`backbone_mode_acc`: the mode with a law, integrated in time (RK4, compiled), which
  :func:`objectives.frame.steady_state_peaks` uses for φ when a law passes the gate.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import fft as sp_fft

from objectives.features import as_signal, check_fs, motion_bounds

# Ours: the ringing is read from this long after the platform IMU's motion ends (the arm's own
# settling), in windows of this length (4–5 periods of a 7 Hz mode: a phase slope to ≈ 0.1 %).
SETTLE_S = 0.15
WINDOW_S = 0.6
# Ours: the band-pass around the mode, as fractions of its frequency: wide enough for a
# softening or stiffening of ±20 %, narrow enough to leave out modes 40 % away.
BAND = (0.75, 1.3)
# Ours: the analytic signal's last samples, where the band-pass and the Hilbert transform
# wrap round, are left out.
EDGE_S = 0.1
# Ours: a window is one clean decaying tone when its phase departs from a straight line by less
# than this RMS, rad (noise over a weak tail, or beating with a neighbouring mode, exceed it).
MAX_PHASE_RMS_RAD = 0.1
# Ours: a law needs this many clean windows (a few recordings' tails).
MIN_WINDOWS = 12
# Ours: the gate (module docstring): a relative frequency change over the windows' amplitudes
# and the slope's t-statistic.
MIN_FREQUENCY_CHANGE = 0.03
MIN_T_STATISTIC = 5.0
# Ours: the damping the law may give, as objectives.frame.DAMPING_BOUNDS.
DAMPING_LIMITS = (0.002, 0.3)


def _band_analytic(x: NDArray[np.float64], fs_hz: float, freq_hz: float) -> NDArray[np.complex128]:
    """The analytic signal of ``x`` band-passed around ``freq_hz`` (:data:`BAND`), shape of ``x``.

    One FFT pair: the positive frequencies doubled (Hilbert) times the zero-phase magnitude
    ``1/(1 + q⁴)``, ``q = (f² − f_l f_h)/(f (f_h − f_l))``, of a 2nd-order Butterworth band-pass
    run forward and back; zero-padded to twice the length against wrap-round.
    """
    n = x.size
    n_fft = sp_fft.next_fast_len(2 * n)
    f = sp_fft.fftfreq(n_fft, 1.0 / fs_hz)
    lo, hi = BAND[0] * freq_hz, BAND[1] * freq_hz
    gain = np.zeros(n_fft)
    pos = f > 0
    q = (f[pos] ** 2 - lo * hi) / (f[pos] * (hi - lo))
    gain[pos] = 2.0 / (1.0 + q**4)
    return sp_fft.ifft(sp_fft.fft(x, n_fft) * gain)[:n]


@dataclass(frozen=True)
class DecayWindows:
    """The free-decay samples of one recording (:func:`free_decay_windows`), one per window.

    Attributes
    ----------
    amplitude_m_s2, freq_hz, damping, phase_rms_rad : ndarray of shape (k,)
        The envelope's geometric mean (m/s²), the frequency (Hz), the damping ratio and the
        phase fit's RMS residual (rad) of each window.
    """

    amplitude_m_s2: NDArray[np.float64]
    freq_hz: NDArray[np.float64]
    damping: NDArray[np.float64]
    phase_rms_rad: NDArray[np.float64]

    @property
    def clean(self) -> NDArray[np.bool_]:
        """Windows that are one clean decaying tone (:data:`MAX_PHASE_RMS_RAD`)."""
        return self.phase_rms_rad < MAX_PHASE_RMS_RAD


def free_decay_windows(
    frame_acc: ArrayLike, platform_acc: ArrayLike, fs_hz: float, freq_hz: float, *,
    window_s: float = WINDOW_S,
) -> DecayWindows:
    """The main mode's free ringing in one recording, window by window (module docstring,
    docs/method.md §9.8).

    Parameters
    ----------
    frame_acc, platform_acc : array_like of shape (n,)
        The frame IMU and the platform IMU of one repeat, m/s², one clock.
    fs_hz : float
        Their sampling rate, Hz.
    freq_hz : float
        The mode's frequency (e.g. the identified linear frame's), Hz: the band-pass's centre.
    window_s : float
        Window length, s.

    Returns
    -------
    DecayWindows
        Empty when the recording has no motion or no whole window of ringing after it.
    """
    frame = as_signal("frame_acc", frame_acc)
    platform = as_signal("platform_acc", platform_acc)
    fs = check_fs(fs_hz)
    if frame.size != platform.size:
        raise ValueError(f"frame_acc has {frame.size} samples, platform_acc {platform.size}")
    if not (math.isfinite(freq_hz) and 0 < BAND[1] * freq_hz < fs / 2):
        raise ValueError(f"freq_hz must be positive and below {fs / 2 / BAND[1]:.3g} Hz, got {freq_hz!r}")
    empty = DecayWindows(*(np.zeros(0) for _ in range(4)))
    try:
        stop = motion_bounds(platform, fs)[1]
    except ValueError:  # no motion: nothing rings after it
        return empty
    n = round(window_s * fs)
    starts = np.arange(stop + round(SETTLE_S * fs), frame.size - round(EDGE_S * fs) - n + 1, n)
    if n < 8 or starts.size == 0:
        return empty
    analytic = _band_analytic(frame - np.median(frame), fs, freq_hz)
    index = starts[:, None] + np.arange(n)
    phase = np.unwrap(np.angle(analytic))[index]
    log_env = np.log(np.maximum(np.abs(analytic), 1e-12))[index]
    t = (np.arange(n) - (n - 1) / 2) / fs  # centred: slopes and intercepts decouple
    tt = float(t @ t)
    phase_slope = (phase - phase.mean(axis=1, keepdims=True)) @ t / tt
    residual = phase - phase.mean(axis=1, keepdims=True) - phase_slope[:, None] * t
    freq = phase_slope / (2.0 * np.pi)
    decay = -(log_env @ t) / tt
    with np.errstate(divide="ignore", invalid="ignore"):
        damping = np.where(freq > 0, decay / (2.0 * np.pi * freq), np.nan)
    return DecayWindows(np.exp(log_env.mean(axis=1)), freq, damping,
                        np.sqrt(np.mean(residual**2, axis=1)))


@dataclass(frozen=True)
class AmplitudeLaw:
    """A mode's frequency and damping against its amplitude, piecewise linear between knots.

    :func:`fit_amplitude_law` gives two knots, the ends of the ringing's straight lines;
    :meth:`anchored` adds the forced trials' own above them.

    Attributes
    ----------
    amplitude_m_s2, freq_hz, damping : tuple of float
        The knots (amplitudes increasing, m/s²) and the frequency (Hz) and damping ratio at
        each; outside them the law holds its end values.
    freq_slope_hz, freq_t : float
        The ringing's frequency slope (Hz per m/s²) and that slope over its standard error.
    n_windows : int
        Clean windows fitted.
    """

    amplitude_m_s2: tuple[float, ...]
    freq_hz: tuple[float, ...]
    damping: tuple[float, ...]
    freq_slope_hz: float
    freq_t: float
    n_windows: int

    def __post_init__(self) -> None:
        amp = np.asarray(self.amplitude_m_s2, dtype=float)
        if not (amp.size >= 2 and len(self.freq_hz) == len(self.damping) == amp.size):
            raise ValueError(f"an amplitude law needs >= 2 knots with a frequency and a damping each, got "
                             f"{len(self.amplitude_m_s2)}, {len(self.freq_hz)}, {len(self.damping)}")
        if not (np.all(np.isfinite(amp)) and np.all(np.diff(amp) > 0)):
            raise ValueError(f"an amplitude law's knots must be finite and increasing, got "
                             f"{self.amplitude_m_s2}")
        if not (np.all(np.isfinite(self.freq_hz)) and min(self.freq_hz) > 0
                and np.all(np.isfinite(self.damping)) and min(self.damping) > 0):
            raise ValueError(f"an amplitude law needs positive finite frequencies and dampings, got "
                             f"{self.freq_hz}, {self.damping}")

    def at(self, amplitude_m_s2: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Frequency (Hz) and damping ratio at amplitudes (m/s², any shape), each of that shape."""
        amp = np.asarray(amplitude_m_s2, dtype=float)
        return np.interp(amp, self.amplitude_m_s2, self.freq_hz), np.interp(amp, self.amplitude_m_s2,
                                                                             self.damping)

    @property
    def frequency_change(self) -> float:
        """Relative frequency change from the first knot to the last (the ringing's ends, and the
        forced trials' knot when :meth:`anchored` added one)."""
        return float((self.freq_hz[-1] - self.freq_hz[0]) / self.freq_hz[0])

    @property
    def significant(self) -> bool:
        """The gate of the module docstring: a change large, clear and monotone enough to model."""
        steps = np.diff(self.freq_hz) * math.copysign(1.0, self.freq_slope_hz)
        return (abs(self.frequency_change) >= MIN_FREQUENCY_CHANGE and abs(self.freq_t) >= MIN_T_STATISTIC
                and bool(np.all(steps >= 0)))

    def anchored(self, amplitude_m_s2: float, freq_hz: float, damping: float) -> AmplitudeLaw:
        """The law with a knot at the forced trials' typical amplitude when it lies above the
        ringing's: the identified linear mode (``freq_hz``, ``damping``) is what the trials say
        there, and the ringing's line is not extrapolated past it (docs/method.md §9.8)."""
        if not amplitude_m_s2 > self.amplitude_m_s2[-1]:
            return self
        return replace(self, amplitude_m_s2=(*self.amplitude_m_s2, float(amplitude_m_s2)),
                       freq_hz=(*self.freq_hz, float(freq_hz)), damping=(*self.damping, float(damping)))

    def describe(self) -> str:
        """One line: the frequency and damping at every knot, and the change from first to last."""
        knots = [f"{f:.2f} Hz, ζ {z:.3f} at {a:.2g} m/s²"
                 for a, f, z in zip(self.amplitude_m_s2, self.freq_hz, self.damping, strict=True)]
        return f"{' → '.join(knots)} ({100 * self.frequency_change:+.1f} %)"

    def as_record(self) -> dict[str, Any]:
        """Plain JSON data; :meth:`from_record` is its inverse."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_record(cls, data: dict[str, Any]) -> AmplitudeLaw:
        return cls(**{k: tuple(float(x) for x in v) if isinstance(v, list) else v for k, v in data.items()})


def fit_amplitude_law(windows: Sequence[DecayWindows]) -> AmplitudeLaw | None:
    """``f(A)`` (Hz) and ``ζ(A)`` against the amplitude ``A`` (m/s²), fitted to the clean windows of
    ``windows`` (module docstring, docs/method.md §9.8).

    Returns None with fewer than :data:`MIN_WINDOWS` clean windows or amplitudes that do not
    spread (nothing to fit a slope to).
    """
    clean = [w for w in windows if w.amplitude_m_s2.size]
    if not clean:
        return None
    amp, freq, damping, ok = (np.concatenate(c) for c in zip(
        *((w.amplitude_m_s2, w.freq_hz, w.damping, w.clean & np.isfinite(w.damping)) for w in clean),
        strict=True))
    amp, freq, damping = amp[ok], freq[ok], damping[ok]
    if amp.size < MIN_WINDOWS or not np.ptp(amp) > 0:
        return None
    design = np.column_stack([np.ones_like(amp), amp])
    (f0, f1), *_ = np.linalg.lstsq(design, freq, rcond=None)
    (z0, z1), *_ = np.linalg.lstsq(design, damping, rcond=None)
    sigma2 = float(np.sum((freq - design @ np.array([f0, f1])) ** 2) / (amp.size - 2))
    se = math.sqrt(sigma2 / float(np.sum((amp - amp.mean()) ** 2)))
    t = float(f1 / se) if se > 0 else math.copysign(math.inf, f1)
    ends = np.array([amp.min(), amp.max()])
    return AmplitudeLaw(tuple(ends.tolist()), tuple((f0 + f1 * ends).tolist()),
                        tuple(np.clip(z0 + z1 * ends, *DAMPING_LIMITS).tolist()), float(f1), t, int(amp.size))


def backbone_mode_acc(drive_m_s2: ArrayLike, step_s: ArrayLike, gain: float, law: AmplitudeLaw
                      ) -> NDArray[np.float64]:
    """Acceleration ``q̈`` (m/s², shape (n, m)) of one mode whose frequency and damping follow
    ``law`` in its amplitude, driven from rest (docs/method.md §9.8)::

        q̈ + 2ζ(Â)ω(Â) q̇ + ω(Â)² q = −g u,    Â = ω·√(ω²q² + q̇²)

    ``Â`` is the acceleration amplitude the mode's state ``(q, q̇)`` would ring with; its free
    decay follows the law's backbone. Classical RK4 with ``ω`` and ``ζ`` held over each step (at
    the step's start), the drive linear between samples, each row (candidate) on its own.

    The recurrence cannot be vectorised over time, and numpy's per-call overhead over ~1200 steps
    made it cost ≈ 0.1 s per call whatever the number of rows (the GA's cross-check calls φ
    hundreds of times with a dozen rows): it runs compiled (:func:`_rk4_rows`, numba), with the
    same floating-point operations in the same order as the numpy loop it replaced (bit-identical).

    Parameters
    ----------
    drive_m_s2 : array_like of shape (n, m)
        ``u``, m/s², each row on its own clock.
    step_s : array_like of shape (n,)
        Each row's sample step, s.
    gain : float
        Modal gain ``g``.
    law : AmplitudeLaw
        ``f(A)``, ``ζ(A)``.
    """
    force = np.ascontiguousarray(-gain * np.asarray(drive_m_s2, dtype=float))
    h = np.ascontiguousarray(np.broadcast_to(np.asarray(step_s, dtype=float), force.shape[:1]))
    knots = (np.asarray(law.amplitude_m_s2, dtype=float), np.asarray(law.freq_hz, dtype=float),
             np.asarray(law.damping, dtype=float))
    out = np.empty_like(force)
    _compiled_rk4_rows()(force, h, *knots, out)
    return out


@functools.cache
def _compiled_rk4_rows() -> Callable[..., None]:
    """:func:`_rk4_rows` compiled (numba, imported here: only a nonlinear frame needs it; the
    machine code is cached on disk beside this module after the first compilation)."""
    import numba

    return numba.njit(cache=True, nogil=True)(_rk4_rows)


def _rk4_rows(force: NDArray[np.float64], h: NDArray[np.float64], amp_knots: NDArray[np.float64],
              freq_knots: NDArray[np.float64], damp_knots: NDArray[np.float64], out: NDArray[np.float64]
              ) -> None:
    """The loop of :func:`backbone_mode_acc` (docs/method.md §9.8): ``out[i, k] = q̈`` (m/s²) of row
    ``i`` at sample ``k`` for the force ``−g u`` (n, m), m/s², and steps ``h`` (n,), s; the law's
    knots (m/s², Hz, damping ratio) as :meth:`AmplitudeLaw.at` takes them (``np.interp``'s formula,
    written out so that it compiles to a few instructions)."""
    two_pi = 2.0 * np.pi
    freq_slope = np.diff(freq_knots) / np.diff(amp_knots)
    damp_slope = np.diff(damp_knots) / np.diff(amp_knots)
    last = force.shape[1] - 1
    for i in range(force.shape[0]):
        q, v, hi = 0.0, 0.0, h[i]
        w = two_pi * freq_knots[0]
        for k in range(force.shape[1]):
            amp = w * np.sqrt((w * q) ** 2 + v * v)
            if amp <= amp_knots[0]:
                freq, damping = freq_knots[0], damp_knots[0]
            elif amp >= amp_knots[-1]:
                freq, damping = freq_knots[-1], damp_knots[-1]
            else:
                j = 0
                while amp >= amp_knots[j + 1]:
                    j += 1
                freq = freq_slope[j] * (amp - amp_knots[j]) + freq_knots[j]
                damping = damp_slope[j] * (amp - amp_knots[j]) + damp_knots[j]
            w = two_pi * freq
            k2, c = w * w, 2.0 * damping * w
            a1 = force[i, k] - c * v - k2 * q
            out[i, k] = a1
            if k == last:
                break
            u0, u1 = force[i, k], force[i, k + 1]
            um = 0.5 * (u0 + u1)
            v2 = v + 0.5 * hi * a1
            a2 = um - c * v2 - k2 * (q + 0.5 * hi * v)
            v3 = v + 0.5 * hi * a2
            a3 = um - c * v3 - k2 * (q + 0.5 * hi * v2)
            v4 = v + hi * a3
            a4 = u1 - c * v4 - k2 * (q + hi * v3)
            q = q + hi / 6.0 * (v + 2.0 * v2 + 2.0 * v3 + v4)
            v = v + hi / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
