"""The simulated cell: Delta robot on the door path, a modal frame, two MPU9250-like IMUs.

The chain of one repeat, all on a fine internal clock (``internal_fs_hz``, default 1 kHz, the
MPU9250's internal accelerometer rate), never a Python loop over time:

1. **Robot** (docs/method.md §1). The platform follows the door path P0–P3 with the jerk-limited
   time law of :mod:`objectives.path`, ``n_cycles`` times go/dwell/return/dwell, after a
   random lead-in at rest; afterwards it rests again. Its Cartesian acceleration ``a_p(t)``
   (m/s², shape (n, 3)) is sampled analytically.
2. **Frame** (docs/method.md §3, eq. 14). A sum of lightly damped modes driven by the reaction
   force of the moving mass along Y, plus a weaker coupling from Z::

       u(t)      = a_p,y(t) + c_z · a_p,z(t)                     (m/s²)
       G_i(s)    = −g_i · s² / (s² + 2 ζ_i ω_i s + ω_i²)          (dimensionless)
       a_frame   = Σ_i G_i · u                                    (m/s²)

   ``g_i`` is the modal gain (≈ moving mass / modal mass): the frame acceleration per
   platform acceleration well above the mode, ``g_i/(2ζ_i)`` at resonance. Each mode is
   discretised exactly for a piecewise-linear input (first-order hold,
   :func:`scipy.signal.cont2discrete`; the platform acceleration *is* piecewise linear
   between jerk switches) and run with :func:`scipy.signal.lfilter`.
3. **IMUs** (docs/method.md §4). The platform sensor reads ``a_p,y + s·a_frame`` (the robot hangs
   from the frame, ``s = platform_sees_frame``), the frame sensor reads ``a_frame``; Y is
   horizontal, so gravity (on Z) does not enter. Each sensor adds its bias and white noise
   (datasheet density), clips at its range in the ADC (before the filter, as the chip does:
   clipping makes the spurious harmonics the paper saw), applies its digital low-pass (a
   2nd-order Butterworth at the datasheet's −3 dB bandwidth; its 5 ms group delay matches
   the datasheet's 4.9 ms), is read at ``fs_hz`` (200 Hz) on its own clock, and quantises to
   16 bits (``range/32768`` per LSB).

4. **Beyond the ideal cell** (:mod:`adapters.sim_effects`, all off by default): the
   executed path, blend and dwell may differ from ``[cell]`` (``executed``), the executed
   profile may be smoothed and lag behind the S-curve (set-point FIR, servo loop), modes may
   rock about an axis (driven through Z and seen off-centre: ``pivot_mm``, ``frame.sensor_mm``)
   or be nonlinear (amplitude-dependent stiffness and damping, integrated in time instead of
   ``lfilter``), and repeats may be hit by outliers (a knock on the frame, a sensor gain
   error). Steps 1–2 above are then::

       p(t), a_p(t)  = H_profile · (door path with the executed time law)   (mm, m/s²)
       u_i(t)        = φ_Y,i(p)·a_p,y + (φ_Z,i(p) + c_z)·a_p,z
       ẍ_i           = G_i · u_i          (linear)  or  RK4 of the nonlinear mode
       a_frame       = Σ_i φ_Y,i(r_s)·ẍ_i (frame sensor),  Σ_i φ_Y,i(p)·ẍ_i (at the platform)

Randomness (reproducible, documented in :meth:`SimulatedCell.trial_seed_sequence`): one
``numpy.random.SeedSequence`` per trial from ``(seed, trial index, float bits of v, a, j)``,
spawned once per repeat. Each repeat draws its lead-in, the clock offset between the two
sensors, a relative shift of every frame frequency (same for all modes: temperature,
payload), a small bias drift and the noise. The sensors' initial biases are properties of
the rig: drawn once from ``(seed, RIG_STREAM)``. A fresh cell with the same seed and the same
sequence of calls returns identical recordings. Outliers draw from a child of the repeat's
seed sequence, so switching them on leaves every other draw unchanged.

:meth:`SimulatedCell.true_features` runs the same physics (executed motion, profile filters,
rocking and nonlinear modes included) with every random and sensor artefact off (no noise,
bias, clipping, quantisation, jitter, outliers; lead-in 0) and returns the ground truth
``(cycle time, vibration)`` the benchmarks score against.

Examples
--------
>>> from adapters import MotionParams
>>> cell = SimulatedCell(seed=0)
>>> recs = cell.run_trial(MotionParams(2000.0, 50000.0, 2.5e6), repeats=4)   # Case B
>>> len(recs), recs[0].fs, recs[0].n_cycles
(4, 200.0, 4)
"""

