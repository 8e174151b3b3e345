"""The DP with MODEL.md §12's rows, compiled: forward-backward passes on a line (κ [1/m], segment
lengths d [m], a friction factor μ_i per point) for a car given by tables (tables.car.TableCar).

Rows, stated once (MODEL.md §12). Segment k from point i to j: its tyre acceleration
a_k = (b_j - b_i) / (2 d_k) + k_d (b_i + b_j) / (2 m). Braking is checked at the exit j, driving at
the entry i, each against the longitudinal room at that point's speed and lateral demand κ b:
A(i, b) = μ_i ax(√b) (1 - (κ_i b / (μ_i ay(√b)))^p)^(1/p) (0 past the lateral limit), ax and ay the
g-g-v table interpolated linearly in v (the braking column for braking), so that
  braking   a_k >= -A_brake(j, b_j),   driving   a_k <= A_drive(i, b_i)   and   a_k <= ax_mach(v_i),
the machine table bounding the tyre's driving force per mass (drag is not in it: TUMFTM's
calc_vel_profile takes min(tyre, machine) and then subtracts drag; MODEL.md §12 writes the machine
row on a_k - k_d(...)/m, which would bound the net acceleration instead: we follow the tools whose
tables these are, and say so in docs/tables.md). Each point also has b_i <= L_i, the greatest speed
below v_max up to which κ_i v² <= μ_i ay(v) holds (the first crossing; ay linear in v on each row
interval, so the crossing is a quadratic's root). With the known end these rows are explicit steps,
taken by the passes below; with a speed-dependent table the steps need not be nondecreasing in
their known end, so the DP is a heuristic there (MODEL.md §12), its profile meeting every row.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from ..chunking import CHOICES, chunked
from ..dp import EXT_PARALLEL_MIN_POINTS
from .._kernels import chunk_starts, lap_time_s, use_chunks, visit
from .car import TableCar

Real = float | np.ndarray  # a scalar kernel that numba also compiles for arrays


@njit(cache=True, nogil=True, inline="always")
def _row(v: float, xs: np.ndarray, k: int) -> int:
    """The table interval holding v, walked from k (the last one's: speeds change little from one
    point to the next, so the walk is a step or none; a search per call cost 20 ns a point)."""
    last = xs.shape[0] - 2
    while k > 0 and v < xs[k]:
        k -= 1
    while k < last and v >= xs[k + 1]:
        k += 1
    return k


@njit(cache=True, nogil=True, inline="always")
def _share(v: float, xs: np.ndarray, k: int, inv: np.ndarray) -> float:
    """Where v lies on interval k, in [0, 1] (clamped to the table's ends: tables cover [0, v_max]);
    inv: the intervals' reciprocal widths (a multiplication in the passes' chain, not a division)."""
    return min(max((v - xs[k]) * inv[k], 0.0), 1.0)


@njit(cache=True, nogil=True, inline="always")
def _lerp(ys: np.ndarray, k: int, t: float) -> float:
    return ys[k] + t * (ys[k + 1] - ys[k])


@njit(cache=True, nogil=True, inline="always")
def _reciprocal_widths(xs: np.ndarray) -> np.ndarray:
    """Each table interval's 1 / width (empty for an empty table: no machine limit)."""
    return 1.0 / np.diff(xs) if xs.shape[0] > 1 else np.empty(0)


@njit(cache=True, nogil=True, inline="always")
def _tyres(v: float, tv: np.ndarray, inv_t: np.ndarray, along: np.ndarray, ay: np.ndarray, row: int) -> tuple[float, float]:
    """(the longitudinal limit from `along` (ax or the braking column), ay) at speed v on g-g-v
    interval `row`: the tables read one way by the passes and the rows' check."""
    t = _share(v, tv, row, inv_t)
    return _lerp(along, row, t), _lerp(ay, row, t)


