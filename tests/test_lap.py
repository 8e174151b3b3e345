"""The lap-time problem of MODEL.md §7: one discretisation, solved by the SOCP (certified), the NLP
and the DP heuristic; they must agree where the theory says so."""
import json
import math

import casadi as ca
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from apexdp_opt import SpeedOptions, Track, build_problem, solve
from apexdp_opt import _kernels as kern
from apexdp_opt.cli import main
from apexdp_opt.dp import (_ext_params, backward_loop_sq, backward_profile_sq, extension_steps, forward_loop_sq,
                           forward_profile_sq, greatest_profile_sq, power_root_sq)
from apexdp_opt.formulations.nlp import NLP_SPEED_UNIT_MPS, formulate
from conftest import car, racing_lines

EXTENSIONS = {
    "drag": {"drag_coeff_kg_per_m": 0.6},
    "power": {"power_w": 120e3},
    "ellipse": {"combined_grip": True},
    "all": {"combined_grip": True, "drag_coeff_kg_per_m": 0.6, "power_w": 120e3},
}


@st.composite
def lap_problems(draw, closed: bool | None = None):
    closed = draw(st.booleans()) if closed is None else closed
    xy = draw(racing_lines(closed=closed, max_points=40))
    c = car(mass=draw(st.sampled_from([900.0, 1500.0])), grip=draw(st.sampled_from([0.9, 1.3, 2.0])),
            beta=draw(st.sampled_from([8.0, 13.0])), alpha=draw(st.sampled_from([4.0, 9.0])),
            downforce=draw(st.sampled_from([0.0, 1.0, 3.0])))
    ext = dict(EXTENSIONS[draw(st.sampled_from(sorted(EXTENSIONS)))])
    track = Track("random", xy, surface_grip=1.0, closed=closed)
    if "drag_coeff_kg_per_m" in ext:  # within the discretisation's range k_d < m / d_max
        d_max = float(np.max(np.hypot(*np.diff(np.vstack([xy, xy[:1]]) if closed else xy, axis=0).T)))
        ext["drag_coeff_kg_per_m"] = min(ext["drag_coeff_kg_per_m"], 0.5 * c.mass_kg / d_max)
    return build_problem(c, track, SpeedOptions(accel_limited=True, **ext))


def _nlp_rows(p, speed):
    """The NLP's own constraint function at a profile: an independent statement of the rows."""
    nlp, bounds = formulate(p, "time")
    g = np.asarray(ca.Function("g", [nlp["x"]], [nlp["g"]])(speed / NLP_SPEED_UNIT_MPS)).ravel()
    return g, bounds


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(lap_problems())
def test_socp_equals_ipopt_and_dp_is_feasible_and_never_faster(p):
    direct, cvx, nlp, dp = (solve(p, m, "time") for m in ("clarabel-direct", "clarabel", "ipopt", "dp"))
    for res in (direct, cvx):
        # a solver that stops short (AlmostSolved, optimal_inaccurate) counts only when its dual proves
        # the optimum (MODEL.md §8); otherwise it says so and certifies nothing
        if not res.success:
            assert res.status == "inaccurate" and res.certified is None and "inaccurate" in res.message
        proof = res.extras.get("proof")
        if res.success and proof is not None and proof.verified:
            # the proven interval holds the DP above it and IPOPT's optimum inside it, up to IPOPT's
            # own feasibility (its profiles violate rows by up to ~5e-9 relative: measured by repair)
            assert dp.lap_time_s >= proof.lower
            if nlp.success:
                assert proof.lower <= nlp.lap_time_s * (1 + 1e-8)
    if direct.success and not direct.certified:
        # a loose interval: a proven lower bound only
        assert "lower bound only" in direct.message or "no certificate" in direct.message
        assert direct.extras["proof"].lower <= dp.lap_time_s
    elif direct.success:
        if cvx.success:
            assert cvx.lap_time_s == pytest.approx(direct.lap_time_s, rel=1e-6)
        assert nlp.success, nlp.message
        assert nlp.lap_time_s == pytest.approx(direct.lap_time_s, rel=1e-6)
        assert dp.lap_time_s >= direct.lap_time_s * (1 - 1e-7)
    assert dp.success
    g, bounds = _nlp_rows(p, dp.speed_mps)
    scale = 1 + np.abs(bounds["ubg"][np.isfinite(bounds["ubg"])]).max()
    assert np.all(g <= bounds["ubg"] + 1e-9 * scale) and np.all(g >= bounds["lbg"] - 1e-9 * scale)


