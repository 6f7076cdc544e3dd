"""The campaign state file (docs/design.md "Campaign state"): one JSON file, written atomically.

It holds the config and the ledger of trials; the ledger is enough to rebuild the Ax
experiment (:meth:`agent.ax_engine.Optimizer.rebuild`), so nothing of Ax is stored. A save
serialises only the ledger rows that changed (:meth:`Trial.json_text`) and the campaign's
other fields, so its CPU is the same at trial 300 as at trial 3; the bytes written grow by
≈ 1 kB per trial (benchmarks/results/speed.md). Raw recordings live
in ``.npz`` files beside it, named in the ledger with their sha256. State is data: JSON only
(no pickle), validated on load; a truncated, hand-broken, newer-schema or hash-mismatched file
is a one-line :class:`StateError` and is never overwritten.

One writer at a time (docs/design.md "Campaign state"): a process that changes the state holds
:class:`StateLock`, an exclusive ``flock`` on ``S.json.lock`` that the kernel drops when the
process ends, however it ends (a ``kill -9`` leaves no stale lock). Who holds it (pid, host,
since when, command) is written beside it in ``S.json.lock.info``, for the one-line refusal a
second writer gets. Readers never need the lock: the state is replaced atomically, so they
read the last complete snapshot.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import socket
import sys
import tempfile
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal

import numpy as np
from filelock import Timeout, UnixFileLock
from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, ValidationError

from adapters import Recording

# Schema 2 dropped schema 1's Ax snapshot ("ax"): schema 1 files are read (the snapshot is
# ignored, the experiment is rebuilt from the ledger); a schema 1 reader must refuse schema 2
# files, since it would take the missing snapshot for a campaign that has not started in Ax.
SCHEMA = 2

TrialStatus = Literal["running", "completed", "failed", "abandoned"]
# "transfer": proposed from earlier campaigns (agent.transfer); "check": a re-measurement by
# ``quietframe check`` (agent.check), in the ledger but not in the model's data nor the budget.
TrialKind = Literal["initial", "model", "grid", "confirm", "transfer", "check"]
CampaignMode = Literal["active", "grid"]  # Sobol then the model chooses, or the paper's full grid


# Where the ledger's rows go in the state file's text (a string no JSON value of the state holds).
_TRIALS_SLOT = "\x00trials\x00"


class StateError(ValueError):
    """The state file cannot be used as it is; the message is one line naming the file."""


class StateLocked(StateError):
    """Another process holds the state file's lock; the message names it (pid, host, since)."""


class CampaignError(RuntimeError):
    """The campaign cannot go on (e.g. the adapter keeps failing); the state file is valid."""


class _Data(BaseModel):
    model_config = ConfigDict(extra="forbid")


class RecordingsRef(_Data):
    """Where a trial's raw recordings are: a path relative to the state file, and its hash."""

    path: str
    sha256: str


class Attempt(_Data):
    """One run of a trial's parameters on the adapter (a retry or a re-run adds one)."""

    started_at: str
    finished_at: str | None = None
    error: str | None = None