@njit(cache=True, nogil=True, inline="always")
def tyre_acceleration(b_i: Real, b_j: Real, d_k: Real, mass: float, drag: float) -> Real:
    """Segment k's tyre acceleration a_k = (b_j - b_i)/(2 d_k) + k_d (b_i + b_j)/(2 m) [m/s²] (MODEL.md
    §12, stated once: the rows' check, the relaxation's violations, IPOPT's start and the
    simulation's braking row read it; floats or arrays)."""
    return (b_j - b_i) / (2.0 * d_k) + drag * (b_i + b_j) / (2.0 * mass)


@njit(cache=True, nogil=True, inline="always")
def lateral_limit(kappa: float, mu: float, v_max: float, tv: np.ndarray, ay: np.ndarray) -> float:
    """L [m²/s²]: the greatest b <= v_max² with κ w² <= μ ay(w) for every w <= √b."""
    if kappa <= 0.0:
        return v_max * v_max
    for k in range(tv.shape[0] - 1):
        va, vb = tv[k], min(tv[k + 1], v_max)
        if va >= v_max:
            break
        slope = (ay[k + 1] - ay[k]) / (tv[k + 1] - tv[k])
        if mu * (ay[k] + slope * (vb - va)) - kappa * vb * vb >= 0.0:
            continue
        # f(v) = μ (ay_k + s (v - v_a)) - κ v² is concave, >= 0 at v_a, < 0 at v_b: its larger root
        c0 = mu * (ay[k] - slope * va)
        disc = mu * slope * mu * slope + 4.0 * kappa * c0
        root = (mu * slope + math.sqrt(max(disc, 0.0))) / (2.0 * kappa)
        root = min(max(root, va), vb)
        return root * root
    return v_max * v_max


@njit(cache=True, nogil=True, inline="always")
def room(kappa: float, mu: float, b: float, p: float, ax: float, ay: float) -> float:
    """μ ax (1 - (κ b / (μ ay))^p)^(1/p) [m/s²]; 0 past the lateral limit."""
    if ay <= 0.0:
        return 0.0
    ratio = kappa * b / (mu * ay)
    if ratio >= 1.0:
        return 0.0
    if p == 1.0:  # the diamond and the ellipse without pow (4x the step's cost)
        return mu * ax * (1.0 - ratio)
    if p == 2.0:
        return mu * ax * math.sqrt((1.0 - ratio) * (1.0 + ratio))
    return mu * ax * (1.0 - ratio ** p) ** (1.0 / p)


@njit(cache=True, nogil=True, parallel=True)
def limits(kappa: np.ndarray, mu: np.ndarray, v_max: float, tv: np.ndarray, ay: np.ndarray) -> np.ndarray:
    """L at every point (independent: on threads)."""
    out = np.empty(kappa.shape[0])
    for i in prange(kappa.shape[0]):
        out[i] = lateral_limit(kappa[i], mu[i], v_max, tv, ay)
    return out


