"""Physics-informed surrogates: what the time law and the frame already say, as GP prior means.

Reference: docs/method.md §1 (jerk-limited time law, ``T = 2·(L/v_p + v_p/a_p + a_p/j + dwell)``),
§2-3 (the motion's harmonics through the frame) and §5 (the two-kernel GPR kept on top).
Selected by ``[campaign] surrogate``: ``"physics"`` (both priors; the default with the fused
acquisition, chosen by the trials-to-target benchmark), ``"cycle_time"`` (the cycle-time prior
alone, proposals by Ax) or ``"plain"`` (none: docs/method.md §5 as published).

The cycle time of a jerk-limited PPM is nearly predictable from ``(v, a, j)``, the path
length ``L`` and the dwell: :class:`CycleTimePrior` is that prediction ``T_model(x)``. With
the option on, the cycle-time GP is fitted to the *residual* ``r = T_measured − T_model(x)``
(the controller's deviation from the time law plus measurement noise), and ``T_model(x)`` is
added back wherever a cycle time is predicted: in :class:`agent.model.surrogate.TwoKernelGPR`
(proposals, polish, status, report), ``fit`` subtracts and its BoTorch model's ``posterior``
(and so ``predict`` / ``sample``) adds back, with torch operators only (its gradient in ``x``
reaches the acquisition's optimiser).

This is a GP with the deterministic prior mean ``T_model`` (no learned parameters), written
as a transformed output whose only parameters are two floats (``stroke_mm``, ``dwell_s``:
:meth:`CycleTimePrior.as_options`). Only the fused acquisition takes it (a config rule).

Vibration (``surrogate = "physics"`` only): :class:`VibrationPrior` predicts the vibration index
as the peak of the frame's steady periodic response to the commanded platform acceleration
(docs/method.md §2-3: the motion's harmonics weighted by the frame's FRF), with the frame a modal
model identified from the recordings of the trials so far (:func:`objectives.frame.identify_frame`)
and refitted before every proposal. The vibration GP learns ``log A − log φ(x)``; its constant
mean is the learned scale. ``φ`` is numpy code, so the acquisition is searched without
gradients in this mode (:func:`agent.model.acquisition.maximize`).
"""

from __future__ import annotations

import hashlib
import math
import os
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass, replace
from typing import Any, TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from adapters import Recording
from agent.ledger import describe_measurement
from agent.memo import remembered
from objectives.backbone import AmplitudeLaw, DecayWindows, fit_amplitude_law, free_decay_windows
from objectives.cell_fit import (
    ProfileFilter,
    blended_path,
    effective_path,
    executed_platform_acc,
    fit_profile_bandwidth,
    fit_profile_filter,
    fit_time_law,
    identify_y_span,
    profile_mismatch,
    synthetic_platform_acc,
    y_excursion_mm,
)
from objectives.frame import (
    DAMPING_BOUNDS,
    FrameMode,
    ModalFrame,
    fit_mode_drive,
    fit_z_gain_to_waveforms,
    identify_frame,
    steady_state_peaks,
)
from objectives.path import DoorPath
from objectives.profiles import cycle_time_ops

R = TypeVar("R")
K = TypeVar("K")

# Ours: φ is floored at this fraction of the median measured vibration before its logarithm is
# taken. The steady-state response of a modal model can cancel almost exactly at one (v, a, j);
# the real frame, with its transients, start-up and unmodelled modes, never does, and log φ
# would otherwise dive towards −∞ there and drag the GP with it.
VIBRATION_FLOOR_FRACTION = 0.05
# Ours: the sensor's noise enters φ (docs/method.md §9.9) when its RMS exceeds this fraction of the
# trials' median measured index. The benchmark's noisy cell (8× the MPU9250 datasheet's noise)
# reads 8–15 %, where the noise's bias of the index moves by 10 % between points; the datasheet's
# own noise, on every other benchmark cell, 1–2 %.
NOISE_GATE = 0.05
# Ours: the noise level is read from the rest of the first this many repeats (a property of the
# sensor, settled by then; reading every repeat again at every proposal would cost ~0.1 s at 100
# trials).
NOISE_REPEATS = 40
# Ours: a mode whose fitted damping ratio lies within this fraction of objectives.frame's lower
# bound was not told by the recordings (docs/method.md §9.10): trials that avoid the resonance
# leave it no input, and noise over that little input reads as a sharp peak (the noisy cell:
# ζ 0.002 where the frame has 0.025).
DAMPING_AT_BOUND = 0.01
# Ours: each mode gets its own drive (docs/method.md §9.11) when that explains the frame IMU's
# waveforms with a misfit below this fraction of the shared drive's, both on the modes refitted
# with it. At 8 and 20 trials of seed-0 default campaigns (seed 10 on the rocking cell): the
# rocking cell 0.66 / 0.59, the MuJoCo cells 0.90–0.93, the benchmark's other cells 0.985–1.00
# (three more gains per mode always fit a little better). 0.95 gave the MuJoCo frames the drive at
# every proposal and their optimum a little off (benchmarks/results/method_changes.md).
MODE_DRIVE_GATE = 0.9
# Ours: the modes are refitted with each mode's own drive from this many trials on (three motions
# at other (v, a, j) tell the drives' mixes apart; one trial's repeats fit any mix a little better).
MODE_REFIT_MIN_TRIALS = 3


# The threads φ may use where the caller asks for it (phi_threads): one per core, up to two.
PHI_THREADS = min(2, os.cpu_count() or 1)
_phi_threads: ContextVar[int] = ContextVar("phi_threads", default=1)


