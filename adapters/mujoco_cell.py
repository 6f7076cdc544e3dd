"""The physics-engine cell: a Delta robot on a compliant frame in MuJoCo, moved by Ruckig.

``[adapter] kind = "mujoco"`` (needs the extra: ``pip install -e ".[mujoco]"``). Unlike
:mod:`adapters.simulated`, whose frame is the same few linear modes the physics prior
assumes, here a multibody engine computes the frame's excitation from the robot's dynamics:
pose-dependent inertia, the forearms' reactions, the lift and lower against gravity.

One repeat:

1. **Motion**. The ``[cell]`` door path with its blends (:class:`objectives.path.DoorPath`);
   the position along its arc length is a rest-to-rest jerk-limited profile computed by
   Ruckig under ``(v, a, j)``, ``n_cycles`` times go/dwell/return/dwell, sampled at the
   control rate. Closed-form inverse kinematics (:mod:`adapters.delta_kinematics`) turns it
   into arm angles; their rates feed the servos forward (:mod:`adapters.delta_motion`).
2. **Physics** (:mod:`adapters.mujoco_model`). The servos (PD with the motor's armature and
   torque limit) track the references; MuJoCo integrates robot and frame at ``timestep_s``
   (``mujoco.rollout``, no Python loop per step). The frame's modes, with the robot holding
   its pose, are the configured ones (the springs are calibrated for the drives' damping).
   A random lead-in of rest precedes the motion (the cell is at its static equilibrium, so
   the rest is not integrated), the frame rings ``ringing_s`` after the stop.
3. **Sensors**. MuJoCo accelerometers on the platform and off-centre on the frame, Y axis,
   read through the MPU9250 model of :mod:`adapters.mpu9250` (noise, bias, clipping,
   low-pass, 200 Hz, 16 bits), the frame sensor on its own clock.

A repeat is an :class:`~adapters.contract.AdapterError` when a drive lags its reference by
more than ``servo.max_following_error_deg`` (the motors cannot follow ``(v, a, j)``) or the
integration goes unstable (MuJoCo's warning is caught, neither printed nor logged to a file).
Randomness is seeded and reproducible as in :mod:`adapters.simulated`: one ``SeedSequence``
per trial from ``(seed, trial index, bits of v, a, j)``, spawned per repeat (lead-in, clock
offset, frame frequency drift, bias drift, noise); the sensors' initial biases from
``(seed, RIG_STREAM)``.

Examples
--------
>>> from adapters import MotionParams
>>> cell = MujocoCell(seed=0)
>>> recs = cell.run_trial(MotionParams(2000.0, 50000.0, 2.5e6), repeats=4)   # Case B
>>> len(recs), recs[0].fs, recs[0].n_cycles, round(recs[0].meta["cycle_time_true_s"], 3)
(4, 200.0, 4, 0.677)
"""

from __future__ import annotations

import contextlib
import importlib
import math
from collections.abc import Iterator, Mapping, Sequence
from types import ModuleType
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field, ValidationError
from scipy import optimize
from scipy import signal as sps

from adapters.contract import AdapterError, MotionParams, Recording
from adapters.delta_kinematics import inverse_kinematics
from adapters.delta_motion import Reference, cycle_period_s, plan_reference, ruckig_move
from adapters.mpu9250 import ImuOptions, read_axis
from adapters.mujoco_model import FRAME_JOINTS, FrameOptions, RobotOptions, ServoOptions, build_model
from adapters.simulated import _as_params, _describe, _params_words, draw_repeat, rig_biases_m_s2
from objectives.path import DEFAULT_BLEND_RADIUS_MM, DEFAULT_DWELL_S, PAPER_PATH_MM, DoorPath

# The simulated cell's seeding (_params_words, rig_biases_m_s2), repeat draws (draw_repeat) and option
# messages (_describe) are reused, so both cells behave alike.
MISSING_EXTRA = 'kind = "mujoco" needs the mujoco extra: pip install -e ".[mujoco]"'
_PREFIX = "adapter.options"
# Ours: rest simulated before t = 0 and after the window, s, so the sensors' clock offset
# and the interpolation never read outside the simulated span (as adapters.simulated).
_PAD_S = 0.05
# Ours: settling of the cell at its home pose before the first trial: the frame springs are
# made near-critically damped for SETTLE_S, then released for as long again.
SETTLE_S = 1.0
SETTLE_DAMPING = 0.9
# Ours: a repeat whose frame moves more than this (m or rad) has gone unstable, far beyond
# any elastic frame (its static sag is a fraction of a millimetre).
UNSTABLE_FRAME_Q = 0.05
# Ours: points integrated per mujoco.rollout call by true_features_many (memory: the states of
# a batch, 16 × 8000 steps × 68 doubles ≈ 70 MB).
TRUTH_BATCH = 16

