"""The structured interior-point method (formulations/ipm.py, ipm_kkt.py, ipm_cones.py): its Newton
solve against a sparse direct solve of the same system built independently, its NT scaling against
the defining identity, its optima against Clarabel's certified intervals, its statuses on inputs
where the answer is known."""
from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spl
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from apexdp_opt import SpeedOptions, Track, build_problem, solve
from apexdp_opt.errors import SolverError
from apexdp_opt.formulations import ipm
from apexdp_opt.formulations import ipm_cones as cone_ops
from apexdp_opt.formulations.conic import build
from apexdp_opt.formulations.ipm_kkt import KKTSolver, structure_of
from apexdp_opt.references import stadium_points
from conftest import car, racing_lines
from test_lap import lap_problems

J = np.diag([1.0, -1.0, -1.0])

ROW_FAMILIES = {  # each row family of conic.build present or absent
    "braking only": {},
    "accel": {"accel_limited": True},
    "ellipses": {"accel_limited": True, "combined_grip": True},
    "drag and power": {"accel_limited": True, "drag_coeff_kg_per_m": 0.3, "power_w": 150e3},
    "all": {"accel_limited": True, "combined_grip": True, "drag_coeff_kg_per_m": 0.3, "power_w": 150e3},
}
STARTS = [{"start": "free"}, {"start": "at_most", "initial_speed_mps": 15.0},
          {"start": "exactly", "initial_speed_mps": 5.0}]


@st.composite
def structured_problems(draw):
    closed = draw(st.booleans())
    xy = draw(racing_lines(closed=closed, max_points=30))
    options = dict(ROW_FAMILIES[draw(st.sampled_from(sorted(ROW_FAMILIES)))])
    options.update(draw(st.sampled_from(STARTS)))
    if "drag_coeff_kg_per_m" in options:  # within k_d < m / d_max
        d_max = float(np.max(np.hypot(*np.diff(np.vstack([xy, xy[:1]]) if closed else xy, axis=0).T)))
        options["drag_coeff_kg_per_m"] = min(options["drag_coeff_kg_per_m"], 500.0 / d_max)
    problem = build_problem(car(mass=1000.0, grip=1.2, beta=10.0, alpha=6.0, downforce=1.0),
                            Track("random", xy, closed=closed), SpeedOptions(**options))
    return problem, draw(st.sampled_from(["max", "time"]))


def _interior(rng: np.random.Generator, n_lin: int, n_soc: int) -> np.ndarray:
    soc = rng.normal(size=(n_soc, 3))
    soc[:, 0] = np.hypot(soc[:, 1], soc[:, 2]) + rng.uniform(1e-3, 2.0, n_soc)
    return np.concatenate([rng.uniform(1e-3, 3.0, n_lin), soc.ravel()])


def _dense_w(sc: ipm.Scaling) -> list[np.ndarray]:
    """Each cone's W as a dense 3 x 3 matrix, from its stated form beta (2 w wᵀ - J)."""
    return [b * (2 * np.outer(w, w) - J) for w, b in zip(sc.w_soc, sc.beta, strict=True)]


def test_nt_scaling_maps_z_and_s_to_the_same_point():
    """The defining identity of the NT scaling: λ = W z = W⁻¹ s, with W symmetric positive definite
    (W built densely from its stated form); on a nonnegative entry W² = s / z."""
    rng = np.random.default_rng(3)
    cones = ipm.Cones(5, 7)
    s, z = _interior(rng, 5, 7), _interior(rng, 5, 7)
    sc = ipm.Scaling.of(cones, s, z)
    np.testing.assert_allclose(1 / sc.d_lin, s[:5] / z[:5], rtol=1e-14)
    for w, s_c, z_c in zip(_dense_w(sc), s[5:].reshape(-1, 3), z[5:].reshape(-1, 3), strict=True):
        assert np.all(np.linalg.eigvalsh(w) > 0)
        np.testing.assert_allclose(w @ z_c, np.linalg.solve(w, s_c), rtol=1e-12, atol=1e-12)


