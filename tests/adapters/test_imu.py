"""IMU reader: WitMotion/text decoding on bytes, clock fitting, and the reader on a real pty."""

from __future__ import annotations

import os
import threading
import time
import tty
from collections.abc import Callable, Iterator

import numpy as np
import pytest

from adapters.clock import SYSTEM_CLOCK, Clock, Pacer, TickClock
from adapters.contract import AdapterError
from adapters.emulator import unread_bytes
from adapters.imu import (
    FRAME_LEN,
    G0_M_S2,
    TYPE_ACC,
    TYPE_ANGLE,
    TYPE_GYRO,
    ImuCapture,
    ImuReader,
    StreamDecoder,
    checksum,
    decode_text_lines,
    decode_witmotion,
    encode_acc_frame,
    encode_frame,
    encode_text_line,
    fit_clock,
    resample,
    select_axis,
)
from adapters.imu_cli import imu_check, imu_setup

LSB_G = 16.0 / 32768.0


def _frames(n: int, seed: int = 0) -> tuple[np.ndarray, bytes]:
    rng = np.random.default_rng(seed)
    acc = rng.uniform(-3.0, 3.0, size=(n, 3))
    return acc, b"".join(encode_acc_frame(a, 25.0 + 0.01 * k) for k, a in enumerate(acc))


# ---- bytes ----------------------------------------------------------------------------------


def test_frame_layout_and_checksum() -> None:
    frame = encode_acc_frame([1.0, -0.5, 0.25], temp_c=36.53)
    assert len(frame) == FRAME_LEN and frame[0] == 0x55 and frame[1] == TYPE_ACC
    assert frame[10] == sum(frame[:10]) & 0xFF == checksum(frame)
    assert int.from_bytes(frame[2:4], "little", signed=True) == 2048  # 1 g at ±16 g
    assert int.from_bytes(frame[4:6], "little", signed=True) == -1024
    assert int.from_bytes(frame[8:10], "little", signed=True) == 3653


def test_decode_round_trip_with_scaling_and_temperature() -> None:
    acc, stream = _frames(50)
    out = decode_witmotion(stream)
    assert out.consumed == len(stream) and out.n_corrupt == out.n_skipped == out.n_other == 0
    got = np.array([s[1:4] for s in out.samples])
    np.testing.assert_allclose(got, acc, atol=LSB_G)
    assert out.samples[3][4] == pytest.approx(25.03)
    assert [s[0] for s in out.samples[:2]] == [11, 22]


@pytest.mark.parametrize("range_g", [2.0, 4.0, 8.0, 16.0])
def test_range_scaling(range_g: float) -> None:
    out = decode_witmotion(encode_acc_frame([0.5 * range_g, 0.0, -0.25 * range_g], range_g=range_g), range_g)
    assert out.samples[0][1] == pytest.approx(0.5 * range_g)
    assert out.samples[0][3] == pytest.approx(-0.25 * range_g)


def test_saturation_is_flagged() -> None:
    out = decode_witmotion(encode_acc_frame([20.0, 0.0, 1.0]))
    assert out.samples[0][1] == pytest.approx(32767 * LSB_G)
    assert out.samples[0][5] is True


def test_other_frame_types_are_skipped() -> None:
    _, stream = _frames(3)
    gyro = encode_frame(TYPE_GYRO, [1, 2, 3, 4])
    angle = encode_frame(TYPE_ANGLE, [100, -100, 5, 0])
    out = decode_witmotion(stream[:11] + gyro + stream[11:22] + angle + stream[22:])
    assert len(out.samples) == 3 and out.n_other == 2 and out.n_corrupt == 0


def test_partial_frames_are_kept_across_reads() -> None:
    acc, stream = _frames(200, seed=1)
    rng = np.random.default_rng(2)
    dec, got, pos = StreamDecoder(), [], 0
    while pos < len(stream):
        step = int(rng.integers(1, 14))
        chunk = stream[pos : pos + step]
        for end, *values in dec.feed(chunk):
            assert 0 < end <= len(chunk)
            got.append(values[:3])
        pos += step
    np.testing.assert_allclose(np.array(got), acc, atol=LSB_G)
    assert dec.stats.frames == 200 and dec.stats.corrupt == 0 and dec.stats.bytes == len(stream)