class Trial(_Data):
    """One ledger row: a candidate, what happened to it and what was measured.

    ``per_repeat``, ``mean`` and ``sem`` are keyed by feature: ``cycle_time_s`` (s) and
    ``vibration`` (m/s²).
    """

    index: int
    ax_index: int | None = None
    kind: TrialKind
    params: dict[str, float]
    status: TrialStatus
    attempts: list[Attempt] = Field(default_factory=list)
    per_repeat: dict[str, list[float]] = Field(default_factory=dict)
    mean: dict[str, float] = Field(default_factory=dict)
    sem: dict[str, float] = Field(default_factory=dict)
    flags: list[str] = Field(default_factory=list)
    duration_s: float | None = None
    error: str | None = None
    note: str | None = None
    recordings: RecordingsRef | None = None
    predicted: dict[str, Any] | None = None  # the surrogate's view, for GA-polished trials
    expected_improvement: float | None = None  # of a model trial (agent/model/acquisition.py)
    # The surrogate that chose a model trial, per output: {"used": "physics" | "plain", and the
    # leave-one-out log predictive densities compared, "lpd_physics", "lpd_plain" (nats), or
    # "reused": true where the fit reused an earlier one's choice (between two full fits)};
    # "explore": true where [campaign] explore_every left the vibration prior out;
    # "amplitude_law": true where that prior integrated the frame's nonlinear main mode;
    # "mode_drive": true where it drove each frame mode by its own mix (docs/method.md §9.11).
    surrogate: dict[str, dict[str, Any]] | None = None
    # This row's JSON as the state file holds it (see :meth:`json_text`); cleared on assignment.
    _json: str | None = PrivateAttr(default=None)

    def __setattr__(self, name: str, value: Any) -> None:
        super().__setattr__(name, value)
        if not name.startswith("_"):
            super().__setattr__("_json", None)

    def json_text(self) -> str:
        """This row as the state file writes it (``json.dumps(..., indent=1)`` of its plain data).

        A finished row's text is kept until one of its fields is assigned again, so a save
        serialises only the rows that changed: writing the campaign's 300th trial costs no
        more CPU than its 3rd. The campaign changes a row by assigning its fields; the
        containers inside it (attempts, features) are filled in place only while it runs,
        and a running row is always serialised afresh.
        """
        text = self._json
        if text is None:
            text = json.dumps(self.model_dump(mode="json", by_alias=True), indent=1, allow_nan=False)
            if self.status != "running":
                super().__setattr__("_json", text)
        return text


class CampaignState(_Data):
    """The whole file."""

    schema_: int = Field(SCHEMA, alias="schema")
    created_at: str
    updated_at: str
    config: dict[str, Any]
    mode: CampaignMode = "active"
    trials: list[Trial] = Field(default_factory=list)
    budget: int | None = None  # total trials the last run spent up to (None: files before it was kept)
    recommendation: dict[str, Any] | None = None
    events: list[str] = Field(default_factory=list)
    # The cell the trials measured against the configured [cell] (agent.model.priors.
    # CellEstimate.as_record), plus "warned": the mismatch line once shown on stderr.
    cell: dict[str, Any] | None = None
    # The leave-one-out summary of the newest surrogate fit, {"completed": n, "loo": {...}}
    # (agent.status shows it without refitting while n is still the number of completed trials).
    model_fit: dict[str, Any] | None = None
    # Where priors came from beyond this campaign's own config and recordings: the earlier
    # campaigns of ``run --from`` (agent.transfer.Source.record: kind, path, sha256, trials, ...).
    provenance: list[dict[str, Any]] = Field(default_factory=list)
    # The verdicts of ``quietframe check`` (agent.check.CheckResult.as_record), oldest first.
    checks: list[dict[str, Any]] = Field(default_factory=list)

    model_config = ConfigDict(extra="forbid", populate_by_name=True)

    def counted(self) -> list[Trial]:
        """Trials that delivered data (they count against the budget); ``check`` trials measure
        whether the cell still is the one the model learned, and are neither."""
        return [t for t in self.trials if t.status == "completed" and t.kind != "check"]


def now_iso() -> str:
    """UTC wall-clock time as an ISO-8601 string (seconds)."""
    return datetime.now(UTC).isoformat(timespec="seconds")


def new_state(config: dict[str, Any], mode: CampaignMode = "active") -> CampaignState:
    """An empty campaign for ``config`` (plain data)."""
    stamp = now_iso()
    return CampaignState(created_at=stamp, updated_at=stamp, config=config, mode=mode)


