"""Clarabel (CVXPY and direct) against the DP: MODEL.md §5 says they must agree exactly."""
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings

from apexdp_opt import SpeedOptions, Track, build_problem, solve
from apexdp_opt.formulations.clarabel_direct import solve_direct
from apexdp_opt.formulations import common
from apexdp_opt.formulations.common import clarabel_status
from apexdp_opt.formulations.conic import build
from conftest import all_cases, problems

CONVEX = ["clarabel", "clarabel-direct"]
VARIANTS = [SpeedOptions(), SpeedOptions(accel_limited=True), SpeedOptions(closed=True),
            SpeedOptions(accel_limited=True, closed=True)]


def _agree_profile(p, res, dp, rtol_point, rtol_time):
    """The solver's P_time profile within rtol_point of the DP's at every point, or, at a point whose
    speed barely moves the lap (dT/dv_i small: a free end after a short segment), within what the
    solver's own lap excess over the proven lower bound allows there, ten times (T - T_lower) / (dT/dv_i)
    to first order: hypothesis found the free end of an open line left 1.15e-5 low by CVXPY's Clarabel
    (a 0.27 m last segment, dT/dv 2e-3 s per m/s), within its gap tolerance."""
    assert res.success, res.message
    assert res.certified, res.message  # a verified certificate of width <= 1e-7 (MODEL.md §8)
    assert res.extras["proof"].lower <= dp.lap_time_s <= res.extras["proof"].upper * (1 + 1e-12)
    v, d = dp.speed_mps, p.segment_length_m
    weight = 2 * d / (v[p.seg_from] + v[p.seg_to]) ** 2
    slope = np.zeros(p.n)  # dT/dv_i [s per m/s]
    np.add.at(slope, p.seg_from, weight)
    np.add.at(slope, p.seg_to, weight)
    excess = max(res.lap_time_s - res.extras["proof"].lower, 0.0)
    allowed = np.maximum(rtol_point * v, 10 * excess / np.maximum(slope, 1e-300))
    worst = int(np.argmax(np.abs(res.speed_mps - v) - allowed))
    assert np.all(np.abs(res.speed_mps - v) <= allowed), (worst, res.speed_mps[worst], v[worst], allowed[worst])
    assert res.lap_time_s == pytest.approx(dp.lap_time_s, rel=rtol_time)


@pytest.mark.parametrize("method", CONVEX)
def test_convex_v0_equals_dp0_and_certificate_matches_on_all_seed_cases(assets, method):
    for config, track in all_cases(assets):
        p = build_problem(config, track)
        dp, res = solve(p, "dp", "max"), solve(p, method, "max")
        assert res.success, (config.label, track.name, res.message)
        assert abs(res.initial_speed_mps - dp.initial_speed_mps) <= 1e-6 * dp.initial_speed_mps
        proof = res.extras["proof"]  # P_max's optimum is dp[0] exactly (MODEL.md §5): inside the proven interval
        assert res.certified and proof.lower <= dp.initial_speed_mps <= proof.upper, res.message
        cert = res.extras["certificate"]
        assert cert["matches_dp"], (config.label, track.name, cert["binding_lateral"])
        assert cert["binding_lateral"] == [dp.extras["limiting_index"]]
        assert cert["binding_braking"] == list(range(dp.extras["limiting_index"]))  # the braking chain to j*


@pytest.mark.parametrize("method", CONVEX)
@pytest.mark.parametrize("variant", range(len(VARIANTS)))
def test_ptime_equals_forward_backward_profile_on_all_seed_cases(assets, method, variant):
    for config, track in all_cases(assets):
        p = build_problem(config, track, VARIANTS[variant])
        _agree_profile(p, solve(p, method, "time"), solve(p, "dp", "time"), 1e-5, 1e-5)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(problems())
