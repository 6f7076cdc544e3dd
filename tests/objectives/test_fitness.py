"""Priority-fused fitness (docs/method.md §6): floats, numpy arrays and torch tensors alike."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from objectives.fitness import (
    A_HAT_MAX,
    cycle_time_penalty,
    fused_fitness,
    normalised_vibration,
    vibration_range,
)

TD_S = 0.8
LO, HI = 2.0, 4.0

times = st.floats(0.05, 5.0)
vibrations = st.floats(-1e6, 1e6)


def test_worked_values():
    assert fused_fitness(0.7, 3.0, TD_S, LO, HI) == pytest.approx(0.5)
    assert fused_fitness(0.8, 2.0, TD_S, LO, HI) == 0.0  # on the constraint: feasible
    assert fused_fitness(0.88, 2.0, TD_S, LO, HI) == pytest.approx(1.1)
    assert fused_fitness(1.6, 3.0, TD_S, LO, HI) == pytest.approx(2.5)


@settings(max_examples=200, deadline=None)
@given(t=times, a=vibrations)
def test_feasible_in_unit_interval_infeasible_above_one(t, a):
    value = fused_fitness(t, a, TD_S, LO, HI)
    if t <= TD_S:
        assert 0.0 <= value < 1.0
    else:
        assert value >= 1.0 + (t - TD_S) / TD_S - 1e-12


@settings(max_examples=100, deadline=None)
@given(t_ok=st.floats(0.05, TD_S), t_bad=st.floats(TD_S, 5.0, exclude_min=True),
       a_ok=vibrations, a_bad=vibrations)
def test_rule_1_any_miss_is_worse_than_any_hit(t_ok, t_bad, a_ok, a_bad):
    assert fused_fitness(t_bad, a_bad, TD_S, LO, HI) > fused_fitness(t_ok, a_ok, TD_S, LO, HI)


@settings(max_examples=100, deadline=None)
@given(t=st.floats(0.05, TD_S), a1=st.floats(LO, HI), a2=st.floats(LO, HI))
def test_rule_2_quieter_is_better_among_feasible(t, a1, a2):
    f1, f2 = (fused_fitness(t, a, TD_S, LO, HI) for a in sorted((a1, a2)))
    assert f1 <= f2


def test_clipping_is_exact_at_extremes():
    assert normalised_vibration(1e300, LO, HI) == A_HAT_MAX < 1.0
    assert normalised_vibration(-1e300, LO, HI) == 0.0
    assert normalised_vibration(np.array([1e18, 1e9, 4.0]), LO, HI).max() < 1.0


@settings(max_examples=50, deadline=None)
@given(
    t=hnp.arrays(np.float64, 8, elements=times),
    a=hnp.arrays(np.float64, 8, elements=vibrations),
)
def test_array_matches_elementwise_floats(t, a):
    out = fused_fitness(t, a, TD_S, LO, HI)
    assert isinstance(out, np.ndarray) and out.shape == (8,)
    expected = [fused_fitness(float(ti), float(ai), TD_S, LO, HI)
                for ti, ai in zip(t, a, strict=True)]
    np.testing.assert_allclose(out, expected, rtol=0, atol=0)


def test_broadcasts_like_numpy():
    t = np.array([0.6, 0.9])[:, None]
    a = np.array([1.0, 3.0, 5.0])[None, :]
    assert fused_fitness(t, a, TD_S, LO, HI).shape == (2, 3)
    np.testing.assert_array_equal(cycle_time_penalty(np.array([0.5, 0.8, 1.2]), TD_S),
                                  [0.0, 0.0, 1.5])


def test_torch_tensors_stay_tensors_and_carry_gradients():
    torch = pytest.importorskip("torch")
    t = np.array([0.6, 0.75, 0.9, 1.2])
    a = np.array([2.5, 1.0, 3.0, 9.0])  # interior, clipped low, interior, clipped high
    a_t = torch.tensor(a, dtype=torch.float64, requires_grad=True)
    t_t = torch.tensor(t, dtype=torch.float64)
    out = fused_fitness(t_t, a_t, TD_S, LO, HI)
    assert isinstance(out, torch.Tensor) and out.dtype == torch.float64
    np.testing.assert_allclose(out.detach().numpy(), fused_fitness(t, a, TD_S, LO, HI),
                               rtol=1e-12, atol=1e-15)
    out.sum().backward()
    np.testing.assert_allclose(a_t.grad.numpy(), [1 / (HI - LO), 0.0, 1 / (HI - LO), 0.0])
    # posterior-sample shape (samples, batch) and float32 work too
    samples = torch.rand(16, 5, dtype=torch.float32) * 6.0
    assert fused_fitness(samples * 0.2, samples, TD_S, LO, HI).shape == (16, 5)


def test_vibration_range():
    assert vibration_range([3.0, 1.5, 2.0]) == (1.5, 3.0)
    lo, hi = vibration_range([2.0, 2.0])
    assert lo == 2.0 and hi > lo
    assert normalised_vibration(2.0, lo, hi) == 0.0
    lo, hi = vibration_range([0.0])
    assert hi > lo


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: fused_fitness(0.7, 3.0, 0.0, LO, HI), "td_s"),
        (lambda: fused_fitness(0.7, 3.0, -1.0, LO, HI), "td_s"),
        (lambda: fused_fitness(0.7, 3.0, float("nan"), LO, HI), "td_s"),
        (lambda: fused_fitness(0.7, 3.0, TD_S, HI, LO), "vib_hi"),
        (lambda: fused_fitness(0.7, 3.0, TD_S, LO, LO), "vib_hi"),
        (lambda: fused_fitness(0.7, 3.0, TD_S, float("inf"), HI), "vib_lo"),
        (lambda: fused_fitness(0.7, 3.0, TD_S, "low", HI), "vib_lo"),
        (lambda: vibration_range([]), "vibration"),
        (lambda: vibration_range([1.0, float("nan")]), "vibration"),
    ],
)
def test_bad_input_raises_value_error(call, match):
    with pytest.raises(ValueError, match=match):
        call()
