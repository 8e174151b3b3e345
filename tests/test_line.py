"""apexdp_opt.line (MODEL.md §11): the band, the offset line's geometry, the convex line objectives,
the certified lap of a line, its sensitivities and route (a), `apexdp line`."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from apexdp_opt.cli import main
from apexdp_opt.errors import ModelError
from apexdp_opt.inputs import G_MPS2, LapModel, Track
from apexdp_opt.line.api import optimise_line
from apexdp_opt.line.band import band_about, band_of, smoothed_line
from apexdp_opt.line.laptime import (_proof_of, _step_program, certified_lap, control_basis, lap_gradient,
                                     lap_sensitivity, minimum_time, offset_problem)
from apexdp_opt.line.objectives import declare, iterated_curvature, solve_line, solve_program
from apexdp_opt.line.nlp import basis_fit, minimum_time_nlp
from apexdp_opt.line.offset import exact_geometry, linear_curvature
from apexdp_opt.geometry import SplineLine
from apexdp_opt.methods import solve
from conftest import car as make_car

PLAIN = LapModel(drag_coeff_kg_per_m=0.0, power_w=None, combined_grip=False)


def annulus(radius_m: float = 60.0, half_width_m: float = 6.0, points: int = 240) -> Track:
    """A closed ring road: the centerline a counter-clockwise circle, the same width to each side."""
    a = np.linspace(0, 2 * np.pi, points, endpoint=False)
    xy = radius_m * np.column_stack([np.cos(a), np.sin(a)])
    w = np.full(points, half_width_m)
    return Track(name="annulus", racing_line_m=xy, centerline_m=xy, width_left_m=w, width_right_m=w.copy(), closed=True)


def wobbly(points: int = 300) -> Track:
    """A closed band around an ellipse-like loop with two tight ends: a line with real corners."""
    a = np.linspace(0, 2 * np.pi, points, endpoint=False)
    xy = np.column_stack([150 * np.cos(a), 50 * np.sin(a) + 8 * np.sin(3 * a)])
    w = np.full(points, 5.0)
    return Track(name="wobbly", racing_line_m=xy, centerline_m=xy, width_left_m=w, width_right_m=w.copy(), closed=True)


def wobbly_case(spacing_m: float = 4.0):
    """(car, §7 lap model, the wobbly band, its minimum-curvature offsets): the minimum-time tests' case."""
    band = band_of(wobbly(), spacing_m, 2.0, 0.25)
    return (make_car(), LapModel(drag_coeff_kg_per_m=0.4, power_w=150e3, combined_grip=True), band,
            solve_line(band, "curvature").offset_m)


def circle_lap_s(radius_m: float, car) -> float:
    """MODEL.md §11: a circle of radius r driven at its limit speed, T = 2π √(r (1 − μ C r / m) / (μ g))."""
    mu, c, m = car.tire_grip_total, car.downforce_coeff_kg_per_m, car.mass_kg
    return 2 * math.pi * math.sqrt(radius_m * (1 - mu * c * radius_m / m) / (mu * G_MPS2))


# --- the band and the offset geometry ----------------------------------------------------------
def test_band_of_a_circle_has_its_curvature_normals_and_equal_steps():
    band = band_of(annulus(), 1.0, 2.0, 0.5)
    assert band.step_m == pytest.approx(2 * math.pi * 60 / band.n, rel=1e-9)
    assert np.allclose(band.curvature_per_m, 1 / 60, rtol=1e-4)  # left turn: positive (the spline of 240 points)
    assert np.allclose(band.points_m(np.full(band.n, 10.0)), band.xy_m * (50 / 60), atol=1e-4)  # ν points inward
    steps = np.hypot(*np.diff(band.xy_m, axis=0).T)
    assert np.allclose(steps, steps[0], rtol=1e-6)
    assert np.allclose(band.offset_hi_m, 6 - 1.0 - 0.5) and np.allclose(band.offset_lo_m, -(6 - 1.0 - 0.5))


