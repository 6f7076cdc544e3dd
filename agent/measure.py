"""Features of one trial from its recordings: every adapter is measured the same way.

The numbers come from :mod:`objectives.features` (docs/method.md §4); this module only walks the
repeats, summarises them (mean, standard error) and collects flags.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from adapters import Recording
from objectives.features import (
    estimate_cycle_time_s,
    is_saturated,
    outlier_repeats,
    summarize_repeats,
    vibration_index,
)

FEATURES = ("cycle_time_s", "vibration")
# Ours: the least standard error a trial reports, the features' resolution: 0.5 ms for a period
# read at 200 Hz with interpolation, 5 mm/s² for one LSB of a ±16 g 16-bit accelerometer. Four
# repeats that agree to the last digit do not make a measurement exact, and GPs with zero noise
# are ill-conditioned.
SEM_FLOOR = {"cycle_time_s": 5e-4, "vibration": 5e-3}


class BadSignal(ValueError):
    """A recording gives no usable feature (no motion found, non-finite value, ...)."""


@dataclass(frozen=True)
class TrialFeatures:
    """Per-repeat features and their summary.

    Attributes
    ----------
    per_repeat : dict
        ``cycle_time_s`` (s) and ``vibration`` (m/s²), one value per repeat.
    mean, sem : dict
        Mean and standard error of the mean over the repeats that are not outliers
        (:func:`objectives.features.outlier_repeats`; at least :data:`SEM_FLOOR`), same keys
        and units.
    flags : list of str
        E.g. ``"saturated:frame"`` when a repeat's frame signal sat at the sensor's range,
        ``"outlier:vibration:repeat 3"`` for a repeat left out of the summary.
    """

    per_repeat: dict[str, list[float]]
    mean: dict[str, float]
    sem: dict[str, float]
    flags: list[str] = field(default_factory=list)


def _per_sensor(value: object, sensor: str) -> object:
    """``meta`` entries are either one value for both sensors or ``{"robot": …, "frame": …}``."""
    return value.get(sensor) if isinstance(value, dict) else value


def _saturation_flags(rec: Recording) -> set[str]:
    """Sensors that clipped: as the adapter reports it (``meta["saturated"]``) or as the signal
    shows it at the sensor's full scale (``meta["range_m_s2"]``, docs/method.md §4)."""
    flags = set()
    for sensor, signal in (("robot", rec.robot_acc), ("frame", rec.frame_acc)):
        full_scale = _per_sensor(rec.meta.get("range_m_s2"), sensor)
        reported = bool(_per_sensor(rec.meta.get("saturated", False), sensor))
        seen = isinstance(full_scale, int | float) and full_scale > 0 and is_saturated(signal, full_scale)
        if reported or seen:
            flags.add(f"saturated:{sensor}")
    return flags


def trial_features(recordings: Sequence[Recording]) -> TrialFeatures:
    """Cycle time (docs/method.md §4, from the platform) and vibration (max |frame acc|) per repeat.

    Raises
    ------
    BadSignal
        No recordings, or a repeat whose signals give no finite feature; the message names
        the repeat and the reason.
    """
    if not recordings:
        raise BadSignal("the adapter returned no recordings")
    per_repeat: dict[str, list[float]] = {name: [] for name in FEATURES}
    flags: set[str] = set()
    for k, rec in enumerate(recordings):
        try:
            values = (
                estimate_cycle_time_s(rec.robot_acc, rec.fs, rec.n_cycles),
                vibration_index(rec.frame_acc),
            )
        except ValueError as exc:
            raise BadSignal(f"repeat {k + 1}: {exc}") from exc
        for name, value in zip(FEATURES, values, strict=True):
            if not math.isfinite(value):
                raise BadSignal(f"repeat {k + 1}: non-finite {name} ({value})")
            per_repeat[name].append(float(value))
        # Physics: the n_cycles cycles found must fit in the recording; a cut-short recording
        # still yields a period, but one fitted to too few cycles (often a multiple of the true one).
        duration_s = len(rec.robot_acc) / rec.fs
        if rec.n_cycles * values[0] > duration_s:
            raise BadSignal(f"repeat {k + 1}: {rec.n_cycles} cycles of {values[0]:.3f} s do not fit "
                            f"in the {duration_s:.2f} s recording (cut short?)")
        flags |= _saturation_flags(rec)
    summaries = {}
    for name, values in per_repeat.items():  # outliers stay in per_repeat, not in the summary
        outliers = outlier_repeats(values)
        flags |= {f"outlier:{name}:repeat {k + 1}" for k in np.flatnonzero(outliers)}
        summaries[name] = summarize_repeats(np.asarray(values)[~outliers])
    return TrialFeatures(
        per_repeat=per_repeat,
        mean={name: s.mean for name, s in summaries.items()},
        sem={name: max(s.sem, SEM_FLOOR[name]) for name, s in summaries.items()},
        flags=sorted(flags),
    )
