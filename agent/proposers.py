"""Where a campaign's next trials come from: one small interface for every way of choosing them.

A :class:`Proposer` turns the campaign as it stands into the next batch of candidates, each
already a trial of the campaign's Ax experiment (Ax's Sobol trials, or points chosen here and
attached), so that the ledger and Ax never disagree. The campaign's mode picks the proposer
(:func:`proposer_for`):

* grid mode: :class:`GridProposer`, the ``[grid]`` points in order (docs/method.md §8);
* active mode: :class:`ModelProposer`, Ax's Sobol start (or, with ``run --from``, the
  transfer's first proposals), then :func:`agent.model.acquisition.propose` on the campaign's
  surrogate, whatever ``[campaign] surrogate``: that setting only chooses the surrogate's
  priors (:func:`agent.ledger.physics_priors`, the one place it is read for the model), and
  ``[campaign] explore_every`` which model trials leave the vibration prior out (:func:`explores`).

The GA optimum's confirmation trial is :func:`confirmation`, whatever the proposer.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

from agent.state import CampaignMode, TrialKind

if TYPE_CHECKING:  # the campaign hands itself to the proposers; they need Ax only when asked
    from agent.campaign import Campaign
    from agent.model.surrogate import TwoKernelGPR
    from agent.polish import Polished


@dataclass(frozen=True)
class Proposal:
    """One candidate, already a trial of the campaign's Ax experiment (or outside it).

    ``params`` is ``{"v": mm/s, "a": mm/s², "j": mm/s³}``; ``expected_improvement`` the
    expected improvement for a model trial (``None`` otherwise); ``surrogate`` which surrogate
    chose it (:func:`surrogate_choice`; model proposals only).
    """

    ax_index: int | None  # None: a trial Ax never sees (``quietframe check``)
    params: dict[str, float]
    kind: TrialKind
    expected_improvement: float | None = None
    surrogate: dict[str, dict[str, Any]] | None = None


class Proposer(Protocol):
    """Chooses the next trials of a campaign."""

    def propose(self, campaign: Campaign, search_budget: int) -> list[Proposal]:
        """The next batch: at most ``[campaign] batch_size`` candidates (fewer, or none, when
        nothing can be proposed until running trials complete). ``search_budget``: the
        completed trials the search may spend."""
        ...

    def done(self, campaign: Campaign, search_budget: int) -> bool:
        """Whether the search is over."""
        ...


class GridProposer:
    """The campaign's ``[grid]`` points in order, each attached to Ax (the paper's baseline);
    the grid, not the budget, sizes this search."""

    def propose(self, campaign: Campaign, search_budget: int) -> list[Proposal]:
        done = _grid_trials(campaign)
        points = campaign.grid_points[done : done + campaign.config.campaign.batch_size]
        return [Proposal(campaign.optimizer.attach(p), p, "grid") for p in points]

    def done(self, campaign: Campaign, search_budget: int) -> bool:
        """Every grid point has been tried."""
        return _grid_trials(campaign) >= len(campaign.grid_points)


def _grid_trials(campaign: Campaign) -> int:
    """Grid points already in the ledger (however they ended)."""
    return sum(t.kind == "grid" for t in campaign.state.trials)


class ModelProposer:
    """Ax's Sobol start until ``initial_trials`` trials are completed (``"initial"``), then
    :func:`agent.model.acquisition.propose` on the campaign's surrogate (refitted to every
    completed trial), its points attached to Ax (``"model"``, with their expected improvement);
    the model trials that :func:`explores` picks on the surrogate without its vibration prior
    (``Trial.surrogate``: ``"explore": true``).
    A campaign started from earlier ones (``run --from``) replaces the Sobol start by the
    transfer's proposals, one at a time, until ``campaign.model_from`` trials are completed
    (:meth:`agent.transfer.Transfer.first_proposal`)."""

    def propose(self, campaign: Campaign, search_budget: int) -> list[Proposal]:
        settings = campaign.config.campaign
        n = len(campaign.state.counted())
        q = _batch_size(campaign, search_budget)
        if n < campaign.model_from and campaign.transfer is not None:
            from agent.ledger import training_data

            X, Y, _ = training_data(campaign.state)
            params = campaign.transfer.first_proposal(X, Y, campaign.recordings())
            return [Proposal(campaign.optimizer.attach(params), params, "transfer")]
        if n < campaign.model_from:
            return [Proposal(index, params, "initial")
                    for index, params in campaign.optimizer.propose(min(q, campaign.model_from - n))]
        from agent.model.acquisition import propose

        gp = campaign.surrogate()
        model_trial = sum(t.kind == "model" for t in campaign.state.trials) + 1
        explore = explores(model_trial, settings.explore_every) and gp.vibration_prior_ is not None
        if explore:
            gp = campaign.surrogate_without_vibration_prior()
        choice = surrogate_choice(gp, explore=explore)
        # What the search minimises is the frame's own vibration, the sensor noise's bias of the
        # index divided out where the prior reads one (TwoKernelGPR.noise_free).
        found = propose(gp.noise_free(), campaign.td_s, q=q, seed=settings.seed + len(campaign.state.trials),
                        objective=settings.acquisition)
        return [Proposal(campaign.optimizer.attach(p.params), p.params, "model",
                         p.expected_improvement, choice) for p in found]

    def done(self, campaign: Campaign, search_budget: int) -> bool:
        """The search budget is spent, or the optional early stop says the model expects no
        more improvement."""
        return len(campaign.state.counted()) >= search_budget or campaign.stopped_early()


def explores(model_trial: int, every: int) -> bool:
    """Whether the ``model_trial``-th model trial (1-based) is proposed without the vibration
    prior (``[campaign] explore_every``): every ``every``-th after the first ``every``."""
    return every > 0 and model_trial > every and model_trial % every == 0


def _batch_size(campaign: Campaign, search_budget: int) -> int:
    """``q``: the batch size, or fewer when fewer trials are left in the search budget."""
    return min(campaign.config.campaign.batch_size, search_budget - len(campaign.state.counted()))


def proposer_for(mode: CampaignMode) -> Proposer:
    """The proposer of a campaign in ``mode`` (see the module docstring)."""
    return GridProposer() if mode == "grid" else ModelProposer()


def confirmation(campaign: Campaign, polished: Polished) -> Proposal:
    """The GA optimum ``polished`` as a confirmation trial, attached to Ax."""
    return Proposal(campaign.optimizer.attach(polished.params), polished.params, "confirm")


def surrogate_choice(gp: TwoKernelGPR, *, explore: bool = False) -> dict[str, dict[str, Any]]:
    """Which surrogate a fitted GP uses per output, for the ledger (``Trial.surrogate``);
    ``explore``: the vibration's prior was left out on purpose (:func:`explores`), marked
    ``"explore": True``; a vibration prior whose main mode follows the measured amplitude law
    is marked ``"amplitude_law": True``, one that drives each frame mode by its own mix
    ``"mode_drive": True``."""
    from agent.model.surrogate import OUTPUTS

    out: dict[str, dict[str, Any]] = {}
    for name in OUTPUTS:
        choice = gp.prior_choice_.get(name)
        prior = gp.cycle_time_prior_ if name == "cycle_time" else gp.vibration_prior_
        out[name] = {"used": "plain" if prior is None else getattr(prior, "label", "physics")}
        if choice is not None and "lpd_prior" in choice:
            out[name].update(lpd_physics=choice["lpd_prior"], lpd_plain=choice["lpd_plain"])
        elif choice is not None:  # an earlier fit's choice (TwoKernelGPR keep_priors)
            out[name]["reused"] = True
    if getattr(gp.vibration_prior_, "amplitude_law", None) is not None:
        out["vibration"]["amplitude_law"] = True  # its main mode integrated in time (method §9.8)
    if getattr(gp.vibration_prior_, "mode_drive", None) is not None:
        out["vibration"]["mode_drive"] = True  # each mode its own drive (method §9.11)
    if explore:
        out["vibration"]["explore"] = True
    return out
