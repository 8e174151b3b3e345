"""The DP's steps and its compiled passes (numba, cached on disk). The steps (local limit, §7
braking and driving, ellipse share, power root, lap time) are stated once here; the passes inline
them and the reference loops of apexdp_opt.dp, the readable definition of each pass, call them.

Outputs and scratch are allocated by the callers with numpy, which asks the kernel for
transparent huge pages on large arrays; numba's own allocator does not, and at 10^7 points its
page faults cost more than the pass (measured: a backward pass 4.6 ns/pt with an njit-allocated
output, 3.2 with a fresh numpy one, 2.1 with a reused one).

A loop needs no prefix sums, so it is exact at any scale (no (U + S) - S cancellation) and needs
no extended precision; the linear passes keep their loop-carried chain to one add and one min.
"""
from __future__ import annotations

import math

import numpy as np
from numba import get_thread_id, njit, prange, types

from .geometry import EPS

# --- the steps: the DP's physics at one point and on one segment (MODEL.md §2, §7), stated once.
# The passes below inline them and the reference loops of apexdp_opt.dp call them, so both do the
# same arithmetic by construction. They live in this file, not a module of their own, because
# numba's on-disk cache is invalidated per source file: with the steps in another module an edit
# to a step left the cached passes compiled from the old one (seen: a mutated braking step changed
# the reference loop but not the kernels). Over 350 lines for that reason.
#
# A braking step gives the largest b_i [m²/s²] at a segment's start that can brake to b_j at its
# end, a driving step the largest b_j reachable from b_i: the §7 rows longitudinal(b_i, b_j) =
# b_j (1 + delta) - b_i (1 - delta) against 2 d a(b) with a(b) = limit·ellipse_share(b), solved for
# the unknown end (linear in it), written b·keep + gain·share; the power row lowers a driving step
# to its root (power_root).
NEWTON_ITERATIONS = 60  # the power root converges in < 10; the cap only guards a NaN input
# Newton from above on the power row's cubic f (convex, and f' >= 2(1+delta) v (v_i + v) where
# f > 0): the error after a step of size s is at most about (f''/2f') s² <= 1.5 s²/v, so once
# s <= 2^-30 v what is left is below 2^-59 v and one more evaluation would only confirm it
# (the loop used to end with that evaluation and a division that made no progress: 1.7 divisions
# per root on Monza 10^5 at 300 kW, now 1.1). Measured side by side: the driving pass 38.8 -> 31.6
# ns/pt sequential, 20.5 -> 17.2 with 2 threads; the profile moved by at most 3.7e-13 (rounding
# carried along the chain), the lap time by 4e-14.
CONVERGED_STEP = 2.0**-30
# a driving step this small against b is carried in two floats (drive_state)
SMALL_STEP = 2.0**-26


@njit(cache=True, error_model="numpy")
def limit_sq_into(kappa: np.ndarray, shift: float, rhs: float, cap_sq: float, out: np.ndarray) -> None:
    """out_i = L_i² (SpeedProblem.limit_sq): rhs / (kappa_i - shift) where kappa_i > EPS and the
    difference > EPS, else cap_sq; never above cap_sq. One pass (numpy took eight)."""
    for i in range(kappa.shape[0]):
        coeff = kappa[i] - shift
        v = rhs / coeff if (kappa[i] > EPS and coeff > EPS) else cap_sq
        out[i] = v if v < cap_sq else cap_sq


@njit(cache=True, inline="always")
def brake_step(b_next: float, delta: float, two_d: float, decel: float, share: float) -> float:
    """The largest b_i braking to b_next on a segment of length d (two_d = 2 d [m]) with drag share
    delta = k_d d / m and braking limit decel·share [m/s²]: (b_next (1 + delta) + 2 d decel share)
    / (1 - delta), dividing as a multiplication by the reciprocal."""
    inv_one_minus = 1 / (1 - delta)
    return b_next * ((1 + delta) * inv_one_minus) + (two_d * decel * inv_one_minus) * share


