"""A modal model of the frame, identified from the trials' recordings, and the vibration it predicts.

docs/method.md §3 (eq. 14) treats the robot–frame union as a black box ``X = G·U``. Here ``G`` is a
sum of lightly damped modes, frame acceleration per commanded platform acceleration::

    G(f) = Σ_m −g_m (iω)² / ((iω)² + 2 ζ_m ω_m iω + ω_m²),    ω = 2πf,  ω_m = 2π f_m

(``g_m`` dimensionless, ``g_m/(2ζ_m)`` at resonance, ``−g_m`` far above it).

* :func:`identify_frame` fits ``(f_m, ζ_m, g_m)`` to the magnitude of the measured response
  platform motion → frame IMU (the platform IMU, or the modelled executed motion that the
  physics prior uses), pooled over every recording of every trial run so far (different
  cycle times put their harmonics at different frequencies, so pooling trials covers more
  of the band than repeats of one trial do).
* :func:`steady_state_peaks` predicts the vibration of candidate limits ``(v, a, j)``: the peak
  ``|frame acceleration|`` of the steady periodic response of ``G`` to one period of the
  commanded platform Y acceleration along the door path (docs/method.md §1). Unlike the closed-form
  1-D harmonics of docs/method.md §2 times ``|G|``, this keeps the corner blends and the phases of
  all harmonics. Opt-in, it drives ``G`` with the trial's finite burst of cycles and applies
  the frame IMU's low-pass, which is what a trial measures. Spearman rank correlation with the
  simulator's true vibration over the feasible part of the benchmark boxes, frame identified
  from 5 trials: 0.78–0.97 steady state, 0.84–0.99 burst + low-pass
  (tests/objectives/test_frame.py).
* :func:`fit_z_gain_to_waveforms` fits the vertical drive ``κ``: the frame driven by
  ``a_Y + κ·a_Z`` of the executed motion, since the lift and the lower push the frame too
  (docs/method.md §3).
"""

from __future__ import annotations

import hashlib
import itertools
import math
from collections.abc import Iterator, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import fft as sp_fft
from scipy import optimize
from scipy import signal as sps

from objectives.backbone import AmplitudeLaw, backbone_mode_acc
from objectives.cell_fit import ProfileFilter
from objectives.features import (
    as_signal,
    check_band,
    check_fs,
    expected_vibration_index,
    frequency_response,
)
from objectives.path import DoorPath, cycle_velocities, interval_mean_acc

# Ours: fit bounds of the damping ratio (lightly damped steel frames: 0.2 %–30 %).
DAMPING_BOUNDS = (0.002, 0.3)
# Ours: bound of |g|: a platform of a few kg on a frame of tens of kg at the very least.
MAX_GAIN = 10.0
# Ours: a frequency is fitted only where the pooled input PSD reaches this fraction of its
# maximum in the band (elsewhere the frame IMU's noise over almost no input dominates). The
# input at an upper mode (14–29 Hz) is 1e-3–1e-4 of the peak at the low harmonics ...
MIN_INPUT_FRACTION = 1e-4
# ... and where the magnitude coherence over the recordings (see _pooled_gain) reaches this.
MIN_COHERENCE = 0.8
# Ours: at least this many usable frequencies per fitted parameter (3 per mode).
MIN_POINTS_PER_PARAMETER = 5
# Ours: multi-start from at most this many peaks of the measured gain, each with these dampings.
MAX_START_PEAKS = 4
START_DAMPINGS = (0.01, 0.04)
# Ours: evaluations per start; good starts converge in < 40, starts that merge two modes into
# one crawl for hundreds. The best start is then polished to convergence.
START_MAX_NFEV = 50
# Ours: every start runs this many evaluations, then only the SCREEN_KEEP lowest in cost go on
# to START_MAX_NFEV: the 24 starts fall into a few basins, and running all of them to 50 cost
# four times as much for frames that change no campaign measurably (the screen and its checks:
# benchmarks/results/method_changes.md).
SCREEN_NFEV = 10
SCREEN_KEEP = 4
# Ours: samples per period in steady_state_peaks (harmonics up to 256/T, ≥ 200 Hz for T ≤ 1.28 s).
N_SAMPLES = 512
# Ours: rows per batched FFT in steady_state_peaks (bounds memory: 256 × 8k samples ≈ 16 MB).
CHUNK_ROWS = 256
# Ours: a mode that follows an amplitude law is integrated in time at every this-many-th sample of
# the period's grid (256 steps per period): against the fine grid, φ within 0.3 % on the paper's
# box (cycles of 0.55–1.2 s); every 4th sample was 3 % off on its slowest corner.
LAW_DECIMATION = 2
# Ours: ... and only until this long after the burst's end, where φ's peak of it is looked for: the
# ringing after the last stop is loudest in its first period.
LAW_RINGING_S = 0.5
# Paper: a trial records ≈ 3 s of ringing after the stop (docs/method.md §4). In the burst mode of
# steady_state_peaks this rest also keeps the circular FFT's wrap-around small: the ringing
# left after 3 s is exp(−2π ζ f · 3 s) ≤ 10 % of its start for ζ·f ≥ 0.12 Hz. Each row gets its
# own rest (≥ 3 s at its own period): a common one would make a row's φ depend, by up to a few
# per cent, on the rows evaluated with it.
BURST_RINGING_S = 3.0
# Ours: recordings whose spectra _pooled_gain remembers: 256 trials of 4 repeats; ≈ 60 kB each
# for a 6 s recording at 200 Hz (zero-padded ×4), ≈ 60 MB in all.
RESPONSE_CACHE_SIZE = 1024
# Ours: floor of the model gain inside the log, so a mode whose gain crosses 0 stays finite.
_TINY = 1e-12
# Physics: the vertical drive κ of fit_z_gain_to_waveforms, equivalent Y drive per unit of Z
# acceleration. The modal simulator couples 0.1 through the mount; a mode rocking about the floor,
# seen by a sensor above the mount, adds up to ≈ ±0.3 with the platform's Y position. Beyond ±0.5
# a misfit of the waveforms is not a vertical drive, and is left to the residual GP.
Z_GAIN_BOUNDS = (-0.5, 0.5)
# Ours: the grid step over the bounds searched (21 points over Z_GAIN_BOUNDS) before the bounded
# polish, and its tolerance.
Z_GAIN_STEP = 0.05
Z_GAIN_XTOL = 0.005
# Ours: _refit_modes moves a mode's frequency by at most this factor either way, in at
# most this many L-BFGS-B iterations, stopping when one lowers the misfit by less than this fraction
# of it (each iteration a few sums over the frequencies: ≈ 1 ms).
MODE_REFIT_FREQ_RATIO = 1.15
MODE_REFIT_MAXITER = 30
MODE_REFIT_FTOL = 1e-6


@dataclass(frozen=True)
class FrameMode:
    """One frame mode (docs/method.md §3).

    Attributes
    ----------
    freq_hz : float
        Natural frequency ``f_m``, Hz, > 0.
    damping : float
        Damping ratio ``ζ_m``, in (0, 1).
    gain : float
        Modal gain ``g_m``, dimensionless (≈ moving mass / modal mass); may be negative.
    """

    freq_hz: float
    damping: float
    gain: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.freq_hz) and self.freq_hz > 0):
            raise ValueError(f"FrameMode.freq_hz must be positive and finite, got {self.freq_hz!r}")
        if not (math.isfinite(self.damping) and 0 < self.damping < 1):
            raise ValueError(f"FrameMode.damping must be in (0, 1), got {self.damping!r}")
        if not math.isfinite(self.gain):
            raise ValueError(f"FrameMode.gain must be finite, got {self.gain!r}")


@dataclass(frozen=True)
class ModalFrame:
    """The frame as a sum of modes: ``G(f) = Σ_m −g_m s²/(s² + 2ζ_m ω_m s + ω_m²)``, ``s = 2πif``.

    Attributes
    ----------
    modes : tuple of FrameMode
        At least one mode.
    """

    modes: tuple[FrameMode, ...]

    def __post_init__(self) -> None:
        modes = tuple(self.modes) if isinstance(self.modes, Sequence) else ()
        if not modes or not all(isinstance(m, FrameMode) for m in modes):
            raise ValueError(f"ModalFrame.modes must be a non-empty tuple of FrameMode, got {self.modes!r}")
        object.__setattr__(self, "modes", modes)

    def parameters(self) -> NDArray[np.float64]:
        """The modes as rows ``(f_m, ζ_m, g_m)``, shape (modes, 3): Hz, damping ratio, gain."""
        return np.array([(m.freq_hz, m.damping, m.gain) for m in self.modes])

    def frf(self, freq_hz: ArrayLike) -> NDArray[np.complex128]:
        """Frame acceleration per platform acceleration at ``freq_hz`` (docs/method.md §3, eq. 14).

        Parameters
        ----------
        freq_hz : array_like of any shape
            Frequencies, Hz.

        Returns
        -------
        ndarray of complex, shape of ``freq_hz``
            ``G(f)``, dimensionless.
        """
        f = np.asarray(freq_hz, dtype=float)
        params = self.parameters()
        return _modal_frf(f, params[:, 0], params[:, 1], params[:, 2])

    def with_gains(self, gains: ArrayLike) -> ModalFrame:
        """These modes with gains ``gains`` (modes,) instead of their own."""
        values = np.asarray(gains, dtype=float)
        return ModalFrame(tuple(replace(m, gain=float(g)) for m, g in zip(self.modes, values, strict=True)))

    @property
    def main_mode(self) -> int:
        """Index of the mode with the highest resonance peak ``|g|/2ζ`` (docs/method.md §3)."""
        return int(np.argmax([abs(m.gain) / (2.0 * m.damping) for m in self.modes]))

    def as_options(self) -> list[dict[str, float]]:
        """The modes as plain data, ``[{"freq_hz", "damping", "gain"}, …]`` (JSON, TOML)."""
        return [{"freq_hz": m.freq_hz, "damping": m.damping, "gain": m.gain} for m in self.modes]

    @classmethod
    def from_options(cls, options: Sequence[Mapping[str, float] | Any]) -> ModalFrame:
        """Inverse of :meth:`as_options`; also takes objects with those attributes (e.g. the
        simulator's ``cell.options.frame.modes``)."""
        if isinstance(options, Mapping | str) or not isinstance(options, Sequence):
            raise ValueError(f"frame options must be a list of modes, got {options!r}")
        modes = []
        for k, item in enumerate(options):
            get = item.get if isinstance(item, Mapping) else lambda key, _i=item: getattr(_i, key, None)
            values = [get(key) for key in ("freq_hz", "damping", "gain")]
            if any(v is None for v in values):
                raise ValueError(f"frame mode {k} must give freq_hz, damping and gain, got {item!r}")
            modes.append(FrameMode(*(float(v) for v in values)))
        return cls(tuple(modes))


