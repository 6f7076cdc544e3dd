"""The real rig as an :class:`adapters.Adapter`: KEBA controller link plus two serial IMUs.

One trial (docs/method.md §4): check the candidate against the safety envelope, ``SET`` it and
verify the echo, then per repeat: start both IMU captures, rest ``pre_s``, ``RUN n`` cycles,
wait for ``DONE`` while watching both IMUs, let the frame ring ``ring_s``, stop the
captures, put both streams on one uniform clock (the host's, where the controller's DONE
times are mapped too), check the alignment by cross-correlating the platform signal with
the commanded motion, and cut the window ``[t_start − pre_s, …]``.

With ``emulate = true`` :func:`from_config` starts :class:`adapters.emulator.RigEmulator` in
process (TCP on 127.0.0.1, two ptys) and points the adapter at it, so the same code path runs
here as on site (``configs/keba-emulated.toml`` vs ``configs/keba.toml``); the link, the
readers and every wait then run on the emulator's paced clock (:mod:`adapters.clock`).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from adapters.clock import SYSTEM_CLOCK
from adapters.contract import AdapterError, MotionParams, Recording
from adapters.controller import ControllerClient
from adapters.emulator import EmulatorFaults, RigEmulator
from adapters.envelope import SafetyEnvelope
from adapters.imu import ImuCapture, ImuReader, select_axis
from objectives.path import (
    DEFAULT_BLEND_RADIUS_MM,
    DEFAULT_DWELL_S,
    PAPER_PATH_MM,
    DoorPath,
    PickPlaceCycle,
    pick_place_cycle,
)

logger = logging.getLogger("quietframe.keba")

_PREFIX = "adapter.options"
_Strict = ConfigDict(extra="forbid", strict=True)


# --------------------------------------------------------------------------- options


class ImuPortOptions(BaseModel):
    """One IMU: where it is, how it speaks, how it is mounted.

    Attributes
    ----------
    port : str or None
        Serial device (``/dev/ttyUSB0``); ignored with ``emulate = true``.
    baud : int
        Baud rate (run ``quietframe imu setup`` for 115200 / 200 Hz).
    mode : {"witmotion", "text"}
        WitMotion binary frames or ``t,ax,ay,az`` lines.
    range_g : {2, 4, 8, 16}
        Accelerometer full scale, g.
    axis : {"x", "y", "z"}
        Sensor axis along the robot's Y (primary motion) axis.
    sign : {1, -1}
        +1 when that sensor axis points along +Y.
    """

    model_config = _Strict
    port: str | None = None
    baud: int = Field(115200, gt=0)
    mode: Literal["witmotion", "text"] = "witmotion"
    range_g: Literal[2, 4, 8, 16] = 16
    axis: Literal["x", "y", "z"] = "y"
    sign: Literal[1, -1] = 1


class EmulatorOptions(BaseModel):
    """``[adapter.options.emulator]``: the in-process rig of ``emulate = true``.

    Attributes
    ----------
    speedup : float
        Virtual seconds per host second (1 = real time), in (0, 100].
    seed : int or None
        Noise seed of the simulated cell and the streams (default ``[campaign].seed``).
    sim : dict
        ``[adapter.options]`` of the simulated cell (frame modes, IMU noise, ...), validated
        by :func:`adapters.simulated.parse_options`.
    faults : EmulatorFaults
        Injected faults (all off by default).
    """

    model_config = ConfigDict(extra="forbid")
    speedup: float = Field(1.0, gt=0, le=100)
    seed: int | None = Field(None, ge=0)
    sim: dict[str, Any] = Field(default_factory=dict)
    faults: EmulatorFaults = Field(default_factory=EmulatorFaults)


class KebaOptions(BaseModel):
    """``[adapter.options]`` of ``kind = "keba"``. Times are seconds of robot (virtual) time
    unless they say host.

    Attributes
    ----------
    host : str or None
        Controller address (required unless ``emulate``).
    port : int
        Controller TCP port.
    connect_timeout_s, reply_timeout_s : float
        Host seconds to connect / for each reply.
    done_margin_s : float
        Host seconds allowed for DONE beyond 1.5 × the predicted motion time.
    silence_timeout_s : float
        No IMU sample for this long is an error (host s; at least 0.1 s).
    fs_hz : float
        Output rate of both modules and of the recordings, Hz (paper: 200).
    pre_s : float
        Rest recorded before RUN, s (the features find the motion start after it).
    ring_s : float
        Recorded after the motion ends, s (paper: the frame rings ≈ 3 s).
    window_s : float
        Shortest recording, s (paper: 6).
    align_tolerance_s : float
        Largest accepted lag between the platform IMU and the commanded motion, s.
    rate_tolerance : float
        Largest relative deviation of an IMU's delivered rate before the trial fails.
    drift_tolerance : float
        Relative rate deviation above which a stream is resampled on its fitted clock.
    clock_jitter_s : float
        Arrival-latency spread of the USB bridges, host s (raise above 16 ms behind FTDI).
    max_corrupt_fraction : float
        Largest share of corrupt frames (bad checksum, truncated: each a lost sample) an IMU
        may deliver before the trial fails. Ours: 5 %; garbage between frames costs nothing.
    imu_frame, imu_robot : ImuPortOptions
        IMU #1 (frame) and #2 (moving platform).
    emulate : bool
        Start the in-process emulator and use it instead of the hardware.
    emulator : EmulatorOptions
        Its settings.
    """

    model_config = _Strict
    host: str | None = None
    port: int = Field(5050, ge=1, le=65535)
    connect_timeout_s: float = Field(3.0, gt=0)
    reply_timeout_s: float = Field(2.0, gt=0)
    done_margin_s: float = Field(5.0, ge=0)
    silence_timeout_s: float = Field(0.5, gt=0)
    fs_hz: float = Field(200.0, gt=0)
    pre_s: float = Field(0.5, ge=0.1)
    ring_s: float = Field(3.0, ge=0)
    window_s: float = Field(6.0, gt=0)
    align_tolerance_s: float = Field(0.1, gt=0)
    rate_tolerance: float = Field(0.25, gt=0, lt=1)
    drift_tolerance: float = Field(0.005, ge=0, lt=1)
    clock_jitter_s: float = Field(0.002, gt=0)
    max_corrupt_fraction: float = Field(0.05, ge=0, le=1)
    imu_frame: ImuPortOptions = Field(default_factory=ImuPortOptions)
    imu_robot: ImuPortOptions = Field(default_factory=ImuPortOptions)
    emulate: bool = False
    emulator: EmulatorOptions = Field(default_factory=EmulatorOptions)

    @model_validator(mode="after")
    def _site_needs_addresses(self) -> KebaOptions:
        if not self.emulate:
            if not self.host:
                raise ValueError("host: required key is missing (the controller's address, "
                                 "or emulate = true)")
            for name in ("imu_frame", "imu_robot"):
                if not getattr(self, name).port:
                    raise ValueError(f"{name}.port: required key is missing (e.g. '/dev/ttyUSB0')")
        return self


def _describe(error: Mapping[str, Any]) -> str:
    """One pydantic error as ``adapter.options.<key>: <what>, got <value>``."""
    loc = ".".join([_PREFIX, *(str(p) for p in error["loc"])])
    kind = error["type"]
    if kind == "extra_forbidden":
        return f"{loc}: unknown key"
    if kind == "value_error":
        return f"{_PREFIX}.{str(error['msg']).removeprefix('Value error, ')}"
    text = str(error["msg"]).replace("Input should be", "must be")
    return f"{loc}: {text}, got {error.get('input')!r}"


def parse_options(options: Mapping[str, Any] | None) -> KebaOptions:
    """Validate ``[adapter.options]``; ValueError with one line naming the first bad key."""
    if options is not None and not isinstance(options, Mapping):
        raise ValueError(f"{_PREFIX}: must be a table, got {options!r}")
    try:
        return KebaOptions.model_validate(dict(options or {}))
    except ValidationError as exc:
        errors = exc.errors()
        more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
        raise ValueError(_describe(errors[0]) + more) from None


# --------------------------------------------------------------------------- alignment


def xcorr_lag(x: NDArray[np.float64], y: NDArray[np.float64], max_lag: int) -> tuple[int, float]:
    """Lag (samples) maximising ``|corr(x[k], y[k − lag])|`` within ``±max_lag``, and that correlation.

    A positive lag means ``x`` happens later than ``y``.
    """
    x = (x - x.mean()) / (x.std() or 1.0)
    y = (y - y.mean()) / (y.std() or 1.0)
    n = len(x)
    best, best_c = 0, 0.0
    for lag in range(-max_lag, max_lag + 1):
        a, b = (x[lag:], y[: n - lag]) if lag >= 0 else (x[: n + lag], y[-lag:])
        c = float(np.sum(a * b)) / n  # biased estimate: short overlaps do not win
        if abs(c) > abs(best_c):
            best, best_c = lag, c
    return best, best_c


# --------------------------------------------------------------------------- the adapter


class KebaAdapter:
    """Trials on the KEBA rig (or its emulator). Build it with :func:`from_config`.

    Parameters
    ----------
    options : KebaOptions
        Validated ``[adapter.options]``.
    envelope : SafetyEnvelope
        Safety limits (``[safety]``).
    path : DoorPath
        The cell's path (``[cell]``), for the commanded motion of the alignment check.
    dwell_s : float
        Dwell at each end, s.
    n_cycles : int
        PPM cycles per repeat (paper: 4).
    emulator : RigEmulator, optional
        A started emulator the adapter owns (closed with the adapter).
    """

    def __init__(
        self,
        options: KebaOptions,
        *,
        envelope: SafetyEnvelope,
        path: DoorPath,
        dwell_s: float = DEFAULT_DWELL_S,
        n_cycles: int = 4,
        emulator: RigEmulator | None = None,
    ) -> None:
        self.options = options
        self.envelope = envelope
        self.path = path
        self.dwell_s = dwell_s
        self.n_cycles = n_cycles
        self.emulator = emulator
        self.time_scale = emulator.speedup if emulator is not None else 1.0
        self.clock = emulator.clock if emulator is not None else SYSTEM_CLOCK
        host, port = (emulator.host, emulator.port) if emulator else (options.host or "", options.port)
        self.client = ControllerClient(
            host, port, envelope=envelope, connect_timeout_s=options.connect_timeout_s,
            reply_timeout_s=options.reply_timeout_s, time_scale=self.time_scale,
            name="emulated controller" if emulator else "controller", clock=self.clock)
        self._readers: dict[str, ImuReader] = {}
        self.trials_run = 0

    # ------------------------------------------------------------------ contract

    def run_trial(self, params: MotionParams, *, repeats: int) -> list[Recording]:
        """Run one trial of ``repeats`` repeats on the rig.

        Parameters
        ----------
        params : MotionParams
            ``(v, a, j)`` in mm/s, mm/s², mm/s³.
        repeats : int
            Repeats, >= 1.

        Returns
        -------
        list of Recording
            ``fs_hz`` platform and frame Y accelerations (m/s²) on one clock; ``meta`` holds
            the controller's DONE times, the window, the alignment check and per-IMU counts.

        Raises
        ------
        EnvelopeViolation
            Outside the safety envelope; nothing was sent.
        AdapterError
            Anything else that makes the trial unusable, one line saying what.
        """
        self.envelope.check(params)
        if isinstance(repeats, bool) or not isinstance(repeats, int) or repeats < 1:
            raise ValueError(f"repeats must be an integer >= 1, got {repeats!r}")
        trial = self.trials_run
        self.trials_run += 1
        self._ensure_readers()
        if not self.client.connected:
            self.client.connect()
        self.client.sync_clock()
        self.client.set_params(params)
        out = []
        for k in range(repeats):
            try:
                out.append(self._repeat(params, trial, k))
            except AdapterError as exc:
                message = f"repeat {k + 1}/{repeats}: {exc}"
                try:
                    wrapped = type(exc)(message)  # keep the kind (ControllerError, ...)
                except TypeError:
                    wrapped = AdapterError(message)
                raise wrapped from exc
        return out

    def close(self) -> None:
        """Close the link, the readers and an owned emulator; safe to call twice."""
        self.client.close()
        for reader in self._readers.values():
            reader.close()
        self._readers = {}
        if self.emulator is not None:
            self.emulator.close()

    def __enter__(self) -> KebaAdapter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ one repeat

    def _host_s(self, virtual_s: float) -> float:
        return virtual_s / self.time_scale

    def _ensure_readers(self) -> None:
        """Open both readers; reopen a reader whose port failed (a replugged device)."""
        o = self.options
        ports = self.emulator.imu_ports if self.emulator is not None else {
            "frame": o.imu_frame.port or "", "robot": o.imu_robot.port or ""}
        for name, imu in (("frame", o.imu_frame), ("robot", o.imu_robot)):
            reader = self._readers.get(name)
            if reader is not None:
                try:
                    reader.check_health()
                    continue
                except AdapterError:
                    reader.close()
            self._readers[name] = ImuReader(
                ports[name], baud=imu.baud, mode=imu.mode, range_g=float(imu.range_g),
                rate_hz=o.fs_hz * self.time_scale, name=name,
                silence_timeout_s=max(0.1, o.silence_timeout_s), jitter_s=o.clock_jitter_s,
                clock=self.clock).open()
        deadline = self.clock.now() + max(0.1, 4 * self._host_s(1.0 / o.fs_hz)) + 0.2
        for reader in self._readers.values():  # the first frames after opening
            while reader.stats.frames == 0 and self.clock.now() < deadline:
                self.clock.sleep(0.005)

    def _repeat(self, params: MotionParams, trial: int, k: int) -> Recording:
        o = self.options
        readers = self._readers
        cycle = pick_place_cycle(self.path, params.v, params.a, params.j, self.dwell_s)
        motion_s = self.n_cycles * cycle.period_s
        for reader in readers.values():
            reader.start_capture()
        try:
            self._wait_healthy(self._host_s(o.pre_s))
            self.client.run(self.n_cycles)
            done_timeout = self._host_s(1.5 * motion_s + 2.0) + o.done_margin_s
            t_start, t_stop = self.client.wait_done(done_timeout, poll=self._check_readers)
            # Until both streams have delivered past the window's end: ring_s after the stop,
            # plus a margin for the USB/OS latency of the last samples (ours: 30 ms or 4 samples).
            window_end = self.client.to_host_s(t_stop + o.ring_s + 2.0 / o.fs_hz)
            margin = max(0.03, self._host_s(4.0 / o.fs_hz))
            self._wait_healthy(window_end + margin - self.clock.now())
            while min(r.last_sample_s for r in readers.values()) < window_end + margin:
                self._wait_healthy(0.005)
        finally:
            caps = {}
            errors = []
            for name, reader in readers.items():
                try:
                    caps[name] = reader.stop_capture()
                except AdapterError as exc:
                    errors.append(str(exc))
        if errors:
            raise AdapterError("; ".join(errors))
        return self._recording(caps, params, cycle, t_start, t_stop, trial, k)

    def _check_readers(self) -> None:
        for reader in self._readers.values():
            reader.check_health()

    def _wait_healthy(self, seconds: float) -> None:
        """Sleep ``seconds`` (host), checking both IMUs every 20 ms."""
        deadline = self.clock.now() + max(0.0, seconds)
        while True:
            self._check_readers()
            left = deadline - self.clock.now()
            if left <= 0:
                return
            self.clock.sleep(min(0.02, left))

    def _recording(self, caps: dict[str, ImuCapture], params: MotionParams, cycle: PickPlaceCycle,
                   t_start: float, t_stop: float, trial: int, k: int) -> Recording:
        """Both captures on one uniform grid, cut to the window, alignment checked."""
        o = self.options
        fs = o.fs_hz
        w0 = t_start - o.pre_s  # controller (virtual) s
        window = max(o.window_s, o.pre_s + (t_stop - t_start) + o.ring_s)
        n = round(window * fs)
        grid_virtual = w0 + np.arange(n) / fs
        grid_host = np.array([self.client.to_host_s(t) for t in (grid_virtual[0], grid_virtual[-1])])
        grid_host = np.linspace(grid_host[0], grid_host[1], n)
        signals, info = {}, {}
        for name, cap in caps.items():
            imu = o.imu_robot if name == "robot" else o.imu_frame
            cap.check_rate(o.rate_tolerance)
            corrupt = cap.stats.get("corrupt", 0) / max(1, cap.stats.get("corrupt", 0) + cap.n_samples)
            if corrupt > o.max_corrupt_fraction:
                raise AdapterError(
                    f"IMU {name}: {100 * corrupt:.1f} % corrupt frames (bad checksum or truncated; "
                    f"limit {100 * o.max_corrupt_fraction:g} %): check the cable, baud and grounding")
            times, resampled = cap.sample_times(o.drift_tolerance)
            acc = select_axis(cap.sample_at(grid_host, o.drift_tolerance), imu.axis, imu.sign)
            missing = np.isnan(acc)
            if missing.any():
                covered = [(t - grid_host[0]) * self.time_scale for t in (times[0], times[-1])]
                raise AdapterError(
                    f"IMU {name}: capture covers {covered[0]:.2f}–{covered[1]:.2f} s of the "
                    f"0–{window:.2f} s window ({int(missing.sum())} samples missing: stream stopped?)")
            signals[name] = acc
            info[name] = {**cap.summary(), "resampled": resampled,
                          "saturated": bool(cap.stats.get("saturated", 0))}
        # Alignment check: the platform signal against the commanded motion (same clock).
        t_motion = grid_virtual - t_start
        commanded = np.where((t_motion >= 0) & (t_motion <= t_stop - t_start),
                             cycle.sample(np.clip(t_motion, 0, None)).acc_mm_s2[:, 1] * 1e-3, 0.0)
        # The cyclic motion is antisymmetric over half a period (docs/method.md §2): an inverted
        # signal matches the commanded one shifted by T/2, so search lags below T/4 only.
        max_lag = max(1, round(min(0.25 * cycle.period_s, max(0.5, 3 * o.align_tolerance_s)) * fs))
        lag, corr = xcorr_lag(signals["robot"], commanded, max_lag)
        if corr < -0.5:
            raise AdapterError(
                f"IMU robot: correlates {corr:.2f} with the commanded motion: its sign is inverted "
                f"(set adapter.options.imu_robot.sign = {-o.imu_robot.sign})")
        if abs(lag) / fs > o.align_tolerance_s:
            raise AdapterError(
                f"IMU robot: platform signal is {lag / fs:+.3f} s off the controller's motion "
                f"times (tolerance {o.align_tolerance_s:g} s): clocks out of sync")
        frame_lag, frame_corr = xcorr_lag(signals["frame"], signals["robot"], max_lag)
        meta: dict[str, Any] = {
            "adapter": "keba",
            "trial_index": trial,
            "repeat_index": k,
            "params": params.as_dict(),
            "reached": {"v_peak": cycle.move.v_peak, "a_peak": cycle.move.a_peak},
            "t_start_s": t_start,
            "t_stop_s": t_stop,
            "window_start_s": w0,
            "lead_in_s": o.pre_s,
            "motion_stop_s": o.pre_s + (t_stop - t_start),
            "window_s": n / fs,
            "cycle_time_commanded_s": cycle.period_s,
            "platform_lag_s": lag / fs,
            "platform_corr": corr,
            "frame_lag_s": frame_lag / fs,
            "frame_corr": frame_corr,
            "imu": info,
            "saturated": {name: info[name]["saturated"] for name in info},
            "controller": self.client.describe(),
        }
        if self.emulator is not None:
            meta["emulator"] = self.emulator.describe()
        return Recording(fs, signals["robot"], signals["frame"], self.n_cycles, meta)


def from_config(config: Mapping[str, Any]) -> KebaAdapter:
    """Build the KEBA adapter from a whole campaign config (plain dict).

    Reads ``[adapter.options]`` (validated by :func:`parse_options`), ``[safety]``
    (:meth:`SafetyEnvelope.from_config`), ``[cell]`` (``path_mm``, ``blend_radius_mm``,
    ``dwell_s``, ``n_cycles``) and ``[campaign].seed``. With ``emulate = true`` it starts the
    in-process :class:`RigEmulator` (a simulated cell built from the same ``[cell]`` and
    ``emulator.sim``), which the adapter closes with itself. Nothing is connected yet: the
    first trial connects.

    Raises
    ------
    ValueError
        A bad option, one line naming ``adapter.options.<key>`` (or ``safety.<key>``).
    """
    adapter = dict(config.get("adapter") or {})
    options = parse_options(adapter.get("options"))
    envelope = SafetyEnvelope.from_config(config)
    cell = dict(config.get("cell") or {})
    path_mm = cell.get("path_mm", PAPER_PATH_MM)
    path = DoorPath(path_mm, float(cell.get("blend_radius_mm", DEFAULT_BLEND_RADIUS_MM)))
    dwell_s = float(cell.get("dwell_s", DEFAULT_DWELL_S))
    n_cycles = cell.get("n_cycles", 4)
    if isinstance(n_cycles, bool) or not isinstance(n_cycles, int) or n_cycles < 1:
        raise ValueError(f"cell.n_cycles must be an integer >= 1, got {n_cycles!r}")
    emulator = None
    if options.emulate:
        from adapters.simulated import SimulatedCell
        from adapters.simulated import parse_options as parse_sim_options

        em = options.emulator
        seed = em.seed if em.seed is not None else int((config.get("campaign") or {}).get("seed", 0))
        sim = parse_sim_options(em.sim)
        if sim.fs_hz != options.fs_hz:
            raise ValueError(f"{_PREFIX}.emulator.sim.fs_hz = {sim.fs_hz:g} must equal "
                             f"{_PREFIX}.fs_hz = {options.fs_hz:g}")
        sim_cell = SimulatedCell(sim, path_mm=path_mm,
                                 blend_radius_mm=path.blend_radius_mm, dwell_s=dwell_s,
                                 n_cycles=n_cycles, seed=seed)
        emulator = RigEmulator(
            sim_cell, speedup=em.speedup, faults=em.faults, seed=seed,
            imu_mode={"frame": options.imu_frame.mode, "robot": options.imu_robot.mode},
            range_g={"frame": float(options.imu_frame.range_g), "robot": float(options.imu_robot.range_g)},
            mount_sign={"frame": options.imu_frame.sign, "robot": options.imu_robot.sign},
            limits=envelope).start()
    return KebaAdapter(options, envelope=envelope, path=path, dwell_s=dwell_s, n_cycles=n_cycles,
                       emulator=emulator)
