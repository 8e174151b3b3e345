"""CasADi/IPOPT against the DP (MODEL.md §6), and the drag/power extensions."""
import casadi as ca
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings

from apexdp_opt import SpeedOptions, build_problem, solve
from apexdp_opt.dp import greatest_profile_sq
from apexdp_opt.formulations.nlp import NLP_SPEED_UNIT_MPS, formulate
from conftest import all_cases, problems

VARIANTS = [SpeedOptions(), SpeedOptions(accel_limited=True), SpeedOptions(closed=True),
            SpeedOptions(accel_limited=True, closed=True)]


@pytest.mark.parametrize("warm", [False, True])
def test_ipopt_v0_equals_dp0_on_all_seed_cases(assets, warm):
    for config, track in all_cases(assets):
        p = build_problem(config, track)
        dp, res = solve(p, "dp", "max"), solve(p, "ipopt", "max", warm_start=warm)
        assert res.success, (config.label, track.name, res.message)
        assert abs(res.initial_speed_mps - dp.initial_speed_mps) <= 1e-5 * dp.initial_speed_mps


@pytest.mark.parametrize("warm", [False, True])
@pytest.mark.parametrize("variant", range(len(VARIANTS)))
def test_ptime_within_1e4_per_point_and_1e6_in_lap_time(assets, variant, warm):
    for config, track in all_cases(assets):
        p = build_problem(config, track, VARIANTS[variant])
        dp, res = solve(p, "dp", "time"), solve(p, "ipopt", "time", warm_start=warm)
        assert res.success, (config.label, track.name, res.message)
        np.testing.assert_allclose(res.speed_mps, dp.speed_mps, rtol=1e-4)
        assert res.lap_time_s == pytest.approx(dp.lap_time_s, rel=1e-6)


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(problems())
def test_random_instances(p):
    dp = solve(p, "dp", "time")
    res = solve(p, "ipopt", "time")
    assert res.success, res.message
    np.testing.assert_allclose(res.speed_mps, dp.speed_mps, rtol=1e-4)
    assert solve(p, "ipopt", "max").initial_speed_mps == pytest.approx(solve(p, "dp", "max").initial_speed_mps, rel=1e-5)


def test_exact_start_above_dp0_is_infeasible(assets):
    car, track = assets.car("BMW").configure(), assets.track("Cherry")
    dp0 = solve(build_problem(car, track), "dp", "max").initial_speed_mps
    p = build_problem(car, track, SpeedOptions(start="exactly", initial_speed_mps=dp0 * 1.05))
    res = solve(p, "ipopt", "max")
    assert res.status == "infeasible" and res.message.startswith("infeasible: initial speed above")


EXTENSIONS = [{"drag_coeff_kg_per_m": 0.4, "power_w": 60e3}, {"combined_grip": True},
              {"combined_grip": True, "drag_coeff_kg_per_m": 0.4, "power_w": 300e3}]


@pytest.mark.parametrize("closed", [None, True])
@pytest.mark.parametrize("ext", range(len(EXTENSIONS)))
def test_dp_with_extensions_is_feasible_for_the_nlp(assets, closed, ext):
    """The DP's extension steps discretise the same rows the NLP constrains (independent check:
    evaluate the NLP's constraint function at the DP profile)."""
    options = SpeedOptions(accel_limited=True, closed=closed, **EXTENSIONS[ext])
    p = build_problem(assets.car("Porsche").configure("Slick", "RS"), assets.track("Highway"), options)
    v = np.sqrt(greatest_profile_sq(p))
    nlp, bounds = formulate(p, "time")
    g = np.asarray(ca.Function("g", [nlp["x"]], [nlp["g"]])(v / NLP_SPEED_UNIT_MPS)).ravel()
    scale = np.maximum(1.0, np.abs(bounds["ubg"][np.isfinite(bounds["ubg"])]).max())
    assert np.all(g <= bounds["ubg"] + 1e-9 * scale) and np.all(g >= bounds["lbg"] - 1e-9 * scale)
    # and the extension changes the profile: it is not silently ignored
    plain = build_problem(p.car, assets.track("Highway"), SpeedOptions(accel_limited=True, closed=closed))
    assert np.max(np.abs(v - np.sqrt(greatest_profile_sq(plain)))) > 0.1


def test_lateral_usage_is_one_on_the_local_limit(assets):
    p = build_problem(assets.car("Porsche").configure("Slick", "RS"), assets.track("Cherry"))
    b = p.local_limit_mps() ** 2
    corner = p.cornering & (p.local_limit_mps() < p.speed_cap_mps)
    np.testing.assert_allclose(p.lateral_usage(b[corner], p.curvature_per_m[corner]), 1.0, rtol=1e-12)
    # normal load over weight, by hand: C = 2 kg/m, m = 1500 kg, v = 30 m/s
    assert p.normal_load_ratio(900.0) == pytest.approx(1 + 2 * 900 / (1500 * 9.81), rel=1e-15)


def test_combined_grip_nlp_solves_and_is_not_slower_than_the_dp_on_fine_open_lines(assets):
    """Reported by experiments/extensions.py; here only that both solve and the NLP, which can
    trade corner speed for exit acceleration, does not end slower on an open seed line."""
    p = build_problem(assets.car("Porsche").configure("Slick", "RS"), assets.track("Cherry"),
                      SpeedOptions(accel_limited=True, combined_grip=True))
    dp, nlp = solve(p, "dp", "time"), solve(p, "ipopt", "time")
    assert dp.success and nlp.success
    assert nlp.lap_time_s <= dp.lap_time_s * (1 + 1e-9)


def test_ipopt_reports_status_iterations_and_violation(assets):
    p = build_problem(assets.configurations()[0], assets.tracks[0])
    res = solve(p, "ipopt", "time", warm_start=True)
    assert res.solver_status == "Solve_Succeeded" and res.iterations > 0
    assert res.extras["constraint_violation"] < 1e-6 and res.build_time_s > 0
