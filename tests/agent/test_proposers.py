"""The proposers: one for the grid, one for every surrogate; the grid's order and end."""

from __future__ import annotations

import pytest

from agent.campaign import Campaign
from agent.config import load_config
from agent.model.acquisition import propose
from agent.proposers import GridProposer, ModelProposer, explores, proposer_for

GRID = "[grid]\nv = [1000.0, 3000.0, 1000.0]\na = [20000.0, 80000.0, 60000.0]\nj = [5e5, 2.5e6, 2e6]"


def test_the_mode_picks_the_proposer() -> None:
    assert type(proposer_for("active")) is ModelProposer
    assert type(proposer_for("grid")) is GridProposer


@pytest.mark.parametrize("surrogate", ["plain", "cycle_time"])
def test_every_surrogate_proposes_through_the_model_path(write_config, tmp_path, surrogate):
    """Sobol trials until initial_trials are completed, then model trials chosen on the
    campaign's surrogate (its priors by the mode) and attached to Ax."""
    path = write_config(budget=4, initial=2)
    path.write_text(path.read_text().replace("[adapter]", f'surrogate = "{surrogate}"\n[adapter]'))
    campaign = Campaign(load_config(path), tmp_path / "S.json")
    for index in range(2):
        [proposal] = campaign.proposer.propose(campaign, search_budget=3)
        assert (proposal.ax_index, proposal.kind) == (index, "initial")
        campaign.execute(campaign._new_trial(proposal), repeats=2)
    [model] = campaign.proposer.propose(campaign, search_budget=3)
    assert model.kind == "model" and model.ax_index == 2 and model.expected_improvement >= 0
    assert campaign.optimizer.ax.experiment.trials[2].arms[0].parameters == model.params
    prior = {"plain": {"plain"}, "cycle_time": {"physics", "plain"}}[surrogate]  # the data may drop it
    assert model.surrogate["cycle_time"]["used"] in prior
    assert model.surrogate["vibration"]["used"] == "plain"


def test_the_grid_proposes_its_points_in_batches_and_ends_when_all_were_tried(write_config, tmp_path):
    config = load_config(write_config(budget=3, extra=GRID))
    config = config.model_copy(update={"campaign": config.campaign.model_copy(update={"batch_size": 3})})
    campaign = Campaign(config, tmp_path / "G.json", mode="grid")
    proposer = campaign.proposer
    batches = []
    while not proposer.done(campaign, search_budget=1):  # the grid, not the budget, sizes it
        batches.append(proposer.propose(campaign, search_budget=1))
        for proposal in batches[-1]:
            campaign._new_trial(proposal)
    assert [len(b) for b in batches] == [3, 3, 3, 3]  # 3 x 2 x 2 points, batch_size 3
    proposed = [p for batch in batches for p in batch]
    assert [p.params for p in proposed] == campaign.grid_points
    assert [p.ax_index for p in proposed] == list(range(12)) and {p.kind for p in proposed} == {"grid"}
    assert proposer.propose(campaign, search_budget=1) == []


def test_explores_every_nth_model_trial_after_the_first_n() -> None:
    assert [m for m in range(1, 16) if explores(m, 3)] == [6, 9, 12, 15]
    assert [m for m in range(1, 6) if explores(m, 1)] == [2, 3, 4, 5]
    assert not any(explores(m, 0) for m in range(1, 30))


def test_an_exploring_trial_is_proposed_without_the_vibration_prior(write_config, tmp_path):
    """With explore_every = 1 the second model trial leaves the vibration prior out: the ledger
    says so, and the point is the one the surrogate without it proposes, not the physics one."""
    path = write_config(budget=6, initial=3)
    path.write_text(path.read_text().replace("[adapter]", "explore_every = 1\n[adapter]"))
    campaign = Campaign(load_config(path), tmp_path / "S.json")
    for _ in range(4):
        [proposal] = campaign.proposer.propose(campaign, search_budget=5)
        campaign.execute(campaign._new_trial(proposal), repeats=2)
    [proposal] = campaign.proposer.propose(campaign, search_budget=5)
    assert [t.kind for t in campaign.state.trials] == ["initial"] * 3 + ["model"]
    assert proposal.kind == "model"
    first = campaign.state.trials[3].surrogate["vibration"]
    assert "explore" not in first and first["used"] == "physics"
    assert proposal.surrogate["vibration"] == {"used": "plain", "explore": True}
    assert campaign.surrogate().vibration_prior_ is not None  # the campaign's own still has it
    seed = campaign.config.campaign.seed + len(campaign.state.trials)
    [without] = propose(campaign.surrogate_without_vibration_prior(), campaign.td_s, seed=seed)
    [physics] = propose(campaign.surrogate(), campaign.td_s, seed=seed)
    assert proposal.params == without.params != physics.params
