"""Decoded-frame rate of the WitMotion reader under garbage (issue 6: "report the decoded-frame
rate under 10 % garbage").

Two measurements:

1. **Decoder on bytes** (:func:`adapters.imu.decode_witmotion`, fed in random chunks through
   :class:`adapters.imu.StreamDecoder`): 20 000 acceleration frames, each carrying its index,
   with a share of the stream's bytes replaced by garbage. *between*: garbage bursts are
   inserted between frames (line noise while idle, a reconnecting bridge); *anywhere*: the
   same number of garbage bytes is inserted at random byte positions, also inside frames,
   which then cannot be decoded. Decoded = frames whose index and values match a sent frame;
   false = decoded frames that were never sent.
2. **Live**: the emulator's pty at 4 kHz (200 Hz × speed-up 20) with 10 % garbage through
   pyserial and :class:`adapters.imu.ImuReader`.

Run: ``.venv/bin/python benchmarks/bench_imu.py [--out benchmarks/results/imu_garbage.md]``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from adapters.emulator import EmulatorFaults, RigEmulator
from adapters.imu import TYPE_ACC, ImuReader, StreamDecoder, encode_frame

N_FRAMES = 20_000
FRACTIONS = (0.0, 0.05, 0.10, 0.20, 0.30)


def _frames(n: int) -> list[bytes]:
    """Frame ``k`` carries words ``(k mod 30000, −k mod 30000, 16384, 2500)``."""
    return [encode_frame(TYPE_ACC, [k % 30000, -(k % 30000), 16384, 2500]) for k in range(n)]


def _stream(frames: list[bytes], fraction: float, mode: str, rng: np.random.Generator) -> bytes:
    """Frames with ``fraction`` of the resulting stream's bytes garbage."""
    n_bytes = 11 * len(frames)
    n_garbage = round(fraction / (1.0 - fraction) * n_bytes)
    garbage = rng.integers(0, 256, size=n_garbage, dtype=np.uint8).tobytes()
    if mode == "between":
        cuts = np.sort(rng.integers(0, len(frames) + 1, size=n_garbage))
        counts = np.bincount(cuts, minlength=len(frames) + 1)
        out, g = bytearray(), 0
        for k, frame in enumerate(frames):
            out += garbage[g : g + counts[k]] + frame
            g += counts[k]
        return bytes(out + garbage[g:])
    clean = b"".join(frames)
    positions = np.sort(rng.integers(0, len(clean) + 1, size=n_garbage))
    out, last = bytearray(), 0
    for pos, byte in zip(positions, garbage, strict=True):
        out += clean[last:pos] + bytes([byte])
        last = pos
    return bytes(out + clean[last:])


def bench_decoder(seed: int = 0) -> list[dict[str, float | str]]:
    """Rows of the decoder-on-bytes table."""
    rng = np.random.default_rng(seed)
    frames = _frames(N_FRAMES)
    scale = 16.0 / 32768.0
    rows = []
    for mode in ("between", "anywhere"):
        for fraction in FRACTIONS:
            data = _stream(frames, fraction, mode, rng)
            dec = StreamDecoder()
            got, pos = [], 0
            t0 = time.perf_counter()
            while pos < len(data):
                step = int(rng.integers(1, 512))
                got += dec.feed(data[pos : pos + step])
                pos += step
            dt = time.perf_counter() - t0
            words = {(round(s[1] / scale), round(s[2] / scale)) for s in got}
            sent = {(k % 30000, -(k % 30000)) for k in range(N_FRAMES)}
            rows.append({
                "mode": mode, "garbage": fraction,
                "decoded": len(words & sent) / len(sent),
                "false": len(words - sent),
                "corrupt": dec.stats.corrupt,
                "mb_s": len(data) / dt / 1e6,
            })
    return rows


def bench_live(seconds: float = 2.0, fraction: float = 0.10) -> dict[str, float]:
    """Decoded-frame rate through a real pty and pyserial at 4 kHz with ``fraction`` garbage."""
    emu = RigEmulator(speedup=20.0, faults=EmulatorFaults(garbage_fraction=fraction))
    with emu, ImuReader(emu.start().imu_ports["robot"], rate_hz=4000.0, name="robot",
                        silence_timeout_s=1.0) as reader:
        emu.pause_imus()
        time.sleep(0.1)  # drain: nothing in flight
        written0 = emu.imus["robot"].frames_written
        reader.start_capture()
        emu.pause_imus(False)
        time.sleep(seconds)
        emu.pause_imus()
        time.sleep(0.1)
        cap = reader.stop_capture()
        written = emu.imus["robot"].frames_written - written0
    return {"garbage": cap.stats["skipped_bytes"] / cap.stats["bytes"], "written": written,
            "decoded": cap.n_samples, "rate": cap.n_samples / max(written, 1),
            "corrupt": cap.stats["corrupt"], "rate_hz": cap.clock().rate_hz}


def report(rows: list[dict[str, float | str]], live: dict[str, float]) -> str:
    """The markdown page."""
    lines = [
        "# IMU reader under garbage (benchmarks/bench_imu.py)",
        "",
        f"Decoder on bytes: {N_FRAMES} WitMotion acceleration frames, random read sizes 1–511 bytes.",
        "*between*: garbage inserted between frames; *anywhere*: at random byte positions, also",
        "inside frames (a frame hit by garbage is lost: nothing can restore its bytes).",
        "",
        "| garbage placement | garbage share | frames decoded | false frames | corrupt candidates | MB/s |",
        "| --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in rows:
        share, decoded = 100 * float(r["garbage"]), 100 * float(r["decoded"])
        lines.append(f"| {r['mode']} | {share:.0f} % | {decoded:.2f} % | "
                     f"{r['false']} | {r['corrupt']} | {float(r['mb_s']):.2f} |")
    lines += [
        "",
        "Live: emulator pty → pyserial → `ImuReader`, 200 Hz × speed-up 20 = 4 kHz, 10 % garbage",
        "between frames, 2 s capture.",
        "",
        "| garbage share | frames written | frames decoded | decoded-frame rate | corrupt | fitted rate |",
        "| ---: | ---: | ---: | ---: | ---: | ---: |",
        f"| {100 * live['garbage']:.1f} % | {int(live['written'])} | {int(live['decoded'])} | "
        f"{100 * live['rate']:.2f} % | {int(live['corrupt'])} | {live['rate_hz']:.0f} Hz |",
        "",
        "The streams are paused before the capture starts and before it stops, so written and",
        "decoded count exactly the same frames.",
        "",
        "Reading: garbage *between* frames costs nothing at any share (resynchronisation by",
        "one-byte shifts to the next 0x55, as the vendor parser). Garbage *inside* frames",
        "destroys them; the decoded share is then what survives, about exp(−10·g/(1−g)).",
        "False frames are random bytes that pass the 8-bit checksum (1 in 256) and the",
        "temperature plausibility test (1 in 5): about 1 per 4000 corrupt candidates. Their values",
        "are random, so a trial with many corrupt frames is failed by the adapter",
        "(`max_corrupt_fraction`, 5 %) rather than measured.",
        "",
    ]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=None, help="also write the markdown here")
    args = parser.parse_args()
    text = report(bench_decoder(), bench_live())
    print(text)
    if args.out is not None:
        args.out.write_text(text, encoding="utf-8")


if __name__ == "__main__":
    main()
