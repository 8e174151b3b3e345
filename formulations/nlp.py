"""P_max and P_time in speed variables v, with the nonlinear downforce lateral condition,
written with CasADi whole-vector expressions and solved by IPOPT (MUMPS). MODEL.md §6, §7.

The §7 rows (drag, combined grip, power) come from the SpeedProblem's own arithmetic, evaluated
on CasADi expressions: longitudinal 2dF/m = v_j²(1 + delta) - v_i²(1 - delta), braking
-2dF/m <= 2 beta d and driving 2dF/m <= 2 alpha d, or with combined grip the friction ellipse at
the exit (braking) and entry (driving), and power F d <= P t with t = 2d/(v_i + v_j) exactly.
Without extensions the rows are exactly  v_j² - v_i² in [-2 beta d, 2 alpha d].
"""
from __future__ import annotations

import time
from typing import Any

import casadi as ca
import numpy as np

from ..dp import greatest_profile_sq
from ..budget import remaining_s
from ..model import G_MPS2, Kind, SpeedProblem, SpeedProfile, Status
from .common import classify, status_message

# The NLP's variables are v / NLP_SPEED_UNIT_MPS (IPOPT's settings below were measured with it).
NLP_SPEED_UNIT_MPS = 30.0
SPEED_FLOOR_MPS = 1e-2  # keeps 2d/(v_i + v_j) finite
IPOPT_OPTIONS: dict[str, Any] = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                 "ipopt.linear_solver": "mumps", "ipopt.tol": 1e-10, "ipopt.max_iter": 3000,
                 "ipopt.max_cpu_time": 900.0,  # a stuck solve ends as a reported failure
                 "ipopt.min_refinement_steps": 0}
# min_refinement_steps 0: IPOPT still refines a solve whose residual ratio exceeds residual_ratio_max;
# it no longer does one back solve more on every solve. Measured (2026-12-15, Monza 10^5 P_time
# accel-limited, cold): 10.8 -> 9.6 s, the same 47 iterations and the same profile to the last digit
# (max rel. diff vs DP 1.86e-7 either way).
# From the DP profile, pushed 1e-3 into the interior with barrier 1e-3. Measured side by side
# (2026-12-15) against the earlier 1e-9 pushes and barrier 1e-6, which sit on the DP's tight rows
# (ill-conditioned KKT systems: MUMPS's delayed pivots made each iteration up to 3x dearer):
# 8 circuits x {10^3, 10^4} x {time-accel, lap} plus the 144 seed cases, iterations 4374 -> 4382,
# IPOPT time summed 66.0 -> 26.7 s (lap at 10^4: 74-284 -> 33-56 iterations; seed cases ~25 %
# more iterations, of a few ms), every status the same, profiles within 2.4e-7 of the reference;
# Monza 10^5 P_time accel-limited 12.6 -> 8.4 s, P_max 16.2 -> 10.7 s.
WARM_OPTIONS: dict[str, Any] = {"ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-3, "ipopt.warm_start_bound_push": 1e-3,
                "ipopt.warm_start_mult_bound_push": 1e-3}
IPOPT_STATUS: dict[str, Status] = {"Solve_Succeeded": "solved", "Solved_To_Acceptable_Level": "inaccurate",
                "Infeasible_Problem_Detected": "infeasible"}


