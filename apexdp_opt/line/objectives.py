"""Shortest path and minimum curvature (MODEL.md §11) as convex programs in the offsets n, declared
once (`LineProgram`: sparse, banded arrays) and rendered by two paths: Clarabel directly and CVXPY.

  min ||F x + f||² + cᵀx   s.t.   A x + s = g,   s ∈ K   (K: nonnegative and 3-dimensional second-order cones)

- **shortest**: x = (n, t) and min Σ_k t_k with t_k ≥ |p_{k+1} − p_k|, p_i = c_i + n_i ν_i: the exact
  length of the offset polyline, a second-order cone per segment (the continuum σ' of §11 is its
  limit as h → 0).
- **curvature**: x = n and min h Σ_i κ_i² with κ = κ_c + M n linearised (offset.linear_curvature): a
  QP whose Hessian 2h MᵀM is pentadiagonal (plus corners on a closed band). No dense inverse.
- **curvature-iterated**: the exact curvature re-linearised about the last solution (Gauss–Newton
  steps in a trust region, `iterated_curvature`) until a step's linearisation error is at most
  `ITERATION_TOLERANCE` of the line's largest curvature.
Every program carries the band's bounds lo ≤ n ≤ hi as nonnegative rows.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np
import scipy.sparse as sp

from ..errors import SolverError
from .band import Band
from .offset import curvature_jacobian, exact_geometry, linear_curvature, linearisation_error

Objective = Literal["shortest", "curvature"]
LINE_METHODS = ("clarabel-direct", "clarabel")
# Iterated minimum curvature stops when a step's max |κ_exact − κ_linear| is at most this share of
# the line's largest |κ|, or after MAX_ITERATIONS.
ITERATION_TOLERANCE = 1e-3
# ... or once an accepted step lowers ∫κ² ds by less than this share (stationary: on Sochi at 2 m the
# steps kept filling a shrinking trust region at 0.3514 1/m, to the fourth digit, measured)
STATIONARY = 1e-5
MAX_ITERATIONS = 20
TRUST_M = 2.0
MIN_TRUST_M = 0.01


@dataclass(frozen=True)
class LineProgram:
    """One convex line program as arrays (see the module docstring); `n_offsets` leading columns
    of x are the offsets n [m]."""

    objective: Objective
    n_offsets: int
    ls_matrix: sp.csr_matrix
    ls_vector: np.ndarray
    linear: np.ndarray
    a: sp.csc_matrix
    g: np.ndarray
    nonneg_rows: int
    soc3_count: int

    @property
    def n_vars(self) -> int:
        return self.a.shape[1]

    def value(self, x: np.ndarray) -> float:
        """The objective at x."""
        r = self.ls_matrix @ x + self.ls_vector
        return float(r @ r + self.linear @ x)


def bound_rows(to_offsets: sp.spmatrix, lo: np.ndarray, hi: np.ndarray) -> tuple[sp.csc_matrix, np.ndarray]:
    """(A, g) of lo ≤ T x ≤ hi as 2N nonnegative rows (g − A x ≥ 0), T mapping a program's variables
    to the N offsets it moves: every line program's band rows."""
    return sp.vstack([to_offsets, -to_offsets]).tocsc(), np.concatenate([hi, -lo])


def declare(band: Band, objective: Objective) -> LineProgram:
    """The program of `objective` on `band` (see the module docstring)."""
    n = band.n
    bounds, g_bounds = bound_rows(sp.eye(n), band.offset_lo_m, band.offset_hi_m)
    if objective == "curvature":
        m, k0 = linear_curvature(band)
        w = math.sqrt(band.step_m)
        return LineProgram("curvature", n, (w * m).tocsr(), w * k0, np.zeros(n), bounds, g_bounds, 2 * n, 0)
    if objective != "shortest":
        raise SolverError(f"unknown line objective {objective!r}")
    segs = n if band.closed else n - 1
    i = np.arange(segs)
    j = (i + 1) % n
    nu, c = band.normal, band.xy_m
    # (t_k, Δ_k) ∈ SOC with Δ_k = c_j − c_i + n_j ν_j − n_i ν_i: s = g − A x gives rows
    # s_0 = t_k (A: −1 on t_k), s_{1,2} = Δ (A: −ν_j on n_j, +ν_i on n_i; g: c_j − c_i)
    r0, r1, r2 = 3 * i, 3 * i + 1, 3 * i + 2
    rows = np.concatenate([r0, r1, r1, r2, r2])
    cols = np.concatenate([n + i, j, i, j, i])
    vals = np.concatenate([-np.ones(segs), -nu[j, 0], nu[i, 0], -nu[j, 1], nu[i, 1]])
    soc = sp.csr_matrix((vals, (rows, cols)), shape=(3 * segs, n + segs))
    g_soc = np.column_stack([np.zeros(segs), c[j, 0] - c[i, 0], c[j, 1] - c[i, 1]]).ravel()
    a = sp.vstack([sp.hstack([bounds, sp.csr_matrix((2 * n, segs))]), soc]).tocsc()
    linear = np.concatenate([np.zeros(n), np.ones(segs)])
    return LineProgram("shortest", n, sp.csr_matrix((0, n + segs)), np.zeros(0), linear, a,
                       np.concatenate([g_bounds, g_soc]), 2 * n, segs)


