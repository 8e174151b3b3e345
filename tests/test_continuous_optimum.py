"""The continuous optimum (apexdp_opt/continuous.py, MODEL.md §10) against answers derived another
way: closed forms (the circle, its steady state under drag and power, the exact-arc stadium), a
time-domain integration of the straight, an independent clipped forward-backward that rides the
limit curve where no tyre force is left, and §7's certified optima converging to it."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from apexdp_opt import SpeedOptions, Track, build_problem, solve
from apexdp_opt.cli import main
from apexdp_opt.errors import ModelError
from apexdp_opt.continuous import ContinuousModel, Curve, continuous_optimum, curvature_curve, line_optimum, spline_curve
from apexdp_opt.model import G_MPS2, resampled
from apexdp_opt.references import orders, stadium_lap_s
from conftest import car

CAR = car(mass=1500.0, grip=1.2, beta=13.0, alpha=8.0, downforce=1.0)
LAP = SpeedOptions(accel_limited=True, combined_grip=True, drag_coeff_kg_per_m=0.4, power_w=300e3)


def _circle(radius: float):
    return curvature_curve(lambda s: np.full(np.shape(s), 1 / radius), 2 * math.pi * radius, closed=True)


def test_the_circle_without_drag_is_at_its_lateral_limit():
    radius = 60.0
    res = continuous_optimum(_circle(radius), ContinuousModel.of(CAR, SpeedOptions(accel_limited=True, combined_grip=True)))
    m, mu, c = CAR.mass_kg, CAR.tire_grip_total, CAR.downforce_coeff_kg_per_m
    exact = 2 * math.pi * radius / math.sqrt(mu * G_MPS2 / (1 / radius - mu * c / m))
    assert res.status == "solved"
    assert res.lap_time_s == pytest.approx(exact, rel=1e-13)


def test_the_circle_with_drag_and_power_runs_at_its_steady_state():
    """On the limit no force is left against drag: the car settles where the ellipse's (or the
    power's) driving force equals drag, k_d b = min(m α room(b), P / √b), below L: no switching point."""
    radius = 60.0
    res = continuous_optimum(_circle(radius), ContinuousModel.of(CAR, LAP))
    m, mu, c, a, kd, p = CAR.mass_kg, CAR.tire_grip_total, CAR.downforce_coeff_kg_per_m, CAR.accel_mps2, 0.4, 300e3

    def excess(b: float) -> float:
        n, y = m * G_MPS2 + c * b, m * b / radius / mu
        return min(m * a * math.sqrt(max(n * n - y * y, 0.0)) / (m * G_MPS2), p / math.sqrt(b)) - kd * b

    exact = 2 * math.pi * radius / math.sqrt(brentq(excess, 1.0, 5000.0, xtol=1e-14, rtol=1e-15))
    assert res.status == "solved" and res.switching_points == []
    assert res.lap_time_s == pytest.approx(exact, rel=1e-10)
    assert abs(res.lap_time_s - exact) <= res.lap_time_error_s  # the error bar holds the truth


def _stadium(straight: float, radius: float, stated_breaks: bool = True):
    per = 2 * straight + 2 * math.pi * radius
    arc_ends = [straight, straight + math.pi * radius, 2 * straight + math.pi * radius]

    def kappa(s):
        s = np.asarray(s)
        return np.where(((s > arc_ends[0]) & (s < arc_ends[1])) | (s > arc_ends[2]), 1 / radius, 0.0)

    return curvature_curve(kappa, per, closed=True, breaks=arc_ends if stated_breaks else None, name="stadium")


@pytest.mark.parametrize("straight, radius", [(200.0, 60.0), (500.0, 25.0)])
def test_the_exact_arc_stadium_matches_its_closed_form(straight, radius):
    res = continuous_optimum(_stadium(straight, radius), ContinuousModel.of(CAR, SpeedOptions(accel_limited=True,
                                                                                               combined_grip=True)))
    exact = stadium_lap_s(CAR, straight, radius)
    assert res.status == "solved"
    assert abs(res.lap_time_s - exact) <= 1e-9 * exact
    assert abs(res.lap_time_s - exact) <= res.lap_time_error_s + 1e-13 * exact
    # both arcs' ends are switching points: braking into each arc, driving out of it
    assert len(res.switching_points) == 4


