"""The continuous limit: analytic lap times of the continuous model (derived in
apexdp_opt/references.py and here) against the certified discrete optimum (MODEL.md §7, §8) as the
spacing h goes to 0.

Continuous model on the §7 car (combined grip, downforce): the lateral limit L² = mu g /
(1/R - mu C/m); along a straight the tyre's longitudinal capacity is the friction ellipse with no
lateral demand, F <= m alpha (1 + w b) driving and m beta (1 + w b) braking, w = C/(m g), so that
without drag db/ds = 2 alpha (1 + w b) out of a corner and -2 beta (1 + w b) into the next; with
drag k v² and power P, m dv/dt = min(m alpha (1 + w v²), P/v) - k v². The observed orders are
asserted in stated bands; a sign error in the ellipse or a wrong load scaling moves the discrete
optimum by far more than the asserted errors (checked by applying each)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from apexdp_opt import Track, build_problem, load_assets, solve
from apexdp_opt.model import G_MPS2
from apexdp_opt.references import (lateral_limit_sq, orders, richardson, stadium_lap_s,
                                   stadium_points as stadium)


@pytest.fixture(scope="module")
def porsche():
    return load_assets().car("Porsche 911 GT3").configure("Slick", "RS")


def certified_time(problem) -> float:
    res = solve(problem, "clarabel-direct", "time")
    proof = res.extras["proof"]
    assert res.certified and proof.width_rel <= 1e-7, res.message
    return 0.5 * (proof.lower + proof.upper)


def test_circle_lap_converges_at_second_order_to_two_pi_r_over_l(porsche):
    """On a circle the car sits at L all the way: T = 2 pi R / L. Points on the circle give the
    exact curvature (circumscribed circle), so the discrete lap is n chords at L:
    T_h = 2 n R sin(pi/n) / L, a relative error of -pi²/(6 n²) + O(n^-4): order 2."""
    radius = 50.0
    exact = 2 * math.pi * radius / math.sqrt(lateral_limit_sq(porsche, radius))
    counts, times = [100, 200, 400], []
    for n in counts:
        theta = np.linspace(0, 2 * np.pi, n, endpoint=False)
        p = build_problem(porsche, Track("circle", radius * np.column_stack([np.cos(theta), np.sin(theta)]),
                                         closed=True), porsche.lap_options(combined_grip=True))
        times.append(certified_time(p))
        chords = 2 * n * radius * math.sin(math.pi / n) / math.sqrt(lateral_limit_sq(porsche, radius))
        assert times[-1] == pytest.approx(chords, rel=1e-7)
    errors = [(t - exact) / exact for t in times]
    assert all(e < 0 for e in errors)  # chords are shorter than the arc
    assert np.all((orders([1 / n for n in counts], errors) > 1.95) & (orders([1 / n for n in counts], errors) < 2.05))
    estimate, bar = richardson(times, 2.0, 2.0)
    assert abs(estimate - exact) <= bar


def test_straights_and_arcs_converge_at_first_order_to_the_closed_form(porsche):
    """The stadium (arcs of length 200 m, so that every curvature jump sits on a sample point):
    §7 checks the braking ellipse at a segment's exit and the driving ellipse at its entry, so the
    segment entering a saturated arc cannot brake and the one leaving it cannot drive: each jump
    costs about one segment, first order. Richardson at the observed order lands within its error
    estimate of the closed form."""
    straight, radius = 200.0, 200.0 / math.pi
    exact = stadium_lap_s(porsche, straight, radius)
    counts = [400, 800, 1600]
    spacings = [800.0 / n for n in counts]
    times = [certified_time(build_problem(porsche, Track("stadium", stadium(straight, radius, h), closed=True),
                                          porsche.lap_options(combined_grip=True))) for h in spacings]
    errors = [(t - exact) / exact for t in times]
    assert all(0 < e < 1e-3 for e in errors), errors  # the discrete lap is slower, and close
    observed = orders(spacings, errors)
    assert np.all((observed > 0.85) & (observed < 1.15)), observed
    estimate, bar = richardson(times, 2.0, float(observed[-1]))
    assert abs(estimate - exact) <= bar, (estimate, exact, bar)


def test_straight_with_drag_and_power_converges_to_the_integrated_lap(porsche):
    """1500 m of straight from 5 m/s with k = 0.4 kg/m and 300 kW: dv/ds = a(v)/v with
    m a = min(m alpha (1 + w v²), P/v) - k v², integrated to 1e-12 (scipy, DOP853); its terminal
    speed (P/k)^(1/3) = 90.9 m/s is approached, not reached, in 1500 m. First order (the driving
    ellipse and the power row are each evaluated at one end of the segment)."""
    power, drag, length, v0 = 300e3, 0.4, 1500.0, 5.0
    m, alpha = porsche.mass_kg, porsche.accel_mps2
    w = porsche.downforce_coeff_kg_per_m / (m * G_MPS2)

    def rhs(_s: float, y: np.ndarray) -> list[float]:
        v = y[0]
        accel = min(alpha * (1 + w * v * v), power / (m * v)) - drag * v * v / m
        return [accel / v, 1 / v]

    sol = solve_ivp(rhs, (0.0, length), [v0, 0.0], method="DOP853", rtol=1e-12, atol=1e-12)
    exact, end_speed = float(sol.y[1, -1]), float(sol.y[0, -1])
    assert end_speed < (power / drag) ** (1 / 3)
    counts = [751, 1501, 3001]
    spacings = [length / (n - 1) for n in counts]
    times, ends = [], []
    for n in counts:
        xy = np.column_stack([np.linspace(0.0, length, n), np.zeros(n)])
        p = build_problem(porsche, Track("straight", xy), porsche.lap_options(
            combined_grip=True, drag_coeff_kg_per_m=drag, power_w=power, start="exactly", initial_speed_mps=v0))
        times.append(certified_time(p))
        ends.append(float(solve(p, "dp", "time").speed_mps[-1]))
    errors = [(t - exact) / exact for t in times]
    assert all(0 < e < 3e-4 for e in errors), errors
    observed = orders(spacings, errors)
    assert np.all((observed > 0.85) & (observed < 1.15)), observed
    estimate, bar = richardson(times, 2.0, float(observed[-1]))
    assert abs(estimate - exact) <= bar, (estimate, exact, bar)
    assert abs(ends[-1] - end_speed) < 1e-3 * end_speed


def test_seed_model_maximum_safe_speed_converges_to_braking_into_the_arc(porsche):
    """MODEL.md §5 (no extensions): 100 m of straight into a semicircle of radius 20 m, P_max.
    Continuously v0² = L² + 2 beta D. Discretely the junction point sees a circumscribed circle
    through a straight neighbour, so the first point at 1/R is one segment further: v0² = L² +
    2 beta (D + chord), an error linear in h."""
    straight, radius = 100.0, 20.0
    l2, beta = lateral_limit_sq(porsche, radius), porsche.braking_decel_mps2
    exact = math.sqrt(l2 + 2 * beta * straight)
    spacings, speeds = [2.0, 1.0, 0.5], []
    for h in spacings:
        line = np.column_stack([np.arange(0.0, straight, h), np.full(int(round(straight / h)), -radius)])
        angles = np.arange(0.0, math.pi, h / radius) - math.pi / 2
        arc = np.column_stack([straight + radius * np.cos(angles), radius * np.sin(angles)])
        p = build_problem(porsche, Track("hairpin", np.vstack([line, arc])))
        res = solve(p, "clarabel-direct", "max")
        assert res.certified, res.message
        speeds.append(res.extras["proof"].upper)
        chord = 2 * radius * math.sin(h / (2 * radius))
        assert speeds[-1] == pytest.approx(math.sqrt(l2 + 2 * beta * (straight + chord)), rel=1e-8)
    errors = [(v - exact) / exact for v in speeds]
    observed = orders(spacings, errors)
    assert np.all((observed > 0.95) & (observed < 1.05)), observed


def test_the_limit_study_makes_no_estimate_on_the_stadium_given_as_points(porsche):
    """experiments/limit.py on a bare line (the stadium sampled every 0.5 m, resampled through its
    periodic spline at 2, 1, 0.5 m). The spline's curvature rings beside each junction, 13 % over 1/R
    at the odd knots next to it (docs/limit.md); every resampling carries the spline's own curvature,
    so the laps at 2 and 1 m (samples on every 4th and 2nd knot) miss the peaks and the lap at 0.5 m
    (on every knot) meets them: measured +8.6e-3, -6.9e-3, +0.50 s from the exact curve's closed
    form. The differences grow, and the study gives no estimate rather than one beside the truth.
    Its reference, the spline's continuous optimum (seconds since it is compiled), is what the rows
    converge to; the case says it claims nothing for the curve the points came from (its four jumps)."""
    import sys

    from conftest import REPO

    sys.path.insert(0, str(REPO / "experiments"))
    import limit

    straight, radius = 200.0, 200.0 / math.pi
    line = Track("stadium", stadium(straight, radius, 0.5), closed=True)
    case = limit.limit_case(porsche, porsche.lap_options(combined_grip=True), line, [2.0, 1.0, 0.5])
    exact = stadium_lap_s(porsche, straight, radius)
    assert case["continuous_status"] == "solved" and len(case["curvature_jumps"]) == 4
    assert "not the lap of the line the points came from" in case["claims"]
    assert all(r["certified"] for r in case["rows"])
    above = [t - exact for t in case["lap_times_s"]]
    assert abs(above[0]) < 0.02 and abs(above[1]) < 0.02 and above[2] > 0.4, above
    assert case["richardson_order"] is None and case["richardson_estimate_s"] is None


def test_the_both_ends_variant_mirrors_each_ellipse_row_to_the_other_end(porsche):
    """experiments/variant.py's both-ends rows: §7's rows kept, each ellipse row repeated with its
    b entries at the segment's other end (braking also at the entry i, driving at the exit j), so
    its lap is no faster than §7's, and slower on the stadium where braking ends in the arcs."""
    import sys

    from conftest import REPO

    sys.path.insert(0, str(REPO / "experiments"))
    import variant

    from apexdp_opt.formulations.conic import build

    straight, radius = 200.0, 200.0 / math.pi
    p = build_problem(porsche, Track("stadium", stadium(straight, radius, 4.0), closed=True),
                      porsche.lap_options(combined_grip=True))
    conic = build(p, "time")
    a, h, cones = variant.both_ends(p, conic)
    m = len(p.segment_length_m)
    assert a.shape[0] == conic.a.shape[0] + 6 * m and len(cones) == len(conic.cones) + 2 * m
    assert (a[: conic.a.shape[0]] != conic.a).nnz == 0 and np.array_equal(h[: len(conic.h)], conic.h)
    extra = a[conic.a.shape[0]:].tocsr()
    sq = conic.unit_mps ** 2
    k = m // 3
    brake_load, brake_lateral = extra[3 * k, : p.n].toarray().ravel(), extra[3 * k + 2, : p.n].toarray().ravel()
    i = p.seg_from[k]
    assert np.flatnonzero(brake_load).tolist() == [i] and np.flatnonzero(brake_lateral).tolist() == [i]
    assert brake_lateral[i] == pytest.approx(-p.curvature_per_m[i] * sq / p.lateral_rhs_mps2, rel=1e-15)
    drive_lateral = extra[3 * (m + k) + 2, : p.n].toarray().ravel()
    assert np.flatnonzero(drive_lateral).tolist() == [p.seg_to[k]]
    seven, both = variant.lap_time(p, "§7"), variant.lap_time(p, "both-ends")
    assert both[0] > seven[0] * (1 + 1e-7), (seven, both)