from __future__ import annotations

import math
import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field, ValidationError
from scipy import signal as sps

from adapters.contract import MotionParams, Recording
from adapters.mpu9250 import STANDARD_GRAVITY, ImuOptions, read_axis
from adapters.sim_effects import (
    ExecutedOptions,
    OutlierOptions,
    apply_profile,
    draw_outlier,
    knock,
    nonlinear_mode_acc,
    profile_filters,
    rocking_shape,
)
from objectives.path import (
    DEFAULT_BLEND_RADIUS_MM,
    DEFAULT_DWELL_S,
    PAPER_PATH_MM,
    DoorPath,
    PickPlaceCycle,
    pick_place_cycle,
)

# Ours: a fixed stream tag for the rig's constant properties (sensor biases), so they never
# collide with a trial's stream (trial streams start with the trial index, >= 0, then params).
RIG_STREAM = 0x51F0_C0DE
# Ours: rest simulated before t = 0 and after the window, s, so the sensors' clock offset
# and the interpolation never read outside the simulated span.
_PAD_S = 0.05

_Strict = ConfigDict(extra="forbid", strict=True, frozen=True)


# --------------------------------------------------------------------------- options


class ModeOptions(BaseModel):
    """One frame mode (docs/method.md §3).

    Attributes
    ----------
    freq_hz : float
        Natural frequency, Hz.
    damping : float
        Damping ratio ζ, in (0, 1).
    gain : float
        Modal gain ``g`` (≈ moving mass / modal mass): frame acceleration per platform
        acceleration above the mode; ``g/(2ζ)`` at resonance. Dimensionless, >= 0.
    pivot_mm : (y, z) or None
        Rocking axis (parallel to X) of the mode in the robot base frame, mm, ``z != 0``;
        None: a translational mode (:func:`adapters.sim_effects.rocking_shape`).
    stiffness_ratio : float
        Large- over small-amplitude stiffness ``ρ`` (< 1 softens), in [0.25, 4]; 1: linear.
    damping_growth : float
        Damping ratio added at ``ref_amplitude_m_s2``, growing with amplitude, >= 0.
    ref_amplitude_m_s2 : float
        Mode acceleration amplitude at which the stiffness has changed half-way, m/s², > 0.
    """

    model_config = _Strict
    freq_hz: float = Field(gt=0)
    damping: float = Field(gt=0, lt=1)
    gain: float = Field(ge=0)
    pivot_mm: list[float] | None = Field(None, min_length=2, max_length=2)
    stiffness_ratio: float = Field(1.0, ge=0.25, le=4.0)
    damping_growth: float = Field(0.0, ge=0, le=1.0)
    ref_amplitude_m_s2: float = Field(1.0, gt=0)

    @property
    def nonlinear(self) -> bool:
        """Whether the mode needs time integration (not ``lfilter``)."""
        return self.stiffness_ratio != 1.0 or self.damping_growth != 0.0


# Paper: main mode at 7.6 Hz (measured FRF, Fig. 15). Paper + physics: ζ = 0.02 leaves
# exp(−ζωt) = 15 % of the amplitude 2 s and 6 % 3 s after the stop ("rings ≈ 3 s").
# Tuned by us: gain 0.01 (a ~3 kg platform on a ~300 kg modal mass) gives 0.6–6 m/s² of frame
# vibration over the docs/method.md §8 grid and a 3× spread at equal cycle time (paper: up to 2×).
# Ours: a weaker second (bending) mode at 21 Hz, ζ = 0.03, 40 % of the gain: 1/3.3 of the
# main peak in the FRF, above every harmonic that matters for cycles of 0.5–1.2 s.
DEFAULT_MODES: tuple[dict[str, float], ...] = (
    {"freq_hz": 7.6, "damping": 0.02, "gain": 0.01},
    {"freq_hz": 21.0, "damping": 0.03, "gain": 0.004},
)