def test_the_straight_with_drag_and_power_matches_a_time_domain_integration():
    """An open straight from 10 m/s: m dv/dt = min(m α (1 + w v²), P / v) - k_d v², integrated in time
    by Radau to the line's end (no braking: the end is free, the cap 300 m/s never reached)."""
    length = 2000.0
    curve = curvature_curve(lambda s: np.zeros(np.shape(s)), length, closed=False)
    opts = SpeedOptions(accel_limited=True, combined_grip=True, drag_coeff_kg_per_m=0.4, power_w=300e3,
                        start="exactly", initial_speed_mps=10.0)
    res = continuous_optimum(curve, ContinuousModel.of(CAR, opts), "exactly", 10.0)
    m, c, a, kd, p = CAR.mass_kg, CAR.downforce_coeff_kg_per_m, CAR.accel_mps2, 0.4, 300e3

    def rhs(_t, y):
        v = y[1]
        force = min(m * a * (1 + c * v * v / (m * G_MPS2)), p / v) - kd * v * v
        return [v, force / m]

    def end(_t, y):
        return y[0] - length
    end.terminal = True
    ref = solve_ivp(rhs, (0.0, 1e3), [0.0, 10.0], method="Radau", rtol=1e-13, atol=1e-12, events=end)
    exact = float(ref.t_events[0][0])
    assert res.status == "solved"
    assert res.lap_time_s == pytest.approx(exact, rel=1e-9)


def _corner_curve():
    """An open line: straight, one long smooth corner (Gaussian curvature bump, apex at 600 m), straight;
    its tangent point (L' = -2 k_d L / m) lies about k_d w² / m = 6 m before the apex."""
    apex, width, k_max = 600.0, 150.0, 1 / 50.0

    def kappa(s):
        return k_max * np.exp(-((np.asarray(s) - apex) / width) ** 2)

    def dkappa(s):
        x = (np.asarray(s) - apex) / width
        return -2 * x / width * k_max * np.exp(-x * x)

    return curvature_curve(kappa, 1200.0, closed=False, dkappa=dkappa, name="corner"), kappa, apex


def test_the_switching_point_rule_is_feasible_where_the_clipped_passes_are_not():
    """With drag the profile may touch L only where L' = -2 k_d L / m, just before the apex. An
    independent clipped forward-backward (RK4, 1 cm steps, each pass clipped to L) rides L from there
    to the apex, where holding L needs a driving force the saturated tyre does not have; the
    switching-point construction stays below L there and keeps every tyre force inside its ellipse."""
    curve, kappa, apex = _corner_curve()
    opts = SpeedOptions(accel_limited=True, combined_grip=True, drag_coeff_kg_per_m=0.4)
    model = ContinuousModel.of(CAR, opts)
    res = continuous_optimum(curve, model)
    assert res.status == "solved"
    m, mu, c, a, beta, kd = (CAR.mass_kg, CAR.tire_grip_total, CAR.downforce_coeff_kg_per_m, CAR.accel_mps2,
                             CAR.braking_decel_mps2, 0.4)
    h = 0.01
    s = np.arange(0.0, 1200.0 + h / 2, h)
    coeff = kappa(s) - mu * c / m
    cap = 300.0 ** 2
    big_l = np.minimum(np.where(coeff > 1e-9, mu * G_MPS2 / np.where(coeff > 1e-9, coeff, 1.0), cap), cap)

    def room(si, b):  # sqrt(N² - Y²) / (m g), the ellipse's longitudinal share
        n, y = m * G_MPS2 + c * b, m * float(kappa(si)) * b / mu
        return math.sqrt(max(n * n - y * y, 0.0)) / (m * G_MPS2)

    def slope(si, b, sign):
        return 2 / m * (sign * m * (a if sign > 0 else beta) * room(si, b) - kd * b)

    naive_back = np.empty_like(s)
    naive_back[-1] = big_l[-1]
    for i in range(len(s) - 1, 0, -1):  # backward, clipped
        b, x = naive_back[i], s[i]
        k1 = slope(x, b, -1)
        k2 = slope(x - h / 2, b - h / 2 * k1, -1)
        k3 = slope(x - h / 2, b - h / 2 * k2, -1)
        k4 = slope(x - h, b - h * k3, -1)
        naive_back[i - 1] = min(big_l[i - 1], b - h / 6 * (k1 + 2 * k2 + 2 * k3 + k4))
    (switch,) = [p["s_m"] for p in res.switching_points if abs(p["s_m"] - apex) < 50]
    assert switch < apex - 1.0  # before the apex, not at it
    between = (s > switch + 1.0) & (s < apex - 1.0)
    ours = res.squared_speed_at(s[between])
    # the clipped pass rides L there ...
    np.testing.assert_allclose(naive_back[between], big_l[between], rtol=1e-12)
    # ... which needs F = (m/2) L' + k_d L > 0 of a tyre with no longitudinal room left
    need = m / 2 * np.gradient(big_l, h)[between] + kd * big_l[between]
    assert np.min(need) > 0 and np.max(need) > 10.0  # newtons
    # ours stays below L and every force lies in its ellipse (central differences, every metre)
    assert np.all(ours < big_l[between] * (1 - 1e-9))
    fine = s[(s > 5) & (s < 1195)][::100]
    step = 1e-5  # b* is accurate to ~1e-12 relative: slopes to ~3e-5, forces to ~0.03 N
    b_fine = res.squared_speed_at(np.concatenate([fine - step, fine, fine + step]))
    before, here, after = b_fine[:len(fine)], b_fine[len(fine):2 * len(fine)], b_fine[2 * len(fine):]
    force = m / 2 * (after - before) / (2 * step) + kd * here
    share = np.array([room(x, b) for x, b in zip(fine, here, strict=True)])
    assert np.all(force <= m * a * share + 0.1)
    assert np.all(-force <= m * beta * share + 0.1)
    assert np.max(force / (m * a * share)) > 0.999 and np.max(-force / (m * beta * share)) > 0.999  # both used


