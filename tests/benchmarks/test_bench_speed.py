"""The speed benchmark's simulated campaign state: real simulator, real state file."""

from agent.config import Config
from agent.ledger import reused_choice, training_data, trial_recordings, warm_start
from agent.model.priors import FULL_FIT_UNTIL, frame_start
from agent.state import load_state
from benchmarks.bench_speed import after_the_fit_before, fitted_as_a_campaign, simulated_state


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


def test_the_proposals_are_timed_on_the_records_of_the_fit_to_the_trials_but_the_last(tmp_path):
    n, path = FULL_FIT_UNTIL + 1, tmp_path / "S.json"
    state = simulated_state(Config(), n, path)
    full, between = after_the_fit_before(state, path)
    assert state.cell is None and state.model_fit is None
    assert between.cell["frame_multistart"]["trials"] == n - 1 == between.model_fit["choice"]["trials"]
    assert frame_start(between.cell["frame_multistart"], n) is not None  # the frame fit starts from it
    assert set(reused_choice(between.model_fit["choice"], n)) == {"cycle_time", "vibration"}
    # a full fit: no frame or choice to reuse
    assert full.cell is None and "choice" not in full.model_fit
    for records in (full, between):  # the GPs start from the fit to n - 1 trials either way
        assert records.model_fit["hyperparameters"]["trials"] == n - 1
        assert set(warm_start(records.model_fit["hyperparameters"], n)) == {
            "cycle_time/prior", "cycle_time/plain", "vibration/prior", "vibration/plain"}