class FrameOptions(BaseModel):
    """The frame: its modes, the Z coupling and the repeat-to-repeat frequency drift.

    Attributes
    ----------
    modes : list of ModeOptions
        At least one mode; default the paper's 7.6 Hz mode and a weaker 21 Hz mode.
    z_coupling : float
        ``c_z``: weight of the platform's Z acceleration in the drive, relative to Y, >= 0.
        Ours: 0.1 (the lift/lower force mostly loads the frame vertically, not in Y bending).
    frequency_jitter : float
        Every repeat scales all frame frequencies by ``1 + ε``, ``ε ~ U(−x, x)``; >= 0.
        Ours: 0.005 (± 0.5 %, a few kelvin of temperature or a payload change).
    sensor_mm : (y, z)
        Frame sensor position in the robot base frame, mm; matters for rocking modes only.
        Default: at the robot mount (the origin).
    """

    model_config = _Strict
    modes: list[ModeOptions] = Field(
        default_factory=lambda: [ModeOptions(**m) for m in DEFAULT_MODES], min_length=1
    )
    z_coupling: float = Field(0.1, ge=0)
    frequency_jitter: float = Field(0.005, ge=0, lt=0.5)
    sensor_mm: list[float] = Field(default_factory=lambda: [0.0, 0.0], min_length=2, max_length=2)


class SimOptions(BaseModel):
    """``[adapter.options]`` of ``kind = "simulated"``; every key has the paper's default.

    Attributes
    ----------
    fs_hz : float
        Output rate of both IMUs, Hz (paper: 200).
    internal_fs_hz : float
        Simulation clock, Hz, >= 1000 and >= 5·fs_hz (MPU9250 internal rate: 1000).
    lead_in_s : [lo, hi]
        Rest before the motion starts, drawn uniformly per repeat, s. Ours: [0.3, 0.8].
    ringing_s : float
        Rest recorded after the motion ends, s (paper: the frame rings ≈ 3 s more).
    min_window_s : float
        Shortest window, s (paper: 6). The window is
        ``max(min_window_s, lead_in_s[1] + n_cycles·T + ringing_s)``, the same for all
        repeats of a trial.
    clock_offset_ms : float
        Largest offset of the frame sensor's clock against the platform sensor's, drawn
        uniformly in ±clock_offset_ms per repeat, ms. Ours: 5 (two USB-UART streams).
    platform_sees_frame : float
        Share of the frame's acceleration the platform sensor also reads (the robot hangs
        from the frame), >= 0. Physics: 1.
    seed : int or None
        Overrides ``[campaign].seed`` for the simulator, >= 0.
    platform_imu, frame_imu : ImuOptions
        The two sensors.
    frame : FrameOptions
        Modes, Z coupling, frequency drift and the frame sensor's position.
    executed : ExecutedOptions
        The motion the robot really runs (path, blend, dwell, set-point filter, servo lag);
        default: ``[cell]`` with the ideal S-curve.
    outliers : OutlierOptions
        Repeat-level artefacts; default none.
    """

    model_config = _Strict
    fs_hz: float = Field(200.0, gt=0)
    internal_fs_hz: float = Field(1000.0, ge=1000)
    lead_in_s: list[float] = Field(default_factory=lambda: [0.3, 0.8], min_length=2, max_length=2)
    ringing_s: float = Field(3.0, ge=0)
    min_window_s: float = Field(6.0, ge=0)
    clock_offset_ms: float = Field(5.0, ge=0, le=_PAD_S * 1000)
    platform_sees_frame: float = Field(1.0, ge=0)
    seed: int | None = Field(None, ge=0)
    platform_imu: ImuOptions = Field(default_factory=ImuOptions)
    frame_imu: ImuOptions = Field(default_factory=ImuOptions)
    frame: FrameOptions = Field(default_factory=FrameOptions)
    executed: ExecutedOptions = Field(default_factory=ExecutedOptions)
    outliers: OutlierOptions = Field(default_factory=OutlierOptions)


_PREFIX = "adapter.options"


def _describe(error: Mapping[str, Any]) -> str:
    """One pydantic error as ``"<key>: must …, got <value>"``."""
    loc = _PREFIX
    for part in error["loc"]:
        loc += f"[{part}]" if isinstance(part, int) else f".{part}"
    ctx, kind = error.get("ctx") or {}, error["type"]
    bounds = {"greater_than": ("gt", ">"), "greater_than_equal": ("ge", ">="),
              "less_than": ("lt", "<"), "less_than_equal": ("le", "<=")}
    if kind in bounds:
        key, op = bounds[kind]
        text = f"must be {op} {ctx[key]}"
    elif kind == "extra_forbidden":
        return f"{loc}: unknown key"
    elif kind == "missing":
        return f"{loc}: required key is missing"
    elif kind == "literal_error":
        text = f"must be one of {ctx['expected']}"
    elif kind in ("too_short", "too_long"):
        text = f"must hold {ctx.get('min_length', ctx.get('max_length'))} values"
    else:
        text = str(error["msg"]).replace("Input should be", "must be")
    return f"{loc}: {text}, got {error['input']!r}"