@contextmanager
def phi_threads(n: int = PHI_THREADS) -> Iterator[None]:
    """In the block (this thread only; threads it starts do not inherit it), a
    :class:`VibrationPrior` computes the row chunks of a call in up to ``n`` threads
    (:func:`objectives.frame.steady_state_peaks`' ``threads``: the same numbers). For a caller
    that has the machine to itself (a proposal's candidates), not for work already spread over
    the cores (the polish's forked half)."""
    token = _phi_threads.set(max(1, int(n)))
    try:
        yield
    finally:
        _phi_threads.reset(token)


# Ours: the measured cell replaces a configured quantity only where the two disagree by more
# than this many standard errors of the measurement AND by more than the quantity's floor
# below (what the estimators resolve: stroke and dwell from 3 trials to < 0.1 % on the
# simulated cells; the Y span to 1-3 % there, and 6 % short on the physics-engine cell, which
# runs the configured path exactly but whose platform signal carries the servos' lag and the
# frame's motion). Inside that, the config stands: a right config keeps the prior it had.
MISMATCH_SIGMAS = 3.0
MISMATCH_FLOOR = {"stroke_mm": 0.01, "dwell_s": 0.002, "y_span_mm": 0.08}  # relative, s, relative
# Ours: an executed profile's low-pass is modelled only below this bandwidth, Hz: at 50 Hz it
# takes 4 % off a 10 Hz harmonic; above, the fit sees the estimator's own bias, not a filter.
PROFILE_FILTER_MAX_HZ = 50.0
# Ours: trials whose platform signals decide between a changed lift and a changed blend.
PATH_CHOICE_TRIALS = 3
# Ours: the Y span's systematic accuracy (relative), whatever the trials' scatter: what
# objectives.cell_fit.identify_y_span reaches on door paths and straight strokes.
SPAN_ACCURACY = 0.01
# Ours: the Y span is measured on the first trials only: it is a property of the cell, and each
# trial costs a synthetic recording per pass of objectives.cell_fit.identify_y_span.
MAX_SPAN_TRIALS = 6
# Ours: frame_amplitude_law's band-pass centre grid (relative; the band is ±25 % wide) and the
# recordings whose windows it remembers (256 trials of 4 repeats, a few kB each), as many as
# sensor_noise remembers the rest's noise of (_remembered).
BAND_CENTRE_STEP = 0.01
DECAY_CACHE_SIZE = 1024
# Ours: the law's knot at the trials' amplitude is fitted to the trials (_fitted_law_knot) from
# this many trials on (two parameters and the GP's constant; below, the linear mode stands), each
# of its frequency and damping within these factors of the linear mode's, Nelder-Mead from a
# simplex 2 % in frequency and 20 % in damping wide, to 0.1 % in both, in at most 60 φ's.
LAW_KNOT_MIN_TRIALS = 5
LAW_KNOT_BOUNDS = ((0.85, 1.15), (1 / 3, 3.0))
LAW_KNOT_SIMPLEX = np.array([[0.0, 0.0], [-0.02, 0.0], [0.0, 0.2]])
LAW_KNOT_XTOL = 1e-3
LAW_KNOT_MAX_EVALUATIONS = 60


@dataclass(frozen=True)
class CellEstimate:
    """The cell the physics priors model: the configured ``[cell]``, corrected by the trials.

    Attributes
    ----------
    path : DoorPath
        The effective path (docs/method.md §1): the configured one, or reshaped to the measured
        stroke and Y span (:func:`objectives.cell_fit.effective_path`).
    dwell_s : float
        Dwell used by the priors, s.
    n_cycles : int
        Cycles per trial.
    lowpass_hz : float
        The frame sensor's bandwidth, Hz.
    configured, measured : dict
        ``stroke_mm``, ``dwell_s``, ``y_span_mm`` as configured, and as measured with their
        standard errors (``{"value", "sd"}``; empty before the trials identify them).
    mismatches : tuple of str
        One phrase per quantity where the two disagree, e.g. ``"stroke 457 mm vs 512 ± 2 mm"``.
    """

    path: DoorPath
    dwell_s: float
    n_cycles: int
    lowpass_hz: float
    configured: dict[str, float]
    measured: dict[str, dict[str, float]]
    mismatches: tuple[str, ...] = ()

    @classmethod
    def from_config(cls, cell: Any) -> CellEstimate:
        """The ``[cell]`` table as written (``path_mm``, ``blend_radius_mm``, ``dwell_s``, …)."""
        path = DoorPath(cell.path_mm, cell.blend_radius_mm)
        points = np.asarray(path.points_mm, dtype=float)
        configured = {"stroke_mm": float(path.length_mm), "dwell_s": float(cell.dwell_s),
                      "y_span_mm": float(np.ptp(points[:, 1]))}
        return cls(path, float(cell.dwell_s), int(cell.n_cycles), float(cell.frame_sensor_bandwidth_hz),
                   configured, {})

    def as_record(self) -> dict[str, Any]:
        """Plain JSON data for the state file and ``status``."""
        measured = {name: dict(value) for name, value in self.measured.items()}
        return {"configured": dict(self.configured), "measured": measured,
                "mismatches": list(self.mismatches), "path_mm": np.asarray(self.path.points_mm).tolist(),
                "blend_radius_mm": float(self.path.blend_radius_mm), "dwell_s": self.dwell_s}


def _disagrees(name: str, configured: float, value: float, sd: float) -> bool:
    floor = MISMATCH_FLOOR[name] * (1.0 if name == "dwell_s" else abs(configured))
    return abs(value - configured) > max(MISMATCH_SIGMAS * sd, floor)