# Physics + Ours: the explicit frame springs need >= 10 steps per period of the fastest mode
# (symplectic Euler is stable up to ω·dt = 2; 10 steps keep its frequency error below 2 %).
STEPS_PER_PERIOD = 10

_Strict = ConfigDict(extra="forbid", strict=True, frozen=True)

# Two frames for the benchmark, as ``[adapter.options]`` dicts: "stiff" (lowest mode 14 Hz,
# ζ = 0.03, above the 5th harmonic of every cycle of the search box) and "soft" (6.5 Hz,
# ζ = 0.015, the paper's kind of frame, whose 3rd–5th harmonics pass through its lowest mode).
FRAME_PRESETS: dict[str, dict[str, Any]] = {
    "stiff": {"frame": {"modes": [{"freq_hz": 14.0, "damping": 0.03},
                                  {"freq_hz": 19.0, "damping": 0.03},
                                  {"freq_hz": 26.0, "damping": 0.035}]}},
    "soft": {"frame": {"modes": [{"freq_hz": 6.5, "damping": 0.015},
                                 {"freq_hz": 9.0, "damping": 0.02},
                                 {"freq_hz": 13.0, "damping": 0.025}]}},
}


class MujocoOptions(BaseModel):
    """``[adapter.options]`` of ``kind = "mujoco"``; every key has a default.

    Attributes
    ----------
    fs_hz : float
        Output rate of both IMUs, Hz (paper: 200).
    timestep_s : float
        Physics step, s, also the IMUs' internal clock; ``1/timestep_s >= 5·fs_hz``.
        Physics + Ours: 0.001 (the MPU9250's internal 1 kHz; the stiffest dynamics, the
        servos at 40 Hz and the chain constraints, stay well resolved).
    control_rate_hz : float
        Rate the trajectory is sampled and sent to the drives, Hz (the drives interpolate
        linearly between samples); ``timestep_s · control_rate_hz`` must be ``1/k`` for an
        integer ``k``. Ours: 1000 (a 1 ms controller cycle).
    lead_in_s : [lo, hi]
        Rest before the motion starts, drawn uniformly per repeat, s. Ours: [0.3, 0.8].
    ringing_s : float
        Rest recorded after the motion ends, s (paper: the frame rings ≈ 3 s more).
    min_window_s : float
        Shortest window, s (paper: 6); the window is
        ``max(min_window_s, lead_in_s[1] + n_cycles·T + ringing_s)``.
    clock_offset_ms : float
        Largest offset of the frame sensor's clock against the platform sensor's, ms.
    seed : int or None
        Overrides ``[campaign].seed`` for the simulator, >= 0.
    platform_imu, frame_imu : ImuOptions
        The two sensors (:mod:`adapters.mpu9250`).
    robot, frame, servo : options
        :class:`~adapters.mujoco_model.RobotOptions`, :class:`~adapters.mujoco_model.FrameOptions`,
        :class:`~adapters.mujoco_model.ServoOptions`.
    """

    model_config = _Strict
    fs_hz: float = Field(200.0, gt=0)
    timestep_s: float = Field(0.001, gt=0, le=0.002)
    control_rate_hz: float = Field(1000.0, gt=0)
    lead_in_s: list[float] = Field(default_factory=lambda: [0.3, 0.8], min_length=2, max_length=2)
    ringing_s: float = Field(3.0, ge=0)
    min_window_s: float = Field(6.0, ge=0)
    clock_offset_ms: float = Field(5.0, ge=0, le=_PAD_S * 1000)
    seed: int | None = Field(None, ge=0)
    platform_imu: ImuOptions = Field(default_factory=ImuOptions)
    frame_imu: ImuOptions = Field(default_factory=ImuOptions)
    robot: RobotOptions = Field(default_factory=RobotOptions)
    frame: FrameOptions = Field(default_factory=FrameOptions)
    servo: ServoOptions = Field(default_factory=ServoOptions)

    @property
    def internal_fs_hz(self) -> float:
        """Physics and IMU internal rate, ``1/timestep_s``, Hz."""
        return 1.0 / self.timestep_s

    @property
    def steps_per_control(self) -> int:
        """Physics steps per control sample."""
        return round(1.0 / (self.timestep_s * self.control_rate_hz))