def speed_rows(problem: SpeedProblem, v: Any, length_m: Any = None, curvature_per_m: Any = None
               ) -> tuple[list[Any], list[np.ndarray], list[np.ndarray], Any]:
    """The §6/§7 rows in speeds v [m/s] (a CasADi vector of n) as (rows, lower, upper, lap time
    expression). `length_m` (segments) and `curvature_per_m` (points, signed allowed): the line's
    geometry as expressions instead of the problem's arrays (apexdp_opt.line.nlp); the lateral row
    is then written squared, (m v² κ)² ≤ (μ (m g + C v²))², valid at every point whatever κ's sign."""
    i, j = problem.seg_from, problem.seg_to
    m = problem.mass_kg
    given = length_m is None
    d = problem.segment_length_m if given else length_m
    kappa: Any = problem.curvature_per_m if curvature_per_m is None else curvature_per_m
    v2 = v**2
    vi, vj = v[ca.DM(i)], v[ca.DM(j)]  # a DM index: 0.01 s at n = 10^5, a Python list 0.22 s
    g: list[Any] = []
    lbg: list[np.ndarray] = []
    ubg: list[np.ndarray] = []

    def row(expr, lower, upper) -> None:
        g.append(expr)
        lbg.append(np.broadcast_to(lower, (expr.shape[0],)))
        ubg.append(np.broadcast_to(upper, (expr.shape[0],)))

    grip_load = problem.grip * (m * G_MPS2 + problem.downforce_coeff_kg_per_m * v2)
    if curvature_per_m is None:
        # lateral with downforce, nonlinear form: m v² kappa <= mu (m g + C v²)
        corner = np.flatnonzero(problem.cornering)
        vc2 = v2[ca.DM(corner)]
        row(m * vc2 * kappa[corner] - problem.grip * problem.downforce_coeff_kg_per_m * vc2, -np.inf,
            problem.grip * m * G_MPS2)
    else:
        weight = m * G_MPS2  # in units of the car's weight: the squares stay O(1)
        row((m * v2 * kappa / weight) ** 2 - (grip_load / weight) ** 2, -np.inf, 0.0)
    longitudinal = problem.longitudinal_m2ps2(vi**2, vj**2, length_m=length_m)  # 2 d F / m
    if not problem.options.combined_grip and given:
        row(longitudinal, -problem.braking_rhs_m2ps2,
            problem.accel_rhs_m2ps2 if problem.options.accel_limited else np.inf)
    elif not problem.options.combined_grip:  # the bounds move with the line's d: rows, not bounds
        row(longitudinal + 2 * problem.braking_decel_mps2 * d, 0.0, np.inf)
        if problem.options.accel_limited:
            row(longitudinal - 2 * problem.accel_mps2 * d, -np.inf, 0.0)
    else:
        kj, ki = (kappa[j], kappa[i]) if given else (kappa[ca.DM(j)], kappa[ca.DM(i)])
        brake_use = ca.fmax(0, -longitudinal) / (2 * d)  # braking deceleration the tyre provides [m/s²]
        row(problem.ellipse_excess(brake_use, problem.braking_decel_mps2, vj**2, kj), -np.inf, 0.0)
        if problem.options.accel_limited:
            drive_use = ca.fmax(0, longitudinal) / (2 * d)
            row(problem.ellipse_excess(drive_use, problem.accel_mps2, vi**2, ki), -np.inf, 0.0)
    if problem.has_power:
        # F d <= P t with t = 2d/(v_i + v_j):  longitudinal·(v_i + v_j) <= power_rhs(2 d)
        if given:
            row(longitudinal * (vi + vj), -np.inf, problem.power_rhs_m2ps2(2 * d) + np.zeros(len(d)))
        else:
            row(longitudinal * (vi + vj) - problem.power_rhs_m2ps2(2 * d), -np.inf, 0.0)
    return g, lbg, ubg, ca.sum1(problem.segment_time_s(vi, vj, length_m=length_m))


def formulate(problem: SpeedProblem, kind: Kind) -> tuple[dict, dict]:
    """The NLP {x, f, g} in v / NLP_SPEED_UNIT_MPS and its bounds {lbx, ubx, lbg, ubg}."""
    n = problem.n
    x = ca.MX.sym("v", n)
    g, lbg, ubg, lap = speed_rows(problem, NLP_SPEED_UNIT_MPS * x)
    lbx = np.full(n, SPEED_FLOOR_MPS / NLP_SPEED_UNIT_MPS)
    ubx = np.full(n, problem.speed_cap_mps / NLP_SPEED_UNIT_MPS)
    if problem.start_bound_sq is not None and problem.options.initial_speed_mps is not None:
        v0 = problem.options.initial_speed_mps / NLP_SPEED_UNIT_MPS
        ubx[0] = min(ubx[0], v0)
        if problem.options.start == "exactly":
            lbx[0] = v0
    if np.any(lbx > ubx):
        lbx = np.minimum(lbx, ubx)  # a start slower than the floor: the floor yields to it
    f = -x[0] if kind == "max" else lap
    return {"x": x, "f": f, "g": ca.vertcat(*g)}, {"lbx": lbx, "ubx": ubx, "lbg": np.concatenate(lbg),
                                                      "ubg": np.concatenate(ubg)}