@pytest.mark.parametrize("closed", [None, True])
def test_ipopt_reaches_the_certified_optimum_with_power_and_ellipse_on_seed_tracks(assets, closed):
    """Deleting the NLP's power row or a braking-ellipse row makes IPOPT faster than the SOCP."""
    config = assets.car("Porsche").configure("Slick", "RS")
    for track in assets.tracks:
        p = build_problem(config, track, config.lap_options(drag_coeff_kg_per_m=0.4, power_w=150e3,
                                                             combined_grip=True, closed=closed))
        socp, nlp = solve(p, "clarabel-direct", "time"), solve(p, "ipopt", "time")
        assert socp.certified and nlp.success, (socp.message, nlp.message)
        assert nlp.lap_time_s == pytest.approx(socp.lap_time_s, rel=1e-6)
        np.testing.assert_allclose(nlp.speed_mps, socp.speed_mps, rtol=1e-4)


def test_the_power_row_binds_and_every_method_sees_it(assets):
    config = assets.car("Porsche").configure("Slick", "RS")
    track = assets.track("Cherry")
    free = build_problem(config, track, SpeedOptions(accel_limited=True))
    limited = build_problem(config, track, SpeedOptions(accel_limited=True, power_w=40e3))
    for method in ("dp", "clarabel", "clarabel-direct", "ipopt"):
        assert solve(limited, method, "time").lap_time_s > solve(free, method, "time").lap_time_s * 1.01, method


def test_without_extensions_the_section7_steps_reduce_to_section5_bitwise(assets):
    for config in assets.configurations()[:6]:
        for track in assets.tracks:
            p = build_problem(config, track, SpeedOptions(accel_limited=True))
            upper = p.upper_bound_sq()
            ext_back = np.empty_like(upper)
            kern.pass_into(kern.BRAKE, _ext_params(p, p.braking_decel_mps2), upper, p.closed, True, 1, ext_back)
            np.testing.assert_array_equal(ext_back, backward_profile_sq(p))
            ext_fwd = np.empty_like(upper)
            kern.forward_laps_into(_ext_params(p, p.accel_mps2), ext_back, p.closed, 5, 1, ext_fwd, np.empty_like(ext_fwd))
            np.testing.assert_array_equal(ext_fwd, greatest_profile_sq(p))


@settings(max_examples=200, deadline=None)
@given(b_from=st.floats(0.0, 9e4), b_high=st.floats(1.0, 9e4), delta=st.floats(0.0, 0.9),
       rhs=st.floats(1e-3, 1e6))
def test_power_root_matches_bisection(b_from, b_high, delta, rhs):
    """Newton from above against 200 bisection steps on the same monotone cubic."""
    xy = np.array([[0.0, 0.0], [10.0, 0.0], [20.0, 0.0]])
    k = delta * 1500.0 / 10.0
    p = build_problem(car(mass=1500.0), Track("s", xy), SpeedOptions(accel_limited=True, drag_coeff_kg_per_m=k,
                                                                     power_w=rhs * 1500.0 / (4 * 10.0)))
    one_plus, one_minus = 1 + p.drag_share[0], 1 - p.drag_share[0]
    rhs_exact = p.power_rhs_m2ps2(2 * p.segment_length_m[0])

    def h(v):
        return (v * v * one_plus - b_from * one_minus) * (math.sqrt(b_from) + v) - rhs_exact

    lo, hi = 0.0, math.sqrt(b_high)
    if h(hi) <= 0:
        expected = b_high
    else:
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if h(mid) <= 0 else (lo, mid)
        expected = lo * lo
    got = power_root_sq(p, b_from, b_high, 0)
    assert got == pytest.approx(expected, rel=1e-13, abs=1e-300)