def _smooth_closed_line(spacing: float) -> np.ndarray:
    """A smooth closed line r(θ) = 150 (1 + 0.35 cos 2θ + 0.1 sin 3θ), points about `spacing` apart."""
    theta = np.linspace(0.0, 2 * np.pi, 200001)
    r = 150 * (1 + 0.35 * np.cos(2 * theta) + 0.1 * np.sin(3 * theta))
    xy = np.column_stack([r * np.cos(theta), r * np.sin(theta)])
    length = float(np.sum(np.hypot(*np.diff(xy, axis=0).T)))
    n = int(round(length / spacing))
    t = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    r = 150 * (1 + 0.35 * np.cos(2 * t) + 0.1 * np.sin(3 * t))
    return np.column_stack([r * np.cos(t), r * np.sin(t)])


def test_section_7_converges_to_it_at_first_order():
    """§7's certified optimum on the line's spline resampled at 1, 0.5, 0.25 m (the line given every
    5 m, so its spline is the one curve both see): above the continuous optimum, its error halving
    with the spacing. Measured with the spline's own geometry at every spacing: errors 2.35e-2,
    1.15e-2, 5.89e-3 s, orders 1.03, 0.96 (at 4 and 2 m 0.97, 0.89; with the three-point geometry of
    the samples it was 2.17e-2, 1.12e-2, 5.63e-3 s)."""
    xy = _smooth_closed_line(5.0)
    ref = continuous_optimum(spline_curve(xy, closed=True), ContinuousModel.of(CAR, LAP))
    # its two tolerances agree to 6.7e-11 s (4.3e-10 with DOP853's own first step off the switching points)
    assert ref.status == "solved" and ref.lap_time_error_s < 2e-10
    track = Track("smooth", xy, closed=True)
    spacings, errors = [1.0, 0.5, 0.25], []
    for h in spacings:
        p = build_problem(CAR, resampled(track, int(round(ref.length_m / h))), LAP)
        res = solve(p, "structured", "time")
        assert res.certified, res.message
        errors.append(res.extras["proof"].lower - ref.lap_time_s)
    assert all(e > 0 for e in errors)
    p_obs = orders(spacings, errors)
    assert np.all((p_obs > 0.9) & (p_obs < 1.1)), p_obs


def test_the_cli_reports_it_and_refuses_a_resampling(tmp_path, capsys):
    xy = _smooth_closed_line(2.0)
    line = tmp_path / "line.txt"
    np.savetxt(line, xy)
    args = ["continuous", "--racing-line", str(line), "--closed", "--car", "BMW", "--accel-limited",
            "--combined-grip", "--drag-coeff", "0.4", "--power-kw", "300"]
    assert main(args + ["--json"]) == 0
    rec = json.loads(capsys.readouterr().out)
    assert rec["status"] == "solved" and rec["closed"] and rec["lap_time_s"] > 0
    # the bar: the construction's (two tolerances, < 1e-7) plus the interpolation of points 2 m apart
    assert 0 < rec["interpolation_error_s"] < rec["lap_time_error_s"] < 1e-3 and rec["switching_points"]
    assert rec["lap_time_error_s"] - rec["interpolation_error_s"] < 1e-7
    assert main(args + ["--resample", "1000"]) == 2
    err = capsys.readouterr().err
    assert "--resample" in err and len(err.strip().splitlines()) == 1