def test_random_instances_with_straights_and_downforce(p):
    dp_max, dp_time = solve(p, "dp", "max"), solve(p, "dp", "time")
    for method in CONVEX:
        res = solve(p, method, "max")
        assert res.success, res.message
        assert res.initial_speed_mps == pytest.approx(dp_max.initial_speed_mps, rel=1e-6)
        _agree_profile(p, solve(p, method, "time"), dp_time, 1e-5, 1e-5)


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(problems(closed=True))
def test_random_closed_laps(p):
    dp_time = solve(p, "dp", "time")
    for method in CONVEX:
        _agree_profile(p, solve(p, method, "time"), dp_time, 1e-5, 1e-5)


@pytest.mark.parametrize("method", CONVEX + ["dp"])
def test_exact_start_above_dp0_is_reported_infeasible(assets, method):
    car, track = assets.car("BMW").configure(), assets.track("Cherry")
    dp0 = solve(build_problem(car, track), "dp", "max").initial_speed_mps
    for kind in ("max", "time"):
        p = build_problem(car, track, SpeedOptions(start="exactly", initial_speed_mps=dp0 * 1.05))
        res = solve(p, method, kind)
        assert res.status == "infeasible" and not res.success and res.speed_mps is None
        assert res.message.startswith("infeasible: initial speed above the maximum safe speed")


@pytest.mark.parametrize("method", CONVEX)
def test_start_bounds_below_dp0(assets, method):
    car, track = assets.car("BMW").configure(), assets.track("Cherry")
    dp0 = solve(build_problem(car, track), "dp", "max").initial_speed_mps
    for start in ("at_most", "exactly"):
        p = build_problem(car, track, SpeedOptions(start=start, initial_speed_mps=0.8 * dp0, accel_limited=True))
        _agree_profile(p, solve(p, method, "time"), solve(p, "dp", "time"), 1e-5, 1e-5)
        assert solve(p, method, "time").initial_speed_mps == pytest.approx(0.8 * dp0, rel=1e-6)


def test_a_solver_that_stops_early_is_a_failure_with_its_status(assets):
    p = build_problem(assets.configurations()[0], assets.tracks[0])
    res = solve_direct(p, "time", settings={"max_iter": 3})
    assert res.status == "failed" and not res.success and res.speed_mps is None
    assert res.solver_status == "MaxIterations" and "MaxIterations" in res.message
    assert "attempts" not in res.extras  # a budget stop is not solved again at another unit


def test_status_mapping():
    assert clarabel_status("Solved") == "solved"
    assert clarabel_status("AlmostSolved") == "inaccurate"
    assert clarabel_status("PrimalInfeasible") == "infeasible"
    assert clarabel_status("NumericalError") == "failed"


def test_direct_reports_iterations_and_residuals(assets):
    p = build_problem(assets.configurations()[0], assets.tracks[0])
    res = solve(p, "clarabel-direct", "time")
    assert res.iterations > 0 and res.primal_residual < 1e-7 and res.dual_residual < 1e-7
    assert res.build_time_s > 0 and res.solve_time_s > 0


def test_p_time_in_numerical_trouble_is_solved_again_at_the_retry_units(assets, monkeypatch):
    """At 0.01 m/s (b ~ 10^7) Clarabel ends in InsufficientProgress; the retry at 90 m/s is Solved
    and equals the DP (MODEL.md §5: the forward-backward profile is the optimum)."""
    p = build_problem(assets.configurations()[0], assets.tracks[0], SpeedOptions(accel_limited=True))
    monkeypatch.setitem(common.SPEED_UNITS_MPS, "time", 0.01)
    res = solve_direct(p, "time")
    first, second = res.extras["attempts"]
    assert (first["speed_unit_mps"], first["solver_status"]) == (0.01, "InsufficientProgress")
    assert (second["speed_unit_mps"], second["solver_status"]) == (90.0, "Solved")
    assert res.status == "solved" and res.iterations == first["iterations"] + second["iterations"]
    assert "InsufficientProgress at 0.01 m/s" in res.message
    np.testing.assert_allclose(res.speed_mps, solve(p, "dp", "time").speed_mps, rtol=1e-6)