# --- the passes, on a car tuple (κ, μ, p, tv, 1/Δtv, ax, axb, ay, mv, 1/Δmv, ma, d, k_d, m) ---------
# Segment k (δ = k_d d_k / m): braking b_i = b_j (1 + δ)/(1 - δ) + A 2 d_k/(1 - δ), driving
# b_j = max(0, b_i (1 - δ)/(1 + δ) + A 2 d_k/(1 + δ)): the rows' a_k solved for the unknown end. The
# factors are computed in the loop, off its chain of dependent steps (an array of them built
# first: 17.9 against 16.4 ns a point on two threads at 10^6, 29.3 against 28.4 on one; measured).
@njit(cache=True, nogil=True)
def _chain(backward: bool, car: tuple, bnd: np.ndarray, out: np.ndarray, origin: int, p0: int, p1: int,
           fix: bool) -> bool:
    """out at positions p0 + 1 .. p1 - 1 of the pass from `origin` (backward: down the line), each
    min(bnd, the step from the position before), from the value stored at p0 (out equal to bnd
    there before); with `fix`, positions p0 .. p1 - 1 from the value at p0 - 1, stopping at the
    first that comes out as stored (from there on the chain is the stored one: apexdp_opt._kernels'
    chunks, bitwise the sequential pass). True when it ran through.
    The min is a branch on the stored bound, not a min of registers: the predicted branch lets the
    next step start from the bound before this one ends (15.8 against 41.6 ns a point for the
    driving pass at 10^6, where most points keep their bound; measured). The steps are written in
    the loop: the same code as an inlined function (car unpacked outside or in) took 42 ns."""
    kappa, mu, p, tv, inv_t, ax, axb, ay, mv, inv_m, ma, d, drag, mass = car
    n = bnd.shape[0]
    dirn = -1 if backward else 1
    first = p0 if fix else p0 + 1
    known = visit(origin, dirn, first - 1, n)
    row = machine = 0
    for _ in range(first, p1):
        at = known + dirn
        at = 0 if at == n else (n - 1 if at < 0 else at)
        b = out[known]
        v = math.sqrt(b)
        row = _row(v, tv, row)
        if backward:  # segment at -> known: braking at its exit
            along, lat = _tyres(v, tv, inv_t, axb, ay, row)
            delta = drag * d[at] / mass
            a = room(kappa[known], mu[known], b, p, along, lat)
            reached = b * ((1.0 + delta) / (1.0 - delta)) + a * (2.0 * d[at] / (1.0 - delta))
        else:  # segment known -> at: driving at its entry, under the machine table
            along, lat = _tyres(v, tv, inv_t, ax, ay, row)
            a = room(kappa[known], mu[known], b, p, along, lat)
            if mv.shape[0] > 0:
                machine = _row(v, mv, machine)
                a = min(a, _lerp(ma, machine, _share(v, mv, machine, inv_m)))
            delta = drag * d[known] / mass
            reached = max(0.0, b * ((1.0 - delta) / (1.0 + delta)) + a * (2.0 * d[known] / (1.0 + delta)))
        if fix:
            w = min(bnd[at], reached)
            if w == out[at]:
                return False
            out[at] = w
        elif reached < out[at]:
            out[at] = reached
        known = at
    return True


@njit(cache=True, nogil=True, parallel=True)
def _pass(backward: bool, car: tuple, bnd: np.ndarray, out: np.ndarray, origin: int, parts: int) -> None:
    """One pass pinned at `origin` (out[origin] stored): in `parts` chunks on threads, then fixed up
    in order (apexdp_opt._kernels' scheme: chunks start at low bounds, bitwise the one chain), or
    as one chain (parts 1, or too few points)."""
    n = bnd.shape[0]
    if not use_chunks(n, parts):
        _chain(backward, car, bnd, out, origin, 0, n, False)
        return
    dirn = -1 if backward else 1
    starts = chunk_starts(bnd, origin, dirn, parts)
    count = starts.shape[0] - 1
    for k in prange(count):
        if k > 0:
            at = visit(origin, dirn, starts[k], n)
            out[at] = bnd[at]
        _chain(backward, car, bnd, out, origin, starts[k], starts[k + 1], False)
    for k in range(1, count):
        _chain(backward, car, bnd, out, origin, starts[k], starts[k + 1], True)