def test_exact_curvature_matches_a_dense_resampling_and_the_linearisation_is_second_order():
    band = band_of(annulus(points=400), 0.5, 2.0, 0.0)
    s = band.step_m * np.arange(band.n)
    theta = s / 60.0
    errors = []
    for amplitude in (0.5, 1.0):
        n = amplitude * np.sin(3 * theta) + amplitude * 0.5 * np.cos(5 * theta)
        sigma, kappa = exact_geometry(band, n)
        # the same line as a curve: its interpolating spline's own curvature at the grid points
        spline = SplineLine.of(band.points_m(n), True)
        pts = band.points_m(n)
        chord = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(np.vstack([pts, pts[:1]]), axis=0).T))])
        u = chord[:-1] / chord[-1]
        k = spline.piece_of(u)
        (_, _), (x1, y1), (x2, y2) = spline.derivatives(k, u, 2)
        dense = (x1 * y2 - y1 * x2) / np.hypot(x1, y1) ** 3
        assert np.max(np.abs(kappa - dense)) < 1e-4 * np.max(np.abs(dense))  # O(h²) apart at h = 0.5 m
        assert np.sum(sigma) * band.step_m == pytest.approx(chord[-1], rel=1e-5)
        m, k0 = linear_curvature(band)
        errors.append(np.max(np.abs(kappa - (k0 + m @ n))))
    assert 3.0 < errors[1] / errors[0] < 5.0  # doubling n quadruples the error: second order


def test_exact_curvature_holds_where_the_centerline_curvature_varies():
    # the wobbly loop's κ_c' is not zero, so the n n' κ_c' term counts (~1e-3 of κ here), which a
    # circle cannot show
    band = band_of(wobbly(points=600), 0.5, 2.0, 0.0)
    s = band.step_m * np.arange(band.n)
    n = 2.0 * np.sin(2 * np.pi * 3 * s / band.length_m)
    kappa = exact_geometry(band, n)[1]
    pts = band.points_m(n)
    chord = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(np.vstack([pts, pts[:1]]), axis=0).T))])
    u = chord[:-1] / chord[-1]
    spline = SplineLine.of(pts, True)
    (_, _), (x1, y1), (x2, y2) = spline.derivatives(spline.piece_of(u), u, 2)
    dense = (x1 * y2 - y1 * x2) / np.hypot(x1, y1) ** 3
    assert np.max(np.abs(kappa - dense)) < 1e-4 * np.max(np.abs(dense))


def test_the_band_takes_the_narrowest_width_between_grid_points():
    t = annulus(points=2000)
    w = np.array(t.width_left_m)
    w[1001] = 3.0  # a narrowing at one point, 0.19 m either side: between two 2 m grid points
    band = band_of(Track("x", t.racing_line_m, centerline_m=t.centerline_m, width_left_m=w,
                         width_right_m=t.width_right_m, closed=True), 2.0, 2.0, 0.0)
    assert np.min(band.width_left_m) == pytest.approx(3.0, abs=1e-9)
    assert np.min(band.offset_hi_m) == pytest.approx(3.0 - 1.0, abs=1e-9)


def _circle_clearance(p: np.ndarray, nu: np.ndarray, radius_m: float) -> np.ndarray:
    """Per row, the two t with |p + t ν| = radius_m (the annulus about the origin), ascending."""
    b = 2 * np.einsum("ij,ij->i", p, nu)
    c = np.einsum("ij,ij->i", p, p) - radius_m ** 2
    root = np.sqrt(b * b - 4 * c)
    return np.column_stack([(-b - root) / 2, (-b + root) / 2])


def test_band_about_an_off_centre_circle_keeps_the_clearance_from_both_edges():
    # MODEL.md §11's band about another reference: on an annulus (radii 54 and 66 m) and a reference
    # circle of radius 61 m whose centre is 1.58 m off the annulus's, the admissible offsets along the
    # reference's (inward) normal are where the car's centre keeps half its width plus the margin
    # from both edge circles: |p + t ν| between 54 + 1.25 and 66 − 1.25 m, a quadratic per point.
    # The band takes the narrowest within one step either side (whole fine samples, an eighth of a
    # step each: up to 9/8 h), so each bound lies between the exact value at its point and the exact
    # values' extreme over ±1.25 h.
    track, e, r = annulus(), np.array([1.5, -0.5]), 61.0
    a = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    band = band_about(track, e + r * np.column_stack([np.cos(a), np.sin(a)]), 1.0, 2.0, 0.25)
    phi = np.arctan2(*(band.xy_m - e)[:, ::-1].T)
    window = np.linspace(-1.25 * band.step_m / r, 1.25 * band.step_m / r, 41)
    his, los = [], []
    for dphi in window:
        direction = np.column_stack([np.cos(phi + dphi), np.sin(phi + dphi)])
        p, nu = e + r * direction, -direction
        his.append(_circle_clearance(p, nu, 54.0 + 1.25)[:, 0])  # inward to the inner circle: its nearer root
        los.append(_circle_clearance(p, nu, 66.0 - 1.25)[:, 0])  # outward (t < 0) to the outer circle
    his, los = np.array(his), np.array(los)
    at = len(window) // 2
    tol = 2e-3  # the edges as points 0.1 m apart: a distance ~1 mm long at 1.25 m
    assert np.all(band.offset_hi_m <= his[at] + tol) and np.all(band.offset_hi_m >= his.min(axis=0) - tol)
    assert np.all(band.offset_lo_m >= los[at] - tol) and np.all(band.offset_lo_m <= los.max(axis=0) + tol)
    assert np.ptp(band.offset_hi_m) > 0.1  # the reference is off centre: the band is not a constant one