def atomic_write_bytes(path: Path, payload: bytes) -> None:
    """Write ``payload`` to ``path`` via a temporary file, fsync and rename (POSIX atomic)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(payload)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


def save_state(path: str | Path, state: CampaignState) -> None:
    """Write the state atomically (temporary file, fsync, rename)."""
    state.updated_at = now_iso()
    atomic_write_bytes(Path(path), state_json(state).encode("utf-8"))


def state_json(state: CampaignState) -> str:
    """The state file's text: ``json.dumps(state, indent=1)`` of its plain data, the same
    characters, with each ledger row's text from :meth:`Trial.json_text` (kept for finished
    rows), so a save re-serialises only the rows that changed and the campaign's other fields."""
    rest = state.model_dump(mode="json", by_alias=True, exclude={"trials"})
    plain = {(field.alias or name): _TRIALS_SLOT if name == "trials" else rest[field.alias or name]
             for name, field in CampaignState.model_fields.items()}
    text = json.dumps(plain, indent=1, allow_nan=False)
    rows = ",\n".join("  " + row.json_text().replace("\n", "\n  ") for row in state.trials)
    return text.replace(json.dumps(_TRIALS_SLOT), f"[\n{rows}\n ]" if rows else "[]", 1)


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def load_state(path: str | Path, *, verify_recordings: bool = True) -> CampaignState:
    """Read and validate a state file.

    Raises
    ------
    StateError
        File missing or unreadable, not complete JSON (e.g. truncated), of a newer schema,
        not of the expected shape, or naming recordings whose sha256 does not match.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise StateError(f"{path}: cannot read state file ({exc.strerror})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise StateError(f"{path}: not valid JSON, truncated or corrupt ({exc.msg} at line "
                         f"{exc.lineno}); it was left untouched") from None
    if not isinstance(data, dict) or not isinstance(data.get("schema"), int):
        raise StateError(f"{path}: not a quietframe state file (no integer 'schema' key)")
    if data["schema"] > SCHEMA:
        raise StateError(f"{path}: written by a newer quietframe (schema {data['schema']}, this "
                         f"version reads {SCHEMA}); upgrade quietframe")
    if data["schema"] == 1:  # its Ax snapshot is not needed: Ax is rebuilt from the ledger
        data = {**{k: v for k, v in data.items() if k != "ax"}, "schema": SCHEMA}
    try:
        state = CampaignState.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        key = ".".join(str(p) for p in err["loc"])
        raise StateError(f"{path}: invalid state at {key}: {err['msg']}") from None
    if verify_recordings:
        for trial in state.trials:
            ref = trial.recordings
            if ref is None:
                continue
            npz = path.parent / ref.path
            if not npz.is_file():
                raise StateError(f"{path}: trial {trial.index} recordings {ref.path} are missing")
            if _sha256(npz) != ref.sha256:
                raise StateError(f"{path}: trial {trial.index} recordings {ref.path} do not match "
                                 "their sha256 (changed or corrupt)")
    return state


def recordings_dir(state_path: str | Path) -> Path:
    """Folder of a campaign's ``.npz`` files: ``S.recordings/`` beside ``S.json``."""
    state_path = Path(state_path)
    return state_path.parent / f"{state_path.stem}.recordings"


def write_recordings(target: str | Path, recordings: list[Recording]) -> str:
    """Write recordings atomically as one ``.npz`` file; return its sha256.

    Arrays: ``robot_acc`` and ``frame_acc`` of shape ``(repeats, n_samples)`` (m/s², padded
    with NaN when repeats differ in length), ``lengths``, ``fs`` (Hz), ``n_cycles``; ``meta``
    as a JSON string. No pickled objects.
    """
    n = max(len(r.robot_acc) for r in recordings)
    robot, frame = (np.full((len(recordings), n), np.nan) for _ in range(2))
    for k, rec in enumerate(recordings):
        robot[k, : len(rec.robot_acc)] = rec.robot_acc
        frame[k, : len(rec.frame_acc)] = rec.frame_acc
    buffer = io.BytesIO()
    np.savez_compressed(
        buffer,
        robot_acc=robot,
        frame_acc=frame,
        lengths=np.array([len(r.robot_acc) for r in recordings]),
        fs=np.array([r.fs for r in recordings]),
        n_cycles=np.array([r.n_cycles for r in recordings]),
        meta=np.array(json.dumps([r.meta for r in recordings], default=str)),
    )
    payload = buffer.getvalue()
    atomic_write_bytes(Path(target), payload)
    return hashlib.sha256(payload).hexdigest()


