"""The speed benchmark's simulated campaign state: real simulator, real state file."""

from agent.config import Config
from agent.ledger import training_data, trial_recordings
from agent.state import load_state
from benchmarks.bench_speed import fitted_as_a_campaign, simulated_state


def test_simulated_state_is_a_loadable_campaign_with_recordings(tmp_path):
    config = Config()
    path = tmp_path / "S.json"
    state = simulated_state(config, 3, path)
    loaded = load_state(path)  # sha256 of every recording checked
    assert [t.index for t in loaded.counted()] == [0, 1, 2]
    assert loaded.config["campaign"]["budget"] == 3
    X, Y, Yvar = training_data(loaded)
    assert X.shape == (3, 3) and Y.shape == (3, 2) and (Y > 0).all() and (Yvar > 0).all()
    recordings = trial_recordings(loaded, path)
    assert len(recordings) == 3 and all(len(r) == config.campaign.repeats for r in recordings)
    assert state.trials[0].params == loaded.trials[0].params


def test_the_timed_status_reads_a_state_as_a_campaign_leaves_it(tmp_path):
    path = tmp_path / "S.json"
    simulated_state(Config(), 3, path)
    assert load_state(path).cell is None and load_state(path).model_fit is None
    gp = fitted_as_a_campaign(path)
    kept = load_state(path)
    assert kept.model_fit["completed"] == 3 and kept.model_fit["loo"] == gp.loo_summary()
    assert kept.cell["measured"] and kept.cell["dwell_s"] > 0 and "frame_law" in kept.cell
