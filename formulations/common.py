"""What the convex and NLP translations share: the convex scaling, status mapping, the relaxation slack, the
binding rows of P_max."""
from __future__ import annotations

import numpy as np

from ..dp import limiting_point
from ..model import SpeedProblem, Status

# The convex builds' speed unit, per problem kind: b in its square. P_time at 60 m/s (b in [0, 25]
# under the 300 m/s cap), measured side by side against 30 m/s (2026-12-15, direct path): the §7
# lap SOCP of the gap study (20 circuits x {1, 2, 4, 8} x their points, 727-9264 points) certified
# 80/80 at 60 m/s, 78/80 at 90, 74/80 at 30 (AlmostSolved, or Solved with a loose slack, at 8x);
# on those 74 certified at both units the optima agree to 1.1e-9 (median 3e-11). Random lap
# problems (tests' lap_problems, 8-40 points): 200 Solved 192 vs 185, certified 175 vs 172; 300
# more (derandomized) Solved 294 either way, certified 276 vs 277, certified lap times within
# 3.6e-8 of IPOPT's vs 1.0e-8 at 30 m/s (on such tiny lines a 60 m/s optimum came out up to
# 1.2e-7 low: Clarabel's 1e-8 feasibility in b-units is 4x looser in m²/s²; tol_feas 2.5e-9 did
# not help). 300 random seed-model instances within 1e-5 of the DP either way (worst 1.8e-6 vs
# 4.1e-6), 5 % more iterations; Monza 10^5 P_time accel-limited 34 iterations, 10.8 s (38, 12.0 s
# at 30 m/s). Not everywhere better: the Monza 10^5 lap SOCP is AlmostSolved at 60 (Solved at 90,
# AlmostSolved at 30), Hockenheim at 3·10^4 AlmostSolved (Solved at 30): the direct path retries
# (clarabel_direct.RETRY_UNITS_MPS). P_max stays at 30 m/s: at 60 its duals are noisier (a
# non-binding bound's dual 1.3e-6 on BMW M5 CS Main/HKS, Cherry Blossom, 8e-9 at 30), above the
# certificate's BINDING_DUAL. Earlier, on 301 random instances: 10 m/s left 2 profiles off by
# > 1e-5, 20 and 30 m/s none. The NLP has its own unit (nlp.NLP_SPEED_UNIT_MPS).
SPEED_UNITS_MPS = {"max": 30.0, "time": 60.0}


def speed_unit_mps(kind: str) -> float:
    """The convex builds' speed unit [m/s] for P_max ('max') or P_time ('time'); b is in its square."""
    return SPEED_UNITS_MPS[kind]


# A row binds when moving its rhs by one unit moves b_0 by more than this (dual sensitivity).
BINDING_DUAL = 1e-6

# Duality gap one decade tighter than Clarabel's default 1e-8 (feasibility stays at 1e-8). Points
# whose speed barely moves the lap time (a 300 m/s cap reached over a short segment: dT/db ~ d/v³)
# are otherwise left up to 1.5e-5 below the optimum (4 of 200 random instances). With this gap
# 300 of 300 random instances are Solved within 1e-5, and Monza at n = 10^5 is still Solved in
# the same 43 iterations; a 1e-9 feasibility tolerance turned some into AlmostSolved.
# Iterative refinement off: the KKT solves are accurate enough without it here, and it was 40 % of
# the time. Measured side by side (2026-12-15): Monza 1e5 P_time accel-limited 17.9 -> 10.7 s,
# the same 38 iterations, Solved, lap 7e-11 from the DP either way; the §7 lap SOCP on 8
# circuits x1 and x4: 35-45 % faster, every status the same or better (IMS x4 certified only
# without), lap times within 6e-11. (Faer instead of QDLDL: 22 s; equilibration off: 18.6 s.)
CLARABEL_SETTINGS = {"tol_gap_abs": 1e-9, "tol_gap_rel": 1e-9, "iterative_refinement_enable": False}

# A solve whose dual does not prove its optimum to CERTIFY_WIDTH (MODEL.md §8) is solved once more
# with Clarabel's feasibility tolerance at 1e-10 (globally it turned some solves AlmostSolved,
# above). Found by hypothesis (2026-12-16): a 5-point closed lap with a 1.25 m segment beside
# 750 m ones, P_time accel-limited, Solved in 13 iterations with a proven interval of width
# 2.7e-7 at 60 m/s; with tol_feas 1e-10, 14 iterations, width 3.4e-10 (at 30 and 90 m/s: 1.5e-9,
# 3.8e-10).
REFINE_SETTINGS = {"tol_feas": 1e-10}

