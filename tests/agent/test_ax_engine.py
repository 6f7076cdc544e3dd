"""The Ax experiment: configured through the public API, a seeded Sobol start that goes on after
a rebuild, and the record of every trial (attached, completed, failed, abandoned)."""

from __future__ import annotations

import numpy as np
import pytest

from agent import ax_engine

BOX = {"v": (1000.0, 3000.0), "a": (20000.0, 80000.0), "j": (500000.0, 2500000.0)}
SEM = {"cycle_time": 0.002, "vibration": 0.05}
TD_S = 0.7
BOX_MID = {k: 0.5 * (lo + hi) for k, (lo, hi) in BOX.items()}
OUTCOME = {"cycle_time": 0.65, "vibration": 2.5}


def in_box(params: dict[str, float]) -> bool:
    return all(BOX[k][0] <= params[k] <= BOX[k][1] for k in BOX)


def test_make_client_configures_box_metrics_and_strategy() -> None:
    client = ax_engine.make_client(BOX, TD_S, seed=7)
    params = client.experiment.search_space.parameters
    assert {k: (p.lower, p.upper) for k, p in params.items()} == BOX
    config = client.experiment.optimization_config
    assert config.objective.metric_names == ["vibration"] and config.objective.minimize
    (constraint,) = config.outcome_constraints
    assert constraint.metric_names == ["cycle_time"] and constraint.bound == TD_S
    assert list(client.strategy.nodes_by_name) == ["Sobol"]
    assert ax_engine.campaign_settings(client) == {"seed": 7, "td_s": TD_S}


@pytest.mark.parametrize("kwargs", [{"td_s": 0.0}, {"td_s": float("nan")}, {"sobol_drawn": -1},
                                    {"sobol_drawn": 2.5}])
def test_bad_options_raise(kwargs: dict) -> None:
    options = {"td_s": TD_S, **kwargs}
    with pytest.raises(ValueError, match=r"td_s|sobol_drawn"):
        ax_engine.make_client(BOX, **options)


def test_bad_completions_raise() -> None:
    client = ax_engine.make_client(BOX, TD_S)
    (index,) = ax_engine.propose(client)
    with pytest.raises(ValueError, match="keys"):
        ax_engine.complete(client, index, {"cycle_time": 0.7})
    with pytest.raises(ValueError, match="finite"):
        ax_engine.complete(client, index, {"cycle_time": 0.7, "vibration": float("inf")})
    with pytest.raises(ValueError, match=">= 0"):
        ax_engine.complete(client, index, OUTCOME, {"cycle_time": -1.0, "vibration": 0.1})
    with pytest.raises(ValueError, match="q"):
        ax_engine.propose(client, q=0)
    assert ax_engine.trial_statuses(client) == {index: "running"}


def test_sobol_start_is_seeded_in_bounds_and_as_long_as_asked() -> None:
    first = [ax_engine.propose(ax_engine.make_client(BOX, TD_S, seed=s), q=7) for s in (3, 3, 4)]
    assert first[0] == first[1] != first[2]
    assert len(first[0]) == 7 and all(in_box(p) for p in first[0].values())
    client = ax_engine.make_client(BOX, TD_S, seed=3)
    assert ax_engine.generation_node(client, next(iter(ax_engine.propose(client)))) == "Sobol"


def test_the_sobol_sequence_goes_on_after_the_points_drawn() -> None:
    whole = ax_engine.propose(ax_engine.make_client(BOX, TD_S, seed=3), q=5)
    rest = ax_engine.propose(ax_engine.make_client(BOX, TD_S, seed=3, sobol_drawn=2), q=3)
    assert list(rest.values()) == list(whole.values())[2:]


def test_attached_trials_are_recorded_with_their_outcomes_and_statuses() -> None:
    client = ax_engine.make_client(BOX, TD_S, seed=1)
    sobol = ax_engine.propose(client, q=2)
    done, failed, abandoned = (ax_engine.attach(client, BOX_MID) for _ in range(3))
    assert (done, failed, abandoned) == (2, 3, 4) and ax_engine.generation_node(client, done) is None
    assert ax_engine.parameters(client, done) == BOX_MID
    ax_engine.complete(client, done, OUTCOME, SEM)
    ax_engine.mark_failed(client, failed, "IMU disconnected")
    ax_engine.mark_abandoned(client, abandoned)
    statuses = ax_engine.trial_statuses(client)
    assert statuses == {**dict.fromkeys(sobol, "running"), done: "completed", failed: "failed",
                        abandoned: "abandoned"}
    assert ax_engine.observations(client) == {done: {k: (OUTCOME[k], SEM[k]) for k in OUTCOME}}
    # Sobol goes on past the attached trials (none of them took a point of its sequence).
    after = ax_engine.propose(client)
    whole = ax_engine.propose(ax_engine.make_client(BOX, TD_S, seed=1), q=3)
    assert np.allclose([list(p.values()) for p in after.values()], [list(list(whole.values())[2].values())])


def test_completing_many_at_once_records_what_one_by_one_does() -> None:
    outcomes = {i: ({"cycle_time": 0.6 + 0.01 * i, "vibration": 2.0 + i}, SEM) for i in range(4)}
    one_by_one, at_once = (ax_engine.make_client(BOX, TD_S, seed=2) for _ in range(2))
    for client in (one_by_one, at_once):
        for _ in outcomes:
            ax_engine.attach(client, BOX_MID)
    for index, (mean, sem) in outcomes.items():
        ax_engine.complete(one_by_one, index, mean, sem)
    ax_engine.complete_many(at_once, outcomes)
    assert ax_engine.observations(at_once) == ax_engine.observations(one_by_one)
    assert ax_engine.trial_statuses(at_once) == dict.fromkeys(outcomes, "completed")
    client = ax_engine.make_client(BOX, TD_S)
    ax_engine.attach(client, BOX_MID)
    with pytest.raises(ValueError, match="finite"):
        ax_engine.complete_many(client, {0: ({"cycle_time": float("nan"), "vibration": 2.0}, None)})
    assert ax_engine.trial_statuses(client) == {0: "running"}
