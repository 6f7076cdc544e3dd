"""Door-shaped path and the cyclic PPM along it (docs/method.md §1)."""

import math

import numpy as np
import pytest

from objectives.path import (
    PAPER_PATH_MM,
    DoorPath,
    _arc_motions,
    blend_fits,
    cycle_velocities,
    pick_place_cycle,
)
from objectives.profiles import move_segments_s, reached_peaks


def test_path_starts_and_ends_at_p0_and_p3_with_blended_length():
    path = DoorPath(PAPER_PATH_MM, blend_radius_mm=50.0)
    pos, tangent, _ = path.geometry(np.array([0.0, path.length_mm]))
    assert pos[0] == pytest.approx(PAPER_PATH_MM[0])
    assert pos[1] == pytest.approx(PAPER_PATH_MM[3])
    # Two quarter-circle blends replace two 2r corners: L = 500 - 2·(2r - πr/2).
    assert path.length_mm == pytest.approx(500.0 - 2 * (100.0 - 25.0 * np.pi))
    assert np.linalg.norm(tangent, axis=1) == pytest.approx([1.0, 1.0])


def test_arc_length_parameterisation_is_exact():
    path = DoorPath(blend_radius_mm=30.0)
    s = np.linspace(0.0, path.length_mm, 20001)
    pos, tangent, curvature = path.geometry(s)
    chord = np.linalg.norm(np.diff(pos, axis=0), axis=1).sum()
    assert chord == pytest.approx(path.length_mm, rel=1e-6)
    assert np.allclose(np.linalg.norm(tangent, axis=1), 1.0)
    # Curvature is 1/r on the blends and 0 on the straight legs.
    kappa = np.linalg.norm(curvature, axis=1)
    assert set(np.round(np.unique(np.round(kappa, 9)), 6)) <= {0.0, round(1 / 30.0, 6)}
    # Numerical derivative of position agrees with the tangent.
    numeric = np.gradient(pos, s, axis=0)
    assert np.allclose(numeric[1:-1], tangent[1:-1], atol=1e-3)


def test_sharp_corners_and_too_large_blend():
    assert DoorPath(blend_radius_mm=0.0).length_mm == pytest.approx(500.0)
    with pytest.raises(ValueError, match="blend_radius_mm"):
        DoorPath(blend_radius_mm=60.0)
    with pytest.raises(ValueError, match="points_mm"):
        DoorPath(points_mm=((0, 0, 0),))


def _builds(points, radius: float) -> bool:
    try:
        DoorPath(points, radius)
    except ValueError:
        return False
    return True


@pytest.mark.parametrize("points", [PAPER_PATH_MM, ((0, -150, -960), (0, -150, -900), (0, 150, -860),
                                                    (0, 150, -960))])
def test_blend_fits_says_whether_the_path_builds(points):
    """The legs of 100 mm take blends up to 50 mm at right angles (a cut of r·tan(45°) = r on
    each leg, ≤ half of it); the search over radii asks this without building the path."""
    radii = np.linspace(0.0, 120.0, 241)
    fits = [blend_fits(points, r) for r in radii]
    assert fits == [_builds(points, r) for r in radii] and any(fits) and not all(fits)
    if points == PAPER_PATH_MM:
        assert blend_fits(points, 50.0) and not blend_fits(points, 50.1)


def test_cycle_goes_dwells_returns_and_repeats():
    cycle = pick_place_cycle(DoorPath(), 2000.0, 50000.0, 2.5e6, dwell_s=0.05)
    half = cycle.period_s / 2
    t = np.array([0.0, cycle.move.duration_s + 0.01, half + cycle.move.duration_s, cycle.period_s])
    arc = cycle.arc_motion(t)
    assert arc.pos_mm == pytest.approx([0.0, cycle.path.length_mm, 0.0, 0.0], abs=1e-9)
    assert cycle.period_s == pytest.approx(2 * (cycle.move.duration_s + 0.05))


def test_cartesian_velocity_and_acceleration_are_derivatives_of_position():
    cycle = pick_place_cycle(DoorPath(), 2000.0, 50000.0, 2.5e6, dwell_s=0.05)
    t = np.linspace(0.0, cycle.period_s, 40001)
    s = cycle.sample(t)
    dt = t[1] - t[0]
    vel = np.gradient(s.pos_mm, dt, axis=0)
    acc = np.gradient(s.vel_mm_s, dt, axis=0)
    assert np.allclose(vel[1:-1], s.vel_mm_s[1:-1], atol=2e-3 * 2000.0)
    # Acceleration jumps where the curvature does (blend ends), so compare away from the jumps.
    err = np.abs(acc - s.acc_mm_s2).max(axis=1)
    assert np.quantile(err, 0.99) < 0.01 * 50000.0
    # The horizontal leg moves along Y only.
    mid = np.abs(s.pos_mm[:, 2] - (-860.0)) < 1e-9
    assert np.allclose(s.acc_mm_s2[mid, 0], 0.0)


