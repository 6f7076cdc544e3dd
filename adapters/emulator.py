"""The rig without the rig: a controller emulator on 127.0.0.1 and two IMUs on pseudo-terminals.

:class:`RigEmulator` serves the controller protocol of ``docs/controller-protocol.md`` on an
ephemeral TCP port of 127.0.0.1 and streams WitMotion frames (or ``t,ax,ay,az`` lines) for
the frame IMU (#1) and the platform IMU (#2) into two pseudo-terminals (``os.openpty``),
whose slave paths a pyserial reader opens like ``/dev/ttyUSB0``. The physics is the
simulated cell's (:class:`adapters.simulated.SimulatedCell`): a ``RUN`` asks the cell for one
repeat of the commanded parameters and plays its platform and frame signals into the
streams on the emulator's clock; between runs the sensors rest (bias + noise).

Time runs ``speedup`` times faster than the emulator's clock (1 = real time, 200 Hz per IMU);
the controller's clock, the DONE times and the IMU sample instants are all on that virtual
clock (``virtual s = speedup · clock s``), so a test sees a 6 s trial in 6/speedup s.

The clock is a :class:`~adapters.clock.TickClock` (:attr:`RigEmulator.clock`, which the
client and the readers are given too): the emulator moves it one tick of ``TICK_S`` at a
time, at most at the host's pace, and holds it while a command waits to be answered or an
IMU port a reader has opened still holds unread bytes. A starved process therefore sees its rig slow
down, never a silent IMU or a late reply that the rig did not cause. Given the host's clock
(``clock=SYSTEM_CLOCK``) the emulator runs in real time instead.

Faults (:class:`EmulatorFaults`) are injected where the real ones happen: garbage bytes,
truncated frames and bad checksums in the byte stream, an IMU that goes silent or whose pty
closes mid-trial, a controller that refuses connections, stops replying, answers ERR or
echoes other parameters.
"""

from __future__ import annotations

import contextlib
import fcntl
import logging
import math
import os
import select
import socket
import struct
import termios
import threading
import tty
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from adapters.clock import Clock, Pacer, TickClock
from adapters.contract import MotionParams
from adapters.controller import MAX_CYCLES, PROTOCOL, PROTOCOL_VERSION, format_number
from adapters.envelope import SafetyEnvelope
from adapters.imu import (
    DEFAULT_RANGE_G,
    HEADER,
    KNOWN_TYPES,
    TYPE_ANGLE,
    TYPE_GYRO,
    encode_acc_frame,
    encode_frame,
    encode_text_line,
)

logger = logging.getLogger("quietframe.emulator")

G0 = 9.80665  # m/s² per g
# Ours: the streamer wakes every 5 ms of host time (below the reader's 30 ms gap threshold).
TICK_S = 0.005
# Ours: noise of the non-motion axes and of rest, g (MPU9250: 300 µg/√Hz over ~50 Hz ≈ 2 mg).
REST_NOISE_G = 0.002
Verb = Literal["GREETING", "SET", "RUN", "STATUS", "STOP", "DONE"]
Target = Literal["robot", "frame", "both"]
IMU_NAMES = ("frame", "robot")


class EmulatorFaults(BaseModel):
    """What goes wrong, on purpose. Every knob off by default.

    Attributes
    ----------
    garbage_fraction : float
        Share of each IMU stream's bytes that is random garbage, inserted between frames
        (bursts, 1 in 20 starting with a fake 0x55 header), in [0, 0.9).
    truncate_fraction, bad_checksum_fraction : float
        Share of frames cut short at a random byte / sent with a wrong checksum.
    imu_fault : {"robot", "frame", "both"}
        Which IMU the silence and close faults hit.
    imu_silent_after_s : float or None
        The IMU stops sending this long (virtual s) after a RUN's motion start, for good.
    imu_close_after_s : float or None
        The IMU's pty is closed this long after a RUN's motion start.
    refuse_connection : bool
        Nothing listens on the port (connection refused).
    silent_from : {"GREETING", "SET", "RUN", "STATUS", "STOP", "DONE"} or None
        From the first such command on, the controller replies nothing (``GREETING``: not
        even the greeting; ``DONE``: RUN gets OK, never DONE).
    err_on : same or None
        That command is answered ``ERR <err_reason>`` (``DONE``: the motion aborts halfway
        with ``ERR`` instead of ``DONE``).
    err_reason : str
        Text of the injected ERR.
    echo_factor : float
        The SET echo reports ``v · echo_factor`` (1: faithful).
    greeting : str or None
        Replace the greeting line (e.g. another protocol version).
    other_frames : bool
        Also send gyro and angle frames, as a factory-configured module does.
    """

    model_config = ConfigDict(extra="forbid", validate_assignment=True)
    garbage_fraction: float = Field(0.0, ge=0, lt=0.9)
    truncate_fraction: float = Field(0.0, ge=0, le=1)
    bad_checksum_fraction: float = Field(0.0, ge=0, le=1)
    imu_fault: Target = "both"
    imu_silent_after_s: float | None = Field(None, ge=0)
    imu_close_after_s: float | None = Field(None, ge=0)
    refuse_connection: bool = False
    silent_from: Verb | None = None
    err_on: Verb | None = None
    err_reason: str = "emulated fault"
    echo_factor: float = Field(1.0, gt=0)
    greeting: str | None = None
    other_frames: bool = False