def _likeliest_path(
    estimate: CellEstimate, stroke_mm: float, y_span_mm: float, dwell_s: float, X: ArrayLike,
    recordings: list[list[Recording]],
) -> DoorPath:
    """The path of the measured stroke and span whose synthetic platform signal matches the
    recordings best: the configured shape with another lift (:func:`objectives.cell_fit.
    effective_path`) or with another blend (:func:`objectives.cell_fit.blended_path`); the
    cycle times alone cannot tell them apart."""
    candidates = [effective_path(estimate.path, stroke_mm, y_span_mm)]
    blended = blended_path(estimate.path, stroke_mm, y_span_mm)
    if blended is None or not recordings:
        return candidates[0]
    candidates.append(blended)
    rows = np.asarray(X, dtype=float)
    fs = float(recordings[0][0].fs)

    def mismatch(path: DoorPath) -> float:
        measured, synthetic = [], []
        for recs, x in zip(recordings[:PATH_CHOICE_TRIALS], rows, strict=False):
            ideal = _synthetic_platform_acc(path, x, dwell_s, estimate.n_cycles, fs, estimate.lowpass_hz)
            measured += [r.robot_acc for r in recs]
            synthetic += [ideal] * len(recs)
        return profile_mismatch(measured, synthetic, fs)

    return min(candidates, key=mismatch)


# The span's synthetic recordings are made again only when its inputs change: once the first
# MAX_SPAN_TRIALS are in and the stroke and dwell stand, every proposal asks the same question.
_identify_y_span = remembered(identify_y_span)
_fit_profile_filter = remembered(fit_profile_filter)  # the first trials' recordings: fixed after them
# Likewise the ideal platform signals of the trials, which the path's shape is chosen by and the
# profile and the frame are fitted against before every proposal (~6 kB each).
SYNTHETIC_SIGNALS_KEPT = 1024
_synthetic_platform_acc = remembered(synthetic_platform_acc, SYNTHETIC_SIGNALS_KEPT)


def _fitted_to(signal: NDArray[np.float64], n_samples: int) -> NDArray[np.float64]:
    """``signal`` cut or zero-padded to ``n_samples``: the modelled motion beside a recording of
    that length (both start at rest; only magnitude spectra are compared, so an offset between
    their starts does not matter)."""
    out = np.zeros(n_samples)
    out[: min(n_samples, signal.size)] = signal[:n_samples]
    return out


def identify_cell(
    cell: Any, X: ArrayLike, cycle_time_s: ArrayLike, cycle_time_sem_s: ArrayLike,
    recordings: list[list[Recording]],
) -> CellEstimate:
    """The cell as the trials measured it (:mod:`objectives.cell_fit`), against ``[cell]``.

    The stroke and dwell come from the trials' cycle times (docs/method.md §1), the Y span from the
    platform IMU's recordings; each replaces its configured value only where they disagree
    (:data:`MISMATCH_SIGMAS`, :data:`MISMATCH_FLOOR`). Too little data (fewer than 2 trials,
    speeds too alike, no motion in the recordings) leaves the configured cell.

    Parameters
    ----------
    cell : agent.config.Cell
        The ``[cell]`` table.
    X : array_like of shape (n, 3)
        The completed trials' ``(v, a, j)``, mm/s, mm/s², mm/s³.
    cycle_time_s, cycle_time_sem_s : array_like of shape (n,)
        Their mean cycle times and standard errors, s.
    recordings : list of n lists of Recording
        Each trial's repeats.

    Returns
    -------
    CellEstimate
    """
    estimate = CellEstimate.from_config(cell)
    configured = estimate.configured
    try:
        law = fit_time_law(X, cycle_time_s, cycle_time_sem_s)
    except ValueError:
        return estimate
    measured = {"stroke_mm": {"value": law.stroke_mm, "sd": law.stroke_sd_mm},
                "dwell_s": {"value": law.dwell_s, "sd": law.dwell_sd_s}}
    use = {name: (m["value"] if _disagrees(name, configured[name], m["value"], m["sd"]) else configured[name])
           for name, m in measured.items()}
    try:
        spans = [float(np.median([y_excursion_mm(r.robot_acc, r.fs) for r in recs]))
                 for recs in recordings[:MAX_SPAN_TRIALS]]
        fs = float(recordings[0][0].fs)
        span_X = np.asarray(X, dtype=float)[:MAX_SPAN_TRIALS]
        span, _ = _identify_y_span(estimate.path, use["stroke_mm"], span_X, spans, dwell_s=use["dwell_s"],
                                   n_cycles=estimate.n_cycles, fs_hz=fs, lowpass_hz=estimate.lowpass_hz)
        ratios = np.asarray(spans) / np.median(spans)
        scatter = float(np.std(ratios, ddof=1) / math.sqrt(len(spans))) if len(spans) > 1 else 1.0
        sd = span * max(scatter, SPAN_ACCURACY)
        measured["y_span_mm"] = {"value": span, "sd": sd}
        if _disagrees("y_span_mm", configured["y_span_mm"], span, sd):
            use["y_span_mm"] = span
    except (ValueError, IndexError):
        pass
    mismatches = tuple(describe_measurement(name, configured[name], m["value"], m["sd"])
                       for name, m in measured.items()
                       if _disagrees(name, configured[name], m["value"], m["sd"]))
    path = estimate.path
    span = use.get("y_span_mm", configured["y_span_mm"])
    if use["stroke_mm"] != configured["stroke_mm"] or span != configured["y_span_mm"]:
        path = _likeliest_path(estimate, use["stroke_mm"], span, use["dwell_s"], X, recordings)
        if not math.isclose(path.blend_radius_mm, estimate.path.blend_radius_mm, rel_tol=0.1) \
                and len(path.points_mm) == len(estimate.path.points_mm):
            mismatches += (f"blend {estimate.path.blend_radius_mm:.0f} mm vs {path.blend_radius_mm:.0f} mm",)
    return CellEstimate(path, use["dwell_s"], estimate.n_cycles, estimate.lowpass_hz, configured, measured,
                        mismatches)


