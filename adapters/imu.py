"""Serial IMU reader: WitMotion binary frames or ``t,ax,ay,az`` text lines (docs/method.md §4).

The paper's rig has two MPU9250-based USB-UART modules at 200 Hz, #1 on the frame and #2 on
the moving platform. They speak the WitMotion protocol: 11-byte frames

====== ====== ================================================ ========
byte 0 byte 1 bytes 2..9                                       byte 10
====== ====== ================================================ ========
0x55   type   four little-endian int16                          checksum
====== ====== ================================================ ========

with ``checksum = sum(bytes 0..9) & 0xFF``. Type 0x51 is acceleration: ``ax, ay, az`` scaled
by ``range_g / 32768`` (g), then the temperature in 1/100 °C. Other types (0x50 time,
0x52 gyro, 0x53 angle, 0x54 magnetometer, ...) are skipped. Microcontroller streamers may
send text lines ``t,ax,ay,az`` instead (device seconds, accelerations in g).

The module is in three layers, so the maths runs without a port:

* pure functions on bytes: :func:`encode_frame`, :func:`encode_acc_frame`,
  :func:`decode_witmotion`, :func:`encode_text_line`, :func:`decode_text_lines`;
* pure functions on timestamps: :func:`fit_clock` (de-jitter host timestamps, find gaps and
  the delivered rate) and :func:`resample`;
* :class:`ImuReader`, a background thread on a pyserial port that timestamps what it decodes
  on a :class:`~adapters.clock.Clock` (the host's monotonic clock, or the emulator's paced one)
  and hands out :class:`ImuCapture` records.
"""

from __future__ import annotations

import logging
import math
import struct
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from adapters.clock import SYSTEM_CLOCK, Clock
from adapters.contract import AdapterError

logger = logging.getLogger("quietframe.imu")

# Physics: standard gravity, m/s² per g.
G0_M_S2 = 9.80665
FRAME_LEN = 11
HEADER = 0x55
TYPE_TIME, TYPE_ACC, TYPE_GYRO, TYPE_ANGLE, TYPE_MAG = 0x50, 0x51, 0x52, 0x53, 0x54
# WitMotion's documented frame types 0x50 (time) ... 0x5A (GPS accuracy). Requiring the type
# byte in this range (besides the checksum) keeps garbage from passing as frames.
KNOWN_TYPES = frozenset(range(0x50, 0x5B))
# Vendor: the accelerometer range of MPU9250 WitMotion modules is ±16 g unless re-configured.
DEFAULT_RANGE_G = 16.0
# Paper (docs/method.md §4): 200 Hz modules.
DEFAULT_RATE_HZ = 200.0
# 8N1 UART: 10 bits on the wire per byte.
BITS_PER_BYTE = 10
# Datasheet (MPU-9250 operating range, −40 … +85 °C) in 1/100 °C: an acceleration frame whose
# temperature word lies outside is a false frame (random bytes pass the 8-bit checksum 1 time
# in 256; this check rejects 4 of every 5 of those).
TEMP_WORD_RANGE = (-4000, 8500)
# Ours: a text line longer than this without a newline is garbage.
MAX_TEXT_LINE = 200

Mode = Literal["witmotion", "text"]
Axis = Literal["x", "y", "z"]
AXIS_INDEX: dict[str, int] = {"x": 0, "y": 1, "z": 2}


# --------------------------------------------------------------------------------------------
# Bytes: WitMotion frames


def checksum(data: bytes | bytearray | memoryview) -> int:
    """WitMotion checksum of a frame's first ten bytes: their sum, low byte."""
    return sum(data[:10]) & 0xFF


def encode_frame(frame_type: int, words: Sequence[int]) -> bytes:
    """One 11-byte WitMotion frame.

    Parameters
    ----------
    frame_type : int
        Type byte, 0x50 ... 0x5A (0x51 acceleration).
    words : sequence of 4 int
        The four payload values, each clipped to int16 and sent little-endian.

    Returns
    -------
    bytes of length 11
    """
    if len(words) != 4:
        raise ValueError(f"a WitMotion frame carries 4 int16 words, got {len(words)}")
    clipped = [max(-32768, min(32767, int(w))) for w in words]
    body = struct.pack("<BB4h", HEADER, frame_type & 0xFF, *clipped)
    return body + bytes([checksum(body)])


