"""Shortest path and minimum curvature (MODEL.md §11) as convex programs in the offsets n, declared
once (`LineProgram`: sparse, banded arrays) and rendered by two paths: Clarabel directly and CVXPY.

  min ||F x + f||² + cᵀx   s.t.   A x + s = g,   s ∈ K   (K: nonnegative and 3-dimensional second-order cones)

- **shortest**: x = (n, t) and min Σ_k t_k with t_k ≥ |p_{k+1} − p_k|, p_i = c_i + n_i ν_i: the exact
  length of the offset polyline, a second-order cone per segment (the continuum σ' of §11 is its
  limit as h → 0).
- **curvature**: x = n and min h Σ_i κ_i² with κ = κ_c + M n linearised (offset.linear_curvature): a
  QP whose Hessian 2h MᵀM is pentadiagonal (plus corners on a closed band). No dense inverse.
- **curvature-iterated**: the curvature QP re-linearised about its own solution (the solution resampled
  as the next reference line at equal steps, the widths moved with it) until the linearisation error
  of the solution is at most `ITERATION_TOLERANCE` of its largest curvature.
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
from ..inputs import Track
from .band import Band, band_of, project
from .offset import exact_geometry, linear_curvature, linearisation_error

Objective = Literal["shortest", "curvature"]
LINE_METHODS = ("clarabel-direct", "clarabel")
# Iterated minimum curvature stops when max |κ_exact − κ_linear| of the solution is at most this
# share of its largest |κ| (the linearisation's error is then below the curvature's own
# discretisation error at 1-2 m spacing), or after MAX_ITERATIONS. A step is accepted unless its
# ∫κ² ds is more than ACCEPT_SLACK above the last accepted line's: resampling the reference moves
# that integral by ~1e-4 (measured on Sochi at 2 m: a converged line's next steps 0.34108 -> 0.34120).
ITERATION_TOLERANCE = 1e-2
MAX_ITERATIONS = 20
TRUST_M = 2.0
ACCEPT_SLACK = 1e-3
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
    constant: float = 0.0

    @property
    def n_vars(self) -> int:
        return self.a.shape[1]

    def value(self, x: np.ndarray) -> float:
        """The objective at x (with its constant)."""
        r = self.ls_matrix @ x + self.ls_vector
        return float(r @ r + self.linear @ x + self.constant)


def declare(band: Band, objective: Objective) -> LineProgram:
    """The program of `objective` on `band` (see the module docstring)."""
    n = band.n
    bounds = sp.vstack([sp.eye(n), -sp.eye(n)])
    g_bounds = np.concatenate([band.offset_hi_m, -band.offset_lo_m])
    if objective == "curvature":
        m, k0 = linear_curvature(band)
        w = math.sqrt(band.step_m)
        return LineProgram("curvature", n, (w * m).tocsr(), w * k0, np.zeros(n), bounds.tocsc(), g_bounds, 2 * n, 0)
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


def reference_track(band: Band, offset_m: np.ndarray, name: str, widths: Band) -> Track:
    """The line n on `band` as the next iteration's centerline: its points, with the road's widths
    measured from them on the original band `widths` (each point projected on its dense grid: w_l − o
    to the left, w_r + o to the right of its offset o, to first order in the normals' turn; measured
    on the original band each time, so that errors do not accumulate over the iterations)."""
    points = band.points_m(offset_m)
    off, k = project(widths, points)
    return Track(name=name, racing_line_m=points, centerline_m=points, width_left_m=widths.width_left_m[k] - off,
                 width_right_m=widths.width_right_m[k] + off, closed=band.closed, source=f"iterated reference of {band.name}")


def _within(band: Band, radius_m: float) -> Band:
    """The band with offsets also limited to |n| ≤ radius_m (an iteration's trust region)."""
    lo, hi = np.maximum(band.offset_lo_m, -radius_m), np.minimum(band.offset_hi_m, radius_m)
    return replace(band, offset_lo_m=np.minimum(lo, 0.0), offset_hi_m=np.maximum(hi, 0.0))


def iterated_curvature(band: Band, car_width_m: float, margin_m: float, method: str = "clarabel-direct",
                       tolerance: float = ITERATION_TOLERANCE, max_iterations: int = MAX_ITERATIONS,
                       widths: Band | None = None) -> tuple[Band, LineSolve]:
    """Minimum curvature re-linearised about its own solution (MODEL.md §11) until the solution's
    linearisation error ≤ tolerance · max|κ|; otherwise status "not converged" after
    max_iterations or once the trust region is below MIN_TRUST_M. After the first (plain) solve,
    each re-linearised step moves at most a trust radius (TRUST_M, halved whenever the exact
    h Σ κ² of the new line is not lower than the last): undamped, the full re-linearised steps
    oscillated by several metres on Sochi and Shanghai (measured). `widths`: the band each reference's
    widths are measured on (default `band`; a dense one is more accurate). Returns the last accepted
    reference band and the solve on it (its offsets relative to that band)."""
    current = band
    history: list[dict[str, Any]] = []
    total_time, radius = 0.0, math.inf
    accepted: LineSolve | None = None
    accepted_band = band  # the band the accepted solve's offsets are on
    for it in range(1, max_iterations + 1):
        out = solve_line(_within(current, radius), "curvature", method)
        total_time += out.solve_time_s
        if out.offset_m is None:
            return current, replace(out, solve_time_s=total_time, extras={"iterations_history": history})
        err, scale = out.extras["linearisation_error_per_m"], out.extras["max_abs_curvature_per_m"]
        better = accepted is None or out.extras["curvature_exact"] < (1 + ACCEPT_SLACK) * accepted.extras["curvature_exact"]
        history.append({"iteration": it, "trust_radius_m": radius, "linearisation_error_per_m": err,
                        "max_abs_curvature_per_m": scale, "curvature_exact": out.extras["curvature_exact"],
                        "solver_status": out.solver_status, "max_move_m": float(np.max(np.abs(out.offset_m))),
                        "restricted_points": current.restricted_points, "accepted": better})
        if better:
            accepted, accepted_band = out, current
            if err <= tolerance * scale:
                return current, replace(out, solve_time_s=total_time, extras=out.extras | {"iterations_history": history})
            current = band_of(reference_track(current, out.offset_m, band.name, widths or band), band.step_m,
                              car_width_m, margin_m,
                              restrict_crossing=True)
            radius = min(radius, TRUST_M)
        else:
            radius /= 2
            if radius < MIN_TRUST_M:
                break
    assert accepted is not None
    return accepted_band, replace(accepted, status="not converged", solve_time_s=total_time,
                            extras=accepted.extras | {"iterations_history": history})