def test_the_right_hand_sides_use_lambda_as_w_z():
    """The kernels form λ = W z where they need it: −λ∘λ and λ \\ d_s against λ from the dense W."""
    rng = np.random.default_rng(5)
    n_lin, n_soc = 4, 6
    cones = ipm.Cones(n_lin, n_soc)
    s, z = _interior(rng, n_lin, n_soc), _interior(rng, n_lin, n_soc)
    sc = ipm.Scaling.of(cones, s, z)
    lam = np.concatenate([np.sqrt(s[:n_lin] * z[:n_lin])] + [w @ z_c for w, z_c in zip(_dense_w(sc),
                                                                                      z[n_lin:].reshape(-1, 3),
                                                                                      strict=True)])
    out = np.empty_like(s)
    cone_ops.complementarity_rhs(s, z, sc.w_soc, sc.beta, s, z, 0.0, False, n_lin, out)
    jordan = np.concatenate([lam[:n_lin] ** 2] + [np.array([c @ c, 2 * c[0] * c[1], 2 * c[0] * c[2]])
                                                  for c in lam[n_lin:].reshape(-1, 3)])
    np.testing.assert_allclose(out, -jordan, rtol=1e-12, atol=1e-12)
    d_s, rz = rng.normal(size=len(s)), np.zeros(len(s))
    cone_ops.newton_rhs(s, z, sc.d_lin, sc.w_soc, sc.beta, rz, d_s, n_lin, out)  # W⁻¹ (λ \\ d_s)
    for k, (w, c) in enumerate(zip(_dense_w(sc), lam[n_lin:].reshape(-1, 3), strict=True)):
        arrow = np.array([[c[0], c[1], c[2]], [c[1], c[0], 0.0], [c[2], 0.0, c[0]]])  # λ ∘ u = arrow(λ) u
        at = n_lin + 3 * k
        np.testing.assert_allclose(out[at:at + 3], np.linalg.solve(w, np.linalg.solve(arrow, d_s[at:at + 3])),
                                   rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(out[:n_lin], d_s[:n_lin] / lam[:n_lin] / np.sqrt(s[:n_lin] / z[:n_lin]), rtol=1e-13)


def _inside(v: np.ndarray, n_lin: int) -> bool:
    soc = v[n_lin:].reshape(-1, 3)
    return bool(np.all(v[:n_lin] >= 0) and np.all(soc[:, 0] >= np.hypot(soc[:, 1], soc[:, 2])))


@settings(max_examples=80, deadline=None)
@given(st.integers(0, 2 ** 31), st.sampled_from([np.inf, 1.0, 1e-3]))
def test_max_step_is_the_step_to_the_cone_boundary(seed, cap):
    """max_step against the definition, checked by membership: x + alpha d inside just short of the
    step and, where it is below the cap, outside just beyond it; the cap never exceeded. Several
    pairs share one step (the smallest), as the method asks for s and z together."""
    rng = np.random.default_rng(seed)
    n_lin, n_soc = int(rng.integers(0, 6)), int(rng.integers(0, 6))
    cones = ipm.Cones(n_lin, n_soc)
    pairs = [(_interior(rng, n_lin, n_soc), rng.normal(size=n_lin + 3 * n_soc) * rng.uniform(0.1, 10.0))
             for _ in range(2)]
    if rng.uniform() < 0.3:  # a direction that never leaves
        pairs[1] = (pairs[1][0], _interior(rng, n_lin, n_soc))
    alpha = cones.max_step(tuple(pairs), cap)
    assert 0 < alpha <= cap
    if np.isfinite(alpha):
        assert all(_inside(x + alpha * (1 - 1e-7) * d, n_lin) for x, d in pairs)
    if alpha < cap:
        assert not all(_inside(x + alpha * (1 + 1e-6) * d, n_lin) for x, d in pairs)
    each = [cones.max_step(((x, d),)) for x, d in pairs]
    assert alpha == pytest.approx(min(cap, *each), rel=1e-12)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(structured_problems(), st.integers(0, 2 ** 31))
def test_the_structured_newton_solve_equals_a_sparse_direct_solve(case, seed):
    problem, kind = case
    conic = build(problem, kind)
    kkt_st = structure_of(conic, problem.n, problem.closed)
    rows = ipm.split_rows(conic, kkt_st)
    rng = np.random.default_rng(seed)
    cones = ipm.Cones(kkt_st.n_lin, kkt_st.n_soc)
    sc = ipm.Scaling.of(cones, _interior(rng, cones.n_lin, cones.n_soc), _interior(rng, cones.n_lin, cones.n_soc))
    delta = 1e-9
    solver = KKTSolver(kkt_st, delta)
    assert solver.factor(sc.d_lin, sc.w_soc, sc.beta)
    # the same system built independently: scipy's G and Aeq, each cone's (WᵀW)⁻¹ inverted densely
    g = conic.csr[rows.cone_rows]
    m = sp.block_diag([sp.diags(sc.d_lin)] + [np.linalg.inv(w.T @ w) for w in _dense_w(sc)])
    h = g.T @ m @ g + delta * sp.eye(g.shape[1])
    aeq = conic.csr[rows.zero_rows]
    kkt = sp.bmat([[h, aeq.T], [aeq, None]], format="csc")
    f, e = rng.normal(size=g.shape[1]), rng.normal(size=aeq.shape[0])
    dx, dy = solver.solve(kkt_st.to_perm(f), e)
    dx = kkt_st.from_perm(dx)
    ref = spl.spsolve(kkt, np.concatenate([f, e]))
    scale = np.max(np.abs(ref))
    np.testing.assert_allclose(np.concatenate([dx, dy]), ref, rtol=0, atol=1e-7 * scale)
    # and the residual of the system itself is at rounding level
    residual = kkt @ np.concatenate([dx, dy]) - np.concatenate([f, e])
    assert np.max(np.abs(residual)) <= 1e-8 * max(1.0, np.max(np.abs(f)))


def test_products_with_g_equal_scipys(lap_problem):
    conic = build(lap_problem, "time")
    kkt_st = structure_of(conic, lap_problem.n, lap_problem.closed)
    rows = ipm.split_rows(conic, kkt_st)
    rng = np.random.default_rng(1)
    x, v = rng.normal(size=conic.a.shape[1]), rng.normal(size=len(rows.cone_rows))
    g = conic.csr[rows.cone_rows]
    np.testing.assert_allclose(kkt_st.g_mul(kkt_st.to_perm(x)), g @ x, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(kkt_st.from_perm(kkt_st.gt_mul(v)), g.T @ v, rtol=1e-13, atol=1e-13)


def test_the_residuals_pass_equals_scipys(lap_problem):
    """update_residuals: the step on s and z, then rz = G x + s - h, rx = q + Gᵀ z, sᵀz and max |rz|
    against scipy's products on the same rows; a NaN in x comes out as a NaN max (the method's
    NumericalError), as it does from max_abs."""
    conic = build(lap_problem, "time")
    kkt_st = structure_of(conic, lap_problem.n, lap_problem.closed)
    rows = ipm.split_rows(conic, kkt_st)
    g = conic.csr[rows.cone_rows][:, kkt_st.order]
    rng = np.random.default_rng(2)
    m, n = kkt_st.n_rows, kkt_st.n_cols
    x, q = rng.normal(size=n), rng.normal(size=n)
    s, z, ds, dz = (rng.normal(size=m) for _ in range(4))
    s0, z0, alpha = s.copy(), z.copy(), 0.37
    rz, rx = np.empty(m), np.empty(n)
    gap, worst = kkt_st.update_residuals(alpha, ds, dz, s, z, x, rows.h, q, rz, rx)
    np.testing.assert_allclose(s, s0 + alpha * ds, rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(z, z0 + alpha * dz, rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(rz, g @ x + s - rows.h, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(rx, q + g.T @ z, rtol=1e-12, atol=1e-12)
    assert gap == pytest.approx(float(s @ z), rel=1e-12) and worst == np.max(np.abs(rz))
    x[0] = np.nan
    assert math.isnan(kkt_st.update_residuals(0.0, ds, dz, s, z, x, rows.h, q, rz, rx)[1])
    assert math.isnan(cone_ops.max_abs(np.array([1.0, -3.0, np.nan, 2.0])))
    assert cone_ops.max_abs(np.array([1.0, -3.0, 2.0])) == 3.0 and cone_ops.max_abs(np.zeros(0)) == 0.0


@pytest.fixture(scope="module")
def lap_problem():
    xy = stadium_points(200.0, 60.0, 5.0)
    config = car(mass=1500.0, grip=1.2, beta=13.0, alpha=8.0, downforce=1.0)
    return build_problem(config, Track("stadium", xy, closed=True),
                         SpeedOptions(accel_limited=True, combined_grip=True, drag_coeff_kg_per_m=0.4, power_w=300e3))


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(lap_problems())
def test_its_optimum_lies_in_clarabels_certified_interval(p):
    ours, theirs = solve(p, "structured", "time"), solve(p, "clarabel-direct", "time")
    if not theirs.certified:
        return  # nothing proven to compare with
    assert ours.status == "solved" and ours.certified, ours.message
    a, b = ours.extras["proof"], theirs.extras["proof"]
    assert max(a.lower, b.lower) <= min(a.upper, b.upper)  # the two proven intervals overlap
    assert b.lower <= ours.lap_time_s * (1 + 1e-9) and ours.lap_time_s >= b.lower


def test_the_exact_arc_stadium_is_certified():
    """Where Clarabel ends AlmostSolved (test_certify), this method is certified too."""
    config = car(mass=1500.0, grip=1.2, beta=13.0, alpha=8.0, downforce=1.0)
    p = build_problem(config, Track("stadium", stadium_points(200.0, 60.0, 1.0), closed=True),
                      SpeedOptions(accel_limited=True, combined_grip=True))
    res, ref = solve(p, "structured", "time"), solve(p, "clarabel-direct", "time")
    assert res.success and res.certified and res.extras["proof"].width_rel <= 1e-7
    assert max(res.extras["proof"].lower, ref.extras["proof"].lower) <= min(res.extras["proof"].upper,
                                                                            ref.extras["proof"].upper)


def test_the_corrector_keeps_iterations_few(lap_problem):
    """Mehrotra's predictor-corrector: on this lap 20-30 iterations (measured 24); without the
    second-order correction the same tolerances take far more."""
    res = solve(lap_problem, "structured", "time")
    assert res.success and res.iterations <= 32, res.iterations


@pytest.mark.parametrize("name, xy, options, status", [
    ("a straight line", np.column_stack([np.linspace(0, 500, 60), np.zeros(60)]), {"accel_limited": True}, "solved"),
    ("tiny grip", stadium_points(100.0, 30.0, 4.0), {"accel_limited": True, "combined_grip": True}, "solved"),
    ("an exact start above the safe speed", stadium_points(100.0, 30.0, 4.0),
     {"accel_limited": True, "start": "exactly", "initial_speed_mps": 80.0}, "infeasible"),
    ("an exact start below the safe speed", stadium_points(100.0, 30.0, 4.0),
     {"accel_limited": True, "combined_grip": True, "start": "exactly", "initial_speed_mps": 10.0}, "solved"),
])
def test_degenerate_inputs_get_the_right_status(name, xy, options, status):
    grip = 0.02 if name == "tiny grip" else 1.2
    closed = name != "a straight line" and "start" not in options
    p = build_problem(car(mass=1200.0, grip=grip, beta=10.0, alpha=6.0, downforce=0.5),
                      Track(name, xy, closed=closed), SpeedOptions(**options))
    for kind in ("max", "time"):
        res, dp = solve(p, "structured", kind), solve(p, "dp", kind)
        assert res.status == status, (name, kind, res.message)
        if status == "solved":
            assert res.certified
            value = res.lap_time_s if kind == "time" else res.initial_speed_mps
            ref = dp.lap_time_s if kind == "time" else dp.initial_speed_mps
            # on the linear model the DP is the optimum (MODEL.md §5); with the ellipses it is an upper bound
            if not options.get("combined_grip"):
                assert value == pytest.approx(ref, rel=1e-7)


def test_a_start_at_rest_is_never_passed_off_as_solved():
    """b_0 = 0 makes the first time cone degenerate (r_0 = 0): Clarabel ends with a 1.4e-5 wide
    interval there and this method with NumericalError (measured); neither may call it solved, and
    P_max's optimum 0 has no relative width to certify."""
    p = build_problem(car(mass=1200.0, grip=1.2, beta=10.0, alpha=6.0, downforce=0.5),
                      Track("stadium", stadium_points(100.0, 30.0, 4.0)),
                      SpeedOptions(accel_limited=True, combined_grip=True, start="exactly", initial_speed_mps=0.0))
    for kind in ("max", "time"):
        res = solve(p, "structured", kind)
        assert res.status != "solved" or res.certified, res.message
        assert res.status == "solved" or "not counted" in res.message or "failed" in res.message, res.message


def test_every_point_at_its_bound_is_the_dp_profile():
    """A circle: every point's lateral bound binds (constant L, no braking needed)."""
    theta = np.linspace(0, 2 * np.pi, 120, endpoint=False)
    p = build_problem(car(mass=1200.0, grip=1.1, beta=10.0, alpha=6.0, downforce=0.5),
                      Track("circle", np.column_stack([50 * np.cos(theta), 50 * np.sin(theta)]), closed=True),
                      SpeedOptions(accel_limited=True))
    res = solve(p, "structured", "time")
    assert res.success and res.certified
    np.testing.assert_allclose(res.speed_mps, np.sqrt(p.limit_sq()), rtol=1e-6)


def test_a_matrix_without_the_per_point_structure_is_refused(lap_problem):
    conic = build(lap_problem, "time")
    a = conic.a.tolil()
    a[conic.blocks["bound"].start + 1, lap_problem.n // 2] = 1.0  # point 1's bound row coupled to a far point
    bad = type(conic)(conic.kind, conic.unit_mps, conic.q, a.tocsc(), conic.h, conic.cones, conic.blocks,
                      conic.block_cones, conic.columns)
    with pytest.raises(SolverError, match="couple columns .* apart"):
        structure_of(bad, lap_problem.n, lap_problem.closed)


def test_a_cone_touching_more_columns_than_the_kernels_take_is_refused(lap_problem):
    conic = build(lap_problem, "time")
    a = conic.a.tolil()
    t0 = conic.columns["t"]
    a[conic.blocks["time"].start, t0 + 1] = 1.0  # segment 0's time cone also touches t_1, one segment on
    bad = type(conic)(conic.kind, conic.unit_mps, conic.q, a.tocsc(), conic.h, conic.cones, conic.blocks,
                      conic.block_cones, conic.columns)
    with pytest.raises(SolverError, match="touches 4 columns"):
        structure_of(bad, lap_problem.n, lap_problem.closed)


def test_cones_other_than_the_method_takes_or_out_of_block_order_are_refused(lap_problem):
    """The cone families are read off the row blocks: a block of another cone, or a nonnegative
    block after the second-order ones, is refused by name."""
    conic = build(lap_problem, "time")

    def altered(blocks: dict, block_cones: dict):
        return type(conic)(conic.kind, conic.unit_mps, conic.q, conic.a, conic.h, conic.cones, blocks, block_cones,
                           conic.columns)

    with pytest.raises(SolverError, match="3-dimensional second-order cones"):
        structure_of(altered(conic.blocks, conic.block_cones | {"time": "soc4"}), lap_problem.n, lap_problem.closed)
    last = conic.blocks["time"]
    with pytest.raises(SolverError, match="must come last"):
        structure_of(altered(conic.blocks | {"bound": slice(last.start, last.start + 3)}, conic.block_cones),
                     lap_problem.n, lap_problem.closed)


def test_an_iteration_limit_is_reported_not_passed_off(lap_problem):
    res = solve(lap_problem, "structured", "time", settings={"max_iter": 5})
    assert res.status != "solved" and res.solver_status == "MaxIterations" and res.speed_mps is None


def test_the_gap_study_takes_it_and_agrees_with_clarabel(shared, tmp_path):
    """experiments/gap.py --method structured: certified, its interval overlapping Clarabel's."""
    import json
    import sys

    from conftest import REPO

    sys.path.insert(0, str(REPO / "experiments"))
    import gap

    rows = {}
    for method in ("structured", "clarabel-direct"):
        out = tmp_path / method
        assert gap.main(["--racetracks", str(shared / "racetracks"), "--track", "Spielberg", "--factors", "1",
                         "--method", method, "--quiet", "--out", str(out)]) == 0
        (row,) = json.loads((out / "gap.json").read_text())["rows"]
        assert row["method"] == method and row["certified"], row
        rows[method] = row
    a, b = rows["structured"], rows["clarabel-direct"]
    assert max(a["lap_time_lower_s"], b["lap_time_lower_s"]) <= min(a["lap_time_upper_s"], b["lap_time_upper_s"])


def test_the_dp_start_saves_iterations(lap_problem):
    """The warm start from the DP's profile (the default) against the cold start of CVXOPT's rule,
    same problem: fewer iterations, the same certified optimum."""
    warm = solve(lap_problem, "structured", "time")
    cold = solve(lap_problem, "structured", "time", settings={"warm_start": 0})
    assert warm.certified and cold.certified
    assert warm.iterations < cold.iterations, (warm.iterations, cold.iterations)
    a, b = warm.extras["proof"], cold.extras["proof"]
    assert max(a.lower, b.lower) <= min(a.upper, b.upper)


def test_a_refined_step_satisfies_the_newton_equations(lap_problem):
    """Refinement against a factorisation regularised by δ = 1e-3 (its corrections far above
    rounding; eight of them): Δs and Δz take every correction of Δx with it, so G Δx + Δs = -rz
    holds to rounding whatever the corrections did (dropping one update of Δs: off by 0.17)."""
    conic = build(lap_problem, "time")
    kkt_st = structure_of(conic, lap_problem.n, lap_problem.closed)
    rows = ipm.split_rows(conic, kkt_st)
    rng = np.random.default_rng(7)
    cones = ipm.Cones(kkt_st.n_lin, kkt_st.n_soc)
    sc = ipm.Scaling.of(cones, _interior(rng, cones.n_lin, cones.n_soc), _interior(rng, cones.n_lin, cones.n_soc))
    newton = ipm._Newton(rows, kkt_st, 1e-3, 8, 0.0)
    assert newton.factor(sc)
    rx, rz = rng.normal(size=kkt_st.n_cols), rng.normal(size=kkt_st.n_rows)
    ry = rng.normal(size=kkt_st.n_eq)
    d_s = -rng.uniform(0.5, 2.0, kkt_st.n_rows)
    dx, dz, ds = np.empty(kkt_st.n_cols), np.empty(kkt_st.n_rows), np.empty(kkt_st.n_rows)
    newton.step(rx, ry, rz, d_s, dx, dz, ds)
    g = conic.csr[rows.cone_rows][:, kkt_st.order]
    np.testing.assert_allclose(g @ dx + ds, -rz, rtol=0, atol=1e-12 * np.max(np.abs(rz)))