def encode_acc_frame(acc_g: ArrayLike, temp_c: float = 25.0, range_g: float = DEFAULT_RANGE_G) -> bytes:
    """The 0x51 acceleration frame a module sends for ``acc_g`` (3,) in g at ``temp_c`` °C.

    Values beyond ``±range_g`` saturate at the int16 limits, as the sensor does.
    """
    ax, ay, az = (float(v) for v in np.asarray(acc_g, dtype=float).reshape(3))
    scale = 32768.0 / range_g
    words = [round(ax * scale), round(ay * scale), round(az * scale), round(temp_c * 100.0)]
    return encode_frame(TYPE_ACC, words)


class WitDecoded(NamedTuple):
    """What :func:`decode_witmotion` found in a buffer.

    ``samples`` holds ``(end, ax_g, ay_g, az_g, temp_c, saturated)`` per acceleration frame,
    ``end`` being the offset just past the frame in the buffer.
    """

    samples: list[tuple[int, float, float, float, float, bool]]
    consumed: int  # bytes fully processed; the rest is a partial frame to keep
    n_other: int  # valid frames of other types, skipped
    n_corrupt: int  # candidate frames (0x55 + known type) whose checksum failed
    n_skipped: int  # bytes discarded while resynchronising


def decode_witmotion(buf: bytes | bytearray, range_g: float = DEFAULT_RANGE_G) -> WitDecoded:
    """Decode every complete WitMotion frame in ``buf``.

    Resynchronisation follows the vendor's parser: a frame starts at 0x55; when the type is
    unknown or the checksum fails, shift by one byte and look for the next 0x55. An
    acceleration frame whose temperature lies outside the sensor's operating range is
    treated like a checksum failure (``TEMP_WORD_RANGE``).

    Parameters
    ----------
    buf : bytes
        Raw serial bytes, possibly starting or ending mid-frame.
    range_g : float
        Accelerometer full scale, g (acceleration = int16 · range_g / 32768).

    Returns
    -------
    WitDecoded
        Samples in g and °C; ``buf[consumed:]`` is an incomplete tail to prepend to the next
        read.
    """
    scale = range_g / 32768.0
    samples: list[tuple[int, float, float, float, float, bool]] = []
    n_other = n_corrupt = n_skipped = 0
    i, n = 0, len(buf)
    while True:
        start = buf.find(b"\x55", i)
        if start < 0:
            n_skipped += n - i
            i = n
            break
        n_skipped += start - i
        i = start
        if n - i < FRAME_LEN:
            if n - i >= 2 and buf[i + 1] not in KNOWN_TYPES:
                n_skipped += 1
                i += 1
                continue
            break
        if buf[i + 1] not in KNOWN_TYPES:
            n_skipped += 1
            i += 1
            continue
        if sum(buf[i : i + 10]) & 0xFF != buf[i + 10]:
            n_corrupt += 1
            n_skipped += 1
            i += 1
            continue
        if buf[i + 1] == TYPE_ACC:
            ax, ay, az, temp = struct.unpack_from("<4h", buf, i + 2)
            if not TEMP_WORD_RANGE[0] <= temp <= TEMP_WORD_RANGE[1]:
                n_corrupt += 1  # checksum passed by chance: not a frame
                n_skipped += 1
                i += 1
                continue
            saturated = max(abs(ax), abs(ay), abs(az)) >= 32767
            samples.append((i + FRAME_LEN, ax * scale, ay * scale, az * scale, temp / 100.0, saturated))
        else:
            n_other += 1
        i += FRAME_LEN
    return WitDecoded(samples, i, n_other, n_corrupt, n_skipped)


# --------------------------------------------------------------------------------------------
# Bytes: text lines


def encode_text_line(t_s: float, acc_g: ArrayLike) -> bytes:
    """One ``t,ax,ay,az`` line: device time in s, accelerations in g, newline-terminated."""
    ax, ay, az = (float(v) for v in np.asarray(acc_g, dtype=float).reshape(3))
    return f"{t_s:.5f},{ax:.5f},{ay:.5f},{az:.5f}\n".encode("ascii")