def test_binding_rows_match_the_dp_only_with_its_whole_braking_chain(assets):
    """The P_max check reads both the bound rows and the braking rows: the right corner with a
    missing or extra braking row is not a match."""
    p = build_problem(assets.car("BMW").configure(), assets.track("Cherry"))
    j = solve(p, "dp", "max").extras["limiting_index"]
    assert j > 1
    bound = np.zeros(p.n)
    bound[j] = 1.0
    chain = np.zeros(len(p.segment_length_m))
    chain[:j] = 1.0
    assert common.binding_rows(p, bound, chain)["matches_dp"]
    for braking in (np.zeros_like(chain), np.where(np.arange(chain.size) == j - 1, 0.0, chain),
                    np.where(np.arange(chain.size) == j, 1.0, chain)):
        rows = common.binding_rows(p, bound, braking)
        assert rows["binding_braking"] == [int(k) for k in np.flatnonzero(braking)]
        assert not rows["matches_dp"]


@pytest.mark.parametrize("options", [SpeedOptions(accel_limited=True),
                                     SpeedOptions(accel_limited=True, combined_grip=True, drag_coeff_kg_per_m=0.4,
                                                  power_w=3e5)])
def test_a_cached_solver_updated_to_another_car_gives_a_fresh_solvers_answer_bit_for_bit(assets, options):
    """clarabel_direct keeps one solver per constraint matrix and updates q, b and the settings in
    place between cars: the answer is a new solver's, bit for bit. Where A changes with the car
    (drag, combined grip) it builds a new one."""
    from apexdp_opt.formulations import clarabel_direct

    track = assets.tracks[0]
    first, second = (build_problem(c, track, options) for c in assets.configurations()[:2])
    assert first.car != second.car
    clarabel_direct._SOLVERS.clear()
    solve_direct(first, "time")
    updated = solve_direct(second, "time")
    same_matrix = np.array_equal(build(first, "time").a.data, build(second, "time").a.data)
    assert same_matrix == (options.drag_coeff_kg_per_m == 0 and not options.combined_grip)
    assert len(clarabel_direct._SOLVERS) == (1 if same_matrix else 2)  # reused, or a second one
    clarabel_direct._SOLVERS.clear()
    fresh = solve_direct(second, "time")
    assert updated.success and fresh.success
    assert np.array_equal(updated.speed_mps, fresh.speed_mps)
    assert (updated.lap_time_s, updated.iterations) == (fresh.lap_time_s, fresh.iterations)
    assert updated.extras["proof"].lower == fresh.extras["proof"].lower


@pytest.mark.parametrize("method", CONVEX)
def test_a_solve_its_dual_cannot_prove_is_refined_until_certified(method):
    """Found by hypothesis: a 5-point closed lap with a 1.25 m segment beside 750 m ones, Solved at
    Clarabel's defaults with a proven interval of width 2.7e-7 (a lower bound only); solved again
    with feasibility 1e-10 it is certified, around the DP's exact lap time."""
    from conftest import car

    xy = np.array([[0, 0], [1.25, 0], [751.25, 0], [751.25, 60], [-30, 60]], dtype=float)
    p = build_problem(car(mass=800.0, grip=1.2, beta=8.0, alpha=4.0, downforce=0.0), Track("random", xy, closed=True),
                      SpeedOptions(accel_limited=True, closed=True))
    res, dp = solve(p, method, "time"), solve(p, "dp", "time")
    assert res.certified and "refined" in res.message, res.message
    assert res.extras["proof"].lower <= dp.lap_time_s <= res.extras["proof"].upper * (1 + 1e-12)


def test_a_large_direct_solve_keeps_no_solver(assets, monkeypatch):
    """Above CACHE_MAX_COLUMNS the solver (a 10^5-point one holds ~10^2 MB) is not kept after the solve."""
    from apexdp_opt.formulations import clarabel_direct

    clarabel_direct._SOLVERS.clear()
    monkeypatch.setattr(clarabel_direct, "CACHE_MAX_COLUMNS", 10)
    assert solve_direct(build_problem(assets.configurations()[0], assets.tracks[0]), "time").success
    assert not clarabel_direct._SOLVERS
