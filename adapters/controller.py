"""TCP client of the quietframe controller protocol (docs/controller-protocol.md).

The controller runs a small robot program that accepts ``SET v= a= j=``, ``RUN n=``,
``STATUS`` and ``STOP`` with sequence ids and answers ``OK``, ``DONE <t_start> <t_stop>`` or
``ERR <reason>``. This client adds the guarantees the hardware needs: every ``SET`` is checked
against the :class:`~adapters.envelope.SafetyEnvelope` (once on the parameters, once more on
the exact line about to be sent), the echo must equal what was sent, every wait has a
timeout, and a lost link is reconnected once. Deadlines run on an injectable
:class:`~adapters.clock.Clock` (the host's, or the emulator's paced one).
"""

from __future__ import annotations

import logging
import math
import socket
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from adapters.clock import SYSTEM_CLOCK, Clock
from adapters.contract import AdapterError, MotionParams
from adapters.envelope import SafetyEnvelope

logger = logging.getLogger("quietframe.controller")

PROTOCOL = "QUIETFRAME"
PROTOCOL_VERSION = 1
MAX_LINE = 200
MAX_CYCLES = 100
# docs/controller-protocol.md: a KeMotion REAL is IEEE single precision (7 digits); an echo
# may differ by that much and no more.
ECHO_RTOL = 1e-6
# Ours: longest a socket read blocks before the deadline is looked at again (host s); the
# deadline is on the client's clock, which need not run at the host's pace.
RECV_POLL_S = 0.05


class EchoMismatch(AdapterError):
    """The controller stored different parameters than were sent; the trial is aborted."""


class ControllerError(AdapterError):
    """The controller answered ``ERR <reason>``."""


class _LinkLost(Exception):
    """Internal: timeout or closed connection, may be retried once."""


class _ReplyTimeout(_LinkLost):
    """Internal: nothing arrived before the deadline."""


def format_number(x: float) -> str:
    """Shortest text that reads back as the same double (``repr``), e.g. ``2500000.0``."""
    return repr(float(x))


def _parse_pairs(words: list[str]) -> dict[str, str]:
    pairs = {}
    for w in words:
        key, sep, value = w.partition("=")
        if not sep:
            raise AdapterError(f"controller protocol: expected key=value, got {w!r}")
        pairs[key] = value
    return pairs


@dataclass(frozen=True)
class Greeting:
    """The controller's first line: protocol version and controller name."""

    version: int
    name: str


@dataclass(frozen=True)
class Status:
    """A ``STATUS`` reply.

    Attributes
    ----------
    state : str
        ``"IDLE"`` or ``"RUNNING"``.
    t_s : float
        Controller clock, s.
    cycles : int
        Cycles completed in the current or last run.
    params : MotionParams or None
        Stored parameters (None before the first ``SET``).
    host_mid_s : float
        Client clock halfway through the round trip, s.
    rtt_s : float
        Round-trip time, s.
    """

    state: str
    t_s: float
    cycles: int
    params: MotionParams | None
    host_mid_s: float
    rtt_s: float