class TextDecoded(NamedTuple):
    """What :func:`decode_text_lines` found: ``(end, t_s, ax_g, ay_g, az_g)`` per good line."""

    samples: list[tuple[int, float, float, float, float]]
    consumed: int
    n_corrupt: int  # lines that were not four finite numbers
    n_skipped: int  # bytes discarded (bad lines, over-long lines)


def decode_text_lines(buf: bytes | bytearray) -> TextDecoded:
    """Decode complete ``t,ax,ay,az`` lines of ``buf`` (``\\n`` or ``\\r\\n`` terminated).

    Returns
    -------
    TextDecoded
        Good lines as floats (s, g, g, g); ``buf[consumed:]`` is a partial line to keep
        (dropped, and counted corrupt, once it grows past ``MAX_TEXT_LINE`` bytes).
    """
    samples: list[tuple[int, float, float, float, float]] = []
    n_corrupt = n_skipped = 0
    i = 0
    while True:
        end = buf.find(b"\n", i)
        if end < 0:
            if len(buf) - i > MAX_TEXT_LINE:
                n_corrupt += 1
                n_skipped += len(buf) - i
                i = len(buf)
            break
        line = bytes(buf[i:end]).strip()
        try:
            values = [float(x) for x in line.split(b",")]
        except ValueError:
            values = []
        if len(values) == 4 and all(math.isfinite(v) for v in values):
            samples.append((end + 1, *values))  # type: ignore[arg-type]
        elif line:
            n_corrupt += 1
            n_skipped += end + 1 - i
        i = end + 1
    return TextDecoded(samples, i, n_corrupt, n_skipped)


# --------------------------------------------------------------------------------------------
# Stateful decoder (keeps partial frames across reads)


@dataclass
class DecoderStats:
    """Running counts of one stream."""

    bytes: int = 0
    frames: int = 0  # acceleration frames (or good text lines) decoded
    other_frames: int = 0
    corrupt: int = 0
    skipped_bytes: int = 0
    saturated: int = 0

    def as_dict(self) -> dict[str, int]:
        """Plain counts for ``Recording.meta``."""
        return dict(self.__dict__)


class StreamDecoder:
    """Feed raw reads, get samples; partial frames or lines are kept for the next read.

    Parameters
    ----------
    mode : {"witmotion", "text"}
        Binary WitMotion frames or ``t,ax,ay,az`` lines.
    range_g : float
        Accelerometer full scale, g (WitMotion only).
    """

    def __init__(self, mode: Mode = "witmotion", range_g: float = DEFAULT_RANGE_G) -> None:
        if mode not in ("witmotion", "text"):
            raise ValueError(f"IMU mode must be 'witmotion' or 'text', got {mode!r}")
        self.mode = mode
        self.range_g = range_g
        self.stats = DecoderStats()
        self._tail = b""

    def feed(self, data: bytes) -> list[tuple[int, float, float, float, float]]:
        """Decode ``data`` after the kept tail.

        Returns
        -------
        list of (end, a, b, c, d)
            ``end`` is the offset just past the sample's last byte within ``data`` (≤ 0 would
            mean it completed in the tail, which cannot happen: a sample needs the new byte).
            WitMotion: ``(end, ax_g, ay_g, az_g, temp_c)``; text: ``(end, t_s, ax_g, ay_g, az_g)``.
        """
        self.stats.bytes += len(data)
        buf = self._tail + data
        offset = len(self._tail)
        out: list[tuple[int, float, float, float, float]] = []
        if self.mode == "witmotion":
            wit = decode_witmotion(buf, self.range_g)
            for end, ax, ay, az, temp, sat in wit.samples:
                out.append((end - offset, ax, ay, az, temp))
                self.stats.saturated += sat
            self.stats.other_frames += wit.n_other
            self.stats.corrupt += wit.n_corrupt
            self.stats.skipped_bytes += wit.n_skipped
            consumed = wit.consumed
        else:
            txt = decode_text_lines(buf)
            out = [(end - offset, t, ax, ay, az) for end, t, ax, ay, az in txt.samples]
            self.stats.corrupt += txt.n_corrupt
            self.stats.skipped_bytes += txt.n_skipped
            consumed = txt.consumed
        self.stats.frames += len(out)
        self._tail = bytes(buf[consumed:])
        return out