@dataclass(frozen=True)
class CycleTimePrior:
    """Analytic cycle time ``T_model(v, a, j)`` of the cell's PPM (docs/method.md §1).

    Parameters
    ----------
    stroke_mm : float
        Path length ``L`` (mm), the stroke of each move (``DoorPath.length_mm``).
    dwell_s : float
        Rest at each end of the path, s.

    Examples
    --------
    >>> prior = CycleTimePrior(stroke_mm=457.08, dwell_s=0.05)
    >>> round(float(prior([[2000.0, 50000.0, 2.5e6]])[0]), 4)
    0.6771
    """

    stroke_mm: float
    dwell_s: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.stroke_mm) and self.stroke_mm > 0):
            raise ValueError(f"stroke_mm must be positive and finite, got {self.stroke_mm!r}")
        if not (math.isfinite(self.dwell_s) and self.dwell_s >= 0):
            raise ValueError(f"dwell_s must be finite and >= 0, got {self.dwell_s!r}")

    def __call__(self, X: Any) -> Any:
        """``T_model`` of raw inputs.

        Parameters
        ----------
        X : array_like, ndarray or torch.Tensor of shape (..., 3)
            Rows ``(v, a, j)`` in mm/s, mm/s², mm/s³; torch tensors keep autograd.

        Returns
        -------
        Same type, shape (...)
            Cycle time, s.
        """
        if not hasattr(X, "shape"):
            X = np.asarray(X, dtype=float)
        return cycle_time_ops(self.stroke_mm, X[..., 0], X[..., 1], X[..., 2], self.dwell_s)

    def as_options(self) -> dict[str, float]:
        """Plain JSON data: ``{"stroke_mm": mm, "dwell_s": s}``."""
        return {"stroke_mm": float(self.stroke_mm), "dwell_s": float(self.dwell_s)}

    @classmethod
    def from_options(cls, options: Mapping[str, Any]) -> CycleTimePrior:
        """The inverse of :meth:`as_options`."""
        return cls(stroke_mm=float(options["stroke_mm"]), dwell_s=float(options["dwell_s"]))

    @classmethod
    def from_cell(cls, cell: Any) -> CycleTimePrior:
        """From the config's ``[cell]`` table (``path_mm``, ``blend_radius_mm``, ``dwell_s``)."""
        return cls.from_estimate(CellEstimate.from_config(cell))

    @classmethod
    def from_estimate(cls, estimate: CellEstimate) -> CycleTimePrior:
        """From the cell the trials measured (:func:`identify_cell`)."""
        return cls(stroke_mm=float(estimate.path.length_mm), dwell_s=float(estimate.dwell_s))


def cycle_time_prior_for(config: Any) -> CycleTimePrior | None:
    """The cycle-time prior a campaign config asks for: ``None`` for ``[campaign] surrogate =
    "plain"`` (``config`` is an :class:`agent.config.Config`)."""
    if config.campaign.surrogate == "plain":
        return None
    return CycleTimePrior.from_cell(config.cell)


# Ours: a fit to fewer than FULL_FIT_UNTIL trials, and then every FULL_FIT_EVERY-th, is a full
# fit: the frame's multi-start least squares (objectives.frame.identify_frame) and the model
# choice of each output with a prior (agent.model.surrogate.TwoKernelGPR). The fits in between
# start the frame's least squares from the last multi-start's frame alone and reuse its choice
# (the multi-start costs 5–8 frame fits, the choice two GP fits). From 8 trials on, the frame
# fitted so lands within 2e-9–1e-6 relative of the multi-start's φ; a frame of 3 trials can be a
# poor local fit (two coincident modes of opposite gains) that the multi-start of 5 leaves and a
# fit started from it does not (docs/method.md §9.2).
FULL_FIT_UNTIL = 8
FULL_FIT_EVERY = 4


def between_full_fits(last_full_fit: int, n_trials: int) -> bool:
    """Whether the fit to ``n_trials`` trials reuses the full fit to ``last_full_fit`` trials:
    ``FULL_FIT_UNTIL ≤ last_full_fit < n_trials < last_full_fit + FULL_FIT_EVERY``. Not at
    ``n_trials == last_full_fit``, so a campaign resumed there repeats the full fit it had: every
    fit is a function of the ledger."""
    return FULL_FIT_UNTIL <= last_full_fit < n_trials < last_full_fit + FULL_FIT_EVERY


def reused_record(record: Any, n_trials: int, name: str, form: str, read: Callable[[Any], R]) -> R | None:
    """What the fit to ``n_trials`` trials reuses of the state's record ``record`` of the last
    full fit (``{"trials": m, ...}``, or None): ``read(record)`` while :func:`between_full_fits`
    of ``m`` and ``n_trials``, else None (a full fit).

    Raises
    ------
    ValueError
        A record that is not of that form (a hand-edited state file: no ``trials``, or ``read``
        raises KeyError, TypeError or ValueError), in one line naming it (``name``, ``form``).
    """
    if not record:
        return None
    try:
        m = int(record["trials"])
        value = read(record)
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{name} is not {form} ({type(exc).__name__}: {exc})") from None
    return value if between_full_fits(m, n_trials) else None