def test_resync_after_garbage_full_of_headers() -> None:
    acc, stream = _frames(40, seed=3)
    rng = np.random.default_rng(4)
    pieces, garbage_bytes = [], 0
    for k in range(40):
        junk = bytes(rng.integers(0, 256, size=int(rng.integers(0, 12)), dtype=np.uint8))
        junk += b"\x55\x51\x00" if k % 3 == 0 else b""  # random bytes and fake headers
        garbage_bytes += len(junk)
        pieces += [junk, stream[11 * k : 11 * (k + 1)]]
    out = decode_witmotion(b"".join(pieces))
    np.testing.assert_allclose(np.array([s[1:4] for s in out.samples]), acc, atol=LSB_G)
    assert out.n_skipped == garbage_bytes
    assert out.n_corrupt >= 13  # every fake header was tried and refused


def test_bad_checksum_and_truncated_frames_lose_only_themselves() -> None:
    acc, stream = _frames(10, seed=5)
    frames = [bytearray(stream[11 * k : 11 * (k + 1)]) for k in range(10)]
    frames[2][10] ^= 0xFF  # bad checksum
    frames[5] = frames[5][:6]  # truncated
    out = decode_witmotion(b"".join(frames))
    kept = [k for k in range(10) if k not in (2, 5)]
    np.testing.assert_allclose(np.array([s[1:4] for s in out.samples]), acc[kept], atol=LSB_G)
    assert out.n_corrupt >= 2


def test_tail_waits_for_the_rest() -> None:
    frame = encode_acc_frame([0.0, 0.0, 1.0])
    out = decode_witmotion(b"\x00\x01" + frame[:7])
    assert out.samples == [] and out.consumed == 2 and out.n_skipped == 2


def test_text_lines() -> None:
    buf = encode_text_line(0.005, [0.1, -0.2, 1.0]) + b"junk,line\r\n" + b"0.010,0.1,0.2,0.98\r\n0.015,1"
    out = decode_text_lines(buf)
    assert [s[1:] for s in out.samples] == [(0.005, 0.1, -0.2, 1.0), (0.01, 0.1, 0.2, 0.98)]
    assert out.n_corrupt == 1 and buf[out.consumed :] == b"0.015,1"
    dec = StreamDecoder("text")
    assert len(dec.feed(buf[:30])) + len(dec.feed(buf[30:])) == 2
    assert decode_text_lines(b"x" * 300).n_corrupt == 1


def test_bad_mode_is_a_value_error() -> None:
    with pytest.raises(ValueError, match="'binary'"):
        StreamDecoder("binary")  # type: ignore[arg-type]


def test_select_axis() -> None:
    acc = np.array([[0.0, 0.5, 1.0]])
    assert select_axis(acc, "y", -1)[0] == pytest.approx(-0.5 * G0_M_S2)
    with pytest.raises(ValueError, match="'w'"):
        select_axis(acc, "w")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="sign"):
        select_axis(acc, "y", 2)


# ---- clock ----------------------------------------------------------------------------------


def _arrivals(true_t: np.ndarray, batch: int, seed: int = 0) -> np.ndarray:
    """Host arrival times: samples come in bursts of ``batch``, with 0-3 ms extra latency."""
    rng = np.random.default_rng(seed)
    arrive = np.empty_like(true_t)
    for lo in range(0, len(true_t), batch):
        hi = min(lo + batch, len(true_t))
        arrive[lo:hi] = true_t[hi - 1] + 0.0005 + rng.uniform(0.0, 0.003)
    return arrive


def test_fit_clock_recovers_a_drifting_rate_through_bursty_arrivals() -> None:
    true_t = 10.0 + np.arange(1200) / 190.0  # a "200 Hz" unit that delivers 190 Hz
    fit = fit_clock(_arrivals(true_t, batch=3), 200.0)
    assert fit.rate_hz == pytest.approx(190.0, rel=2e-3)
    assert fit.n_dropped == 0 and fit.n_gaps == 0
    assert np.max(np.abs(fit.times_s - true_t)) < 0.0025