# --------------------------------------------------------------------------------------------
# Timestamps: de-jitter, gaps, rate


class ClockFit(NamedTuple):
    """A stream's sample instants on the host clock, de-jittered.

    ``times_s`` (n,) are host seconds; ``rate_hz`` the rate the device samples at (host
    clock); ``n_dropped`` the samples found missing; ``n_gaps`` at how many places.
    """

    times_s: NDArray[np.float64]
    rate_hz: float
    n_dropped: int
    n_gaps: int


def fit_clock(
    t_host_s: ArrayLike,
    rate_hz: float,
    *,
    t_device_s: ArrayLike | None = None,
    gap_s: float | None = None,
    jitter_s: float = 0.002,
) -> ClockFit:
    """Estimate the true sample instants of a stream from its host arrival times.

    A sensor samples on its own steady clock; the host sees each sample later by a USB/OS
    latency that varies and comes in bursts (a stalled driver or process delivers many
    samples at once). The instants are fitted as ``t0 + period·k`` on the *lower envelope*
    of the arrivals (the lower convex hull, :func:`_lower_envelope_slope`): the line under
    every arrival closest to them on average. Bursts therefore do not bend the fit, as they
    would bend a least-squares line.

    Lost samples (no counter in a WitMotion frame) show as a *persistent* step of the lower
    envelope: after the arrival gap they leave, every later sample is late by ``m·period``.
    A stall, in contrast, delays only its burst; later samples are on time again. So at
    every arrival interval longer than ``gap_s`` the envelope (minimum of ``t − period·k``)
    just after is compared with the envelope just before; where it rose by more than
    ``jitter_s`` the index of every later sample is advanced by ``round(rise/period)``. A
    minimum ignores the late samples of a burst, so stalls count nothing. The period starts
    as the median hull slope of five chunks and is refitted once on the corrected index.
    With device timestamps (text mode) the device clock is used directly: gaps are exact
    and the fit maps device time onto host time.

    Accuracy (our check, 1300 samples, 13 single lost samples, 0.5–3 ms latency): every
    loss found and instants within 0.6 ms at 180–200 Hz. Behind a USB bridge that batches
    with a latency timer (FTDI: 16 ms) raise ``jitter_s`` above it, or losses are invented.

    Parameters
    ----------
    t_host_s : array_like of shape (n,)
        Arrival times, host monotonic seconds, non-decreasing.
    rate_hz : float
        Expected delivered rate on the host clock, Hz; sets the default gap threshold.
    t_device_s : array_like of shape (n,), optional
        Device timestamps (text mode), s.
    gap_s : float, optional
        Arrival intervals longer than this may hide lost samples and are checked; default
        ``1.5/rate_hz + jitter_s``.
    jitter_s : float
        Envelope steps smaller than this are latency, not lost samples, s (ours: 2 ms, one
        USB frame plus scheduling, as CH340/CP210x bridges deliver). Losses shorter than
        this are not seen.

    Returns
    -------
    ClockFit
    """
    t = np.asarray(t_host_s, dtype=float)
    n = len(t)
    if n < 8:
        period = float(np.median(np.diff(t))) if n >= 2 else float("nan")
        return ClockFit(t.copy(), 1.0 / period if period > 0 else float("nan"), 0, 0)
    if t_device_s is not None:
        x = np.asarray(t_device_s, dtype=float)
        dx = np.diff(x)
        if np.all(dx > 0):
            step = float(np.median(dx))
            gaps = dx > 1.5 * step
            slope = _lower_envelope_slope(x - x[0], t)  # host s per device s
            times = float(np.min(t - slope * (x - x[0]))) + slope * (x - x[0])
            dropped = int(np.sum(np.round(dx[gaps] / step) - 1))
            return ClockFit(times, 1.0 / (slope * step), dropped, int(gaps.sum()))
        # device clock reset or garbled: fall back to arrival times
    k = np.arange(n, dtype=float)
    chunks = [c for c in np.array_split(np.arange(n), 5) if len(c) >= 8]
    period = float(np.median([_lower_envelope_slope(k[c], t[c]) for c in chunks]))
    gap = gap_s if gap_s is not None else 1.5 / rate_hz
    breaks = np.flatnonzero(np.diff(t) > gap) + 1
    # Ours: compare the envelope 0.1 s (at least 8 samples) either side of a gap; over so
    # short a span a period error of a few % moves it far less than one lost sample.
    width = max(8, round(0.1 * rate_hz))
    kk, dropped, places = k, 0, 0
    for _ in range(2):  # losses from the period, then the period from the corrected index
        kk, dropped, places = k.copy(), 0, 0
        for b in breaks:
            before = t[max(0, b - width) : b] - period * kk[max(0, b - width) : b]
            after = t[b : b + width] - period * kk[b : b + width]
            step = float(after.min() - before.min())
            if step > jitter_s:
                m = round(step / period)
                kk[b:] += m
                dropped += m
                places += 1
        period = _lower_envelope_slope(kk, t)
    times = float(np.min(t - period * kk)) + period * kk
    return ClockFit(times, 1.0 / period if period > 0 else float("nan"), int(dropped), places)