def test_the_variant_study_on_a_line_reports_each_variants_error_against_the_continuous_optimum():
    """experiments/variant.py's per-circuit case on a smooth closed line (its spline resampled at 4,
    2, 1 m): every variant's lap minus the continuous optimum of the same spline, relative, as
    its own Clarabel solve gives it; §7 above it at first order, the mean-ellipse variant below it
    (the finding on the 20 circuits, docs/limit.md)."""
    import sys

    from conftest import REPO

    sys.path.insert(0, str(REPO / "experiments"))
    import variant

    from apexdp_opt.continuous import ContinuousModel, continuous_optimum, spline_curve
    from apexdp_opt.model import resampled
    from test_continuous_optimum import CAR, LAP, _smooth_closed_line

    xy = _smooth_closed_line(5.0)
    ref = continuous_optimum(spline_curve(xy, closed=True), ContinuousModel.of(CAR, LAP)).lap_time_s
    track = Track("smooth", xy, closed=True)
    case = variant.variant_case(CAR, LAP, track, [4.0, 2.0, 1.0], ref)
    assert case["continuous_lap_s"] == ref and len(case["rows"]) == 3 * len(variant.VARIANTS)
    row = next(r for r in case["rows"] if r["variant"] == "both-ends" and r["spacing_m"] == 2.0)
    length = float(np.sum(np.hypot(*np.diff(np.vstack([xy, xy[:1]]), axis=0).T)))
    p = build_problem(CAR, resampled(track, int(round(length / 2.0))), LAP)
    assert row["points"] == p.n and row["rel_error"] == pytest.approx((variant.lap_time(p, "both-ends")[0] - ref) / ref,
                                                                      rel=1e-12)
    seven = [r["rel_error"] for r in case["rows"] if r["variant"] == "§7"]
    mean = [r["rel_error"] for r in case["rows"] if r["variant"] == "mean-ellipse"]
    assert all(e > 0 for e in seven) and all(e < 0 for e in mean)
    assert all(0.8 < o < 1.2 for o in case["orders[§7]"])