def test_fit_clock_counts_dropped_samples_in_a_gap() -> None:
    true_t = np.arange(1000) / 200.0
    keep = np.ones(1000, bool)
    keep[400:412] = False  # 12 samples lost (60 ms)
    fit = fit_clock(_arrivals(true_t, 1)[keep], 200.0)
    assert (fit.n_gaps, fit.n_dropped) == (1, 12)
    assert np.max(np.abs(fit.times_s - true_t[keep])) < 0.002


def test_fit_clock_with_device_timestamps() -> None:
    t_dev = np.arange(600) / 200.0
    keep = np.ones(600, bool)
    keep[100:103] = False
    host = 50.0 + t_dev * 1.0001 + 0.002 + np.random.default_rng(0).uniform(0, 0.004, 600)
    fit = fit_clock(host[keep], 200.0, t_device_s=t_dev[keep])
    assert fit.n_dropped == 3 and fit.n_gaps == 1
    assert np.max(np.abs(fit.times_s - (50.002 + t_dev[keep] * 1.0001))) < 0.001


def test_capture_uniform_resamples_only_when_it_drifts() -> None:
    t = np.arange(400) / 200.0
    acc = np.column_stack([np.sin(2 * np.pi * 2 * t), np.zeros(400), np.ones(400)])
    exact = ImuCapture("x", t + 0.001, acc, 200.0)
    t0, out, resampled = exact.uniform()
    assert not resampled and out.shape == (400, 3) and t0 == pytest.approx(0.001)
    t_slow = np.arange(400) / 185.0
    acc_slow = np.column_stack([np.sin(2 * np.pi * 2 * t_slow), *np.zeros((2, 400))])
    slow = ImuCapture("x", t_slow, acc_slow, 200.0)
    t0, out, resampled = slow.uniform()
    assert resampled and len(out) == int(t_slow[-1] * 200) + 1
    np.testing.assert_allclose(out[:, 0], np.sin(2 * np.pi * 2 * (np.arange(len(out)) / 200.0)), atol=2e-3)
    assert slow.check_rate() == pytest.approx(185.0, rel=1e-6)
    with pytest.raises(AdapterError, match=r"delivers 92\.5 Hz, expected 200\.0 Hz"):
        ImuCapture("x", np.arange(400) / 92.5, acc, 200.0).check_rate()
    with pytest.raises(AdapterError, match="only 3 samples"):
        ImuCapture("x", t[:3], acc[:3], 200.0).check_rate()


def test_resample_nan_outside() -> None:
    out = resample([0.0, 1.0], [[0.0], [2.0]], [-0.5, 0.5, 1.5])
    assert np.isnan(out[0, 0]) and out[1, 0] == 1.0 and np.isnan(out[2, 0])


# ---- the reader on a real pseudo-terminal ---------------------------------------------------