def test_a_lap_at_top_speed_throughout_is_its_periodic_orbit():
    """A wide oval (R = 600 m) whose arcs' limit (v = 116.5 m/s) lies above the car's top speed: the
    arcs' starts are candidates where b* never touches L, their arcs run a lap still above the
    orbit (IMS at 300 kW: 3.5 % high, 0.97 s too fast before the orbit was always taken); b* is the
    steady state P / v = k_d v², v = (P / k_d)^(1/3) everywhere."""
    straight, radius = 500.0, 600.0
    res = continuous_optimum(_stadium(straight, radius), ContinuousModel.of(CAR, LAP))
    exact = (2 * straight + 2 * math.pi * radius) / (300e3 / 0.4) ** (1 / 3)
    assert res.status == "solved" and res.switching_points == [] and res.arcs > 1
    assert res.lap_time_s == pytest.approx(exact, rel=1e-10)
    assert abs(res.lap_time_s - exact) <= res.lap_time_error_s


def test_a_start_at_rest_matches_its_closed_form():
    """An open straight from rest, no drag: db/ds = 2 α (1 + w b), so b = (e^{k s} - 1) / w (k = 2 α w)
    and T = (2 √w / k) arctan √(e^{k L} - 1). The integrand 1/√b is singular at s = 0: the part that
    starts at rest is integrated in τ, s = L τ² (5.3e-10 s off, 90 of its bars, without)."""
    length = 500.0
    curve = curvature_curve(lambda s: np.zeros(np.shape(s)), length, closed=False)
    opts = SpeedOptions(accel_limited=True, combined_grip=True, start="exactly", initial_speed_mps=0.0)
    res = continuous_optimum(curve, ContinuousModel.of(CAR, opts), "exactly", 0.0)
    w = CAR.downforce_coeff_kg_per_m / (CAR.mass_kg * G_MPS2)
    k = 2 * CAR.accel_mps2 * w
    exact = 2 * math.sqrt(w) / k * math.atan(math.sqrt(math.exp(k * length) - 1))
    assert res.status == "solved"
    assert abs(res.lap_time_s - exact) <= max(res.lap_time_error_s, 1e-14 * exact)
    assert res.lap_time_s == pytest.approx(exact, rel=1e-12)


def test_an_exact_start_the_car_cannot_brake_from_is_infeasible():
    """No downforce, β = 13 m/s²: from v0 the car reaches the corner (L ≈ 24 m/s, 600 m on) only if
    v0² <= L² + 2 β 600 (about 127 m/s). 150 m/s: infeasible, no lap time; 100 m/s: solved."""
    curve, _, _ = _corner_curve()
    flat = car(mass=1500.0, grip=1.2, beta=13.0, alpha=8.0, downforce=0.0)
    for v0, status in ((150.0, "infeasible"), (100.0, "solved")):
        opts = SpeedOptions(accel_limited=True, combined_grip=True, start="exactly", initial_speed_mps=v0)
        res = continuous_optimum(curve, ContinuousModel.of(flat, opts), "exactly", v0)
        assert res.status == status, res.message
        assert math.isfinite(res.lap_time_s) == (status == "solved")


def test_a_car_that_cannot_drive_off_from_rest_is_stalled():
    """α = 0 with acceleration limits, an exact start at rest: the driving arc stays at b = 0."""
    curve = curvature_curve(lambda s: np.zeros(np.shape(s)), 300.0, closed=False)
    stuck = car(mass=1500.0, grip=1.2, beta=13.0, alpha=0.0, downforce=1.0)
    opts = SpeedOptions(accel_limited=True, start="exactly", initial_speed_mps=0.0)
    res = continuous_optimum(curve, ContinuousModel.of(stuck, opts), "exactly", 0.0)
    assert res.status == "stalled" and not math.isfinite(res.lap_time_s)