@settings(max_examples=40, deadline=None)
@given(lap_problems())
def test_compiled_extension_passes_equal_the_reference_loops(p):
    brake, drive = extension_steps(p)
    b_ref = backward_loop_sq(p.upper_bound_sq(), brake, p.closed)
    np.testing.assert_array_equal(backward_profile_sq(p), b_ref)  # the same arithmetic: bitwise
    f_ref = forward_loop_sq(b_ref, drive, p.closed)
    np.testing.assert_array_equal(greatest_profile_sq(p), f_ref)


@given(lap_problems(), st.floats(0.0, 1e4))
def test_ellipse_share_is_the_friction_ellipse_solved_for_the_longitudinal_force(p, b):
    """sqrt((1 + (w - k) b)(1 + (w + k) b)) against sqrt(s² - r²) with s = N/(m g), r = Y/(mu m g)."""
    kappa = p.curvature_per_m
    share = np.array([kern.ellipse_share(b, k / p.lateral_rhs_mps2, p.normal_load_slope, p.options.combined_grip)
                      for k in kappa])
    if not p.options.combined_grip:
        assert np.all(share == 1.0)
        return
    s = 1 + p.downforce_coeff_kg_per_m * b / (p.mass_kg * 9.81)
    r = p.mass_kg * kappa * b / (p.grip * p.mass_kg * 9.81)
    np.testing.assert_allclose(share ** 2, np.maximum(0.0, s * s - r * r), rtol=1e-9, atol=1e-9 * s * s)


@given(st.floats(1e-150, 1e150))
def test_square_root_of_a_rounded_square_is_exact(v):
    """The forward kernel carries v_j from the power root instead of taking sqrt(v_j²) again:
    the same number in binary floating point (round to nearest)."""
    assert math.sqrt(v * v) == v


@settings(max_examples=150, deadline=None)
@given(lap_problems(), st.integers(2, 5))
def test_chunked_extension_passes_equal_the_sequential_ones_bitwise(p, parts):
    """Chunks run from their own bounds, then fixed up until they meet the incoming chain (round
    the loop on a closed lap): the sequential values, with combined grip's non-monotone steps too."""
    b = backward_profile_sq(p, parts=1)
    np.testing.assert_array_equal(backward_profile_sq(p, parts=parts), b)
    np.testing.assert_array_equal(forward_profile_sq(p, b, parts=parts), forward_profile_sq(p, b, parts=1))


def test_certified_means_a_verified_certificate_not_a_tight_slack(assets):
    """MODEL.md §8: `certified` is the certificate's verdict (width <= 1e-7); the relaxation slack is
    information. A solve stopped after 3 iterations proves nothing useful and certifies nothing."""
    p = build_problem(assets.configurations()[0], assets.tracks[0], SpeedOptions(accel_limited=True, power_w=80e3))
    res = solve(p, "clarabel-direct", "time")
    proof = res.extras["proof"]
    assert res.certified == (proof.verified and proof.width_rel <= 1e-7) and res.certified
    assert proof.lower <= res.lap_time_s * (1 + 1e-9) and proof.upper >= proof.lower
    stopped = solve(p, "clarabel-direct", "time", settings={"max_iter": 3})
    assert not stopped.success and stopped.certified is None and "MaxIterations" in stopped.message
    assert stopped.extras["proof"].width_rel > 1e-7