def test_band_about_the_centerline_is_the_centerline_band():
    track = wobbly()
    centre, about = band_of(track, 2.0, 2.0, 0.25), band_about(track, wobbly().centerline_m, 2.0, 2.0, 0.25)
    assert about.n == centre.n and np.max(np.hypot(*(about.xy_m - centre.xy_m).T)) < 1e-6
    # along the centerline's own normals the edges are w away: Euclidean clearance is the same on the
    # straights and stricter where the edge curves towards the line (the inside of the tight ends)
    assert np.all(about.offset_hi_m <= centre.offset_hi_m + 2e-3) and np.all(about.offset_lo_m >= centre.offset_lo_m - 2e-3)
    assert np.median(np.abs(about.offset_hi_m - centre.offset_hi_m)) < 2e-3


def test_band_about_stops_at_half_the_reference_s_radius_toward_its_centre():
    # a ring road 24 m wide (radii 8 to 32 m) and a reference circle of radius 30 m: the road reaches
    # 20.75 m inward of it, past half its radius (15 m), where its normals are half-way to meeting
    a = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    band = band_about(annulus(radius_m=20.0, half_width_m=12.0, points=400), 30.0 * np.column_stack([np.cos(a), np.sin(a)]),
                      1.0, 2.0, 0.25)
    assert np.allclose(band.offset_hi_m, 15.0, atol=1e-3)  # the spline of 400 points: its radius to ~2e-5
    assert np.allclose(band.offset_lo_m, -(32.0 - 1.25 - 30.0), atol=2e-3)


def test_offsets_carried_between_two_grids_of_one_reference_keep_their_shape():
    # route (b)'s coarse line starts the fine NLP: a smooth offset wave on the 2 m grid read on the 1 m
    # grid (linear in arc length, across the closing step too) to its interpolation error (h² n''/8)
    from apexdp_opt.line.api import _regrid

    track = wobbly()
    coarse, fine = (band_about(track, track.centerline_m, h, 2.0, 0.25) for h in (2.0, 1.0))
    wave = lambda s: 0.5 * np.sin(2 * np.pi * s / coarse.length_m + 1.0)
    carried = _regrid(coarse, wave(coarse.step_m * np.arange(coarse.n)), fine)
    expect = wave(fine.step_m * np.arange(fine.n))
    # every point, the last fine one (in the closing step) among them
    assert np.max(np.abs(carried - expect)) < 0.5 * (2 * np.pi / coarse.length_m) ** 2 * coarse.step_m ** 2


def test_the_start_bends_a_reference_that_comes_too_close_to_an_edge_gently_into_the_band():
    # a reference circle (61 m) with a bump 4.5 m outward over ~20 m comes within 0.5 m of the outer
    # edge (radius 66 m), 0.75 m closer than the car's half width plus the margin allow: the start
    # bends it least into the band (max |n''| 4.9e-3 1/m measured), where the offsets nearest the
    # reference follow the bound's bump over one control spacing (4.2e-2 1/m)
    from apexdp_opt.line.laptime import band_start
    from apexdp_opt.line.offset import difference_operators

    a = np.linspace(-np.pi, np.pi, 800, endpoint=False)
    radius = 61.0 + 4.5 * np.exp(-(a * 61.0 / 10.0) ** 2)
    band = band_about(annulus(), radius[:, None] * np.column_stack([np.cos(a), np.sin(a)]), 1.0, 2.0, 0.25)
    assert np.max(band.offset_lo_m) > 0.7  # the reference leaves the band
    start = band_start(band, control_basis(band))
    assert np.all(start >= band.offset_lo_m) and np.all(start <= band.offset_hi_m)
    assert np.max(np.abs(difference_operators(band)[1] @ start)) < 1.5e-2


