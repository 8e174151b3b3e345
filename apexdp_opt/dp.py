"""Backward dynamic programming and the forward pass (MODEL.md §3, §5, §7).

Everything works in squared speeds b = v². Each pass has a plain-Python reference loop (the
readable definition of the pass) and a compiled kernel (`apexdp_opt._kernels`); both take their
steps from `apexdp_opt._kernels`, stated once, and tests check they agree bitwise.
A closed lap is the passes' fixed point, pinned at its slowest point.
"""
from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import numba
import numpy as np

from . import _kernels as kern
from .chunking import CHOICES, chunked
from .errors import SolverError
from .model import Kind, SpeedProblem, SpeedProfile

Step = Callable[[float, int], float]
# a driving step carries the chain's low part: (b, lo, k) -> (b', lo') (kern.drive_state)
DriveStep = Callable[[float, float, int], tuple[float, float]]
# A closed lap whose forward pass lowers its start value lap after lap (drag or power on a lap
# that never meets a bound) is iterated to this many laps before it is reported as unsettled.
MAX_LAPS = 200
# From this many points the linear passes run in chunks on every numba thread (NUMBA_NUM_THREADS);
# below it the threads' start-up costs more than they save.
PARALLEL_MIN_POINTS = 20_000
# The §7 steps cost ~10x more per point: their chunks pay from this many points (measured on
# 2 threads, Monza, min / median of 2000 calls: at 1000 points the ellipse model 38 -> 32 / 40 ->
# 35 us, the lap model with 300 kW 60 -> 43 / 61 -> 50 us; at 850 the ellipse's median is 34 vs
# 37 us, at 500 both lose).
EXT_PARALLEL_MIN_POINTS = 1_000


def _order(n: int, last: int | None = None, first: int | None = None) -> np.ndarray:
    """Point order of one trip around a loop ending at `last` or starting at `first`."""
    start = (last + 1) if last is not None else first
    assert start is not None, "_order needs last or first"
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


def forward_loop_sq(bound_sq: np.ndarray, step: DriveStep, closed: bool, max_laps: int = MAX_LAPS) -> np.ndarray:
    """F_{i+1} = min(B_{i+1}, step(F_i, i)); open: F_0 = B_0; closed: once round from argmin B.

    `step(b, lo, k)` is the largest b reachable at the end of segment k from b + lo at its start,
    as (b', lo'): the chain's state in two floats (lo = 0 for a step that has none; a bound that
    binds ends it, kern.bound_state). With drag or power a closed lap may need more than one trip; it
    repeats until the start value is fixed (to 1e-14 relative)."""
    n = len(bound_sq)
    order = _order(n, first=int(np.argmin(bound_sq))) if closed else np.arange(n)
    f = np.array(bound_sq, dtype=float)
    low = np.zeros(n)

    def take(i: int, b: float, lo: float) -> tuple[float, float]:
        value, low_part, _ = kern.bound_state(float(bound_sq[i]), b, lo, -1.0)
        return value, low_part

    for _ in range(max_laps):
        for pos in range(1, n):
            i, k = order[pos], order[pos - 1]
            f[i], low[i] = take(i, *step(f[k], low[k], k))
        if not closed:
            return f
        first, last = order[0], order[-1]
        again, again_lo = take(first, *step(f[last], low[last], last))
        if again >= f[first] * (1 - kern.SETTLE_REL):
            f[first] = min(f[first], again)
            return f
        f[first], low[first] = again, again_lo
    raise SolverError(f"closed-lap forward pass did not settle in {max_laps} laps")


def backward_loop_linear_sq(upper_sq: np.ndarray, braking_rhs: np.ndarray, closed: bool) -> np.ndarray:
    """Reference loop for the linear case (MODEL.md §3): step = b_next + 2 beta d_i."""
    return backward_loop_sq(upper_sq, lambda b, k: b + braking_rhs[k], closed)