@njit(cache=True, inline="always")
def drive_step(b: float, delta: float, two_d: float, accel: float, share: float) -> float:
    """The largest b_j reached from b on a segment (as brake_step, driving limit accel·share):
    max(0, (b (1 - delta) + 2 d accel share) / (1 + delta)); before the power row."""
    inv_one_plus = 1 / (1 + delta)
    return max(0.0, b * ((1 - delta) * inv_one_plus) + (two_d * accel * inv_one_plus) * share)


@njit(cache=True, inline="always")
def ellipse_share(b: float, kappa_g: float, df_w: float, combined: bool) -> float:
    """|F| / (m·limit) the tyre still has at squared speed b [m²/s²] (MODEL.md §7): with combined
    grip sqrt((N/mg)² - (Y/(mu m g))²), the friction ellipse solved for |F|; else 1. Written as
    sqrt((1 + (w - k) b)(1 + (w + k) b)), w = df_w = C/(m g), k = kappa_g = kappa/(mu g): the same
    number without the cancellation of s² - r² near the ellipse's edge."""
    if not combined:
        return 1.0
    return math.sqrt(max(0.0, (1 + (df_w - kappa_g) * b) * (1 + (df_w + kappa_g) * b)))


@njit(cache=True)
def power_root(b_from: float, v_from: float, b_high: float, one_plus: float, one_minus: float,
               rhs: float) -> tuple[float, float]:
    """(b_j, v_j): the largest b_j <= b_high meeting the power row from b_i = b_from (see
    dp.power_root_sq), and sqrt(b_j) when it came out of the root, else -1. v_from: sqrt(b_from)
    when the chain has it (sqrt(fl(v·v)) = v in binary floating point), else -1."""
    longitudinal = b_high * one_plus - b_from * one_minus
    # (v_i + v_j)² <= 2 (b_i + b_j): when even that bound meets the row, b_high is the answer
    # without a square root (the common case: power binds only at high speed)
    if longitudinal <= 0 or longitudinal * longitudinal * 2 * (b_from + b_high) <= rhs * rhs:
        return b_high, -1.0
    if v_from < 0:
        v_from = math.sqrt(b_from)
    # Start from above: one Newton step from v_i. The row's left side is convex in v_j >= 0, so
    # its tangent at v_i lies below it and the tangent's root is >= the root; from there Newton
    # descends monotonically (1-2 steps on a short segment; 4-6 from v_high; it stops once a step
    # is below CONVERGED_STEP of v). The start needs only v_i, so it runs beside the driving row's
    # ellipse; compared by its square, so that sqrt(b_high) is only taken when it does not apply.
    v = -1.0
    if v_from > 0:
        longitudinal = b_from * (one_plus - one_minus)
        slope = 4 * v_from * one_plus * v_from + longitudinal
        v_start = v_from - (longitudinal * (2 * v_from) - rhs) / slope
        if v_start * v_start < b_high:
            v = v_start
    if v < 0:
        v = math.sqrt(b_high)
    for _ in range(NEWTON_ITERATIONS):
        longitudinal = v * v * one_plus - b_from * one_minus
        excess = longitudinal * (v_from + v) - rhs
        if excess <= 0:
            break
        slope = 2 * v * one_plus * (v_from + v) + longitudinal
        step = excess / slope
        v_next = v - step
        if v_next >= v:
            break
        v = v_next
        if step <= v * CONVERGED_STEP:
            break
    b = min(b_high, v * v)
    return b, (v if b == v * v else -1.0)