def _lower_envelope_slope(x: NDArray[np.float64], t: NDArray[np.float64]) -> float:
    """Slope of the line under every point ``(x, t)`` that minimises the mean distance to them.

    That line is the edge of the lower convex hull spanning ``mean(x)`` (the linear-programming
    clock-skew estimator of Moon, Skelly & Towsley, INFOCOM 1999): arrivals are never earlier
    than the samples, so the on-time ones form the hull and the late ones lie above it.
    ``x`` must be strictly increasing.
    """
    hull: list[int] = []
    for i in range(len(x)):  # Andrew's monotone chain, lower half
        while len(hull) >= 2:
            o, a = hull[-2], hull[-1]
            if (x[a] - x[o]) * (t[i] - t[o]) - (t[a] - t[o]) * (x[i] - x[o]) <= 0:
                hull.pop()
            else:
                break
        hull.append(i)
    if len(hull) < 2:
        return float((t[-1] - t[0]) / (x[-1] - x[0]))
    hx = x[hull]
    j = int(np.clip(np.searchsorted(hx, float(np.mean(x))), 1, len(hull) - 1))
    a, b = hull[j - 1], hull[j]
    return float((t[b] - t[a]) / (x[b] - x[a]))


def resample(times_s: ArrayLike, values: ArrayLike, grid_s: ArrayLike) -> NDArray[np.float64]:
    """Linear interpolation of ``values`` (n,) or (n, k) taken at ``times_s`` (n,) onto ``grid_s`` (m,).

    Grid points outside ``[times_s[0], times_s[-1]]`` are NaN (the caller decides).
    """
    t = np.asarray(times_s, dtype=float)
    v = np.asarray(values, dtype=float)
    g = np.asarray(grid_s, dtype=float)
    cols = v.reshape(len(t), -1)
    out = np.column_stack([np.interp(g, t, c, left=np.nan, right=np.nan) for c in cols.T])
    return out.reshape((len(g), *v.shape[1:]))


def select_axis(acc_g: ArrayLike, axis: Axis = "y", sign: int = 1) -> NDArray[np.float64]:
    """One sensor axis of ``acc_g`` (n, 3) in g as m/s² (n,), with the mounting sign applied."""
    if axis not in AXIS_INDEX:
        raise ValueError(f"IMU axis must be 'x', 'y' or 'z', got {axis!r}")
    if sign not in (1, -1):
        raise ValueError(f"IMU sign must be +1 or -1, got {sign!r}")
    return sign * G0_M_S2 * np.asarray(acc_g, dtype=float)[:, AXIS_INDEX[axis]]


# --------------------------------------------------------------------------------------------
# Captures


