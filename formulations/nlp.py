"""P_max and P_time in speed variables v, with the nonlinear downforce lateral condition,
written with CasADi whole-vector expressions and solved by IPOPT (MUMPS). MODEL.md §6.

Optional extensions (off unless the SpeedOptions ask): aero drag k v², a power limit P, and
combined grip (friction ellipse on the tyre force, MODEL.md §7).
With force F on segment i->j and drag at the segment's mean squared speed,
    m (v_j² - v_i²) / (2 d) = F - k (v_i² + v_j²) / 2,   -m beta <= F <= m alpha,   F v_i <= P,
which the DP's extension steps (apexdp_opt.dp.extension_steps) use too. With k = 0 and no P the
row is exactly  v_j² - v_i² in [-2 beta d, 2 alpha d].
"""
from __future__ import annotations

import time

import casadi as ca
import numpy as np

from apexdp_opt.dp import greatest_profile_sq
from apexdp_opt.model import G_MPS2, SpeedProblem, SpeedProfile

from .common import SPEED_UNIT_MPS, status_message

SPEED_FLOOR_MPS = 1e-2  # keeps 2d/(v_i + v_j) finite
IPOPT_OPTIONS = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                 "ipopt.linear_solver": "mumps", "ipopt.tol": 1e-10, "ipopt.max_iter": 3000,
                 "ipopt.max_cpu_time": 900.0}  # a stuck solve ends as a reported failure
# from the DP profile: start near the boundary with a small barrier (14 vs 25 iterations on
# Cherry Blossom, accel-limited P_time)
WARM_OPTIONS = {"ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-6, "ipopt.warm_start_bound_push": 1e-9,
                "ipopt.warm_start_mult_bound_push": 1e-9}
IPOPT_STATUS = {"Solve_Succeeded": "solved", "Solved_To_Acceptable_Level": "inaccurate",
                "Infeasible_Problem_Detected": "infeasible"}


def formulate(problem: SpeedProblem, kind: str) -> tuple[dict, dict]:
    """The NLP {x, f, g} in v / SPEED_UNIT_MPS and its bounds {lbx, ubx, lbg, ubg}."""
    n, i, j = problem.n, problem.seg_from, problem.seg_to
    d, m, k = problem.segment_length_m, problem.mass_kg, problem.options.drag_coeff_kg_per_m
    corner = np.flatnonzero(problem.cornering)
    x = ca.MX.sym("v", n)
    v = SPEED_UNIT_MPS * x
    v2 = v**2
    vi, vj = v[list(i)], v[list(j)]
    g, lbg, ubg = [], [], []
    # lateral with downforce, nonlinear form: m v² kappa <= mu (m g + C v²)
    vc2 = v2[list(corner)]
    g.append(m * vc2 * problem.curvature_per_m[corner] - problem.grip * problem.downforce_coeff_kg_per_m * vc2)
    lbg.append(np.full(len(corner), -np.inf))
    ubg.append(np.full(len(corner), problem.grip * m * G_MPS2))
    # longitudinal: v_j² - v_i² (+ drag term) = 2 d F / m, F the tyre force
    longitudinal = vj**2 - vi**2 + k * d * (vi**2 + vj**2) / m
    if not problem.options.combined_grip:
        # in [-2 beta d, 2 alpha d]
        g.append(longitudinal)
        lbg.append(-problem.braking_rhs_m2ps2)
        ubg.append(problem.accel_rhs_m2ps2 if problem.options.accel_limited else np.full(len(d), np.inf))
    else:
        # friction ellipse: (F⁺ / (m alpha s_i))² + r_i² <= 1 and (F⁻ / (m beta s_j))² + r_j² <= 1
        accel_share = longitudinal / (2 * d * problem.accel_mps2 * problem.grip_scale(vi**2))
        brake_share = -longitudinal / (2 * d * problem.braking_decel_mps2 * problem.grip_scale(vj**2))
        r_i = problem.lateral_usage(vi**2, problem.curvature_per_m[i])
        r_j = problem.lateral_usage(vj**2, problem.curvature_per_m[j])
        rows = [ca.fmax(0, brake_share) ** 2 + r_j**2]
        if problem.options.accel_limited:
            rows.append(ca.fmax(0, accel_share) ** 2 + r_i**2)
        for row in rows:
            g.append(row)
            lbg.append(np.full(len(d), -np.inf))
            ubg.append(np.ones(len(d)))
    if problem.options.accel_limited and problem.options.power_w is not None:
        # power: F v_i <= P with F = m · longitudinal / (2 d)
        g.append(longitudinal * vi)
        lbg.append(np.full(len(d), -np.inf))
        ubg.append(2 * d * problem.options.power_w / m)
    lbx = np.full(n, SPEED_FLOOR_MPS / SPEED_UNIT_MPS)
    ubx = np.full(n, problem.speed_cap_mps / SPEED_UNIT_MPS)
    if problem.start_bound_sq is not None:
        v0 = problem.options.initial_speed_mps / SPEED_UNIT_MPS
        ubx[0] = min(ubx[0], v0)
        if problem.options.start == "exactly":
            lbx[0] = v0
    f = -x[0] if kind == "max" else ca.sum1(2 * d / (vi + vj))
    return {"x": x, "f": f, "g": ca.vertcat(*g)}, {"lbx": lbx, "ubx": ubx, "lbg": np.concatenate(lbg),
                                                      "ubg": np.concatenate(ubg)}


