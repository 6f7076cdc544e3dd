"""The safety envelope: which ``(v, a, j)`` a campaign may send to a robot at all.

Every candidate is checked here before anything reaches a controller (the KEBA client calls
:meth:`SafetyEnvelope.check` inside the only function that formats a ``SET`` line), and the
campaign loop checks it before a trial starts, so a candidate outside is refused, logged and
marked failed. Two layers of limits apply, the tighter one wins:

* robot limits ``v_max``, ``a_max``, ``j_max`` (paper's robot: 5 m/s, 100 m/s², docs/method.md §1;
  the jerk cap is whatever the site configures);
* optional cell limits ``cell_v_max``, ``cell_a_max``, ``cell_j_max`` (tighter, e.g. a fragile
  gripper or a short stroke) and minimums ``v_min``, ``a_min``, ``j_min``.

Config: the ``[safety]`` table of a campaign, every key optional::

    [safety]
    v_max = 5000.0        # mm/s
    a_max = 100000.0      # mm/s^2
    j_max = 5000000.0     # mm/s^3
    cell_v_max = 3000.0   # optional, mm/s
    v_min = 200.0         # optional, mm/s
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

from adapters.contract import AdapterError, MotionParams

logger = logging.getLogger("quietframe.safety")

# Paper (docs/method.md §1): the robot's velocity and acceleration limits, 5 m/s and 100 m/s².
DEFAULT_V_MAX_MM_S = 5000.0
DEFAULT_A_MAX_MM_S2 = 100000.0
# Ours: the paper gives no jerk limit; twice the top of its jerk grid (2.5e6 mm/s³, docs/method.md
# §8) until the site configures the controller's real cap.
DEFAULT_J_MAX_MM_S3 = 5.0e6

_UNITS = {"v": "mm/s", "a": "mm/s^2", "j": "mm/s^3"}


class EnvelopeViolation(AdapterError):
    """A candidate lies outside the safety envelope; it was not sent anywhere.

    Attributes
    ----------
    parameter : str
        ``"v"``, ``"a"`` or ``"j"`` (the first violated one).
    value : float
        The candidate's value, in the parameter's unit.
    limit : float
        The limit it broke, same unit.
    key : str
        The envelope field that holds the limit, e.g. ``"cell_v_max"``.
    """

    def __init__(self, message: str, *, parameter: str, value: float, limit: float, key: str) -> None:
        super().__init__(message)
        self.parameter = parameter
        self.value = value
        self.limit = limit
        self.key = key


@dataclass(frozen=True, kw_only=True)
class SafetyEnvelope:
    """Robot and cell limits on the motion parameters (mm/s, mm/s², mm/s³).

    Parameters
    ----------
    v_max, a_max, j_max : float
        Robot limits on velocity (mm/s), acceleration (mm/s²) and jerk (mm/s³).
    cell_v_max, cell_a_max, cell_j_max : float or None
        Optional cell-specific upper limits; must not exceed the robot limits.
    v_min, a_min, j_min : float
        Lower limits (default 0: any positive value).

    Raises
    ------
    ValueError
        A limit that is not a positive finite number, a cell limit above the robot limit, or
        a minimum above the effective maximum; the message names the field.
    """

    v_max: float = DEFAULT_V_MAX_MM_S
    a_max: float = DEFAULT_A_MAX_MM_S2
    j_max: float = DEFAULT_J_MAX_MM_S3
    cell_v_max: float | None = None
    cell_a_max: float | None = None
    cell_j_max: float | None = None
    v_min: float = 0.0
    a_min: float = 0.0
    j_min: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if value is None and f.name.startswith("cell_"):
                continue
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise ValueError(f"safety.{f.name} must be a finite number, got {value!r}")
            if f.name.endswith("_min") and value < 0:
                raise ValueError(f"safety.{f.name} must be >= 0, got {value!r}")
            if f.name.endswith("_max") and value <= 0:
                raise ValueError(f"safety.{f.name} must be > 0, got {value!r}")
            object.__setattr__(self, f.name, float(value))
        for name in "vaj":
            robot, cell = getattr(self, f"{name}_max"), getattr(self, f"cell_{name}_max")
            if cell is not None and cell > robot:
                raise ValueError(
                    f"safety.cell_{name}_max = {cell:g} {_UNITS[name]} is looser than the robot limit "
                    f"safety.{name}_max = {robot:g}; cell limits may only tighten"
                )
            low, (high, key) = getattr(self, f"{name}_min"), self.upper(name)
            if low > high:
                raise ValueError(
                    f"safety.{name}_min = {low:g} {_UNITS[name]} is above safety.{key} = {high:g}"
                )

    def upper(self, name: str) -> tuple[float, str]:
        """Effective upper limit of parameter ``name`` (``"v"``, ``"a"``, ``"j"``) and its key."""
        robot, cell = getattr(self, f"{name}_max"), getattr(self, f"cell_{name}_max")
        if cell is not None and cell < robot:
            return cell, f"cell_{name}_max"
        return robot, f"{name}_max"

    def violations(self, params: MotionParams) -> list[EnvelopeViolation]:
        """Every limit ``params`` breaks, in the order v, a, j (empty when inside)."""
        found: list[EnvelopeViolation] = []
        for name in "vaj":
            value = float(getattr(params, name))
            high, key = self.upper(name)
            low = getattr(self, f"{name}_min")
            unit = _UNITS[name]
            if not math.isfinite(value) or value <= 0:
                found.append(EnvelopeViolation(
                    f"{name} = {value!r} {unit} is not a positive finite number",
                    parameter=name, value=value, limit=0.0, key=f"{name}_min"))
            elif value > high:
                kind = "cell" if key.startswith("cell_") else "robot"
                found.append(EnvelopeViolation(
                    f"{name} = {value:g} {unit} exceeds the {kind} limit safety.{key} = {high:g} {unit}",
                    parameter=name, value=value, limit=high, key=key))
            elif value < low:
                found.append(EnvelopeViolation(
                    f"{name} = {value:g} {unit} is below safety.{name}_min = {low:g} {unit}",
                    parameter=name, value=value, limit=low, key=f"{name}_min"))
        return found

    def contains(self, params: MotionParams) -> bool:
        """``True`` when ``params`` lies inside the envelope."""
        return not self.violations(params)

    def check(self, params: MotionParams) -> None:
        """Refuse a candidate outside the envelope.

        Parameters
        ----------
        params : MotionParams
            The candidate ``(v, a, j)`` in mm/s, mm/s², mm/s³.

        Raises
        ------
        EnvelopeViolation
            One line naming every violated parameter, its value and the limit; the first
            violation's fields are on the exception. The refusal is logged as a warning.
        """
        found = self.violations(params)
        if not found:
            return
        first = found[0]
        message = "candidate refused by the safety envelope: " + "; ".join(str(v) for v in found)
        logger.warning("%s (params %s)", message, params)
        raise EnvelopeViolation(message, parameter=first.parameter, value=first.value,
                                limit=first.limit, key=first.key)

    @classmethod
    def from_config(cls, config: Mapping[str, Any]) -> SafetyEnvelope:
        """Build the envelope from a campaign config's ``[safety]`` table.

        Parameters
        ----------
        config : mapping
            The whole campaign config as plain data (its ``safety`` table is read; absent
            means the defaults), or the ``safety`` table itself.

        Returns
        -------
        SafetyEnvelope

        Raises
        ------
        ValueError
            An unknown key or a bad value, one line naming ``safety.<key>``.
        """
        known = {f.name for f in fields(cls)}
        if "safety" in config:
            section = config["safety"] if config["safety"] is not None else {}
        elif set(config) <= known:
            section = config  # the table itself
        else:
            section = {}  # a whole config without [safety]: the defaults
        if not isinstance(section, Mapping):
            raise ValueError(f"safety must be a table, got {type(section).__name__}")
        unknown = sorted(set(section) - known)
        if unknown:
            raise ValueError(f"safety.{unknown[0]} is not a known key (expected: {', '.join(sorted(known))})")
        return cls(**dict(section))

    def as_dict(self) -> dict[str, float | None]:
        """The envelope as a plain ``[safety]`` table (None for unset cell limits)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}