@njit(cache=True, inline="always")
def drive_state(b: float, lo: float, v: float, b_next: float, root: float, delta: float, two_d: float,
                accel: float, share: float, rhs: float) -> tuple[float, float, float]:
    """(b_j, its low part, sqrt(b_j) or -1): the driving step from the chain's state b + lo [m²/s²]
    to b_next (drive_step, then power_root with `root` its square root, or -1), carried in two
    floats where there is drag. At a drag equilibrium (the accelerating force, or the power,
    against drag) a step moves b by about 3 δ (b* - b), δ = k_d d / m, which at 10^7 points
    (δ ~ 1e-7) is below half an ulp of b once |b - b*| / b ~ 1e-9: a one-float chain stops there
    (IMS: its lap 5e-9 s slow at 10^7 points, 1.5e-9 at 10^6, growing like n). So the step is
    taken as an increment Δ = b_j - b_i from each row's own terms, without their cancellation
    against b: the acceleration row Δ (1 + δ) + 2 δ b_i = 2 d a share, the power row at the root's
    v_j (Δ (1 + δ) + 2 δ b_i) (v_i + v_j) = 4 P d / m; the smaller binds (at v_j = sqrt(b_high),
    where the power row is slack, its Δ is the larger). Δ + lo is added to b by TwoSum. Only small
    steps (|b_next - b| <= SMALL_STEP b) take this route: on a larger one the one-float step's
    rounding is a small part of its increment and does not stall, so it is kept as it was (with
    its square root carried: the forward pass at 10^7 points on Monza cost 0.244 s against 0.148
    with every step compensated, measured). Without drag (δ = 0) the one-float step, bitwise §5's."""
    if delta == 0.0 or b_next <= 0.0 or abs(b_next - b) > SMALL_STEP * b:
        return b_next, 0.0, root
    gain = (two_d * accel * share - 2 * delta * b) / (1 + delta)
    if root >= 0:
        v_from = v if v >= 0 else math.sqrt(b)
        gain = min(gain, (rhs / (v_from + root) - 2 * delta * b) / (1 + delta))
    t = gain + lo
    hi = b + t
    bb = hi - t
    low = (b - bb) + (t - (hi - bb))  # TwoSum: hi + low = b + t exactly
    if hi <= 0.0:
        return 0.0, 0.0, -1.0
    return hi, low, (root if hi == b_next else -1.0)


@njit(cache=True, error_model="numpy")
def lap_time_s(speed: np.ndarray, d: np.ndarray, closed: bool) -> float:
    """Σ_k 2 d_k / (v_k + v_{k+1}) [s] (uniform acceleration on each segment; v_n = v_0 on a closed
    lap), summed with Neumaier's compensation (error ~ one rounding of the total at any n); inf
    when the car stands still on a segment."""
    n = speed.shape[0]
    total, carry = 0.0, 0.0
    for k in range(d.shape[0]):
        term = 2 * d[k] / (speed[k] + speed[k + 1 if k + 1 < n else 0])
        t = total + term
        if abs(total) >= abs(term):
            carry += (total - t) + term
        else:
            carry += (term - t) + total
        total = t
    return total + carry if math.isfinite(total) else total  # an inf term makes the carry NaN


# --- the passes ------------------------------------------------------------------------------
SETTLE_REL = 1e-14  # a closed lap's forward pass is settled when its start value moves less


@njit(cache=True)
def _argmin(a: np.ndarray) -> int:
    k = 0
    for i in range(1, a.shape[0]):
        if a[i] < a[k]:
            k = i
    return k


# --- one pass for every step: linear (MODEL.md §3, §5) or the §7 braking and driving steps -----
# A pass visits positions p = 0..n-1, point origin + dirn·p (mod n): backward (dirn = -1) from the
# end of an open line or round a closed lap, forward (dirn = +1) from its start. Each point takes
# out_i = min(bnd_i, step(out_known)), `known` the point visited before it. The step's parameters
# travel as one tuple type for every mode (built by apexdp_opt.dp):
#   (c, kappa, drag_kg_per_m, mass_kg, mu_g, df_w, two_power_w, accel, combined, has_power)
# c holds the segment lengths d [m] (or, for LINEAR, a given rhs with accel = 1/2). LINEAR adds
# 2·accel·d (= 2 beta d or 2 alpha d, the rows of §3 and §5 to the bit). BRAKE and DRIVE derive
# each segment's §7 coefficients in the loop, off the loop-carried chain, with the operations of
# SpeedProblem (drag_share, power_rhs_m2ps2) and dp.extension_steps, and take the steps above, so
# kernels and reference loops agree bitwise. Arrays of those coefficients cost more to build with
# numpy (8 ns/pt each pass on Monza 1e5) than the divisions here.
LINEAR, BRAKE, DRIVE = 0, 1, 2
# The internal passes are compiled for these types only (numba would otherwise compile one copy
# per literal argument and per read-only flag: 14.8 s of first-call compiling on a fresh clone,
# 6.6 s with these, measured).
_F8 = types.float64
_BOOL, _INT = types.boolean, types.int64
_ARRAY = types.Array(_F8, 1, "C")
PARAMS = types.Tuple((types.Array(_F8, 1, "C", readonly=True), types.Array(_F8, 1, "C", readonly=True),
                      _F8, _F8, _F8, _F8, _F8, _F8, _BOOL, _BOOL))