def test_a_failed_integration_is_reported_not_passed_off():
    """An arc whose integration fails leaves its bound out: the result must say so. An open straight
    from exactly 10 m/s with a driving limit of NaN: the start's driving arc has a NaN error
    estimate, its steps rejected until they fall below 10 ulp of s (the braking arc from the free
    end still integrates). A tolerance below rounding is refused."""
    from dataclasses import replace

    curve = curvature_curve(lambda s: np.zeros(np.shape(s)), 300.0, closed=False)
    model = ContinuousModel.of(CAR, SpeedOptions(accel_limited=True, combined_grip=True))
    res = continuous_optimum(curve, replace(model, accel_mps2=math.nan), "exactly", 10.0)
    assert res.status == "inaccurate" and "1 arc integration(s) failed" in res.message
    assert res.lap_time_error_s == math.inf
    assert continuous_optimum(curve, model, "exactly", 10.0).status == "solved"
    with pytest.raises(ModelError, match="tolerances must lie in"):
        continuous_optimum(curve, model, tolerances=(1e-10, 1e-19))


def test_the_limit_study_measures_against_the_continuous_optimum():
    """experiments/limit.py's case on a smooth line: its reference is the continuous optimum of the
    same spline, each row's distance the certified midpoint (and the DP's lap) minus it, the orders
    those distances' (first order here), the Richardson bar checked against it."""
    import sys

    from conftest import REPO

    sys.path.insert(0, str(REPO / "experiments"))
    import limit

    xy = _smooth_closed_line(5.0)
    case = limit.limit_case(CAR, LAP, Track("smooth", xy, closed=True), [1.0, 0.5, 0.25], "structured",
                            dp_points=(20_000, 40_000))
    exact = continuous_optimum(spline_curve(xy, closed=True), ContinuousModel.of(CAR, LAP)).lap_time_s
    assert case["continuous_lap_s"] == exact
    # --dp-points: the DP alone on the spline at those counts, its distance first order (h halves)
    far, near = case["dp_rows"]
    for row in case["dp_rows"]:
        dp = solve(build_problem(CAR, resampled(Track("smooth", xy, closed=True), row["points"]), LAP), "dp", "time")
        assert row["dp_minus_continuous_s"] == pytest.approx(dp.lap_time_s - exact, abs=1e-12)
    assert 1.8 < far["dp_minus_continuous_s"] / near["dp_minus_continuous_s"] < 2.2
    for row in case["rows"]:
        mid = 0.5 * (row["lap_time_lower_s"] + row["lap_time_upper_s"])
        assert row["opt_minus_continuous_s"] == pytest.approx(mid - exact, abs=1e-12)
        assert row["dp_minus_continuous_s"] == pytest.approx(row["dp_lap_s"] - exact, abs=1e-12)
        assert row["opt_minus_continuous_s"] > 0
    assert all(0.9 < p < 1.1 for p in case["orders_vs_continuous"])
    holds = abs(case["richardson_estimate_s"] - exact) <= case["richardson_error_s"]
    assert case["richardson_bar_holds"] == bool(holds)


def test_the_dp_on_a_resampled_circle_keeps_first_order_to_10_7_points():
    """Issue 27 item 6: a circle of 12 points (R = 100 m, centred 1 km out: an ulp of its coordinates
    is 1.1e-13 m), its spline resampled to 10^5, 10^6, 10^7 points. With the spline's own curvature
    and arc lengths the DP's lap approaches the spline's continuous optimum at first order all the
    way (measured +2.56e-6, +2.48e-7, +2.45e-8 s); the three-point circles through the same samples
    carry the rounding over h² and get worse (-2.1e-6, +9.4e-5, +5.0e-2 s)."""
    theta = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    xy = 1000 + 100 * np.column_stack([np.cos(theta), np.sin(theta)])
    ref = continuous_optimum(spline_curve(xy, closed=True), ContinuousModel.of(CAR, LAP))
    assert ref.status == "solved" and ref.lap_time_error_s < 1e-10
    track = Track("circle", xy, closed=True)
    errors, three_point = [], []
    for n in (10 ** 5, 10 ** 6, 10 ** 7):
        line = resampled(track, n)
        errors.append(solve(build_problem(CAR, line, LAP), "dp", "time").lap_time_s - ref.lap_time_s)
        if n > 10 ** 5:
            given = Track("circle", line.racing_line_m, closed=True)
            three_point.append(solve(build_problem(CAR, given, LAP), "dp", "time").lap_time_s - ref.lap_time_s)
        del line
    assert all(e > 0 for e in errors), errors
    assert 8 < errors[0] / errors[1] < 12 and 8 < errors[1] / errors[2] < 12, errors
    assert abs(three_point[1]) > 100 * abs(three_point[0]) > 100 * errors[1], three_point


