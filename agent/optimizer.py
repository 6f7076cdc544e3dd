"""The campaign's handle on Ax: ledger names in, Ax trial indices out (see agent.acquisition).

The ledger is the record; Ax holds a copy made from it. A resumed campaign rebuilds its Ax
experiment from the ledger (:meth:`Optimizer.rebuild`) instead of reading one back.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

from agent import acquisition
from agent.config import Config
from agent.physics_prior import cycle_time_prior_for
from agent.state import StateError, Trial, TrialKind

# Ledger feature name -> Ax metric name.
METRIC_OF_FEATURE = {"cycle_time_s": "cycle_time", "vibration": "vibration"}


class Optimizer:
    """An :class:`agent.acquisition.AxCampaign` made by :func:`~agent.acquisition.make_client`,
    held for one campaign."""

    def __init__(self, ax: acquisition.AxCampaign) -> None:
        self.ax = ax

    @classmethod
    def new(cls, config: Config, *, sobol_drawn: int = 0) -> Optimizer:
        """A fresh experiment for ``config`` whose Sobol sequence starts after ``sobol_drawn``
        points."""
        campaign = config.campaign
        return cls(acquisition.make_client(
            config.search.bounds(), config.objective.cycle_time_max_s, mode=campaign.acquisition,
            n_sobol=campaign.initial_trials, seed=campaign.seed,
            cycle_time_prior=cycle_time_prior_for(config), sobol_drawn=sobol_drawn))

    @classmethod
    def rebuild(cls, config: Config, trials: Sequence[Trial]) -> Optimizer:
        """The experiment of a ledger: each trial attached under its ``ax_index`` with its outcome.

        Ledger -> Ax: ``completed`` is completed with its mean and SEM; ``failed`` is FAILED,
        except a candidate refused before any attempt (outside the safety envelope), which is
        ABANDONED so that it is never proposed again; ``abandoned`` (Ctrl-C) is FAILED (Ax may
        propose the point again); ``running`` stays RUNNING (re-run on resume). The Sobol node
        goes on after the ledger's ``initial`` trials.

        Raises
        ------
        StateError
            The ledger's Ax indices are not 0, 1, 2, ... in ledger order (a hand-edited file).
        """
        rows = [t for t in trials if t.ax_index is not None]
        optimizer = cls.new(config, sobol_drawn=sum(t.kind == "initial" for t in rows))
        for trial in rows:
            index = optimizer.attach(trial.params)
            if index != trial.ax_index:
                raise StateError(f"ledger trial {trial.index} has Ax index {trial.ax_index}, expected "
                                 f"{index} (the ledger's Ax indices must count up from 0)")
            if trial.status == "completed":
                optimizer.complete(index, trial.mean, trial.sem)
            elif trial.status == "failed" and not trial.attempts:
                optimizer.abandon(index)
            elif trial.status != "running":
                optimizer.fail(index, trial.error or trial.status)
        return optimizer

    def propose(self, q: int) -> list[tuple[int, dict[str, float]]]:
        return sorted(acquisition.propose(self.ax, q).items())

    def kind_of(self, ax_index: int) -> TrialKind:
        """``"initial"`` for a space-filling (Sobol) trial, ``"model"`` for a BoTorch one."""
        node = acquisition.generation_node(self.ax, ax_index) or ""
        return "initial" if node.lower().startswith("sobol") else "model"

    def expected_improvement(self, ax_index: int) -> float | None:
        """The acquisition value Ax reported for a model-based trial (log-EI made EI), else None.

        For a batch (``q > 1``) it is the joint value of the batch's points."""
        value = acquisition.acquisition_value(self.ax, ax_index)
        return None if value is None else math.exp(value)

    def complete(self, ax_index: int, mean: Mapping[str, float], sem: Mapping[str, float]) -> None:
        acquisition.complete(
            self.ax, ax_index,
            mean={METRIC_OF_FEATURE[k]: v for k, v in mean.items()},
            sem={METRIC_OF_FEATURE[k]: v for k, v in sem.items()},
        )

    def attach(self, params: Mapping[str, float]) -> int:
        """Add a trial chosen outside Ax (a physics proposal, a grid point, the GA's
        confirmation point); returns its index."""
        return acquisition.attach(self.ax, params)

    def fail(self, ax_index: int, reason: str) -> None:
        acquisition.mark_failed(self.ax, ax_index, reason)

    def abandon(self, ax_index: int) -> None:
        acquisition.mark_abandoned(self.ax, ax_index)
