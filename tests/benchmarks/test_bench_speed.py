"""The speed benchmark's simulated campaign state: real simulator, real state file."""

from agent.config import Config
from agent.ledger import training_data, trial_recordings
from agent.state import load_state
from benchmarks.bench_speed import simulated_state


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