def frame_start(last_multistart: Mapping[str, Any] | None, n_trials: int) -> ModalFrame | None:
    """The frame the fit to ``n_trials`` trials starts from (:meth:`VibrationPrior.identify`):
    that of ``last_multistart``, the state's record of the last multi-start fit (``state.cell
    ["frame_multistart"]``: ``{"trials": m, "modes": [[f_Hz, ζ, g], ...]}``), between two full
    fits (:func:`reused_record`; a malformed record is a one-line ValueError); None: multi-start."""
    return reused_record(last_multistart, n_trials, "cell.frame_multistart",
                         "{trials: int, modes: [[f_Hz, ζ, g], ...]}",
                         lambda r: ModalFrame(tuple(FrameMode(*map(float, row)) for row in r["modes"])))


def multistart_record(frame: ModalFrame, n_trials: int) -> dict[str, Any]:
    """The state's record of a multi-start frame fit to ``n_trials`` trials (:func:`frame_start`)."""
    return {"trials": n_trials, "modes": frame.parameters().tolist()}


@dataclass(frozen=True)
class VibrationPrior:
    """Predicted vibration index ``φ(v, a, j)``, m/s² (docs/method.md §2-3).

    The peak frame acceleration of the response to ``n_cycles`` cycles of the commanded platform
    Y acceleration (plus ``z_gain`` times the Z one) of the cell's door path through the modal
    ``frame``, seen through the frame sensor's low-pass
    (:func:`objectives.frame.steady_state_peaks`), floored at ``floor_m_s2``.

    Parameters
    ----------
    path : DoorPath
        The cell's path.
    dwell_s : float
        Rest at each end, s.
    frame : ModalFrame
        Identified frame (modes, damping, gains).
    floor_m_s2 : float
        Least value returned, m/s², > 0.
    n_cycles : int
        Cycles per trial (``[cell] n_cycles``).
    lowpass_hz : float
        The frame sensor's bandwidth (``[cell] frame_sensor_bandwidth_hz``), Hz: unfiltered,
        the acceleration steps at the path's blends would inflate the predicted peak.
    profile : ProfileFilter, optional
        The executed profile's filter against the ideal S-curve (a controller's set-point
        smoothing, a servo's following lag); None: the ideal S-curve.
    z_gain : float
        The vertical drive ``κ``: the frame's equivalent Y drive per unit of commanded Z
        acceleration (:func:`objectives.frame.fit_z_gain_to_waveforms`, docs/method.md §3); 0: Y alone.
    mode_drive : tuple of (b_Y, b_Z, b_W) per mode, optional
        Each mode driven by its own mix of ``a_Y``, ``a_Z`` and the moment drive ``w = y·a_Z − z·a_Y``
        (:func:`objectives.frame.fit_mode_drive`, docs/method.md §9.11), in place of the frame's
        gains and ``z_gain``; None: every mode driven by ``a_Y + z_gain·a_Z``.
    amplitude_law : AmplitudeLaw, optional
        How mode ``law_mode`` of ``frame`` changes with its amplitude (:mod:`objectives.backbone`,
        docs/method.md §9.8), integrated in time; None: every mode linear.
    law_mode : int
        The mode ``amplitude_law`` describes; without a law, the first whose ringing
        :meth:`identify` read (the one that dominates the trials' response).
    sensor_noise : tuple (float, float), optional
        ``(rms, fs_hz)``: the frame IMU's noise RMS (m/s²) at its output rate (Hz), where it
        inflates the measured index by a share that moves with ``(v, a, j)`` (docs/method.md
        §9.9): ``φ`` is then the index that sensor reads in expectation, and
        :meth:`noise_free` the frame's own peak. None: the frame's own peak.
    identified_frame : ModalFrame, optional
        The frame as :meth:`identify` identified it, before its modes were refitted to the
        waveforms (``frame``; docs/method.md §9.11): what the next fit starts from between two
        full fits (:func:`frame_start`). None: ``frame`` itself.
    """

    path: DoorPath
    dwell_s: float
    frame: ModalFrame
    floor_m_s2: float
    n_cycles: int = 4
    lowpass_hz: float = 44.8
    profile: ProfileFilter | None = None
    z_gain: float = 0.0
    amplitude_law: AmplitudeLaw | None = None
    law_mode: int = 0
    sensor_noise: tuple[float, float] | None = None
    mode_drive: tuple[tuple[float, float, float], ...] | None = None
    identified_frame: ModalFrame | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.floor_m_s2) and self.floor_m_s2 > 0):
            raise ValueError(f"floor_m_s2 must be positive and finite, got {self.floor_m_s2!r}")

    def _drive(self, modes: Sequence[int] | None = None) -> dict[str, Any]:
        """The drive arguments of :func:`objectives.frame.steady_state_peaks` (of ``modes`` only)."""
        if self.mode_drive is None:
            return {"z_gain": self.z_gain}
        rows = self.mode_drive if modes is None else [self.mode_drive[m] for m in modes]
        return {"mode_drive": np.array(rows)}

    def __call__(self, X: ArrayLike) -> NDArray[np.float64]:
        """``φ`` of raw inputs ``X`` (..., 3) in mm/s, mm/s², mm/s³ -> shape (...), m/s².

        Repeated rows are computed once (the acquisition passes the observed points with every
        candidate)."""
        rows = np.asarray(X, dtype=float)
        flat = rows.reshape(-1, 3)
        unique, inverse = np.unique(flat, axis=0, return_inverse=True)
        peaks = steady_state_peaks(self.path, unique, self.dwell_s, self.frame, n_cycles=self.n_cycles,
                                   lowpass_hz=self.lowpass_hz, profile=self.profile, **self._drive(),
                                   amplitude_law=None if self.amplitude_law is None
                                   else (self.law_mode, self.amplitude_law), noise=self.sensor_noise,
                                   threads=_phi_threads.get())
        return np.maximum(peaks, self.floor_m_s2)[inverse.reshape(-1)].reshape(rows.shape[:-1])

    def mode_drive_record(self) -> list[dict[str, float]] | None:
        """:attr:`mode_drive` as plain data (the state's ``cell``): per mode ``freq_hz`` and the
        gains ``a_Y``, ``a_Z``, ``w_per_m``; None without one."""
        if self.mode_drive is None:
            return None
        return [{"freq_hz": mode.freq_hz, "a_Y": b_y, "a_Z": b_z, "w_per_m": b_w}
                for mode, (b_y, b_z, b_w) in zip(self.frame.modes, self.mode_drive, strict=True)]

    def noise_free(self) -> VibrationPrior:
        """The frame's own peak: this prior without its sensor noise (what a decision minimises)."""
        return self if self.sensor_noise is None else replace(self, sensor_noise=None)

    def mode_amplitudes(self, X: ArrayLike) -> NDArray[np.float64]:
        """Each frame mode's amplitude over rows ``X`` (n, 3) of ``(v, a, j)`` (mm/s, mm/s², mm/s³):
        the median over them of that mode's own peak response (linear, as :meth:`__call__`
        without a law; docs/method.md §9.8, which mode's ringing is read), shape (modes,), m/s²."""
        return np.array([np.median(steady_state_peaks(self.path, X, self.dwell_s, ModalFrame((mode,)),
                                                      n_cycles=self.n_cycles, lowpass_hz=self.lowpass_hz,
                                                      profile=self.profile, **self._drive([m])))
                         for m, mode in enumerate(self.frame.modes)])

    @classmethod
    def identify(
        cls, cell: CellEstimate, recordings: list[list[Recording]], X: ArrayLike, vibrations: ArrayLike,
        start_frame: ModalFrame | None = None,
    ) -> VibrationPrior:
        """Identify the executed profile's low-pass, the frame and the vertical drive from the trials.

        ``cell`` is the modelled cell (:func:`identify_cell`, or :meth:`CellEstimate.from_config`
        of the config's ``[cell]``); ``recordings`` each trial's repeats and ``X`` (n, 3) its
        ``(v, a, j)``; ``vibrations`` the trials' measured vibration indices (m/s²), whose
        median sets the floor (:data:`VIBRATION_FLOOR_FRACTION`).

        1. The executed profile's filter from the platform signals of the first
           :data:`MAX_SPAN_TRIALS` trials against the ideal S-curve: its bandwidth
           (:func:`objectives.cell_fit.fit_profile_bandwidth`) says whether there is one (below
           :data:`PROFILE_FILTER_MAX_HZ`), then its shape is fitted
           (:func:`objectives.cell_fit.fit_profile_filter`).
        2. The frame from every repeat's frame IMU against its trial's modelled executed motion
           (:func:`objectives.cell_fit.executed_platform_acc`; :func:`objectives.frame.
           identify_frame` with ``input_sees_frame=False``): ``φ`` drives the frame with that
           motion, so whatever the model of the motion misses (a robot whose executed motion
           is not the S-curve near the modes, docs/method.md §9.2) goes into the frame that
           ``φ`` uses, not into a frame that ``φ`` then drives with the wrong motion.
           Multi-started, or from ``start_frame`` alone when given (between two full fits:
           :func:`frame_start`).
        3. The vertical drive ``κ``: the value whose modelled frame waveforms ``G·(a_Y + κ·a_Z)``
           of the executed motion match every repeat's frame IMU best
           (:func:`objectives.frame.fit_z_gain_to_waveforms`, docs/method.md §3); then the modes'
           frequencies and dampings refitted to the same waveforms with each mode's own drive of
           ``a_Y``, ``a_Z`` and the moment ``w`` (a mode that rocks is read at another frequency
           through one drive for all: :func:`objectives.frame.fit_mode_drive`'s ``refit_modes``,
           docs/method.md §9.11), and on those modes each mode's own drive
           (:func:`objectives.frame.fit_mode_drive`), kept when its waveform misfit is below
           :data:`MODE_DRIVE_GATE` of the shared drive's on the same modes; otherwise those modes
           keep the shared drive, each with its gain from the same least squares. Both from
           :data:`MODE_REFIT_MIN_TRIALS` trials on; before, the frame as identified.
        4. Whether the mode that dominates the trials' response (the largest median over the
           trials of its own peak response to them, its *amplitude*: :meth:`mode_amplitudes`;
           not always the highest resonance ``|g|/2ζ``, since a heavily damped low mode may
           outweigh a sharp high one), else the main mode (that highest resonance), changes with
           its amplitude: the law of its free ringing (:func:`frame_amplitude_law`) with a knot
           at that amplitude that carries the linear mode, through the gate
           (:attr:`objectives.backbone.AmplitudeLaw.significant`). A law that passes has that
           knot's frequency and damping fitted to the trials from :data:`LAW_KNOT_MIN_TRIALS` on
           (:func:`_fitted_law_knot`), and the mode is integrated in time (docs/method.md §9.8),
           driven by the shared drive (the per-mode drive is not modelled with a law).
        """
        flat = [r for recs in recordings for r in recs]
        if not flat:
            raise ValueError("the vibration prior needs the recordings of at least one trial")
        rates = {float(r.fs) for r in flat}
        if len(rates) != 1:
            raise ValueError(f"the recordings mix sampling rates {sorted(rates)} Hz")
        fs = rates.pop()
        trials = np.asarray(X, dtype=float)[: len(recordings)]
        measured_vib = np.asarray(vibrations, dtype=float)[: len(recordings)]
        ideal = [_synthetic_platform_acc(cell.path, x, cell.dwell_s, cell.n_cycles, fs, cell.lowpass_hz)
                 for x in trials]
        first = list(zip(recordings[:MAX_SPAN_TRIALS], ideal, strict=False))
        measured = [r.robot_acc for recs, _ in first for r in recs]
        commanded = [signal for recs, signal in first for _ in recs]
        bandwidth = fit_profile_bandwidth(measured, commanded, fs)
        profile = (_fit_profile_filter(measured, commanded, fs) if bandwidth < PROFILE_FILTER_MAX_HZ
                   else None)
        # per repeat: the modelled Y, Z and moment drive of the executed motion, the frame IMU
        executed, vertical, moment, frame_acc = [], [], [], []
        for x, recs, signal in zip(trials, recordings, ideal, strict=False):
            motion = executed_platform_acc(signal, fs, profile)
            lift, lever = (executed_platform_acc(_synthetic_platform_acc(
                cell.path, x, cell.dwell_s, cell.n_cycles, fs, cell.lowpass_hz, axis), fs, profile)
                for axis in ("z", "w"))
            for r in recs:
                executed.append(_fitted_to(motion, r.frame_acc.size))
                vertical.append(_fitted_to(lift, r.frame_acc.size))
                moment.append(_fitted_to(lever, r.frame_acc.size))
                frame_acc.append(r.frame_acc)
        frame = identify_frame(executed, frame_acc, fs, input_sees_frame=False, start=start_frame)
        frame = _ringing_damped(frame, recordings, executed, frame_acc, fs)
        floor = VIBRATION_FLOOR_FRACTION * float(np.median(np.asarray(vibrations, dtype=float)))
        z_gain = fit_z_gain_to_waveforms(frame, executed, vertical, frame_acc, fs)
        noise = sensor_noise(flat[:NOISE_REPEATS], fs, measured_vib)
        identified = cls(cell.path, cell.dwell_s, frame, floor, cell.n_cycles, cell.lowpass_hz, profile,
                         z_gain, sensor_noise=noise, identified_frame=frame)
        linear = identified
        if len(recordings) >= MODE_REFIT_MIN_TRIALS:
            drives = (executed, vertical, moment, frame_acc, fs, z_gain)
            per_mode = fit_mode_drive(frame, *drives, refit_modes=True)
            mode_drive = (tuple(tuple(float(b) for b in row) for row in per_mode.mode_drive)
                          if per_mode.residual < MODE_DRIVE_GATE * per_mode.shared_residual else None)
            linear = replace(identified, frame=per_mode.frame.with_gains(per_mode.shared_gains),
                             mode_drive=mode_drive)
        amplitudes = identified.mode_amplitudes(trials)
        modes = tuple(dict.fromkeys((int(np.argmax(amplitudes)), frame.main_mode)))
        return _with_amplitude_law(linear, identified, modes, amplitudes, recordings, trials, measured_vib)