# numba inlines the step and the loops into one copy per mode (the mode a constant there): one
# loop holding every step's code was 6x slower on the braking step (measured, Monza 1e5).
@njit(cache=True, inline="always")
def _step(mode: int, b: float, lo: float, v: float, seg: int, known: int, params: tuple) -> tuple[float, float, float]:
    """(b', lo', v'): the largest squared speed at the far end of segment `seg` from b + lo at
    point `known` (its near end), its low part (DRIVE with drag: drive_state; else 0), and its
    square root when the power root made it (else -1); v: sqrt(b) or -1."""
    c, kappa, drag, mass, mu_g, df_w, two_power, accel, combined, has_power = params
    if mode == LINEAR:
        return b + 2 * accel * c[seg], 0.0, -1.0
    delta = drag * c[seg] / mass
    two_d = 2 * c[seg]
    share = ellipse_share(b, kappa[known] / mu_g, df_w, combined)
    if mode == BRAKE:
        return brake_step(b, delta, two_d, accel, share), 0.0, -1.0
    b_next = drive_step(b, delta, two_d, accel, share)
    rhs, root = 0.0, -1.0
    if has_power:
        rhs = two_power * two_d / mass
        b_next, root = power_root(b, v, b_next, 1 + delta, 1 - delta, rhs)
    return drive_state(b, lo, v, b_next, root, delta, two_d, accel, share, rhs)


@njit(cache=True)
def visit(origin: int, dirn: int, p: int, n: int) -> int:
    """The point at position p (-n < origin + dirn·p < 2n)."""
    i = origin + dirn * p
    return i + n if i < 0 else (i - n if i >= n else i)


@njit(cache=True, inline="always")
def bound_state(bound: float, v: float, lo: float, r: float) -> tuple[float, float, float]:
    """A step's state (v, its low part lo, its root r), or the bound where the step reaches it
    (then no low part): the min of every pass, stated once."""
    if bound < v or (bound == v and lo > 0):
        return bound, 0.0, -1.0
    return v, lo, r


@njit(cache=True, inline="always")
def _run_mode(mode: int, params: tuple, bnd: np.ndarray, origin: int, dirn: int, p0: int, p1: int,
              out: np.ndarray, low: np.ndarray) -> None:
    n = bnd.shape[0]
    keep = low.shape[0] > 0
    j = visit(origin, dirn, p0, n)
    prev, plo, root = out[j], (low[j] if keep else 0.0), -1.0
    for p in range(p0 + 1, p1):
        i = visit(origin, dirn, p, n)
        v, vlo, r = _step(mode, prev, plo, root, i if dirn < 0 else j, j, params)
        prev, plo, root = bound_state(bnd[i], v, vlo, r)
        out[i] = prev
        if keep:
            low[i] = plo
        j = i


@njit(cache=True, inline="always")
def _fix_mode(mode: int, params: tuple, bnd: np.ndarray, origin: int, dirn: int, p0: int, p1: int,
              out: np.ndarray, low: np.ndarray) -> bool:
    n = bnd.shape[0]
    keep = low.shape[0] > 0
    j = visit(origin, dirn, p0 - 1, n)
    prev, plo, root = out[j], (low[j] if keep else 0.0), -1.0
    for p in range(p0, p1):
        i = visit(origin, dirn, p, n)
        v, vlo, r = _step(mode, prev, plo, root, i if dirn < 0 else j, j, params)
        w, wlo, root = bound_state(bnd[i], v, vlo, r)
        if w == out[i] and (not keep or wlo == low[i]):
            return False
        out[i] = prev = w
        plo = wlo
        if keep:
            low[i] = wlo
        j = i
    return True


