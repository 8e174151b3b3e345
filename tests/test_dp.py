"""Backward DP and forward pass: hand cases, loop = vectorised, invariants, closed laps."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from apexdp_opt import SolverError, SpeedOptions, Track, build_problem, build_problems, safe_target_mps, solve_dp
from apexdp_opt.dp import (backward_loop_linear_sq, backward_sq, extension_steps, forward_loop_linear_sq,
                           forward_sq, greatest_profile_sq, limiting_point, solve_dp_batch)
from conftest import all_cases, car, problems

arrays = st.integers(2, 80).flatmap(lambda n: st.tuples(
    st.lists(st.floats(1.0, 9e4), min_size=n, max_size=n).map(np.array),
    st.lists(st.floats(0.0, 500.0), min_size=n, max_size=n).map(np.array)))


def test_dp_by_hand_three_points():
    # U = [400, 100, 900], c = 2·10·[5, 10] = [100, 200]
    upper, c = np.array([400.0, 100.0, 900.0]), np.array([100.0, 200.0])
    # B2 = 900; B1 = min(100, 1100) = 100; B0 = min(400, 200) = 200
    np.testing.assert_array_equal(backward_sq(upper, c, closed=False), [200.0, 100.0, 900.0])
    np.testing.assert_array_equal(backward_loop_linear_sq(upper, c, closed=False), [200.0, 100.0, 900.0])
    # forward with a = [50, 50]: F0 = 200, F1 = min(100, 250) = 100, F2 = min(900, 150) = 150
    np.testing.assert_array_equal(forward_sq(np.array([200.0, 100.0, 900.0]), np.array([50.0, 50.0]), False),
                                  [200.0, 100.0, 150.0])
    assert limiting_point(upper, c, closed=False) == 1  # B0 = U1 + c0: point 1 limits point 0


def test_closed_lap_by_hand():
    # 4 points round a loop, c = 100 everywhere, slowest point 2
    upper, c = np.array([900.0, 900.0, 100.0, 900.0]), np.full(4, 100.0)
    # B2 = 100, B1 = 200, B0 = 300, B3 = min(900, B0 + 100) = 400
    np.testing.assert_array_equal(backward_sq(upper, c, closed=True), [300.0, 200.0, 100.0, 400.0])
    assert limiting_point(upper, c, closed=True) == 2


@pytest.mark.parametrize("closed", [False, True])
@given(data=arrays)
def test_loop_and_vectorised_dp_agree(closed, data):
    upper, c = data
    c = c[: len(upper) - (0 if closed else 1)]
    b_loop = backward_loop_linear_sq(upper, c, closed)
    b_vec = backward_sq(upper, c, closed)
    np.testing.assert_allclose(b_vec, b_loop, rtol=1e-12)
    f_loop = forward_loop_linear_sq(b_loop, c / 3, closed)
    np.testing.assert_allclose(forward_sq(b_vec, c / 3, closed), f_loop, rtol=1e-12)


def _assert_greatest_feasible(p, b):
    """Feasible, and no b_i can be raised: every point is at its bound or a tight braking/accel row."""
    upper, brake, acc = p.upper_bound_sq(), p.braking_rhs_m2ps2, p.accel_rhs_m2ps2
    i, j = p.seg_from, p.seg_to
    tol = 1e-9 * np.max(upper)
    assert np.all(b <= upper + tol)
    assert np.all(b[i] - b[j] <= brake + tol)
    tight = np.isclose(b, upper, rtol=1e-12, atol=tol)
    tight[i] |= np.isclose(b[i], b[j] + brake, rtol=1e-12, atol=tol)
    if p.options.accel_limited:
        assert np.all(b[j] - b[i] <= acc + tol)
        tight[j] |= np.isclose(b[j], b[i] + acc, rtol=1e-12, atol=tol)
    assert np.all(tight), np.flatnonzero(~tight)


@settings(max_examples=60)
@given(problems())
def test_dp_profile_is_feasible_and_maximal(p):
    _assert_greatest_feasible(p, greatest_profile_sq(p))
    dp = safe_target_mps(p)
    assert np.all(dp <= p.local_limit_mps())


@settings(max_examples=40)
@given(problems(closed=True))
def test_closed_lap_is_periodic_and_equals_fixed_point_iteration(p):
    b = greatest_profile_sq(p)
    _assert_greatest_feasible(p, b)
    # independent route: iterate the Bellman map from the upper bound to its fixed point
    u, c, a = p.upper_bound_sq(), p.braking_rhs_m2ps2, p.accel_rhs_m2ps2
    x = u.copy()
    for _ in range(4 * p.n + 10):  # Jacobi sweeps: each moves information one point
        nxt = np.minimum(u, np.roll(x, -1) + c)
        if p.options.accel_limited:
            nxt = np.minimum(nxt, np.roll(x, 1) + np.roll(a, 1))
        x = nxt
    np.testing.assert_allclose(b, x, rtol=1e-12, atol=1e-9)


def test_limiting_index_and_braking_distance_by_brute_force(assets):
    for config, track in all_cases(assets):
        p = build_problem(config, track)
        res = solve_dp(p, "max")
        u, c = p.upper_bound_sq(), p.braking_rhs_m2ps2
        values = [u[j] + c[:j].sum() for j in range(p.n)]
        j_star = int(np.argmin(values))
        assert res.extras["limiting_index"] == j_star
        assert res.initial_speed_mps == pytest.approx(math.sqrt(values[j_star]), rel=1e-12)
        assert res.extras["braking_distance_m"] == pytest.approx(p.segment_length_m[:j_star].sum(), rel=1e-12)


def test_exact_start_above_dp0_is_infeasible(assets):
    p0 = build_problem(assets.configurations()[0], assets.tracks[0])
    dp0 = solve_dp(p0, "max").initial_speed_mps
    p = build_problem(assets.configurations()[0], assets.tracks[0], SpeedOptions(start="exactly", initial_speed_mps=dp0 + 1))
    res = solve_dp(p, "max")
    assert res.status == "infeasible" and "initial speed above the maximum safe speed" in res.message
    p = build_problem(assets.configurations()[0], assets.tracks[0], SpeedOptions(start="exactly", initial_speed_mps=dp0 - 1))
    assert solve_dp(p, "max").initial_speed_mps == pytest.approx(dp0 - 1, rel=1e-12)


def test_extension_steps_reduce_to_the_linear_model_without_drag_and_power(assets):
    p = build_problem(assets.configurations()[0], assets.tracks[0])
    brake, accel = extension_steps(p)
    for k in (0, 10, 300):
        assert brake(400.0, k) == pytest.approx(400.0 + p.braking_rhs_m2ps2[k], rel=1e-14)
        assert accel(400.0, 0.0, k)[0] == pytest.approx(400.0 + p.accel_rhs_m2ps2[k], rel=1e-14)


def test_drag_slows_acceleration_and_helps_braking():
    xy = np.column_stack([np.linspace(0, 1000, 11), np.zeros(11)])
    plain = build_problem(car(), Track("s", xy), SpeedOptions(accel_limited=True))
    drag = build_problem(car(), Track("s", xy), SpeedOptions(accel_limited=True, drag_coeff_kg_per_m=0.5))
    bp, ap = extension_steps(plain)
    bd, ad = extension_steps(drag)
    assert ad(900.0, 0.0, 0)[0] < ap(900.0, 0.0, 0)[0] and bd(900.0, 0) > bp(900.0, 0)
    power = build_problem(car(), Track("s", xy), SpeedOptions(accel_limited=True, power_w=100e3))
    _, apow = extension_steps(power)
    # from 50 m/s over d = 100 m the average-power row F d <= P t binds (m alpha would allow far
    # more): (x² - 2500)(50 + x) m / (2 d) = 2 P, a cubic in x = v_j; its real root, by numpy
    m, d, p_w = 1500.0, 100.0, 100e3
    roots = np.roots([1.0, 50.0, -2500.0, -2500.0 * 50 - 4 * p_w * d / m])
    x = max(r.real for r in roots if abs(r.imag) < 1e-9)
    assert apow(2500.0, 0.0, 0)[0] == pytest.approx(x * x, rel=1e-14)


@settings(max_examples=40)
@given(p=st.booleans().flatmap(lambda closed: problems(closed=closed)))
def test_limiting_corner_is_the_nearest_argmin_of_bound_plus_braking_distance(p):
    """j* (solve_dp, limiting_point: the first point of the braking chain on its bound) against its
    closed form on the linear model: the nearest j >= 0 attaining min_j (U_j + S_j), S_j the
    braking budget 2 beta (d_0 + ... + d_{j-1}) (never past argmin U, also on a closed lap)."""
    j_star = solve_dp(p, "max").extras["limiting_index"]
    upper = p.upper_bound_sq()
    assert j_star == limiting_point(upper, p.braking_rhs_m2ps2, p.closed)
    budget = np.concatenate([[0.0], np.cumsum(p.braking_rhs_m2ps2)])[: p.n]
    reach = upper + budget
    # the prefix sums round differently from the chain: j* attains the minimum to 1e-12 (which of
    # two points within rounding of each other comes first is the hand examples' business)
    assert reach[j_star] <= reach.min() * (1 + 1e-12)


@pytest.mark.parametrize("options", [SpeedOptions(), SpeedOptions(accel_limited=True),
                                     SpeedOptions(accel_limited=True, closed=True),
                                     SpeedOptions(start="exactly", initial_speed_mps=25.0),
                                     SpeedOptions(accel_limited=True, start="at_most", initial_speed_mps=10.0)])
def test_batch_equals_one_by_one(assets, options):
    """The fused batch kernel (bounds, passes, speeds, lap, j*) against solve_dp per problem."""
    for track in assets.tracks:
        problems = build_problems(assets.configurations(), track, options)
        for kind in ("max", "time"):
            for batch, p in zip(solve_dp_batch(problems, kind), problems, strict=True):
                one = solve_dp(p, kind)
                assert (batch.status, batch.message, batch.extras) == (one.status, one.message, one.extras)
                if one.speed_mps is not None:
                    np.testing.assert_array_equal(batch.speed_mps, one.speed_mps)
                    assert batch.lap_time_s == one.lap_time_s  # one lap-time route: _kernels.lap_time_s


def test_batch_runs_extension_problems_one_by_one_and_refuses_mixed_geometry(assets):
    configs = assets.configurations()[:3]
    cherry, highway = assets.track("Cherry"), assets.track("Highway")
    lap = build_problem(configs[0], cherry, SpeedOptions(accel_limited=True, combined_grip=True))
    mixed = [*build_problems(configs, cherry), lap]
    got = solve_dp_batch(mixed, "time")
    np.testing.assert_array_equal(got[-1].speed_mps, solve_dp(lap, "time").speed_mps)
    with pytest.raises(SolverError, match="share one geometry"):
        solve_dp_batch([build_problem(configs[0], cherry), build_problem(configs[0], highway)])


@settings(max_examples=300, deadline=None)
@given(arrays, st.integers(2, 9), st.booleans())
def test_chunked_parallel_passes_equal_the_sequential_ones_bitwise(ua, parts, closed):
    upper, c = ua
    c = c if closed else c[:-1]  # one segment per point on a lap, one fewer on an open line
    b = backward_sq(upper, c, closed, parts=1)
    np.testing.assert_array_equal(backward_sq(upper, c, closed, parts=parts), b)
    np.testing.assert_array_equal(b, backward_loop_linear_sq(upper, c, closed))
    f = forward_sq(b, c / 3, closed, parts=1)
    np.testing.assert_array_equal(forward_sq(b, c / 3, closed, parts=parts), f)
    np.testing.assert_array_equal(f, forward_loop_linear_sq(b, c / 3, closed))


def test_passes_write_into_a_given_output_and_refuse_a_wrong_one():
    upper, c = np.array([400.0, 100.0, 900.0, 250.0]), np.array([100.0, 200.0, 50.0, 80.0])
    out = np.full(4, np.nan)
    got = backward_sq(upper, c, True, out=out)
    assert got is out
    np.testing.assert_array_equal(out, backward_loop_linear_sq(upper, c, True))
    fwd = np.full(4, np.nan)
    assert forward_sq(out, c / 2, True, out=fwd) is fwd
    np.testing.assert_array_equal(fwd, forward_loop_linear_sq(out, c / 2, True))
    for bad in (np.empty(3), np.empty(4, dtype=np.float32), np.empty(8)[::2]):
        with pytest.raises(ValueError, match="out must be"):
            backward_sq(upper, c, True, out=bad)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.sampled_from([0.0, 1.0, 2.0, 3.0]), min_size=1, max_size=60), st.integers(1, 9))
def test_chunked_argmin_is_the_first_smallest(values, parts):
    from apexdp_opt import _kernels as kern
    a = np.array(values)
    assert kern._argmin_chunked(a, parts) == int(np.argmin(a)) == kern._argmin(a)


def test_chunk_chooser_follows_the_measured_faster_mode_and_keeps_trying_the_other():
    from apexdp_opt.chunking import ChunkChooser

    choice = ChunkChooser()
    picks = []
    for _ in range(2 * ChunkChooser.WINDOW):  # both modes measured first, alternately
        chunks = choice.parallel()
        picks.append(chunks)
        choice.record(chunks, 1.0 if chunks else 3.0)  # chunks 3x faster (an idle machine)
    assert picks.count(True) == picks.count(False) == ChunkChooser.WINDOW
    after = [choice.parallel() for _ in range(ChunkChooser.EXPLORE * 2)]
    assert after.count(False) == 2  # sequential only on the exploring calls
    for _ in range(ChunkChooser.WINDOW):  # the machine got busy: chunks now 10x slower than before
        choice.record(True, 10.0)
    assert not choice.parallel()


@settings(max_examples=60)
@given(p=st.booleans().flatmap(lambda closed: problems(closed=closed)), data=st.data())
def test_lap_time_is_the_correctly_rounded_sum_of_segment_times(p, data):
    """problem.lap_time_s (compensated) against math.fsum of segment_time_s (the exactly rounded
    sum of the rounded terms): within one rounding; inf where the car stands still."""
    v = np.array(data.draw(st.lists(st.floats(0.5, 300.0), min_size=p.n, max_size=p.n)))
    exact = math.fsum(p.segment_time_s(v[p.seg_from], v[p.seg_to]))
    assert abs(p.lap_time_s(v) - exact) <= 2 * np.finfo(float).eps * exact
    v[p.seg_from[0]] = v[p.seg_to[0]] = 0.0
    assert p.lap_time_s(v) == math.inf


def test_lap_time_stays_correctly_rounded_at_a_million_segments():
    """Where a plain running sum drifts (10^6 positive terms: ~1e-13 relative), the compensated
    one stays within one rounding of math.fsum."""
    rng = np.random.default_rng(7)
    n = 1_000_000
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    p = build_problem(car(), Track("ring", 500.0 * np.column_stack([np.cos(t), np.sin(t)]), closed=True))
    v = rng.uniform(20.0, 80.0, n)
    exact = math.fsum(p.segment_time_s(v[p.seg_from], v[p.seg_to]))
    assert abs(p.lap_time_s(v) - exact) <= 2 * np.finfo(float).eps * exact
