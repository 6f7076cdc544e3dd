"""Remembered results: equal arguments hit, any difference misses (agent.memo)."""

from __future__ import annotations

import numpy as np
import pytest

from agent.memo import remembered, value_key
from objectives.path import DoorPath


def _counting():
    calls = []

    def function(*args, **kwargs):
        calls.append((args, kwargs))
        return len(calls)

    return remembered(function, max_entries=2), calls


def test_equal_arguments_return_the_stored_result():
    function, calls = _counting()
    X = np.array([[1.0, 2.0, 3.0]])
    assert function(X, [0.5, 0.25], dwell_s=0.05) == function(X.copy(), [0.5, 0.25], dwell_s=0.05) == 1
    assert len(calls) == 1


def test_any_difference_is_a_new_call():
    function, calls = _counting()
    X = np.array([[1.0, 2.0, 3.0]])
    function(X, dwell_s=0.05)
    function(X + 1e-12, dwell_s=0.05)  # beyond any printed precision
    function(X.astype(np.float32), dwell_s=0.05)
    function(X, dwell_s=0.05 + 1e-15)
    function(X, dwell=0.05)
    assert len(calls) == 5


def test_dataclasses_compare_by_their_fields_exactly():
    points = np.array([[0.0, 0.0, 0.0], [0.0, 100.0, 0.0], [300.0, 100.0, 0.0]])
    assert value_key(DoorPath(points, 20.0)) == value_key(DoorPath(points.copy(), 20.0))
    nudged = points.copy()
    nudged[1, 1] += 1e-9  # numpy's repr would print both as 100.
    assert value_key(DoorPath(points, 20.0)) != value_key(DoorPath(nudged, 20.0))


def test_only_the_latest_entries_are_kept_and_unknown_types_are_refused():
    function, calls = _counting()
    for x in (1.0, 2.0, 3.0, 1.0):  # 1.0 was pushed out by 2.0 and 3.0
        function(x)
    assert len(calls) == 4
    function(3.0)
    assert len(calls) == 4
    with pytest.raises(TypeError, match="object"):
        function(object())