def parse_options(options: Mapping[str, Any] | None) -> MujocoOptions:
    """Validate ``[adapter.options]`` of the MuJoCo cell.

    Parameters
    ----------
    options : mapping or None
        Plain data from TOML; None or ``{}`` gives the default cell.

    Returns
    -------
    MujocoOptions

    Raises
    ------
    ValueError
        One line naming the first bad key, e.g.
        ``adapter.options.frame.modes[0].damping: must be < 1, got 1.5``.
    """
    if options is not None and not isinstance(options, Mapping):
        raise ValueError(f"{_PREFIX}: must be a table, got {options!r}")
    try:
        opts = MujocoOptions.model_validate(dict(options or {}))
    except ValidationError as exc:
        errors = exc.errors()
        more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
        first = errors[0]
        if first["type"] == "value_error":  # a model validator's message names its own key
            loc = ".".join([_PREFIX, *(str(p) for p in first["loc"])])
            raise ValueError(f"{loc}.{str(first['msg']).removeprefix('Value error, ')}{more}") from None
        raise ValueError(_describe(first) + more) from None
    lo, hi = opts.lead_in_s
    if not (0 <= lo <= hi and math.isfinite(hi)):
        raise ValueError(f"{_PREFIX}.lead_in_s: must be [lo, hi] with 0 <= lo <= hi, got {opts.lead_in_s!r}")
    if opts.internal_fs_hz < 5 * opts.fs_hz:
        raise ValueError(f"{_PREFIX}.timestep_s: must be <= 1/(5·fs_hz) = {0.2 / opts.fs_hz}, "
                         f"got {opts.timestep_s!r}")
    ratio = 1.0 / (opts.timestep_s * opts.control_rate_hz)
    if ratio < 1.0 - 1e-9 or abs(ratio - round(ratio)) > 1e-6:
        raise ValueError(f"{_PREFIX}.control_rate_hz: must be 1/(k·timestep_s) for an integer k >= 1, "
                         f"got {opts.control_rate_hz!r}")
    highest_hz = max(f for f, _ in opts.frame.all_modes())
    if highest_hz > opts.internal_fs_hz / STEPS_PER_PERIOD:
        raise ValueError(f"{_PREFIX}.frame.modes: the highest of the six frame modes ({highest_hz:.1f} Hz; "
                         f"those not given follow the portal ratios) must be <= 1/({STEPS_PER_PERIOD}·"
                         f"timestep_s) = {opts.internal_fs_hz / STEPS_PER_PERIOD:.1f} Hz")
    nyquist = opts.internal_fs_hz / 2
    for name in ("platform_imu", "frame_imu"):
        if getattr(opts, name).dlpf_hz >= nyquist:
            raise ValueError(f"{_PREFIX}.{name}.dlpf_hz: must be < 1/(2·timestep_s) = {nyquist}, "
                             f"got {getattr(opts, name).dlpf_hz!r}")
    return opts


def _engine() -> tuple[ModuleType, ModuleType, ModuleType]:
    """``(mujoco, mujoco.rollout, ruckig)``, imported on first use (the optional extra)."""
    try:
        return (importlib.import_module("mujoco"), importlib.import_module("mujoco.rollout"),
                importlib.import_module("ruckig"))
    except ImportError:
        raise ValueError(MISSING_EXTRA) from None


# --------------------------------------------------------------------------- the cell