@pytest.mark.parametrize("options", [SpeedOptions(accel_limited=True, combined_grip=True), LAP], ids=["no drag", "lap"])
def test_a_smooth_apex_inside_a_piece_is_a_switching_point(options):
    """A closed curve with one sharp smooth corner inside a piece (no break there): κ(s) = κ0 (1 +
    3 exp(-((s - s0)/w)²)), w = 2 m. Without drag the car must pass the apex at exactly L there
    (its analytic value), a switching point found by the sign change of L' inside the piece;
    placing a break at the apex instead finds it by the one-sided rule at breaks, another code
    path, and the laps agree (measured 7e-14). Missed before: without drag both conditions are
    ±L'/|L'|, one of them -1 at any root short of L' = 0 exactly, and this lap came out 18.973 s
    against 20.613 (8 % fast; red with the check at the root alone)."""
    length, k0, s0, w = 1000.0, 1 / 200, 733.3, 2.0

    def kappa(s):
        return k0 * (1 + 3 * np.exp(-(((s - s0) / w) ** 2)))

    def dkappa(s):
        return k0 * 3 * np.exp(-(((s - s0) / w) ** 2)) * (-2 * (s - s0) / w**2)

    model = ContinuousModel.of(CAR, options)
    # pieces of 5 m round the corner (the candidate search samples them every 0.31 m: w = 2 m is
    # resolved; over coarser pieces a corner this narrow falls between the samples)
    grid = np.array([100.0, 600.0, *np.arange(715.0, 755.0, 5.0)])
    inside = continuous_optimum(curvature_curve(kappa, length, True, breaks=grid, dkappa=dkappa), model)
    at_break = continuous_optimum(curvature_curve(kappa, length, True, breaks=np.sort(np.append(grid, s0)),
                                                  dkappa=dkappa), model)
    assert inside.status == at_break.status == "solved"
    assert inside.lap_time_s == pytest.approx(at_break.lap_time_s, rel=1e-10)
    if options.drag_coeff_kg_per_m == 0:
        m, mu, c = CAR.mass_kg, CAR.tire_grip_total, CAR.downforce_coeff_kg_per_m
        apex = math.sqrt(mu * G_MPS2 / (4 * k0 - mu * c / m))
        touch = [p for p in inside.switching_points if abs(p["s_m"] - s0) < 1e-6]
        assert touch and touch[0]["speed_mps"] == pytest.approx(apex, rel=1e-12)


def _analytic_line(theta_pieces: int = 96) -> Curve:
    """r(θ) = 120 (1 + 0.25 cos 3θ + 0.08 sin 2θ) as an exact Curve in u = θ: σ, κ and dκ/dθ from
    the polar derivatives (the test's own formulas, not the spline's)."""
    a, b = 0.25, 0.08

    def evaluate(_k: int, u: np.ndarray):
        t = np.asarray(u, dtype=float)
        r = 120 * (1 + a * np.cos(3 * t) + b * np.sin(2 * t))
        r1 = 120 * (-3 * a * np.sin(3 * t) + 2 * b * np.cos(2 * t))
        r2 = 120 * (-9 * a * np.cos(3 * t) - 4 * b * np.sin(2 * t))
        r3 = 120 * (27 * a * np.sin(3 * t) - 8 * b * np.cos(2 * t))
        c, s = np.cos(t), np.sin(t)
        x1, y1 = r1 * c - r * s, r1 * s + r * c
        x2, y2 = r2 * c - 2 * r1 * s - r * c, r2 * s + 2 * r1 * c - r * s
        x3, y3 = r3 * c - 3 * r2 * s - 3 * r1 * c + r * s, r3 * s + 3 * r2 * c - 3 * r1 * s - r * c
        sigma = np.hypot(x1, y1)
        cross = x1 * y2 - y1 * x2
        dk = (x1 * y3 - y1 * x3) / sigma**3 - 3 * cross * (x1 * x2 + y1 * y2) / sigma**5
        return sigma, np.abs(cross) / sigma**3, np.sign(cross) * dk

    return Curve("analytic", np.linspace(0.0, 2 * np.pi, theta_pieces + 1), True, evaluate)