def parse_options(options: Mapping[str, Any] | None) -> SimOptions:
    """Validate ``[adapter.options]`` of the simulated cell.

    Parameters
    ----------
    options : mapping or None
        Plain data from TOML (nested tables, ``[[frame.modes]]`` arrays); None or ``{}`` gives
        the paper's cell.

    Returns
    -------
    SimOptions

    Raises
    ------
    ValueError
        One line naming the first bad key, e.g.
        ``adapter.options.frame.modes[1].damping: must be > 0, got -0.1``.
    """
    if options is not None and not isinstance(options, Mapping):
        raise ValueError(f"{_PREFIX}: must be a table, got {options!r}")
    try:
        opts = SimOptions.model_validate(dict(options or {}))
    except ValidationError as exc:
        errors = exc.errors()
        more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
        raise ValueError(_describe(errors[0]) + more) from None
    lo, hi = opts.lead_in_s
    if not (0 <= lo <= hi and math.isfinite(hi)):
        raise ValueError(f"{_PREFIX}.lead_in_s: must be [lo, hi] with 0 <= lo <= hi, got {opts.lead_in_s!r}")
    if opts.internal_fs_hz < 5 * opts.fs_hz:
        raise ValueError(f"{_PREFIX}.internal_fs_hz: must be >= 5·fs_hz = {5 * opts.fs_hz}, "
                         f"got {opts.internal_fs_hz!r}")
    nyquist = opts.internal_fs_hz / 2
    for name in ("platform_imu", "frame_imu"):
        dlpf = getattr(opts, name).dlpf_hz
        if dlpf >= nyquist:
            raise ValueError(f"{_PREFIX}.{name}.dlpf_hz: must be < internal_fs_hz/2 = {nyquist}, "
                             f"got {dlpf!r}")
    for k, mode in enumerate(opts.frame.modes):
        if mode.freq_hz * (1 + opts.frame.frequency_jitter) >= nyquist / 2:
            raise ValueError(f"{_PREFIX}.frame.modes[{k}].freq_hz: must be < internal_fs_hz/4 = "
                             f"{nyquist / 2}, got {mode.freq_hz!r}")
        if mode.pivot_mm is not None and mode.pivot_mm[1] == 0:
            raise ValueError(f"{_PREFIX}.frame.modes[{k}].pivot_mm: the axis must not be at the "
                             f"mount's height (z != 0), got {mode.pivot_mm!r}")
    return opts


# --------------------------------------------------------------------------- physics


class TrueSignals(NamedTuple):
    """Noise-free signals on the internal clock; every array has shape (n,)."""

    t_s: NDArray[np.float64]  # s, from the motion start
    platform_acc: NDArray[np.float64]  # m/s², platform Y as the robot moves it (no frame)
    frame_acc: NDArray[np.float64]  # m/s², frame Y after the frame sensor's low-pass


class _Motion(NamedTuple):
    """The executed platform motion on a time grid; both arrays have shape (n, 3)."""

    pos_mm: NDArray[np.float64]  # mm, robot base frame
    acc_m_s2: NDArray[np.float64]  # m/s²


@dataclass(frozen=True)
class _Draw:
    """The random quantities of one repeat, drawn by :func:`draw_repeat`."""

    lead_in_s: float
    clock_offset_s: float
    freq_scale: float
    bias_m_s2: tuple[float, float]  # platform, frame


def rig_biases_m_s2(seed: int, imus: Sequence[ImuOptions]) -> tuple[float, ...]:
    """The sensors' initial biases, m/s², uniform in ±``bias_mg``: properties of the rig, drawn
    once from ``(seed, RIG_STREAM)``."""
    rig = np.random.default_rng(np.random.SeedSequence([seed, RIG_STREAM]))
    return tuple(float(rig.uniform(-1.0, 1.0) * imu.bias_mg * 1e-3 * STANDARD_GRAVITY) for imu in imus)


