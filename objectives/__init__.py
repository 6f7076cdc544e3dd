"""Pure maths on numbers and arrays (numpy/scipy only): jerk-limited profiles, the PPM path,
spectra and harmonics, features from IMU signals, and the priority-fused fitness (docs/method.md).

The names below can be imported from the package itself (``from objectives import DoorPath``);
each one's module is imported when the name is first asked for, not with the package: the
config needs only ``objectives.path``, and importing every module with it (scipy.signal and
scipy.stats through ``features`` and ``frame``) cost ``quietframe status`` over a second.
"""

from __future__ import annotations

import importlib
from typing import Any

_NAMES_BY_MODULE: dict[str, tuple[str, ...]] = {
    "features": ("FrequencyResponse", "RepeatSummary", "Resonance", "estimate_cycle_time_s",
                 "expected_vibration_index", "find_resonance", "frequency_response", "is_saturated",
                 "saturation_fraction", "summarize_repeats", "vibration_index"),
    "fitness": ("cycle_time_penalty", "fused_fitness", "normalised_vibration", "vibration_range"),
    "frame": ("FrameMode", "ModalFrame", "identify_frame", "steady_state_peaks"),
    "path": ("DEFAULT_BLEND_RADIUS_MM", "DEFAULT_DWELL_S", "PAPER_PATH_MM", "CartesianSamples", "DoorPath",
             "PickPlaceCycle", "pick_place_cycle"),
    "profiles": ("JerkLimitedMove", "MoveSamples", "cycle_time_s", "jerk_limited_move", "move_duration_s",
                 "reached_peaks"),
    "spectrum": ("AmplitudeSpectrum", "HarmonicSpectrum", "amplitude_spectrum", "harmonic_amplitudes",
                 "harmonic_proximity", "resonant_cycle_times", "safe_cycle_time_windows"),
}
_MODULE_OF = {name: module for module, names in _NAMES_BY_MODULE.items() for name in names}
__all__ = sorted(_MODULE_OF)


def __getattr__(name: str) -> Any:
    """The exported ``name``, its module imported on first use (PEP 562)."""
    if name not in _MODULE_OF:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{_MODULE_OF[name]}"), name)
    globals()[name] = value  # later lookups skip this function
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
