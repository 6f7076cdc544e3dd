"""GA polish on a fitted surrogate (docs/method.md §7): cross-check, infeasible targets, margins."""

import numpy as np
import pytest

from adapters.simulated import SimulatedCell
from agent.ga import GASettings
from agent.model.surrogate import TwoKernelGPR
from agent.polish import (
    CROSS_CHECK_TOLERANCE,
    POLISH_PROCESSES,
    TRADEOFF_GA,
    _curve_targets,
    _in_lockstep,
    _monotone_curve,
    cross_check_search,
    polish,
    polish_many,
    polish_with_curve,
    surrogate_fitness,
    tradeoff_curve,
)
from objectives.fitness import vibration_range

BOX = {"v": (1000.0, 3000.0), "a": (20000.0, 80000.0), "j": (5e5, 2.5e6)}


@pytest.fixture(scope="module")
def fitted():
    rng = np.random.default_rng(3)
    lo, hi = np.array([b[0] for b in BOX.values()]), np.array([b[1] for b in BOX.values()])
    X = lo + rng.random((18, 3)) * (hi - lo)
    T, A = SimulatedCell().true_features_many(X)
    Y = np.stack([T, A], axis=1)
    gp = TwoKernelGPR(BOX).fit(X, Y, np.column_stack([np.full(18, 5e-4**2), np.full(18, 0.01**2)]))
    return gp, A


def test_ga_matches_multistart_lbfgsb_on_the_surrogate(fitted):
    gp, A = fitted
    result = polish(gp, 0.8, A, kappa=0.0, seed=0)
    assert result.feasible and result.fitness < 1.0
    assert result.cross_check["ga_not_beaten"], result.cross_check
    assert result.fitness <= result.cross_check["lbfgsb_fitness"] + CROSS_CHECK_TOLERANCE
    assert result.predicted["cycle_time"] <= 0.8
    inside = [BOX[k][0] <= result.params[k] <= BOX[k][1] for k in ("v", "a", "j")]
    assert all(inside)


def test_cross_check_flags_a_ga_result_that_is_not_the_optimum(fitted):
    gp, A = fitted
    full = polish(gp, 0.8, A, seed=0, cross_check=False)
    # One generation of four: the GA stops far from the optimum the full GA finds.
    crippled = GASettings(population=4, elite_count=1, max_generations=1, stall_generations=1, hybrid=False)
    result = polish(gp, 0.8, A, seed=0, settings=crippled)
    assert result.cross_check["ga_fitness"] > full.fitness + 10 * CROSS_CHECK_TOLERANCE
    assert not result.cross_check["ga_not_beaten"]
    assert result.cross_check["lbfgsb_fitness"] <= full.fitness + CROSS_CHECK_TOLERANCE


def test_polish_returns_the_cross_checks_point_where_it_beats_the_ga(fitted):
    gp, A = fitted
    crippled = GASettings(population=4, elite_count=1, max_generations=1, stall_generations=1, hybrid=False)
    result = polish(gp, 0.8, A, seed=0, settings=crippled)
    check = result.cross_check
    assert check["chosen"] == "lbfgsb"
    assert check["ga_fitness"] > check["lbfgsb_fitness"] + CROSS_CHECK_TOLERANCE
    assert result.fitness == check["lbfgsb_fitness"] and result.feasible
    x = np.array([[result.params[k] for k in ("v", "a", "j")]])
    lo, hi = vibration_range(A)
    assert surrogate_fitness(gp, 0.8, lo, hi)(x)[0] == pytest.approx(result.fitness, abs=1e-12)
    mean, _ = gp.predict(x)
    assert result.predicted["cycle_time"] == pytest.approx(mean[0, 0]) and mean[0, 0] <= 0.8
    # Where the GA is not beaten, its own point stays the optimum.
    full = polish(gp, 0.8, A, seed=0)
    assert full.cross_check["chosen"] == "ga" and full.fitness == full.cross_check["ga_fitness"]


