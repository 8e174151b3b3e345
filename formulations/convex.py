"""P_max and P_time in squared-speed variables, written in CVXPY, solved by Clarabel.

Reads like MODEL.md §5; each constraint is one line. Variables are b / SQ_UNIT (see common).
"""
from __future__ import annotations

import time

import cvxpy as cp
import numpy as np

from apexdp_opt.model import SpeedProblem, SpeedProfile

from .common import CLARABEL_SETTINGS, SPEED_UNIT_MPS, SQ_UNIT, certificate, status_message

CVXPY_STATUS = {cp.OPTIMAL: "solved", cp.OPTIMAL_INACCURATE: "inaccurate", cp.INFEASIBLE: "infeasible",
                cp.INFEASIBLE_INACCURATE: "infeasible"}


def formulate(problem: SpeedProblem, kind: str) -> tuple[cp.Problem, cp.Variable, dict[str, cp.Constraint]]:
    """The CVXPY problem, its variable b (in SQ_UNIT) and its named constraints."""
    n, i, j = problem.n, problem.seg_from, problem.seg_to
    d = problem.segment_length_m
    corner = np.flatnonzero(problem.cornering)
    b = cp.Variable(n, name="b")
    rows = {
        # lateral with downforce: b_i (kappa_i - mu C/m) <= mu g at cornering points
        "lateral": cp.multiply(problem.lateral_coeff_per_m[corner], b[corner]) <= problem.lateral_rhs_mps2 / SQ_UNIT,
        # 0 <= b_i <= V_cap²
        "lower": b >= 0,
        "cap": b <= problem.speed_cap_mps**2 / SQ_UNIT,
        # braking: b_i - b_{i+1} <= 2 beta d_i (indices wrap on a closed lap)
        "braking": b[i] - b[j] <= problem.braking_rhs_m2ps2 / SQ_UNIT,
    }
    if problem.options.accel_limited:
        # acceleration: b_{i+1} - b_i <= 2 alpha d_i
        rows["accel"] = b[j] - b[i] <= problem.accel_rhs_m2ps2 / SQ_UNIT
    if problem.options.start == "at_most":
        rows["start"] = b[0] <= problem.start_bound_sq / SQ_UNIT
    elif problem.options.start == "exactly":
        rows["start"] = b[0] == problem.start_bound_sq / SQ_UNIT
    if kind == "max":
        objective = cp.Maximize(b[0])
    else:
        # T(b) = Σ 2 d_i / (sqrt(b_i) + sqrt(b_{i+1})), in seconds with speeds in SPEED_UNIT_MPS
        objective = cp.Minimize(cp.sum(cp.multiply(2 * d / SPEED_UNIT_MPS, cp.inv_pos(cp.sqrt(b[i]) + cp.sqrt(b[j])))))
    return cp.Problem(objective, list(rows.values())), b, rows


def solve_cvxpy(problem: SpeedProblem, kind: str = "time") -> SpeedProfile:
    """Solve with CVXPY + Clarabel. Build time includes CVXPY's canonicalisation."""
    t0 = time.perf_counter()
    prob, b, rows = formulate(problem, kind)
    try:
        prob.solve(solver=cp.CLARABEL, **CLARABEL_SETTINGS)
        failure = None
    except cp.error.SolverError as exc:
        failure = str(exc)
    wall = time.perf_counter() - t0
    stats = prob.solver_stats
    # CVXPY reports its own status names, not Clarabel's; residuals are not passed through
    raw = prob.status if failure is None else "solver_error"
    status = CVXPY_STATUS.get(raw, "failed")
    solve_t = float(stats.solve_time) if stats is not None and stats.solve_time is not None else wall
    common = dict(build_time_s=wall - solve_t, solve_time_s=solve_t, solver_status=raw,
                  iterations=None if stats is None else stats.num_iters)
    message = status_message(problem, status, raw, "clarabel (cvxpy)") if failure is None else f"clarabel failed: {failure}"
    if status != "solved" or b.value is None:
        return SpeedProfile("clarabel", kind, status, message, None, None, **common)
    speed = SPEED_UNIT_MPS * np.sqrt(np.maximum(b.value, 0.0))
    extras = {}
    if kind == "max":
        bound = np.zeros(problem.n)
        bound[np.flatnonzero(problem.cornering)] = rows["lateral"].dual_value * problem.lateral_coeff_per_m[problem.cornering]
        bound += rows["cap"].dual_value
        extras["certificate"] = certificate(problem, bound, rows["braking"].dual_value)
    objective = float(speed[0]) if kind == "max" else float(prob.value)
    return SpeedProfile("clarabel", kind, status, message, speed, problem.lap_time_s(speed),
                        objective=objective, extras=extras, **common)