def test_a_reference_off_the_road_is_refused_naming_its_grid_point():
    a = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    with pytest.raises(ModelError, match="grid point 0: the reference leaves the road"):
        band_about(annulus(), 70.0 * np.column_stack([np.cos(a), np.sin(a)]), 1.0, 2.0, 0.25)
    with pytest.raises(ModelError, match="grid point 0: no offset along the reference's normal keeps"):
        band_about(annulus(half_width_m=1.2), 60.0 * np.column_stack([np.cos(a), np.sin(a)]), 1.0, 2.0, 0.25)


def test_the_smoothed_reference_stays_within_its_budget_and_keeps_an_open_line_s_ends():
    rng = np.random.default_rng(3)
    a = np.linspace(0, 2 * np.pi, 600, endpoint=False)
    noisy = 100.0 * np.column_stack([np.cos(a), np.sin(a)]) + rng.normal(0, 0.03, (600, 2))
    smooth = smoothed_line(noisy, True, 0.05)
    # FITPACK's budget: the points' rms distance from the smoothing spline at most σ (the curve nearly
    # a circle: a point's distance is its radius against the curve's at its angle, to ~1e-5 m)
    angle = np.arctan2(smooth[:, 1], smooth[:, 0])
    order = np.argsort(angle)
    curve_radius = np.interp(np.arctan2(noisy[:, 1], noisy[:, 0]), angle[order], np.hypot(*smooth[order].T),
                             period=2 * np.pi)
    assert np.sqrt(np.mean((np.hypot(*noisy.T) - curve_radius) ** 2)) <= 0.05
    kappa = SplineLine.of(smooth, True).sample(2000)[1].curvature_per_m
    assert np.max(np.abs(kappa - 0.01)) < 2e-3  # the noisy points' own spline: curvature off by far more
    assert np.max(np.abs(SplineLine.of(noisy, True).sample(2000)[1].curvature_per_m - 0.01)) > 2e-2
    arc = noisy[:300]
    ends = smoothed_line(arc, False, 0.05)
    assert np.hypot(*(ends[0] - arc[0])) < 5e-3 and np.hypot(*(ends[-1] - arc[-1])) < 5e-3


def test_crossing_normals_a_narrow_band_bad_widths_and_repeated_points_are_refused():
    with pytest.raises(ModelError, match="normals cross"):
        band_of(annulus(radius_m=5.0, half_width_m=6.0), 0.5, 2.0, 0.0)
    with pytest.raises(ModelError, match="narrower than the car"):
        band_of(annulus(half_width_m=1.2), 1.0, 2.0, 0.25)
    for bad in (0.0, -1.0, math.nan):
        t = annulus()
        w = np.array(t.width_left_m)
        w[17] = bad
        with pytest.raises(ModelError, match="centerline point 17: width_left_m"):
            band_of(Track("x", t.racing_line_m, centerline_m=t.centerline_m, width_left_m=w,
                          width_right_m=t.width_right_m, closed=True), 1.0, 2.0, 0.25)
    t = annulus()
    xy = np.array(t.centerline_m)
    xy[9] = xy[8]
    with pytest.raises(ModelError, match="centerline point"):
        band_of(Track("x", t.racing_line_m, centerline_m=xy, width_left_m=t.width_left_m,
                      width_right_m=t.width_right_m, closed=True), 1.0, 2.0, 0.25)
    open_loop = np.vstack([t.centerline_m, t.centerline_m[:1]])
    w = np.full(len(open_loop), 6.0)
    with pytest.raises(ModelError, match="open track's last point repeats its first"):
        band_of(Track("x", open_loop, centerline_m=open_loop, width_left_m=w, width_right_m=w, closed=False),
                1.0, 2.0, 0.25)


