"""P_max and P_time built directly for Clarabel: scipy.sparse matrices and an explicit cone list.

The rows of formulations/convex.py (MODEL.md §5), without CVXPY's canonicalisation, for large n;
the lateral row and the speed cap are merged into one bound row per point (see `build`).
Clarabel solves  min ½xᵀPx + qᵀx  s.t.  A x + s = h,  s ∈ K.  Variables, in order:
b (n, squared speed in SQ_UNIT); for P_time also r (n, r_i <= sqrt(b_i), speed in SPEED_UNIT_MPS)
and t (segments, t_k >= 2 d_k / (r_from + r_to), seconds).
"""
from __future__ import annotations

import time

import clarabel
import numpy as np
import scipy.sparse as sp

from apexdp_opt.model import SpeedProblem, SpeedProfile

from .common import CLARABEL_SETTINGS, SPEED_UNIT_MPS, SQ_UNIT, certificate, clarabel_status, status_message


class _Rows:
    """Accumulates sparse rows (A x + s = h) block by block, remembering where each block sits."""

    def __init__(self) -> None:
        self.rows: list[np.ndarray] = []
        self.cols: list[np.ndarray] = []
        self.vals: list[np.ndarray] = []
        self.rhs: list[np.ndarray] = []
        self.count = 0
        self.where: dict[str, slice] = {}

    def add(self, name: str, n_rows: int, entries: list[tuple[np.ndarray, np.ndarray, np.ndarray | float]],
            rhs: np.ndarray | float) -> None:
        """entries: (local row, column, value) triplets; rhs broadcast to n_rows."""
        for r, c, v in entries:
            self.rows.append(self.count + np.asarray(r))
            self.cols.append(np.asarray(c))
            self.vals.append(np.broadcast_to(np.asarray(v, dtype=float), np.shape(r)))
        self.rhs.append(np.broadcast_to(np.asarray(rhs, dtype=float), (n_rows,)))
        self.where[name] = slice(self.count, self.count + n_rows)
        self.count += n_rows

    def matrix(self, n_vars: int) -> tuple[sp.csc_matrix, np.ndarray]:
        a = sp.csc_matrix((np.concatenate(self.vals), (np.concatenate(self.rows), np.concatenate(self.cols))),
                          shape=(self.count, n_vars))
        return a, np.concatenate(self.rhs)