def draw_repeat(options: Any, rig_bias_m_s2: Sequence[float], rng: np.random.Generator) -> _Draw:
    """One repeat's lead-in (s), sensor clock offset (s), frame frequency scale and sensor biases
    (m/s², the rig's plus a drift), in this order from ``rng``; ``options`` has ``lead_in_s``,
    ``clock_offset_ms``, ``frame.frequency_jitter``, ``platform_imu`` and ``frame_imu`` (the
    simulated and the MuJoCo cell's options alike)."""
    lead = float(rng.uniform(*options.lead_in_s))
    offset = float(rng.uniform(-1.0, 1.0) * options.clock_offset_ms * 1e-3)
    scale = 1.0 + float(rng.uniform(-1.0, 1.0) * options.frame.frequency_jitter)
    drift = rng.standard_normal(2) * 1e-3 * STANDARD_GRAVITY
    imus = (options.platform_imu, options.frame_imu)
    bias_p, bias_f = (float(b + d * imu.bias_drift_mg)
                      for b, d, imu in zip(rig_bias_m_s2, drift, imus, strict=True))
    return _Draw(lead, offset, scale, (bias_p, bias_f))


def _mode_filter(freq_hz: float, damping: float, gain: float, fs_hz: float) -> tuple[NDArray, NDArray]:
    """``(b, a)`` of ``−g s²/(s² + 2ζωs + ω²)``, first-order-hold exact at ``fs_hz``."""
    w = 2.0 * math.pi * freq_hz
    b, a, _ = sps.cont2discrete(([-gain, 0.0, 0.0], [1.0, 2.0 * damping * w, w * w]),
                                1.0 / fs_hz, method="foh")
    return np.ravel(b), np.asarray(a)


def _params_words(params: MotionParams) -> list[int]:
    """The IEEE-754 bits of ``(v, a, j)`` as six uint32 words (platform independent)."""
    return list(struct.unpack("<6I", struct.pack("<3d", params.v, params.a, params.j)))


def _as_params(params: MotionParams | Sequence[float]) -> MotionParams:
    if isinstance(params, MotionParams):
        return params
    v, a, j = (float(x) for x in params)
    return MotionParams(v, a, j)