def _ringing_damped(frame: ModalFrame, recordings: list[list[Recording]], executed: list[NDArray[np.float64]],
                    frame_acc: list[NDArray[np.float64]], fs_hz: float) -> ModalFrame:
    """``frame`` refitted with the damping of each mode that its fit left at the lower bound held at
    what the mode's free ringing shows (docs/method.md §9.10): the ringing's law
    (:func:`frame_amplitude_law`) at its loudest knot, where the sensor's noise slows the
    envelope's decay least; ``frame`` itself when no mode sits there or its ringing is too
    little to read. ``executed`` and ``frame_acc`` are the frame fit's own signals, per repeat."""
    held = {}
    for k, mode in enumerate(frame.modes):
        if mode.damping > DAMPING_BOUNDS[0] * (1.0 + DAMPING_AT_BOUND):
            continue
        law = frame_amplitude_law(mode, recordings)
        if law is not None:
            held[k] = law.damping[-1]
    if not held:
        return frame
    return identify_frame(executed, frame_acc, fs_hz, input_sees_frame=False, start=frame, held_damping=held)


def _with_amplitude_law(
    linear: VibrationPrior, identified: VibrationPrior, modes: tuple[int, ...],
    amplitudes: NDArray[np.float64], recordings: list[list[Recording]], X: NDArray[np.float64],
    vibrations: NDArray[np.float64],
) -> VibrationPrior:
    """``identified`` (the frame as identified, the shared drive) with the amplitude law of the
    first of ``modes`` whose ringing passes the gate (step 4 of :meth:`VibrationPrior.identify`,
    docs/method.md §9.8), anchored at that mode's amplitude ``amplitudes[mode]`` (m/s²) and, from
    :data:`LAW_KNOT_MIN_TRIALS` trials on, with that knot fitted to the trials ``X`` (n, 3) and
    their ``vibrations`` (n,), m/s²; ``linear`` (the modes refitted to the waveforms, step 3)
    with its ``law_mode`` the first of ``modes`` when none passes."""
    linear = replace(linear, law_mode=modes[0])
    for mode in modes:
        candidate, amplitude = identified.frame.modes[mode], float(amplitudes[mode])
        law = frame_amplitude_law(candidate, recordings)
        if law is None:
            continue
        anchored_law = law.anchored(amplitude, candidate.freq_hz, candidate.damping)
        if not anchored_law.significant:
            continue
        anchored = replace(identified, amplitude_law=anchored_law, law_mode=mode)
        if len(anchored_law.freq_hz) == len(law.freq_hz) or len(recordings) < LAW_KNOT_MIN_TRIALS:
            return anchored
        return _fitted_law_knot(anchored, law, amplitude, candidate, X, vibrations)
    return linear


