"""A fit's GPs started from the last fit's hyperparameters (agent.ledger.warm_start): where a
cold fit lands, from the record a campaign keeps, refused in one line when that record is broken."""

from __future__ import annotations

import numpy as np
import pytest

from agent.ledger import WARM_START_FROM, hyperparameter_record, warm_start
from agent.model.priors import CycleTimePrior
from agent.model.surrogate import TwoKernelGPR
from tests.agent.model.test_surrogate import BOX, SEM, data

PRIOR = CycleTimePrior(stroke_mm=400.0, dwell_s=0.05)
ROLES = {"cycle_time/prior", "cycle_time/plain", "vibration/plain"}


def _fit(n: int, warm: dict | None = None, keep: dict | None = None) -> TwoKernelGPR:
    X, Y = data(n, seed=3)
    return TwoKernelGPR(BOX, seed=0, cycle_time_prior=PRIOR, keep_priors=keep, warm_start=warm).fit(
        X, Y, np.tile(SEM**2, (n, 1)))


def test_a_fit_started_from_the_fit_to_one_trial_fewer_lands_where_a_cold_one_does():
    earlier = _fit(13)
    assert set(earlier.raw_hyperparameters_) == ROLES  # compared: the plain cycle-time GP too
    cold, warm = _fit(14), _fit(14, warm=earlier.raw_hyperparameters_)
    X, _ = data(50, seed=9)
    for a, b in zip(cold.predict(X), warm.predict(X), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-3)
    assert warm.prior_choice_["cycle_time"]["prior"] == cold.prior_choice_["cycle_time"]["prior"]
    assert warm.raw_hyperparameters_ != cold.raw_hyperparameters_  # it did start elsewhere


def test_a_start_for_other_parameters_is_ignored():
    X, Y = data(12, seed=3)
    learned = TwoKernelGPR(BOX, seed=0).fit(X, Y)  # learned noise: one parameter more
    fixed = TwoKernelGPR(BOX, seed=0).fit(X, Y, np.tile(SEM**2, (12, 1)))
    start = {"vibration/plain": learned.raw_hyperparameters_["vibration/plain"]}
    started = TwoKernelGPR(BOX, seed=0, warm_start=start).fit(X, Y, np.tile(SEM**2, (12, 1)))
    assert started.raw_hyperparameters_ == fixed.raw_hyperparameters_


def test_the_record_gives_the_next_fit_its_start_and_a_repeated_fit_the_same_start():
    n = WARM_START_FROM + 2
    full = _fit(n - 1, warm={"cycle_time/prior": {"x": [1.0]}})
    record = hyperparameter_record(full, n - 1, None)
    assert record["start"] == {"cycle_time/prior": {"x": [1.0]}}  # ignored by the fit, but its start
    assert record["fitted"] == full.raw_hyperparameters_
    assert warm_start(record, n) == full.raw_hyperparameters_  # the next fit
    assert warm_start(record, n - 1) == {"cycle_time/prior": {"x": [1.0]}}  # that fit again (a resume)
    assert warm_start(record, n - 2) is None  # a record of more trials than the fit has
    assert warm_start({**record, "trials": WARM_START_FROM - 2}, WARM_START_FROM - 1) is None  # too few
    assert warm_start(None, n) is None
    # between two full fits only the chosen GPs are fitted: the plain one keeps its last fit's values
    between = _fit(n, warm=warm_start(record, n), keep={"cycle_time": True})
    assert set(between.raw_hyperparameters_) == {"cycle_time/prior", "vibration/plain"}
    kept = hyperparameter_record(between, n, record)["fitted"]
    assert kept["cycle_time/plain"] == full.raw_hyperparameters_["cycle_time/plain"]
    assert kept["cycle_time/prior"] == between.raw_hyperparameters_["cycle_time/prior"]


BROKEN = [{"fitted": {}}, {"trials": "ten", "fitted": {}},
          {"trials": 9, "fitted": {"vibration/plain": [1.0]}},
          {"trials": 9, "fitted": {"vibration/plain": {"raw": ["one"]}}},
          {"trials": 9, "fitted": {"vibration/plain": {"raw": [float("nan")]}}}, ["not", "a", "record"]]


@pytest.mark.parametrize("record", BROKEN)
def test_a_broken_record_is_refused_in_one_line(record):
    broken = r"^model_fit.hyperparameters (is not \{trials|holds a value)"
    with pytest.raises(ValueError, match=broken) as caught:
        warm_start(record, 10)
    assert "\n" not in str(caught.value)