class SimulatedCell:
    """The paper's robot–frame–IMU cell, simulated (an :class:`adapters.Adapter`).

    Parameters
    ----------
    options : SimOptions or mapping, optional
        ``[adapter.options]``; validated by :func:`parse_options`. Default: the paper's cell.
    path_mm : sequence of (x, y, z), mm
        Door path corners P0…P3 (docs/method.md §1), as configured (``[cell]``).
    blend_radius_mm : float
        Corner blend radius, mm.
    dwell_s : float
        Rest at each end of the path, s.
    n_cycles : int
        PPM cycles per repeat (paper: 4).
    seed : int
        Base seed, >= 0 (``options.seed`` wins when set).

    Attributes
    ----------
    path : DoorPath
        The executed path: ``options.executed`` where set, else the configured one.
    dwell_s : float
        The executed dwell, s.
    trials_run : int
        Trials simulated so far; the next trial's index. Settable, e.g. to continue a
        resumed campaign's noise stream.
    """

    def __init__(
        self,
        options: SimOptions | Mapping[str, Any] | None = None,
        *,
        path_mm: Sequence[Sequence[float]] = PAPER_PATH_MM,
        blend_radius_mm: float = DEFAULT_BLEND_RADIUS_MM,
        dwell_s: float = DEFAULT_DWELL_S,
        n_cycles: int = 4,
        seed: int = 0,
    ) -> None:
        self.options = options if isinstance(options, SimOptions) else parse_options(options)
        if not (math.isfinite(dwell_s) and dwell_s >= 0):
            raise ValueError(f"cell.dwell_s must be >= 0, got {dwell_s!r}")
        ex = self.options.executed
        try:
            self.path = DoorPath(path_mm if ex.path_mm is None else ex.path_mm,
                                 blend_radius_mm if ex.blend_radius_mm is None else ex.blend_radius_mm)
        except ValueError as exc:
            if ex.path_mm is None and ex.blend_radius_mm is None:
                raise
            raise ValueError(f"{_PREFIX}.executed: {exc}") from None
        self.dwell_s = float(dwell_s if ex.dwell_s is None else ex.dwell_s)
        if not (isinstance(n_cycles, int) and not isinstance(n_cycles, bool) and n_cycles >= 1):
            raise ValueError(f"cell.n_cycles must be an integer >= 1, got {n_cycles!r}")
        self.n_cycles = n_cycles
        seed = self.options.seed if self.options.seed is not None else seed
        if not (isinstance(seed, int | np.integer) and not isinstance(seed, bool) and seed >= 0):
            raise ValueError(f"campaign.seed must be an integer >= 0, got {seed!r}")
        self.seed = int(seed)
        self.trials_run = 0
        imus = (self.options.platform_imu, self.options.frame_imu)
        self._rig_bias_m_s2 = rig_biases_m_s2(self.seed, imus)
        fs_in = self.options.internal_fs_hz
        self._dlpf = tuple(imu.dlpf(fs_in) for imu in imus)
        self._nominal_modes = self._mode_filters(1.0)
        self._profile = profile_filters(ex, fs_in)

    # ----------------------------------------------------------------- adapter contract

    def run_trial(self, params: MotionParams, *, repeats: int) -> list[Recording]:
        """Simulate ``repeats`` repeats of one trial (docs/method.md §4: 4 cycles, 4 repeats).

        Parameters
        ----------
        params : MotionParams
            ``(v, a, j)`` in mm/s, mm/s², mm/s³.
        repeats : int
            Repeats, >= 1.

        Returns
        -------
        list of Recording, length ``repeats``
            200 Hz platform and frame Y accelerations (m/s²) and ``meta``: ``lead_in_s``,
            ``cycle_time_true_s``, ``motion_stop_s`` (window time the robot stops, s),
            ``window_s``, ``clock_offset_s`` (frame clock minus platform clock),
            ``frame_freq_scale``, ``saturated`` ``{"robot": bool, "frame": bool}`` (the ADC
            clipped at least one internal sample), ``range_m_s2`` per sensor, ``sim_seed``,
            ``trial_index``, ``repeat_index``.
        """
        params = _as_params(params)
        if not (isinstance(repeats, int | np.integer) and not isinstance(repeats, bool) and repeats >= 1):
            raise ValueError(f"repeats must be an integer >= 1, got {repeats!r}")
        cycle = pick_place_cycle(self.path, params.v, params.a, params.j, self.dwell_s)
        trial = self.trials_run
        self.trials_run += 1
        seqs = self.trial_seed_sequence(params, trial).spawn(int(repeats))
        return [self._repeat(cycle, seq, trial, k) for k, seq in enumerate(seqs)]

    def close(self) -> None:
        """Nothing to release; safe to call twice."""

    # ----------------------------------------------------------------- ground truth

    def true_features(self, params: MotionParams | Sequence[float]) -> tuple[float, float]:
        """Noise-free ``(cycle time, vibration)`` of ``params`` (docs/method.md §1, §4).

        Same robot and frame as :meth:`run_trial`, with nominal frame frequencies, no noise,
        bias, clipping or quantisation, read on the internal clock after the frame sensor's
        low-pass.

        Parameters
        ----------
        params : MotionParams or (v, a, j)
            mm/s, mm/s², mm/s³.

        Returns
        -------
        cycle_time_s : float
            ``T = 2·(T_p2p + dwell)`` of the executed path and dwell, s (the profile filters
            are LTI: they keep the period).
        vibration : float
            ``max |frame acceleration|``, m/s².

        Examples
        --------
        >>> cell = SimulatedCell()
        >>> [round(x, 2) for x in cell.true_features((2000.0, 50000.0, 2.5e6))]   # Case B
        [0.68, 1.72]
        """
        cycle, truth = self._truth(params)
        return cycle.period_s, float(np.max(np.abs(truth.frame_acc)))

    def true_cycle_time_s(self, params: MotionParams | Sequence[float]) -> float:
        """The first value of :meth:`true_features` alone (analytic, no simulation), s."""
        p = _as_params(params)
        return pick_place_cycle(self.path, p.v, p.a, p.j, self.dwell_s).period_s

    def true_features_many(self, params: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """:meth:`true_features` for many points.

        Parameters
        ----------
        params : array_like of shape (n, 3)
            Rows ``(v, a, j)``, mm/s, mm/s², mm/s³.

        Returns
        -------
        cycle_time_s, vibration : ndarray of shape (n,)
            s and m/s².
        """
        rows = np.asarray(params, dtype=float)
        if rows.ndim != 2 or rows.shape[1] != 3:
            raise ValueError(f"params must have shape (n, 3) of (v, a, j) rows, got {rows.shape}")
        out = np.array([self.true_features(row) for row in rows]).reshape(-1, 2)
        return out[:, 0], out[:, 1]

    def true_signals(self, params: MotionParams | Sequence[float]) -> TrueSignals:
        """Noise-free platform and frame Y accelerations on the internal clock.

        Parameters
        ----------
        params : MotionParams or (v, a, j)
            mm/s, mm/s², mm/s³.

        Returns
        -------
        TrueSignals
            Arrays of shape (n,) spanning the motion (``n_cycles·T`` from ``t = 0``) and
            ``ringing_s`` of rest after it.
        """
        return self._truth(params)[1]

    def _truth(self, params: MotionParams | Sequence[float]) -> tuple[PickPlaceCycle, TrueSignals]:
        p = _as_params(params)
        cycle = pick_place_cycle(self.path, p.v, p.a, p.j, self.dwell_s)
        fs_in = self.options.internal_fs_hz
        span_s = self.n_cycles * cycle.period_s + self.options.ringing_s
        t = np.arange(math.ceil(span_s * fs_in)) / fs_in
        motion = self._platform_motion(cycle, t)
        b, a = self._dlpf[1]
        frame = sps.lfilter(b, a, self._frame_acc(motion, 1.0, self._nominal_modes)[0])
        return cycle, TrueSignals(t, motion.acc_m_s2[:, 1], frame)

    # ----------------------------------------------------------------- seeds

    def trial_seed_sequence(self, params: MotionParams, trial_index: int) -> np.random.SeedSequence:
        """The seed sequence of one trial: ``SeedSequence([seed, trial_index, *bits(v, a, j)])``.

        ``bits`` are the IEEE-754 doubles of ``v, a, j`` as six little-endian uint32 words.
        Repeat ``k`` uses ``.spawn(repeats)[k]``. So the noise differs between repeats, between
        trials, and between parameter sets at the same trial index (a resumed campaign whose
        counter restarts still gets fresh noise for new parameters).
        """
        return np.random.SeedSequence([self.seed, int(trial_index), *_params_words(params)])

    # ----------------------------------------------------------------- internals

    def _mode_filters(self, freq_scale: float) -> list[tuple[NDArray, NDArray]]:
        fs_in = self.options.internal_fs_hz
        return [_mode_filter(m.freq_hz * freq_scale, m.damping, m.gain, fs_in)
                for m in self.options.frame.modes]

    def _platform_motion(self, cycle: PickPlaceCycle, t_motion_s: NDArray) -> _Motion:
        """Executed platform motion at times from the set-point's start; rest at P0 outside.

        The set-point is the ideal cycle; the profile filters (if any) run over the whole
        grid, which must start at rest.
        """
        span = self.n_cycles * cycle.period_s
        moving = (t_motion_s >= 0.0) & (t_motion_s < span)
        home = self.path.geometry(0.0)[0][0]
        acc = np.zeros((t_motion_s.size, 3))
        pos = np.tile(home, (t_motion_s.size, 1))
        acc[moving] = cycle.mean_acc_mm_s2(t_motion_s[moving], 1.0 / self.options.internal_fs_hz) * 1e-3
        pos[moving] = cycle.sample(t_motion_s[moving]).pos_mm
        if self._profile:
            acc = apply_profile(acc, self._profile)
            pos = apply_profile(pos - home, self._profile) + home
        return _Motion(pos, acc)

    def _frame_acc(self, motion: _Motion, freq_scale: float,
                   filters: list[tuple[NDArray, NDArray]]) -> tuple[NDArray, NDArray]:
        """Frame Y acceleration (m/s², (n,) each) at the frame sensor and at the platform.

        Linear modes run ``filters`` (:meth:`_mode_filters` at ``freq_scale``); nonlinear
        modes are integrated at that frequency scale.
        """
        frame = self.options.frame
        acc = motion.acc_m_s2
        sensor_mm = np.array([0.0, *frame.sensor_mm])
        at_sensor, at_platform = np.zeros(acc.shape[0]), np.zeros(acc.shape[0])
        for mode, (b, a) in zip(frame.modes, filters, strict=True):
            phi_y, phi_z = rocking_shape(mode.pivot_mm, motion.pos_mm)
            drive = phi_y * acc[:, 1] + (phi_z + frame.z_coupling) * acc[:, 2]
            if mode.nonlinear:
                x_acc = nonlinear_mode_acc(
                    drive, self.options.internal_fs_hz, mode.freq_hz * freq_scale, mode.damping,
                    mode.gain, mode.stiffness_ratio, mode.damping_growth, mode.ref_amplitude_m_s2)
            else:
                x_acc = sps.lfilter(b, a, drive)
            at_sensor += rocking_shape(mode.pivot_mm, sensor_mm)[0] * x_acc
            at_platform += phi_y * x_acc
        return at_sensor, at_platform

    def window_s(self, cycle_time_s: float) -> float:
        """Recording length for a cycle time, s: ``max(min_window, lead_max + n·T + ringing)``."""
        o = self.options
        return max(o.min_window_s, o.lead_in_s[1] + self.n_cycles * cycle_time_s + o.ringing_s)

    def _sensor(
        self, which: int, true_acc: NDArray, t_fine: NDArray, t_read: NDArray, bias: float,
        rng: np.random.Generator,
    ) -> tuple[NDArray, bool]:
        """One IMU through :func:`adapters.mpu9250.read_axis`."""
        o = self.options
        imu = (o.platform_imu, o.frame_imu)[which]
        return read_axis(true_acc, t_fine, t_read, imu, o.internal_fs_hz, self._dlpf[which], bias, rng)

    def _outlier(self, seq: np.random.SeedSequence, freq_scale: float, window_s: float,
                 t_fine: NDArray, frame: NDArray) -> tuple[NDArray, dict[str, Any] | None]:
        """The frame sensor's true signal (n,) of one repeat after its outlier draw, and what hit."""
        o = self.options
        if not o.outliers.active:
            return frame, None
        hit = draw_outlier(o.outliers, window_s, np.random.default_rng(seq.spawn(1)[0]))
        if hit is None:
            return frame, None
        if hit.bump_at_s is not None:
            modes = [(m.freq_hz * freq_scale, m.damping, m.gain) for m in o.frame.modes]
            frame = frame + knock(t_fine, hit.bump_at_s, o.outliers.bump_m_s2, modes)
        return frame * hit.scale, {"bump_at_s": hit.bump_at_s, "scale": hit.scale}

    def _repeat(self, cycle: PickPlaceCycle, seq: np.random.SeedSequence, trial: int, k: int) -> Recording:
        o = self.options
        rng = np.random.default_rng(seq)
        draw = draw_repeat(self.options, self._rig_bias_m_s2, rng)
        window = self.window_s(cycle.period_s)
        n_out = math.ceil(window * o.fs_hz)
        fs_in = o.internal_fs_hz
        t_fine = -_PAD_S + np.arange(math.ceil((window + 2 * _PAD_S) * fs_in)) / fs_in
        motion = self._platform_motion(cycle, t_fine - draw.lead_in_s)
        frame, at_platform = self._frame_acc(motion, draw.freq_scale, self._mode_filters(draw.freq_scale))
        platform = motion.acc_m_s2[:, 1] + o.platform_sees_frame * at_platform
        frame, outlier = self._outlier(seq, draw.freq_scale, window, t_fine, frame)
        t_out = np.arange(n_out) / o.fs_hz
        robot_acc, robot_sat = self._sensor(0, platform, t_fine, t_out, draw.bias_m_s2[0], rng)
        frame_acc, frame_sat = self._sensor(1, frame, t_fine, t_out + draw.clock_offset_s,
                                            draw.bias_m_s2[1], rng)
        meta = {
            "simulated": True,
            "lead_in_s": draw.lead_in_s,
            "cycle_time_true_s": cycle.period_s,
            "motion_stop_s": draw.lead_in_s + self.n_cycles * cycle.period_s - cycle.dwell_s,
            "window_s": n_out / o.fs_hz,
            "clock_offset_s": draw.clock_offset_s,
            "frame_freq_scale": draw.freq_scale,
            "saturated": {"robot": robot_sat, "frame": frame_sat},
            "outlier": outlier,
            "range_m_s2": {"robot": o.platform_imu.range_m_s2, "frame": o.frame_imu.range_m_s2},
            "sim_seed": self.seed,
            "trial_index": trial,
            "repeat_index": k,
        }
        return Recording(o.fs_hz, robot_acc, frame_acc, self.n_cycles, meta)


def from_config(config: Mapping[str, Any]) -> SimulatedCell:
    """Build the simulated cell from a whole campaign config (plain dict).

    Reads ``[cell]`` (``path_mm``, ``blend_radius_mm``, ``dwell_s``, ``n_cycles``; defaults:
    the paper's cell), ``[campaign].seed`` (default 0) and ``[adapter.options]`` (validated
    by :func:`parse_options`; ``seed`` there overrides the campaign's).
    """
    cell = dict(config.get("cell") or {})
    campaign = dict(config.get("campaign") or {})
    adapter = dict(config.get("adapter") or {})
    return SimulatedCell(
        adapter.get("options"),
        path_mm=cell.get("path_mm", PAPER_PATH_MM),
        blend_radius_mm=float(cell.get("blend_radius_mm", DEFAULT_BLEND_RADIUS_MM)),
        dwell_s=float(cell.get("dwell_s", DEFAULT_DWELL_S)),
        n_cycles=cell.get("n_cycles", 4),
        seed=campaign.get("seed", 0),
    )