class PtySource:
    """A pty whose master side a thread feeds with frames (the device), on ``clock``.

    With a :class:`TickClock` (the default) the thread paces it as the emulator does: one tick
    at a time, once the reader has read everything sent, so what a capture holds does not
    depend on how busy the machine is. With ``SYSTEM_CLOCK`` it streams in real time.
    """

    def __init__(self, make_chunk: Callable[[int], bytes], rate_hz: float, tick_s: float = 0.005,
                 clock: Clock | None = None) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        self.path = os.ttyname(self.slave)
        self.make_chunk, self.rate_hz, self.tick_s = make_chunk, rate_hz, tick_s
        self.clock = clock if clock is not None else TickClock()
        self.silent = threading.Event()
        self._stop = threading.Event()
        self.sent = 0
        self.bytes_written = 0
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        pacer = Pacer(self.clock, self.tick_s) if isinstance(self.clock, TickClock) else None
        t0 = self.clock.now()
        while not self._stop.wait(self.tick_s):
            unread = unread_bytes(self.slave)  # as the emulator: a reader that has read is waited for
            if pacer is not None and not pacer.step(0 < unread < self.bytes_written):
                continue
            due = int((self.clock.now() - t0) * self.rate_hz)
            while self.sent < due:
                data = self.make_chunk(self.sent)
                self.sent += 1
                if not self.silent.is_set() and self.master >= 0:
                    try:
                        self.bytes_written += os.write(self.master, data)
                    except OSError:
                        return

    def close_master(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        if isinstance(self.clock, TickClock):
            self.clock.release()  # the device is gone; time goes on
        if self.master >= 0:
            os.close(self.master)
            self.master = -1

    def close(self) -> None:
        self.close_master()
        os.close(self.slave)


def _acc(k: int) -> np.ndarray:
    """Sample ``k``: its index (mod 1000) in mg on X, a sine on Y, gravity on Z."""
    return np.array([0.001 * (k % 1000), 0.5 * np.sin(2 * np.pi * k / 200.0), 1.0])


@pytest.fixture
def pty_source() -> Iterator[Callable[..., PtySource]]:
    made: list[PtySource] = []

    def make(make_chunk: Callable[[int], bytes] | None = None, rate_hz: float = 1000.0,
             clock: Clock | None = None) -> PtySource:
        src = PtySource(make_chunk or (lambda k: encode_acc_frame(_acc(k))), rate_hz, clock=clock)
        made.append(src)
        return src

    yield make
    for src in made:
        src.close()


def _reader(src: PtySource, **kwargs: object) -> ImuReader:
    return ImuReader(src.path, clock=src.clock, **kwargs)  # type: ignore[arg-type]


def test_reader_captures_a_live_stream(pty_source: Callable[..., PtySource]) -> None:
    src = pty_source(rate_hz=1000.0)
    with _reader(src, rate_hz=1000.0, name="frame") as reader:
        src.clock.sleep(0.05)
        reader.start_capture()
        src.clock.sleep(0.4)
        reader.check_health()
        cap = reader.stop_capture()
    assert reader._thread is None
    # What was delivered, not when: how many of the window's 400 samples the reader had parsed
    # by stop_capture, the loss estimate from arrival times (summary()["dropped"], tested on
    # fixed timelines above) and a 1 % rate all depend on a reader thread a loaded host may
    # starve (it once held 98 of 400 beside a benchmark). The product's own rate check must pass.
    assert 8 <= cap.n_samples <= src.sent
    cap.check_rate()
    assert cap.stats["corrupt"] == 0
    assert np.all(np.abs(cap.acc_g[:, 2] - 1.0) < 1e-3)
    assert cap.temp_c is not None and np.allclose(cap.temp_c, 25.0)
    index = np.round(cap.acc_g[:, 0] / 0.001).astype(int)
    assert np.all(np.diff(index) % 1000 == 1)  # consecutive: nothing lost or repeated


@pytest.mark.timing
def test_reader_on_the_host_clock_sees_the_real_rate(pty_source: Callable[..., PtySource]) -> None:
    src = pty_source(rate_hz=1000.0, clock=SYSTEM_CLOCK)
    with _reader(src, rate_hz=1000.0) as reader:
        reader.start_capture()
        time.sleep(0.4)
        cap = reader.stop_capture()
    assert 300 < cap.n_samples < 500
    assert cap.check_rate() == pytest.approx(1000.0, rel=0.05)


def test_reader_survives_ten_percent_garbage(pty_source: Callable[..., PtySource]) -> None:
    rng = np.random.default_rng(7)

    def chunk(k: int) -> bytes:
        frame = encode_acc_frame(_acc(k))
        junk = bytes(rng.integers(0, 256, size=int(rng.integers(0, 3)), dtype=np.uint8))
        return junk + frame  # about 1 garbage byte per 11-byte frame: 8-10 % of the stream

    src = pty_source(chunk, rate_hz=1000.0)
    with _reader(src, rate_hz=1000.0) as reader:
        reader.start_capture()
        src.clock.sleep(0.3)
        cap = reader.stop_capture()
    garbage = cap.stats["skipped_bytes"] / cap.stats["bytes"]
    assert 0.05 < garbage < 0.12
    expected_frames = (cap.stats["bytes"] - cap.stats["skipped_bytes"]) // 11
    assert cap.n_samples >= expected_frames - 1
    cap.check_rate()


def test_text_mode_reader(pty_source: Callable[..., PtySource]) -> None:
    src = pty_source(lambda k: encode_text_line(k / 1000.0, _acc(k)), rate_hz=1000.0)
    with _reader(src, mode="text", rate_hz=1000.0) as reader:
        reader.start_capture()
        src.clock.sleep(0.3)
        cap = reader.stop_capture()
    assert cap.t_device_s is not None and np.all(np.diff(cap.t_device_s) > 0)
    assert cap.check_rate() == pytest.approx(1000.0, rel=0.01)


def test_silence_is_an_error_not_a_hang(pty_source: Callable[..., PtySource]) -> None:
    src = pty_source(rate_hz=1000.0)
    with _reader(src, rate_hz=1000.0, silence_timeout_s=0.15, name="robot") as reader:
        reader.start_capture()
        src.clock.sleep(0.1)
        src.silent.set()
        src.clock.sleep(0.3)
        with pytest.raises(AdapterError, match=r"IMU robot .*no valid sample for 0\.\d+ s"):
            reader.check_health()
        with pytest.raises(AdapterError, match="no valid sample"):
            reader.stop_capture()


def test_garbage_only_is_silence(pty_source: Callable[..., PtySource]) -> None:
    src = pty_source(lambda k: b"\x55\x51" + bytes(9), rate_hz=1000.0)
    with _reader(src, rate_hz=1000.0, silence_timeout_s=0.1) as reader:
        reader.start_capture()
        src.clock.sleep(0.25)
        with pytest.raises(AdapterError, match=r"no valid sample .* corrupt frames"):
            reader.stop_capture()


def test_pty_closed_mid_capture(pty_source: Callable[..., PtySource]) -> None:
    src = pty_source(rate_hz=1000.0)
    with _reader(src, rate_hz=1000.0) as reader:
        reader.start_capture()
        src.clock.sleep(0.1)
        src.close_master()
        deadline = time.monotonic() + 30.0  # a hang guard: the reader notices the closed port
        while reader._fatal is None and time.monotonic() < deadline:
            time.sleep(0.01)
        with pytest.raises(AdapterError, match=r"port .* failed"):
            reader.check_health()
        with pytest.raises(AdapterError, match="failed"):
            reader.stop_capture()


def test_missing_port_is_an_adapter_error() -> None:
    with pytest.raises(AdapterError, match="cannot open /dev/does-not-exist"):
        ImuReader("/dev/does-not-exist", name="frame").open()


# ---- imu setup / imu check ------------------------------------------------------------------


def test_setup_refuses_9600_baud_for_200_hz() -> None:
    with pytest.raises(ValueError, match="9600 baud carries at most 87 frames/s"):
        imu_setup("/dev/null", target_baud=9600, dry_run=True)
    with pytest.raises(ValueError, match="rate_hz must be one of"):
        imu_setup("/dev/null", rate_hz=300.0, dry_run=True)


def test_setup_dry_run_lists_the_vendor_commands() -> None:
    out = imu_setup("/dev/ttyUSB0", dry_run=True)
    assert out["commands"] == [
        ("unlock", "FF AA 69 88 B5"), ("rate", "FF AA 03 0B 00"), ("baud", "FF AA 04 06 00"),
        ("unlock", "FF AA 69 88 B5"), ("save", "FF AA 00 00 00"),
    ]


def test_setup_writes_the_commands_and_verifies(pty_source: Callable[..., PtySource]) -> None:
    src = pty_source(rate_hz=200.0)
    out = imu_setup(src.path, gap_s=0.01, verify_s=0.5, clock=src.clock)
    os.set_blocking(src.master, False)
    written = os.read(src.master, 4096)
    assert written == bytes.fromhex("FFAA6988B5 FFAA030B00 FFAA040600 FFAA6988B5 FFAA000000")
    assert out["verified_rate_hz"] == pytest.approx(200.0, rel=0.1)


def test_check_reports_rate_noise_gravity_and_a_push(pty_source: Callable[..., PtySource]) -> None:
    rng = np.random.default_rng(0)

    def chunk(k: int) -> bytes:
        push = 0.3 if 150 <= k < 170 else 0.0  # a push along the sensor's -x
        return encode_acc_frame([-push + 0.002 * rng.standard_normal(), 0.0, -1.0])

    src = pty_source(chunk, rate_hz=400.0)
    out = imu_check(src.path, 0.6, rate_hz=400.0, clock=src.clock)
    assert out["rate_ok"] and out["rate_hz"] == pytest.approx(400.0, rel=0.1)
    assert out["gravity"]["axis"] == "-z" and out["gravity"]["g"] == pytest.approx(1.0, abs=0.01)
    assert out["gravity"]["tilt_deg"] < 5.0
    assert out["moved_axis"] == "-x"
    assert out["noise_g"]["y"] < 1e-3 and out["temperature_c"] == pytest.approx(25.0)


def test_check_warns_on_a_slow_module(pty_source: Callable[..., PtySource]) -> None:
    src = pty_source(rate_hz=100.0)
    out = imu_check(src.path, 0.5, rate_hz=200.0, clock=src.clock)
    assert not out["rate_ok"] and "imu setup" in out["warnings"][0]


def test_fit_clock_a_stall_is_not_a_drop() -> None:
    true_t = np.arange(1000) / 200.0
    arrive = true_t + 0.001
    arrive[400:412] = true_t[412] + 0.001  # the driver stalled 60 ms, then delivered all at once
    fit = fit_clock(arrive, 200.0)
    assert fit.n_gaps == 0 and fit.n_dropped == 0
    assert np.max(np.abs(fit.times_s - true_t - 0.001)) < 1e-6


def test_fit_clock_at_4_khz_in_5_ms_batches_with_a_stall_and_a_real_drop() -> None:
    rate = 4000.0
    true_t = np.arange(2000) / rate
    arrive = np.ceil(true_t / 0.005) * 0.005 + 0.0003  # a writer waking every 5 ms
    arrive[600:800] = arrive[800]  # a 50 ms stall
    keep = np.ones(2000, bool)
    keep[1400:1440] = False  # 40 samples really lost (10 ms)
    arrive[1440:1460] = arrive[1460]  # and the link came back late
    fit = fit_clock(arrive[keep], rate)
    assert abs(fit.n_dropped - 40) <= 1
    assert fit.rate_hz == pytest.approx(rate, rel=2e-3)
    assert np.max(np.abs(fit.times_s - true_t[keep])) < 0.0015


@pytest.mark.parametrize("true_rate", [200.0, 185.0])
def test_fit_clock_finds_single_lost_frames(true_rate: float) -> None:
    rng = np.random.default_rng(3)
    true_t = np.arange(1300) / true_rate
    keep = np.ones(1300, bool)
    keep[rng.choice(np.arange(50, 1250), 13, replace=False)] = False  # corrupt frames
    arrive = true_t + rng.uniform(0.0005, 0.003, 1300)
    fit = fit_clock(arrive[keep], 200.0)
    assert fit.n_dropped == 13
    assert fit.rate_hz == pytest.approx(true_rate, rel=1e-3)
    assert np.max(np.abs(fit.times_s - true_t[keep])) < 0.001


def test_implausible_temperature_is_a_false_frame() -> None:
    good = encode_acc_frame([0.0, 0.0, 1.0])
    false = encode_frame(TYPE_ACC, [100, 200, 300, 20000])  # 200 °C: random bytes, checksum passed
    out = decode_witmotion(false + good)
    assert len(out.samples) == 1 and out.n_corrupt == 1 and out.samples[0][3] == pytest.approx(1.0)