def _modal_frf(f: NDArray, freq_hz: NDArray, damping: NDArray, gain: NDArray) -> NDArray[np.complex128]:
    """``Σ_m −g_m s²/(s² + 2ζ_m ω_m s + ω_m²)`` at frequencies ``f`` (any shape), modes (M,).

    Evaluated in real arithmetic: with ``s = iω``, each term is ``g_m ω²/(ω_m² − ω² + 2iζ_m ω_m ω)``
    (φ evaluates it on (candidates × frequencies) grids, where complex powers dominated).
    """
    w = 2.0 * np.pi * np.asarray(f, dtype=float)
    w2 = w * w
    re = np.zeros(w.shape)
    im = np.zeros(w.shape)
    for fm, zeta, g in zip(freq_hz, damping, gain, strict=True):
        wm = 2.0 * np.pi * fm
        den_re, den_im = wm * wm - w2, (2.0 * zeta * wm) * w
        scale = g * w2 / (den_re * den_re + den_im * den_im)
        re += scale * den_re
        im -= scale * den_im
    return re + 1j * im


# --------------------------------------------------------------------------- identification


def _check_recordings(
    robot_acc: Sequence[ArrayLike], frame_acc: Sequence[ArrayLike]
) -> tuple[list[NDArray[np.float64]], list[NDArray[np.float64]]]:
    for name, recs in (("robot_acc", robot_acc), ("frame_acc", frame_acc)):
        if isinstance(recs, str) or not isinstance(recs, Sequence | np.ndarray) or len(recs) == 0:
            raise ValueError(f"{name} must be a non-empty sequence of 1-D recordings")
    if len(robot_acc) != len(frame_acc):
        raise ValueError(f"got {len(robot_acc)} robot and {len(frame_acc)} frame recordings")
    xs = [as_signal(f"robot_acc[{k}]", x) for k, x in enumerate(robot_acc)]
    ys = [as_signal(f"frame_acc[{k}]", y) for k, y in enumerate(frame_acc)]
    for k, (x, y) in enumerate(zip(xs, ys, strict=True)):
        if x.size != y.size:
            raise ValueError(f"recording {k}: robot_acc has {x.size} samples, frame_acc {y.size}")
    return xs, ys


class _ResponseCache:
    """Each recording's spectra for :func:`_pooled_gain`, remembered by the recording's content.

    A campaign identifies the frame from every recording before every proposal, and all but
    the newest trial's are the ones it saw before. The key is a digest of both signals' bytes
    with the padded length and the rate, so a changed or different recording is computed
    afresh; the cached arrays are read-only. Beyond :data:`RESPONSE_CACHE_SIZE` entries new
    recordings are computed and not kept: the campaign asks for every recording in the same
    order each time, so evicting the oldest would evict each just before it is asked for.
    """

    def __init__(self, size: int) -> None:
        self.size = size
        self.entries: dict[tuple, tuple[NDArray, NDArray, NDArray]] = {}

    def get(self, x: NDArray[np.float64], y: NDArray[np.float64], n: int, fs_hz: float
            ) -> tuple[NDArray, NDArray, NDArray]:
        """``(freq_hz, input_psd, gain)`` of robot ``x`` → frame ``y``, medians removed and
        zero-padded to ``n`` samples (:func:`objectives.features.frequency_response`)."""
        key = (hashlib.blake2b(x.tobytes() + b"|" + y.tobytes(), digest_size=16).digest(),
               x.size, n, float(fs_hz))
        if key in self.entries:
            return self.entries[key]
        xr, yr = (np.pad(s - np.median(s), (0, n - s.size)) for s in (x, y))
        resp = frequency_response(xr, yr, fs_hz)
        value = (resp.freq_hz, resp.input_psd, resp.gain)
        for array in value:
            array.setflags(write=False)
        if len(self.entries) < self.size:
            self.entries[key] = value
        return value


_RECORDING_RESPONSES = _ResponseCache(RESPONSE_CACHE_SIZE)


def _pooled_gain(
    xs: list[NDArray[np.float64]], ys: list[NDArray[np.float64]], fs_hz: float
) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """Measured ``|H|`` robot → frame pooled over recordings, with its quality.

    Each recording, its median (bias) removed and zero-padded to the longest, gives ``H_r`` and
    the input PSD ``P_r`` (:func:`objectives.features.frequency_response`, one whole-record
    segment). Magnitudes are pooled, not complex cross-spectra: the frame IMU's clock offset
    (±5 ms, a new draw each repeat) tilts each ``H_r``'s phase by ``ωτ_r`` (up to ±0.7 rad at
    21 Hz), so complex H1 averaging would shrink ``|H|`` and the coherence at the upper modes.
    ``|H| = Σ|H_r|P_r / ΣP_r`` (the magnitude analogue of H1, weighted by input power) and the
    magnitude coherence ``γ = (Σ|H_r|P_r)² / (ΣP_r · Σ|H_r|²P_r)`` in [0, 1] (Cauchy–Schwarz;
    1 when every recording shows the same ``|H|``) are both blind to the offsets.

    Returns
    -------
    freq_hz, gain, coherence, input_psd : ndarray of shape (n_freq,)
        Hz, dimensionless, [0, 1], (m/s²)²/Hz summed over recordings.
    """
    n = max(x.size for x in xs)
    sum_p = sum_hp = sum_h2p = 0.0
    freq = np.zeros(0)
    for x, y in zip(xs, ys, strict=True):
        freq, p, h = _RECORDING_RESPONSES.get(x, y, n, fs_hz)
        sum_p, sum_hp, sum_h2p = sum_p + p, sum_hp + h * p, sum_h2p + h**2 * p
    with np.errstate(divide="ignore", invalid="ignore"):
        gain = np.where(sum_p > 0, sum_hp / sum_p, 0.0)
        coh = np.where(sum_p * sum_h2p > 0, sum_hp**2 / (sum_p * sum_h2p), 0.0)
    return freq, gain, np.clip(coh, 0.0, 1.0), np.asarray(sum_p)


def _measured_model(f: NDArray, theta: NDArray, s_p: float) -> NDArray[np.float64]:
    """``|G/(1 + s_p·G)|``: the model of the measured ratio input → frame IMU; ``s_p`` 1 when the
    input is the platform IMU, which reads the frame's motion too, 0 for the executed motion
    (see :func:`identify_frame`)."""
    freq, damping, gain = theta.reshape(-1, 3).T
    g = _modal_frf(f, freq, damping, gain)
    return np.abs(g / (1.0 + s_p * g))


def _log_model_jacobian(f: NDArray, theta: NDArray, s_p: float) -> NDArray[np.float64]:
    """``∂ log(|M| + _TINY)/∂θ`` of ``M = G/(1 + s_p·G)`` (:func:`_measured_model`) at frequencies
    ``f`` (n_freq,), Hz, of the modal model of docs/method.md §3 (eq. 14); shape
    (n_freq, 3·n_modes), columns ``∂/∂f_m`` (1/Hz), ``∂/∂ζ_m`` and ``∂/∂g_m`` (dimensionless)
    per mode, in the order of ``θ``.

    ``∂ log M/∂θ = (∂G/∂θ)/(G·(1 + s_p·G))``, so ``∂ log|M|/∂θ`` is its real part, times
    ``|M|/(|M| + _TINY)`` for the floor. Each term of ``G`` (:func:`_modal_frf`) is ``T = g·t``,
    ``t = ω²/D``, ``D = ω_m² − ω² + 2iζ ω_m ω``, so ``∂T/∂g = t``, ``∂T/∂D = −g t²/ω²``,
    ``∂D/∂f_m = 4π(ω_m + iζ ω)`` and ``∂D/∂ζ = 2i ω_m ω``. Complex arithmetic: on these
    (n_modes × n_freq) arrays it is faster than the real form of :func:`_modal_frf`.
    """
    freq, damping, gain = (column[:, None] for column in theta.reshape(-1, 3).T)
    w = 2.0 * np.pi * np.asarray(f, dtype=float)
    w2, wm = w * w, 2.0 * np.pi * freq
    t = w2 / ((wm * wm - w2) + 1j * ((2.0 * damping * wm) * w))  # (n_modes, n_freq)
    g = (gain * t).sum(axis=0)
    p = 1.0 + s_p * g
    model = np.abs(g) / np.abs(p)
    # 0 where G = 0 exactly: a kink of |M|, with no derivative.
    q = np.divide(model / (model + _TINY), g * p, out=np.zeros_like(g), where=g != 0)
    tq = t * q
    dd = (-gain / w2) * (t * tq)  # ∂T/∂D · q
    jac = np.empty((gain.size, 3, w.size))
    jac[:, 0] = (4.0 * np.pi) * (wm * dd.real - (damping * w) * dd.imag)  # Re(dd · ∂D/∂f_m)
    jac[:, 1] = (-2.0 * wm * w) * dd.imag  # Re(dd · ∂D/∂ζ)
    jac[:, 2] = tq.real
    return jac.reshape(theta.size, -1).T


