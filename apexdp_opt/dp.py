"""Backward dynamic programming and the forward acceleration pass (MODEL.md §3, §5).

Everything works in squared speeds b = v². Each pass has a plain-loop reference (the readable
definition) and a vectorised version (reversed cumulative minimum over prefix sums); tests
check they agree. Closed laps start at the slowest point, where the profile is pinned.
"""
from __future__ import annotations

import time
from typing import Callable

import numpy as np

from .model import SpeedProblem, SpeedProfile

Step = Callable[[float, int], float]


def _order(n: int, last: int | None = None, first: int | None = None) -> np.ndarray:
    """Point order of one trip around a loop ending at `last` or starting at `first`."""
    start = (last + 1) if last is not None else first
    return (start + np.arange(n)) % n


# --- reference loops -----------------------------------------------------------------------
def backward_loop_sq(upper_sq: np.ndarray, step: Step, closed: bool) -> np.ndarray:
    """B_i = min(U_i, step(B_{i+1}, i)); open: B_{n-1} = U_{n-1}; closed: once round from argmin U.

    `step(b_next, k)` is the largest b at the start of segment k that can brake to b_next.
    """
    n = len(upper_sq)
    order = _order(n, last=int(np.argmin(upper_sq))) if closed else np.arange(n)
    b = np.array(upper_sq, dtype=float)
    for pos in range(n - 2, -1, -1):
        i = order[pos]
        b[i] = min(upper_sq[i], step(b[order[pos + 1]], i))
    return b


def forward_loop_sq(bound_sq: np.ndarray, step: Step, closed: bool, max_laps: int = 50) -> np.ndarray:
    """F_{i+1} = min(B_{i+1}, step(F_i, i)); open: F_0 = B_0; closed: once round from argmin B.

    `step(b, k)` is the largest b reachable at the end of segment k from b at its start. With
    drag a closed lap may need more than one trip; it repeats until the start value is fixed.
    """
    n = len(bound_sq)
    order = _order(n, first=int(np.argmin(bound_sq))) if closed else np.arange(n)
    f = np.array(bound_sq, dtype=float)
    for _ in range(max_laps):
        for pos in range(1, n):
            i = order[pos]
            f[i] = min(bound_sq[i], step(f[order[pos - 1]], order[pos - 1]))
        if not closed:
            return f
        again = min(bound_sq[order[0]], step(f[order[-1]], order[-1]))
        if again >= f[order[0]]:
            return f
        f[order[0]] = again
    raise RuntimeError("closed-lap forward pass did not settle")


def backward_loop_linear_sq(upper_sq: np.ndarray, braking_rhs: np.ndarray, closed: bool) -> np.ndarray:
    """Reference loop for the linear case: step = b_next + 2 beta d_i."""
    return backward_loop_sq(upper_sq, lambda b, k: b + braking_rhs[k], closed)


def forward_loop_linear_sq(bound_sq: np.ndarray, accel_rhs: np.ndarray, closed: bool) -> np.ndarray:
    """Reference loop for the linear case: step = b + 2 alpha d_i."""
    return forward_loop_sq(bound_sq, lambda b, k: b + accel_rhs[k], closed)


# --- vectorised ----------------------------------------------------------------------------
def _prefix(rhs: np.ndarray) -> np.ndarray:
    """Prefix sums [0, c_0, c_0 + c_1, ...] in extended precision: B_i = (U_j + S_j) - S_i
    cancels S, whose size is the whole lap's braking budget; float64 would cost ~eps·S/B."""
    return np.concatenate((np.zeros(1, dtype=np.longdouble), np.cumsum(rhs, dtype=np.longdouble)))