def _fitted_law_knot(prior: VibrationPrior, ringing: AmplitudeLaw, amplitude_m_s2: float, linear: FrameMode,
                     X: NDArray[np.float64], vibrations: NDArray[np.float64]) -> VibrationPrior:
    """``prior`` with its law's knot at the trials' amplitude (frequency, damping) fitted to the
    trials: the pair whose φ explains their measured vibration best up to a constant factor (least
    variance of ``log A − log φ`` over the trials, what the vibration GP then has to learn;
    docs/method.md §9.8). The ringing never reaches that amplitude, and the linear mode it starts
    from is the trials' average, not the mode at their amplitude. Nelder-Mead in the logarithms
    of both, from the ``linear`` mode, within :data:`LAW_KNOT_BOUNDS` of it. ``X`` (n, 3): the
    trials' ``(v, a, j)``, mm/s, mm/s², mm/s³; ``vibrations`` (n,): their measured indices, m/s²;
    ``amplitude_m_s2``: the knot's amplitude."""
    from scipy import optimize

    log_vib = np.log(vibrations)

    def with_knot(theta: NDArray[np.float64]) -> VibrationPrior:
        law = ringing.anchored(amplitude_m_s2, linear.freq_hz * math.exp(theta[0]),
                               linear.damping * math.exp(theta[1]))
        return replace(prior, amplitude_law=law)

    def spread(theta: NDArray[np.float64]) -> float:
        return float(np.var(log_vib - np.log(with_knot(theta)(X))))

    bounds = [tuple(math.log(b) for b in bound) for bound in LAW_KNOT_BOUNDS]
    fit = optimize.minimize(spread, np.zeros(2), method="Nelder-Mead", bounds=bounds,
                            options={"initial_simplex": LAW_KNOT_SIMPLEX, "xatol": LAW_KNOT_XTOL,
                                     "fatol": 1e-9, "maxfev": LAW_KNOT_MAX_EVALUATIONS})
    return with_knot(fit.x)  # the simplex holds the start: never a worse spread than the linear mode's


