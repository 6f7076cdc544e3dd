"""The proposers: the mode switch in one place, the grid's order and end."""

from __future__ import annotations

import pytest

from agent.campaign import Campaign
from agent.config import load_config
from agent.proposers import AxProposer, GridProposer, PhysicsProposer, proposer_for

GRID = "[grid]\nv = [1000.0, 3000.0, 1000.0]\na = [20000.0, 80000.0, 60000.0]\nj = [5e5, 2.5e6, 2e6]"


@pytest.mark.parametrize(("surrogate", "expected"), [
    ("physics", PhysicsProposer), ("cycle_time", AxProposer), ("plain", AxProposer)])
def test_the_surrogate_picks_the_proposer_of_an_active_campaign(write_config, surrogate, expected):
    path = write_config(budget=5)
    path.write_text(path.read_text().replace("[adapter]", f'surrogate = "{surrogate}"\n[adapter]'))
    config = load_config(path)
    assert type(proposer_for(config, "active")) is expected
    assert type(proposer_for(config, "grid")) is GridProposer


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
