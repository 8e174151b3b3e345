"""The structured interior-point method (formulations/ipm.py, ipm_kkt.py, ipm_cones.py): its Newton
solve against a sparse direct solve of the same system built independently, its NT scaling against
the defining identity, its optima against Clarabel's certified intervals, its statuses on inputs
where the answer is known."""
from __future__ import annotations

import math
from types import SimpleNamespace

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
from apexdp_opt.formulations import ipm_kkt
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


def _arrow(lam: np.ndarray, n_lin: int) -> np.ndarray:
    """The matrix of u -> λ ∘ u (diag(λ) on nonnegative entries, [[l0, l1ᵀ], [l1, l0 I]] on a cone)."""
    blocks = [sp.diags(lam[:n_lin])] + [np.array([[c[0], c[1], c[2]], [c[1], c[0], 0.0], [c[2], 0.0, c[0]]])
                                         for c in lam[n_lin:].reshape(-1, 3)]
    return sp.block_diag(blocks).toarray()


def _jordan(u: np.ndarray, v: np.ndarray, n_lin: int) -> np.ndarray:
    return _arrow(u, n_lin) @ v


@pytest.mark.parametrize("closed", [False, True])
def test_the_predictor_and_corrector_solve_the_newton_equations(closed):
    """The three passes and the band solves against CVXOPT's Newton system written out densely from
    its definition (W per cone from its stated form, λ = W z, no NT identity used):
    Gᵀ Δz + Aeqᵀ Δy = -rx, Aeq Δx = -ry, G Δx + Δs = -rz, λ ∘ (W Δz + W⁻¹ Δs) = d_s, with
    d_s = -λ∘λ (affine) and -λ∘λ + σμ e - (W⁻¹ Δs_a) ∘ (W Δz_a) (combined); the affine step's
    length against max_step on the reference's (Δs_a, Δz_a). An open problem with an exact start
    (Aeq present) and a closed lap (the border). Each step's length against max_step on the
    reference's directions."""
    xy = stadium_points(120.0, 40.0, 6.0)
    options = SpeedOptions(accel_limited=True, combined_grip=True, drag_coeff_kg_per_m=0.3, power_w=150e3,
                           **({} if closed else {"start": "exactly", "initial_speed_mps": 12.0}))
    problem = build_problem(car(mass=1200.0, grip=1.2, beta=10.0, alpha=6.0, downforce=0.5),
                            Track("stadium", xy, closed=closed), options)
    conic = build(problem, "time")
    kkt_st = structure_of(conic, problem.n, problem.closed)
    rows = ipm.split_rows(conic, kkt_st)
    n_lin, n_soc, m, n = kkt_st.n_lin, kkt_st.n_soc, kkt_st.n_rows, kkt_st.n_cols
    rng = np.random.default_rng(11 + closed)
    cones = ipm.Cones(n_lin, n_soc)
    s, z = _interior(rng, n_lin, n_soc), _interior(rng, n_lin, n_soc)
    x, y, q = rng.normal(size=n), rng.normal(size=kkt_st.n_eq), rng.normal(size=n)
    newton = ipm._Newton(rows, kkt_st, cones, 1e-12, 0, 0.0)
    rx, dx, dz, ds = np.empty(n), np.empty(n), np.empty(m), np.empty(m)
    newton.scale(0.0, ds, dz, s, z, x, y, q, rx)
    ry = rows.aeq @ x - rows.beq
    alpha_a = newton.affine(ry, dx)
    dx_a = dx.copy()
    sigma_mu = 0.3 * float(s @ z) / cones.degree
    dy, step, finite = newton.combined(sigma_mu, rx, ry, dx, dz, ds, np.inf, refine=False)
    assert finite
    # the reference, built from scipy's G and the dense W
    g = conic.csr[rows.cone_rows][:, kkt_st.order].toarray()
    aeq = rows.aeq.toarray()
    sc = ipm.Scaling.of(cones, s, z)
    w = sp.block_diag([sp.diags(np.sqrt(s[:n_lin] / z[:n_lin]))] + _dense_w(sc)).toarray()
    lam = w @ z
    lw = _arrow(lam, n_lin)
    k = kkt_st.n_eq
    kkt = np.block([[np.zeros((n, n)), aeq.T, g.T, np.zeros((n, m))],
                    [aeq, np.zeros((k, k)), np.zeros((k, m)), np.zeros((k, m))],
                    [g, np.zeros((m, k)), np.zeros((m, m)), np.eye(m)],
                    [np.zeros((m, n)), np.zeros((m, k)), lw @ w, lw @ np.linalg.inv(w)]])

    def reference(d_s):
        sol = np.linalg.solve(kkt, np.concatenate([-(q + g.T @ z + aeq.T @ y), -ry, -(g @ x + s - rows.h), d_s]))
        return sol[:n], sol[n:n + k], sol[n + k:n + k + m], sol[n + k + m:]

    e = np.concatenate([np.ones(n_lin), np.tile([1.0, 0.0, 0.0], n_soc)])
    ax, _, az, as_ = reference(-_jordan(lam, lam, n_lin))
    np.testing.assert_allclose(dx_a, ax, rtol=0, atol=1e-7 * np.max(np.abs(ax)))
    assert alpha_a == pytest.approx(cones.max_step(((s, as_), (z, az)), 1.0), rel=1e-6)
    d_s = -_jordan(lam, lam, n_lin) + sigma_mu * e - _jordan(np.linalg.solve(w, as_), w @ az, n_lin)
    cx, cy, cz, cs = reference(d_s)
    for ours, ref in ((dx, cx), (dz, cz), (ds, cs)):
        np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-7 * np.max(np.abs(ref)))
    assert step == pytest.approx(cones.max_step(((s, cs), (z, cz))), rel=1e-6)
    if k:
        np.testing.assert_allclose(dy, cy, rtol=0, atol=1e-7 * np.max(np.abs(cy)))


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
@given(structured_problems(), st.integers(0, 2 ** 31), st.sampled_from([0, 10 ** 9]))
def test_the_structured_newton_solve_equals_a_sparse_direct_solve(case, seed, split_min):
    """split_min 0: the band split in two wherever it is 15 columns or longer (band_split); 10^9: not."""
    problem, kind = case
    conic = build(problem, kind)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(ipm_kkt, "SPLIT_MIN_COLUMNS", split_min)
        kkt_st = structure_of(conic, problem.n, problem.closed)
    rows = ipm.split_rows(conic, kkt_st)
    rng = np.random.default_rng(seed)
    cones = ipm.Cones(kkt_st.n_lin, kkt_st.n_soc)
    sc = ipm.Scaling.of(cones, _interior(rng, cones.n_lin, cones.n_soc), _interior(rng, cones.n_lin, cones.n_soc))
    delta = 1e-9
    solver = KKTSolver(kkt_st, delta)
    solver.assemble(sc.d_lin, sc.w_soc, sc.beta)
    f = rng.normal(size=kkt_st.n_cols)
    f_perm = kkt_st.to_perm(f)
    forwarded = f_perm.copy()
    assert solver.factor(forwarded[:kkt_st.nb])  # the right-hand side forward-solved in the factor's sweep
    # the same system built independently: scipy's G and Aeq, each cone's (WᵀW)⁻¹ inverted densely
    g = conic.csr[rows.cone_rows]
    m = sp.block_diag([sp.diags(sc.d_lin)] + [np.linalg.inv(w.T @ w) for w in _dense_w(sc)])
    h = g.T @ m @ g + delta * sp.eye(g.shape[1])
    aeq = conic.csr[rows.zero_rows]
    kkt = sp.bmat([[h, aeq.T], [aeq, None]], format="csc")
    e = rng.normal(size=aeq.shape[0])
    dx, dy = solver.solve(f_perm, e)
    dx2, dy2 = solver.solve(forwarded, e, forwarded=True)
    np.testing.assert_allclose(dx2, dx, rtol=0, atol=1e-12 * np.max(np.abs(dx)))
    np.testing.assert_allclose(dy2, dy, rtol=0, atol=1e-12 * max(1.0, np.max(np.abs(dy), initial=0.0)))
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