@pytest.mark.parametrize("options", [SpeedOptions(accel_limited=True, combined_grip=True), LAP], ids=["no drag", "lap"])
def test_a_line_given_as_points_gets_a_bar_that_holds_the_smooth_curves_optimum(options):
    """A smooth closed line the rest of the project never sees, given as points about 1 m apart:
    line_optimum (what `apexdp continuous` reports) lies within 5e-6 of the continuous optimum of
    the exact curve (its own polar formulas above; measured 1.8e-6, and 1.9e-5 at 2 m: the cubic
    spline's curvature error), and its lap_time_error_s contains that truth (measured: the bar
    twice the miss at 1 and at 2 m). The cubic's construction bar alone (~1e-10 s) does not: the
    bar's interpolation part (twice the cubic-quintic difference) is what holds it."""
    model = ContinuousModel.of(CAR, options)
    truth = continuous_optimum(_analytic_line(), model)
    assert truth.status == "solved" and truth.lap_time_error_s < 1e-9
    theta = np.linspace(0.0, 2 * np.pi, int(round(truth.length_m / 1.0)), endpoint=False)
    r = 120 * (1 + 0.25 * np.cos(3 * theta) + 0.08 * np.sin(2 * theta))
    got = line_optimum(np.column_stack([r * np.cos(theta), r * np.sin(theta)]), True, model)
    assert got.status == "solved"
    miss = abs(got.lap_time_s - truth.lap_time_s)
    assert miss < 5e-6 * truth.lap_time_s
    assert miss <= got.lap_time_error_s
    assert miss > got.lap_time_error_s - got.interpolation_error_s  # the construction bar alone misses it


def test_a_line_too_short_for_a_spline_is_a_clear_answer(tmp_path, capsys):
    """3 points open: no cubic through them, so --resample and `continuous` exit 2 with one line;
    4 points closed: a cubic but no quintic, so `continuous` reports the cubic's lap as inaccurate
    (its interpolation unmeasured: bar inf), never a traceback."""
    three, four = tmp_path / "three.txt", tmp_path / "four.txt"
    np.savetxt(three, [[0, 0], [100, 0], [200, 30]])
    np.savetxt(four, [[0, 0], [100, 0], [100, 100], [0, 100]])
    for args in (["safe-speed", "--racing-line", str(three), "--car", "BMW", "--resample", "100"],
                 ["continuous", "--racing-line", str(three), "--car", "BMW"]):
        assert main(args) == 2
        err = capsys.readouterr().err
        assert "3 points has no interpolating spline of degree 3" in err and len(err.strip().splitlines()) == 1
    assert main(["continuous", "--racing-line", str(four), "--closed", "--car", "BMW", "--accel-limited",
                 "--combined-grip", "--json"]) == 1
    rec = json.loads(capsys.readouterr().out)
    assert rec["status"] == "inaccurate" and rec["lap_time_error_s"] is None and rec["interpolation_error_s"] is None
    assert "degree 5" in rec["message"] and rec["lap_time_s"] > 0


def test_a_jump_inside_a_piece_of_a_curvature_function_becomes_a_break():
    """The stadium as a curvature function without its breaks: the Chebyshev fit halves the piece
    round each jump until it is 64 ulp wide and drops it, so the jump sits at a break located to
    rounding; the lap then matches the closed form as the stated breaks do (without the drop the
    arcs' steps across the jump fell below 10 ulp and failed)."""
    straight, radius = 200.0, 60.0
    bare = _stadium(straight, radius, stated_breaks=False)
    assert len(bare.breaks) == 2  # one piece: [0, perimeter]
    res = continuous_optimum(bare, ContinuousModel.of(CAR, SpeedOptions(accel_limited=True, combined_grip=True)))
    exact = stadium_lap_s(CAR, straight, radius)
    assert res.status == "solved"
    assert abs(res.lap_time_s - exact) <= 1e-12 * exact


def _dense_smooth_line() -> Curve:
    return spline_curve(_smooth_closed_line(0.08), closed=True)