@njit(types.void(_INT, PARAMS, _ARRAY, _INT, _INT, _INT, _INT, _ARRAY, _ARRAY), cache=True)
def _run(mode: int, params: tuple, bnd: np.ndarray, origin: int, dirn: int, p0: int, p1: int,
         out: np.ndarray, low: np.ndarray) -> None:
    """Positions p0 + 1 .. p1 - 1 from the state stored at position p0 (`low`: the chain's low
    parts beside `out`, or empty where the pass has none)."""
    if mode == LINEAR:
        _run_mode(LINEAR, params, bnd, origin, dirn, p0, p1, out, low)
    elif mode == BRAKE:
        _run_mode(BRAKE, params, bnd, origin, dirn, p0, p1, out, low)
    else:
        _run_mode(DRIVE, params, bnd, origin, dirn, p0, p1, out, low)


@njit(_BOOL(_INT, PARAMS, _ARRAY, _INT, _INT, _INT, _INT, _ARRAY, _ARRAY), cache=True)
def _fix(mode: int, params: tuple, bnd: np.ndarray, origin: int, dirn: int, p0: int, p1: int,
         out: np.ndarray, low: np.ndarray) -> bool:
    """Redo positions p0 .. p1 - 1 from the state at p0 - 1 until one comes out as stored (value
    and low part: every stored run is a chain of the same step, so from there on it is the chain
    the new state makes); True when it ran through, i.e. the state at p1 - 1 changed."""
    if mode == LINEAR:
        return _fix_mode(LINEAR, params, bnd, origin, dirn, p0, p1, out, low)
    if mode == BRAKE:
        return _fix_mode(BRAKE, params, bnd, origin, dirn, p0, p1, out, low)
    return _fix_mode(DRIVE, params, bnd, origin, dirn, p0, p1, out, low)


@njit(types.void(_INT, PARAMS, _ARRAY, _BOOL, _INT, _ARRAY, _ARRAY), cache=True)
def _sequential(mode: int, params: tuple, bnd: np.ndarray, closed: bool, dirn: int, out: np.ndarray,
                low: np.ndarray) -> None:
    """One pass in one chain: from the end of an open line, or round a closed lap from argmin bnd
    (every step gives at least what it starts from, so the lowest bound is its own value)."""
    n = bnd.shape[0]
    origin = _argmin(bnd) if closed else (n - 1 if dirn < 0 else 0)
    out[origin] = bnd[origin]
    if low.shape[0]:
        low[origin] = 0.0
    _run(mode, params, bnd, origin, dirn, 0, n, out, low)


# --- the same pass split into chunks run in parallel, then fixed up in order -------------------
# A chunk's local pass starts as if nothing entered it (its first value = its bound). `_fix` then
# redoes each chunk from the value its predecessor ends with until a value comes out unchanged:
# bitwise the sequential chain, whatever the step (no monotonicity needed), in chunk-length
# chains. A closed lap needs no argmin: the chunks are fixed round the loop until a fix-up stops
# inside its chunk. That ends within one more round, at the latest at the lowest bound m: every
# stored value is >= bnd_m (each step gives at least what it starts from), so m always takes its
# bound, and from m on the values are the sequential pass's (whose fixed point it is: unique,
# since the lowest bound is its own value).
# Chunks are runs of the visiting order of nearly equal length, each starting at the lowest bound
# within 1/16 of a chunk of the equal split: there the incoming chain rarely wins, so the fix-up
# stops at once (on Monza at 1e7 the equal split put a boundary in a braking zone: 1.6M fix-up steps).
@njit(parallel=True, cache=True)
def _argmin_chunked(a: np.ndarray, parts: int) -> int:
    """_argmin (the first smallest) over `parts` chunks in parallel."""
    n = a.shape[0]
    size = (n + parts - 1) // parts
    count = (n + size - 1) // size
    best = np.empty(count, dtype=np.int64)
    for k in prange(count):
        at = k * size
        for i in range(k * size + 1, min(n, (k + 1) * size)):
            if a[i] < a[at]:
                at = i
        best[k] = at
    at = best[0]
    for k in range(1, count):  # chunks in index order: a tie keeps the earlier, as _argmin does
        if a[best[k]] < a[at]:
            at = best[k]
    return at


