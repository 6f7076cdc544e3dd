"""Jerk-limited profile (docs/method.md §1): properties over random strokes and limits."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from objectives.profiles import (
    cycle_time_s,
    jerk_limited_move,
    move_duration_s,
    move_segments_s,
    reached_peaks,
)

strokes = st.floats(1.0, 1000.0)
velocities = st.floats(100.0, 5000.0)
accelerations = st.floats(1000.0, 100000.0)
jerks = st.floats(1e5, 1e7)


def _dense(move, n=20001):
    t = np.linspace(0.0, move.duration_s, n)
    return t, move.sample(t)


@settings(max_examples=150, deadline=None)
@given(strokes, velocities, accelerations, jerks)
def test_move_ends_at_rest_at_the_stroke_within_limits(stroke, v, a, j):
    move = jerk_limited_move(stroke, v, a, j)
    _t, s = _dense(move)
    end = move.sample(np.array([move.duration_s]))
    assert end.pos_mm[0] == pytest.approx(stroke, rel=1e-9, abs=1e-9)
    assert abs(end.vel_mm_s[0]) <= 1e-7 * v + 1e-9
    assert abs(end.acc_mm_s2[0]) <= 1e-7 * a + 1e-6
    assert np.all(np.abs(s.vel_mm_s) <= v * (1 + 1e-9))
    assert np.all(np.abs(s.acc_mm_s2) <= a * (1 + 1e-9))
    assert np.all(np.abs(s.jerk_mm_s3) <= j * (1 + 1e-9))
    assert np.all(np.diff(s.pos_mm) >= -1e-9)  # monotone travel


@settings(max_examples=150, deadline=None)
@given(strokes, velocities, accelerations, jerks)
def test_velocity_and_acceleration_are_continuous(stroke, v, a, j):
    move = jerk_limited_move(stroke, v, a, j)
    t, s = _dense(move)
    dt = t[1] - t[0]
    # Bounded jerk bounds the step of acceleration; bounded acceleration that of velocity.
    assert np.max(np.abs(np.diff(s.acc_mm_s2))) <= j * dt * (1 + 1e-6) + 1e-9
    assert np.max(np.abs(np.diff(s.vel_mm_s))) <= a * dt * (1 + 1e-6) + 1e-9


@settings(max_examples=150, deadline=None)
@given(strokes, velocities, accelerations, jerks)
def test_duration_formula_and_integrated_position(stroke, v, a, j):
    move = jerk_limited_move(stroke, v, a, j)
    v_p, a_p = move.v_peak, move.a_peak
    assert move.duration_s == pytest.approx(stroke / v_p + v_p / a_p + a_p / j, rel=1e-9)
    assert move.duration_s == pytest.approx(float(move_duration_s(stroke, v, a, j)), rel=1e-12)
    assert a_p == pytest.approx(min(a, np.sqrt(v_p * j)), rel=1e-9)
    t, s = _dense(move)
    # Position is the integral of velocity (trapezoid rule on a fine grid).
    assert np.trapezoid(s.vel_mm_s, t) == pytest.approx(stroke, rel=1e-4)


@pytest.mark.parametrize(
    ("stroke", "v", "a", "j", "vel_reached", "acc_reached"),
    [
        (500.0, 2000.0, 50000.0, 2.5e6, True, True),  # full profile (Case B)
        (500.0, 1000.0, 80000.0, 5e5, True, False),  # v·j < a²: acceleration not reached
        (20.0, 3000.0, 20000.0, 2.5e6, False, True),  # short stroke: velocity not reached
        (5.0, 3000.0, 80000.0, 5e5, False, False),  # both
    ],
)
def test_every_case_of_the_profile(stroke, v, a, j, vel_reached, acc_reached):
    move = jerk_limited_move(stroke, v, a, j)
    assert (move.v_peak == pytest.approx(v)) is vel_reached
    assert (move.a_peak == pytest.approx(a)) is acc_reached
    _t_jerk, t_const, _, t_cruise, *_ = move.segment_durations_s
    assert (t_const > 1e-12) is acc_reached
    assert (t_cruise > 1e-12) is vel_reached
    assert move.v_peak * move.t_acc_s <= stroke * (1 + 1e-9)


def test_vectorised_peaks_match_scalar_moves():
    v = np.array([1000.0, 2000.0, 3000.0])
    v_p, a_p = reached_peaks(500.0, v, 50000.0, 2.5e6)
    for k, vk in enumerate(v):
        move = jerk_limited_move(500.0, vk, 50000.0, 2.5e6)
        assert (v_p[k], a_p[k]) == pytest.approx((move.v_peak, move.a_peak))


def test_case_b_cycle_time_on_the_method_stroke():
    # docs/method.md §1: L = 500 mm, 20 ms dwell -> T ≈ 0.66 s; slowest grid point ≈ 1.2 s.
    assert cycle_time_s(500.0, 2000.0, 50000.0, 2.5e6, 0.02) == pytest.approx(0.66, abs=0.005)
    assert cycle_time_s(500.0, 1000.0, 20000.0, 5e5, 0.02) == pytest.approx(1.22, abs=0.01)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"stroke_mm": 0.0}, "stroke_mm"),
        ({"v": -1.0}, "v"),
        ({"a": float("nan")}, "a"),
        ({"j": float("inf")}, "j"),
    ],
)
def test_bad_input_names_the_value(kwargs, name):
    args = {"stroke_mm": 500.0, "v": 2000.0, "a": 50000.0, "j": 2.5e6} | kwargs
    with pytest.raises(ValueError, match=name):
        jerk_limited_move(**args)


def test_vectorised_segments_match_scalar_moves():
    rng = np.random.default_rng(2)
    stroke, v, a, j = (rng.uniform(lo, hi, 200) for lo, hi in ((1.0, 1000.0), (100.0, 5000.0),
                                                              (1e3, 1e5), (1e5, 1e7)))
    durations = move_segments_s(stroke, v, a, j)
    assert durations.shape == (200, 7)
    for row, args in zip(durations, zip(stroke, v, a, j, strict=True), strict=True):
        assert tuple(row) == jerk_limited_move(*args).segment_durations_s
