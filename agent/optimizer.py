"""The campaign's handle on Ax: ledger names in, Ax trial indices out (see agent.acquisition)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from agent import acquisition
from agent.config import Config
from agent.physics_prior import cycle_time_prior_for

# Ledger feature name -> Ax metric name.
METRIC_OF_FEATURE = {"cycle_time_s": "cycle_time", "vibration": "vibration"}


class Optimizer:
    """An Ax ``Client`` made by :func:`agent.acquisition.make_client`, held for one campaign."""

    def __init__(self, client: Any) -> None:
        self.client = client

    @classmethod
    def new(cls, config: Config) -> Optimizer:
        campaign = config.campaign
        return cls(acquisition.make_client(
            config.search.bounds(), config.objective.cycle_time_max_s, mode=campaign.acquisition,
            n_sobol=campaign.initial_trials, seed=campaign.seed,
            cycle_time_prior=cycle_time_prior_for(config)))

    @classmethod
    def restore(cls, config: Config, snapshot: Mapping[str, Any]) -> Optimizer:
        del config  # the snapshot carries its own settings (seed, mode, Td, cycle-time prior)
        return cls(acquisition.restore(snapshot))

    def snapshot(self) -> dict[str, Any]:
        return acquisition.snapshot(self.client)

    def propose(self, q: int) -> list[tuple[int, dict[str, float]]]:
        return sorted(acquisition.propose(self.client, q).items())

    def kind_of(self, ax_index: int) -> str:
        """``"initial"`` for a space-filling (Sobol) trial, ``"model"`` for a BoTorch one."""
        runs = self.client._experiment.trials[ax_index].generator_runs
        node = (runs[0]._generation_node_name or "") if runs else ""
        return "initial" if node.lower().startswith("sobol") else "model"

    def expected_improvement(self, ax_index: int) -> float | None:
        """The acquisition value Ax reported for a model-based trial (log-EI made EI), else None.

        For a batch (``q > 1``) it is the joint value of the batch's points."""
        runs = self.client._experiment.trials[ax_index].generator_runs
        value = (runs[0].gen_metadata or {}).get("expected_acquisition_value") if runs else None
        if isinstance(value, list):  # one value per batch in some Ax paths
            value = value[0] if value else None
        return None if value is None else float(math.exp(float(value)))

    def complete(self, ax_index: int, mean: Mapping[str, float], sem: Mapping[str, float]) -> None:
        acquisition.complete(
            self.client, ax_index,
            mean={METRIC_OF_FEATURE[k]: v for k, v in mean.items()},
            sem={METRIC_OF_FEATURE[k]: v for k, v in sem.items()},
        )

    def attach(self, params: Mapping[str, float]) -> int:
        """Add a trial chosen outside Ax (the GA's confirmation point); returns its index."""
        return int(self.client.attach_trial(parameters=dict(params)))

    def fail(self, ax_index: int, reason: str) -> None:
        acquisition.mark_failed(self.client, ax_index, reason)

    def abandon(self, ax_index: int) -> None:
        acquisition.mark_abandoned(self.client, ax_index)

    def statuses(self) -> dict[int, str]:
        return acquisition.trial_statuses(self.client)
