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

from .._kernels import lap_time_s
from .car import TableCar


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


@njit(cache=True, nogil=True, parallel=True)
def step_coefficients(d: np.ndarray, drag: float, mass: float) -> np.ndarray:
    """Per segment (δ = k_d d / m): the braking step b_i = b_j (1 + δ)/(1 - δ) + a 2d/(1 - δ) and the
    driving step b_j = max(0, b_i (1 - δ)/(1 + δ) + a 2d/(1 + δ)) as those four factors (columns),
    off the passes' chain of dependent divisions (with the tables' reciprocal widths: 48 -> 40 ns a
    point at 10^6, measured)."""
    out = np.empty((d.shape[0], 4))
    for k in prange(d.shape[0]):
        delta = drag * d[k] / mass
        out[k, 0] = (1.0 + delta) / (1.0 - delta)
        out[k, 1] = 2.0 * d[k] / (1.0 - delta)
        out[k, 2] = (1.0 - delta) / (1.0 + delta)
        out[k, 3] = 2.0 * d[k] / (1.0 + delta)
    return out


@njit(cache=True, nogil=True)
def profile(kappa: np.ndarray, d: np.ndarray, mu: np.ndarray, closed: bool, mass: float, drag: float, v_max: float,
            p: float, tv: np.ndarray, ax: np.ndarray, axb: np.ndarray, ay: np.ndarray, mv: np.ndarray,
            ma: np.ndarray, b_start: float, caps: np.ndarray) -> np.ndarray:
    """The DP's squared-speed profile [m²/s²]: a backward (braking) pass, then a forward (driving)
    pass under it, each bounded by L; an open line from b(0) <= b_start (inf: free) to a free end.
    A closed lap: the backward pass once round from the point of least L (a braking step never
    lowers b, so every b stays >= that least L and the start holds); the forward pass from the
    least point of the backward profile, on round until a point keeps its value (with drag a
    driving step can lower b, so the start may need lowering: at most a second lap). caps: upper
    bounds on b per point (inf: none; a profile repaired under them stays below them, MODEL.md §8)."""
    n = kappa.shape[0]
    big_l = np.minimum(limits(kappa, mu, v_max, tv, ay), caps)
    steps = step_coefficients(d, drag, mass)
    inv_t, inv_m = _reciprocal_widths(tv), _reciprocal_widths(mv)
    back = big_l.copy()
    origin = int(np.argmin(big_l)) if closed else n - 1
    j = origin
    row = 0
    for _ in range(n - 1):
        i = j - 1 if j > 0 else n - 1  # segment i -> j = i + 1 (mod n)
        v = math.sqrt(back[j])
        row = _row(v, tv, row)
        along, lat = _tyres(v, tv, inv_t, axb, ay, row)
        a = room(kappa[j], mu[j], back[j], p, along, lat)
        back[i] = min(back[i], back[j] * steps[i, 0] + a * steps[i, 1])
        j = i
    fwd = back.copy()
    if not closed:
        fwd[0] = min(fwd[0], b_start)
        origin = 0
    else:
        origin = int(np.argmin(back))
    i = origin
    row = machine = 0
    for step in range(2 * n - 1 if closed else n - 1):
        j = i + 1 if i < n - 1 else 0
        v = math.sqrt(fwd[i])
        row = _row(v, tv, row)
        along, lat = _tyres(v, tv, inv_t, ax, ay, row)
        a = room(kappa[i], mu[i], fwd[i], p, along, lat)
        if mv.shape[0] > 0:
            machine = _row(v, mv, machine)
            a = min(a, _lerp(ma, machine, _share(v, mv, machine, inv_m)))
        reached = max(0.0, fwd[i] * steps[i, 2] + a * steps[i, 3])
        if reached < fwd[j]:
            fwd[j] = reached
        elif step >= n - 1:  # on the second lap a point kept its value: so do all after it
            break
        i = j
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
        acc = (b[j] - b[i]) / (2.0 * d[k]) + drag * (b[i] + b[j]) / (2.0 * mass)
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
    j = (i + 1) % len(b)
    return (b[j] - b[i]) / (2 * d) + drag * (b[i] + b[j]) / (2 * mass)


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


def solve_tables(car: TableCar, kappa: np.ndarray, d: np.ndarray, closed: bool, friction: np.ndarray | None = None,
                 start: str = "free", initial_speed_mps: float | None = None, check: bool = True,
                 caps: np.ndarray | None = None) -> TableResult:
    """The DP for `car` (tables.car.TableCar) on a line with curvature κ [1/m] and segment lengths
    d [m] (n on a closed lap, n - 1 open) and a friction factor per point (default 1). An open line
    starts as §7's do (SpeedOptions.start): "free", "at_most" or "exactly" initial_speed_mps (a closed
    lap ignores it); its end is free. `check` False skips the rows' check (excess NaN: a benchmark).
    `caps`: upper bounds on b per point [m²/s²] (the repair of another method's profile)."""
    kappa = np.ascontiguousarray(np.abs(kappa), dtype=float)
    d = np.ascontiguousarray(d, dtype=float)
    mu = np.ones(len(kappa)) if friction is None else np.ascontiguousarray(friction, dtype=float)
    start_sq = math.inf if closed or start == "free" or initial_speed_mps is None else initial_speed_mps ** 2
    tv, ax, axb, ay, mv, ma = car.arrays()
    b = profile(kappa, d, mu, closed, car.mass_kg, car.drag_kg_per_m, car.v_max_mps, car.exponent, tv, ax, axb, ay,
                mv, ma, start_sq, np.full(len(kappa), np.inf) if caps is None else np.ascontiguousarray(caps, dtype=float))
    speed = np.sqrt(b)
    if not closed and start == "exactly" and b[0] < start_sq * (1 - 1e-12):
        return TableResult("infeasible", speed, math.inf, math.nan,
                           f"infeasible: initial speed above the maximum safe speed ({initial_speed_mps:.6g} > "
                           f"{speed[0]:.6g} m/s)")
    excess = row_excess(b, kappa, d, mu, closed, car.mass_kg, car.drag_kg_per_m, car.v_max_mps, car.exponent, tv, ax,
                        axb, ay, mv, ma) if check else math.nan
    return TableResult("solved", speed, float(lap_time_s(speed, d, closed)), float(excess),
                       "forward-backward on MODEL.md §12's rows (a heuristic where the table is not homothetic)")