def test_the_scale_pass_equals_its_parts_computed_apart(lap_problem, monkeypatch):
    """KKTStructure.scale_pass against each of its results formed apart: the step on s and z,
    rz = G x + s - h, rx = q + Gᵀ z, sᵀz and max |rz| by scipy's products; the scaling by
    Scaling.of (nt_scaling); H by KKTSolver.assemble; u = W⁻² rz - z and f = -rx - Gᵀ u, gs = Gᵀ s⁻¹
    with the dense W and s⁻¹ = J s / sᵀJs; a NaN in x comes out as a NaN max (the method's
    NumericalError), as it does from max_abs; a point outside the cone as not inside. The band
    split (B's entries by row)."""
    monkeypatch.setattr(ipm_kkt, "SPLIT_MIN_COLUMNS", 0)
    conic = build(lap_problem, "time")
    kkt_st = structure_of(conic, lap_problem.n, lap_problem.closed)
    rows = ipm.split_rows(conic, kkt_st)
    g = conic.csr[rows.cone_rows][:, kkt_st.order]
    rng = np.random.default_rng(2)
    n, n_lin, n_soc = kkt_st.n_cols, kkt_st.n_lin, kkt_st.n_soc
    cones = ipm.Cones(n_lin, n_soc)
    x, q = rng.normal(size=n), rng.normal(size=n)
    s0, z0 = _interior(rng, n_lin, n_soc), _interior(rng, n_lin, n_soc)
    ds, dz = _interior(rng, n_lin, n_soc), _interior(rng, n_lin, n_soc)  # steps that stay inside
    s, z, alpha = s0.copy(), z0.copy(), 0.37
    newton = ipm._Newton(rows, kkt_st, cones, 1e-9, 0, 0.0)
    # a previous iteration's H in the buffers: every entry the pass does not clear stays NaN
    newton.kkt.ab[:] = np.nan
    newton.kkt.e[:, :kkt_st.n_border_x] = np.nan
    rx = np.empty(n)
    ds0 = ds.copy()  # the pass writes u into ds (after stepping s with it)
    gap, hz, worst, inside = newton.scale(alpha, ds, dz, s, z, x, np.zeros(kkt_st.n_eq), q, rx)
    assert inside and newton.u is ds
    np.testing.assert_allclose(s, s0 + alpha * ds0, rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(z, z0 + alpha * dz, rtol=1e-15, atol=1e-15)
    rz = g @ x + s - rows.h  # not stored by the pass: its max, and u below, are of it
    np.testing.assert_allclose(rx, q + g.T @ z, rtol=1e-12, atol=1e-12)
    assert gap == pytest.approx(float(s @ z), rel=1e-12) and worst == pytest.approx(np.max(np.abs(rz)), rel=1e-12)
    assert hz == pytest.approx(float(rows.h @ z), rel=1e-12, abs=1e-12 * float(np.abs(rows.h) @ np.abs(z)))
    sc = ipm.Scaling.of(cones, s, z)
    for ours, ref in ((newton.sc.w_soc, sc.w_soc), (newton.sc.beta, sc.beta)):  # d_lin is not held: H shows it
        np.testing.assert_allclose(ours, ref, rtol=1e-13)
    apart = KKTSolver(kkt_st, 1e-9)
    apart.assemble(sc.d_lin, sc.w_soc, sc.beta)
    # ab's slots that hold an entry of H (band_split: by column above B, by row inside it)
    nb, split = kkt_st.nb, apart.split
    assert split < nb  # the band is split here
    j, d = np.indices(apart.ab.shape)
    held = np.where(j < split, j + d < nb, j - d >= split)
    for ours, ref in ((newton.kkt.ab[held], apart.ab[held]), (newton.kkt.e, apart.e),
                      (newton.kkt.corner, apart.corner)):
        np.testing.assert_allclose(ours, ref, rtol=1e-12, atol=1e-12 * np.max(np.abs(apart.ab[held])))
    w = sp.block_diag([sp.diags(np.sqrt(s[:n_lin] / z[:n_lin]))] + _dense_w(sc)).toarray()
    u = np.linalg.solve(w @ w, rz) - z
    np.testing.assert_allclose(newton.u, u, rtol=1e-10, atol=1e-10 * np.max(np.abs(u)))
    np.testing.assert_allclose(newton.f_a, -rx - g.T @ u, rtol=1e-10, atol=1e-10 * np.max(np.abs(u)))
    soc = s[n_lin:].reshape(-1, 3)
    s_inv = np.concatenate([1 / s[:n_lin], ((soc * [1.0, -1.0, -1.0]).T / (soc[:, 0] ** 2 - soc[:, 1] ** 2
                                                                             - soc[:, 2] ** 2)).T.ravel()])
    np.testing.assert_allclose(newton.gs, g.T @ s_inv, rtol=1e-10, atol=1e-10 * np.max(np.abs(s_inv)))
    x[0] = np.nan
    assert math.isnan(newton.scale(0.0, ds, dz, s, z, x, np.zeros(kkt_st.n_eq), q, rx)[2])
    x[0] = 0.0
    s[n_lin] = -1.0  # a cone's first entry negative
    assert not newton.scale(0.0, ds, dz, s, z, x, np.zeros(kkt_st.n_eq), q, rx)[3]
    assert math.isnan(cone_ops.max_abs(np.array([1.0, -3.0, np.nan, 2.0])))
    assert cone_ops.max_abs_diff(np.array([1.0, -3.0, 2.0]), np.array([0.5, 1.0, 2.0])) == 4.0
    assert math.isnan(cone_ops.max_abs_diff(np.array([1.0, np.nan]), np.array([0.5, 1.0])))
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


def test_a_lap_far_below_a_second_is_certified():
    """A 3-point lap of 0.0083 s (found by hypothesis): a gap test of 1e-9 absolute stopped at 1.2e-7
    relative, wider than a certificate may be; relative to the objective it is certified, inside
    Clarabel's interval."""
    p = build_problem(car(mass=900.0, grip=0.9, beta=8.0, alpha=4.0, downforce=3.0),
                      Track("random", np.array([[0.0, 0.0], [1.25, 0.0], [2.5, 0.0]]), closed=False),
                      SpeedOptions(accel_limited=True, drag_coeff_kg_per_m=0.6, power_w=120000.0, combined_grip=True))
    ours, theirs = solve(p, "structured", "time"), solve(p, "clarabel-direct", "time")
    assert ours.lap_time_s < 0.01 and ours.status == "solved" and ours.certified, ours.message
    a, b = ours.extras["proof"], theirs.extras["proof"]
    assert max(a.lower, b.lower) <= min(a.upper, b.upper)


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


def test_the_cones_are_held_point_by_point_in_conic_builds_order_within_a_point(lap_problem):
    """structure_of's layout contract: each family's cones ordered by the first band column they
    touch, stably (within a point, conic.build's order), and the cones touching a border column
    (a closed lap's (b_0, r_0)) those with a column at or past nb."""
    from apexdp_opt.formulations.ipm_kkt import _touches_border

    st = structure_of(build(lap_problem, "time"), lap_problem.n, lap_problem.closed)
    cols, nb, n_lin = st.cols, st.nb, st.n_lin
    keys = np.where((cols >= 0) & (cols < nb), cols, nb).min(axis=1)
    keys[keys == nb] = 0
    source = (st.row_order[:n_lin], (st.row_order[n_lin::3] - n_lin) // 3)  # each cone's place in conic.build
    for part, src in zip((keys[:n_lin], keys[n_lin:]), source, strict=True):
        assert np.all(np.diff(part) >= 0)
        assert np.all(np.diff(src.astype(np.int64))[np.diff(part) == 0] > 0)
    border = _touches_border(cols, nb)
    assert border.any() and np.array_equal(border, (cols >= nb).any(axis=1))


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


def test_a_breakdown_after_loose_convergence_ends_almost_solved_with_that_iterate():
    """Tolerances past what float64 reaches (1e-14): the stadium lap's last iterate meets 100x
    them (gap 4.6e-13 s) and then the method breaks down (NumericalError, measured); the fallback
    makes it AlmostSolved with that iterate, which the certificate then proves. At 1e-16 even
    100x is out of reach: the breakdown stays NumericalError (the certificate still decides)."""
    p = build_problem(car(mass=1200.0, grip=1.2, beta=10.0, alpha=6.0, downforce=0.5),
                      Track("stadium", stadium_points(100.0, 30.0, 4.0)),
                      SpeedOptions(accel_limited=True, combined_grip=True))
    ref = solve(p, "structured", "time")
    for tol, raw in ((1e-14, "AlmostSolved"), (1e-16, "NumericalError")):
        res = solve(p, "structured", "time", settings={"tol_feas": tol, "tol_gap_rel": tol, "tol_gap_abs": 0.0})
        assert res.solver_status == raw, res.message
        assert res.certified and res.lap_time_s == pytest.approx(ref.lap_time_s, rel=1e-9)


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


@pytest.mark.parametrize("exact_start", [False, True])
def test_a_primal_dual_start_at_the_optimum_converges_at_once(lap_problem, exact_start):
    """Start.of_solution from the method's own optimum (s and z moved 1e-6 into the cone, at least
    that far inside) takes the method back to the same optimum in a few iterations, where its DP
    start takes 20; with an exact start (a zero row: y taken from z) too. A start outside the cone
    is refused, naming s or z."""
    problem = lap_problem
    if exact_start:
        problem = build_problem(car(mass=1500.0, grip=1.2, beta=13.0, alpha=8.0, downforce=1.0),
                                Track("stadium", stadium_points(200.0, 60.0, 5.0), closed=False),
                                SpeedOptions(accel_limited=True, combined_grip=True, start="exactly",
                                             initial_speed_mps=12.0))
    st_, rows, q, x0 = ipm.prepared(problem, "time")
    first = ipm.run(q, st_, rows, None, x0)
    start = ipm.Start.of_solution(st_, rows, first.x, first.z, 1e-6)
    cones = ipm.Cones(st_.n_lin, st_.n_soc)
    assert cones.violation(start.s) <= -0.99e-6 and cones.violation(start.z) <= -0.99e-6  # moved `shift` in
    again = ipm.run(q, st_, rows, None, None, start)
    assert first.status == again.status == "Solved" and first.iterations >= 15
    assert again.iterations <= 5, (first.iterations, again.iterations)
    assert abs(q @ st_.to_perm(again.x) - q @ st_.to_perm(first.x)) <= 1e-8 * abs(q @ st_.to_perm(first.x))
    for name in ("s", "z"):
        bad = ipm.Start.of_solution(st_, rows, first.x, first.z, 1e-6)
        getattr(bad, name)[0] = -1.0  # a nonnegative row outside
        with pytest.raises(ValueError, match=f"start's {name} is not strictly inside"):
            ipm.run(q, st_, rows, None, None, bad)


def _combined_step(problem, delta: float, refine_steps: int) -> SimpleNamespace:
    """One predictor-corrector step of _Newton from a random interior point (seed 7), its KKT
    solves regularised by `delta`: the iterate, the step's directions, Δy and its length, the cones,
    the rows and scipy's G in the structure's numbering."""
    conic = build(problem, "time")
    kkt_st = structure_of(conic, problem.n, problem.closed)
    rows = ipm.split_rows(conic, kkt_st)
    rng = np.random.default_rng(7)
    n_lin, n_soc, m, n = kkt_st.n_lin, kkt_st.n_soc, kkt_st.n_rows, kkt_st.n_cols
    cones = ipm.Cones(n_lin, n_soc)
    s, z = _interior(rng, n_lin, n_soc), _interior(rng, n_lin, n_soc)
    x, q, y = rng.normal(size=n), rng.normal(size=n), np.zeros(kkt_st.n_eq)
    newton = ipm._Newton(rows, kkt_st, cones, delta, refine_steps, 0.0)
    rx, dx, dz, ds = np.empty(n), np.empty(n), np.empty(m), np.empty(m)
    newton.scale(0.0, ds, dz, s, z, x, y, q, rx)
    ry = rows.aeq @ x - rows.beq
    newton.affine(ry, dx)
    dy, step, _ = newton.combined(0.1, rx, ry, dx, dz, ds, np.inf)
    return SimpleNamespace(s=s, z=z, x=x, rx=rx, dx=dx, dz=dz, ds=ds, dy=dy, step=step, cones=cones, rows=rows,
                           g=conic.csr[rows.cone_rows][:, kkt_st.order])


def test_a_refined_step_satisfies_the_newton_equations(lap_problem):
    """Refinement against a factorisation regularised by δ = 1e-3 (its corrections far above
    rounding; eight of them): Δs and Δz take every correction of Δx with it, so G Δx + Δs = -rz
    holds to rounding whatever the corrections did (dropping one update of Δs: off by 0.17)."""
    c = _combined_step(lap_problem, 1e-3, 8)
    rz = c.g @ c.x + c.s - c.rows.h
    np.testing.assert_allclose(c.g @ c.dx + c.ds, -rz, rtol=0, atol=1e-12 * np.max(np.abs(rz)))
    assert c.step == pytest.approx(c.cones.max_step(((c.s, c.ds), (c.z, c.dz))), rel=1e-12)  # of the refined step


@pytest.mark.parametrize("refine_steps", [0, 8])
def test_a_step_is_refined_until_its_dual_equation_holds_to_a_tenth_of_rx(lap_problem, refine_steps):
    """The refinement gate (_Newton.combined): against a factorisation regularised by δ = 1e-2 the
    unrefined step leaves GᵀΔz + AeqᵀΔy + rx at 0.21 of max|rx|; refined, at most a tenth of it (the
    gate, a zero floor here), computed from scipy's G. Red with the gate at 10 (no refinement),
    with the refinement loop removed, and with no floor (tol = inf: every step unrefined)."""
    c = _combined_step(lap_problem, 1e-2, refine_steps)
    left = np.max(np.abs(c.rx + c.g.T @ c.dz + c.rows.aeq.T @ c.dy)) / np.max(np.abs(c.rx))
    assert left <= 0.1 if refine_steps else left > 0.1, left


@pytest.mark.parametrize("near", ["s lin", "s soc", "z lin", "z soc"])
@pytest.mark.parametrize("seed", range(4))
def test_the_step_passes_find_the_cone_boundary_whichever_family_binds(lap_problem, near, seed):
    """The affine and the combined step's lengths (formed in the passes, with the directions)
    against max_step on the directions, one family of one side placed near its boundary (which
    side then binds depends on the draw: NT scaling maps both to the same λ), so that each
    family's test left out of a pass shows in some case here (each such mutant seen red)."""
    conic = build(lap_problem, "time")
    kkt_st = structure_of(conic, lap_problem.n, lap_problem.closed)
    rows = ipm.split_rows(conic, kkt_st)
    rng = np.random.default_rng(seed)
    n_lin, n_soc, m, n = kkt_st.n_lin, kkt_st.n_soc, kkt_st.n_rows, kkt_st.n_cols
    cones = ipm.Cones(n_lin, n_soc)
    s, z = 10 * _interior(rng, n_lin, n_soc), 10 * _interior(rng, n_lin, n_soc)
    side = s if near.startswith("s") else z
    if near.endswith("lin"):
        side[:n_lin] *= 1e-4
    else:
        soc = side[n_lin:].reshape(-1, 3)
        soc[:, 0] = np.hypot(soc[:, 1], soc[:, 2]) * (1 + 1e-5)
    x, q, y = rng.normal(size=n), rng.normal(size=n), np.zeros(kkt_st.n_eq)
    newton = ipm._Newton(rows, kkt_st, cones, 1e-9, 0, 0.0)
    rx, dx, dz, ds = np.empty(n), np.empty(n), np.empty(m), np.empty(m)
    newton.scale(0.0, ds, dz, s, z, x, y, q, rx)
    u_a = newton.u.copy()
    ry = rows.aeq @ x - rows.beq
    alpha_a = newton.affine(ry, dx)
    g = conic.csr[rows.cone_rows][:, kkt_st.order]
    rz = g @ x + s - rows.h
    w = sp.block_diag([sp.diags(np.sqrt(s[:n_lin] / z[:n_lin]))] + _dense_w(ipm.Scaling.of(cones, s, z))).toarray()
    ds_a, dz_a = -rz - g @ dx, np.linalg.solve(w @ w, g @ dx) + u_a
    assert alpha_a == pytest.approx(cones.max_step(((s, ds_a), (z, dz_a)), 1.0), rel=1e-9)
    _, step, _ = newton.combined(0.05, rx, ry, dx, dz, ds, np.inf, refine=False)
    assert step == pytest.approx(cones.max_step(((s, ds), (z, dz))), rel=1e-12)
    assert alpha_a < 1.0 and step < 1.0  # the boundary reached within a unit step


def test_no_two_chunks_of_a_phase_touch_a_common_column(lap_problem, monkeypatch):
    """The passes run a phase's chunks concurrently (KKTStructure._in_phases): the columns (so the
    entries of Gᵀ v and the band rows of H) each chunk's cones touch are disjoint within a phase,
    on a closed lap (its border columns touched by the first and the last chunk only)."""
    monkeypatch.setattr(ipm_kkt, "CHUNK_MIN_COLUMNS", 0)  # chunked at this size too
    CHUNKS = ipm_kkt.CHUNKS
    conic = build(lap_problem, "time")
    kkt_st = structure_of(conic, lap_problem.n, lap_problem.closed)
    assert len(kkt_st.chunks) == CHUNKS and kkt_st.n_border_x > 0
    n_lin = kkt_st.n_lin
    touched = []
    for lin_lo, lin_hi, soc_lo, soc_hi, _, _ in kkt_st.chunks:
        cols = np.concatenate([kkt_st.cols[lin_lo:lin_hi].ravel(), kkt_st.cols[n_lin + soc_lo:n_lin + soc_hi].ravel()])
        touched.append(set(cols[cols >= 0].tolist()))
    assert sum(hi - lo for lo, hi, *_ in kkt_st.chunks) == n_lin
    assert sum(hi - lo for _, _, lo, hi, *_ in kkt_st.chunks) == kkt_st.n_soc
    for phase in (range(0, CHUNKS, 2), range(1, CHUNKS, 2)):
        for a in phase:
            for b in phase:
                assert a == b or not touched[a] & touched[b], (a, b)
    # the band columns each chunk starts (before its cones add to them): every one exactly once, by
    # an even chunk, none that another chunk of its phase touches
    started = np.zeros(kkt_st.nb, dtype=int)
    for t, (*_, lo, hi) in enumerate(kkt_st.chunks):
        started[lo:hi] += 1
        if hi > lo:
            assert t % 2 == 0
            assert all(not (set(range(lo, hi)) & touched[u]) for u in range(0, CHUNKS, 2) if u != t)
    assert np.all(started == 1)


def test_chunks_fall_back_to_one_where_a_border_column_is_touched_mid_band(monkeypatch):
    from apexdp_opt.formulations.ipm_kkt import CHUNKS, _chunk_bounds

    monkeypatch.setattr(ipm_kkt, "CHUNK_MIN_COLUMNS", 0)
    keys = np.arange(1000)
    assert len(_chunk_bounds(keys, keys, np.array([0, 999]), 1000, 5)) == CHUNKS
    assert len(_chunk_bounds(keys, keys, np.array([0, 500]), 1000, 5)) == 1  # a cone mid-band on the border
    assert len(_chunk_bounds(keys[:100], keys[:100], np.zeros(0, dtype=np.int64), 100, 5)) == 1  # a short band


def test_the_method_is_bitwise_the_same_on_one_thread_or_two(lap_problem, monkeypatch):
    """The chunks run in the same order whatever the thread count, so every sum is the same (and the
    band's two parts are factorised alike on one thread or two)."""
    monkeypatch.setattr(ipm_kkt, "CHUNK_MIN_COLUMNS", 0)
    monkeypatch.setattr(ipm_kkt, "SPLIT_MIN_COLUMNS", 0)
    assert len(structure_of(build(lap_problem, "time"), lap_problem.n, lap_problem.closed).chunks) == ipm_kkt.CHUNKS
    one = solve(lap_problem, "structured", "time", settings={"threads": 1})
    two = solve(lap_problem, "structured", "time", settings={"threads": 2})
    assert one.certified and two.certified and one.iterations == two.iterations
    assert np.array_equal(one.speed_mps, two.speed_mps) and one.lap_time_s == two.lap_time_s
    monkeypatch.setattr(ipm_kkt, "CHUNK_MIN_COLUMNS", 10 ** 9)  # one chunk: the same optimum, summed otherwise
    whole = solve(lap_problem, "structured", "time")
    assert whole.certified and whole.lap_time_s == pytest.approx(one.lap_time_s, rel=1e-9)


def test_the_band_split_or_not_gives_the_same_certified_optimum(lap_problem, monkeypatch):
    """The band from both ends (SPLIT_MIN_COLUMNS 0) and in one sweep: the same status and optimum,
    each certified (the iterates differ in rounding only)."""
    results = []
    for split_min in (0, 10 ** 9):
        monkeypatch.setattr(ipm_kkt, "SPLIT_MIN_COLUMNS", split_min)
        assert (structure_of(build(lap_problem, "time"), lap_problem.n, lap_problem.closed).split
                < structure_of(build(lap_problem, "time"), lap_problem.n, lap_problem.closed).nb) == (split_min == 0)
        results.append(solve(lap_problem, "structured", "time"))
    split, whole = results
    assert split.certified and whole.certified and split.solver_status == whole.solver_status
    assert split.lap_time_s == pytest.approx(whole.lap_time_s, rel=1e-9)


def test_the_passes_take_numbas_thread_count_by_default(lap_problem, monkeypatch):
    """With no `threads` setting the passes use numba's thread count, which a sweep's worker sets to
    its share of the cores (cluster.core_share): at 1 no pool is asked for, at 2 a pool of 2."""
    import numba

    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("one core")
    monkeypatch.setattr(ipm_kkt, "CHUNK_MIN_COLUMNS", 0)
    asked: list[int] = []
    real = ipm_kkt._pool
    monkeypatch.setattr(ipm_kkt, "_pool", lambda threads: asked.append(threads) or real(threads))
    before = numba.get_num_threads()
    try:
        for threads in (1, 2):
            numba.set_num_threads(threads)
            asked.clear()
            assert solve(lap_problem, "structured", "time").certified
            assert set(asked) == (set() if threads == 1 else {2})
    finally:
        numba.set_num_threads(before)


def test_an_open_problem_with_an_exact_start_solves_the_same_in_chunks(monkeypatch):
    """The zero-cone row (Aeq, in the border's columns of H, restored at every factorisation) with
    the passes in chunks: the same certified optimum as in one chunk."""
    p = build_problem(car(mass=1200.0, grip=1.2, beta=10.0, alpha=6.0, downforce=0.5),
                      Track("stadium", stadium_points(150.0, 40.0, 2.0)),
                      SpeedOptions(accel_limited=True, combined_grip=True, start="exactly", initial_speed_mps=12.0))
    results = []
    for least in (0, 10 ** 9):
        monkeypatch.setattr(ipm_kkt, "CHUNK_MIN_COLUMNS", least)
        st_ = structure_of(build(p, "time"), p.n, p.closed)
        assert st_.n_eq == 1 and len(st_.chunks) == (ipm_kkt.CHUNKS if least == 0 else 1)
        results.append(solve(p, "structured", "time", settings={"threads": 2}))
    assert all(r.certified for r in results)
    assert results[0].lap_time_s == pytest.approx(results[1].lap_time_s, rel=1e-9)