@dataclass(frozen=True)
class LineSolve:
    """A line program's solution: offsets n [m] shape (N,) (None unless solved), the objective
    (length [m] or h Σ κ² [1/m]), the solver's own status, times [s], iterations."""

    method: str
    status: str
    solver_status: str
    offset_m: np.ndarray | None
    objective: float
    solve_time_s: float
    iterations: int
    extras: dict[str, Any] = field(default_factory=dict)

    @property
    def success(self) -> bool:
        return self.status == "solved"


# Clarabel's settings per attempt: its defaults, then without equilibration. Measured (Sochi at 1 m,
# the iterated curvature's 8th QP): AlmostSolved in 28 iterations with equilibration, Solved in 24
# without, the objective the same to 3e-11.
CLARABEL_ATTEMPTS: tuple[dict[str, Any], ...] = ({}, {"equilibrate_enable": False})


def _clarabel(prog: LineProgram, settings: dict[str, Any]) -> tuple[str, np.ndarray, int]:
    import clarabel

    p = 2 * (prog.ls_matrix.T @ prog.ls_matrix)
    q = prog.linear + 2 * (prog.ls_matrix.T @ prog.ls_vector)
    p = sp.triu(sp.csc_matrix(p, shape=(prog.n_vars, prog.n_vars))).tocsc()
    cones = [clarabel.NonnegativeConeT(prog.nonneg_rows)] + [clarabel.SecondOrderConeT(3)] * prog.soc3_count
    config = clarabel.DefaultSettings()
    config.verbose = False
    for key, value in settings.items():
        setattr(config, key, value)
    sol = clarabel.DefaultSolver(p, np.asarray(q, dtype=float), prog.a, prog.g, cones, config).solve()
    return str(sol.status), np.asarray(sol.x), int(sol.iterations)


def _cvxpy(prog: LineProgram) -> tuple[str, np.ndarray, int]:
    import cvxpy as cp

    x = cp.Variable(prog.n_vars)
    s = prog.g - prog.a @ x
    cons = [s[: prog.nonneg_rows] >= 0]
    if prog.soc3_count:
        tri = cp.reshape(s[prog.nonneg_rows:], (3, prog.soc3_count), order="F")
        cons.append(cp.SOC(tri[0, :], tri[1:, :], axis=0))
    cost = prog.linear @ x
    if prog.ls_matrix.shape[0]:
        cost = cost + cp.sum_squares(prog.ls_matrix @ x + prog.ls_vector)
    problem = cp.Problem(cp.Minimize(cost), cons)
    problem.solve(solver=cp.CLARABEL)
    stats = problem.solver_stats
    raw = {"optimal": "Solved"}.get(str(problem.status), str(problem.status))  # CVXPY's status, in Clarabel's word
    return raw, (np.asarray(x.value) if x.value is not None else np.full(prog.n_vars, np.nan)), int(
        stats.num_iters or 0) if stats is not None else 0


def solve_program(prog: LineProgram, method: str = "clarabel-direct") -> LineSolve:
    """Solve a line program; only Clarabel's Solved counts (anything else is reported with its
    status and no offsets). clarabel-direct tries CLARABEL_ATTEMPTS in turn (extras["attempts"])."""
    if method not in LINE_METHODS:
        raise SolverError(f"unknown line method {method!r}; valid: {', '.join(LINE_METHODS)}")
    t0 = time.perf_counter()
    tried, iters = [], 0
    for settings in CLARABEL_ATTEMPTS if method == "clarabel-direct" else ({},):
        raw, x, it = _clarabel(prog, settings) if method == "clarabel-direct" else _cvxpy(prog)
        tried.append(raw)
        iters += it
        ok = raw == "Solved" and bool(np.all(np.isfinite(x)))
        if ok:
            break
    elapsed = time.perf_counter() - t0
    return LineSolve(method, "solved" if ok else "failed", raw, x[: prog.n_offsets].copy() if ok else None,
                     prog.value(x) if ok else math.nan, elapsed, iters, {"attempts": tried})


def solve_line(band: Band, objective: Objective, method: str = "clarabel-direct") -> LineSolve:
    """Shortest path or minimum curvature on `band`: the solve and its linearisation error
    (extras["linearisation_error_per_m"], the curvature objective's; extras["curvature_exact"],
    ∫κ² ds along the solution, Σ κ_exact² σ' h [1/m]: the objective's h Σ κ² weighs each point by the
    centerline's step, the line's own length is σ' h)."""
    out = solve_program(declare(band, objective), method)
    if out.offset_m is None:
        return out
    sigma, kappa = exact_geometry(band, out.offset_m)
    return replace(out, extras=out.extras | {"linearisation_error_per_m": linearisation_error(band, out.offset_m),
                                "curvature_exact": float(band.step_m * (kappa * sigma) @ kappa),
                                "max_abs_curvature_per_m": float(np.max(np.abs(kappa), initial=0.0))})


