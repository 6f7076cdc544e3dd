"""``quietframe status`` reads what the campaign stored: no refit, no torch, no Ax."""

import json
import subprocess
import sys

import pytest

from agent.campaign import Campaign
from agent.config import Config
from agent.ledger import fit_surrogate, load_campaign_config
from agent.state import load_state, save_state
from agent.status import campaign_status
from benchmarks.bench_speed import simulated_state

READ_STATUS = """
import json, sys
from agent.status import campaign_status
report = campaign_status(sys.argv[1])
print(json.dumps({"model": report["model"], "torch": "torch" in sys.modules, "ax": "ax" in sys.modules}))
"""


@pytest.fixture(scope="module")
def state_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("status") / "S.json"
    simulated_state(Config(), 5, path)
    return path


def test_the_campaign_stores_the_fit_and_status_shows_it_without_torch(state_path):
    state = load_state(state_path)
    campaign = Campaign(load_campaign_config(state, str(state_path)), state_path)
    campaign.surrogate()  # as before a proposal
    assert campaign.state.model_fit["completed"] == 5
    save_state(state_path, campaign.state)
    out = subprocess.run([sys.executable, "-c", READ_STATUS, str(state_path)], check=True,
                         capture_output=True, text=True)
    shown = json.loads(out.stdout.strip().splitlines()[-1])
    assert not shown["torch"] and not shown["ax"]
    refit = fit_surrogate(load_state(state_path), str(state_path)).loo_summary()
    for name, loo in shown["model"]["loo"].items():
        assert loo["rmse"] == pytest.approx(refit[name]["rmse"], rel=1e-6)


def test_a_stale_stored_fit_is_not_shown(state_path):
    state = load_state(state_path)
    state.model_fit = {"completed": 4, "loo": {"cycle_time": {"rmse": -1.0, "rmse_over_std": -1.0}}}
    save_state(state_path, state)
    loo = campaign_status(state_path)["model"]["loo"]
    assert loo["cycle_time"]["rmse"] > 0  # fitted afresh for the 5 completed trials


def test_the_model_column_names_each_outputs_surrogate() -> None:
    from agent.cli import _model_used

    assert _model_used({"surrogate": None}) == ""
    assert _model_used({"surrogate": {"cycle_time": {"used": "plain"}, "vibration": {"used": "physics"}}}) \
        == "plain/phys"
    exploring = {"cycle_time": {"used": "physics"}, "vibration": {"used": "plain", "explore": True}}
    assert _model_used({"surrogate": exploring}) == "phys/expl"
