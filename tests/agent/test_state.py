"""State file: atomic JSON, recordings with sha256, one-line errors, never overwritten."""

import json

import numpy as np
import pytest

from adapters import Recording
from agent.state import (
    SCHEMA,
    Attempt,
    RecordingsRef,
    StateError,
    Trial,
    load_recordings,
    load_state,
    new_state,
    save_recordings,
    save_state,
    state_json,
)


def _recordings(n=3, length=400):
    rng = np.random.default_rng(0)
    return [Recording(200.0, rng.normal(size=length + k), rng.normal(size=length + k), 4,
                      {"repeat": k}) for k in range(n)]


@pytest.fixture
def saved(tmp_path):
    path = tmp_path / "S.json"
    state = new_state({"campaign": {"budget": 3}})
    ref = save_recordings(path, "trial-0000", _recordings())
    state.trials.append(Trial(index=0, kind="initial", params={"v": 1.0, "a": 2.0, "j": 3.0},
                              status="completed", recordings=ref))
    save_state(path, state)
    return path


def test_round_trip_with_recordings(saved):
    state = load_state(saved)
    assert state.schema_ == SCHEMA and state.trials[0].status == "completed"
    back = load_recordings(saved, state.trials[0].recordings)
    for rec, orig in zip(back, _recordings(), strict=True):
        assert np.array_equal(rec.robot_acc, orig.robot_acc) and rec.meta == orig.meta
    assert not list(saved.parent.glob(".*.tmp"))  # no temporary file left behind


def _assert_rejected_untouched(path, needle):
    before = path.read_bytes()
    with pytest.raises(StateError) as info:
        load_state(path)
    assert needle in str(info.value) and "\n" not in str(info.value)
    assert path.read_bytes() == before


def test_truncated_file(saved):
    saved.write_bytes(saved.read_bytes()[:-40])
    _assert_rejected_untouched(saved, "not valid JSON")


def test_newer_schema(saved):
    data = json.loads(saved.read_text())
    data["schema"] = SCHEMA + 1
    saved.write_text(json.dumps(data))
    _assert_rejected_untouched(saved, "newer quietframe")


def test_hand_edited_shape(saved):
    data = json.loads(saved.read_text())
    data["trials"][0]["status"] = "done-ish"
    saved.write_text(json.dumps(data))
    _assert_rejected_untouched(saved, "trials.0.status")


def test_hash_mismatch_and_missing_recordings(saved):
    state = load_state(saved)
    npz = saved.parent / state.trials[0].recordings.path
    npz.write_bytes(npz.read_bytes() + b"x")
    _assert_rejected_untouched(saved, "do not match their sha256")
    npz.unlink()
    _assert_rejected_untouched(saved, "are missing")


def test_not_a_state_file(tmp_path):
    path = tmp_path / "S.json"
    path.write_text("[1, 2]")
    _assert_rejected_untouched(path, "not a quietframe state file")


def test_recordings_are_not_pickles(saved):
    ref = load_state(saved).trials[0].recordings
    assert isinstance(ref, RecordingsRef)
    with np.load(saved.parent / ref.path, allow_pickle=False) as data:
        assert data["robot_acc"].dtype == float


def test_a_state_file_from_before_the_budget_was_kept_still_loads(saved):
    data = json.loads(saved.read_text())
    assert "budget" in data
    del data["budget"]  # as written before this field existed
    saved.write_text(json.dumps(data))
    assert load_state(saved).budget is None


def _full_dump(state):
    return json.dumps(state.model_dump(mode="json", by_alias=True), indent=1, allow_nan=False)


def test_a_save_rewrites_only_changed_rows_and_writes_what_a_full_dump_would(tmp_path):
    # The file's text is a full json.dumps of the state, whichever rows came from the cache.
    path = tmp_path / "S.json"
    state = new_state({"campaign": {"budget": 3}})
    assert state_json(state) == _full_dump(state)
    for index in range(3):
        state.trials.append(Trial(index=index, kind="initial", params={"v": 1.0, "a": 2.0, "j": 3.0 + index},
                                  status="completed", mean={"vibration": 1.5}))
    running = Trial(index=3, kind="model", params={"v": 1.0, "a": 2.0, "j": 9.0}, status="running")
    state.trials.append(running)
    save_state(path, state)
    assert path.read_text() == _full_dump(state)
    kept = state.trials[0].json_text()
    assert state.trials[0].json_text() is kept  # a finished row is serialised once
    state.trials[1].note = "re-measured"  # an assignment renews the row's text
    running.attempts.append(Attempt(started_at="now"))  # a running row is filled in place
    running.mean["vibration"] = 2.5
    save_state(path, state)
    assert path.read_text() == _full_dump(state)
    back = load_state(path, verify_recordings=False)
    assert back.trials[1].note == "re-measured" and back.trials[3].mean == {"vibration": 2.5}
    assert len(back.trials[3].attempts) == 1