def test_an_arc_stopped_by_an_earlier_one_leaves_the_envelope_unchanged():
    """Arcs integrated in one call stop where an earlier one of their direction passed a break below
    them (the clusters of candidates a fine spline has near each apex); integrated one per call none
    stops. Both envelopes agree to integration error along the whole lap, with fewer records."""
    import apexdp_opt.continuous as continuous

    curve, model = _dense_smooth_line(), ContinuousModel.of(CAR, LAP)
    mp = model.params()
    cu, cb = continuous._candidates(curve.geo, mp, True)
    starts = [(p, b, d) for p, b in zip(cu.tolist(), cb.tolist(), strict=True) for d in (1, -1)]
    together = continuous._Construction(curve.geo, mp, True, 1e-12)
    together.add_arcs(starts, None)
    alone = continuous._Construction(curve.geo, mp, True, 1e-12)
    for start in starts:
        alone.add_arcs([start], None)
    assert len(together.rec) < 0.5 * len(alone.rec)
    u = np.linspace(0.0, 1.0, 20001)
    np.testing.assert_allclose(together.envelope_at(u), alone.envelope_at(u), rtol=1e-11)
    assert together.lap_time(None)[0] == pytest.approx(alone.lap_time(None)[0], rel=1e-12)


def test_threads_change_nothing_but_the_time():
    curve, model = _dense_smooth_line(), ContinuousModel.of(CAR, LAP)
    one, two = (continuous_optimum(curve, model, threads=t) for t in (1, 2))
    assert one.status == two.status == "solved"
    assert one.lap_time_s == pytest.approx(two.lap_time_s, rel=1e-13)
    assert one.switching_points == two.switching_points


def test_a_line_whose_curvature_jumps_gets_no_bar_that_cannot_hold(tmp_path, capsys):
    """Straights and arcs given as points (the stadium every 0.5 m): the spline overshoots each of the
    four jumps, so `continuous` says where (one warning line, the JSON's curvature_jumps), reports
    the spline's lap as inaccurate with no bar (exit 1); a smooth line and Monza's database points
    have no jump."""
    from apexdp_opt.geometry import curvature_jumps, curvature_per_m
    from apexdp_opt.references import stadium_points

    straight, radius = 200.0, 60.0
    line = tmp_path / "stadium.txt"
    np.savetxt(line, stadium_points(straight, radius, 0.5))
    args = ["continuous", "--racing-line", str(line), "--closed", "--car", "BMW", "--accel-limited", "--combined-grip"]
    assert main(args + ["--json"]) == 1
    captured = capsys.readouterr()
    rec = json.loads(captured.out)
    assert rec["status"] == "inaccurate" and rec["lap_time_error_s"] is None  # inf in JSON: null
    junctions = [straight, straight + math.pi * radius, 2 * straight + math.pi * radius, 2 * straight + 2 * math.pi * radius]
    found = sorted(j["s_m"] for j in rec["curvature_jumps"])
    assert len(found) == 4 and all(abs(f - j) < 1.0 for f, j in zip(found, junctions, strict=True)), found
    warning = captured.err.strip().splitlines()
    assert len(warning) == 1 and "curvature jumps at point" in warning[0]
    assert len(curvature_jumps(curvature_per_m(_smooth_closed_line(2.0), True), True)) == 0
    from conftest import SHARED

    from apexdp_opt.assets import load_tumftm

    monza = load_tumftm(SHARED / "racetracks", "Monza")
    assert len(curvature_jumps(curvature_per_m(monza.racing_line_m, True), True)) == 0


def test_points_too_dense_for_their_rounding_get_no_bar():
    """A circle (R = 100 m) every 5 cm: centred at the origin its lap is solved; 1000 km out its
    coordinates' rounding over h² moves the curvature by ~1e-5 at every point (geometry.rounding_share
    over ROUNDING_WARN), which the cubic-quintic bar does not see (the smooth line at 10^6 points: its
    lap 8.8e-6 s from the 130 750-point one's, outside its bar of 3.8e-6): inaccurate, no bar."""
    theta = np.linspace(0.0, 2 * np.pi, int(round(2 * np.pi * 100 / 0.05)), endpoint=False)
    circle = 100 * np.column_stack([np.cos(theta), np.sin(theta)])
    model = ContinuousModel.of(CAR, LAP)
    here = line_optimum(circle, True, model)
    assert here.status == "solved" and here.lap_time_error_s < 1e-6
    far = line_optimum(circle + [1e6, 0.0], True, model)
    assert far.status == "inaccurate" and far.lap_time_error_s == math.inf and "rounding" in far.message