@njit(cache=True, nogil=True)
def profile(kappa: np.ndarray, d: np.ndarray, mu: np.ndarray, closed: bool, mass: float, drag: float, v_max: float,
            p: float, tv: np.ndarray, ax: np.ndarray, axb: np.ndarray, ay: np.ndarray, mv: np.ndarray,
            ma: np.ndarray, b_start: float, caps: np.ndarray, parts: int, braking_only: bool = False) -> np.ndarray:
    """The DP's squared-speed profile [m²/s²]: a backward (braking) pass, then a forward (driving)
    pass under it, each bounded by L; an open line from b(0) <= b_start (inf: free) to a free end.
    A closed lap: the backward pass once round from the point of least L (a braking step never
    lowers b, so every b stays >= that least L and the start holds); the forward pass from the
    least point of the backward profile, on round until a point keeps its value (with drag a
    driving step can lower b, so the start may need lowering: at most a second lap). caps: upper
    bounds on b per point (empty: none; a profile repaired under them stays below them, MODEL.md §8).
    parts: chunks on threads (1: one chain; the same profile to the bit either way). braking_only:
    the backward pass's profile (the greatest speeds braking alone allows: the simulation's target)."""
    n = kappa.shape[0]
    big_l = limits(kappa, mu, v_max, tv, ay)
    if caps.shape[0] > 0:
        big_l = np.minimum(big_l, caps)
    car = (kappa, mu, p, tv, _reciprocal_widths(tv), ax, axb, ay, mv, _reciprocal_widths(mv), ma, d, drag, mass)
    back = big_l.copy()
    _pass(True, car, big_l, back, int(np.argmin(big_l)) if closed else n - 1, parts)
    if braking_only:
        return back
    fwd = back.copy()
    if not closed:
        fwd[0] = min(fwd[0], b_start)
        _pass(False, car, back, fwd, 0, parts)
        return fwd
    origin = int(np.argmin(back))
    _pass(False, car, back, fwd, origin, parts)
    # the second lap: on from the first lap's last point while a point still drops
    _chain(False, car, fwd, fwd, origin - 1 if origin > 0 else n - 1, 1, n + 1, True)
    return fwd


@njit(cache=True, nogil=True)
def row_excess(b: np.ndarray, kappa: np.ndarray, d: np.ndarray, mu: np.ndarray, closed: bool, mass: float,
               drag: float, v_max: float, p: float, tv: np.ndarray, ax: np.ndarray, axb: np.ndarray, ay: np.ndarray,
               mv: np.ndarray, ma: np.ndarray) -> float:
    """The largest violation of §12's rows by profile b, relative: each row's excess over the
    size of its terms (<= 0 where all hold)."""
    n = b.shape[0]
    worst = -np.inf
    inv_t, inv_m = _reciprocal_widths(tv), _reciprocal_widths(mv)
    for i in range(n):
        big_l = lateral_limit(kappa[i], mu[i], v_max, tv, ay)
        worst = max(worst, (b[i] - big_l) / max(big_l, 1.0))
    row_i = row_j = machine = 0
    for k in range(n if closed else n - 1):
        i, j = k, (k + 1) % n
        acc = tyre_acceleration(b[i], b[j], d[k], mass, drag)
        vi, vj = math.sqrt(max(b[i], 0.0)), math.sqrt(max(b[j], 0.0))
        # the tables read as the passes read them (the same rounding: near L the room's root
        # amplifies an ulp of ay to 1e-9 of the room)
        row_j = _row(vj, tv, row_j)
        along, lat = _tyres(vj, tv, inv_t, axb, ay, row_j)
        brake = room(kappa[j], mu[j], b[j], p, along, lat)
        row_i = _row(vi, tv, row_i)
        along, lat = _tyres(vi, tv, inv_t, ax, ay, row_i)
        drive = room(kappa[i], mu[i], b[i], p, along, lat)
        if mv.shape[0] > 0:
            machine = _row(vi, mv, machine)
            drive = min(drive, _lerp(ma, machine, _share(vi, mv, machine, inv_m)))
        scale = max(abs(b[i]) + abs(b[j]), 1.0) / (2.0 * d[k])
        worst = max(worst, (-acc - brake) / scale, (acc - drive) / scale)
    return worst


def segment_accelerations(b: np.ndarray, d: np.ndarray, mass: float, drag: float) -> np.ndarray:
    """Each segment's tyre acceleration a_k = (b_j - b_i)/(2 d_k) + k_d (b_i + b_j)/(2 m) [m/s²] of profile
    b [m²/s²] (d: n segments on a closed lap, n - 1 open)."""
    i = np.arange(len(d))
    return np.asarray(tyre_acceleration(b[i], b[(i + 1) % len(b)], d, mass, drag))