INFEASIBLE_START = "infeasible: initial speed above the maximum safe speed"

CLARABEL_STATUS: dict[str, Status] = {
    "Solved": "solved",
    "AlmostSolved": "inaccurate",
    "PrimalInfeasible": "infeasible",
    "AlmostPrimalInfeasible": "infeasible",
}


def clarabel_status(raw: str) -> Status:
    return CLARABEL_STATUS.get(raw, "failed")


def classify(problem: SpeedProblem, status: Status) -> Status:
    """b = 0 satisfies every row unless the start speed is fixed: a solver's 'infeasible' on any
    other problem is its own failure, not a property of the problem."""
    return "failed" if status == "infeasible" and problem.options.start != "exactly" else status


def status_message(problem: SpeedProblem, status: Status, raw: str, solver: str) -> str:
    if status == "solved":
        return f"{solver}: {raw}"
    if status == "infeasible":
        return f"{INFEASIBLE_START} ({solver} status {raw})"
    if status == "inaccurate":
        return f"{solver} returned {raw}: inaccurate, not counted as a solution"
    if raw in ("Infeasible_Problem_Detected", "PrimalInfeasible", "AlmostPrimalInfeasible", "infeasible",
               "infeasible_inaccurate"):
        return f"{solver} failed: it reported {raw} on a problem that b = 0 always satisfies"
    return f"{solver} failed with status {raw}"


def affine(fn, n_args: int) -> tuple[np.ndarray, list[np.ndarray]]:
    """(constant, [coefficient of each argument]) of a function that is affine in its arguments,
    read off by evaluating it at 0 and at each unit vector: how the convex builds translate the
    SpeedProblem's §7 arithmetic into rows without restating it."""
    zero = [0.0] * n_args
    c0 = np.asarray(fn(*zero), dtype=float)
    coeffs = []
    for k in range(n_args):
        unit = list(zero)
        unit[k] = 1.0
        coeffs.append(np.asarray(fn(*unit), dtype=float) - c0)
    return c0, coeffs


def power_row_violation(problem: SpeedProblem, speed_mps: np.ndarray) -> float:
    """Largest relative violation of the exact power row F_k d_k <= P·2d_k/(v_i+v_j) at a profile
    (0 when it holds everywhere, or without power)."""
    if not problem.has_power:
        return 0.0
    i, j = problem.seg_from, problem.seg_to
    b = speed_mps**2
    with np.errstate(divide="ignore"):
        allowed = problem.power_rhs_m2ps2(problem.segment_time_s(speed_mps[i], speed_mps[j]))
    excess = problem.longitudinal_m2ps2(b[i], b[j]) - allowed
    return float(max(0.0, np.max(excess / np.maximum(allowed, 1e-300))))


def relaxation_slack(problem: SpeedProblem, kind: str, speed_mps: np.ndarray, time_s: np.ndarray | None) -> float:
    """How far the convex optimum is from solving the exact §7 problem (0: exact; MODEL.md §7).

    P_time: max_k (t_k - 2 d_k/(v_i+v_j)) / t_k, the time cones' looseness where the power row
    uses t_k. P_max (t_k is free there): the exact power row's largest relative violation at the
    returned speeds. 0 without a power row: no relaxation at all."""
    if not problem.has_power or time_s is None:
        return 0.0
    if kind == "max":
        return power_row_violation(problem, speed_mps)
    exact = problem.segment_time_s(speed_mps[problem.seg_from], speed_mps[problem.seg_to])
    return float(np.max((time_s - exact) / time_s))


def binding_rows(problem: SpeedProblem, bound_dual: np.ndarray, braking_dual: np.ndarray) -> dict:
    """Binding rows of P_max from its duals, checked against the DP's braking chain.

    `bound_dual[i]` is the sensitivity of b_0 to the upper bound on b_i (lateral or cap row),
    `braking_dual[k]` the sensitivity of b_0 to the braking rhs of segment k; both >= 0.
    The DP predicts: bound binds at j* only, braking binds on segments 0 .. j*-1.
    """
    upper = problem.upper_bound_sq()
    j_star = limiting_point(upper, problem.braking_rhs_m2ps2, problem.closed)
    lateral = [int(i) for i in np.flatnonzero(bound_dual > BINDING_DUAL)]
    braking = [int(k) for k in np.flatnonzero(braking_dual > BINDING_DUAL)]
    return {"binding_lateral": lateral, "binding_braking": braking, "dp_limiting_index": j_star,
            "matches_dp": lateral == [j_star] and braking == list(range(j_star))}