def test_p_max_with_power_on_a_closed_lap_is_certified_or_labelled(assets):
    config = assets.car("Porsche").configure("Slick", "RS")
    p = build_problem(config, assets.track("Cherry"), config.lap_options(power_w=60e3, closed=True))
    res = solve(p, "clarabel-direct", "max")
    proof = res.extras["proof"]
    assert res.success and res.certified == proof.certified
    dp = solve(p, "dp", "max")
    # the DP start speed is feasible for P_max: never above the proven upper bound
    assert dp.initial_speed_mps <= proof.upper
    assert proof.lower >= dp.initial_speed_mps * (1 - 1e-9)


def test_profile_cli_done_when_on_monza(shared, capsys):
    base = ["profile", "--racetracks", str(shared / "racetracks"), "--track", "Monza", "--car", "Porsche 911 GT3",
            "--tires", "Slick", "--spoiler", "RS", "--accel-limited", "--combined-grip", "--drag-coeff", "0.4",
            "--power-kw", "300", "--json"]
    recs = {}
    for method in ("clarabel-direct", "clarabel", "ipopt"):
        assert main(base + ["--method", method]) == 0
        recs[method] = json.loads(capsys.readouterr().out, parse_constant=lambda c: pytest.fail(c))
    assert main(base + ["--method", "dp", "--vs", "clarabel-direct"]) == 0
    dp = json.loads(capsys.readouterr().out)
    direct = recs["clarabel-direct"]
    assert direct["status"] == "solved" and direct["certified"] is True and direct["width_rel"] <= 1e-8
    assert 5.2e-4 <= direct["dp_gap_lower"] <= direct["dp_gap_upper"] <= 5.3e-4
    assert recs["clarabel"]["lap_time_s"] == pytest.approx(direct["lap_time_s"], rel=1e-6)
    assert recs["ipopt"]["lap_time_s"] == pytest.approx(direct["lap_time_s"], rel=1e-5)
    assert dp["lap_time_s"] >= direct["lap_time_s"] and dp["gap_to_optimum"] > 0
    assert dp["gap_to_optimum"] == pytest.approx((dp["lap_time_s"] - direct["lap_time_s"]) / direct["lap_time_s"],
                                                 rel=1e-6)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_dp_with_drag_is_the_greatest_profile_its_rows_allow(data):
    """With drag but no ellipse or power every §7 step is monotone, so the forward-backward profile
    is the greatest feasible one (MODEL.md §7): no point can rise by 1e-7 without breaking a row.
    The rows are the conic build's (read off SpeedProblem's arithmetic), not the kernels' steps: a
    braking step with (1 - delta) for (1 + delta) brakes too early and fails here."""
    from apexdp_opt import certify
    from apexdp_opt.formulations.conic import build
    from conftest import problems

    base = data.draw(problems(closed=data.draw(st.booleans()), accel=data.draw(st.booleans())))
    drag = 0.5 * base.mass_kg / float(np.max(base.segment_length_m))
    p = build_problem(base.car, Track("drag", base.xy_m, closed=base.closed),
                      SpeedOptions(accel_limited=base.options.accel_limited, closed=base.closed,
                                   drag_coeff_kg_per_m=min(0.6, drag)))
    conic = build(p, "max", 1.0)  # unit 1: the rows in m²/s²
    b, check = certify.shrink_to_feasible(p, conic, greatest_profile_sq(p))
    assert check.ok, check.failure
    for i in range(p.n):
        raised = b.copy()
        raised[i] *= 1 + 1e-7
        assert not certify.check_profile(p, conic, raised).ok, f"point {i} can rise: the DP is not the greatest"