@njit(cache=True)
def _lowest(a: np.ndarray, origin: int, dirn: int, lo: int, hi: int) -> int:
    """The position in lo .. hi - 1 with the lowest a (the first one)."""
    n = a.shape[0]
    best, best_p = np.inf, lo
    for p in range(lo, hi):
        i = visit(origin, dirn, p, n)
        if a[i] < best:
            best, best_p = a[i], p
    return best_p


@njit(cache=True)
def chunk_starts(a: np.ndarray, origin: int, dirn: int, parts: int) -> np.ndarray:
    """Chunk starts (positions; a final n) for the run visiting origin + dirn·p (mod n)."""
    n = a.shape[0]
    size = (n + parts - 1) // parts
    count = (n + size - 1) // size
    starts = np.empty(count + 1, dtype=np.int64)
    starts[0], starts[count] = 0, n
    w = size // 16
    for k in range(1, count):
        starts[k] = _lowest(a, origin, dirn, max(k * size - w, starts[k - 1] + 1), min(k * size + w + 1, n))
    return starts


@njit(_BOOL(_INT, PARAMS, _ARRAY, _INT, _INT, _BOOL, _INT, _ARRAY, _ARRAY), parallel=True, cache=True)
def _chunked(mode: int, params: tuple, bnd: np.ndarray, origin: int, dirn: int, pinned: bool, parts: int,
             out: np.ndarray, low: np.ndarray) -> bool:
    """Positions 1 .. n-1 from the state stored at `origin` (pinned), or round a closed lap from
    nothing (not pinned); False if the closed lap's fix-ups did not settle (a NaN)."""
    n = bnd.shape[0]
    starts = chunk_starts(bnd, origin, dirn, parts)
    count = starts.shape[0] - 1
    for k in prange(count):
        if k > 0 or not pinned:
            i = visit(origin, dirn, starts[k], n)
            out[i] = bnd[i]
            if low.shape[0]:
                low[i] = 0.0
        _run(mode, params, bnd, origin, dirn, starts[k], starts[k + 1], out, low)
    for k in range(1, count):
        _fix(mode, params, bnd, origin, dirn, starts[k], starts[k + 1], out, low)
    if pinned:
        return True
    k = 0
    for _ in range(count + 1):
        if not _fix(mode, params, bnd, origin, dirn, starts[k], starts[k + 1], out, low):
            return True
        k = k + 1 if k + 1 < count else 0
    return False


@njit(cache=True)
def use_chunks(n: int, parts: int) -> bool:
    """Chunk a pass of n points into `parts` (each chunk at least four points long)."""
    return parts > 1 and n >= 4 * parts