def save_recordings(state_path: str | Path, name: str, recordings: list[Recording]) -> RecordingsRef:
    """Store a trial's raw recordings as ``<name>.npz`` beside the state file (path + sha256)."""
    target = recordings_dir(state_path) / f"{name}.npz"
    sha = write_recordings(target, recordings)
    return RecordingsRef(path=os.path.relpath(target, Path(state_path).parent), sha256=sha)


def read_recordings(source: str | Path) -> list[Recording]:
    """Read recordings written by :func:`write_recordings` (``allow_pickle=False``)."""
    with np.load(source, allow_pickle=False) as data:
        metas = json.loads(str(data["meta"]))
        return [
            Recording(
                fs=float(data["fs"][k]),
                robot_acc=data["robot_acc"][k, :length],
                frame_acc=data["frame_acc"][k, :length],
                n_cycles=int(data["n_cycles"][k]),
                meta=metas[k],
            )
            for k, length in enumerate(data["lengths"])
        ]


def load_recordings(state_path: str | Path, ref: RecordingsRef) -> list[Recording]:
    """Read a trial's recordings back from beside the state file."""
    return read_recordings(Path(state_path).parent / ref.path)


class StateLock:
    """The exclusive lock of one state file, held by a process that may change it.

    ``flock`` on ``<state>.lock`` (via :class:`filelock.UnixFileLock`): the kernel releases it
    when the process ends, so a killed writer leaves no stale lock. After acquiring, the holder
    writes ``<state>.lock.info`` (pid, host, since, command) so that a refused second writer
    can say who is in the way; the file is removed on release (one left by a killed process
    is stale and overwritten by the next holder).

    Parameters
    ----------
    state_path : path
        The campaign state file (it need not exist yet).

    Examples
    --------
    >>> with StateLock("S.json"):       # doctest: +SKIP
    ...     Campaign(config, "S.json").run()
    """

    def __init__(self, state_path: str | Path) -> None:
        self.state_path = Path(state_path)
        self.lock_path = self.state_path.with_name(self.state_path.name + ".lock")
        self.info_path = self.state_path.with_name(self.state_path.name + ".lock.info")
        self._lock = UnixFileLock(str(self.lock_path), timeout=0)

    def acquire(self) -> StateLock:
        """Take the lock now or raise :class:`StateLocked` naming the holder (never waits)."""
        self.lock_path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._lock.acquire(timeout=0)
        except Timeout:
            raise StateLocked(f"{self.state_path}: in use by another quietframe ({self.holder()}); "
                              "wait for it to finish or stop it, then run again") from None
        info = {"pid": os.getpid(), "host": socket.gethostname(), "since": now_iso(),
                "command": " ".join(["quietframe", *sys.argv[1:]])}
        atomic_write_bytes(self.info_path, json.dumps(info).encode("utf-8"))
        return self

    def release(self) -> None:
        """Drop the lock and its holder file; safe to call when not held."""
        if self._lock.is_locked:
            self.info_path.unlink(missing_ok=True)
            self._lock.release()

    def holder(self) -> str:
        """Who holds the lock, from the holder file, as ``pid 123 on host since <UTC time>``."""
        try:
            info = json.loads(self.info_path.read_text(encoding="utf-8"))
            return (f"pid {info['pid']} on {info['host']} since {info['since']}: "
                    f"{info.get('command', '?')}")
        except (OSError, ValueError, KeyError, TypeError):  # the holder is just starting
            return "holder not yet recorded"

    def __enter__(self) -> StateLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()