def test_the_dp_holds_the_power_drag_equilibrium_exactly_at_any_spacing():
    """A 3 km circle where no corner binds (IMS's case): the lap is the equilibrium v* = (P / k_d)^(1/3)
    all round, which the §7 rows keep exactly at every spacing (a constant v meets the power row
    with equality when 4 δ v³ = 4 P d / m). A one-float chain stops within ~ulp / (6 δ) of b* (the
    step's pull 3 δ (b - b*) rounds away): 1.5e-12 off at 10^6 points, growing like n. Carried in
    two floats (kern.drive_state) it holds v* to rounding, and the chunked pass (its fix-ups compare
    both parts of the chain) is bitwise the sequential one."""
    n, radius, power_w, drag = 500_000, 3000.0, 300e3, 0.4
    angle = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    track = Track("circle", radius * np.column_stack([np.cos(angle), np.sin(angle)]), closed=True)
    p = build_problem(car(mass=1500.0, grip=0.9, beta=8.0, alpha=4.0, downforce=0.0), track,
                      SpeedOptions(accel_limited=True, drag_coeff_kg_per_m=drag, power_w=power_w, combined_grip=True))
    v_star = (power_w / drag) ** (1 / 3)
    assert np.sqrt(p.limit_sq().min()) > 1.5 * v_star  # no corner binds
    back = backward_profile_sq(p, parts=1)
    sequential = forward_profile_sq(p, back, parts=1)
    v = np.sqrt(sequential)
    assert np.max(np.abs(v - v_star)) <= 1e-14 * v_star
    assert p.lap_time_s(v) == pytest.approx(math.fsum(p.segment_length_m) / v_star, rel=1e-14)
    for parts in (2, 3):
        np.testing.assert_array_equal(forward_profile_sq(p, back, parts=parts), sequential)


def test_a_chunk_fix_up_runs_on_while_the_chains_low_parts_differ():
    """The chunked pass's fix-up stops where a redone state equals the stored one: both floats of it.
    Near the equilibrium two chains can agree in b for many points while their low parts differ; a
    fix-up stopping at the first equal b would keep the stored chain's low parts (and, later, its
    roundings). Here the stored chain starts a quarter ulp away in its low part: the fix-up must
    leave exactly the chain of the new start."""
    n, radius = 2000, 3000.0
    angle = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    p = build_problem(car(mass=1500.0, grip=0.9, beta=8.0, alpha=4.0, downforce=0.0),
                      Track("circle", radius * np.column_stack([np.cos(angle), np.sin(angle)]), closed=True),
                      SpeedOptions(accel_limited=True, drag_coeff_kg_per_m=0.4, power_w=300e3, combined_grip=True))
    params, bnd = _ext_params(p, p.accel_mps2), np.full(n, 1e6)
    b0 = (300e3 / 0.4) ** (2 / 3) * (1 - 1e-9)  # below b*: small steps, carried in two floats

    def chain(lo0: float) -> tuple[np.ndarray, np.ndarray]:
        out, low = np.empty(n), np.empty(n)
        out[0], low[0] = b0, lo0
        kern._run(kern.DRIVE, params, bnd, 0, 1, 0, n, out, low)
        return out, low

    want_b, want_lo = chain(0.0)
    out, low = chain(np.spacing(b0) / 4)
    assert out[1] == want_b[1] and not np.array_equal(low[1:], want_lo[1:])
    out[0], low[0] = b0, 0.0  # the new start; positions 1.. hold the other chain
    kern._fix(kern.DRIVE, params, bnd, 0, 1, 1, n, out, low)
    np.testing.assert_array_equal(out, want_b)
    np.testing.assert_array_equal(low, want_lo)


def test_a_bound_ends_a_two_float_state_that_reaches_it():
    """kern.bound_state, the min of every pass: the bound where the step's state b + lo exceeds it,
    including b equal to the bound with a positive low part; else the state with its low part and
    root. The reference loop and the kernels both take it."""
    assert kern.bound_state(4.0, 5.0, 0.0, 2.0) == (4.0, 0.0, -1.0)
    assert kern.bound_state(5.0, 5.0, 1e-16, 2.0) == (5.0, 0.0, -1.0)
    assert kern.bound_state(5.0, 5.0, -1e-16, 2.0) == (5.0, -1e-16, 2.0)
    assert kern.bound_state(6.0, 5.0, 1e-16, 2.0) == (5.0, 1e-16, 2.0)