@dataclass(frozen=True)
class TableResult:
    """The DP's answer for a table car: status ("solved", or "infeasible" for an exact start the
    car cannot brake from), speeds [m/s], lap time [s] (inf unless solved), the profile's largest
    relative row excess (NaN when not checked), and a message."""

    status: str
    speed_mps: np.ndarray
    lap_time_s: float
    row_excess: float
    message: str


def _profile(car: TableCar, kappa: np.ndarray, d: np.ndarray, mu: np.ndarray, closed: bool, start_sq: float,
             caps: np.ndarray | None, parts: int | None, braking_only: bool) -> np.ndarray:
    """profile() for `car` (contiguous κ >= 0, d, μ), in chunks as chunking.chunked chooses."""
    tv, ax, axb, ay, mv, ma = car.arrays()
    cap = np.empty(0) if caps is None else np.ascontiguousarray(caps, dtype=float)
    return chunked(CHOICES["tables"], len(kappa), parts, EXT_PARALLEL_MIN_POINTS, lambda k: profile(
        kappa, d, mu, closed, car.mass_kg, car.drag_kg_per_m, car.v_max_mps, car.exponent, tv, ax, axb, ay, mv, ma,
        start_sq, cap, k, braking_only))


def _line(kappa: np.ndarray, d: np.ndarray, friction: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(|κ|, d, μ) as the kernels take them: contiguous floats, μ = 1 where no friction is given."""
    kappa = np.ascontiguousarray(np.abs(kappa), dtype=float)
    mu = np.ones(len(kappa)) if friction is None else np.ascontiguousarray(friction, dtype=float)
    return kappa, np.ascontiguousarray(d, dtype=float), mu


def braking_speeds(car: TableCar, kappa: np.ndarray, d: np.ndarray, closed: bool,
                   friction: np.ndarray | None = None) -> np.ndarray:
    """The greatest speeds [m/s] braking alone allows at each point (the backward pass: the
    forward simulation's target; MODEL.md §4), arguments as solve_tables."""
    return np.sqrt(_profile(car, *_line(kappa, d, friction), closed, math.inf, None, None, True))


def solve_tables(car: TableCar, kappa: np.ndarray, d: np.ndarray, closed: bool, friction: np.ndarray | None = None,
                 start: str = "free", initial_speed_mps: float | None = None, check: bool = True,
                 caps: np.ndarray | None = None, parts: int | None = None) -> TableResult:
    """The DP for `car` (tables.car.TableCar) on a line with curvature κ [1/m] and segment lengths
    d [m] (n on a closed lap, n - 1 open) and a friction factor per point (default 1). An open line
    starts as §7's do (SpeedOptions.start): "free", "at_most" or "exactly" initial_speed_mps (a closed
    lap ignores it); its end is free. `check` False skips the rows' check (excess NaN: a benchmark).
    `caps`: upper bounds on b per point [m²/s²] (the repair of another method's profile). `parts`:
    chunks on threads (default: chunking.chunked's measured choice; the same profile either way)."""
    kappa, d, mu = _line(kappa, d, friction)
    start_sq = math.inf if closed or start == "free" or initial_speed_mps is None else initial_speed_mps ** 2
    b = _profile(car, kappa, d, mu, closed, start_sq, caps, parts, False)
    speed = np.sqrt(b)
    if not closed and start == "exactly" and b[0] < start_sq * (1 - 1e-12):
        return TableResult("infeasible", speed, math.inf, math.nan,
                           f"infeasible: initial speed above the maximum safe speed ({initial_speed_mps:.6g} > "
                           f"{speed[0]:.6g} m/s)")
    excess = row_excess(b, kappa, d, mu, closed, car.mass_kg, car.drag_kg_per_m, car.v_max_mps, car.exponent,
                        *car.arrays()) if check else math.nan
    return TableResult("solved", speed, float(lap_time_s(speed, d, closed)), float(excess),
                       "forward-backward on MODEL.md §12's rows (a heuristic where the table is not homothetic)")