def test_cross_check_finds_a_narrow_well_away_from_a_broad_basin():
    box = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
    well = np.array([0.85, 0.1, 0.8])

    def surface(X):  # a broad bowl at the centre (0.5) and a narrow well 0.3 deeper
        bowl = 0.5 + 0.2 * np.sum((X - 0.5) ** 2, axis=1)
        return bowl - 0.3 * np.exp(-np.sum((X - well) ** 2, axis=1) / 0.005)

    assert surface(np.full((1, 3), 0.5))[0] == pytest.approx(0.5, abs=1e-6)
    x, f = cross_check_search(surface, box, seed=0)
    assert f <= surface(well[None, :])[0] + 1e-4 and f == pytest.approx(surface(x[None, :])[0])


def test_kappa_margin_keeps_the_recommendation_inside_td(fitted):
    gp, A = fitted
    result = polish(gp, 0.8, A, kappa=3.0, seed=0, cross_check=False)
    pred = result.predicted
    assert pred["cycle_time"] + 3.0 * pred["cycle_time_std"] <= 0.8 + 1e-9


def test_infeasible_everywhere_gives_a_clear_message(fitted):
    gp, A = fitted
    result = polish(gp, 0.3, A, seed=0, cross_check=False)
    assert not result.feasible and result.fitness >= 1.0
    assert "no parameters in the search box are predicted to meet Td = 0.3 s" in result.message
    assert "least predicted cycle time" in result.message


def test_fitness_of_the_surrogate_is_the_fused_fitness(fitted):
    gp, A = fitted
    X = gp.X_train_[:5]
    F = surrogate_fitness(gp, 0.8, float(A.min()), float(A.max()))(X)
    mean, _ = gp.predict(X)
    feasible = mean[:, 0] <= 0.8
    assert np.all((F < 1.0) == feasible)


def test_targets_polished_side_by_side_match_one_at_a_time(fitted):
    gp, A = fitted
    together = polish_many(gp, [0.8, 0.3], A, seed=0, cross_check=False)
    for td, both in zip([0.8, 0.3], together, strict=True):
        alone = polish(gp, td, A, seed=0, cross_check=False)
        assert both.td_s == td and both.feasible == alone.feasible and both.message[:60] == alone.message[:60]
        # Pooled predictions differ from one-point ones by float rounding only, but the GA and
        # Nelder-Mead amplify it: the same optimum, to the cross-check's tolerance.
        assert both.fitness == pytest.approx(alone.fitness, abs=CROSS_CHECK_TOLERANCE)
        for name in ("v", "a", "j"):
            assert both.params[name] == pytest.approx(alone.params[name], rel=0.02)


def test_a_polish_over_processes_is_each_process_s_lockstep_run_here_to_the_bit(fitted):
    gp, A = fitted
    targets, curve = polish_with_curve(gp, [0.8, 0.75, 0.3], A, curve_points=3, seed=0, cross_check=True)
    curve_td = _curve_targets(gp, 3)
    runs = [(0.8, None, True), (0.75, None, True), (0.3, None, True)]
    runs += [(float(td), TRADEOFF_GA, False) for td in curve_td]
    assert POLISH_PROCESSES == 2
    first, second = (_in_lockstep(gp, runs[k::2], A, 0.0, 0) for k in (0, 1))
    here = [first[0], second[0], first[1], second[1], first[2], second[2]]  # dealt in turn
    assert targets == here[:3]
    assert curve == _monotone_curve(curve_td, here[3:])
    assert not targets[2].feasible and targets[2].message  # the infeasible target's message made in a child


def test_targets_and_curve_in_one_lockstep_match_them_apart(fitted):
    gp, A = fitted
    targets, curve = polish_with_curve(gp, [0.8], A, curve_points=4, seed=0, cross_check=True)
    alone = polish_many(gp, [0.8], A, seed=0, cross_check=True)[0]
    assert targets[0].fitness == pytest.approx(alone.fitness, abs=CROSS_CHECK_TOLERANCE)
    assert targets[0].cross_check["lbfgsb_fitness"] == pytest.approx(
        alone.cross_check["lbfgsb_fitness"], abs=CROSS_CHECK_TOLERANCE)
    apart = tradeoff_curve(gp, A, n_points=4, seed=0)
    assert [p["td_s"] for p in curve] == [p["td_s"] for p in apart]
    # The curve is a GA alone (no hybrid), so the pooled rounding moves it by a little more.
    assert [p["vibration"] for p in curve] == pytest.approx([p["vibration"] for p in apart], rel=0.02)
    assert [p["feasible"] for p in curve] == [p["feasible"] for p in apart]