def build(problem: SpeedProblem, kind: str) -> tuple[sp.csc_matrix, np.ndarray, sp.csc_matrix, np.ndarray, list, dict]:
    """(P, q, A, h, cones, row blocks) for Clarabel."""
    n, m = problem.n, len(problem.segment_length_m)
    i, j, seg = problem.seg_from, problem.seg_to, np.arange(m)
    pts = np.arange(n)
    n_vars = n if kind == "max" else 2 * n + m
    r_col, t_col = n, 2 * n  # first columns of r and t
    rows = _Rows()
    n_zero = 0
    if problem.options.start == "exactly":
        rows.add("start", 1, [(np.array([0]), np.array([0]), 1.0)], problem.start_bound_sq / SQ_UNIT)
        n_zero = 1
    # lateral and cap in one row per point: b_i <= L_i² (the lateral row divided by its positive
    # coefficient kappa_i - mu C/m, then the minimum with V_cap²): n rows instead of n + corners
    rows.add("bound", n, [(pts, pts, 1.0)], problem.local_limit_mps() ** 2 / SQ_UNIT)
    if kind == "max":
        rows.add("lower", n, [(pts, pts, -1.0)], 0.0)  # for P_time, b >= r² >= 0 follows from the cone
    # braking: b_i - b_{i+1} <= 2 beta d_i
    rows.add("braking", m, [(seg, i, 1.0), (seg, j, -1.0)], problem.braking_rhs_m2ps2 / SQ_UNIT)
    if problem.options.accel_limited:
        # acceleration: b_{i+1} - b_i <= 2 alpha d_i
        rows.add("accel", m, [(seg, j, 1.0), (seg, i, -1.0)], problem.accel_rhs_m2ps2 / SQ_UNIT)
    if problem.options.start == "at_most":
        rows.add("start", 1, [(np.array([0]), np.array([0]), 1.0)], problem.start_bound_sq / SQ_UNIT)
    n_nonneg = rows.count - n_zero
    cones = ([clarabel.ZeroConeT(n_zero)] if n_zero else []) + [clarabel.NonnegativeConeT(n_nonneg)]
    q = np.zeros(n_vars)
    if kind == "max":
        q[0] = -1.0  # maximise b_0
    else:
        # r_i² <= b_i:  ||(2 r_i, b_i - 1)|| <= b_i + 1   (slack = (b+1, 2r, b-1))
        three = 3 * pts
        rows.add("sqrt", 3 * n, [(three, pts, -1.0), (three + 1, r_col + pts, -2.0), (three + 2, pts, -1.0)],
                 np.tile([1.0, 0.0, -1.0], n))
        # t_k (r_i + r_j) >= w_k = 2 d_k / SPEED_UNIT:  ||(2 sqrt(w_k), t_k - u_k)|| <= t_k + u_k
        w = 2.0 * problem.segment_length_m / SPEED_UNIT_MPS
        three = 3 * seg
        rows.add("time", 3 * m, [(three, t_col + seg, -1.0), (three, r_col + i, -1.0), (three, r_col + j, -1.0),
                                 (three + 2, t_col + seg, -1.0), (three + 2, r_col + i, 1.0),
                                 (three + 2, r_col + j, 1.0)],
                 np.column_stack([np.zeros(m), 2.0 * np.sqrt(w), np.zeros(m)]).ravel())
        cones += [clarabel.SecondOrderConeT(3)] * (n + m)
        q[t_col:] = 1.0
    a, h = rows.matrix(n_vars)
    return sp.csc_matrix((n_vars, n_vars)), q, a, h, cones, rows.where


def solve_direct(problem: SpeedProblem, kind: str = "time", settings: dict | None = None) -> SpeedProfile:
    """Solve with Clarabel directly; reports Clarabel's status, iterations and residuals.

    `settings` overrides fields of clarabel.DefaultSettings after CLARABEL_SETTINGS (e.g. {"max_iter": 50})."""
    t0 = time.perf_counter()
    p, q, a, h, cones, where = build(problem, kind)
    config = clarabel.DefaultSettings()
    config.verbose = False
    for key, value in (CLARABEL_SETTINGS | (settings or {})).items():
        setattr(config, key, value)
    solver = clarabel.DefaultSolver(p, q, a, h, cones, config)
    build_t = time.perf_counter() - t0
    t1 = time.perf_counter()
    sol = solver.solve()
    solve_t = time.perf_counter() - t1
    raw = str(sol.status)
    status = clarabel_status(raw)
    common = dict(build_time_s=build_t, solve_time_s=solve_t, solver_status=raw, iterations=int(sol.iterations),
                  primal_residual=float(sol.r_prim), dual_residual=float(sol.r_dual))
    message = status_message(problem, status, raw, "clarabel (direct)")
    if status != "solved":
        return SpeedProfile("clarabel-direct", kind, status, message, None, None, **common)
    x, z = np.asarray(sol.x), np.asarray(sol.z)
    speed = SPEED_UNIT_MPS * np.sqrt(np.maximum(x[: problem.n], 0.0))
    extras = {}
    if kind == "max":
        extras["certificate"] = certificate(problem, z[where["bound"]], z[where["braking"]])
    objective = float(speed[0]) if kind == "max" else float(sol.obj_val)
    return SpeedProfile("clarabel-direct", kind, status, message, speed, problem.lap_time_s(speed),
                        objective=objective, extras=extras, **common)