def forward_loop_linear_sq(bound_sq: np.ndarray, accel_rhs: np.ndarray, closed: bool) -> np.ndarray:
    """Reference loop for the linear case (MODEL.md §5): step = b + 2 alpha d_i."""
    return forward_loop_sq(bound_sq, lambda b, lo, k: (b + accel_rhs[k], 0.0), closed)


def power_root_sq(problem: SpeedProblem, b_from: float, b_high: float, seg: int) -> float:
    """The largest b_j <= b_high with  longitudinal(b_i, b_j)·(v_i + v_j) <= 4 P d_k / m  (the power
    row F_k d_k <= P t_k). Its left side is a convex increasing cubic in v_j = sqrt(b_j) and
    negative at v_j = 0, so Newton from above (one tangent step from v_i) descends monotonically
    onto the root."""
    # t_k (v_i + v_j) = 2 d_k, so the row reads longitudinal·(v_i + v_j) <= power_rhs(2 d_k)
    rhs = problem.power_rhs_m2ps2(2 * problem.segment_length_m[seg])
    delta = problem.drag_share[seg]
    return float(kern.power_root(b_from, -1.0, b_high, 1 + delta, 1 - delta, rhs)[0])


def extension_steps(problem: SpeedProblem) -> tuple[Step, DriveStep]:
    """The §7 braking and driving steps of `problem` for the reference loops: brake(b, k) and
    drive(b, lo, k) -> (b', lo') of segment k: apexdp_opt._kernels' brake_step and drive_step (the
    passes' own steps) on the segment's drag share, length and the tyre's ellipse share at the
    known end (MODEL.md §7), the power row's root after a driving step, the chain's state carried
    by kern.drive_state."""
    delta, two_d, kappa = problem.drag_share, 2 * problem.segment_length_m, problem.curvature_per_m
    i_of, j_of = problem.seg_from, problem.seg_to
    mu_g, w, combined = problem.lateral_rhs_mps2, problem.normal_load_slope, problem.options.combined_grip
    beta, alpha = problem.braking_decel_mps2, problem.accel_mps2

    def brake(b_next: float, seg: int) -> float:
        share = kern.ellipse_share(b_next, kappa[j_of[seg]] / mu_g, w, combined)
        return kern.brake_step(b_next, delta[seg], two_d[seg], beta, share)

    def drive(b: float, lo: float, seg: int) -> tuple[float, float]:
        share = kern.ellipse_share(b, kappa[i_of[seg]] / mu_g, w, combined)
        b_next = kern.drive_step(b, delta[seg], two_d[seg], alpha, share)
        rhs, root = 0.0, -1.0
        if problem.has_power:
            rhs = problem.power_rhs_m2ps2(2 * problem.segment_length_m[seg])
            b_next, root = kern.power_root(b, -1.0, b_next, 1 + delta[seg], 1 - delta[seg], rhs)
        hi, low, _ = kern.drive_state(b, lo, -1.0, b_next, root, delta[seg], two_d[seg], alpha, share, rhs)
        return hi, low

    return brake, drive


# --- compiled passes -----------------------------------------------------------------------
Params = tuple  # the step parameters of apexdp_opt._kernels (one tuple type for every mode)


def _read_only(a: np.ndarray) -> np.ndarray:
    """A contiguous float view that the kernels' parameter type accepts (no copy when it can)."""
    view = np.ascontiguousarray(a, dtype=float).view()
    view.flags.writeable = False
    return view


def _linear_params(rhs: np.ndarray) -> Params:
    """Kernel parameters of the linear step b + rhs_k (rhs = 2 beta d or 2 alpha d) [m²/s²]:
    the step adds 2·accel·c_k, and 2·(1/2)·rhs_k = rhs_k exactly."""
    c = _read_only(rhs)
    return (c, c, 0.0, 1.0, 1.0, 0.0, 0.0, 0.5, False, False)