@dataclass
class ImuCapture:
    """What one IMU delivered between :meth:`ImuReader.start_capture` and ``stop_capture``.

    Attributes
    ----------
    name : str
        Which IMU (``"frame"``, ``"robot"``, a port name).
    t_host_s : ndarray of shape (n,)
        Arrival time of each sample on the reader's clock (host monotonic on the rig), s.
    acc_g : ndarray of shape (n, 3)
        Sensor-axis accelerations, g.
    rate_expected_hz : float
        Rate the stream should deliver on the host clock, Hz.
    t_device_s : ndarray of shape (n,) or None
        Device timestamps (text mode), s.
    temp_c : ndarray of shape (n,) or None
        Sensor temperature, °C (WitMotion mode).
    stats : dict
        Decoder counts over the capture (bytes, frames, corrupt, skipped_bytes, ...).
    t_begin_s, t_end_s : float
        Host times the capture started and stopped, s.
    jitter_s : float
        Arrival-latency spread for :func:`fit_clock`, s.
    """

    name: str
    t_host_s: NDArray[np.float64]
    acc_g: NDArray[np.float64]
    rate_expected_hz: float
    t_device_s: NDArray[np.float64] | None = None
    temp_c: NDArray[np.float64] | None = None
    stats: dict[str, int] = field(default_factory=dict)
    t_begin_s: float = float("nan")
    t_end_s: float = float("nan")
    jitter_s: float = 0.002
    _clock: ClockFit | None = field(default=None, repr=False)

    @property
    def n_samples(self) -> int:
        """Number of samples decoded."""
        return len(self.t_host_s)

    def clock(self) -> ClockFit:
        """De-jittered sample instants (cached; :func:`fit_clock`)."""
        if self._clock is None:
            self._clock = fit_clock(self.t_host_s, self.rate_expected_hz, t_device_s=self.t_device_s,
                                    jitter_s=self.jitter_s)
        return self._clock

    def check_rate(self, tolerance: float = 0.25) -> float:
        """Delivered rate, Hz; AdapterError when it is off the expected rate by more than ``tolerance``."""
        if self.n_samples < 8:
            raise AdapterError(
                f"IMU {self.name}: only {self.n_samples} samples in the capture "
                f"({self.stats.get('bytes', 0)} bytes, {self.stats.get('corrupt', 0)} corrupt frames)"
            )
        rate = self.clock().rate_hz
        expected = self.rate_expected_hz
        if not math.isfinite(rate) or abs(rate - expected) > tolerance * expected:
            raise AdapterError(
                f"IMU {self.name}: delivers {rate:.1f} Hz, expected {expected:.1f} Hz "
                "(check the module's output rate and baud with 'quietframe imu setup')"
            )
        return rate

    def sample_times(self, drift_tolerance: float = 0.005) -> tuple[NDArray[np.float64], bool]:
        """Host instants of the samples, s, and whether the fitted (drifting) clock was used.

        When the delivered rate is within ``drift_tolerance`` (relative) of the expected one
        and nothing was dropped, the device is trusted to sample at exactly the expected rate
        (a crystal beats any estimate from USB arrival times): ``t0 + k/rate_expected_hz``
        with ``t0`` on the lower envelope. Otherwise the fitted clock of :meth:`clock`.
        """
        fit = self.clock()
        drift = abs(fit.rate_hz - self.rate_expected_hz) / self.rate_expected_hz
        if fit.n_dropped == 0 and drift <= drift_tolerance and self.t_device_s is None:
            k = np.arange(self.n_samples) / self.rate_expected_hz
            return float(np.min(self.t_host_s - k)) + k, False
        return fit.times_s, True

    def sample_at(self, grid_s: ArrayLike, drift_tolerance: float = 0.005) -> NDArray[np.float64]:
        """Accelerations (m, 3) in g at host times ``grid_s`` (m,), s; NaN outside the capture."""
        return resample(self.sample_times(drift_tolerance)[0], self.acc_g, grid_s)

    def uniform(self, drift_tolerance: float = 0.005) -> tuple[float, NDArray[np.float64], bool]:
        """The samples on a uniform clock at the expected rate.

        When the delivered rate is within ``drift_tolerance`` (relative) of the expected one
        and nothing was dropped, the samples are taken as they are; otherwise they are
        resampled (linear interpolation on the de-jittered host clock).

        Returns
        -------
        t0_s : float
            Host time of the first uniform sample, s.
        acc_g : ndarray of shape (m, 3)
            Accelerations, g, one every ``1/rate_expected_hz`` s.
        resampled : bool
            Whether interpolation was needed.
        """
        fit = self.clock()
        t0 = float(fit.times_s[0])
        drift = abs(fit.rate_hz - self.rate_expected_hz) / self.rate_expected_hz
        if fit.n_dropped == 0 and drift <= drift_tolerance:
            return t0, self.acc_g.copy(), False
        m = math.floor((fit.times_s[-1] - t0) * self.rate_expected_hz) + 1
        grid = t0 + np.arange(m) / self.rate_expected_hz
        return t0, resample(fit.times_s, self.acc_g, grid), True

    def summary(self) -> dict[str, Any]:
        """Plain numbers for ``Recording.meta``: counts, rates, drops."""
        fit = self.clock() if self.n_samples >= 2 else ClockFit(self.t_host_s, float("nan"), 0, 0)
        return {
            **self.stats,
            "samples": self.n_samples,
            "rate_hz": fit.rate_hz,
            "rate_expected_hz": self.rate_expected_hz,
            "dropped": fit.n_dropped,
            "gaps": fit.n_gaps,
        }


