"""Controller link over real TCP on 127.0.0.1: protocol, envelope, echo, timeouts, reconnect.

The client runs on the emulator's paced clock, so a timeout is a span of that clock: the
checks are on what was sent and answered, never on how fast (those few are marked ``timing``).
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable, Iterator

import pytest

from adapters.clock import SYSTEM_CLOCK
from adapters.contract import AdapterError, MotionParams
from adapters.controller import ControllerClient, ControllerError, EchoMismatch, format_number
from adapters.emulator import TICK_S, EmulatorFaults, RigEmulator
from adapters.envelope import EnvelopeViolation, SafetyEnvelope

CASE_B = MotionParams(2000.0, 50000.0, 2.5e6)
SPEEDUP = 20.0
TIMEOUT_S = 0.3


@pytest.fixture
def emulator() -> Iterator[Callable[..., RigEmulator]]:
    made: list[RigEmulator] = []

    def make(**faults: object) -> RigEmulator:
        emu = RigEmulator(speedup=SPEEDUP, imus=False, faults=EmulatorFaults(**faults)).start()
        made.append(emu)
        return emu

    yield make
    for emu in made:
        emu.close()


def _client(emu: RigEmulator | ScriptedServer, envelope: SafetyEnvelope | None = None) -> ControllerClient:
    clock = emu.clock if isinstance(emu, RigEmulator) else SYSTEM_CLOCK
    return ControllerClient(emu.host, emu.port, envelope=envelope or SafetyEnvelope(), connect_timeout_s=1.0,
                            reply_timeout_s=TIMEOUT_S, time_scale=SPEEDUP, clock=clock)


def _verbs(lines: list[str]) -> list[str]:
    return [line.split()[1] for line in lines if len(line.split()) > 1]


def test_a_whole_session(emulator: Callable[..., RigEmulator]) -> None:
    emu = emulator()
    with _client(emu) as client:
        greeting = client.connect()
        assert (greeting.version, greeting.name) == (1, "emulator")
        status = client.status()
        assert status.state == "IDLE" and status.params is None
        client.sync_clock()  # one clock on both ends: the mapping is exact to a tick or two
        assert abs(client.to_host_s(client.status().t_s) - emu.clock.now()) <= 2 * TICK_S
        assert client.set_params(CASE_B) == CASE_B
        seq = client.run(4)
        assert client.status().state == "RUNNING"
        t_start, t_stop = client.wait_done(5.0)
        assert 4 * 0.6 < t_stop - t_start < 4 * 0.7  # four cycles of Case B (T ≈ 0.68 s, last dwell off)
        assert client.status().state == "IDLE"
    ids = [int(line.split()[0]) for line in emu.received]
    assert ids == sorted(ids) and len(set(ids)) == len(ids)  # strictly increasing sequence ids
    assert emu.received == client.sent
    assert f"{seq} RUN n=4" in emu.received
    assert "SET v=2000.0 a=50000.0 j=2500000.0" in emu.received[-4]


def test_violating_candidate_never_reaches_the_controller(emulator: Callable[..., RigEmulator]) -> None:
    emu = emulator()
    envelope = SafetyEnvelope(cell_v_max=2500.0)
    with _client(emu, envelope) as client:
        with pytest.raises(EnvelopeViolation, match=r"v = 3000 mm/s exceeds the cell limit"):
            client.set_params(MotionParams(3000.0, 50000.0, 1e6))
        assert emu.connections == 0 and emu.received == []  # refused before connecting
        client.set_params(CASE_B)
        with pytest.raises(EnvelopeViolation):
            client.set_params(MotionParams(2000.0, 50000.0, 6e6))
        # Even the private request path checks the exact line before it goes on the wire.
        with pytest.raises(EnvelopeViolation, match="j = 9e"):
            client._request("SET", "v=1000.0 a=20000.0 j=9000000.0", idempotent=True)
    assert [line for line in emu.received if " SET " in line] == ["1 SET v=2000.0 a=50000.0 j=2500000.0"]


def test_echo_that_differs_aborts_the_trial(emulator: Callable[..., RigEmulator]) -> None:
    emu = emulator(echo_factor=1.25)
    with _client(emu) as client, pytest.raises(EchoMismatch, match=r"sent v=2000\.0 .* v=2500\.0"):
        client.set_params(CASE_B)
    assert "RUN" not in _verbs(emu.received)


def test_echo_within_single_precision_is_accepted(emulator: Callable[..., RigEmulator]) -> None:
    emu = emulator(echo_factor=1.0 + 3e-8)  # a REAL-stored value
    with _client(emu) as client:
        client.set_params(MotionParams(1234.5678, 20000.0, 1e6))


@pytest.mark.parametrize("verb", ["SET", "STATUS"])
def test_err_reply_names_the_reason(emulator: Callable[..., RigEmulator], verb: str) -> None:
    emu = emulator(err_on=verb, err_reason="axis 2 not referenced")
    with _client(emu) as client, pytest.raises(ControllerError, match="ERR axis 2 not referenced"):
        client.set_params(CASE_B) if verb == "SET" else client.status()


def test_err_instead_of_done(emulator: Callable[..., RigEmulator]) -> None:
    emu = emulator(err_on="DONE", err_reason="drive fault")
    with _client(emu) as client:
        client.set_params(CASE_B)
        client.run(4)
        with pytest.raises(ControllerError, match="RUN 2 failed: ERR drive fault"):
            client.wait_done(5.0)


def test_run_refused(emulator: Callable[..., RigEmulator]) -> None:
    emu = emulator(err_on="RUN", err_reason="safety door open")
    with _client(emu) as client:
        client.set_params(CASE_B)
        with pytest.raises(ControllerError, match="safety door open"):
            client.run(4)


def test_silent_controller_is_retried_once_then_fails(emulator: Callable[..., RigEmulator]) -> None:
    emu = emulator(silent_from="SET")
    t0 = emu.clock.now()
    match = r"SET .*reply timed out .* after one reconnection"
    with _client(emu) as client, pytest.raises(AdapterError, match=match):
        client.set_params(CASE_B)
    assert emu.clock.now() - t0 >= 2 * TIMEOUT_S  # it waited its whole timeout, twice
    assert _verbs(emu.received) == ["SET", "SET"] and emu.connections == 2


def test_no_done_times_out_and_stops(emulator: Callable[..., RigEmulator]) -> None:
    emu = emulator(silent_from="DONE")
    with _client(emu) as client:
        client.set_params(CASE_B)
        client.run(4)
        t0 = emu.clock.now()
        with pytest.raises(AdapterError, match=r"no DONE for RUN 2 within 0\.50 s; sent STOP"):
            client.wait_done(0.5)
        assert emu.clock.now() - t0 >= 0.5
    assert _verbs(emu.received)[-1] == "STOP"


@pytest.mark.timing
def test_timeouts_fire_in_time_on_the_host_clock() -> None:
    with RigEmulator(speedup=SPEEDUP, imus=False, clock=SYSTEM_CLOCK,
                     faults=EmulatorFaults(silent_from="SET")) as emu:
        t0 = time.monotonic()
        with _client(emu) as client, pytest.raises(AdapterError, match="after one reconnection"):
            client.set_params(CASE_B)
        assert 2 * TIMEOUT_S <= time.monotonic() - t0 < 4 * TIMEOUT_S + 0.5
    with RigEmulator(imus=False, clock=SYSTEM_CLOCK, faults=EmulatorFaults(refuse_connection=True)) as emu:
        t0 = time.monotonic()
        with _client(emu) as client, pytest.raises(AdapterError, match="cannot connect"):
            client.connect()
        assert time.monotonic() - t0 < 0.5


def test_a_failing_poll_stops_the_motion(emulator: Callable[..., RigEmulator]) -> None:
    emu = emulator()

    def poll() -> None:
        raise AdapterError("IMU robot: port failed")

    with _client(emu) as client:
        client.set_params(CASE_B)
        client.run(4)
        with pytest.raises(AdapterError, match="IMU robot"):
            client.wait_done(5.0, poll=poll)
        assert client.status().state == "IDLE"
    assert "STOP" in _verbs(emu.received)


def test_stop_during_a_run(emulator: Callable[..., RigEmulator]) -> None:
    emu = emulator()
    with _client(emu) as client:
        client.set_params(CASE_B)
        client.run(4)
        client.stop()
        assert client.status().state == "IDLE"
        with pytest.raises(AdapterError, match="wait_done without a RUN"):
            client.wait_done(0.1)


def test_connection_refused(emulator: Callable[..., RigEmulator]) -> None:
    emu = emulator(refuse_connection=True)
    with _client(emu) as client, pytest.raises(AdapterError, match=r"cannot connect: .*[Rr]efused"):
        client.set_params(CASE_B)
    assert emu.received == []


@pytest.mark.parametrize(
    ("faults", "match"),
    [
        ({"greeting": "QUIETFRAME 2 future"}, "speaks protocol 2"),
        ({"greeting": "SSH-2.0-OpenSSH"}, "not a quietframe controller"),
        ({"silent_from": "GREETING"}, "no greeting within 0.3 s"),
    ],
)
def test_bad_greetings(emulator: Callable[..., RigEmulator], faults: dict, match: str) -> None:
    emu = emulator(**faults)
    with _client(emu) as client, pytest.raises(AdapterError, match=match):
        client.connect()


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="SafetyEnvelope"):
        ControllerClient("127.0.0.1", 1, envelope=None)  # type: ignore[arg-type]
    client = ControllerClient("127.0.0.1", 1, envelope=SafetyEnvelope())
    with pytest.raises(ValueError, match="n_cycles"):
        client.run(0)
    with pytest.raises(AdapterError, match="not synchronised"):
        client.to_host_s(1.0)
    assert format_number(2.5e6) == "2500000.0" and float(format_number(0.1 + 0.2)) == 0.1 + 0.2


# ---- a scripted server for what the emulator never does -----------------------------------


class ScriptedServer:
    """A TCP server on 127.0.0.1 answering each line with ``script(line, connection_no)``.

    The script returns lines to send (``None`` or ``[]``: silence); a last line ``"CLOSE"``
    hangs up after sending the others.
    """

    def __init__(self, script: Callable[[str, int], list[str] | None]) -> None:
        self.script = script
        self.received: list[tuple[int, str]] = []
        self.host = "127.0.0.1"
        self._sock = socket.create_server((self.host, 0))
        self._sock.settimeout(0.05)
        self.port = self._sock.getsockname()[1]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        number = 0
        while not self._stop.is_set():
            try:
                conn, _ = self._sock.accept()
            except TimeoutError:
                continue
            number += 1
            with conn:
                conn.settimeout(0.05)
                conn.sendall(b"QUIETFRAME 1 scripted\n")
                buf = b""
                while not self._stop.is_set():
                    try:
                        data = conn.recv(4096)
                    except TimeoutError:
                        continue
                    if not data:
                        break
                    buf += data
                    closed = False
                    while b"\n" in buf and not closed:
                        raw, _, buf = buf.partition(b"\n")
                        line = raw.decode()
                        self.received.append((number, line))
                        out = self.script(line, number) or []
                        closed = bool(out) and out[-1] == "CLOSE"
                        lines = out[:-1] if closed else out
                        if lines:
                            conn.sendall("".join(f"{x}\n" for x in lines).encode())
                    if closed:
                        break

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self._sock.close()


@pytest.fixture
def scripted() -> Iterator[Callable[..., ScriptedServer]]:
    made: list[ScriptedServer] = []

    def make(script: Callable[[str, int], list[str] | None]) -> ScriptedServer:
        server = ScriptedServer(script)
        made.append(server)
        return server

    yield make
    for server in made:
        server.close()


def _echo_set(line: str) -> list[str]:
    seq, verb, *args = line.split()
    if verb == "SET":
        return [f"{seq} OK {' '.join(args)}"]
    if verb == "RUN":
        return [f"{seq} OK {args[0]}"]
    return [f"{seq} OK state=IDLE"]


def test_late_replies_are_skipped(scripted: Callable[..., ScriptedServer]) -> None:
    def script(line: str, conn: int) -> list[str]:
        seq = int(line.split()[0])
        return [f"{seq - 1} OK stale", *_echo_set(line)] if seq > 1 else _echo_set(line)

    server = scripted(script)
    with _client(server) as client:
        client.set_params(CASE_B)
        client.set_params(CASE_B)


def test_reply_to_no_command_is_a_protocol_error(scripted: Callable[..., ScriptedServer]) -> None:
    server = scripted(lambda line, conn: ["99 OK v=1 a=1 j=1"])
    with _client(server) as client, pytest.raises(AdapterError, match="protocol error"):
        client.set_params(CASE_B)


def test_link_lost_during_a_run_reconnects_once_to_stop(scripted: Callable[..., ScriptedServer]) -> None:
    def script(line: str, conn: int) -> list[str]:
        if conn == 1 and " RUN " in line:
            return [*_echo_set(line), "CLOSE"]  # motion started, then the link drops
        return _echo_set(line)

    server = scripted(script)
    with _client(server) as client:
        client.set_params(CASE_B)
        client.run(4)
        with pytest.raises(AdapterError, match="connection closed by the controller; sent STOP"):
            client.wait_done(2.0)
    assert [(c, line.split()[1]) for c, line in server.received] == [(1, "SET"), (1, "RUN"), (2, "STOP")]