class PtyImu:
    """One emulated serial module: a pty whose master side this object writes.

    Parameters
    ----------
    name : str
        ``"frame"`` or ``"robot"``.

    Attributes
    ----------
    path : str
        Slave device path for the reader (pyserial opens it like a USB-UART).
    received : bytearray
        Bytes the reader wrote to the module (configuration commands).
    frames_written, frames_lost, bytes_written : int
        Stream counts (``frames_lost``: the pty buffer was full, as a UART overrun).
    """

    def __init__(self, name: str) -> None:
        self.name = name
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)  # before any reader opens it: no echo, no line editing
        os.set_blocking(self.master, False)
        self.path = os.ttyname(self.slave)
        self.received = bytearray()
        self.frames_written = self.frames_lost = self.bytes_written = 0
        self.closed = False

    def write(self, data: bytes, frames: int) -> None:
        """Write ``data`` (``frames`` frames) to the master side; drops it if the buffer is full."""
        if self.closed or not data:
            return
        try:
            n = os.write(self.master, data)
        except BlockingIOError:
            self.frames_lost += frames
            return
        except OSError:
            return
        self.bytes_written += n
        self.frames_written += frames if n == len(data) else 0
        self.frames_lost += 0 if n == len(data) else frames

    def reader_behind(self) -> bool:
        """Whether a reader is attached and has not read everything written yet.

        A reader counts as attached once it took bytes off the port (read or flushed them):
        before that, the port fills up unread and must not hold the clock."""
        if self.closed:
            return False
        unread = unread_bytes(self.slave)
        return unread > 0 and self.bytes_written > unread

    def poll_received(self) -> None:
        """Collect what the reader wrote (configuration commands)."""
        if self.closed:
            return
        with contextlib.suppress(BlockingIOError, OSError):
            while chunk := os.read(self.master, 4096):
                self.received += chunk

    def close_master(self) -> None:
        """Close the master side: the reader sees the device vanish."""
        if not self.closed:
            self.closed = True
            os.close(self.master)

    def close(self) -> None:
        """Close both sides; safe to call twice."""
        self.close_master()
        if self.slave >= 0:
            os.close(self.slave)
            self.slave = -1


@dataclass
class _Playback:
    """A RUN being played into the streams: sample ``k0`` onwards, virtual clock."""

    seq: int
    k0: int
    robot_m_s2: np.ndarray  # (n,) platform Y
    frame_m_s2: np.ndarray  # (n,) frame Y
    t_start_s: float
    t_stop_s: float
    fault_at_s: float | None  # IMU silence/close instant
    fault_kind: str  # "silent" or "close", fixed when the RUN started
    fault_target: str  # "robot", "frame" or "both"
    err_at_s: float | None  # injected mid-run ERR
    finished: bool = False