# --- the convex objectives ---------------------------------------------------------------------
@pytest.mark.parametrize("method", ["clarabel-direct", "clarabel"])
def test_minimum_curvature_of_an_annulus_is_its_outermost_admissible_circle(method):
    band = band_of(annulus(), 1.0, 2.0, 0.5)
    out = solve_line(band, "curvature", method)
    assert out.success
    assert np.allclose(out.offset_m, band.offset_lo_m, atol=1e-6)  # outward: n at its lower bound everywhere
    r = np.hypot(*band.points_m(out.offset_m).T)
    assert np.allclose(r, 60 + 4.5, atol=1e-4)
    # a closed curve inside a disc of radius R has ∫κ² ds ≥ 2π/R: the circle attains it
    assert out.extras["curvature_exact"] == pytest.approx(2 * math.pi / 64.5, rel=1e-5)
    it = iterated_curvature(band, method)
    assert it.success and np.allclose(it.offset_m, it.offset_m[0], atol=1e-5)


def test_the_bound_rows_hold_and_every_objective_on_a_straight_band_is_a_straight_line():
    x = np.linspace(0, 400, 81)
    xy = np.column_stack([x, np.zeros_like(x)])
    w_left, w_right = 4 + np.sin(x / 40), 4 + np.cos(x / 30)
    track = Track("straight", xy, centerline_m=xy, width_left_m=w_left, width_right_m=w_right, closed=False)
    band = band_of(track, 2.0, 2.0, 0.25)
    for objective in ("shortest", "curvature"):
        out = solve_line(band, objective)
        assert out.success
        n = out.offset_m
        assert np.all(n <= band.offset_hi_m + 1e-7) and np.all(n >= band.offset_lo_m - 1e-7)
        pts = band.points_m(n)
        # straight: every point on the chord between the ends
        d = pts[-1] - pts[0]
        dist = np.abs(d[0] * (pts[:, 1] - pts[0, 1]) - d[1] * (pts[:, 0] - pts[0, 0])) / np.hypot(*d)
        # both objectives are flat along every straight line in the band (length to second order in a
        # deviation δ, ~δ²/L; curvature exactly): the solvers' tolerances leave ~0.3 mm over 400 m
        assert np.max(dist) < 1e-3, objective
        assert np.max(np.abs(exact_geometry(band, n)[1])) < 1e-5, objective  # a 100 km radius at most


def test_shortest_path_is_the_exact_polyline_length_and_the_two_renderings_agree():
    band = band_of(wobbly(), 2.0, 2.0, 0.25)
    direct, via_cvxpy = (solve_line(band, "shortest", m) for m in ("clarabel-direct", "clarabel"))
    assert direct.success and via_cvxpy.success
    pts = band.points_m(direct.offset_m)
    length = float(np.sum(np.hypot(*np.diff(np.vstack([pts, pts[:1]]), axis=0).T)))
    assert direct.objective == pytest.approx(length, rel=1e-7)
    assert direct.objective == pytest.approx(via_cvxpy.objective, rel=1e-7)
    centre = float(np.sum(np.hypot(*np.diff(np.vstack([band.xy_m, band.xy_m[:1]]), axis=0).T)))
    assert direct.objective < centre
    curv = solve_line(band, "curvature")
    assert curv.objective < declare(band, "curvature").value(np.zeros(band.n))


# --- a line's lap ------------------------------------------------------------------------------
def test_concentric_circles_laps_match_the_closed_form():
    car = make_car(mass=1500.0, grip=1.2, downforce=1.0)
    band = band_of(annulus(points=2000), 1.0, 2.0, 0.5)
    for n in (band.offset_lo_m[0], 0.0, band.offset_hi_m[0]):
        radius = 60.0 - n
        points = band.points_m(np.full(band.n, n))
        proof = certified_lap(points, True, car, PLAIN, 0.5)
        assert proof.certified
        # the tolerance from the curve itself: the resampled spline's largest relative curvature
        # deviation from 1/r (T ∝ κ^(-1/2) at the limit, so half of it, doubled for safety)
        _, geometry = SplineLine.of(points, True).sample(len(proof.points_m))
        tol = float(np.max(np.abs(geometry.curvature_per_m * radius - 1))) + 1e-9
        expected = circle_lap_s(radius, car)
        assert abs(proof.lower_s / expected - 1) <= tol and abs(proof.upper_s / expected - 1) <= tol


