"""Curvature, segment lengths and local limits against hand computation (MODEL.md §2)."""
import math

import numpy as np
import pytest

from apexdp_opt import SpeedOptions, Track, build_problem
from apexdp_opt.errors import ModelError
from apexdp_opt.geometry import (LineGeometry, curvature_per_m, lateral_offset_m, line_defect, line_spline, resample,
                                segment_lengths_m)
from apexdp_opt.inputs import resampled
from conftest import car


def test_curvature_of_points_on_a_circle_is_one_over_radius():
    radius = 25.0
    theta = np.linspace(0, 1.5, 12)
    xy = radius * np.column_stack([np.cos(theta), np.sin(theta)])
    kappa = curvature_per_m(xy, closed=False)
    assert kappa[0] == 0 and kappa[-1] == 0
    np.testing.assert_allclose(kappa[1:-1], 1 / radius, rtol=1e-12)


def test_curvature_of_right_isoceles_triangle_by_hand():
    # A=(0,0) B=(1,0) C=(1,1): a=|BC|=1, b=|AC|=sqrt2, c=|AB|=1, area=1/2 -> 4·½/(1·√2·1) = √2
    xy = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    assert curvature_per_m(xy, closed=False)[1] == pytest.approx(math.sqrt(2), rel=1e-15)


def test_collinear_points_have_zero_curvature_and_repeats_are_rejected():
    xy = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 1.0]])
    assert curvature_per_m(xy, closed=False)[1] == 0
    repeated = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [2.0, 0.0], [3.0, 1.0]])
    assert line_defect(repeated, closed=False) == (3, "point repeats the previous one (within 1e-09 m)")


@pytest.mark.parametrize("angle", [1e-8, 1e-10])
def test_a_tiny_turn_keeps_its_curvature_and_only_below_1e_12_rad_is_straight(angle):
    """MODEL.md §2: collinear means a turning angle below 1e-12 rad (scale-free), nothing coarser:
    unit segments turning by `angle` have curvature 2 sin(angle)/|AC| = angle (to first order)."""
    xy = np.array([[0.0, 0.0], [1.0, 0.0], [1.0 + math.cos(angle), math.sin(angle)]])
    assert curvature_per_m(xy, closed=False)[1] == pytest.approx(angle, rel=1e-6)
    flat = np.array([[0.0, 0.0], [1.0, 0.0], [1.0 + math.cos(1e-13), math.sin(1e-13)]])
    assert curvature_per_m(flat, closed=False)[1] == 0


def test_closed_lap_uses_wrapped_neighbours_and_closing_segment():
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    np.testing.assert_allclose(segment_lengths_m(square, closed=True), [1, 1, 1, 1])
    assert len(segment_lengths_m(square, closed=False)) == 3
    np.testing.assert_allclose(curvature_per_m(square, closed=True), math.sqrt(2))


def test_local_limit_by_hand_and_downforce_removes_it():
    xy = 50.0 * np.column_stack([np.cos(np.linspace(0, 1, 5)), np.sin(np.linspace(0, 1, 5))])
    # mu = 1.2 · 0.5, C = 0: L = sqrt(mu g R)
    p = build_problem(car(grip=1.2, downforce=0.0), Track("arc", xy, surface_grip=0.5))
    np.testing.assert_allclose(p.local_limit_mps()[1:-1], math.sqrt(0.6 * 9.81 * 50), rtol=1e-12)
    assert p.local_limit_mps()[0] == 300.0
    # C = 1, m = 1500, mu = 0.6: L = sqrt(mu g / (1/50 - mu C / m))
    p = build_problem(car(grip=1.2, downforce=1.0), Track("arc", xy, surface_grip=0.5))
    np.testing.assert_allclose(p.local_limit_mps()[1:-1], math.sqrt(0.6 * 9.81 / (1 / 50 - 0.6 / 1500)), rtol=1e-12)
    # mu C / m = 2 * 40 / 1500 > 1/50: downforce grows faster than the demand, only the cap remains
    p = build_problem(car(grip=2.0, downforce=40.0), Track("arc", xy))
    assert np.all(p.local_limit_mps() == 300.0)


def test_gentle_curve_limit_is_capped_at_the_straight_cap():
    # radius 20 km: sqrt(mu g R) = 443 m/s > V_cap; the convex box caps it, so the DP does too
    xy = 20000.0 * np.column_stack([np.cos(np.linspace(0, 0.01, 5)), np.sin(np.linspace(0, 0.01, 5))])
    p = build_problem(car(downforce=0.0), Track("gentle", xy))
    assert np.all(p.local_limit_mps() == 300.0)