# The cold start: a constant speed, this fraction of the slowest local limit (feasible, DP-free).
# Measured side by side (2026-12-15), 0.5 -> 0.9: Monza 10^5 P_time accel-limited 59 -> 47
# iterations (0.2: 168; 0.95 and 1.0: 47, 48); the 144 seed cases 4615 -> 4478
# iterations, 8 circuits x {10^3, 10^4} x {time-accel, lap} 5723 -> 5480, every status and every
# profile the same (tests' tolerance), IPOPT time summed 30.7 -> 23.4 s (with min_refinement_steps 0).
COLD_FRACTION = 0.9


def initial_guess_mps(problem: SpeedProblem, warm_start: bool) -> np.ndarray:
    """Warm: the DP profile. Cold: COLD_FRACTION of the slowest local limit everywhere (feasible, DP-free).

    With combined grip the DP profile sits on the non-smooth ellipse boundary and is a poor start
    (measured: cold 50 iterations vs warm > 400 at n = 6000); start cold there."""
    if warm_start:
        return np.sqrt(greatest_profile_sq(problem))
    return np.full(problem.n, COLD_FRACTION * float(np.min(problem.local_limit_mps())))


def _violation(value: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> float:
    """Largest bound violation relative to the bound's size (rows mix N and m²/s²)."""
    with np.errstate(invalid="ignore"):
        over = np.maximum((lower - value) / (1 + np.abs(lower)), (value - upper) / (1 + np.abs(upper)))
    return float(np.max(np.nan_to_num(over, nan=0.0, neginf=0.0), initial=0.0))


# One nlpsol per problem, not one per track with the car's numbers as parameters: building
# (formulate + nlpsol) took 0.72/0.89 s of 5.9/7.6 s for the 144 seed solves of `make compare`
# (measured 2026-12-16, one process), which bounds what a cached solver could save; IPOPT's
# iterations are the rest. expand=True (SX) made that build 7.3 s and the solves 5.6-5.8 s
# against 5.0-6.4 s (answers within 5e-14): not kept.
def solve_nlp(problem: SpeedProblem, kind: Kind = "time", warm_start: bool = False) -> SpeedProfile:
    """Solve with IPOPT. Only Solve_Succeeded counts; Solved_To_Acceptable_Level is inaccurate."""
    t0 = time.perf_counter()
    nlp, bounds = formulate(problem, kind)
    left = remaining_s()
    solver = ca.nlpsol("apexdp", "ipopt", nlp, IPOPT_OPTIONS | (WARM_OPTIONS if warm_start else {})
                       | ({} if left is None else {"ipopt.max_wall_time": left}))
    x0 = np.clip(initial_guess_mps(problem, warm_start) / NLP_SPEED_UNIT_MPS, bounds["lbx"], bounds["ubx"])
    build_t = time.perf_counter() - t0
    t1 = time.perf_counter()
    sol = solver(x0=x0, **bounds)
    solve_t = time.perf_counter() - t1
    stats = solver.stats()
    raw = str(stats["return_status"])
    status = classify(problem, IPOPT_STATUS.get(raw, "failed"))
    g = np.asarray(sol["g"]).ravel()
    x = np.asarray(sol["x"]).ravel()
    violation = max(_violation(g, bounds["lbg"], bounds["ubg"]), _violation(x, bounds["lbx"], bounds["ubx"]))
    common: dict[str, Any] = dict(build_time_s=build_t, solve_time_s=solve_t, solver_status=raw,
                  iterations=int(stats.get("iter_count", -1)), primal_residual=violation,
                  objective=float(sol["f"]), extras={"warm_start": warm_start, "constraint_violation": violation})
    message = status_message(problem, status, raw, "ipopt")
    if status != "solved":
        return SpeedProfile.of(problem, "ipopt", kind, status, message, **common)
    speed = NLP_SPEED_UNIT_MPS * x
    if kind == "max":
        common["objective"] = float(speed[0])
    return SpeedProfile.of(problem, "ipopt", kind, status, message, speed, **common)