def test_lap_sensitivities_match_finite_differences_of_the_certified_optimum():
    car, lap, band, n0 = wobbly_case()
    problem = offset_problem(band, n0, car, lap)
    result = solve(problem, "clarabel-direct", "time")
    dt_dd, dt_dk = lap_sensitivity(problem, result)

    def central_difference(field: str, index: int) -> float:
        """(T*(θ + δ) − T*(θ − δ)) / 2δ for one entry of a problem array, δ = 1e-4 of it."""
        from dataclasses import replace

        base = np.array(getattr(problem, field))
        step = 1e-4 * base[index]
        laps = []
        for sign in (1, -1):
            arr = base.copy()
            arr[index] += sign * step
            laps.append(solve(replace(problem, **{field: arr}), "clarabel-direct", "time").extras["proof"].upper)
        return (laps[0] - laps[1]) / (2 * step)

    # the data's own sensitivities: the heaviest-weighted segment and point, and a quiet segment
    for k in (int(np.argmax(np.abs(dt_dd))), 5):
        assert central_difference("segment_length_m", k) == pytest.approx(dt_dd[k], rel=2e-3, abs=1e-6)
    p = int(np.argmax(np.abs(dt_dk)))
    assert dt_dk[p] > 0 and central_difference("curvature_per_m", p) == pytest.approx(dt_dk[p], rel=2e-3)
    # through the geometry: ∂T/∂n along a smooth direction against the certified laps at n ± ε·direction
    grad = lap_gradient(band, n0, problem, result)
    s = band.step_m * np.arange(band.n)
    at = s[int(np.argmax(np.abs(grad)))]
    gap = np.minimum(np.abs(s - at), band.length_m - np.abs(s - at))
    direction = np.exp(-0.5 * (gap / 15.0) ** 2)  # a smooth 15 m bump where the lap is most sensitive
    eps = 1e-2
    laps = [_proof_of(offset_problem(band, n0 + sgn * eps * direction, car, lap), "clarabel-direct")[0].upper_s
            for sgn in (1, -1)]
    assert (laps[0] - laps[1]) / (2 * eps) == pytest.approx(grad @ direction, rel=1e-2)


def test_route_a_lowers_the_certified_lap_at_every_accepted_step():
    car, lap, band, start = wobbly_case()
    run = minimum_time(band, start, car, lap, max_steps=8)
    assert run.status in ("solved", "stopped")
    accepted = [h for h in run.history if h.get("accepted")]
    assert accepted
    best = run.history[0]
    for h in run.history[1:]:
        if h["accepted"]:
            assert h["lap_upper_s"] < best["lap_lower_s"]
            best = h
    assert np.all(run.offset_m <= band.offset_hi_m + 1e-9) and np.all(run.offset_m >= band.offset_lo_m - 1e-9)
    assert run.proof.upper_s < run.history[0]["lap_lower_s"]


def test_optimise_line_checks_the_resampled_curve_inside_the_band_and_certifies_its_lap():
    car = make_car()
    result = optimise_line(wobbly(), car, "curvature", spacing_m=3.0)
    assert result.success and result.lap.certified and result.band_excess_m <= 0
    assert result.lap.lower_s <= result.lap.dp_lap_s


# --- the command ---------------------------------------------------------------------------------
def _write_band(path, track: Track) -> None:
    rows = np.column_stack([track.centerline_m, track.width_right_m, track.width_left_m])
    (path / "tracks").mkdir(exist_ok=True)
    (path / "racelines").mkdir(exist_ok=True)
    np.savetxt(path / "tracks" / "Ring.csv", rows, delimiter=",", header="x_m,y_m,w_tr_right_m,w_tr_left_m")
    np.savetxt(path / "racelines" / "Ring.csv", track.centerline_m, delimiter=",", header="x_m,y_m")


def test_apexdp_line_writes_the_line_and_its_interval(tmp_path, capsys):
    _write_band(tmp_path, annulus())
    out = tmp_path / "line.csv"
    rc = main(["line", "--racetracks", str(tmp_path), "--track", "Ring", "--car", "Porsche", "--objective", "curvature",
               "--spacing-m", "2", "--out", str(out), "--json"])
    assert rc == 0
    rec = json.loads(capsys.readouterr().out)
    assert rec["lap"]["certified"] and rec["inside_band"]
    side = json.loads(out.with_suffix(".json").read_text())
    assert side["lap"]["lap_time_lower_s"] == rec["lap"]["lap_time_lower_s"]
    data = np.loadtxt(out, delimiter=",", comments="#")
    assert data.shape[1] == 4 and np.all(data[:, 3] > 0)