def _start_points(f: NDArray, gain: NDArray, n_modes: int, band: tuple[float, float]) -> list[NDArray]:
    """Initial ``θ = (f, ζ, g) × n_modes``: combinations of the highest peaks of ``gain``, every
    damping of START_DAMPINGS, both signs of the gain of every mode but the first."""
    peaks, _ = sps.find_peaks(gain)
    peaks = peaks[np.argsort(gain[peaks])[::-1][:MAX_START_PEAKS]]
    cand = [(float(f[k]), float(gain[k])) for k in peaks]
    # Too few peaks (a mode sits outside the data, or the data stop short of it): spread more.
    for fx in np.geomspace(band[0] * 1.05, band[1] * 0.95, n_modes + 2):
        if len(cand) >= n_modes + 1:
            break
        cand.append((float(fx), float(np.interp(fx, f, gain))))
    starts = []
    for combo in itertools.combinations(cand, n_modes):
        for zeta in START_DAMPINGS:
            for signs in itertools.product((1.0, -1.0), repeat=n_modes - 1):
                theta = [(fk, zeta, s * max(2.0 * zeta * hk, 1e-4))
                         for (fk, hk), s in zip(combo, (1.0, *signs), strict=True)]
                starts.append(np.ravel(theta))
    return starts


def identify_frame(
    robot_acc: Sequence[ArrayLike],
    frame_acc: Sequence[ArrayLike],
    fs_hz: float,
    *,
    n_modes: int = 2,
    band_hz: tuple[float, float] = (1.0, 40.0),
    input_sees_frame: bool = True,
    start: ModalFrame | None = None,
    held_damping: Mapping[int, float] | None = None,
) -> ModalFrame:
    """Fit a modal frame model (docs/method.md §3, eq. 14) to the recordings (one or many repeats/trials).

    The robot hangs from the frame, so the platform IMU reads the executed acceleration ``u``
    plus the frame's own: ``robot = u + G·u``, ``frame = G·u``. Measured over the platform IMU
    (``input_sees_frame``) the ratio is ``G/(1 + G)``; over ``u`` itself, e.g. the modelled
    executed motion of each trial, it is ``G``.

    1. Measured ``|H(f)|`` input → frame IMU pooled over all recordings, and its magnitude
       coherence (:func:`_pooled_gain`; constant biases and the common low-pass drop out).
    2. Usable frequencies: in ``band_hz``, input PSD ≥ MIN_INPUT_FRACTION of its maximum there,
       coherence ≥ MIN_COHERENCE (a single recording has coherence 1 everywhere: give several).
    3. Least squares (:func:`scipy.optimize.least_squares`, Jacobian :func:`_log_model_jacobian`,
       bounds: ``f_m`` in the band, ``ζ_m`` in DAMPING_BOUNDS, ``|g_m|`` ≤ MAX_GAIN) of
       ``log|G/(1+G)|`` (or ``log|G|``) against ``log|H|``, multi-started from the peaks of
       ``|H|`` (each start screened by SCREEN_NFEV evaluations, the SCREEN_KEEP lowest in cost
       pursued); the lowest cost wins. Magnitudes only: the clock offset between the two signals
       (the IMUs', or a recording's start against the model's) changes the phase from repeat to
       repeat, not the magnitude, and log residuals weigh the weak upper mode like
       the main one. The overall sign of ``G`` is not observable (it does not change any peak ``|·|``):
       the mode with the highest resonance peak ``|g|/(2ζ)`` is returned with ``g > 0``.

    Fit fewer modes than the band holds (``n_modes=1`` over 1–40 Hz with a second mode in it)
    and the one mode widens to cover both (ζ 2–7× too high in our checks): narrow ``band_hz``
    to below the second mode instead.

    Parameters
    ----------
    robot_acc, frame_acc : sequence of array_like of shape (n_samples_r,)
        Input (platform IMU, or the executed motion) and frame Y accelerations, m/s², one pair
        per recording (:class:`adapters.Recording` fields); the two of a pair have equal length,
        recordings may differ.
    fs_hz : float
        Sampling rate of all recordings, Hz.
    n_modes : int
        Modes to fit, >= 1.
    band_hz : (lo, hi)
        Band of the fit and of the modal frequencies, Hz, ``0 < lo < hi ≤ fs/2``.
    input_sees_frame : bool
        True: ``robot_acc`` is the platform IMU's, which reads the frame's motion too; False: it
        is the executed motion alone.
    start : ModalFrame, optional
        A frame fitted to most of these recordings (the same trials but the newest): step 3
        runs from it alone, to convergence, instead of the multi-start (3–4× faster; the fit
        of one more trial lands where the multi-start would, to the solver's tolerance).
        Ignored unless it has ``n_modes`` modes.
    held_damping : mapping, optional
        Damping ratios to hold, by index of ``start``'s modes (sorted by frequency): the fit
        from ``start`` then moves only the other parameters. For a damping measured otherwise
        where these recordings leave it open (the free ringing, docs/method.md §9.10).
        Needs ``start``.

    Returns
    -------
    ModalFrame
        Modes sorted by frequency.

    Raises
    ------
    ValueError
        Empty, mismatched or non-finite recordings, a bad band or ``n_modes``, or too few usable
        frequencies (too little excitation or coherence in the band).
    """
    xs, ys = _check_recordings(robot_acc, frame_acc)
    fs = check_fs(fs_hz)
    lo, hi = check_band(band_hz, fs)
    if lo <= 0:
        raise ValueError(f"band_hz must start above 0 Hz, got {band_hz!r}")
    if isinstance(n_modes, bool) or not isinstance(n_modes, int | np.integer) or n_modes < 1:
        raise ValueError(f"n_modes must be an integer >= 1, got {n_modes!r}")
    s_p = 1.0 if input_sees_frame else 0.0
    freq, gain, coh, psd = _pooled_gain(xs, ys, fs)
    in_band = (freq >= lo) & (freq <= hi)
    peak_psd = float(psd[in_band].max()) if np.any(in_band) else 0.0
    use = in_band & (psd >= MIN_INPUT_FRACTION * peak_psd) & (coh >= MIN_COHERENCE) & (gain > 0)
    needed = MIN_POINTS_PER_PARAMETER * 3 * n_modes
    if peak_psd <= 0 or np.count_nonzero(use) < needed:
        raise ValueError(f"only {np.count_nonzero(use)} usable frequencies in band_hz={band_hz!r} "
                         f"(need {needed} for {n_modes} modes): too little motion or coherence")
    f, h = freq[use], gain[use]
    log_h = np.log(h)
    lower = np.tile([lo, DAMPING_BOUNDS[0], -MAX_GAIN], n_modes)
    upper = np.tile([hi, DAMPING_BOUNDS[1], MAX_GAIN], n_modes)

    def residuals(theta: NDArray) -> NDArray:
        return np.log(_measured_model(f, theta, s_p) + _TINY) - log_h

    def fit(theta0: NDArray, max_nfev: int | None, free: NDArray[np.bool_] | None = None
            ) -> optimize.OptimizeResult:
        """Least squares from ``theta0`` over the parameters ``free`` (all by default), the others
        held at their ``theta0`` values; the result's ``x`` is the whole ``θ``."""
        free = np.ones(theta0.size, dtype=bool) if free is None else free

        def whole(p: NDArray) -> NDArray:
            theta = theta0.copy()
            theta[free] = p
            return theta

        result = optimize.least_squares(lambda p: residuals(whole(p)), np.clip(theta0, lower, upper)[free],
                                        bounds=(lower[free], upper[free]), x_scale="jac", max_nfev=max_nfev,
                                        jac=lambda p: _log_model_jacobian(f, whole(p), s_p)[:, free])
        result.x = whole(result.x)
        return result

    if held_damping:
        if start is None or len(start.modes) != n_modes:
            raise ValueError(f"held_damping needs a start frame of {n_modes} modes")
        theta0, free = _held(np.ravel(start.parameters()), held_damping)
        best = fit(theta0, None, free)
    elif start is not None and len(start.modes) == n_modes:
        best = fit(np.ravel(start.parameters()), None)
    else:
        screened = [fit(theta0, SCREEN_NFEV) for theta0 in _start_points(f, h, n_modes, (lo, hi))]
        leading = sorted(screened, key=lambda r: r.cost)[:SCREEN_KEEP]
        tried = [r if r.status != 0 else fit(r.x, START_MAX_NFEV - SCREEN_NFEV) for r in leading]
        best = fit(min(tried, key=lambda r: r.cost).x, None)
    modes = sorted((FrameMode(float(fm), float(z), float(g)) for fm, z, g in best.x.reshape(-1, 3)),
                   key=lambda m: m.freq_hz)
    main = max(modes, key=lambda m: abs(m.gain) / m.damping)
    sign = 1.0 if main.gain > 0 else -1.0
    return ModalFrame(tuple(FrameMode(m.freq_hz, m.damping, sign * m.gain) for m in modes))