def sensor_noise(recordings: Sequence[Recording], fs_hz: float, vibrations: ArrayLike
                 ) -> tuple[float, float] | None:
    """The frame IMU's noise as :class:`VibrationPrior` takes it, ``(rms, fs_hz)``, when it is
    large enough to move the measured index (docs/method.md §9.9): the median over the repeats
    of the noise RMS at rest before the motion (:func:`objectives.features.rest_noise_rms`),
    kept above :data:`NOISE_GATE` of the trials' median measured vibration ``vibrations``
    (m/s²); None below it or without a rest to read."""
    from objectives.features import rest_noise_rms

    def level(r: Recording) -> float | None:  # remembered by the recording's content
        return _remembered(_REST_NOISE, _recording_key(r),
                           lambda: rest_noise_rms(r.robot_acc, r.frame_acc, r.fs))

    levels = [found for r in recordings if (found := level(r)) is not None]
    if not levels:
        return None
    rms = float(np.median(levels))
    typical = float(np.median(np.asarray(vibrations, dtype=float)))
    return (rms, float(fs_hz)) if rms > NOISE_GATE * typical else None


def frame_amplitude_law(mode: FrameMode, recordings: list[list[Recording]]) -> AmplitudeLaw | None:
    """How a frame mode changes with its amplitude, from the free ringing after every repeat of
    ``recordings`` (one list per trial): :func:`objectives.backbone.fit_amplitude_law`; None with
    too little ringing to tell (docs/method.md §9.8).

    The band-pass is centred on the mode's frequency rounded to a :data:`BAND_CENTRE_STEP` grid,
    and each recording's windows are remembered by its content and that centre: the identified
    mode moves by less than the step between proposals, so each is computed about once."""
    step = math.log1p(BAND_CENTRE_STEP)
    centre = math.exp(step * round(math.log(mode.freq_hz) / step))
    windows = []
    for r in (r for recs in recordings for r in recs):
        windows.append(_remembered(_DECAY_WINDOWS, (_recording_key(r), centre),
                                   lambda r=r: free_decay_windows(r.frame_acc, r.robot_acc, r.fs, centre)))
    return fit_amplitude_law(windows)


def _remembered(cache: dict[K, R], key: K, compute: Callable[[], R]) -> R:
    """``cache[key]``, computed and kept on first use while the cache holds fewer than
    :data:`DECAY_CACHE_SIZE` entries (computed afresh beyond)."""
    if key in cache:
        return cache[key]
    value = compute()
    if len(cache) < DECAY_CACHE_SIZE:
        cache[key] = value
    return value


def _recording_key(r: Recording) -> tuple[bytes, float]:
    """A recording's content: a digest of both signals, and its rate."""
    digest = hashlib.blake2b(r.frame_acc.tobytes() + b"|" + r.robot_acc.tobytes(), digest_size=16).digest()
    return digest, float(r.fs)


_DECAY_WINDOWS: dict[tuple[tuple[bytes, float], float], DecayWindows] = {}
_REST_NOISE: dict[tuple[bytes, float], float | None] = {}