@pytest.mark.parametrize("margin, message", [("9", "narrower than the car"), ("-1", "--margin-m")])
def test_apexdp_line_bad_input_is_one_line_exit_2_nothing_written(tmp_path, capsys, margin, message):
    _write_band(tmp_path, annulus())
    out = tmp_path / "line.csv"
    try:
        rc = main(["line", "--racetracks", str(tmp_path), "--track", "Ring", "--car", "Porsche", "--margin-m", margin,
                   "--out", str(out)])
    except SystemExit as exc:  # a flag's value: the parser's one line and exit 2
        rc = exc.code
    err = capsys.readouterr().err
    assert rc == 2 and message in err and len(err.strip().splitlines()) == 1
    assert not out.exists() and not out.with_suffix(".json").exists()


def test_a_zero_width_in_the_file_names_the_file_and_line(tmp_path, capsys):
    t = annulus()
    w = np.array(t.width_left_m)
    w[4] = 0.0
    _write_band(tmp_path, Track("Ring", t.racing_line_m, centerline_m=t.centerline_m, width_left_m=w,
                                width_right_m=t.width_right_m, closed=True))
    rc = main(["line", "--racetracks", str(tmp_path), "--track", "Ring", "--car", "Porsche"])
    err = capsys.readouterr().err
    assert rc == 2 and "Ring.csv:6" in err and "w_tr_left_m" in err


def test_the_lines_study_writes_one_record_per_case_and_resumes(tmp_path, capsys):
    import sys

    from conftest import REPO
    sys.path.insert(0, str(REPO / "experiments"))
    import lines

    _write_band(tmp_path, wobbly())
    out = tmp_path / "run"
    argv = ["--racetracks", str(tmp_path), "--objective", "curvature", "--objective", "database",
            "--spacing-m", "4", "--out", str(out), "--jobs", "1", "--quiet"]
    assert lines.main(argv) == 0
    doc = json.loads((out / "lines.json").read_text())
    assert [r["objective"] for r in doc["rows"]] == ["curvature", "database"] and doc["complete"]
    assert all(r["lap_certified"] for r in doc["rows"])
    before = (out / "cases.jsonl").read_text()
    assert lines.main(["--resume", str(out), "--quiet"]) == 0
    assert (out / "cases.jsonl").read_text() == before  # nothing recomputed


def test_route_b_solves_and_route_a_from_its_line_finds_no_lower_certified_lap():
    car, lap, band, start = wobbly_case()
    nlp = minimum_time_nlp(band, start, car, lap)
    assert nlp.status == "solved" and nlp.solver_status == "Solve_Succeeded"
    assert np.all(nlp.offset_m <= band.offset_hi_m + 1e-9) and np.all(nlp.offset_m >= band.offset_lo_m - 1e-9)
    proof_b = _proof_of(offset_problem(band, nlp.offset_m, car, lap), "clarabel-direct")[0]
    proof_start = _proof_of(offset_problem(band, start, car, lap), "clarabel-direct")[0]
    assert proof_b.certified and proof_b.upper_s < proof_start.lower_s
    # IPOPT's own objective is the same lap as the certified one on its line, to its tolerance
    assert nlp.lap_time_s == pytest.approx(proof_b.upper_s, rel=1e-6)
    # the line is the control B-spline itself (its start fitted, not added: the start's grid-scale
    # kinks where it follows the band's bounds would stay in the line and its resampled curve)
    basis = control_basis(band)
    assert np.max(np.abs(basis @ basis_fit(basis, nlp.offset_m) - nlp.offset_m)) < 1e-6
    assert np.max(np.abs(basis @ basis_fit(basis, start) - start)) > 1e-4  # the start is not one (1e-3 off)
    check = minimum_time(band, nlp.offset_m, car, lap, max_steps=6)
    assert check.proof.upper_s >= proof_b.lower_s * (1 - 1e-4)


def test_the_time_objective_is_proven_faster_than_its_start_on_the_band_about_it():
    car, lap, _, _ = wobbly_case()
    result = optimise_line(wobbly(), car, "time", spacing_m=4.0, lap=lap, route="both")
    start = optimise_line(wobbly(), car, "curvature-iterated", spacing_m=4.0, lap=lap)
    assert result.success and result.lap.certified and result.band_excess_m <= 0
    assert result.lap.upper_s < start.lap.lower_s  # proven faster than the iterated minimum-curvature line
    routes = {r.get("route"): r for r in result.records}
    assert {"reference", "nlp on the proof's grid", "nlp", "sequential", "sequential from nlp", "choice"} <= set(routes)
    assert routes["reference"]["step_m"] == pytest.approx(2.0, rel=0.05)  # half the proof's 4 m
    assert 0 < routes["reference"]["largest_shift_m"] < 0.5  # the smoothed start, within the road
    assert "polyline laps: (a)" in result.message