def _ext_params(problem: SpeedProblem, accel_mps2: float) -> Params:
    """Kernel parameters of the §7 steps: the geometry and the scalars of SpeedProblem's rows;
    `accel_mps2`: beta (braking) or alpha (driving)."""
    power_w = problem.options.power_w or 0.0  # read only when has_power
    return (_read_only(problem.segment_length_m), _read_only(problem.curvature_per_m),
            float(problem.options.drag_coeff_kg_per_m), float(problem.mass_kg), float(problem.lateral_rhs_mps2),
            float(problem.normal_load_slope), float(2 * power_w),
            float(accel_mps2), bool(problem.options.combined_grip), bool(problem.has_power))


def _arrays(bound_sq: np.ndarray, out: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """The bounds and output of a pass as the kernels take them: `out`, checked, or a
    numpy-allocated array (transparent huge pages, see apexdp_opt._kernels)."""
    bnd = np.require(bound_sq, float, ["C", "W"])
    if out is None:
        return bnd, np.empty_like(bnd)
    if out.shape != bnd.shape or out.dtype != np.float64 or not out.flags.c_contiguous or not out.flags.writeable:
        raise ValueError(f"out must be a writable C-contiguous float64 array of shape {bnd.shape}")
    return bnd, out


def _pass(mode: int, params: Params, bound_sq: np.ndarray, closed: bool, backward: bool, parts: int,
          out: np.ndarray | None = None) -> np.ndarray:
    """One compiled pass into `out` or a numpy-allocated output (see apexdp_opt._kernels.pass_into)."""
    bnd, out = _arrays(bound_sq, out)
    if not kern.pass_into(mode, params, bnd, closed, backward, parts, out):
        raise SolverError("closed-lap pass did not settle (a NaN in its input?)")
    return out


def backward_sq(upper_sq: np.ndarray, braking_rhs: np.ndarray, closed: bool, parts: int | None = None,
                out: np.ndarray | None = None) -> np.ndarray:
    """Compiled backward pass of the linear model: B_i = min(U_i, B_{i+1} + 2 beta d_i); on large
    lines in `parts` chunks in parallel (bitwise the same result). `out`: an array to reuse (at
    10^7 points a fresh output's page faults cost ~1 ns/pt per pass)."""
    params = _linear_params(braking_rhs)
    return chunked(CHOICES["linear backward"], len(upper_sq), parts, PARALLEL_MIN_POINTS,
                    lambda k: _pass(kern.LINEAR, params, upper_sq, closed, True, k, out))


def forward_sq(bound_sq: np.ndarray, accel_rhs: np.ndarray, closed: bool, parts: int | None = None,
               out: np.ndarray | None = None) -> np.ndarray:
    """Compiled forward pass of the linear model: F_{i+1} = min(B_{i+1}, F_i + 2 alpha d_i); on
    large lines in `parts` chunks in parallel (bitwise the same result). `out`: as backward_sq."""
    params = _linear_params(accel_rhs)
    return chunked(CHOICES["linear forward"], len(bound_sq), parts, PARALLEL_MIN_POINTS,
                    lambda k: _pass(kern.LINEAR, params, bound_sq, closed, False, k, out))


def limiting_point(upper_sq: np.ndarray, braking_rhs: np.ndarray, closed: bool) -> int:
    """j*: the point whose bound limits point 0 by full braking (kernels.first_on_bound of the
    backward pass), the one definition solve_dp, the batch DP, the duals' check and the figures use."""
    upper = np.ascontiguousarray(upper_sq, dtype=float)
    return int(kern.first_on_bound(backward_sq(upper, braking_rhs, closed), upper))


def backward_profile_sq(problem: SpeedProblem, upper: np.ndarray | None = None, parts: int | None = None) -> np.ndarray:
    """B: the backward (braking) pass on the problem's bounds U (`upper`, when the caller has it);
    the §7 steps in chunks from EXT_PARALLEL_MIN_POINTS up (or `parts`)."""
    upper = problem.upper_bound_sq() if upper is None else upper
    if problem.has_extensions:
        params = _ext_params(problem, problem.braking_decel_mps2)
        return chunked(CHOICES["brake"], len(upper), parts, EXT_PARALLEL_MIN_POINTS,
                        lambda k: _pass(kern.BRAKE, params, upper, problem.closed, True, k))
    return backward_sq(upper, problem.braking_rhs_m2ps2, problem.closed, parts)


def forward_profile_sq(problem: SpeedProblem, backward_sq_profile: np.ndarray, parts: int | None = None) -> np.ndarray:
    """The forward (driving) pass on a backward profile; the identity without accel limits.
    Raises SolverError when a closed lap does not settle in MAX_LAPS laps."""
    if not problem.options.accel_limited:
        return backward_sq_profile
    if problem.has_extensions:
        bnd, f = _arrays(backward_sq_profile, None)
        low = np.empty_like(f)  # the chain's low parts (kern.drive_state)
        params = _ext_params(problem, problem.accel_mps2)
        laps = chunked(CHOICES["drive"], len(bnd), parts, EXT_PARALLEL_MIN_POINTS,
                        lambda k: kern.forward_laps_into(params, bnd, problem.closed, MAX_LAPS, k, f, low))
        if laps > MAX_LAPS:
            raise SolverError(f"closed-lap forward pass did not settle in {MAX_LAPS} laps")
        return f
    return forward_sq(backward_sq_profile, problem.accel_rhs_m2ps2, problem.closed, parts)


def greatest_profile_sq(problem: SpeedProblem, parts: int | None = None) -> np.ndarray:
    """The forward-backward profile: the greatest feasible one on the linear model (MODEL.md §5);
    with combined grip, drag or power feasible but possibly not optimal (MODEL.md §7)."""
    return forward_profile_sq(problem, backward_profile_sq(problem, parts=parts), parts)


def safe_target_mps(problem: SpeedProblem) -> np.ndarray:
    """dp: the maximum safe speed at every point (braking only, no start condition).

    :param problem: any SpeedProblem (its §7 options are ignored: MODEL.md §3)
    :returns: shape (n,) [m/s]; dp[0] is the maximum safe initial speed"""
    upper = problem.limit_sq()
    return np.sqrt(backward_sq(upper, problem.braking_rhs_m2ps2, problem.closed))


def solve_dp(problem: SpeedProblem, kind: Kind = "time") -> SpeedProfile:
    """DP answer to P_max or P_time; also the limiting corner j* of point 0 and the braking
    distance to it (extras).

    :param problem: the problem (n points; n - 1 segments open, n closed)
    :param kind: "max" (P_max: speed_mps[0] is the answer) or "time" (P_time: the whole profile)
    :returns: a SpeedProfile with speed_mps shape (n,) [m/s], lap_time_s [s], extras
        limiting_index (j*), braking_distance_m [m], limiting_speed_mps [m/s]"""
    t0 = time.perf_counter()
    upper = problem.upper_bound_sq()
    backward = backward_profile_sq(problem, upper)
    if unsustainable(problem):
        return SpeedProfile.of(problem, "dp", kind, "stalled", "stalled: no lap can be sustained: with zero "
                               "acceleration and drag > 0 the car slows on every segment, so every lap starts "
                               "slower than the last (the only closed-lap profile stands still)",
                               solve_time_s=time.perf_counter() - t0, solver_status="stalled")
    try:
        b = forward_profile_sq(problem, backward)
    except SolverError as exc:
        return SpeedProfile.of(problem, "dp", kind, "failed", str(exc), solve_time_s=time.perf_counter() - t0,
                               solver_status="not settled")
    elapsed = time.perf_counter() - t0
    limiter = int(kern.first_on_bound(backward, upper))
    return _dp_result(problem, kind, float(b[0]), np.sqrt(np.maximum(b, 0.0)), limiter, float(upper[limiter]),
                      elapsed)


def unsustainable(problem: SpeedProblem) -> bool:
    """A closed lap that no positive speed can sustain: acceleration-limited with alpha = 0 and
    drag > 0 (every segment only slows the car: the forward pass would lower the start speed lap
    after lap towards 0 instead of settling)."""
    o = problem.options
    return problem.closed and o.accel_limited and problem.accel_mps2 == 0 and o.drag_coeff_kg_per_m > 0


def _dp_result(problem: SpeedProblem, kind: Kind, first_sq: float, speed: np.ndarray, limiter: int,
               limiter_upper: float, elapsed: float, lap_time_s: float | None = None) -> SpeedProfile:
    """The SpeedProfile of a DP solve from its forward profile's b_0 and speeds and its limiting
    point j* with U_j*; `lap_time_s` when the batch kernel took it (_kernels.lap_time_s, the one route)."""
    extras = {"limiting_index": limiter,
              "braking_distance_m": float(np.sum(problem.segment_length_m[:limiter])),
              "limiting_speed_mps": float(np.sqrt(limiter_upper))}
    start_sq = problem.start_bound_sq
    if problem.options.start == "exactly" and start_sq is not None and first_sq < start_sq * (1 - 1e-12):
        return SpeedProfile.of(problem, "dp", kind, "infeasible",
                               f"infeasible: initial speed above the maximum safe speed "
                               f"({problem.options.initial_speed_mps:.6g} > {speed[0]:.6g} m/s)",
                               solver_status="infeasible", solve_time_s=elapsed, extras=extras)
    message = ("forward-backward heuristic (MODEL.md §7 extensions: feasible, not proven optimal)"
               if problem.has_extensions else "exact (greatest feasible profile)")
    return SpeedProfile.of(problem, "dp", kind, "solved", message, speed, lap_time_s=lap_time_s,
                           solver_status="solved", objective=float(speed[0]), solve_time_s=elapsed, extras=extras)


def solve_dp_batch(problems: Sequence[SpeedProblem], kind: Kind = "time") -> list[SpeedProfile]:
    """DP on many problems at once (e.g. every configuration on one track, `build_problems`):
    linear-model problems of one geometry run in one compiled call (bounds, passes, speeds and
    lap times fused, one configuration per thread), the rest one by one.

    :param problems: the problems; the linear-model ones must share one geometry
    :param kind: "max" or "time", as solve_dp
    :returns: one SpeedProfile per problem, in order, equal to solve_dp's (speeds shape (n,) [m/s],
        lap_time_s [s], extras with j*)
    :raises SolverError: linear problems on different geometries"""
    linear = [p for p in problems if not p.has_extensions]
    out: dict[int, SpeedProfile] = {}
    if linear:
        t0 = time.perf_counter()
        first = linear[0]
        if any(p.closed != first.closed or not (p.curvature_per_m is first.curvature_per_m
                                                 or np.array_equal(p.curvature_per_m, first.curvature_per_m))
               or not (p.segment_length_m is first.segment_length_m
                       or np.array_equal(p.segment_length_m, first.segment_length_m)) for p in linear):
            raise SolverError("solve_dp_batch: linear problems must share one geometry (use build_problems)")
        column = lambda f: np.array([f(p) for p in linear], dtype=float)
        count, n = len(linear), first.n
        speed, lap, limiter = np.empty((count, n)), np.empty(count), np.empty(count, dtype=np.int64)
        limiter_upper, first_sq = np.empty(count), np.empty(count)
        scratch = np.empty((numba.get_num_threads(), 3, n))  # one work space per thread (get_thread_id)
        kern.batch_linear_into(
            _read_only(first.curvature_per_m), column(lambda p: p.downforce_relief_per_m),
            column(lambda p: p.lateral_rhs_mps2), column(lambda p: p.speed_cap_mps ** 2),
            column(lambda p: -1.0 if p.start_bound_sq is None else p.start_bound_sq),
            column(lambda p: p.braking_decel_mps2), column(lambda p: p.accel_mps2 if p.options.accel_limited else -1.0),
            _read_only(first.segment_length_m), first.closed, scratch, speed, lap, limiter, limiter_upper, first_sq)
        each = (time.perf_counter() - t0) / len(linear)
        for k, p in enumerate(linear):
            out[id(p)] = _dp_result(p, kind, float(first_sq[k]), speed[k], int(limiter[k]), float(limiter_upper[k]),
                                    each, float(lap[k]))
    return [out[id(p)] if id(p) in out else solve_dp(p, kind) for p in problems]