# --------------------------------------------------------------------------------------------
# The background reader


class ImuReader:
    """A background thread reading one serial IMU, timestamping samples on the host clock.

    ``__init__`` only stores; :meth:`open` opens the port and starts the thread. The thread
    reads all the time (so the OS buffer never overflows and silence is noticed); samples
    are kept only between :meth:`start_capture` and :meth:`stop_capture`.

    Parameters
    ----------
    port : str
        Serial device (``/dev/ttyUSB0``, a pty slave path) or a pyserial URL.
    baud : int
        Baud rate (115200 carries 200 Hz of WitMotion frames; 9600 does not).
    mode : {"witmotion", "text"}
        Wire format.
    range_g : float
        Accelerometer full scale, g.
    rate_hz : float
        Expected delivered rate on the host clock, Hz.
    silence_timeout_s : float
        No sample for longer than this during a capture is an error, s.
    name : str
        Label in messages and meta.
    read_timeout_s : float
        Longest a single blocking read waits, s (bounds the thread's reaction time).
    jitter_s : float
        Arrival-latency spread of the USB bridge, s (:func:`fit_clock`).
    clock : Clock
        Timestamps and the silence timeout run on it (default the host's monotonic clock).
    """

    def __init__(
        self,
        port: str,
        *,
        baud: int = 115200,
        mode: Mode = "witmotion",
        range_g: float = DEFAULT_RANGE_G,
        rate_hz: float = DEFAULT_RATE_HZ,
        silence_timeout_s: float = 0.5,
        name: str = "imu",
        read_timeout_s: float = 0.02,
        jitter_s: float = 0.002,
        clock: Clock = SYSTEM_CLOCK,
    ) -> None:
        self.port = port
        self.clock = clock
        self.jitter_s = jitter_s
        self.baud = baud
        self.mode = mode
        self.range_g = range_g
        self.rate_hz = rate_hz
        self.silence_timeout_s = silence_timeout_s
        self.name = name
        self.read_timeout_s = read_timeout_s
        self._serial: Any = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._decoder = StreamDecoder(mode, range_g)
        self._capturing = False
        self._rows: list[tuple[float, float, float, float, float]] = []
        self._stats_at_start = DecoderStats()
        self._capture_begin = float("nan")
        self._last_sample = float("nan")
        self._fatal: str | None = None
        self._capture_error: str | None = None

    # lifecycle ------------------------------------------------------------------------------

    def open(self) -> ImuReader:
        """Open the port and start the reader thread; AdapterError if the port cannot open."""
        if self._thread is not None:
            return self
        import serial  # pyserial; imported here so the pure functions need no serial stack

        try:
            self._serial = serial.serial_for_url(self.port, baudrate=self.baud, timeout=self.read_timeout_s,
                                                 exclusive=True)
            self._serial.reset_input_buffer()
        except (serial.SerialException, OSError, ValueError) as exc:
            raise AdapterError(f"IMU {self.name}: cannot open {self.port}: {exc}") from exc
        self._last_sample = self.clock.now()
        self._thread = threading.Thread(target=self._run, name=f"imu-{self.name}", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop the thread (joined) and close the port; safe to call twice."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self._serial is not None:
            try:
                self._serial.close()
            except Exception:  # closing a vanished device must not mask the real error
                logger.debug("IMU %s: close failed", self.name, exc_info=True)
            self._serial = None

    def __enter__(self) -> ImuReader:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # capture --------------------------------------------------------------------------------

    def start_capture(self) -> None:
        """Begin keeping samples (any previous capture is discarded); AdapterError if dead."""
        self.check_health()
        with self._lock:
            self._rows = []
            self._stats_at_start = DecoderStats(**self._decoder.stats.as_dict())
            self._capture_begin = self.clock.now()
            self._capture_error = None
            self._capturing = True

    def stop_capture(self) -> ImuCapture:
        """Stop keeping samples and return them.

        Raises
        ------
        AdapterError
            The port failed or the stream went silent during the capture.
        """
        with self._lock:
            self._capturing = False
            rows, error = self._rows, self._capture_error or self._fatal
            self._rows = []
            now = self.clock.now()
            base = self._stats_at_start
            stats = {k: v - getattr(base, k) for k, v in self._decoder.stats.as_dict().items()}
            begin = self._capture_begin
        if error is None and not rows and now - begin > self.silence_timeout_s:
            error = (f"IMU {self.name}: no sample during the {now - begin:.2f} s capture "
                     f"({stats['bytes']} bytes)")
        if error is not None:
            raise AdapterError(error)
        arr = np.asarray(rows, dtype=float).reshape(-1, 5)
        if self.mode == "text":
            t_dev, acc, temp = arr[:, 1], arr[:, 2:5], None
        else:
            t_dev, acc, temp = None, arr[:, 1:4], arr[:, 4]
        return ImuCapture(self.name, arr[:, 0], acc, self.rate_hz, t_dev, temp, stats, begin, now,
                          self.jitter_s)

    def check_health(self) -> None:
        """Raise AdapterError if the port failed or no sample arrived for ``silence_timeout_s``."""
        with self._lock:
            error = self._capture_error or self._fatal
            last = self._last_sample
        if error is not None:
            raise AdapterError(error)
        if self._thread is None:
            raise AdapterError(f"IMU {self.name}: reader is not open")
        silent = self.clock.now() - last
        if silent > self.silence_timeout_s:
            raise AdapterError(self._silence_message(silent))

    @property
    def last_sample_s(self) -> float:
        """Host monotonic time the latest sample arrived, s."""
        with self._lock:
            return self._last_sample

    @property
    def stats(self) -> DecoderStats:
        """Decoder counts since :meth:`open` (a copy)."""
        with self._lock:
            return DecoderStats(**self._decoder.stats.as_dict())

    # thread ---------------------------------------------------------------------------------

    def _silence_message(self, silent_s: float) -> str:
        s = self._decoder.stats
        return (f"IMU {self.name} on {self.port}: no valid sample for {silent_s:.2f} s "
                f"(limit {self.silence_timeout_s:g} s; {s.bytes} bytes, {s.corrupt} corrupt frames so far)")

    def _run(self) -> None:
        # Every sample of a read gets the read's time: the last one arrived just before it,
        # earlier ones earlier still, and fit_clock's lower envelope picks the least-delayed.
        while not self._stop.is_set():
            try:
                waiting = self._serial.in_waiting
                data = self._serial.read(max(1, min(waiting, 65536)))
            except Exception as exc:  # pyserial raises SerialException/OSError/TypeError on a vanished port
                with self._lock:
                    self._fatal = f"IMU {self.name}: port {self.port} failed: {exc}"
                logger.warning("%s", self._fatal)
                return
            now = self.clock.now()
            with self._lock:
                if data:
                    samples = self._decoder.feed(data)
                    if samples:
                        self._last_sample = now
                        if self._capturing:
                            self._rows.extend((now, *s[1:]) for s in samples)
                if (self._capturing and self._capture_error is None
                        and now - max(self._last_sample, self._capture_begin) > self.silence_timeout_s):
                    self._capture_error = self._silence_message(now - self._last_sample)