def _open_backward(upper_sq: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    s = _prefix(rhs)
    # the outer minimum keeps B_i <= U_i exact despite the (U + S) - S round trip
    return np.minimum(upper_sq, (np.minimum.accumulate((upper_sq + s)[::-1])[::-1] - s).astype(float))


def _around(open_pass: Callable[[np.ndarray, np.ndarray], np.ndarray], values: np.ndarray, rhs: np.ndarray,
            closed: bool, pin: str) -> np.ndarray:
    """Run an open pass; on a closed lap, on the loop rotated so that the slowest point (where
    the profile is pinned) comes last (`pin='last'`, backward) or first (`pin='first'`, forward)."""
    if not closed:
        return open_pass(values, rhs)
    k = int(np.argmin(values))
    order = _order(len(values), last=k) if pin == "last" else _order(len(values), first=k)
    out = np.empty_like(values, dtype=float)
    out[order] = open_pass(values[order], rhs[order[:-1]])
    return out


def backward_sq(upper_sq: np.ndarray, braking_rhs: np.ndarray, closed: bool) -> np.ndarray:
    """Vectorised backward pass: B_i = min_{j>=i}(U_j + S_j) - S_i (MODEL.md §3)."""
    return _around(_open_backward, upper_sq, braking_rhs, closed, pin="last")


def _open_forward(bound_sq: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    a = _prefix(rhs)
    return np.minimum(bound_sq, (np.minimum.accumulate(bound_sq - a) + a).astype(float))


def forward_sq(bound_sq: np.ndarray, accel_rhs: np.ndarray, closed: bool) -> np.ndarray:
    """Vectorised forward pass: F_i = A_i + min_{j<=i}(B_j - A_j)."""
    return _around(_open_forward, bound_sq, accel_rhs, closed, pin="first")


def limiting_indices(upper_sq: np.ndarray, braking_rhs: np.ndarray, closed: bool) -> np.ndarray:
    """For every point i, the point j >= i whose bound propagates back to i by full braking
    (the nearest j attaining min_{j>=i}(U_j + S_j))."""
    n = len(upper_sq)
    order = _order(n, last=int(np.argmin(upper_sq))) if closed else np.arange(n)
    u, rhs = upper_sq[order], braking_rhs[order[: n - 1]]
    v = u + _prefix(rhs)
    running = np.minimum.accumulate(v[::-1])[::-1]
    flagged = np.where(v == running, np.arange(n), n)
    local = np.minimum.accumulate(flagged[::-1])[::-1]
    out = np.empty(n, dtype=int)
    out[order] = order[local]
    return out


# --- drag, power and combined grip (the NLP's extensions), discretised as in formulations/nlp.py
def extension_steps(problem: SpeedProblem) -> tuple[Step, Step]:
    """Braking and acceleration steps with drag k·(b_i + b_j)/2 and tyre force F on segment i->j:
    m (b_j - b_i)/(2 d) = F - k (b_i + b_j)/2,  -F_brake(b_j) <= F <= F_drive(b_i),  F sqrt(b_i) <= P.
    F_drive = m alpha, F_brake = m beta; with combined grip each is scaled by the grip scale and by
    sqrt(1 - r²), r the lateral usage at the point where it is evaluated (drive: entry i, brake:
    exit j). Both steps are explicit in the known end, so the passes stay one sweep each."""
    m, k = problem.mass_kg, problem.options.drag_coeff_kg_per_m
    beta, alpha, power = problem.braking_decel_mps2, problem.accel_mps2, problem.options.power_w
    d, kappa, i_of, j_of = problem.segment_length_m, problem.curvature_per_m, problem.seg_from, problem.seg_to

    def share(b: float, point: int) -> float:
        if not problem.options.combined_grip:
            return 1.0
        r = problem.lateral_usage(b, kappa[point])
        return problem.grip_scale(b) * np.sqrt(max(0.0, 1.0 - r * r))

    def brake(b_next: float, seg: int) -> float:
        if d[seg] <= 0:
            return b_next
        g = m / (2.0 * d[seg])
        return (m * beta * share(b_next, j_of[seg]) + b_next * (g + k / 2)) / (g - k / 2)

    def accel(b: float, seg: int) -> float:
        if d[seg] <= 0:
            return b
        g = m / (2.0 * d[seg])
        force = m * alpha * share(b, i_of[seg])
        if power is not None and b > 0:
            force = min(force, power / np.sqrt(b))
        return max(0.0, (force + b * (g - k / 2)) / (g + k / 2))

    return brake, accel


# --- the method ----------------------------------------------------------------------------
def backward_profile_sq(problem: SpeedProblem) -> np.ndarray:
    """B: the backward (braking) pass on the problem's bounds U; vectorised for the linear model."""
    upper = problem.upper_bound_sq()
    if problem.has_extensions:
        return backward_loop_sq(upper, extension_steps(problem)[0], problem.closed)
    return backward_sq(upper, problem.braking_rhs_m2ps2, problem.closed)


def forward_profile_sq(problem: SpeedProblem, backward_sq_profile: np.ndarray) -> np.ndarray:
    """The forward (acceleration) pass on a backward profile; the identity without accel limits."""
    if not problem.options.accel_limited:
        return backward_sq_profile
    if problem.has_extensions:
        return forward_loop_sq(backward_sq_profile, extension_steps(problem)[1], problem.closed)
    return forward_sq(backward_sq_profile, problem.accel_rhs_m2ps2, problem.closed)


def greatest_profile_sq(problem: SpeedProblem) -> np.ndarray:
    """The greatest feasible squared-speed profile (MODEL.md §5): the backward pass, then the
    forward pass when acceleration is limited. With combined grip the same forward-backward
    profile is feasible but need not be the greatest (MODEL.md §7): a heuristic there."""
    return forward_profile_sq(problem, backward_profile_sq(problem))


def safe_target_mps(problem: SpeedProblem) -> np.ndarray:
    """dp: the maximum safe speed at every point (braking only, no start condition)."""
    upper = problem.local_limit_mps() ** 2
    return np.sqrt(backward_sq(upper, problem.braking_rhs_m2ps2, problem.closed))


def solve_dp(problem: SpeedProblem, kind: str = "time") -> SpeedProfile:
    """DP answer to P_max or P_time; also the limiting corner j* of point 0 and the braking
    distance to it (extras)."""
    t0 = time.perf_counter()
    backward = backward_profile_sq(problem)
    b = forward_profile_sq(problem, backward)
    elapsed = time.perf_counter() - t0
    upper = problem.upper_bound_sq()
    # j*: the first point of the braking chain from point 0 that sits on its own bound (B_j = U_j
    # exactly: both passes end in a min with U). It is never behind point 0, even on a closed
    # lap, since the backward trip ends at argmin U.
    limiter = int(np.argmax(backward >= upper))
    extras = {"limiting_index": limiter,
              "braking_distance_m": float(np.sum(problem.segment_length_m[:limiter])),
              "limiting_speed_mps": float(np.sqrt(upper[limiter]))}
    speed = np.sqrt(np.maximum(b, 0.0))
    if problem.options.start == "exactly" and b[0] < problem.start_bound_sq * (1 - 1e-12):
        return SpeedProfile("dp", kind, "infeasible",
                            f"infeasible: initial speed above the maximum safe speed "
                            f"({problem.options.initial_speed_mps:.6g} > {speed[0]:.6g} m/s)",
                            None, None, 0.0, elapsed, "infeasible", extras=extras)
    message = ("forward-backward heuristic (combined grip: feasible, not proven optimal)"
               if problem.options.combined_grip else "exact (greatest feasible profile)")
    return SpeedProfile("dp", kind, "solved", message, speed,
                        problem.lap_time_s(speed), 0.0, elapsed, "solved", objective=float(speed[0]),
                        extras=extras)
