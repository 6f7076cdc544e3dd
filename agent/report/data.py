"""What the campaign report draws from: one campaign's ledger, model and recordings.

:class:`ReportData` loads a state file once and hands the figure functions of
:mod:`agent.report.figures` plain numbers: the completed trials, the trial the report calls
*recommended* and the *baseline* trial, the two-kernel surrogate (fitted once, on demand) and
each trial's raw recordings. Whatever is missing or too small for a figure raises
:class:`FigureSkipped` with a sentence that says so; the report prints that sentence instead
of the figure.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from adapters import Recording
from agent.config import Config
from agent.ledger import fit_surrogate, incumbent, is_feasible, load_campaign_config
from agent.model.surrogate import TwoKernelGPR
from agent.state import CampaignState, StateError, Trial, load_recordings, load_state
from objectives.fitness import vibration_range

# Ours: fewer completed trials than this and a GP over three inputs is a guess (the same
# threshold as ``quietframe status``'s model score).
MIN_TRIALS_FOR_SURROGATE = 4


class FigureSkipped(Exception):
    """A figure cannot be drawn from this campaign; the message says why, in one sentence."""


@dataclass
class ReportData:
    """One campaign, read once, as the figures need it.

    Parameters
    ----------
    state_path : Path
        The campaign's JSON state file.
    state : CampaignState
        Its content.
    config : Config
        The campaign's validated config.
    warnings : list of str
        Problems found while loading that do not stop the report (e.g. a changed
        recordings file); shown at the top of the page.

    Attributes
    ----------
    td_s : float
        Required cycle time Td, s.
    budget : int
        Total trials the campaign last ran to.
    completed : list of Trial
        Completed trials in ledger order (the ones that carry data).
    """

    state_path: Path
    state: CampaignState
    config: Config
    warnings: list[str] = field(default_factory=list)
    _gp: TwoKernelGPR | None = field(default=None, init=False, repr=False)
    _gp_error: str | None = field(default=None, init=False, repr=False)
    _bad_recordings: set[int] = field(default_factory=set, init=False, repr=False)

    @classmethod
    def load(cls, state_path: str | Path) -> ReportData:
        """Read a state file for the report.

        Recordings are checked trial by trial: a missing or changed ``.npz`` file costs only
        the figures drawn from that trial's signals (it is named in :attr:`warnings`), not
        the whole report.

        Raises
        ------
        StateError
            The state file itself is unreadable, truncated, of a newer schema or malformed.
        """
        path = Path(state_path)
        state = load_state(path, verify_recordings=False)
        data = cls(path, state, load_campaign_config(state, str(path)))
        data._check_recordings()
        return data

    def _check_recordings(self) -> None:
        for trial in self.state.trials:
            ref = trial.recordings
            if ref is None:
                continue
            npz = self.state_path.parent / ref.path
            if not npz.is_file():
                problem = "missing"
            elif hashlib.sha256(npz.read_bytes()).hexdigest() != ref.sha256:
                problem = "changed since the trial (sha256 mismatch)"
            else:
                continue
            self._bad_recordings.add(trial.index)
            self.warnings.append(f"trial {trial.index}: recordings {ref.path} {problem}; its signals "
                                 "are left out of the figures")

    # -- the ledger ------------------------------------------------------------------------------

    @property
    def td_s(self) -> float:
        return self.config.objective.cycle_time_max_s

    @property
    def budget(self) -> int:
        """Total trials the campaign last ran to (``--budget`` or the config's; older state
        files, which did not store it, give the config's)."""
        return self.state.budget or self.config.campaign.budget

    @property
    def completed(self) -> list[Trial]:
        return self.state.counted()

    def feasible(self, trial: Trial) -> bool:
        """Whether a trial's mean cycle time meets Td."""
        return is_feasible(trial, self.td_s)

    def vibration_range(self) -> tuple[float, float]:
        """Normalisation range of the fused fitness: measured vibrations, m/s² (docs/method.md §6)."""
        return vibration_range([t.mean["vibration"] for t in self.completed])

    def trial(self, index: int) -> Trial | None:
        """The ledger row with this index, if any."""
        return next((t for t in self.state.trials if t.index == index), None)

    @property
    def recommendation(self) -> dict[str, Any] | None:
        return self.state.recommendation

    def recommended(self) -> tuple[Trial | None, str]:
        """The trial the report calls recommended and how it was chosen.

        The campaign's recommendation when it names a completed trial; otherwise (a campaign
        still running) the incumbent by the campaign's own rule.
        """
        rec = self.recommendation
        if rec is not None:
            trial = self.trial(int(rec.get("trial", -1)))
            if trial is not None and trial.status == "completed":
                return trial, "recommended"
        best = incumbent(self.state, self.td_s)
        return best, "incumbent (no recommendation yet)"

    def baseline(self) -> Trial | None:
        """The first completed trial: where the campaign started (the paper's 'initial' motion)."""
        done = self.completed
        return done[0] if done else None

    # -- the model -------------------------------------------------------------------------------

    def gp(self) -> TwoKernelGPR:
        """The two-kernel surrogate of all completed trials, fitted once (docs/method.md §5).

        Raises
        ------
        FigureSkipped
            Fewer than :data:`MIN_TRIALS_FOR_SURROGATE` completed trials, or the fit failed.
        """
        n = len(self.completed)
        if n < MIN_TRIALS_FOR_SURROGATE:
            raise FigureSkipped(f"only {n} completed trial(s); the surrogate needs at least "
                                f"{MIN_TRIALS_FOR_SURROGATE}")
        if self._gp is None and self._gp_error is None:
            try:
                self._gp = fit_surrogate(self.state, str(self.state_path))
            except (ValueError, RuntimeError, ArithmeticError) as exc:
                self._gp_error = f"the surrogate could not be fitted ({type(exc).__name__}: {exc})"
        if self._gp is None:
            raise FigureSkipped(self._gp_error)
        return self._gp

    # -- the signals -----------------------------------------------------------------------------

    def recordings(self, trial: Trial) -> list[Recording]:
        """A trial's raw recordings with finite, non-empty, equal-length signals.

        Raises
        ------
        FigureSkipped
            The trial has no usable recordings.
        """
        if trial.recordings is None or trial.index in self._bad_recordings:
            raise FigureSkipped(f"trial {trial.index} has no usable recordings")
        try:
            recs = load_recordings(self.state_path, trial.recordings)
        except (OSError, ValueError, KeyError, StateError) as exc:
            raise FigureSkipped(f"trial {trial.index}: recordings unreadable ({exc})") from None
        good = [r for r in recs if _usable(r)]
        if not good:
            raise FigureSkipped(f"trial {trial.index}: no recording has finite, non-empty signals")
        return good


def _usable(rec: Recording) -> bool:
    """A recording the signal figures can use: positive fs, equal lengths, finite samples."""
    return bool(
        math.isfinite(rec.fs) and rec.fs > 0 and rec.robot_acc.size > 1
        and rec.robot_acc.shape == rec.frame_acc.shape
        and np.all(np.isfinite(rec.robot_acc)) and np.all(np.isfinite(rec.frame_acc))
    )