def _held(theta0: NDArray, held_damping: Mapping[int, float]) -> tuple[NDArray, NDArray[np.bool_]]:
    """``θ₀`` with the dampings of ``held_damping`` (mode index → ζ, clipped to DAMPING_BOUNDS) in
    place, and the mask of the parameters left free."""
    theta0, free = theta0.copy(), np.ones(theta0.size, dtype=bool)
    for k, zeta in held_damping.items():
        if not 0 <= k < theta0.size // 3:
            raise ValueError(f"held_damping names mode {k}; the frame has {theta0.size // 3}")
        theta0[3 * k + 1] = float(np.clip(zeta, *DAMPING_BOUNDS))
        free[3 * k + 1] = False
    return theta0, free


# --------------------------------------------------------------------------- prediction


def _as_rows(X: ArrayLike) -> NDArray[np.float64]:
    rows = np.asarray(X, dtype=float)
    rows = rows[None, :] if rows.ndim == 1 else rows
    if rows.ndim != 2 or rows.shape[1] != 3:
        raise ValueError(f"X must have shape (n, 3) of (v, a, j) rows, got {np.shape(X)}")
    if not np.all(np.isfinite(rows)) or np.any(rows <= 0):
        raise ValueError("X must hold positive finite (v, a, j) limits")
    return rows