class ControllerClient:
    """Client of one controller. ``__init__`` stores; :meth:`connect` (or the first command) connects.

    Parameters
    ----------
    host, port : str, int
        Controller address.
    envelope : SafetyEnvelope
        Limits every ``SET`` is checked against (required: there is no unchecked client).
    connect_timeout_s : float
        TCP connect timeout, s.
    reply_timeout_s : float
        Longest wait for the greeting and for every ``OK``/``ERR``, s.
    time_scale : float
        Controller seconds per host second (1 on a real controller; the emulator's speed-up).
    name : str
        Label in messages.
    clock : Clock
        Where "host time" comes from: every timeout, the clock mapping and :attr:`Status.host_mid_s`
        (default the host's monotonic clock; the emulator's :class:`~adapters.clock.TickClock`).
    """

    def __init__(
        self,
        host: str,
        port: int,
        *,
        envelope: SafetyEnvelope,
        connect_timeout_s: float = 3.0,
        reply_timeout_s: float = 2.0,
        time_scale: float = 1.0,
        name: str = "controller",
        clock: Clock = SYSTEM_CLOCK,
    ) -> None:
        if not isinstance(envelope, SafetyEnvelope):
            raise ValueError(f"envelope must be a SafetyEnvelope, got {type(envelope).__name__}")
        self.host, self.port = host, int(port)
        self.envelope = envelope
        self.connect_timeout_s = connect_timeout_s
        self.reply_timeout_s = reply_timeout_s
        self.time_scale = time_scale
        self.name = name
        self.clock = clock
        self.greeting: Greeting | None = None
        self.clock_offset_s: float | None = None  # controller t − time_scale · host t
        self._sock: socket.socket | None = None
        self._buf = b""
        self._seq = 0
        self._run_seq: int | None = None
        self._run_result: tuple[str, str] | None = None  # ("DONE" | "ERR", rest) for _run_seq
        self.sent: list[str] = []  # every line put on the wire (for logs and tests)

    # ---------------------------------------------------------------- connection

    @property
    def connected(self) -> bool:
        """Whether a socket is open."""
        return self._sock is not None

    def connect(self) -> Greeting:
        """Connect, read and check the greeting.

        Raises
        ------
        AdapterError
            Refused, timed out, no greeting, or a greeting of another protocol or version.
        """
        self.close()
        where = f"{self.name} at {self.host}:{self.port}"
        try:
            sock = socket.create_connection((self.host, self.port), timeout=self.connect_timeout_s)
        except TimeoutError as exc:
            raise AdapterError(f"{where}: connect timed out after {self.connect_timeout_s:g} s") from exc
        except OSError as exc:
            raise AdapterError(f"{where}: cannot connect: {exc.strerror or exc}") from exc
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._sock, self._buf = sock, b""
        try:
            line = self._readline(self.clock.now() + self.reply_timeout_s)
        except _LinkLost as exc:
            self.close()
            raise AdapterError(f"{where}: no greeting within {self.reply_timeout_s:g} s ({exc})") from None
        words = line.split()
        if len(words) < 2 or words[0] != PROTOCOL or not words[1].isdigit():
            self.close()
            raise AdapterError(f"{where}: not a quietframe controller, greeting {line!r}")
        if int(words[1]) != PROTOCOL_VERSION:
            self.close()
            raise AdapterError(f"{where}: controller speaks protocol {words[1]}, this client "
                               f"speaks {PROTOCOL_VERSION} (greeting {line!r})")
        self.greeting = Greeting(int(words[1]), " ".join(words[2:]))
        return self.greeting

    def close(self) -> None:
        """Close the socket; safe to call twice."""
        if self._sock is not None:
            try:
                self._sock.close()
            finally:
                self._sock = None
        self._buf = b""

    def __enter__(self) -> ControllerClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---------------------------------------------------------------- commands

    def set_params(self, params: MotionParams) -> MotionParams:
        """Check ``params`` against the envelope, send ``SET``, verify the echo.

        Parameters
        ----------
        params : MotionParams
            ``(v, a, j)`` in mm/s, mm/s², mm/s³.

        Returns
        -------
        MotionParams
            The echoed parameters (equal to ``params`` within 1e-6 relative).

        Raises
        ------
        EnvelopeViolation
            Outside the envelope; nothing was sent (not even a connection attempted).
        EchoMismatch
            The controller stored something else.
        ControllerError, AdapterError
            ``ERR``, timeouts, link failures.
        """
        self.envelope.check(params)
        line_args = f"v={format_number(params.v)} a={format_number(params.a)} j={format_number(params.j)}"
        reply = self._request("SET", line_args, idempotent=True)
        try:
            pairs = _parse_pairs(reply.split())
            echo = MotionParams(float(pairs["v"]), float(pairs["a"]), float(pairs["j"]))
        except (KeyError, ValueError) as exc:
            raise AdapterError(f"{self.name}: SET echo {reply!r} does not parse ({exc})") from None
        for key in "vaj":
            sent, got = getattr(params, key), getattr(echo, key)
            if not math.isclose(sent, got, rel_tol=ECHO_RTOL, abs_tol=0.0):
                raise EchoMismatch(f"{self.name}: sent {key}={format_number(sent)} but the controller "
                                   f"accepted {key}={format_number(got)}; trial aborted")
        return echo

    def run(self, n_cycles: int) -> int:
        """Start ``n_cycles`` PPM cycles; returns the RUN's sequence id once the motion started.

        Raises
        ------
        ValueError
            ``n_cycles`` outside 1 … 100.
        AdapterError
            ``ERR``, timeout or a lost link (a RUN is never re-sent; STOP is attempted).
        """
        if isinstance(n_cycles, bool) or not isinstance(n_cycles, int) or not 1 <= n_cycles <= MAX_CYCLES:
            raise ValueError(f"n_cycles must be an integer in 1..{MAX_CYCLES}, got {n_cycles!r}")
        try:
            self._request("RUN", f"n={n_cycles}", idempotent=False)
        except _LinkLost as exc:
            self._stop_after_failure()
            raise AdapterError(f"{self.name}: link lost while starting RUN ({exc}); sent STOP") from None
        self._run_seq, self._run_result = self._seq, None
        return self._seq

    def wait_done(
        self,
        timeout_s: float,
        *,
        poll: Callable[[], None] | None = None,
        poll_s: float = 0.05,
    ) -> tuple[float, float]:
        """Wait for the pending RUN's ``DONE``.

        Parameters
        ----------
        timeout_s : float
            Longest wait, host s.
        poll : callable, optional
            Called every ``poll_s`` while waiting (e.g. IMU health checks); an exception it
            raises stops the motion (STOP) and propagates.
        poll_s : float
            Poll period, s.

        Returns
        -------
        t_start_s, t_stop_s : float
            Motion start and end, controller clock, s.

        Raises
        ------
        ControllerError
            The motion ended with ``ERR``.
        AdapterError
            No ``DONE`` within ``timeout_s``, or the link was lost (STOP is attempted).
        """
        if self._run_seq is None:
            raise AdapterError(f"{self.name}: wait_done without a RUN")
        seq = self._run_seq
        deadline = self.clock.now() + timeout_s
        try:
            while self._run_result is None:
                now = self.clock.now()
                if now >= deadline:
                    raise _LinkLost(f"no DONE for RUN {seq} within {timeout_s:.2f} s")
                if poll is not None:
                    try:
                        poll()
                    except BaseException:
                        self._stop_after_failure()
                        raise
                try:
                    line = self._readline(min(deadline, now + poll_s))
                except _ReplyTimeout:
                    continue
                self._dispatch(line, expect=None)
        except _LinkLost as exc:
            self._stop_after_failure()
            raise AdapterError(f"{self.name}: {exc}; sent STOP") from None
        kind, rest = self._run_result
        self._run_seq = None
        if kind == "ERR":
            raise ControllerError(f"{self.name}: RUN {seq} failed: ERR {rest}")
        try:
            t_start, t_stop = (float(x) for x in rest.split())
        except ValueError:
            raise AdapterError(f"{self.name}: DONE {rest!r} is not '<t_start> <t_stop>'") from None
        if not (math.isfinite(t_start) and math.isfinite(t_stop) and t_stop >= t_start):
            raise AdapterError(f"{self.name}: DONE times {t_start!r} {t_stop!r} are not a motion span")
        return t_start, t_stop

    def status(self) -> Status:
        """``STATUS``: state, controller clock (mapped, with the round trip), stored parameters."""
        sent = self.clock.now()
        reply = self._request("STATUS", "", idempotent=True)
        got = self.clock.now()
        try:
            pairs = _parse_pairs(reply.split())
            values = [float(pairs[k]) for k in "vaj"]
            params = MotionParams(*values) if all(math.isfinite(x) for x in values) else None
            status = Status(pairs["state"], float(pairs["t"]), int(pairs["cycles"]), params,
                            0.5 * (sent + got), got - sent)
        except (KeyError, ValueError) as exc:
            raise AdapterError(f"{self.name}: STATUS reply {reply!r} does not parse ({exc})") from None
        return status

    def sync_clock(self, n: int = 3) -> float:
        """Estimate ``controller t − time_scale · host t`` from ``n`` STATUS round trips (s).

        The exchange with the shortest round trip is kept (its midpoint is the best guess of
        when the controller read its clock).
        """
        best = min((self.status() for _ in range(n)), key=lambda s: s.rtt_s)
        self.clock_offset_s = best.t_s - self.time_scale * best.host_mid_s
        return self.clock_offset_s

    def to_host_s(self, t_controller_s: float) -> float:
        """A controller time on the client's clock, s (needs :meth:`sync_clock`)."""
        if self.clock_offset_s is None:
            raise AdapterError(f"{self.name}: clock not synchronised (call sync_clock first)")
        return (t_controller_s - self.clock_offset_s) / self.time_scale

    def stop(self) -> None:
        """``STOP``: stop the motion now; a pending RUN is forgotten."""
        self._request("STOP", "", idempotent=True)
        self._run_seq, self._run_result = None, None

    # ---------------------------------------------------------------- internals

    def _stop_after_failure(self) -> None:
        """Best effort STOP after something went wrong; never raises."""
        self._run_seq, self._run_result = None, None
        try:
            self.stop()
        except Exception as exc:  # the original failure is what the caller must see
            logger.warning("%s: STOP after failure did not go through: %s", self.name, exc)

    def _send_line(self, line: str) -> None:
        """Put one line on the wire; a SET line is checked against the envelope right here."""
        words = line.split()
        if len(words) >= 2 and words[1] == "SET":
            pairs = _parse_pairs(words[2:])
            self.envelope.check(MotionParams(float(pairs["v"]), float(pairs["a"]), float(pairs["j"])))
        if len(line) > MAX_LINE:
            raise AdapterError(f"{self.name}: line too long ({len(line)} > {MAX_LINE}): {line[:40]!r}...")
        assert self._sock is not None
        try:
            self._sock.sendall((line + "\n").encode("ascii"))
        except OSError as exc:
            raise _LinkLost(f"send failed: {exc}") from None
        self.sent.append(line)

    def _readline(self, deadline: float) -> str:
        """The next line (without its end), before ``deadline`` (client clock, s).

        A reply already waiting in the socket when the deadline comes is still read: it came
        in time, even if this thread did not run to see it."""
        while b"\n" not in self._buf:
            if len(self._buf) > 4 * MAX_LINE:
                raise AdapterError(f"{self.name}: line longer than {MAX_LINE} characters from the controller")
            if self._sock is None:
                raise _LinkLost("not connected")
            remaining = deadline - self.clock.now()
            self._sock.settimeout(min(remaining, RECV_POLL_S) if remaining > 0 else 0.0)
            try:
                data = self._sock.recv(4096)
            except (TimeoutError, BlockingIOError):
                if remaining <= 0:
                    raise _ReplyTimeout("reply timed out") from None
                continue
            except OSError as exc:
                raise _LinkLost(f"connection failed: {exc}") from None
            if not data:
                raise _LinkLost("connection closed by the controller")
            self._buf += data
        line, _, self._buf = self._buf.partition(b"\n")
        try:
            return line.decode("ascii").strip()
        except UnicodeDecodeError:
            raise AdapterError(f"{self.name}: non-ASCII line from the controller: {line[:40]!r}") from None

    def _dispatch(self, line: str, expect: int | None) -> str | None:
        """Handle one reply line; returns the rest after ``OK`` when it answers ``expect``."""
        words = line.split(" ", 2)
        if len(words) < 2 or not words[0].isdigit():
            raise AdapterError(f"{self.name}: protocol error, reply {line!r}")
        seq, kind, rest = int(words[0]), words[1], words[2] if len(words) > 2 else ""
        if seq == self._run_seq and seq != expect and kind in ("DONE", "ERR"):
            self._run_result = (kind, rest)
            return None
        if seq == expect:
            if kind == "OK":
                return rest
            if kind == "ERR":
                raise ControllerError(f"{self.name}: command {seq} refused: ERR {rest}")
            raise AdapterError(f"{self.name}: protocol error, reply {line!r} to command {seq}")
        if seq < self._seq:
            logger.info("%s: skipping late reply %r", self.name, line)
            return None
        raise AdapterError(f"{self.name}: protocol error, reply {line!r} to no command sent")

    def _request(self, verb: str, args: str, *, idempotent: bool) -> str:
        """Send ``<seq> VERB args`` and return what follows ``OK``; reconnect once if allowed."""
        for attempt in (0, 1):
            if self._sock is None:
                self.connect()
            self._seq += 1
            seq = self._seq
            line = f"{seq} {verb} {args}".rstrip()
            try:
                self._send_line(line)
                deadline = self.clock.now() + self.reply_timeout_s
                while True:
                    reply = self._dispatch(self._readline(deadline), expect=seq)
                    if reply is not None:
                        return reply
            except _LinkLost as exc:
                self.close()
                what = (f"{self.name}: {verb} (command {seq}): {exc} "
                        f"(reply timeout {self.reply_timeout_s:g} s)")
                if not idempotent:
                    raise _LinkLost(what) from None
                if attempt == 1:
                    raise AdapterError(what + " after one reconnection") from None
                logger.warning("%s; reconnecting once", what)
        raise AssertionError("unreachable")

    def describe(self) -> dict[str, Any]:
        """Plain facts for ``Recording.meta``."""
        return {"host": self.host, "port": self.port, "greeting": None if self.greeting is None
                else f"{PROTOCOL} {self.greeting.version} {self.greeting.name}",
                "clock_offset_s": self.clock_offset_s}
