"""P_max and P_time in squared-speed variables, written in CVXPY, solved by Clarabel.

Reads like MODEL.md §5 and §7; each constraint is one line. Variables are b in the square of
common.speed_unit_mps(kind); the §7 rows come from the SpeedProblem's own arithmetic through `affine`.
"""
from __future__ import annotations

import time
from typing import Any

import cvxpy as cp
import numpy as np

from ..model import SpeedProblem, SpeedProfile
from .common import (CLARABEL_SETTINGS, affine, certificate, classify, convex_verdict,
                     relaxation_slack, speed_unit_mps, status_message)

CVXPY_STATUS = {cp.OPTIMAL: "solved", cp.OPTIMAL_INACCURATE: "inaccurate", cp.INFEASIBLE: "infeasible",
                cp.INFEASIBLE_INACCURATE: "infeasible"}


def _rows_of(problem: SpeedProblem, b: cp.Variable, sq: float) -> dict[str, Any]:
    """The §7 quantities as CVXPY expressions in b (units of sq m²/s²): longitudinal 2dF/m [sq], and
    per point the normal-load and lateral-load ratios."""
    i, j = problem.seg_from, problem.seg_to
    c0, (ci, cj) = affine(problem.longitudinal_m2ps2, 2)
    n0, (n1,) = affine(lambda x: problem.normal_load_ratio(sq * x), 1)
    _, (y1,) = affine(lambda x: problem.lateral_load_ratio(sq * x, problem.curvature_per_m), 1)
    return {"long": cp.multiply(ci, b[i]) + cp.multiply(cj, b[j]) + c0,
            "normal": float(n0) + float(n1) * b, "lateral": cp.multiply(y1, b)}


def formulate(problem: SpeedProblem, kind: str) -> tuple[cp.Problem, cp.Variable, cp.Variable | None, dict]:
    """The CVXPY problem, its variables b (in speed_unit_mps(kind)²) and t (s, or None) and its named
    constraints."""
    n, m, i, j = problem.n, len(problem.segment_length_m), problem.seg_from, problem.seg_to
    unit = speed_unit_mps(kind)
    sq = unit * unit
    d = problem.segment_length_m
    corner = np.flatnonzero(problem.cornering)
    b = cp.Variable(n, name="b")
    e = _rows_of(problem, b, sq)
    rows = {
        # lateral with downforce: b_i (kappa_i - mu C/m) <= mu g at cornering points
        "lateral": cp.multiply(problem.lateral_coeff_per_m[corner], b[corner]) <= problem.lateral_rhs_mps2 / sq,
        # 0 <= b_i <= V_cap²
        "lower": b >= 0,
        "cap": b <= problem.speed_cap_mps**2 / sq,
    }
    if not problem.options.combined_grip:
        # braking: -2 d F / m <= 2 beta d  (no drag: b_i - b_{i+1} <= 2 beta d_i; indices wrap)
        rows["braking"] = -e["long"] <= problem.braking_rhs_m2ps2 / sq
        if problem.options.accel_limited:
            # driving: 2 d F / m <= 2 alpha d
            rows["accel"] = e["long"] <= problem.accel_rhs_m2ps2 / sq
    else:
        # friction ellipse: braking share p_k at the exit j, driving share q_k at the entry i
        p = cp.Variable(m, name="brake_share", nonneg=True)
        rows["braking"] = -e["long"] <= cp.multiply(problem.braking_rhs_m2ps2 / sq, p)
        rows["brake_ellipse"] = cp.SOC(e["normal"][j], cp.vstack([p, e["lateral"][j]]), axis=0)
        if problem.options.accel_limited:
            q = cp.Variable(m, name="drive_share", nonneg=True)
            rows["accel"] = e["long"] <= cp.multiply(problem.accel_rhs_m2ps2 / sq, q)
            rows["drive_ellipse"] = cp.SOC(e["normal"][i], cp.vstack([q, e["lateral"][i]]), axis=0)
    t = None
    if kind == "time" or problem.has_power:
        # t_k >= 2 d_k / (v_i + v_j): the segment time (seconds, speeds in `unit`)
        t = cp.Variable(m, name="t")
        rows["time"] = t >= cp.multiply(2 * d / unit, cp.inv_pos(cp.sqrt(b[i]) + cp.sqrt(b[j])))
    if problem.has_power:
        # power: F_k d_k <= P t_k, i.e. 2 d F / m <= 2 P t / m
        rows["power"] = e["long"] <= problem.power_rhs_m2ps2(t) / sq
    if problem.options.start == "at_most":
        rows["start"] = b[0] <= problem.start_bound_sq / sq
    elif problem.options.start == "exactly":
        rows["start"] = b[0] == problem.start_bound_sq / sq
    objective = cp.Maximize(b[0]) if kind == "max" else cp.Minimize(cp.sum(t))
    return cp.Problem(objective, list(rows.values())), b, t, rows


def solve_cvxpy(problem: SpeedProblem, kind: str = "time") -> SpeedProfile:
    """Solve with CVXPY + Clarabel. Build time includes CVXPY's canonicalisation."""
    t0 = time.perf_counter()
    prob, b, t, rows = formulate(problem, kind)
    try:
        prob.solve(solver=cp.CLARABEL, **CLARABEL_SETTINGS)
        failure = None
    except cp.error.SolverError as exc:
        failure = str(exc)
    wall = time.perf_counter() - t0
    stats = prob.solver_stats
    # CVXPY reports its own status names, not Clarabel's; residuals are not passed through
    raw = prob.status if failure is None else "solver_error"
    status = classify(problem, CVXPY_STATUS.get(raw, "failed"))  # type: ignore[arg-type]
    solve_t = float(stats.solve_time) if stats is not None and stats.solve_time is not None else wall
    common = dict(build_time_s=wall - solve_t, solve_time_s=solve_t, solver_status=raw,
                  iterations=None if stats is None else stats.num_iters)
    message = status_message(problem, status, raw, "clarabel (cvxpy)") if failure is None else f"clarabel failed: {failure}"
    if status != "solved" or b.value is None:
        return SpeedProfile.of(problem, "clarabel", kind, status, message, **common)  # type: ignore[arg-type]
    speed = speed_unit_mps(kind) * np.sqrt(np.maximum(b.value, 0.0))
    extras = {}
    if kind == "max" and not problem.has_extensions:
        bound = np.zeros(problem.n)
        bound[np.flatnonzero(problem.cornering)] = rows["lateral"].dual_value * problem.lateral_coeff_per_m[problem.cornering]
        bound += rows["cap"].dual_value
        extras["certificate"] = certificate(problem, bound, rows["braking"].dual_value)
    slack = relaxation_slack(problem, kind, speed, None if t is None else np.asarray(t.value))
    certified, verdict = convex_verdict(problem, kind, slack, speed)
    objective = float(speed[0]) if kind == "max" else float(prob.value)
    return SpeedProfile.of(problem, "clarabel", kind, status, f"{message}; {verdict}", speed,  # type: ignore[arg-type]
                           objective=objective, extras=extras, relaxation_slack=slack, certified=certified, **common)
