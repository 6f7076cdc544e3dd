"""Campaign configuration: the TOML file of docs/design.md "Config", validated once at the edge.

The fixed tables are ``[search]``, ``[objective]``, ``[campaign]`` and ``[adapter]``; ours are
``[cell]`` (the path and timing the robot program runs), ``[safety]`` (the envelope no
candidate may leave) and ``[grid]`` (the paper's baseline). A file with only the fixed keys is
complete; every other key has a default. Unknown keys and wrong types are errors that name
the key and the file. ``[adapter.options]`` is free-form here and validated by the adapter.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from objectives.path import DEFAULT_BLEND_RADIUS_MM, DEFAULT_DWELL_S, PAPER_PATH_MM


class ConfigError(ValueError):
    """A config file is malformed; the message is one line naming the file and the key."""


class _Table(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


Range = tuple[float, float]


class SearchBox(_Table):
    """The box of docs/method.md §8 / Table 1, paper units."""

    v: Range = (1000.0, 3000.0)  # mm/s
    a: Range = (20000.0, 80000.0)  # mm/s^2
    j: Range = (500000.0, 2500000.0)  # mm/s^3

    @model_validator(mode="after")
    def _ordered(self) -> SearchBox:
        for name in ("v", "a", "j"):
            lo, hi = getattr(self, name)
            if not (0 < lo < hi):
                raise ValueError(f"{name} must be [low, high] with 0 < low < high, got [{lo}, {hi}]")
        return self

    def bounds(self) -> dict[str, Range]:
        return {"v": self.v, "a": self.a, "j": self.j}


class Objective(_Table):
    """docs/method.md §6: the required cycle time Td and the fitness' penalty."""

    cycle_time_max_s: float = Field(0.8, gt=0)


class Campaign(_Table):
    """How trials are spent."""

    budget: int = Field(20, ge=1)  # total trials, confirmation included
    repeats: int = Field(4, ge=1)
    seed: int = 0
    # Space-filling (Sobol) trials before the model. 3: with the physics prior, 3 beat 5 on every
    # problem of the trials-to-target benchmark (benchmarks/results/trials_to_target.md); the
    # frame identification needs recordings of >= 2 trials.
    initial_trials: int = Field(3, ge=2)
    acquisition: Literal["fused", "constrained"] = "fused"
    batch_size: int = Field(1, ge=1)  # q: identical cells running in parallel
    max_retries: int = Field(2, ge=0)  # per candidate, after an adapter error
    confirm_repeats: int = Field(4, ge=1)  # repeats of the confirmation trial
    # Ours: the GA polish asks T_mean + kappa·σ_T <= Td; the cycle-time GP is precise (σ_T of
    # milliseconds), so the margin costs little and the confirmation trial meets Td.
    polish_kappa: float = Field(2.0, ge=0)
    # Optional early stop: end the search (then polish and confirm) once the expected
    # improvement of every one of the last `early_stop_trials` model-based proposals was below
    # `early_stop_ei` (the expected improvement of agent/model/acquisition.py, whatever the
    # surrogate: of the fitness for "fused", of the vibration in m/s² for "constrained"). Off by
    # default: the budget is the engineer's to spend.
    early_stop_ei: float | None = Field(None, gt=0)
    early_stop_trials: int = Field(3, ge=1)
    # Ours: every `explore_every`-th model trial after the first `explore_every` ones is proposed
    # on the surrogate without the vibration prior (agent/proposers.py), where the data alone
    # expect improvement: the leave-one-out check sees the prior only where trials are, and a
    # prior that misplaces the optimum far from them goes unnoticed. 0: never. 3 was benchmarked.
    explore_every: int = Field(3, ge=0)
    # Surrogates (agent/model/priors.py): "physics" (default: the analytic cycle time of
    # docs/method.md §1 as the cycle-time GP's prior mean, and a vibration prior, the response of
    # the commanded motion through a frame model, both on the cell identified from the trials so
    # far (docs/method.md §9.5) and refitted before every proposal, each kept only while it
    # predicts the trials no worse than the plain GP (§9.6)), "cycle_time" (the cycle-time prior
    # alone) or "plain" (docs/method.md §5 as published). Whichever, the proposals come from
    # agent/model/acquisition.py on that surrogate. The priors need the fused acquisition. Unset:
    # "physics" with the fused acquisition (chosen by the trials-to-target benchmark), "plain"
    # with the constrained one.
    surrogate: Literal["plain", "cycle_time", "physics"] = "physics"

    @model_validator(mode="before")
    @classmethod
    def _default_surrogate(cls, data: Any) -> Any:
        if isinstance(data, dict) and "surrogate" not in data and data.get("acquisition") == "constrained":
            return {**data, "surrogate": "plain"}
        return data

    @model_validator(mode="after")
    def _priors_need_fused(self) -> Campaign:
        if self.surrogate != "plain" and self.acquisition != "fused":
            raise ValueError(f"surrogate = {self.surrogate!r} needs acquisition = 'fused' (the "
                             "priors are tuned and benchmarked with the fused fitness only)")
        return self