def initial_guess_mps(problem: SpeedProblem, warm_start: bool) -> np.ndarray:
    """Warm: the DP profile. Cold: half the slowest local limit everywhere (feasible, DP-free).

    With combined grip the DP profile sits on the non-smooth ellipse boundary and is a poor start
    (measured: cold 50 iterations vs warm > 400 at n = 6000); start cold there."""
    if warm_start:
        return np.sqrt(greatest_profile_sq(problem))
    return np.full(problem.n, 0.5 * float(np.min(problem.local_limit_mps())))


def _violation(value: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> float:
    """Largest bound violation relative to the bound's size (rows mix N and m²/s²)."""
    with np.errstate(invalid="ignore"):
        over = np.maximum((lower - value) / (1 + np.abs(lower)), (value - upper) / (1 + np.abs(upper)))
    return float(np.max(np.nan_to_num(over, nan=0.0, neginf=0.0), initial=0.0))


def solve_nlp(problem: SpeedProblem, kind: str = "time", warm_start: bool = False) -> SpeedProfile:
    """Solve with IPOPT. Only Solve_Succeeded counts; Solved_To_Acceptable_Level is inaccurate."""
    t0 = time.perf_counter()
    nlp, bounds = formulate(problem, kind)
    solver = ca.nlpsol("apexdp", "ipopt", nlp, IPOPT_OPTIONS | (WARM_OPTIONS if warm_start else {}))
    x0 = np.clip(initial_guess_mps(problem, warm_start) / SPEED_UNIT_MPS, bounds["lbx"], bounds["ubx"])
    build_t = time.perf_counter() - t0
    t1 = time.perf_counter()
    sol = solver(x0=x0, **bounds)
    solve_t = time.perf_counter() - t1
    stats = solver.stats()
    raw = str(stats["return_status"])
    status = IPOPT_STATUS.get(raw, "failed")
    g = np.asarray(sol["g"]).ravel()
    x = np.asarray(sol["x"]).ravel()
    violation = max(_violation(g, bounds["lbg"], bounds["ubg"]), _violation(x, bounds["lbx"], bounds["ubx"]))
    common = dict(build_time_s=build_t, solve_time_s=solve_t, solver_status=raw,
                  iterations=int(stats.get("iter_count", -1)), primal_residual=violation,
                  objective=float(sol["f"]), extras={"warm_start": warm_start, "constraint_violation": violation})
    message = status_message(problem, status, raw, "ipopt")
    if status != "solved":
        return SpeedProfile("ipopt", kind, status, message, None, None, **common)
    speed = SPEED_UNIT_MPS * x
    if kind == "max":
        common["objective"] = float(speed[0])
    return SpeedProfile("ipopt", kind, status, message, speed, problem.lap_time_s(speed), **common)