@njit(cache=True)
def pass_into(mode: int, params: tuple, bnd: np.ndarray, closed: bool, backward: bool, parts: int,
              out: np.ndarray) -> bool:
    """One pass into `out` (no lap iteration): in `parts` chunks in parallel when parts > 1, else
    sequentially; the same values either way. False: a closed lap did not settle (a NaN input)."""
    n = bnd.shape[0]
    dirn = -1 if backward else 1
    none = np.zeros(0)  # LINEAR and BRAKE chains are one float (DRIVE runs in forward_laps_into)
    if not use_chunks(n, parts):
        _sequential(mode, params, bnd, closed, dirn, out, none)
        return True
    if not closed:
        origin = n - 1 if backward else 0
        out[origin] = bnd[origin]
        return _chunked(mode, params, bnd, origin, dirn, True, parts, out, none)
    # round a lap from a low point near point 0 (so chunk 0's own fix-up stops at once too)
    origin = visit(0, dirn, _lowest(bnd, 0, dirn, 0, max(1, n // (16 * parts))), n)
    return _chunked(mode, params, bnd, origin, dirn, False, parts, out, none)


@njit(cache=True)
def forward_laps_into(params: tuple, bnd: np.ndarray, closed: bool, max_laps: int, parts: int,
                      out: np.ndarray, low: np.ndarray) -> int:
    """The §7 forward (DRIVE) pass; on a closed lap from argmin bnd, repeated until its start value
    settles (drag or power can lower it). `low`: scratch of out's size for the chain's low parts
    (drive_state). Returns the laps used (max_laps + 1: not settled)."""
    n = bnd.shape[0]
    chunked = use_chunks(n, parts)
    first = (_argmin_chunked(bnd, parts) if chunked else _argmin(bnd)) if closed else 0
    out[first], low[first] = bnd[first], 0.0
    for lap in range(1, max_laps + 1):
        if chunked:
            _chunked(DRIVE, params, bnd, first, 1, True, parts, out, low)
        else:
            _run(DRIVE, params, bnd, first, 1, 0, n, out, low)
        if not closed:
            return lap
        k = first - 1 if first > 0 else n - 1
        v, vlo, _ = _step(DRIVE, out[k], low[k], -1.0, k, k, params)
        again, again_lo, _ = bound_state(bnd[first], v, vlo, -1.0)
        if again >= out[first] * (1 - SETTLE_REL):
            out[first] = min(out[first], again)  # the pass is over: its low parts are scratch
            return lap
        out[first], low[first] = again, again_lo
    return max_laps + 1


@njit(cache=True)
def first_on_bound(back: np.ndarray, u: np.ndarray) -> int:
    """j*: the first point of the braking chain from point 0 that sits on its own bound (B_j >= U_j;
    both passes end in a min with U, so B_j = U_j there). Never behind point 0, even on a closed
    lap, since the backward trip ends at argmin U (which is on its bound)."""
    j = 0
    while j < back.shape[0] - 1 and back[j] < u[j]:
        j += 1
    return j


@njit(parallel=True, cache=True, error_model="numpy")
def batch_linear_into(kappa: np.ndarray, shift: np.ndarray, rhs: np.ndarray, cap_sq: np.ndarray,
                      start_sq: np.ndarray, beta: np.ndarray, alpha: np.ndarray, d: np.ndarray, closed: bool,
                      scratch: np.ndarray, speed: np.ndarray, lap: np.ndarray, limiter: np.ndarray,
                      limiter_upper: np.ndarray, first_sq: np.ndarray) -> None:
    """Many configurations on one geometry, one per thread, everything fused: the bounds U
    (limit_sq_into, then start_sq >= 0 folded into U_0), the backward and forward passes (alpha < 0: no forward
    pass), speeds, lap time (_kernels.lap_time_s), the limiting point j* (first_on_bound) with U_j*
    and the squared start speed. `scratch`: (threads, 3, n) work space; kappa and d read-only."""
    p_count, n = shift.shape[0], kappa.shape[0]
    none = np.zeros(0)  # linear chains: one float
    for p in prange(p_count):
        work = scratch[get_thread_id()]
        u, back, f = work[0], work[1], work[2]
        limit_sq_into(kappa, shift[p], rhs[p], cap_sq[p], u)
        if start_sq[p] >= 0 and start_sq[p] < u[0]:
            u[0] = start_sq[p]
        _sequential(LINEAR, (d, kappa, 0.0, 1.0, 1.0, 0.0, 0.0, beta[p], False, False), u, closed, -1, back, none)
        j = first_on_bound(back, u)
        limiter[p], limiter_upper[p] = j, u[j]
        if alpha[p] >= 0:
            _sequential(LINEAR, (d, kappa, 0.0, 1.0, 1.0, 0.0, 0.0, alpha[p], False, False), back, closed, 1, f, none)
        else:
            f = back
        first_sq[p] = f[0]
        for i in range(n):
            speed[p, i] = math.sqrt(f[i] if f[i] > 0.0 else 0.0)
        lap[p] = lap_time_s(speed[p], d, closed)