class MujocoCell:
    """A Delta robot on a compliant frame, simulated in MuJoCo (an :class:`adapters.Adapter`).

    Parameters
    ----------
    options : MujocoOptions or mapping, optional
        ``[adapter.options]``; validated by :func:`parse_options`.
    path_mm : sequence of (x, y, z), mm
        Door path corners P0…P3; P0 is the robot's home (rest) pose.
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
    trials_run : int
        Trials simulated so far; the next trial's index.
    design : adapters.mujoco_model.FrameDesign
        The frame's modes: targets, shapes, mass matrix, calibrated springs, installed modes.

    Raises
    ------
    ValueError
        Bad options, a path the robot cannot reach, or the mujoco extra is missing.
    """

    def __init__(
        self,
        options: MujocoOptions | Mapping[str, Any] | None = None,
        *,
        path_mm: Sequence[Sequence[float]] = PAPER_PATH_MM,
        blend_radius_mm: float = DEFAULT_BLEND_RADIUS_MM,
        dwell_s: float = DEFAULT_DWELL_S,
        n_cycles: int = 4,
        seed: int = 0,
    ) -> None:
        self._mj, self._rollout, self._ruckig = _engine()
        self.options = options if isinstance(options, MujocoOptions) else parse_options(options)
        self.path = DoorPath(path_mm, blend_radius_mm)
        if not (math.isfinite(dwell_s) and dwell_s >= 0):
            raise ValueError(f"cell.dwell_s must be >= 0, got {dwell_s!r}")
        self.dwell_s = float(dwell_s)
        if not (isinstance(n_cycles, int) and not isinstance(n_cycles, bool) and n_cycles >= 1):
            raise ValueError(f"cell.n_cycles must be an integer >= 1, got {n_cycles!r}")
        self.n_cycles = n_cycles
        seed = self.options.seed if self.options.seed is not None else seed
        if not (isinstance(seed, int | np.integer) and not isinstance(seed, bool) and seed >= 0):
            raise ValueError(f"campaign.seed must be an integer >= 0, got {seed!r}")
        self.seed = int(seed)
        self.trials_run = 0
        o = self.options
        self.geometry = o.robot.geometry()
        samples = np.linspace(0.0, self.path.length_mm, 200)
        try:
            inverse_kinematics(self.geometry, self.path.geometry(samples)[0])
        except ValueError as exc:
            raise ValueError(f"cell.path_mm: {exc}") from None
        self.home_mm = self.path.geometry([0.0])[0][0]
        self._theta_home = inverse_kinematics(self.geometry, self.home_mm[None, :])[0]
        self.model, self.design = build_model(self._mj, o.robot, o.frame, o.servo, self.home_mm, o.timestep_s)
        self._data = self._mj.MjData(self.model)
        self._nominal = (self.model.tendon_stiffness.copy(), self.model.tendon_damping.copy(),
                         self.model.tendon_lengthspring.copy())
        self._kp, self._kv, self._inertia = o.servo.gains(o.robot.arm_inertia_kg_m2())
        # Columns of a full-physics state row, [time, qpos…, qvel…, …], holding these qpos.
        qpos0 = self._mj.mj_stateSize(self.model, self._mj.mjtState.mjSTATE_TIME)
        joint = self.model.joint
        self._arm_cols = [qpos0 + self.model.jnt_qposadr[joint(f"shoulder{i}").id] for i in range(3)]
        self._frame_cols = [qpos0 + self.model.jnt_qposadr[joint(n).id] for n in FRAME_JOINTS]
        # Sensor-data columns of the two accelerometers' Y axes (platform, frame).
        self._acc_y = [self.model.sensor_adr[self.model.sensor(name).id] + 1
                       for name in ("platform_acc", "frame_acc")]
        self._frame_dofs = [self.model.jnt_dofadr[self.model.joint(n).id] for n in FRAME_JOINTS]
        self._rest_state, self._rest_acc = self._settle()
        imus = (o.platform_imu, o.frame_imu)
        self._rig_bias_m_s2 = rig_biases_m_s2(self.seed, imus)
        self._dlpf = tuple(imu.dlpf(o.internal_fs_hz) for imu in imus)

    # ----------------------------------------------------------------- adapter contract

    def run_trial(self, params: MotionParams, *, repeats: int) -> list[Recording]:
        """Simulate ``repeats`` repeats of one trial.

        Parameters
        ----------
        params : MotionParams
            ``(v, a, j)`` in mm/s, mm/s², mm/s³.
        repeats : int
            Repeats, >= 1.

        Returns
        -------
        list of Recording, length ``repeats``
            200 Hz platform and frame Y accelerations (m/s²); ``meta`` as
            :mod:`adapters.simulated` (``lead_in_s``, ``cycle_time_true_s``, ``motion_stop_s``,
            ``window_s``, ``clock_offset_s``, ``frame_freq_scale``, ``saturated``,
            ``range_m_s2``, ``sim_seed``, ``trial_index``, ``repeat_index``) plus
            ``engine = "mujoco"`` and ``max_following_error_deg``.

        Raises
        ------
        AdapterError
            The drives cannot follow (following error beyond ``servo.max_following_error_deg``)
            or the simulation went unstable.
        """
        params = _as_params(params)
        if not (isinstance(repeats, int | np.integer) and not isinstance(repeats, bool) and repeats >= 1):
            raise ValueError(f"repeats must be an integer >= 1, got {repeats!r}")
        ref = self.reference(params)
        trial = self.trials_run
        self.trials_run += 1
        seqs = np.random.SeedSequence([self.seed, trial, *_params_words(params)]).spawn(int(repeats))
        return [self._repeat(ref, np.random.default_rng(seq), trial, k) for k, seq in enumerate(seqs)]

    def close(self) -> None:
        """Nothing to release; safe to call twice."""

    # ----------------------------------------------------------------- ground truth

    def true_features(self, params: MotionParams | Sequence[float]) -> tuple[float, float]:
        """Noise-free ``(cycle time, vibration)`` of ``params``.

        The same physics as :meth:`run_trial` with the nominal frame and no lead-in; the frame
        acceleration (Y, minus its rest reading) after the frame sensor's low-pass, on the
        internal clock, without noise, bias, clipping or quantisation.

        Parameters
        ----------
        params : MotionParams or (v, a, j)
            mm/s, mm/s², mm/s³.

        Returns
        -------
        cycle_time_s : float
            ``2·(T_move + dwell)`` with Ruckig's move duration, s.
        vibration : float
            ``max |frame acceleration|``, m/s².

        Raises
        ------
        AdapterError
            As :meth:`run_trial`.
        """
        p = _as_params(params)
        cycle, vibration = self.true_features_many([[p.v, p.a, p.j]])
        return float(cycle[0]), float(vibration[0])

    def true_cycle_time_s(self, params: MotionParams | Sequence[float]) -> float:
        """The first value of :meth:`true_features` alone (Ruckig's move, no simulation), s."""
        move = ruckig_move(self._ruckig, self.path.length_mm, _as_params(params))
        return cycle_period_s(move.duration, self.dwell_s)

    def true_features_many(self, params: ArrayLike, *, threads: int = 1) -> tuple[NDArray, NDArray]:
        """:meth:`true_features` for many points, integrated in batches on ``threads`` threads.

        Parameters
        ----------
        params : array_like of shape (n, 3)
            Rows ``(v, a, j)``, mm/s, mm/s², mm/s³.
        threads : int
            Threads of ``mujoco.rollout``, >= 1 (the results do not depend on it).

        Returns
        -------
        cycle_time_s, vibration : ndarray of shape (n,)
            s and m/s².
        """
        rows = np.asarray(params, dtype=float)
        if rows.ndim != 2 or rows.shape[1] != 3:
            raise ValueError(f"params must have shape (n, 3) of (v, a, j) rows, got {rows.shape}")
        if not (isinstance(threads, int) and threads >= 1):
            raise ValueError(f"threads must be an integer >= 1, got {threads!r}")
        refs = [self.reference(_as_params(row)) for row in rows]
        spans = [math.ceil((self.n_cycles * r.period_s + self.options.ringing_s) / self.options.timestep_s)
                 for r in refs]
        datas = [self._data] if threads == 1 else [self._mj.MjData(self.model) for _ in range(threads)]
        b, a = self._dlpf[1]
        vibration = np.empty(len(refs))
        order = np.argsort(spans, kind="stable")  # similar lengths share a batch: little padding
        for lo in range(0, len(refs), TRUTH_BATCH):
            batch = order[lo : lo + TRUTH_BATCH]
            n = max(spans[i] for i in batch)
            controls = np.stack([self.drive_commands(refs[i], n) for i in batch])
            states, sensors = self._run(self._rest_state, controls, datas)
            for k, i in enumerate(batch):
                self._check_following(refs[i], states[k])
                frame = sensors[k, : spans[i], self._acc_y[1]] - self._rest_acc[1]
                vibration[i] = np.max(np.abs(sps.lfilter(b, a, frame)))
        return np.array([r.period_s for r in refs]), vibration

    def reference(self, params: MotionParams) -> Reference:
        """The trial's references on the control clock: ``n_cycles`` cycles from ``t = 0``.

        Parameters
        ----------
        params : MotionParams
            ``(v, a, j)`` along the path, mm/s, mm/s², mm/s³.

        Returns
        -------
        Reference
        """
        return plan_reference(self._ruckig, self.path, self.geometry, params, dwell_s=self.dwell_s,
                              n_cycles=self.n_cycles, control_rate_hz=self.options.control_rate_hz)

    def window_s(self, cycle_time_s: float) -> float:
        """Recording length for a cycle time, s: ``max(min_window, lead_max + n·T + ringing)``."""
        o = self.options
        return max(o.min_window_s, o.lead_in_s[1] + self.n_cycles * cycle_time_s + o.ringing_s)

    # ----------------------------------------------------------------- frame checks

    def ring_down(self, frame_velocity: Sequence[float],
                  duration_s: float) -> tuple[NDArray, NDArray, NDArray]:
        """The cell's free response to an impact on the frame, robot holding its home pose.

        An impulse ``M·v₀`` on the frame coordinates gives them the initial velocity ``v₀``;
        ``v₀ = c·φ_k`` (:attr:`design` ``.shapes[:, k]``) excites mode ``k`` alone, a single
        component a hammer blow along one axis.

        Parameters
        ----------
        frame_velocity : sequence of 6 floats
            ``v₀`` in :data:`~adapters.mujoco_model.FRAME_JOINTS` order, m/s and rad/s (small:
            the response stays linear).
        duration_s : float
            Length of the response, s.

        Returns
        -------
        t_s : ndarray of shape (n,)
            Time after the impact, s (step ``timestep_s``).
        frame_q : ndarray of shape (n, 6)
            Frame coordinates minus their rest values, m and rad.
        frame_acc : ndarray of shape (n,)
            The frame accelerometer's Y reading minus its rest value, m/s² (no sensor model).
        """
        mj, data = self._mj, self._data
        mj.mj_setState(self.model, data, self._rest_state, mj.mjtState.mjSTATE_FULLPHYSICS)
        data.qvel[self._frame_dofs] += np.asarray(frame_velocity, dtype=float)
        start = np.empty_like(self._rest_state)
        mj.mj_getState(self.model, data, start, mj.mjtState.mjSTATE_FULLPHYSICS)
        n = math.ceil(duration_s / self.options.timestep_s)
        state, sensors = (x[0] for x in self._run(start, np.zeros((1, n, self.model.nu))))
        t_s = np.arange(n) * self.options.timestep_s
        frame_q = state[:, self._frame_cols] - self._rest_state[self._frame_cols]
        return t_s, frame_q, sensors[:, self._acc_y[1]] - self._rest_acc[1]

    # ----------------------------------------------------------------- internals

    def _settle(self) -> tuple[NDArray, NDArray]:
        """Full physics state and (platform Y, frame Y) accelerations at rest at home."""
        mj, model, data = self._mj, self.model, self._data
        mj.mj_resetData(model, data)
        mj.mj_forward(model, data)
        start = np.empty(mj.mj_stateSize(model, mj.mjtState.mjSTATE_FULLPHYSICS))
        mj.mj_getState(model, data, start, mj.mjtState.mjSTATE_FULLPHYSICS)
        hold = np.zeros((1, math.ceil(SETTLE_S / self.options.timestep_s), model.nu))
        model.tendon_damping[:] = 2 * SETTLE_DAMPING * np.sqrt(self._nominal[0])
        try:
            state, _ = self._run(start, hold)
        finally:
            model.tendon_damping[:] = self._nominal[1]
        state, sensors = self._run(state[0, -1], hold)
        return state[0, -1].copy(), sensors[0, -1, self._acc_y].copy()

    def drive_commands(self, ref: Reference, n_steps: int) -> NDArray[np.float64]:
        """Drive commands per physics step, shape (n_steps, 3): the PD set-point with rate and
        inertia feed-forward (``c = θ − θ_home + (kv/kp)·ω + (J/kp)·α``), interpolated linearly
        between control samples (as drives interpolate their set-points); after the motion the
        drives hold home."""
        command = (ref.theta_rad - self._theta_home + (self._kv / self._kp) * ref.omega_rad_s
                   + (self._inertia / self._kp) * ref.alpha_rad_s2)
        t_s = np.arange(n_steps) * self.options.timestep_s
        return np.stack([np.interp(t_s, ref.t_s, command[:, i], right=0.0) for i in range(3)], axis=1)

    def _simulate(self, ref: Reference, span_s: float, freq_scale: float) -> tuple[NDArray, NDArray, float]:
        """Platform and frame Y accelerometer readings (m/s², shape (n,)) at ``k·timestep`` from
        the motion start, for ``span_s``, with the frame's frequencies scaled by ``freq_scale``,
        and the drives' largest following error (deg)."""
        model = self.model
        dt = self.options.timestep_s
        n = math.ceil(span_s / dt)
        stiffness, damping, rest = self._nominal
        model.tendon_stiffness[:] = stiffness * freq_scale**2
        model.tendon_damping[:] = damping * freq_scale
        model.tendon_lengthspring[:] = rest / freq_scale**2
        try:
            state, sensors = (x[0] for x in self._run(self._rest_state, self.drive_commands(ref, n)[None]))
        finally:
            model.tendon_stiffness[:], model.tendon_damping[:], model.tendon_lengthspring[:] = self._nominal
        platform, frame = (sensors[:, col] for col in self._acc_y)
        return platform, frame, self._check_following(ref, state)

    def _run(self, start: NDArray, controls: NDArray,
             datas: list[Any] | None = None) -> tuple[NDArray, NDArray]:
        """``mujoco.rollout`` from ``start`` (full physics state) under ``controls`` (batch, n, 3),
        one thread per ``datas`` entry: states (batch, n, n_state) and sensor readings
        (batch, n, 6); AdapterError if any went unstable."""
        datas = datas or [self._data]
        warnings = [d.warning[int(self._mj.mjtWarning.mjWARN_BADQACC)] for d in datas]
        for w in warnings:
            w.number = 0
        with _captured_warnings(self._mj) as messages:
            state, sensors = self._rollout.rollout(self.model, datas, start, controls)
        bad_qacc = [w for w in warnings if w.number]
        if bad_qacc:  # MuJoCo reset the data and went on: the states after it are meaningless
            joint = self.model.joint(self.model.dof_jntid[bad_qacc[0].lastinfo]).name
            cause = f"{messages[0].split('.')[0] if messages else 'bad QACC'} (joint {joint})"
        elif not (np.all(np.isfinite(sensors))
                  and np.all(np.abs(state[..., self._frame_cols]) < UNSTABLE_FRAME_Q)):
            cause = f"non-finite accelerations or the frame beyond {UNSTABLE_FRAME_Q} m/rad"
        else:
            return state, sensors
        raise AdapterError(f"the MuJoCo simulation went unstable: {cause}; try a smaller "
                           "adapter.options.timestep_s")

    def _check_following(self, ref: Reference, state: NDArray) -> float:
        """Largest following error of the drives over the motion, deg; AdapterError beyond the limit."""
        per_control = self.options.steps_per_control
        # State row k is after step k: the arm angle at the start of control sample (k+1)/per.
        rows = np.arange(per_control - 1, min(len(state), len(ref.t_s) * per_control), per_control)
        actual = state[rows][:, self._arm_cols]
        target = ref.theta_rad[1:len(rows) + 1] - self._theta_home
        error_deg = np.degrees(np.abs(actual[: len(target)] - target))
        worst = float(error_deg.max(initial=0.0))
        limit = self.options.servo.max_following_error_deg
        if worst > limit:
            arm, t_s = np.unravel_index(np.argmax(error_deg), error_deg.shape)[::-1]
            raise AdapterError(
                f"the drives cannot follow {ref.params.as_dict()}: arm {arm} lags its reference by "
                f"{worst:.2f} deg at t = {ref.t_s[t_s + 1]:.3f} s (adapter.options.servo."
                f"max_following_error_deg = {limit})")
        return worst

    def _repeat(self, ref: Reference, rng: np.random.Generator, trial: int, k: int) -> Recording:
        o = self.options
        draw = draw_repeat(self.options, self._rig_bias_m_s2, rng)
        window = self.window_s(ref.period_s)
        dt = o.timestep_s
        span_s = window - draw.lead_in_s + _PAD_S
        platform_sim, frame_sim, following_deg = self._simulate(ref, span_s, draw.freq_scale)
        n_before = math.ceil((draw.lead_in_s + _PAD_S) / dt)
        t_fine = draw.lead_in_s + (np.arange(n_before + len(platform_sim)) - n_before) * dt
        platform = np.concatenate([np.full(n_before, self._rest_acc[0]), platform_sim])
        frame = np.concatenate([np.full(n_before, self._rest_acc[1]), frame_sim])
        n_out = math.ceil(window * o.fs_hz)
        t_out = np.arange(n_out) / o.fs_hz
        robot_acc, robot_sat = read_axis(platform, t_fine, t_out, o.platform_imu, o.internal_fs_hz,
                                         self._dlpf[0], draw.bias_m_s2[0], rng)
        frame_acc, frame_sat = read_axis(frame, t_fine, t_out + draw.clock_offset_s, o.frame_imu,
                                         o.internal_fs_hz, self._dlpf[1], draw.bias_m_s2[1], rng)
        meta = {
            "simulated": True,
            "engine": "mujoco",
            "lead_in_s": draw.lead_in_s,
            "cycle_time_true_s": ref.period_s,
            "motion_stop_s": draw.lead_in_s + self.n_cycles * ref.period_s - self.dwell_s,
            "window_s": n_out / o.fs_hz,
            "clock_offset_s": draw.clock_offset_s,
            "frame_freq_scale": draw.freq_scale,
            "saturated": {"robot": robot_sat, "frame": frame_sat},
            "range_m_s2": {"robot": o.platform_imu.range_m_s2, "frame": o.frame_imu.range_m_s2},
            "sim_seed": self.seed,
            "trial_index": trial,
            "repeat_index": k,
            "max_following_error_deg": following_deg,
        }
        return Recording(o.fs_hz, robot_acc, frame_acc, self.n_cycles, meta)