def test_resample_reproduces_a_circle():
    theta = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    xy = 30 * np.column_stack([np.cos(theta), np.sin(theta)])
    fine, geometry = resample(xy, 400, closed=True)
    assert fine.shape == (400, 2) and geometry.curvature_per_m.shape == geometry.segment_length_m.shape == (400,)
    np.testing.assert_allclose(np.hypot(*fine.T), 30, rtol=1e-4)
    # a cubic spline through 40 points of a circle is within 0.2 % of its curvature
    np.testing.assert_allclose(curvature_per_m(fine, closed=True), 1 / 30, rtol=3e-3)
    np.testing.assert_allclose(geometry.curvature_per_m, 1 / 30, rtol=3e-3)
    assert geometry.segment_length_m.sum() == pytest.approx(2 * np.pi * 30, rel=1e-4)


@pytest.mark.parametrize("closed", [True, False])
@pytest.mark.parametrize("n", [7, 400, 5000])
def test_a_resampled_line_carries_its_splines_own_curvature_and_arc_lengths(closed, n):
    """MODEL.md §2: against scipy's own spline evaluation (splev derivatives) and adaptive
    quadrature of |r'| (scipy.integrate.quad), an independent route: positions to 1e-12 m,
    curvature and each segment's arc length to 1e-12 relative, also where one segment spans
    several knots (n = 7) and where many segments share one piece (n = 5000)."""
    from scipy.integrate import quad
    from scipy.interpolate import splev

    rng = np.random.default_rng(3)
    t = np.linspace(0, 2 * np.pi, 60, endpoint=False)
    xy = np.column_stack([(300 + 40 * np.sin(3 * t)) * np.cos(t), (200 + 30 * np.cos(2 * t)) * np.sin(t)])
    xy += rng.normal(0, 0.5, xy.shape) + 1000.0
    tck = line_spline(xy, closed)
    points, geometry = resample(xy, n, closed)
    grid = np.linspace(0, 1, n + 1 if closed else n)
    np.testing.assert_allclose(points, np.column_stack(splev(grid[:n], tck)), rtol=0, atol=1e-12 * 1400)
    (x1, y1), (x2, y2) = np.array(splev(grid[:n], tck, der=1)), np.array(splev(grid[:n], tck, der=2))
    np.testing.assert_allclose(geometry.curvature_per_m, np.abs(x1 * y2 - y1 * x2) / np.hypot(x1, y1) ** 3, rtol=1e-12)

    def speed(u: float) -> float:
        return float(np.hypot(*splev(u, tck, der=1)))

    knots = np.unique(tck[0][(tck[0] > 0) & (tck[0] < 1)])
    check = range(n - 1) if n < 50 else [0, 1, n // 3, n - 2]
    for i in check:
        a, b = grid[i], grid[i + 1]
        inside = knots[(knots > a) & (knots < b)]
        want = quad(speed, a, b, points=inside if len(inside) else None, epsabs=0, epsrel=2e-14, limit=200)[0]
        assert geometry.segment_length_m[i] == pytest.approx(want, rel=1e-12, abs=0)
    assert len(geometry.segment_length_m) == (n if closed else n - 1)


def test_a_fine_resampled_line_keeps_its_curvature_where_three_point_circles_lose_it():
    """The precision floor of MODEL.md §2: points 0.6 mm apart on a 100 m circle centred 1 km out
    (an ulp of the coordinates 1.1e-13 m, over h²). The spline through 360 points of the circle is
    within (h/R)²/12 = 2.5e-5 of its curvature and changes by at most 5.5e-8 (relative) from one
    sample to the next (measured); the three-point circles through the same samples jump by a
    median 3.8e-5 between neighbours, up to 4.6e-4."""
    theta = np.linspace(0, 2 * np.pi, 360, endpoint=False)
    xy = 1000.0 + 100 * np.column_stack([np.cos(theta), np.sin(theta)])
    points, geometry = resample(xy, 10 ** 6, closed=True)
    three_point = curvature_per_m(points, closed=True) * 100
    assert np.median(np.abs(np.diff(three_point))) > 1e-5
    assert np.max(np.abs(geometry.curvature_per_m * 100 - 1)) < 3e-5
    assert np.max(np.abs(np.diff(geometry.curvature_per_m * 100))) < 1e-7
    assert geometry.segment_length_m.sum() == pytest.approx(200 * np.pi, rel=1e-6)


def test_a_track_and_a_problem_take_the_resampled_geometry():
    """build_problem uses a resampled track's geometry for every method; driven open a closed curve
    drops its closing segment; an open curve cannot be driven as a lap; sizes are checked."""
    theta = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    track = Track("circle", 30 * np.column_stack([np.cos(theta), np.sin(theta)]), closed=True)
    fine = resampled(track, 100)
    lap = build_problem(car(), fine)
    assert lap.curve_geometry and lap.curvature_per_m is fine.geometry.curvature_per_m
    assert lap.segment_length_m is fine.geometry.segment_length_m
    assert not build_problem(car(), track).curve_geometry
    open_run = build_problem(car(), fine, SpeedOptions(closed=False))
    np.testing.assert_array_equal(open_run.segment_length_m, fine.geometry.segment_length_m[:-1])
    with pytest.raises(ModelError, match="open curve"):
        build_problem(car(), resampled(track, 100, closed=False), SpeedOptions(closed=True))
    with pytest.raises(ModelError, match="curvature_per_m.*shape \\(100,\\), the line has 99 points"):
        Track("circle", fine.racing_line_m[:-1], geometry=fine.geometry)
    bad = LineGeometry(fine.geometry.segment_length_m, -fine.geometry.curvature_per_m, True)
    with pytest.raises(ModelError, match="curvature_per_m' entry 0"):
        Track("circle", fine.racing_line_m, geometry=bad)


def test_lateral_offset_sign_and_size():
    center = np.array([[0.0, 0.0], [10.0, 0.0], [20.0, 0.0]])
    pts = np.array([[5.0, 2.0], [15.0, -3.0]])
    off, k = lateral_offset_m(pts, center, closed=False)
    np.testing.assert_allclose(off, [2.0, -3.0])
    assert list(k) == [0, 1]


def test_start_condition_folds_into_the_first_upper_bound():
    xy = np.array([[0.0, 0.0], [10.0, 0.0], [20.0, 5.0]])
    p = build_problem(car(), Track("t", xy), SpeedOptions(start="at_most", initial_speed_mps=7.0))
    assert p.upper_bound_sq()[0] == 49.0


# the three on a ~3 m grid; zalazone and millbrook are coarser (median 4 % and 2.7 %)
@pytest.mark.parametrize("name", ["berlin", "modena", "monteblanco"])
def test_curvature_agrees_with_tumftm_reference_profiles(shared, name):
    """Independent route: TUMFTM's planner computed kappa from its own spline of the race line."""
    data = np.loadtxt(shared / "racetracks" / "reference-profiles" / f"traj_ltpl_cl_{name}.csv",
                      delimiter=";", comments="#")
    # race-line point = reference + alpha * normal; the last row repeats the first
    xy = np.column_stack([data[:, 0] + data[:, 6] * data[:, 4], data[:, 1] + data[:, 6] * data[:, 5]])[:-1]
    ref = np.abs(data[:-1, 9])
    ours = curvature_per_m(xy, closed=True)
    corners = ref > 1e-3
    rel = np.abs(ours[corners] - ref[corners]) / ref[corners]
    # three-point circles on a ~3 m grid vs a spline: about 1 % typical (measured 0.8-1.2 %)
    assert np.median(rel) < 0.02
    assert np.max(np.abs(ours - ref)) < 6e-3
    np.testing.assert_allclose(segment_lengths_m(xy, closed=True).sum(), data[-1, 7], rtol=2e-3)


def test_problems_on_one_track_share_its_geometry():
    """build_problem computes a line's geometry once (compare builds each case for every option
    set): the second problem gets the same read-only arrays, bit for bit what a fresh build gives."""
    xy = np.column_stack([np.linspace(0, 100, 50), np.sin(np.linspace(0, 3, 50))])
    track = Track("shared", xy)
    first = build_problem(car(), track)
    second = build_problem(car(), track, SpeedOptions(accel_limited=True))
    assert second.curvature_per_m is first.curvature_per_m and second.segment_length_m is first.segment_length_m
    np.testing.assert_array_equal(first.curvature_per_m, curvature_per_m(track.racing_line_m, False))
    assert build_problem(car(), track, SpeedOptions(closed=True)).curvature_per_m is not first.curvature_per_m
    # a line that can still change is never cached: editing it in place changes the next problem
    from apexdp_opt.problem import _geometry

    loose = xy.copy()
    kappa = _geometry(loose, False)[2].copy()
    loose[25, 1] += 1.0
    assert not np.array_equal(_geometry(loose, False)[2], kappa)