class Adapter(_Table):
    """docs/design.md "Contracts": ``kind`` and, for ``"python"``, ``target``."""

    kind: Literal["simulated", "mujoco", "keba", "python"] = "simulated"
    target: str | None = None
    options: dict[str, Any] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _target(self) -> Adapter:
        if self.kind == "python" and not self.target:
            raise ValueError("kind 'python' needs target = 'package.module:Factory'")
        return self


class Cell(_Table):
    """The robot program's motion: the door path P0–P3 and its timing (docs/method.md §1)."""

    path_mm: tuple[tuple[float, float, float], ...] = PAPER_PATH_MM
    blend_radius_mm: float = Field(DEFAULT_BLEND_RADIUS_MM, ge=0)
    dwell_s: float = Field(DEFAULT_DWELL_S, ge=0)
    n_cycles: int = Field(4, ge=1)
    resonance_hz: float | None = Field(None, gt=0)  # frame's natural frequency, if known
    resonance_band_hz: Range | None = None  # measured band around it, if known
    # Low-pass bandwidth of the frame IMU, Hz (MPU9250 DLPF A_DLPFCFG = 3: 44.8); the physics
    # surrogate passes its predicted frame response through it, as the sensor did.
    frame_sensor_bandwidth_hz: float = Field(44.8, gt=0)


class Safety(_Table):
    """The envelope no candidate may leave: robot limits (docs/method.md §1), tighter cell limits
    and minimums; see :class:`adapters.envelope.SafetyEnvelope`, which checks them."""

    v_max: float = Field(5000.0, gt=0)  # mm/s
    a_max: float = Field(100000.0, gt=0)  # mm/s^2
    j_max: float = Field(5.0e6, gt=0)  # mm/s^3, our conservative default cap
    cell_v_max: float | None = Field(None, gt=0)
    cell_a_max: float | None = Field(None, gt=0)
    cell_j_max: float | None = Field(None, gt=0)
    v_min: float = Field(0.0, ge=0)
    a_min: float = Field(0.0, ge=0)
    j_min: float = Field(0.0, ge=0)


class Grid(_Table):
    """The experiment grid (docs/method.md §8): ``[start, stop, step]`` per parameter."""

    v: tuple[float, float, float] = (1000.0, 3000.0, 500.0)
    a: tuple[float, float, float] = (20000.0, 80000.0, 10000.0)
    j: tuple[float, float, float] = (500000.0, 2500000.0, 250000.0)

    def points(self) -> np.ndarray:
        """All grid points, shape ``(n, 3)`` columns (v, a, j) in paper units."""
        axes = [np.arange(lo, hi + step / 2, step) for lo, hi, step in (self.v, self.a, self.j)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


class Config(_Table):
    """A whole campaign file."""

    search: SearchBox = SearchBox()
    objective: Objective = Objective()
    campaign: Campaign = Campaign()
    adapter: Adapter = Adapter()
    cell: Cell = Cell()
    safety: Safety = Safety()
    grid: Grid = Grid()

    def as_plain(self) -> dict[str, Any]:
        """The config as JSON-ready plain data (what adapters and the state file get)."""
        return self.model_dump(mode="json")


def _first_error(exc: ValidationError) -> str:
    err = exc.errors()[0]
    key = ".".join(str(p) for p in err["loc"]) or "(top level)"
    if err["type"] == "extra_forbidden":
        return f"{key}: unknown key"
    if err["type"] == "value_error":
        return f"{key}: {err['msg'].removeprefix('Value error, ')}"
    return f"{key}: {err['msg']} (got {err.get('input')!r})"


def parse_config(data: dict[str, Any], source: str = "<config>") -> Config:
    """Validate plain data (a parsed TOML file or a state file's copy) into a :class:`Config`."""
    try:
        return Config.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(f"{source}: {_first_error(exc)}") from None


def load_config(path: str | Path) -> Config:
    """Read and validate a campaign TOML file; one-line :class:`ConfigError` on any problem."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read config ({exc.strerror})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None
    return parse_config(data, str(path))