def _gauss_newton_program(band: Band, offset_m: np.ndarray, radius_m: float) -> LineProgram:
    """The curvature objective linearised about offsets n: min h Σ (κ(n) + J(n) δ)², J = ∂κ/∂n of the
    exact formula, lo − n ≤ δ ≤ hi − n and |δ| ≤ radius_m. Its columns are the step δ."""
    kappa = exact_geometry(band, offset_m)[1]
    w = np.full(len(kappa), math.sqrt(band.step_m))
    jac = curvature_jacobian(band, offset_m)
    n = band.n
    a, g = bound_rows(sp.eye(n), np.maximum(band.offset_lo_m - offset_m, -radius_m),
                      np.minimum(band.offset_hi_m - offset_m, radius_m))
    return LineProgram("curvature", n, sp.diags(w) @ jac, w * kappa, np.zeros(n), a, g, 2 * n, 0)


def _exact_objective(band: Band, offset_m: np.ndarray) -> float:
    """The curvature objective with the exact curvature: h Σ κ_exact² [1/m] (the plain QP's h Σ κ_lin²
    with κ exact; weighting each point by the line's own step σ' h instead made the Gauss–Newton
    model miss the weights' own change, and steps stalled on Sochi, measured)."""
    kappa = exact_geometry(band, offset_m)[1]
    return float(band.step_m * kappa @ kappa)


def iterated_curvature(band: Band, method: str = "clarabel-direct", tolerance: float = ITERATION_TOLERANCE,
                       max_iterations: int = MAX_ITERATIONS) -> LineSolve:
    """Minimum curvature re-linearised about its own solution (MODEL.md §11): after the plain QP,
    Gauss–Newton steps on the exact curvature of the offset line (`_gauss_newton_program`) on the
    same band, each within a trust radius (TRUST_M, halved whenever ∫κ² ds does not decrease),
    until the last accepted step's linearisation error max |κ_exact(n + δ) − (κ(n) + J δ)| is at
    most tolerance · max|κ|, or it lowers ∫κ² ds by less than STATIONARY, or a rejected step's own model
    promised less than that (status "solved"; else "not converged" after max_iterations or once the
    radius is below MIN_TRUST_M).

    Deviation from §11: the re-linearisation is about the solution on the original grid (the exact
    formula's Jacobian), not about the solution resampled as a new reference line with its widths
    moved. Measured with the resampled reference (2026-12-24): the moved widths missed where the
    road narrows between reference points (Catalunya's line 0.29 m outside), and on Austin the
    references drifted over 20 iterations (lap 124.7 -> 130.8 s) with up to 77 points whose offsets
    had to be cut so that the reference's normals would not cross."""
    first = solve_line(band, "curvature", method)
    if first.offset_m is None:
        return first
    n_cur, value = first.offset_m, _exact_objective(band, first.offset_m)
    history: list[dict[str, Any]] = [{"iteration": 1, "trust_radius_m": math.inf, "objective_exact": value,
                                      "linearisation_error_per_m": first.extras["linearisation_error_per_m"],
                                      "solver_status": first.solver_status, "accepted": True}]
    total, radius, status = first.solve_time_s, TRUST_M, "not converged"
    for it in range(2, max_iterations + 1):
        prog = _gauss_newton_program(band, n_cur, radius)
        step = solve_program(prog, method)
        total += step.solve_time_s
        if step.offset_m is None:
            return replace(step, solve_time_s=total, extras={"iterations_history": history})
        n_new = np.clip(n_cur + step.offset_m, band.offset_lo_m, band.offset_hi_m)
        predicted = (prog.ls_matrix @ step.offset_m + prog.ls_vector) / math.sqrt(band.step_m)  # κ(n) + J δ
        kappa_new = exact_geometry(band, n_new)[1]
        err = float(np.max(np.abs(kappa_new - predicted)))
        new_value = _exact_objective(band, n_new)
        accepted = new_value < value
        history.append({"iteration": it, "trust_radius_m": radius, "objective_exact": new_value,
                        "linearisation_error_per_m": err, "max_move_m": float(np.max(np.abs(step.offset_m))),
                        "solver_status": step.solver_status, "accepted": accepted})
        if accepted:
            gain = (value - new_value) / value
            n_cur, value = n_new, new_value
            if err <= tolerance * float(np.max(np.abs(kappa_new))) or gain <= STATIONARY:
                status = "solved"
                break
        elif (value - prog.value(step.offset_m)) <= STATIONARY * value:
            status = "solved"  # the model itself promises less than STATIONARY: stationary
            break
        else:
            radius /= 2
            if radius < MIN_TRUST_M:
                break
    sigma, kappa = exact_geometry(band, n_cur)
    return replace(first, status=status, offset_m=n_cur, objective=value, solve_time_s=total,
                   extras=first.extras | {"linearisation_error_per_m": history[-1]["linearisation_error_per_m"],
                                          "curvature_exact": float(band.step_m * (kappa * sigma) @ kappa),
                                          "max_abs_curvature_per_m": float(np.max(np.abs(kappa), initial=0.0)),
                                          "iterations_history": history})