def test_an_open_track_s_minimum_time_line_starts_and_ends_on_its_road_and_the_routes_agree(assets):
    # the seed's Highway Rise (open, one road width): the reference's ends lie on the start and finish
    # lines (the road's polygon runs on past them), and both routes end on one lap (2.1e-6 at 1 m)
    track, car = assets.track("Highway Rise"), assets.car("Ferrari").configure()
    result = optimise_line(track, car, "time", spacing_m=2.0, route="both")
    assert result.success and result.lap.certified and result.band_excess_m <= 0
    assert "(agree)" in result.message
    start = optimise_line(track, car, "curvature-iterated", spacing_m=2.0)
    assert result.lap.upper_s < start.lap.lower_s


def test_an_nlp_that_does_not_converge_is_reported_with_its_status_and_no_line():
    car, _, band, start = wobbly_case()
    out = minimum_time_nlp(band, start, car, LapModel(), max_iter=3)
    assert out.status != "solved" and out.solver_status == "Maximum_Iterations_Exceeded" and out.offset_m is None


def test_route_b_on_an_annulus_moves_from_the_outer_circle_to_the_inner_one_or_better():
    # plain §5 rows (no drag, power or combined grip): a circle at its limit speed takes T ∝ √r, so
    # the innermost admissible circle beats the outermost (the minimum-curvature line) by √(r_o/r_i)
    car = make_car(downforce=0.0)
    band = band_of(annulus(), 2.0, 2.0, 0.5)
    outer, inner = 60 + 4.5, 60 - 4.5
    nlp = minimum_time_nlp(band, band.offset_lo_m.copy(), car, PLAIN)
    assert nlp.status == "solved"
    proof = certified_lap(band.points_m(nlp.offset_m), True, car, PLAIN, 1.0)
    assert proof.certified
    # IPOPT's own lap is its polyline's certified lap: its rows are the speed problem's
    own = _proof_of(offset_problem(band, nlp.offset_m, car, PLAIN), "clarabel-direct")[0]
    assert nlp.lap_time_s == pytest.approx(own.upper_s, rel=1e-6)
    assert proof.upper_s < circle_lap_s(outer, car) * 0.99
    assert proof.lower_s <= circle_lap_s(inner, car) * (1 + 2e-3)


@pytest.mark.parametrize("defect, message", [("crossing", "normals cross"), ("repeated", "Ring.csv:")])
def test_crossing_normals_and_a_repeated_point_in_a_file_are_one_line_exit_2(tmp_path, capsys, defect, message):
    t = annulus(radius_m=4.5, half_width_m=6.0) if defect == "crossing" else annulus()
    xy = np.array(t.centerline_m)
    if defect == "repeated":
        xy[9] = xy[8]
    _write_band(tmp_path, Track("Ring", xy, centerline_m=xy, width_left_m=t.width_left_m,
                                width_right_m=t.width_right_m, closed=True))
    out = tmp_path / "line.csv"
    rc = main(["line", "--racetracks", str(tmp_path), "--track", "Ring", "--car", "Porsche", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and message in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_a_route_a_step_stays_in_the_band():
    car, lap, band, start = wobbly_case()
    problem = offset_problem(band, start, car, lap)
    grad = lap_gradient(band, start, problem, solve(problem, "clarabel-direct", "time"))
    basis = control_basis(band)
    curvature_basis = (linear_curvature(band)[0] @ basis).tocsr()
    step = solve_program(_step_program(band, basis, curvature_basis, start, 100 * grad, 1e-6))
    moved = start + basis @ step.offset_m
    assert np.all(moved <= band.offset_hi_m + 1e-6) and np.all(moved >= band.offset_lo_m - 1e-6)
    # a long step: the band, not the proximal term, stops it somewhere
    assert np.any(np.abs(moved - band.offset_hi_m) < 1e-6) or np.any(np.abs(moved - band.offset_lo_m) < 1e-6)