def _one_period(
    path: DoorPath, rows: NDArray[np.float64], dwell_s: float, n_samples: int, moment: bool = False,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Commanded platform Y and Z acceleration over one period of each row's PPM (docs/method.md §1).

    Returns ``acc`` of shape (n, n_samples, 2), m/s², the mean over ``t = (k ± 1/2)·T/n_samples``
    (:func:`objectives.path.interval_mean_acc`: point samples would make ``φ`` jump where a
    blend's centripetal step crosses a sample), and ``T`` (n,), s. With ``moment``, shape
    (n, n_samples, 3): a third channel, the moment drive ``w = y·a_Z − z·a_Y``, m²/s²
    (docs/method.md §9.11), the position ``(y, z)`` (m) in the middle of each interval from the
    edge velocities by the trapezoid rule, from the path's start (where the period begins, at rest).
    """
    edges, period = cycle_velocities(path, rows[:, 0], rows[:, 1], rows[:, 2], dwell_s,
                                     (np.arange(n_samples + 1) - 0.5) / n_samples)
    dt_s = (period / n_samples)[:, None, None]
    acc = interval_mean_acc(edges[..., 1:], dt_s) * 1e-3  # Y and Z only
    if not moment:
        return acc, period
    steps = 0.5 * (edges[:, 1:, 1:] + edges[:, :-1, 1:]) * dt_s  # mm per interval
    at_edges = np.concatenate([np.zeros_like(steps[:, :1]), np.cumsum(steps, axis=1)], axis=1)
    pos_m = (path.geometry(0.0)[0][0, 1:] + 0.5 * (at_edges[:, 1:] + at_edges[:, :-1])) * 1e-3
    w = pos_m[..., 0] * acc[..., 1] - pos_m[..., 1] * acc[..., 0]
    return np.concatenate([acc, w[..., None]], axis=2), period


def _butterworth2(freq_hz: NDArray, cutoff_hz: float) -> NDArray[np.complex128]:
    """Analog 2nd-order Butterworth low-pass ``ω_c²/(s² + √2 ω_c s + ω_c²)`` at ``freq_hz``.

    Real arithmetic, as :func:`_modal_frf`: ``ω_c²/(ω_c² − ω² + i√2 ω_c ω)``.
    """
    w, wc = 2.0 * np.pi * np.asarray(freq_hz, dtype=float), 2.0 * np.pi * cutoff_hz
    den_re, den_im = wc * wc - w * w, (math.sqrt(2.0) * wc) * w
    scale = wc * wc / (den_re * den_re + den_im * den_im)
    return scale * den_re - 1j * (scale * den_im)


def _burst_spectrum(
    acc: NDArray[np.float64], period_s: NDArray[np.float64], n_fft: int, n_cycles: int,
) -> tuple[NDArray[np.complex128], NDArray[np.float64]]:
    """The rfft (n, n_fft//2 + 1) of rows ``acc`` (n, n_samples), m/s², repeated ``n_cycles`` times
    and zero-padded to ``n_fft`` samples, and its frequencies (n, n_fft//2 + 1), Hz, each row on
    its own clock (``period_s / n_samples`` per sample; docs/method.md §9.3)."""
    n_samples = acc.shape[1]
    spectrum = sp_fft.rfft(np.tile(acc, n_cycles), n=n_fft, axis=1)  # rfft pads with zeros
    return spectrum, np.arange(spectrum.shape[1]) / (n_fft * period_s[:, None] / n_samples)


def _frame_and_sensor(freq_hz: NDArray[np.float64], frame: ModalFrame, lowpass_hz: float | None
                      ) -> NDArray[np.complex128]:
    """``G(f)`` times the sensor's low-pass (None: none) at ``freq_hz`` (n, b), Hz: the product
    ``frame.frf(f) * _butterworth2(f, lowpass_hz)`` of φ's inner loop in one compiled pass over
    the grid instead of a dozen numpy passes per mode
    (:func:`objectives.frame_kernels.frame_and_sensor_rows`; the product fused at every point,
    as numpy's vector loop forms it)."""
    from objectives.frame_kernels import frame_and_sensor_rows

    params = np.ascontiguousarray(frame.parameters().T)  # rows: f_m, ζ_m, g_m
    out = np.empty(freq_hz.shape, dtype=np.complex128)
    frame_and_sensor_rows(np.ascontiguousarray(freq_hz, dtype=float), *params,
                          math.nan if lowpass_hz is None else float(lowpass_hz), out)
    return out


def _response(
    acc: NDArray[np.float64], period_s: NDArray[np.float64], n_fft: int, n_cycles: int,
    frame: ModalFrame, lowpass_hz: float | None, profile: ProfileFilter | None = None,
) -> NDArray[np.float64]:
    """``G·u`` (n, n_fft), m/s², of rows ``acc`` (n, n_samples), repeated ``n_cycles`` times and
    zero-padded to ``n_fft`` samples (``n_fft = n_samples``: the periodic steady state)."""
    spectrum, freq = _burst_spectrum(acc, period_s, n_fft, n_cycles)
    transfer = _frame_and_sensor(freq, frame, lowpass_hz)
    if profile is not None:
        transfer = transfer * profile.response(freq)
    return sp_fft.irfft(spectrum * transfer, n=n_fft, axis=1)


def _driven_response(
    acc: NDArray[np.float64], period_s: NDArray[np.float64], n_fft: int, n_cycles: int,
    frame: ModalFrame, mode_drive: NDArray[np.float64], lowpass_hz: float | None,
    profile: ProfileFilter | None = None,
) -> NDArray[np.float64]:
    """:func:`_response` with each mode driven by its own mix of the inputs (docs/method.md §9.11):
    ``Σ_s (Σ_m b_ms·H_m)·U_s`` for the channels ``U_s`` of ``acc`` (n, n_samples, 3), ``a_Y``,
    ``a_Z`` (m/s²) and ``w`` (m²/s²), with ``H_m`` the modes of ``frame`` at unit gain and
    ``b_ms = mode_drive[m, s]`` their gains (modes, 3); shape (n, n_fft), m/s²."""
    def term(channel: int) -> tuple[NDArray[np.complex128], NDArray[np.float64]]:
        spectrum, freq = _burst_spectrum(acc[..., channel], period_s, n_fft, n_cycles)
        return spectrum * _frame_and_sensor(freq, frame.with_gains(mode_drive[:, channel]), lowpass_hz), freq

    total, freq = term(0)
    for channel in (1, 2):
        total = total + term(channel)[0]
    if profile is not None:
        total = total * profile.response(freq)
    return sp_fft.irfft(total, n=n_fft, axis=1)


def _peaks(response: NDArray[np.float64], period_s: NDArray[np.float64], n_samples: int,
           noise: tuple[float, float] | None) -> NDArray[np.float64]:
    """Per row of ``response`` (r, m), m/s²: ``max_t |response|``, or with ``noise`` = (RMS,
    m/s²; output rate, Hz) the peak a sensor reading it through that noise shows in expectation
    (:func:`objectives.features.expected_vibration_index`; each of the row's samples, ``period_s
    / n_samples`` apart, stands for that many output samples)."""
    if noise is None:
        return np.max(np.abs(response), axis=1)
    rms, fs_hz = noise
    return np.array([expected_vibration_index(row, rms, samples_per_point=fs_hz * float(t) / n_samples)
                     for row, t in zip(response, period_s, strict=True)])


def _backbone_peaks(
    acc: NDArray[np.float64], period_s: NDArray[np.float64], n_fft: NDArray[np.int64], n_cycles: int,
    frame: ModalFrame, lowpass_hz: float | None, profile: ProfileFilter | None, mode: int, law: AmplitudeLaw,
    noise: tuple[float, float] | None = None,
) -> NDArray[np.float64]:
    """``max_t |G·u|`` (n,), m/s², of rows ``acc`` (n, n_samples) as :func:`_response` (burst) with
    ``n_fft`` (n,) samples each, mode ``mode`` following ``law``: the other modes in the frequency
    domain; that one in time (:func:`objectives.backbone.backbone_mode_acc`, docs/method.md §9.8)
    on the executed drive resampled band-limited to every :data:`LAW_DECIMATION`-th sample, its
    acceleration resampled back and through the sensor's low-pass, up to :data:`LAW_RINGING_S`
    after the burst (the response is 0 after that). Each ``n_fft`` is a multiple of
    :data:`LAW_DECIMATION`. The FFTs go by groups of equal length; the time integration, a loop
    over samples, runs once for all rows (each row's own end: no row depends on the others)."""
    n_rows, n_samples = acc.shape
    params = frame.parameters()
    others = np.delete(params, mode, axis=0)
    step_s = period_s * LAW_DECIMATION / n_samples
    n_end = np.minimum(n_fft // LAW_DECIMATION,
                       np.ceil(n_cycles * n_samples / LAW_DECIMATION + LAW_RINGING_S / step_s)).astype(int)
    drive = np.zeros((n_rows, int(n_end.max())))
    groups = []
    for size in np.unique(n_fft):
        rows = np.flatnonzero(n_fft == size)
        spectrum, freq = _burst_spectrum(acc[rows], period_s[rows], int(size), n_cycles)
        executed = spectrum if profile is None else spectrum * profile.response(freq)
        sensor = 1.0 if lowpass_hz is None else _butterworth2(freq, float(lowpass_hz))
        response = sp_fft.irfft(executed * _modal_frf(freq, *others.T) * sensor, n=int(size), axis=1)
        n_coarse = int(size) // LAW_DECIMATION
        bins = n_coarse // 2 + 1
        # RK4 takes the drive as linear between the coarse samples: a triangle filter of gain
        # sinc²(f·h), divided out here (else the mode's response is ≈ 1 % low at 7 Hz).
        triangle = np.sinc(freq[:, :bins] * step_s[rows, None]) ** 2
        coarse = sp_fft.irfft(executed[:, :bins] / triangle, n=n_coarse, axis=1) / LAW_DECIMATION
        width = min(n_coarse, drive.shape[1])
        drive[rows, :width] = coarse[:, :width]
        groups.append((rows, response, sensor if lowpass_hz is None else sensor[:, :bins]))
    mode_all = backbone_mode_acc(drive, step_s, float(params[mode, 2]), law)
    mode_all[np.arange(drive.shape[1]) >= n_end[:, None]] = 0.0
    peaks = np.empty(n_rows)
    for rows, response, sensor_coarse in groups:
        size = response.shape[1]
        mode_acc = np.zeros((len(rows), size // LAW_DECIMATION))
        width = min(mode_acc.shape[1], mode_all.shape[1])
        mode_acc[:, :width] = mode_all[rows, :width]
        total = response + LAW_DECIMATION * sp_fft.irfft(sp_fft.rfft(mode_acc, axis=1) * sensor_coarse,
                                                         n=size, axis=1)
        after = np.arange(mode_acc.shape[1]) >= n_end[rows, None]
        total[np.repeat(after, LAW_DECIMATION, axis=1)] = 0.0
        peaks[rows] = _peaks(total, period_s[rows], n_samples, noise)
    return peaks


def _check_mode_drive(mode_drive: ArrayLike, frame: ModalFrame, z_gain: float,
                      amplitude_law: tuple[int, AmplitudeLaw] | None) -> NDArray[np.float64]:
    """``mode_drive`` of :func:`steady_state_peaks` as an array (modes, 3), checked."""
    drive = np.asarray(mode_drive, dtype=float)
    if drive.shape != (len(frame.modes), 3) or not np.all(np.isfinite(drive)):
        raise ValueError(f"mode_drive must be finite gains (b_Y, b_Z, b_W) per mode, shape "
                         f"({len(frame.modes)}, 3), got {np.shape(mode_drive)}")
    if z_gain != 0.0 or amplitude_law is not None:
        raise ValueError("mode_drive replaces z_gain (give 0) and cannot drive an amplitude_law mode")
    return drive


def _check_options(n_samples: int, n_cycles: int | None, lowpass_hz: float | None) -> None:
    def is_int(x: object) -> bool:
        return isinstance(x, int | np.integer) and not isinstance(x, bool)

    if not is_int(n_samples) or n_samples < 8:
        raise ValueError(f"n_samples must be an integer >= 8, got {n_samples!r}")
    if n_cycles is not None and (not is_int(n_cycles) or n_cycles < 1):
        raise ValueError(f"n_cycles must be None or an integer >= 1, got {n_cycles!r}")
    if lowpass_hz is not None and not (isinstance(lowpass_hz, int | float | np.number)
                                       and math.isfinite(lowpass_hz) and lowpass_hz > 0):
        raise ValueError(f"lowpass_hz must be None or a positive frequency in Hz, got {lowpass_hz!r}")


def steady_state_peaks(
    path: DoorPath,
    X: ArrayLike,
    dwell_s: float,
    frame: ModalFrame,
    *,
    n_samples: int = N_SAMPLES,
    n_cycles: int | None = None,
    lowpass_hz: float | None = None,
    profile: ProfileFilter | None = None,
    z_gain: float = 0.0,
    amplitude_law: tuple[int, AmplitudeLaw] | None = None,
    noise: tuple[float, float] | None = None,
    threads: int = 1,
    mode_drive: ArrayLike | None = None,
) -> NDArray[np.float64]:
    """φ(x): peak |frame acceleration| (m/s²) of the steady periodic response to the commanded
    platform Y acceleration (plus ``z_gain`` times the Z one), for rows X (n, 3) of (v, a, j).
    Shape (n,).

    For each row, one period ``T`` of the PPM (docs/method.md §1) is sampled at ``n_samples`` evenly
    spaced times; its Y acceleration ``u`` (m/s²) is transformed (batched rfft over rows),
    multiplied by ``G`` (docs/method.md §3, eq. 14: every harmonic ``k/T`` of the cycle through the
    frame, phases kept), transformed back, and ``max_t |G·u|`` is returned.

    Two opt-in refinements bring φ closer to what a trial measures (max over the window of the
    frame IMU's reading): ``n_cycles = k`` drives ``G`` with ``k`` cycles from rest followed by
    BURST_RINGING_S of rest (start transient and free ringing included, as the robot runs them)
    instead of the endless cycle; ``lowpass_hz`` applies the frame IMU's low-pass (a 2nd-order
    Butterworth at that −3 dB frequency), which tames the ``−g·u`` feed-through of the steps of
    the commanded acceleration at the corner blends. Together (``n_cycles`` = the trial's cycles,
    ``lowpass_hz`` = the frame IMU's bandwidth) they rank the simulator's vibration best.

    Parameters
    ----------
    path : DoorPath
        The door path of the cell.
    X : array_like of shape (n, 3)
        Rows ``(v, a, j)``, mm/s, mm/s², mm/s³ (a single row of shape (3,) is accepted).
    dwell_s : float
        Rest at each end of the path, s.
    frame : ModalFrame
        The frame model, e.g. from :func:`identify_frame`.
    n_samples : int
        Samples per period, >= 8 (512: harmonics up to 256/T, ≥ 200 Hz for T ≤ 1.28 s).
    n_cycles : int, optional
        None (default): the steady periodic response; ``k >= 1``: the burst of ``k`` cycles.
    lowpass_hz : float, optional
        −3 dB frequency of the frame sensor's low-pass, Hz (simulator/MPU9250 default 44.8);
        None: no sensor filter.
    profile : ProfileFilter, optional
        The executed profile's filter against the ideal S-curve; None: the ideal S-curve.
    z_gain : float
        The vertical drive ``κ`` (docs/method.md §3): the frame is driven by ``a_Y + κ·a_Z`` of
        the commanded path (:func:`fit_z_gain_to_waveforms`); 0: by ``a_Y`` alone.
    amplitude_law : tuple (int, AmplitudeLaw), optional
        ``(m, law)``: mode ``m`` of ``frame`` changes its frequency and damping with its
        amplitude as ``law`` says and is integrated in time (docs/method.md §9.8); needs
        ``n_cycles``. None: every mode linear.
    noise : tuple (float, float), optional
        ``(rms, fs_hz)``: the frame IMU's noise RMS (m/s²) at its output rate (Hz); the peak is
        then the one the sensor reads through that noise in expectation (docs/method.md §9.9).
        None: the response's own peak.
    threads : int
        The rows go in chunks of :data:`CHUNK_ROWS`; with more than one, up to this many are
        computed at once in threads (the FFTs and compiled loops release the GIL): the same
        chunks, so the same numbers. 1: in this thread.
    mode_drive : array_like of shape (modes, 3), optional
        Each mode driven by its own mix ``b_Y·a_Y + b_Z·a_Z + b_W·w`` of the commanded Y and Z
        accelerations and the moment drive ``w = y·a_Z − z·a_Y`` (m²/s², the platform at
        ``(y, z)`` m on the path; a mode that rocks about an axis, docs/method.md §9.11): row
        ``m`` is ``(b_Y, b_Z, b_W)`` of mode ``m`` (dimensionless, dimensionless, 1/m, from
        :func:`fit_mode_drive`) and replaces that mode's gain and ``z_gain`` (which must then
        be 0). Not with ``amplitude_law``. None: every mode driven by ``a_Y + z_gain·a_Z``.

    Returns
    -------
    ndarray of shape (n,)
        Predicted vibration, m/s².
    """
    if not math.isfinite(z_gain):
        raise ValueError(f"z_gain must be finite, got {z_gain!r}")
    if noise is not None and not (len(noise) == 2 and all(math.isfinite(v) for v in noise)
                                  and noise[0] >= 0 and noise[1] > 0):
        raise ValueError(f"noise must be None or (rms >= 0 m/s², fs_hz > 0), got {noise!r}")
    rows = _as_rows(X)
    _check_options(n_samples, n_cycles, lowpass_hz)
    if not isinstance(frame, ModalFrame):
        raise ValueError(f"frame must be a ModalFrame, got {type(frame).__name__}")
    if amplitude_law is not None and not (n_cycles is not None and 0 <= amplitude_law[0] < len(frame.modes)):
        raise ValueError(f"amplitude_law needs n_cycles and one of the frame's {len(frame.modes)} modes, got "
                         f"mode {amplitude_law[0]}, n_cycles {n_cycles}")
    if isinstance(threads, bool) or not isinstance(threads, int | np.integer) or threads < 1:
        raise ValueError(f"threads must be an integer >= 1, got {threads!r}")
    drive = None if mode_drive is None else _check_mode_drive(mode_drive, frame, z_gain, amplitude_law)
    out = np.empty(rows.shape[0])

    def chunk(lo: int) -> None:
        acc, period = _one_period(path, rows[lo : lo + CHUNK_ROWS], dwell_s, n_samples, drive is not None)
        if n_cycles is None:
            n_fft = np.full(len(period), n_samples)
        else:  # each row's own rest, so a row's φ does not depend on the rows batched with it
            rest = np.ceil(BURST_RINGING_S * n_samples / period).astype(int)
            n_fft = np.array([sp_fft.next_fast_len(n_cycles * n_samples + int(r), real=True) for r in rest])
        # The shared drive a_Y + κ·a_Z; with mode_drive (κ = 0) each mode mixes acc's channels itself.
        u = acc[..., 0] + z_gain * acc[..., 1]
        if amplitude_law is not None:  # n_cycles is set; whole coarse steps
            n_fft = np.array([LAW_DECIMATION * sp_fft.next_fast_len(-(-int(n) // LAW_DECIMATION), real=True)
                              for n in n_fft])
            out[lo : lo + len(period)] = _backbone_peaks(u, period, n_fft, n_cycles, frame, lowpass_hz,
                                                         profile, *amplitude_law, noise)
            return
        for size in np.unique(n_fft):  # rows of equal FFT length at once
            same = n_fft == size
            if drive is None:
                response = _response(u[same], period[same], int(size), n_cycles or 1, frame, lowpass_hz,
                                     profile)
            else:
                response = _driven_response(acc[same], period[same], int(size), n_cycles or 1, frame, drive,
                                            lowpass_hz, profile)
            out[lo + np.flatnonzero(same)] = _peaks(response, period[same], n_samples, noise)

    starts = range(0, rows.shape[0], CHUNK_ROWS)
    if threads == 1 or len(starts) == 1:
        for lo in starts:
            chunk(lo)
    else:  # the same chunks, so the same arrays and numbers, whichever thread computes each
        with ThreadPoolExecutor(min(threads, len(starts))) as pool:
            list(pool.map(chunk, starts))
    return out




def _waveform_correlations(
    frame: ModalFrame, ys: Sequence[NDArray[np.float64]], zs: Sequence[NDArray[np.float64]],
    readings: Sequence[NDArray[np.float64]], fs: float, bounds: tuple[float, float],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.intp], NDArray[np.float64]]:
    """The terms of :func:`fit_z_gain_to_waveforms`' agreement for ``κ`` within ``bounds``.

    Returns ``xcorr_y``, ``xcorr_z`` (L,): the recordings' frame readings' cross-correlations
    with their modelled signals ``G·a_Y`` and ``G·a_Z`` (their means removed), one recording
    after the other from ``starts`` (R,), each at the lags where ``xcorr_y + κ·xcorr_z`` can peak
    for some ``κ`` in ``bounds``; and ``gram`` (R, 4): ``(m_y·m_y, m_y·m_z, m_z·m_z, |y|)``. Linear in
    ``κ``, a lag's value can only peak where its larger value at the two bounds reaches the
    largest smaller value of any lag; the rest cannot change the maximum and are dropped (with
    a margin of rounding). The recordings of one length (a trial's repeats) share each FFT call.
    """
    lo, hi = bounds
    sizes = np.array([u.size for u in ys])
    kept: list[tuple[NDArray[np.float64], NDArray[np.float64]]] = [(np.empty(0), np.empty(0))] * len(ys)
    gram = np.empty((len(ys), 4))
    for size in np.unique(sizes):
        rows = np.flatnonzero(sizes == size)
        n_fft = sp_fft.next_fast_len(2 * int(size), real=True)
        transfer = frame.frf(sp_fft.rfftfreq(n_fft, 1.0 / fs))
        drives = np.stack([ys[k] for k in rows] + [zs[k] for k in rows])  # (2r, size): Y rows, then Z
        models = sp_fft.irfft(sp_fft.rfft(drives, n_fft, axis=1) * transfer, n_fft, axis=1)[:, :size]
        models = models - models.mean(axis=1, keepdims=True)
        y = np.stack([readings[k] - np.median(readings[k]) for k in rows])
        spec = sp_fft.rfft(y, n_fft, axis=1)
        conj = np.conj(sp_fft.rfft(models, n_fft, axis=1))
        # Row by row, as one recording's product alone: numpy multiplies a whole (r, bins)
        # array in one flat pass, whose vector blocks straddle the rows and round a few
        # complex products differently (fused multiply-add).
        xcorr = sp_fft.irfft(np.stack([spec[i % len(rows)] * c for i, c in enumerate(conj)]), n_fft, axis=1)
        for i, k in enumerate(rows):
            xy, xz, my, mz = xcorr[i], xcorr[len(rows) + i], models[i], models[len(rows) + i]
            at_lo, at_hi = xy + lo * xz, xy + hi * xz
            margin = 1e-9 * (np.abs(xy).max() + max(abs(lo), abs(hi)) * np.abs(xz).max())
            can_peak = np.maximum(at_lo, at_hi) >= np.minimum(at_lo, at_hi).max() - margin
            kept[k] = (xy[can_peak], xz[can_peak])
            gram[k] = (my @ my, my @ mz, mz @ mz, np.linalg.norm(y[i]))
    starts = np.cumsum([0] + [len(xy) for xy, _ in kept[:-1]])
    return (np.concatenate([xy for xy, _ in kept]), np.concatenate([xz for _, xz in kept]),
            starts, gram)


def fit_z_gain_to_waveforms(
    frame: ModalFrame,
    drive_y: Sequence[ArrayLike],
    drive_z: Sequence[ArrayLike],
    frame_acc: Sequence[ArrayLike],
    fs_hz: float,
    bounds: tuple[float, float] = Z_GAIN_BOUNDS,
) -> float:
    """The vertical drive ``κ`` whose modelled frame waveforms match the frame IMU's best
    (docs/method.md §3).

    For each recording, the modelled frame signal ``G·(a_Y + κ·a_Z)`` of its drives (zero-padded
    FFT, no wrap-round; mean removed) against the frame IMU's reading (median removed): the
    peak of their normalised cross-correlation over all lags (the two start at different
    times). ``κ`` maximises the mean over the recordings, a grid of :data:`Z_GAIN_STEP` then a
    bounded scalar search. Every sample counts, not only the peak the vibration index keeps:
    fitted to the trials' peaks, ``κ`` and ``−κ`` fit alike (the return move's drive is
    ``−a_Y + κ·a_Z``, which swaps the two moves' peaks), and a frame whose misfit is not a
    vertical drive (a nonlinear joint) pulls ``κ`` far off.

    ``G`` is linear, so a recording's modelled signal is ``G·a_Y + κ·G·a_Z`` and its
    cross-correlation with the reading ``xcorr_y + κ·xcorr_z``: two inverse FFTs per recording,
    then each ``κ`` of the grid and the polish costs a weighted sum and a maximum, over the few
    lags where that maximum can lie for a ``κ`` within ``bounds`` (:func:`_waveform_correlations`).

    Parameters
    ----------
    frame : ModalFrame
        The frame model ``G``.
    drive_y, drive_z, frame_acc : sequence of array_like of shape (n_samples_r,)
        Per recording: the modelled executed Y and Z accelerations and the frame IMU's Y
        reading, m/s², sampled at ``fs_hz``; the three of a recording have equal length.
    fs_hz : float
        Sampling rate, Hz.
    bounds : (lo, hi)
        The values of ``κ`` searched, ``Z_GAIN_BOUNDS[0] ≤ lo < hi ≤ Z_GAIN_BOUNDS[1]``.

    Returns
    -------
    float
        ``κ``, dimensionless.
    """
    ys, readings = _check_recordings(drive_y, frame_acc)
    zs, _ = _check_recordings(drive_z, frame_acc)
    fs = check_fs(fs_hz)
    lo, hi = (float(b) for b in bounds)
    if not Z_GAIN_BOUNDS[0] <= lo < hi <= Z_GAIN_BOUNDS[1]:
        raise ValueError(f"bounds must satisfy {Z_GAIN_BOUNDS[0]} <= lo < hi <= {Z_GAIN_BOUNDS[1]}, "
                         f"got {bounds!r}")
    xcorr_y, xcorr_z, starts, gram = _waveform_correlations(frame, ys, zs, readings, fs, (lo, hi))
    yy, yz, zz, norm_y = gram.T

    def agreement(z_gains: NDArray[np.float64]) -> NDArray[np.float64]:
        """Mean peak normalised cross-correlation per ``κ`` of ``z_gains`` (k,): the model
        signal is linear in ``κ``, so its cross-correlation is ``xcorr_y + κ·xcorr_z``."""
        z = z_gains[:, None]
        peak = np.maximum.reduceat(xcorr_y + z * xcorr_z, starts, axis=1)  # (k, R)
        norm = np.sqrt(np.maximum(yy + 2.0 * z * yz + z * z * zz, 0.0)) * norm_y
        ratio = np.divide(peak, norm, out=np.zeros_like(peak), where=norm > 0)
        return np.cumsum(ratio, axis=1)[:, -1] / len(readings)  # summed in the recordings' order

    grid = np.linspace(lo, hi, max(2, round((hi - lo) / Z_GAIN_STEP) + 1))
    values = agreement(grid)
    best = int(np.argmax(values))
    step = grid[1] - grid[0]
    near = (max(grid[0], grid[best] - step), min(grid[-1], grid[best] + step))
    found = optimize.minimize_scalar(lambda k: -float(agreement(np.array([k]))[0]), bounds=near,
                                     method="bounded", options={"xatol": Z_GAIN_XTOL})
    return float(found.x) if -found.fun >= values[best] else float(grid[best])


@dataclass(frozen=True)
class ModeDriveFit:
    """What :func:`fit_mode_drive` found (docs/method.md §9.11).

    Attributes
    ----------
    mode_drive : ndarray of shape (modes, 3)
        Per mode its gains ``(b_Y, b_Z, b_W)`` of ``a_Y``, ``a_Z`` (dimensionless) and the moment
        drive ``w`` (1/m), as :func:`steady_state_peaks` takes them.
    residual : float
        RMS of the readings' misfit by those drives over the readings' RMS, dimensionless.
    shared_residual : float
        The same of the best fit in which every mode keeps the shared drive ``a_Y + κ·a_Z``
        (a gain per mode, at the same lags): what the per-mode drives are measured against.
    shared_gains : ndarray of shape (modes,)
        That fit's gain of each mode (dimensionless, as :class:`FrameMode`'s).
    frame : ModalFrame
        The modes both fits drive: the given frame, or with ``refit_modes`` the refitted one
        (its gains the given frame's).
    """

    mode_drive: NDArray[np.float64]
    residual: float
    shared_residual: float
    shared_gains: NDArray[np.float64]
    frame: ModalFrame


@dataclass(frozen=True)
class _DriveTrial:
    """One drive of :func:`fit_mode_drive`'s recordings (a trial's repeats share it): the three
    inputs' spectra at ``n_fft`` and the readings (median removed) of its ``size``-sample
    recordings, in the recordings' order."""

    drives: NDArray[np.float64]  # (3, size): a_Y, a_Z, w
    spectra: NDArray[np.complex128]  # (3, n_fft // 2 + 1): their spectra
    freq_hz: NDArray[np.float64]
    n_fft: int
    size: int
    readings: list[NDArray[np.float64]]


def _drive_trials(ys: Sequence[NDArray[np.float64]], zs: Sequence[NDArray[np.float64]],
                  ws: Sequence[NDArray[np.float64]], readings: Sequence[NDArray[np.float64]],
                  fs: float) -> list[_DriveTrial]:
    """The recordings grouped by their drive, each group's spectra computed once."""
    trials: dict[bytes, _DriveTrial] = {}
    for y_acc, z_acc, w, reading in zip(ys, zs, ws, readings, strict=True):
        key = b"".join(np.ascontiguousarray(a).tobytes() for a in (y_acc, z_acc, w))
        if key not in trials:
            size = reading.size
            n_fft = sp_fft.next_fast_len(2 * size, real=True)
            drives = np.stack([y_acc, z_acc, w])
            trials[key] = _DriveTrial(drives, sp_fft.rfft(drives, n_fft, axis=1),
                                      sp_fft.rfftfreq(n_fft, 1.0 / fs), n_fft, size, [])
        trials[key].readings.append(reading - np.median(reading))
    return list(trials.values())


def _mode_signals(trial: _DriveTrial, frfs: Sequence[NDArray[np.complex128]]) -> NDArray[np.float64]:
    """Row ``3m + i``: mode ``m`` (its unit-gain FRF ``frfs[m]`` on ``trial``'s frequencies)
    driven by input ``i`` of ``trial`` (a_Y, a_Z, w), mean removed, shape (3·modes, size)."""
    signals = sp_fft.irfft(np.concatenate([trial.spectra * frf for frf in frfs]),
                           trial.n_fft, axis=1)[:, : trial.size]
    return signals - signals.mean(axis=1, keepdims=True)


def _lag(reading: NDArray[np.float64], model: NDArray[np.float64], n_fft: int) -> int:
    """The shift (samples) at which ``reading(t + lag)`` follows ``model(t)`` best."""
    xcorr = sp_fft.irfft(sp_fft.rfft(reading, n_fft) * np.conj(sp_fft.rfft(model, n_fft)), n_fft)
    lag = int(np.argmax(xcorr))
    return lag - n_fft if lag > n_fft // 2 else lag


def _shared_basis(n_modes: int, z_gain: float) -> NDArray[np.float64]:
    """Column ``m`` of the signals' columns (3·modes + 1 with the constant): mode ``m``'s response
    to ``a_Y + κ·a_Z``; the last, the constant."""
    basis = np.zeros((3 * n_modes + 1, n_modes + 1))
    basis[0:-1:3, :-1] = np.eye(n_modes)
    basis[1:-1:3, :-1] = z_gain * np.eye(n_modes)
    basis[-1, -1] = 1.0
    return basis


def _unit_signals(trials: Sequence[_DriveTrial], unit: Sequence[ModalFrame]
                  ) -> Iterator[tuple[_DriveTrial, NDArray[np.float64]]]:
    """Each trial with its :func:`_mode_signals` of the ``unit`` modes, each mode's FRF computed
    once per FFT length (the trials mostly share one)."""
    frfs: dict[int, list[NDArray[np.complex128]]] = {}
    for trial in trials:
        if trial.n_fft not in frfs:
            frfs[trial.n_fft] = [mode.frf(trial.freq_hz) for mode in unit]
        yield trial, _mode_signals(trial, frfs[trial.n_fft])


def _shared_lags(trials: Sequence[_DriveTrial], unit: Sequence[ModalFrame], to_shared: NDArray[np.float64],
                 gains: NDArray[np.float64]) -> list[int]:
    """Each reading's lag (in the readings' order) where the shared model correlates best with it:
    ``to_shared`` (3·modes, modes) mixes the signals into each mode's shared drive, ``gains``
    (modes,) are the modes' gains."""
    lags: list[int] = []
    for trial, signals in _unit_signals(trials, unit):
        model = gains @ (to_shared.T @ signals)
        lags += [_lag(y, model, trial.n_fft) for y in trial.readings]
    return lags


def _drive_normal_equations(trials: Sequence[_DriveTrial], unit: Sequence[ModalFrame], lags: Sequence[int]
                            ) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    """``(gram, moment, target_sq)`` of the least squares of the readings in the signals of the
    ``unit`` modes plus a constant, each reading at its ``lags`` entry (in the readings' order)."""
    n_cols = 3 * len(unit) + 1
    gram, moment, target_sq = np.zeros((n_cols, n_cols)), np.zeros(n_cols), 0.0
    index = 0
    for trial, signals in _unit_signals(trials, unit):
        for y in trial.readings:
            lag = lags[index]
            index += 1
            lo, hi = max(0, -lag), min(trial.size, trial.size - lag)
            columns, target = signals[:, lo:hi], y[lo + lag : hi + lag]  # the constant's column apart
            column_sums = columns.sum(axis=1)
            gram[:-1, :-1] += columns @ columns.T
            gram[:-1, -1] += column_sums
            gram[-1, :-1] += column_sums
            gram[-1, -1] += hi - lo
            moment[:-1] += columns @ target
            moment[-1] += target.sum()
            target_sq += float(target @ target)
    return gram, moment, target_sq


def _drive_misfit(gram: NDArray[np.float64], moment: NDArray[np.float64], target_sq: float,
                  basis: NDArray[np.float64]) -> tuple[NDArray[np.float64], float]:
    """Least squares in the columns ``basis`` (n_cols, k) of the signals: the normal equations
    (the signals of a straight stroke's ``w`` and ``a_Y`` are collinear: minimum norm), and the
    misfit's RMS over the readings'."""
    coef = np.linalg.lstsq(basis.T @ gram @ basis, basis.T @ moment, rcond=1e-12)[0]
    left = max(target_sq - float(coef @ (basis.T @ moment)), 0.0)
    return coef, math.sqrt(left / target_sq) if target_sq > 0 else 0.0


def _unit_modes(frame: ModalFrame) -> list[ModalFrame]:
    """Each mode of ``frame`` alone, at unit gain."""
    return [ModalFrame((mode,)).with_gains([1.0]) for mode in frame.modes]


def fit_mode_drive(
    frame: ModalFrame,
    drive_y: Sequence[ArrayLike],
    drive_z: Sequence[ArrayLike],
    drive_w: Sequence[ArrayLike],
    frame_acc: Sequence[ArrayLike],
    fs_hz: float,
    z_gain: float,
    *,
    refit_modes: bool = False,
) -> ModeDriveFit:
    """Each mode's own drive ``b_Y·a_Y + b_Z·a_Z + b_W·w``, fitted linearly to the frame IMU's
    waveforms (docs/method.md §9.11).

    A mode that rocks about an axis is pushed by the platform's inertia forces through a lever
    that depends on where the platform is: for a rigid rotation of the mount, ``a_Y`` and ``a_Z``
    and their moment ``w = y·a_Z − z·a_Y`` about the path's origin span its drive, with another
    mix per mode. Each recording is aligned with the frame IMU at the lag where the shared model
    ``G·(a_Y + κ·a_Z)`` of :func:`fit_z_gain_to_waveforms` correlates best with it (the two
    clocks start at different times); then the reading (median removed) is a linear function
    of the ``3·modes`` signals ``H_m·a_Y``, ``H_m·a_Z``, ``H_m·w`` (each mode of ``frame`` at unit
    gain, zero-padded FFT, mean removed, shifted by the lag) plus a constant, fitted by least
    squares over all recordings at once. The modes' frequencies and dampings stay ``frame``'s.

    Parameters
    ----------
    frame : ModalFrame
        The frame model ``G``.
    drive_y, drive_z, drive_w : sequence of array_like of shape (n_samples_r,)
        Per recording: the modelled executed ``a_Y``, ``a_Z`` (m/s²) and ``w`` (m²/s²) on the
        recording's clock.
    frame_acc : sequence of array_like of shape (n_samples_r,)
        Per recording: the frame IMU's Y reading, m/s².
    fs_hz : float
        Sampling rate, Hz.
    z_gain : float
        The shared vertical drive ``κ`` that sets the lags (:func:`fit_z_gain_to_waveforms`).
    refit_modes : bool
        First refit the modes' frequencies and dampings to the same waveforms with each mode's
        own drive (:func:`_refit_modes`; a mode that rocks is read at another frequency through
        one drive for all), then fit the drives on the refitted modes. False: ``frame``'s.

    Returns
    -------
    ModeDriveFit
    """
    fs = check_fs(fs_hz)
    trials = _drive_trials(*_drive_inputs(drive_y, drive_z, drive_w, frame_acc), fs)
    if refit_modes:
        frame = _refit_modes(trials, frame, z_gain, fs)
    n_modes = len(frame.modes)
    shared_basis = _shared_basis(n_modes, z_gain)
    gains = np.array([m.gain for m in frame.modes])
    unit = _unit_modes(frame)
    gram, moment, target_sq = _drive_normal_equations(
        trials, unit, _shared_lags(trials, unit, shared_basis[:-1, :-1], gains))
    coef, residual = _drive_misfit(gram, moment, target_sq, np.eye(3 * n_modes + 1))
    shared_coef, shared_residual = _drive_misfit(gram, moment, target_sq, shared_basis)
    return ModeDriveFit(coef[:-1].reshape(n_modes, 3), residual, shared_residual, shared_coef[:-1], frame)


def _drive_inputs(
    drive_y: Sequence[ArrayLike], drive_z: Sequence[ArrayLike], drive_w: Sequence[ArrayLike],
    frame_acc: Sequence[ArrayLike],
) -> tuple[list[NDArray[np.float64]], ...]:
    ys, readings = _check_recordings(drive_y, frame_acc)
    zs, _ = _check_recordings(drive_z, frame_acc)
    ws, _ = _check_recordings(drive_w, frame_acc)
    return ys, zs, ws, readings


@dataclass(frozen=True)
class _SpectralDriveTerms:
    """:func:`_refit_modes`' least squares in the frequency domain: products of the
    inputs' and the readings' spectra on one FFT grid, so that each trial of the modes costs a sum
    over frequencies instead of a pass over every recording."""

    freq_hz: NDArray[np.float64]  # (K,)
    inputs: NDArray[np.complex128]  # (9, K): row 3s + t, Σ_r w_k·U_s·conj(U_t) / n
    readings: NDArray[np.complex128]  # (3, K): Σ_r w_k·Y_r·e^{2πi·k·lag_r/n}·conj(U_s) / n
    energy: float  # Σ_r Σ_t y_r², m²/s⁴


def _spectral_drive_terms(trials: Sequence[_DriveTrial], lags: Sequence[int], fs: float
                          ) -> _SpectralDriveTerms:
    """The terms of :func:`_spectral_drive_misfit` (docs/method.md §9.11): the drives (m/s², m²/s²)
    and the readings (m/s²) of ``trials`` at their ``lags`` (samples, in the readings' order),
    sampled at ``fs`` Hz, every recording zero-padded to the longest one's FFT length ``n``.

    By Parseval, ``Σ_t y(t + lag)·c(t) = (1/n) Σ_k w_k Re(Y_k·conj(C_k)·e^{2πi·k·lag/n})`` for
    zero-padded signals (``w_k`` the one-sided weights), and a model signal is ``C = U_s·H_m``: the
    normal equations of :func:`_drive_normal_equations` become sums over ``k`` of these products
    times ``H_m·conj(H_m')``. They differ from the time domain's in what the windows cut (a
    recording's few lag samples at its ends, the model's response beyond its end) and in the
    mean (the zero-frequency bin left out in place of a constant): close enough to place the
    modes, which :func:`fit_mode_drive` then fits exactly."""
    n = max(trial.n_fft for trial in trials)
    freq = sp_fft.rfftfreq(n, 1.0 / fs)
    weight = np.full(freq.size, 2.0)
    weight[0] = 0.0  # the mean: left to the constant of the time-domain fit
    if n % 2 == 0:
        weight[-1] = 1.0
    shift = np.exp(2j * np.pi * np.arange(freq.size) / n)
    inputs, readings = np.zeros((3, 3, freq.size), dtype=complex), np.zeros((3, freq.size), dtype=complex)
    energy, index = 0.0, 0
    for trial in trials:
        u = trial.spectra if trial.n_fft == n else sp_fft.rfft(trial.drives, n, axis=1)
        aligned = np.zeros(freq.size, dtype=complex)
        for y in trial.readings:
            aligned += sp_fft.rfft(y, n) * shift ** lags[index]
            energy += float(y @ y)
            index += 1
        inputs += len(trial.readings) * u[:, None, :] * np.conj(u[None, :, :])
        readings += aligned * np.conj(u)
    return _SpectralDriveTerms(freq, (weight * inputs / n).reshape(9, -1), weight * readings / n, energy)


def _spectral_drive_misfit(terms: _SpectralDriveTerms, freq_hz: NDArray[np.float64],
                           damping: NDArray[np.float64]) -> float:
    """The misfit (RMS over the readings', dimensionless) of the per-mode drives' least squares
    on unit-gain modes of frequencies ``freq_hz`` (modes,), Hz, and damping ratios ``damping``
    (modes,), from :func:`_spectral_drive_terms` (docs/method.md §9.11)."""
    n_modes = freq_hz.size
    h = np.array([_modal_frf(terms.freq_hz, np.array([f]), np.array([z]), np.ones(1))
                  for f, z in zip(freq_hz, damping, strict=True)])  # (modes, K)
    pairs = (h[:, None, :] * np.conj(h[None, :, :])).reshape(n_modes * n_modes, -1)
    # gram[3m + s, 3n + t] = Re Σ_k inputs[s, t]·H_m·conj(H_n)
    gram = (terms.inputs @ pairs.T).real.reshape(3, 3, n_modes, n_modes).transpose(2, 0, 3, 1)
    gram = gram.reshape(3 * n_modes, 3 * n_modes)
    moment = (np.conj(h) @ terms.readings.T).real.reshape(3 * n_modes)  # [3m + s]
    coef = np.linalg.lstsq(gram, moment, rcond=1e-12)[0]
    left = max(terms.energy - float(coef @ moment), 0.0)
    return math.sqrt(left / terms.energy) if terms.energy > 0 else 0.0


def _refit_modes(trials: Sequence[_DriveTrial], frame: ModalFrame, z_gain: float, fs: float) -> ModalFrame:
    """``frame`` with each mode's frequency and damping refitted to the frame IMU's waveforms with
    each mode's own drive (:func:`fit_mode_drive`'s ``refit_modes``, docs/method.md §9.11):
    variable projection, the gains linear.

    :func:`identify_frame` fits the modes with one drive for all; a mode that rocks, driven
    through another mix, is then read at another frequency and damping (on the benchmark's
    rocking cell its 10.5 Hz as ≈ 10.1 Hz), and a per-mode drive fitted on those modes explains
    little more than the shared one. Here the modes' ``(log f, log ζ)`` minimise the misfit of
    the per-mode least squares (L-BFGS-B, numerical gradients; its normal equations in the
    frequency domain, :func:`_spectral_drive_terms`), from ``frame``'s, within
    :data:`MODE_REFIT_FREQ_RATIO` of its frequencies and :data:`DAMPING_BOUNDS`; each recording
    stays at the lag of ``frame``'s shared model. The returned modes carry ``frame``'s gains;
    ``frame`` itself where no step lowers the misfit.
    """
    n_modes = len(frame.modes)
    shared_basis = _shared_basis(n_modes, z_gain)
    gains = np.array([m.gain for m in frame.modes])
    lags = _shared_lags(trials, _unit_modes(frame), shared_basis[:-1, :-1], gains)
    terms = _spectral_drive_terms(trials, lags, fs)

    def with_modes(theta: NDArray[np.float64]) -> ModalFrame:
        f, zeta = np.exp(theta[0::2]), np.exp(theta[1::2])
        return ModalFrame(tuple(FrameMode(float(fm), float(z), float(g))
                                for fm, z, g in zip(f, zeta, gains, strict=True)))

    def misfit(theta: NDArray[np.float64]) -> float:
        return _spectral_drive_misfit(terms, np.exp(theta[0::2]), np.exp(theta[1::2]))

    start = np.log(frame.parameters()[:, :2]).reshape(-1)
    ratio = math.log(MODE_REFIT_FREQ_RATIO)
    bounds = [b for fm, _ in frame.parameters()[:, :2]
              for b in ((math.log(fm) - ratio, math.log(fm) + ratio), tuple(np.log(DAMPING_BOUNDS)))]
    start = np.clip(start, [lo for lo, _ in bounds], [hi for _, hi in bounds])
    start_misfit = misfit(start)
    found = optimize.minimize(misfit, start, method="L-BFGS-B", bounds=bounds,
                              options={"maxiter": MODE_REFIT_MAXITER, "ftol": MODE_REFIT_FTOL})
    return with_modes(found.x) if found.fun < start_misfit else frame