@contextlib.contextmanager
def _captured_warnings(mj: ModuleType) -> Iterator[list[str]]:
    """MuJoCo's warnings while the block runs, as a list of messages.

    By default MuJoCo prints them and appends them to ``MUJOCO_LOG.TXT`` in the working
    directory; the cell turns them into one :class:`~adapters.contract.AdapterError` instead.
    The handler is process-wide: the previous one is restored afterwards.
    """
    messages: list[str] = []
    previous = mj.get_mju_user_warning()
    mj.set_mju_user_warning(messages.append)
    try:
        yield messages
    finally:
        mj.set_mju_user_warning(previous)


def measure_mode(t_s: NDArray, response: NDArray) -> tuple[float, float]:
    """Frequency (Hz) and damping ratio of a single-mode free response, by least squares.

    Fits ``x(t) = A e^{−ζωt} sin(ω√(1−ζ²) t + φ)``, started from the FFT peak.

    Parameters
    ----------
    t_s, response : ndarray of shape (n,)
        Time (s, uniform) and the response (any unit).

    Returns
    -------
    freq_hz, damping : float
    """
    dt = float(t_s[1] - t_s[0])
    spectrum = np.abs(np.fft.rfft(response * np.hanning(len(response))))
    f0 = float(np.fft.rfftfreq(len(response), dt)[np.argmax(spectrum[1:]) + 1])

    def model(t: NDArray, amp: float, freq: float, zeta: float, phase: float) -> NDArray:
        w = 2 * math.pi * freq
        return amp * np.exp(-zeta * w * t) * np.sin(w * math.sqrt(max(1 - zeta**2, 1e-12)) * t + phase)

    start = (float(np.max(np.abs(response))), f0, 0.02, 0.0)
    (_, freq, zeta, _), _ = optimize.curve_fit(model, t_s - t_s[0], response, p0=start, maxfev=20000)
    return float(freq), float(abs(zeta))


def from_config(config: Mapping[str, Any]) -> MujocoCell:
    """Build the MuJoCo cell from a whole campaign config (plain dict).

    Reads ``[cell]`` (``path_mm``, ``blend_radius_mm``, ``dwell_s``, ``n_cycles``),
    ``[campaign].seed`` and ``[adapter.options]`` (:func:`parse_options`), as
    :func:`adapters.simulated.from_config` does.
    """
    cell = dict(config.get("cell") or {})
    campaign = dict(config.get("campaign") or {})
    adapter = dict(config.get("adapter") or {})
    return MujocoCell(
        adapter.get("options"),
        path_mm=cell.get("path_mm", PAPER_PATH_MM),
        blend_radius_mm=float(cell.get("blend_radius_mm", DEFAULT_BLEND_RADIUS_MM)),
        dwell_s=float(cell.get("dwell_s", DEFAULT_DWELL_S)),
        n_cycles=cell.get("n_cycles", 4),
        seed=campaign.get("seed", 0),
    )