def test_paper_checks_on_the_default_cell():
    # docs/method.md §1: Case B ≈ 0.65 s; the slowest grid point ≈ 1.2 s.
    path = DoorPath()
    assert 0.60 <= pick_place_cycle(path, 2000.0, 50000.0, 2.5e6, 0.05).period_s <= 0.70
    assert pick_place_cycle(path, 1000.0, 20000.0, 5e5, 0.05).period_s == pytest.approx(1.2, rel=0.02)


def _box_rows(n, seed):
    """Random rows of the paper's box plus corners where the move reaches neither a nor v."""
    rng = np.random.default_rng(seed)
    box = np.array([[1000.0, 20000.0, 5e5], [3000.0, 80000.0, 2.5e6]])
    corners = np.array([[1000.0, 80000.0, 5e5],  # v·j < a²: no constant-acceleration phase
                        [3000.0, 20000.0, 5e5],  # no cruise
                        [3000.0, 80000.0, 5e5],  # neither
                        [2000.0, 50000.0, 2.5e6]])  # both (Case B)
    return np.vstack([corners, box[0] + rng.random((n, 3)) * (box[1] - box[0])])


def test_batched_cycles_match_one_cycle_at_a_time():
    path = DoorPath()
    X = _box_rows(60, seed=4)
    v_peak, a_peak = reached_peaks(path.length_mm, *X.T)
    assert np.any(v_peak < X[:, 0]) and np.any(a_peak < X[:, 1])  # both short regimes covered
    assert np.any((v_peak < X[:, 0]) & (a_peak < X[:, 1]))
    phase = np.linspace(0.0, 1.0, 301, endpoint=False)
    vel, period = cycle_velocities(path, *X.T, 0.05, phase)
    assert vel.shape == (len(X), phase.size, 3) and period.shape == (len(X),)
    for i, row in enumerate(X):
        cycle = pick_place_cycle(path, *row, 0.05)
        assert period[i] == pytest.approx(cycle.period_s, rel=1e-15)
        want = cycle.sample(phase * cycle.period_s).vel_mm_s
        np.testing.assert_allclose(vel[i], want, rtol=1e-12, atol=1e-9 * np.abs(want).max())


@pytest.mark.parametrize("path", [DoorPath(), DoorPath(blend_radius_mm=0.0), DoorPath(blend_radius_mm=20.0),
                                  DoorPath([(0.0, 0.0, 0.0), (0.0, 400.0, 0.0)], 0.0)])
def test_the_compiled_cycle_velocities_are_the_simulated_motions(path):
    """φ's compiled loop and the numpy motion the simulator samples (move, mirrored return,
    dwells, rest before 0, the tangent of the path's geometry) agree before the cycle, through
    it and after it: to the bit where numpy's ``τ**3`` is the C library's ``pow``, which the
    loop calls, and to the last bits where numpy has a SIMD ``pow`` of its own (AVX-512)."""
    X = _box_rows(30, seed=7)
    phase = np.r_[-0.05, -0.5 / 512, np.linspace(0.0, 1.3, 700)]
    vel, period = cycle_velocities(path, *X.T, 0.05, phase)
    stroke = np.full(len(X), path.length_mm)
    t = phase[None, :] * period[:, None]
    arc = _arc_motions(move_segments_s(stroke, *X.T), X[:, 2].copy(), stroke, period, t)
    tangent = path.geometry(arc.pos_mm.reshape(-1))[1].reshape(*arc.pos_mm.shape, 3)
    want = tangent * arc.vel_mm_s[..., None]
    np.testing.assert_allclose(vel, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())
    x = np.linspace(0.0, 0.3, 1001)
    if np.array_equal(x**3, [math.pow(t, 3.0) for t in x]):  # numpy's pow is the loop's
        np.testing.assert_array_equal(vel, want)


def test_batched_cycles_refuse_bad_limits_and_dwell():
    with pytest.raises(ValueError, match="dwell_s"):
        cycle_velocities(DoorPath(), [2000.0], [5e4], [1e6], -0.1, [0.0])
    with pytest.raises(ValueError, match="a must be positive"):
        cycle_velocities(DoorPath(), [2000.0], [-5e4], [1e6], 0.05, [0.0])


def test_interval_mean_acceleration_is_the_velocity_change_and_smooths_only_the_blend_steps():
    cycle = pick_place_cycle(DoorPath(PAPER_PATH_MM, 30.0), 2382.0, 63757.0, 2.34e6, 0.1)
    dt = 1e-3
    t = np.arange(0.0, 2 * cycle.period_s, dt)
    mean = cycle.mean_acc_mm_s2(t, dt)
    point = cycle.sample(t).acc_mm_s2
    # Δv over each interval, summed, is the velocity change over the whole span
    edges = cycle.sample(np.r_[t - dt / 2, t[-1] + dt / 2]).vel_mm_s
    np.testing.assert_allclose(mean.sum(axis=0) * dt, edges[-1] - edges[0], atol=1e-6)
    # equal to the point samples except near the instants where v²/r steps (entering or
    # leaving a blend: 4 per move, 2 moves per cycle)
    differs = np.any(np.abs(mean - point) > 1e-3 * np.abs(point).max(), axis=1)
    assert 2 * 2 * 4 <= differs.sum() <= 0.02 * t.size
    with pytest.raises(ValueError, match="dt_s"):
        cycle.mean_acc_mm_s2(t, 0.0)