class RigEmulator:
    """Controller emulator on 127.0.0.1 plus two pty IMUs, driven by the simulated cell.

    ``__init__`` only stores; :meth:`start` opens the port and the ptys and starts the
    threads; :meth:`close` stops and joins them. Usable as a context manager.

    Parameters
    ----------
    cell : SimulatedCell, optional
        Physics; default ``SimulatedCell(seed=seed)`` (the paper's cell).
    speedup : float
        Virtual seconds per host second (> 0).
    faults : EmulatorFaults, optional
        Injected faults; may be replaced between trials (``emulator.faults = ...``).
    imus : bool
        Stream the two IMUs (False: controller only).
    imu_mode : {"witmotion", "text"} or mapping
        Wire format of both IMUs, or ``{"robot": ..., "frame": ...}``.
    range_g : float or mapping
        The modules' full scale, g (both, or per IMU).
    mount_sign : mapping
        ``{"robot": ±1, "frame": ±1}``: sensor Y = sign · world Y (a module mounted rotated).
    limits : SafetyEnvelope, optional
        The controller's own limits (ERR beyond them); default the robot limits.
    seed : int
        Seed of the noise and fault streams.
    name : str
        Controller name in the greeting.
    clock : Clock, optional
        The time base: default a new :class:`~adapters.clock.TickClock` this emulator paces
        (module docstring); another clock (e.g. ``SYSTEM_CLOCK``) is only read.
    """

    def __init__(
        self,
        cell: Any = None,
        *,
        speedup: float = 1.0,
        faults: EmulatorFaults | None = None,
        imus: bool = True,
        imu_mode: str | Mapping[str, str] = "witmotion",
        range_g: float | Mapping[str, float] = DEFAULT_RANGE_G,
        mount_sign: Mapping[str, int] | None = None,
        limits: SafetyEnvelope | None = None,
        seed: int = 0,
        name: str = "emulator",
        clock: Clock | None = None,
    ) -> None:
        if not (math.isfinite(speedup) and speedup > 0):
            raise ValueError(f"speedup must be > 0, got {speedup!r}")
        if cell is None:
            from adapters.simulated import SimulatedCell

            cell = SimulatedCell(seed=seed)
        self.cell = cell
        self.speedup = float(speedup)
        self.faults = faults or EmulatorFaults()
        self.fs_hz = float(cell.options.fs_hz)
        self.use_imus = imus
        self.imu_mode = {n: imu_mode for n in IMU_NAMES} if isinstance(imu_mode, str) else dict(imu_mode)
        self.range_g = ({n: float(range_g) for n in IMU_NAMES} if isinstance(range_g, int | float)
                        else {n: float(range_g[n]) for n in IMU_NAMES})
        for mode in self.imu_mode.values():
            if mode not in ("witmotion", "text"):
                raise ValueError(f"imu_mode must be 'witmotion' or 'text', got {mode!r}")
        self.mount_sign = {"robot": 1, "frame": 1, **dict(mount_sign or {})}
        self.limits = limits or SafetyEnvelope()
        self.seed = seed
        self.name = name
        self.clock: Clock = clock if clock is not None else TickClock()
        self.host = "127.0.0.1"
        self.port = 0
        self.imus: dict[str, PtyImu] = {}
        self.received: list[str] = []  # every command line the controller got
        self.connections = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._paused = threading.Event()
        self._threads: list[threading.Thread] = []
        self._server: socket.socket | None = None
        self._conns: set[socket.socket] = set()
        self._busy = False  # a command is being answered: the paced clock holds
        self._epoch = 0.0
        self._next_k = 0
        self._params: MotionParams | None = None
        self._play: _Playback | None = None
        self._last_cycles = 0
        self._rest_m_s2 = {"robot": 0.0, "frame": 0.0}
        self._silent_from_s: dict[str, float] = {}
        self._rng = np.random.default_rng([seed, 0xE3])

    # ---------------------------------------------------------------- lifecycle

    def start(self) -> RigEmulator:
        """Bind 127.0.0.1:0, open the ptys, start the server and streamer threads."""
        if self._threads:
            return self
        self._epoch = self.clock.now()
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.bind((self.host, 0))
        self.port = sock.getsockname()[1]
        if self.faults.refuse_connection:
            sock.close()  # the port is known, nothing listens: connection refused
        else:
            sock.listen(2)
            sock.settimeout(0.05)
            self._server = sock
            self._spawn(self._serve, "emulator-controller")
        if self.use_imus:
            self.imus = {name: PtyImu(name) for name in IMU_NAMES}
            self._next_k = self._k_now()
        self._spawn(self._tick, "emulator-clock")
        return self

    def close(self) -> None:
        """Stop and join the threads, close the port and the ptys; safe to call twice."""
        self._stop.set()
        if isinstance(self.clock, TickClock):
            self.clock.release()  # nobody drives it any more: let waiters go on in real time
        for thread in self._threads:
            thread.join(timeout=2.0)
        self._threads = []
        if self._server is not None:
            self._server.close()
            self._server = None
        for imu in self.imus.values():
            imu.close()

    def __enter__(self) -> RigEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def imu_ports(self) -> dict[str, str]:
        """``{"frame": pty path, "robot": pty path}``."""
        return {name: imu.path for name, imu in self.imus.items()}

    def pause_imus(self, paused: bool = True) -> None:
        """Hold (or resume) both IMU streams; held samples are skipped, not sent late."""
        if paused:
            self._paused.set()
        else:
            self._paused.clear()

    @property
    def threads_alive(self) -> int:
        """The emulator's own threads still running (0 after :meth:`close`)."""
        return sum(thread.is_alive() for thread in self._threads)

    def virtual_time(self) -> float:
        """The emulator's clock (controller and IMUs), virtual s."""
        return (self.clock.now() - self._epoch) * self.speedup

    def describe(self) -> dict[str, Any]:
        """Plain facts for ``Recording.meta``."""
        return {"emulated": True, "speedup": self.speedup, "imu_mode": self.imu_mode,
                "faults": self.faults.model_dump(exclude_defaults=True),
                "imu_frames_lost": {n: i.frames_lost for n, i in self.imus.items()}}

    def _spawn(self, target: Any, name: str) -> None:
        thread = threading.Thread(target=target, name=name, daemon=True)
        thread.start()
        self._threads.append(thread)

    def _k_now(self) -> int:
        return math.floor(self.virtual_time() * self.fs_hz)

    # ---------------------------------------------------------------- controller

    def _serve(self) -> None:
        assert self._server is not None
        while not self._stop.is_set():
            try:
                conn, _ = self._server.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            self.connections += 1
            self._conns.add(conn)
            try:
                self._handle(conn)
            except OSError as exc:
                logger.info("emulator: connection ended: %s", exc)
            finally:
                self._conns.discard(conn)
                self._busy = False
                conn.close()
                with self._lock:
                    if self._play is not None and not self._play.finished:
                        self._cut_playback()  # fail-safe: no listening client, no motion

    def _handle(self, conn: socket.socket) -> None:
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        silent = self.faults.silent_from == "GREETING"
        if not silent:
            greeting = self.faults.greeting or f"{PROTOCOL} {PROTOCOL_VERSION} {self.name}"
            conn.sendall((greeting + "\n").encode())
        buf = b""
        while not self._stop.is_set():
            for line in self._run_events():
                if not silent:
                    conn.sendall((line + "\n").encode())
            ready, _, _ = select.select([conn], [], [], TICK_S)
            if not ready:
                continue
            self._busy = True
            data = conn.recv(4096)
            if not data:
                return
            buf += data
            while b"\n" in buf:
                raw, _, buf = buf.partition(b"\n")
                line = raw.decode("ascii", "replace").strip()
                self.received.append(line)
                words = line.split()
                verb = words[1] if len(words) > 1 else ""
                silent = silent or self.faults.silent_from == verb
                replies = self._command(words)
                if not silent:
                    conn.sendall("".join(r + "\n" for r in replies).encode())
            self._busy = False

    def _command(self, words: list[str]) -> list[str]:
        """Replies to one command line (already split)."""
        if len(words) < 2 or not words[0].isdigit():
            return [f"0 ERR malformed command {' '.join(words)!r}"]
        seq, verb, args = words[0], words[1], words[2:]
        if self.faults.err_on == verb:
            return [f"{seq} ERR {self.faults.err_reason}"]
        try:
            pairs = dict(w.split("=", 1) for w in args)
        except ValueError:
            return [f"{seq} ERR malformed arguments"]
        with self._lock:
            running = self._play is not None and not self._play.finished
            if verb == "STATUS":
                p = self._params
                v, a, j = (p.v, p.a, p.j) if p else (math.nan,) * 3
                return [f"{seq} OK state={'RUNNING' if running else 'IDLE'} t={self.virtual_time():.6f} "
                        f"cycles={self._cycles_done()} v={format_number(v)} a={format_number(a)} "
                        f"j={format_number(j)}"]
            if verb == "STOP":
                out = []
                if running:
                    assert self._play is not None
                    out.append(f"{self._play.seq} ERR stopped")
                    self._cut_playback()
                return [*out, f"{seq} OK state=IDLE"]
            if verb == "SET":
                if running:
                    return [f"{seq} ERR busy: SET while running"]
                try:
                    params = MotionParams(float(pairs["v"]), float(pairs["a"]), float(pairs["j"]))
                except (KeyError, ValueError) as exc:
                    return [f"{seq} ERR bad parameters: {exc}"]
                bad = self.limits.violations(params)
                if bad:
                    return [f"{seq} ERR {bad[0]}"]
                self._params = params
                return [f"{seq} OK v={format_number(params.v * self.faults.echo_factor)} "
                        f"a={format_number(params.a)} j={format_number(params.j)}"]
            if verb == "RUN":
                if running:
                    return [f"{seq} ERR busy: already running"]
                if self._params is None:
                    return [f"{seq} ERR no parameters: SET first"]
                try:
                    n = int(pairs["n"])
                except (KeyError, ValueError):
                    return [f"{seq} ERR RUN needs n=<cycles>"]
                if not 1 <= n <= MAX_CYCLES:
                    return [f"{seq} ERR n={n} outside 1..{MAX_CYCLES}"]
                params = self._params
        if verb != "RUN":
            return [f"{seq} ERR unknown command {verb!r}"]
        # Simulate outside the lock, so the IMU streams never stall on the physics.
        self.cell.n_cycles = n
        rec = self.cell.run_trial(params, repeats=1)[0]
        with self._lock:
            self._start_playback(int(seq), n, rec)
        return [f"{seq} OK n={n}"]

    def _start_playback(self, seq: int, n_cycles: int, rec: Any) -> None:
        """Schedule the simulated repeat ``rec`` from the next sample on (lock held)."""
        k0 = self._k_now() + 2
        t0 = k0 / self.fs_hz
        t_start, t_stop = t0 + rec.meta["lead_in_s"], t0 + rec.meta["motion_stop_s"]
        f = self.faults
        after = f.imu_silent_after_s if f.imu_silent_after_s is not None else f.imu_close_after_s
        err_at = 0.5 * (t_start + t_stop) if f.err_on == "DONE" else None
        kind = "close" if f.imu_close_after_s is not None else "silent"
        self._play = _Playback(seq, k0, rec.robot_acc, rec.frame_acc, t_start, t_stop,
                               None if after is None else t_start + after, kind, f.imu_fault, err_at)
        self._last_cycles = n_cycles
        lead = max(1, int(0.2 * self.fs_hz))
        self._rest_m_s2 = {"robot": float(np.mean(rec.robot_acc[:lead])),
                           "frame": float(np.mean(rec.frame_acc[:lead]))}

    def _cut_playback(self) -> None:
        """Stop the motion now (lock held): the rest of the playback is dropped."""
        play = self._play
        if play is None:
            return
        keep = max(0, self._k_now() - play.k0)
        play.robot_m_s2, play.frame_m_s2 = play.robot_m_s2[:keep], play.frame_m_s2[:keep]
        play.finished = True

    def _cycles_done(self) -> int:
        play = self._play
        if play is None:
            return 0
        if play.finished:
            return self._last_cycles
        span = max(play.t_stop_s - play.t_start_s, 1e-9)
        frac = (self.virtual_time() - play.t_start_s) / span
        return int(np.clip(math.floor(frac * self._last_cycles), 0, self._last_cycles))

    def _run_events(self) -> list[str]:
        """DONE (or the injected mid-run ERR) when its virtual time has come."""
        with self._lock:
            play = self._play
            if play is None or play.finished:
                return []
            now = self.virtual_time()
            if play.err_at_s is not None and now >= play.err_at_s:
                self._cut_playback()
                return [f"{play.seq} ERR {self.faults.err_reason}"]
            if now >= play.t_stop_s:
                play.finished = True
                if self.faults.silent_from == "DONE":
                    return []
                return [f"{play.seq} DONE {play.t_start_s:.6f} {play.t_stop_s:.6f}"]
        return []

    # ---------------------------------------------------------------- clock and IMU streams

    def _tick(self) -> None:
        """Every ``TICK_S``: move a paced clock on (unless held) and send the samples now due."""
        rngs = {name: np.random.default_rng([self.seed, k + 1]) for k, name in enumerate(IMU_NAMES)}
        pacer = Pacer(self.clock, TICK_S) if isinstance(self.clock, TickClock) else None
        while not self._stop.wait(TICK_S):
            if pacer is not None and not pacer.step(self._consumer_behind()):
                continue
            if self.use_imus:
                self._stream(rngs)

    def _consumer_behind(self) -> bool:
        """A command is unanswered, or an IMU port holds bytes its reader has not read."""
        return (self._busy or any(unread_bytes(conn.fileno()) for conn in list(self._conns))
                or any(imu.reader_behind() for imu in self.imus.values()))

    def _stream(self, rngs: dict[str, np.random.Generator]) -> None:
        """Write every sample due since the last call into the IMU streams."""
        k_due = self._k_now()
        if k_due < self._next_k:
            return
        ks = np.arange(self._next_k, k_due + 1)
        self._next_k = k_due + 1
        with self._lock:
            play = self._play
            rest = dict(self._rest_m_s2)
            faults = self.faults
        now = self.virtual_time()
        for name, imu in self.imus.items():
            imu.poll_received()
            if (play is not None and play.fault_at_s is not None and now >= play.fault_at_s
                    and play.fault_target in (name, "both")):
                if play.fault_kind == "close":
                    imu.close_master()
                else:
                    self._silent_from_s.setdefault(name, play.fault_at_s)
            if imu.closed or name in self._silent_from_s or self._paused.is_set():
                continue
            y = self._world_y(name, ks, play, rest[name], rngs[name])
            data = self._encode(name, ks, y, rngs[name], faults)
            imu.write(data, len(ks))

    def _world_y(self, name: str, ks: np.ndarray, play: _Playback | None, rest: float,
                 rng: np.random.Generator) -> np.ndarray:
        """World-Y acceleration (m/s²) at samples ``ks``: the playback, or rest + noise."""
        y = rest + REST_NOISE_G * G0 * rng.standard_normal(len(ks))
        if play is not None:
            signal = play.robot_m_s2 if name == "robot" else play.frame_m_s2
            idx = ks - play.k0
            inside = (idx >= 0) & (idx < len(signal))
            y[inside] = signal[idx[inside]]
        return y

    def _encode(self, name: str, ks: np.ndarray, y_m_s2: np.ndarray, rng: np.random.Generator,
                faults: EmulatorFaults) -> bytes:
        """The bytes of samples ``ks`` of one module, faults applied."""
        sign = self.mount_sign[name]
        noise = REST_NOISE_G * rng.standard_normal((len(ks), 2))
        out = bytearray()
        lam = 11.0 * faults.garbage_fraction / (1.0 - faults.garbage_fraction)
        for i, k in enumerate(ks):
            acc_g = (noise[i, 0], sign * y_m_s2[i] / G0, 1.0 + noise[i, 1])
            text = self.imu_mode[name] == "text"
            if text:
                frame = encode_text_line(k / self.fs_hz, acc_g)
            else:
                frame = encode_acc_frame(acc_g, 25.0, self.range_g[name])
            if faults.bad_checksum_fraction and rng.random() < faults.bad_checksum_fraction:
                frame = frame[:-1] + bytes([(frame[-1] + 1) & 0xFF])
            if faults.truncate_fraction and rng.random() < faults.truncate_fraction:
                frame = frame[: int(rng.integers(1, len(frame)))]
            if lam:
                out += _garbage(rng, int(rng.poisson(lam)))
            out += frame
            if faults.other_frames and not text:
                out += encode_frame(TYPE_GYRO, [0, 0, 0, 0]) + encode_frame(TYPE_ANGLE, [0, 0, 0, 0])
        return bytes(out)


def _garbage(rng: np.random.Generator, n: int) -> bytes:
    """``n`` random bytes; 1 burst in 20 starts with a fake header (0x55 + a known type)."""
    if n <= 0:
        return b""
    junk = bytearray(rng.integers(0, 256, size=n, dtype=np.uint8).tobytes())
    if n >= 2 and rng.random() < 0.05:
        junk[0], junk[1] = HEADER, int(rng.choice(sorted(KNOWN_TYPES)))
    return bytes(junk)


def unread_bytes(fd: int) -> int:
    """Bytes waiting to be read on a tty or socket (``FIONREAD``); 0 when ``fd`` is gone."""
    try:
        return struct.unpack("i", fcntl.ioctl(fd, termios.FIONREAD, b"\0\0\0\0"))[0]
    except OSError:
        return 0
