"""``quietframe imu setup`` / ``imu check``: configure a WitMotion module, verify its mounting.

Plain functions returning plain dicts; ``agent/cli.py`` parses arguments and prints them.

WitMotion configuration commands are 5 bytes, ``FF AA <register> <low> <high>``; a change
needs the unlock command first and the save command after (vendor protocol):

=========================== ================= ===========================================
command                     bytes             meaning
=========================== ================= ===========================================
unlock                      FF AA 69 88 B5    allow register writes for ~10 s
output rate (RRATE, 0x03)   FF AA 03 0B 00    0x0B = 200 Hz
baud (BAUD, 0x04)           FF AA 04 06 00    0x06 = 115200 baud (takes effect at once)
save (SAVE, 0x00)           FF AA 00 00 00    write the registers to flash
=========================== ================= ===========================================
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from adapters.clock import SYSTEM_CLOCK, Clock
from adapters.contract import AdapterError
from adapters.imu import (
    AXIS_INDEX,
    BITS_PER_BYTE,
    DEFAULT_RANGE_G,
    DEFAULT_RATE_HZ,
    FRAME_LEN,
    ImuReader,
    Mode,
)

UNLOCK = bytes.fromhex("FFAA6988B5")
SAVE = bytes.fromhex("FFAA000000")
REG_RATE, REG_BAUD = 0x03, 0x04
# Vendor: RRATE codes (Hz -> register value) and BAUD codes (baud -> register value).
RATE_CODES: dict[float, int] = {0.1: 0x01, 0.5: 0x02, 1.0: 0x03, 2.0: 0x04, 5.0: 0x05, 10.0: 0x06,
                                20.0: 0x07, 50.0: 0x08, 100.0: 0x09, 200.0: 0x0B}
BAUD_CODES: dict[int, int] = {4800: 0x01, 9600: 0x02, 19200: 0x03, 38400: 0x04, 57600: 0x05,
                              115200: 0x06, 230400: 0x07}
# Vendor: a factory module sends time, acceleration, angular-rate and angle frames every
# sample (4 × 11 bytes); ours: the bandwidth check assumes that, so it holds before anyone
# trims the output content.
FACTORY_FRAMES_PER_SAMPLE = 4
# Ours: keep the UART below 90 % load.
MAX_UART_LOAD = 0.9


def command(register: int, value: int) -> bytes:
    """A WitMotion register write ``FF AA <register> <value low> <value high>``."""
    return bytes([0xFF, 0xAA, register & 0xFF, value & 0xFF, (value >> 8) & 0xFF])


def required_baud(rate_hz: float, frames_per_sample: int = FACTORY_FRAMES_PER_SAMPLE) -> float:
    """Smallest baud rate that carries ``rate_hz`` samples of ``frames_per_sample`` 11-byte frames (8N1)."""
    return rate_hz * frames_per_sample * FRAME_LEN * BITS_PER_BYTE / MAX_UART_LOAD


def check_bandwidth(rate_hz: float, baud: int, frames_per_sample: int = FACTORY_FRAMES_PER_SAMPLE) -> None:
    """ValueError, with the arithmetic, when ``baud`` cannot carry ``rate_hz`` of frames."""
    need = required_baud(rate_hz, frames_per_sample)
    if baud < need:
        frames_per_s = baud / BITS_PER_BYTE / FRAME_LEN
        raise ValueError(
            f"{baud} baud carries at most {frames_per_s:.0f} frames/s of {FRAME_LEN} bytes, but "
            f"{rate_hz:g} Hz × {frames_per_sample} frame types needs {rate_hz * frames_per_sample:.0f} "
            f"frames/s (>= {need:.0f} baud); use 115200"
        )


def setup_commands(rate_hz: float = DEFAULT_RATE_HZ, target_baud: int = 115200) -> list[tuple[str, bytes]]:
    """The command sequence of :func:`imu_setup`, ``(name, bytes)`` in sending order."""
    if rate_hz not in RATE_CODES:
        raise ValueError(f"rate_hz must be one of {sorted(RATE_CODES)}, got {rate_hz!r}")
    if target_baud not in BAUD_CODES:
        raise ValueError(f"baud must be one of {sorted(BAUD_CODES)}, got {target_baud!r}")
    check_bandwidth(rate_hz, target_baud)
    return [
        ("unlock", UNLOCK),
        ("rate", command(REG_RATE, RATE_CODES[rate_hz])),
        ("baud", command(REG_BAUD, BAUD_CODES[target_baud])),
        ("unlock", UNLOCK),  # sent at the new baud rate: the module switched at once
        ("save", SAVE),
    ]


def imu_setup(
    port: str,
    baud: int = 9600,
    *,
    target_baud: int = 115200,
    rate_hz: float = DEFAULT_RATE_HZ,
    verify_s: float = 1.0,
    gap_s: float = 0.1,
    dry_run: bool = False,
    clock: Clock = SYSTEM_CLOCK,
) -> dict[str, Any]:
    """Configure a WitMotion module for quietframe: 200 Hz output at 115200 baud, saved.

    Parameters
    ----------
    port : str
        Serial device of the module.
    baud : int
        The module's current baud rate (factory: 9600).
    target_baud : int
        Baud rate to switch to; refused when it cannot carry ``rate_hz`` (9600 carries 87
        frames/s, 200 Hz needs 200–800).
    rate_hz : float
        Output rate, Hz.
    verify_s : float
        After saving, read this long at ``target_baud`` and report the delivered rate, s
        (0 skips it).
    gap_s : float
        Pause after each command, s (the module needs a few ms per register write).
    dry_run : bool
        Only return the commands.
    clock : Clock
        What the verification is timed on (default the host's monotonic clock).

    Returns
    -------
    dict
        ``port``, ``baud_before``, ``baud_after``, ``rate_hz``, ``commands`` (name, hex) and,
        when verified, ``verified_rate_hz`` and ``frames``.

    Raises
    ------
    ValueError
        Unknown rate or baud, or a baud too slow for the rate.
    AdapterError
        The port cannot be opened, or verification found no frames.
    """
    commands = setup_commands(rate_hz, target_baud)
    result: dict[str, Any] = {
        "port": port, "baud_before": baud, "baud_after": target_baud, "rate_hz": rate_hz,
        "commands": [(name, data.hex(" ").upper()) for name, data in commands], "dry_run": dry_run,
    }
    if dry_run:
        return result
    import serial

    def send(at_baud: int, batch: list[tuple[str, bytes]]) -> None:
        try:
            with serial.serial_for_url(port, baudrate=at_baud, timeout=0.1, write_timeout=1.0) as ser:
                for _, data in batch:
                    ser.write(data)
                    ser.flush()
                    time.sleep(gap_s)
        except (serial.SerialException, OSError) as exc:
            raise AdapterError(f"imu setup: cannot write to {port} at {at_baud} baud: {exc}") from exc

    send(baud, commands[:3])
    send(target_baud, commands[3:])
    if verify_s > 0:
        check = imu_check(port, verify_s, baud=target_baud, rate_hz=rate_hz, clock=clock)
        result["verified_rate_hz"] = check["rate_hz"]
        result["frames"] = check["samples"]
    return result


def imu_check(
    port: str,
    seconds: float = 3.0,
    *,
    baud: int = 115200,
    mode: Mode = "witmotion",
    range_g: float = DEFAULT_RANGE_G,
    rate_hz: float = DEFAULT_RATE_HZ,
    rate_tolerance: float = 0.1,
    clock: Clock = SYSTEM_CLOCK,
) -> dict[str, Any]:
    """Read a module for ``seconds`` and report rate, noise and the direction of gravity.

    Run it with the robot at rest to read noise and mounting; push the platform along +Y by
    hand during the check and ``moved_axis`` tells which sensor axis (and sign) follows.

    Parameters
    ----------
    port : str
        Serial device.
    seconds : float
        Capture length, s (> 0).
    baud, mode, range_g, rate_hz
        As :class:`adapters.imu.ImuReader`.
    rate_tolerance : float
        Relative deviation of the delivered rate that still counts as OK.
    clock : Clock
        What ``seconds`` and the rate are measured on (default the host's monotonic clock).

    Returns
    -------
    dict
        ``samples``, ``rate_hz``, ``expected_rate_hz``, ``rate_ok``, ``corrupt``,
        ``skipped_bytes``, ``dropped``, ``mean_g`` / ``noise_g`` (std) / ``excursion_g``
        (min, max minus mean) per axis in g, ``gravity`` (``axis`` like ``"+z"``, ``g``,
        ``tilt_deg`` from that axis), ``moved_axis`` (signed axis of the largest excursion,
        or None at rest), ``temperature_c`` and ``warnings`` (list of str).

    Raises
    ------
    AdapterError
        The port cannot be opened, or no frame arrived.
    """
    if not (math.isfinite(seconds) and seconds > 0):
        raise ValueError(f"seconds must be > 0, got {seconds!r}")
    with ImuReader(port, baud=baud, mode=mode, range_g=range_g, rate_hz=rate_hz,
                   silence_timeout_s=max(1.0, 0.5 * seconds), name=port, clock=clock) as reader:
        reader.start_capture()
        deadline = clock.now() + seconds
        while clock.now() < deadline:
            clock.sleep(min(0.05, max(0.0, deadline - clock.now())))
            reader.check_health()
        cap = reader.stop_capture()
    if cap.n_samples < 2:
        raise AdapterError(f"imu check: {cap.n_samples} frames from {port} in {seconds:g} s")
    summary = cap.summary()
    acc = cap.acc_g
    mean, std = acc.mean(axis=0), acc.std(axis=0)
    names = list(AXIS_INDEX)
    g_axis = int(np.argmax(np.abs(mean)))
    g_norm = float(np.linalg.norm(mean))
    tilt = math.degrees(math.acos(min(1.0, abs(mean[g_axis]) / g_norm))) if g_norm > 0 else float("nan")
    dev = acc - mean
    lo, hi = dev.min(axis=0), dev.max(axis=0)
    swing = np.maximum(-lo, hi)
    k = int(np.argmax(swing))
    moved = None
    if swing[k] > max(0.05, 8.0 * std.min()):  # ours: 50 mg or 8 noise sigmas counts as a push
        moved = ("+" if hi[k] >= -lo[k] else "-") + names[k]
    rate = summary["rate_hz"]
    rate_ok = bool(math.isfinite(rate) and abs(rate - rate_hz) <= rate_tolerance * rate_hz)
    warnings: list[str] = []
    if not rate_ok:
        warnings.append(f"delivered {rate:.1f} Hz, expected {rate_hz:g} Hz: run 'quietframe imu setup'")
    if not 0.9 < g_norm < 1.1:
        warnings.append(f"|mean| = {g_norm:.3f} g, not 1 g: wrong range_g or the module is moving")
    if tilt > 5.0:
        warnings.append(f"gravity is {tilt:.1f}° off the {names[g_axis]} axis: the module is tilted")
    if summary["corrupt"] or summary["dropped"]:
        warnings.append(f"{summary['corrupt']} corrupt and {summary['dropped']} dropped frames")
    return {
        "port": port,
        "seconds": seconds,
        "samples": cap.n_samples,
        "rate_hz": rate,
        "expected_rate_hz": rate_hz,
        "rate_ok": rate_ok,
        "corrupt": summary["corrupt"],
        "skipped_bytes": summary["skipped_bytes"],
        "dropped": summary["dropped"],
        "mean_g": dict(zip(names, mean.tolist(), strict=True)),
        "noise_g": dict(zip(names, std.tolist(), strict=True)),
        "excursion_g": {n: (float(a), float(b)) for n, a, b in zip(names, lo, hi, strict=True)},
        "gravity": {"axis": ("+" if mean[g_axis] >= 0 else "-") + names[g_axis], "g": g_norm,
                    "tilt_deg": tilt},
        "moved_axis": moved,
        "temperature_c": float(np.mean(cap.temp_c)) if cap.temp_c is not None else None,
        "warnings": warnings,
    }
