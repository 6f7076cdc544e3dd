"""``quietframe profile``: what the physics alone says about one (v, a, j) (docs/method.md §1–3)."""

from __future__ import annotations

from typing import Any

from agent.config import Config
from objectives.path import DoorPath, pick_place_cycle
from objectives.spectrum import harmonic_amplitudes, harmonic_proximity, safe_cycle_time_windows


def profile_report(config: Config, v: float, a: float, j: float, n_harmonics: int = 9) -> dict[str, Any]:
    """Reached peaks, cycle time and odd harmonics of the PPM on the config's cell.

    Parameters
    ----------
    config : Config
        Supplies the path, blend radius and dwell (``[cell]``) and, if known, the frame's
        resonance (``cell.resonance_hz``, ``cell.resonance_band_hz``).
    v, a, j : float
        Velocity (mm/s), acceleration (mm/s²) and jerk (mm/s³) limits.
    n_harmonics : int
        Highest harmonic order listed.

    Returns
    -------
    dict
        ``cycle_time_s``, ``peak_velocity`` (mm/s), ``peak_acceleration`` (mm/s²),
        ``harmonics``: list of ``{order, freq_hz, amplitude}`` (odd orders, amplitude in
        mm/s², plus ``proximity`` λ when the resonance is known) and, when a band is known,
        ``safe_cycle_time_windows_s``.
    """
    cell = config.cell
    path = DoorPath(cell.path_mm, cell.blend_radius_mm)
    cycle = pick_place_cycle(path, v, a, j, cell.dwell_s)
    spectrum = harmonic_amplitudes(path.length_mm, v, a, j, cell.dwell_s, max_order=n_harmonics)
    odd = spectrum.orders % 2 == 1
    harmonics: list[dict[str, Any]] = [
        {"order": int(k), "freq_hz": float(f), "amplitude": float(amp)}
        for k, f, amp in zip(spectrum.orders[odd], spectrum.freq_hz[odd],
                             spectrum.amplitude_mm_s2[odd], strict=True)
    ]
    report: dict[str, Any] = {
        "params": {"v": v, "a": a, "j": j},
        "stroke_mm": path.length_mm,
        "dwell_s": cell.dwell_s,
        "cycle_time_s": cycle.period_s,
        "base_freq_hz": 1.0 / cycle.period_s,
        "peak_velocity": cycle.move.v_peak,
        "peak_acceleration": cycle.move.a_peak,
        "harmonics": harmonics,
    }
    if cell.resonance_hz is not None:
        lam = harmonic_proximity(1.0 / cycle.period_s, cell.resonance_hz, spectrum.orders[odd])
        for h, value in zip(harmonics, lam, strict=True):
            h["proximity"] = float(value)
        report["resonance_hz"] = cell.resonance_hz
    if cell.resonance_band_hz is not None:
        t_range = (0.1 * cycle.period_s, 3.0 * cycle.period_s)
        windows = safe_cycle_time_windows(cell.resonance_band_hz, n_harmonics, t_range)
        report["resonance_band_hz"] = list(cell.resonance_band_hz)
        report["max_order"] = n_harmonics
        report["safe_cycle_time_windows_s"] = [[lo, hi] for lo, hi in windows]
    return report
