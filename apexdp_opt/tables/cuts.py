"""Proofs about a table car's rows (MODEL.md §12), compiled, in outward-rounded interval arithmetic:
the room A(b) enclosed over an interval of squared speed, a linear cut's validity over [0, B]
(branch and bound), the lateral limit's rigorous upper end, a machine cut's validity, and a
profile's exact rows. Imports no solver: the bracket's checker (tables.relax) and its prover
(tables.bracket) both call these, so a certificate is re-derived with the same kernels.

Every elementary operation is done in float64 and widened outward by one ulp (certify.interval's
next_up / next_down); sqrt is correctly rounded (IEEE 754); pow, for an exponent p other than 1 or
2, is widened by 4 ulps (glibc documents < 1 ulp; not an IEEE guarantee: stated in docs/tables.md).
An interval is a pair (lo, hi).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from ..certify.interval import next_down, next_up
from .dp import lateral_limit, room


@njit(cache=True, inline="always")
def _add(a0: float, a1: float, b0: float, b1: float) -> tuple[float, float]:
    return next_down(a0 + b0), next_up(a1 + b1)


@njit(cache=True, inline="always")
def _mul(a0: float, a1: float, b0: float, b1: float) -> tuple[float, float]:
    p, q, r, s = a0 * b0, a0 * b1, a1 * b0, a1 * b1
    return next_down(min(min(p, q), min(r, s))), next_up(max(max(p, q), max(r, s)))


@njit(cache=True, inline="always")
def _div_positive(a0: float, a1: float, b0: float, b1: float) -> tuple[float, float]:
    """a / b for b0 > 0."""
    p, q, r, s = a0 / b0, a0 / b1, a1 / b0, a1 / b1
    return next_down(min(min(p, q), min(r, s))), next_up(max(max(p, q), max(r, s)))


@njit(cache=True, inline="always")
def _sqrt(a0: float, a1: float) -> tuple[float, float]:
    lo = 0.0 if a0 <= 0.0 else max(0.0, next_down(math.sqrt(a0)))
    return lo, (0.0 if a1 <= 0.0 else next_up(math.sqrt(a1)))


@njit(cache=True, inline="always")
def _pow(x: float, e: float, upward: bool) -> float:
    """x^e (x >= 0) widened by 4 ulps up or down (libm's pow is not correctly rounded)."""
    if x <= 0.0:
        return 0.0
    y = x ** e
    for _ in range(4):
        y = next_up(y) if upward else next_down(y)
    return max(y, 0.0)


@njit(cache=True, inline="always")
def _pow_down(x: float, e: float) -> float:
    return _pow(x, e, False)


@njit(cache=True, inline="always")
def _pow_up(x: float, e: float) -> float:
    return _pow(x, e, True)


@njit(cache=True, inline="always")
def _interval_row(xs: np.ndarray, v: float) -> int:
    """The table interval k with xs[k] <= v < xs[k + 1] (clamped to the first and last)."""
    k = int(np.searchsorted(xs, v, side="right")) - 1
    return min(max(k, 0), xs.shape[0] - 2)


@njit(cache=True, inline="always")
def _on_row(xs: np.ndarray, ys: np.ndarray, k: int, v: float) -> tuple[float, float]:
    """ys interpolated on interval k at the point v (its share clamped to [0, 1])."""
    t0, t1 = _div_positive(next_down(v - xs[k]), next_up(v - xs[k]), next_down(xs[k + 1] - xs[k]),
                           next_up(xs[k + 1] - xs[k]))
    t0, t1 = min(max(t0, 0.0), 1.0), min(max(t1, 0.0), 1.0)
    dy0, dy1 = next_down(ys[k + 1] - ys[k]), next_up(ys[k + 1] - ys[k])
    m0, m1 = _mul(t0, t1, dy0, dy1)
    return _add(ys[k], ys[k], m0, m1)


@njit(cache=True)
def lerp_interval(xs: np.ndarray, ys: np.ndarray, v0: float, v1: float) -> tuple[float, float]:
    """The table ys (linear in v between the speeds xs, constant beyond them) enclosed over
    [v0, v1]: its values at both ends and at every table speed between (a piecewise-linear
    function's extremes on an interval)."""
    k0, k1 = _interval_row(xs, v0), _interval_row(xs, v1)
    lo, hi = _on_row(xs, ys, k0, v0)
    e0, e1 = _on_row(xs, ys, k1, v1)
    lo, hi = min(lo, e0), max(hi, e1)
    for k in range(k0 + 1, k1 + 1):
        if v0 < xs[k] < v1:
            lo, hi = min(lo, ys[k]), max(hi, ys[k])
    return lo, hi


@njit(cache=True)
def room_interval(kappa: float, mu: float, p: float, b0: float, b1: float, tv: np.ndarray, along: np.ndarray,
                  ay: np.ndarray) -> tuple[float, float]:
    """The room A(b) = μ ax(√b) (1 - (κ b / (μ ay(√b)))^p)^(1/p) (0 past the lateral limit; tables.dp.room)
    enclosed for every b in [b0, b1] (b0 >= 0): [lo, hi] with lo <= A(b) <= hi there."""
    v0, v1 = _sqrt(b0, b1)
    ax0, ax1 = lerp_interval(tv, along, v0, v1)
    ay0, ay1 = lerp_interval(tv, ay, v0, v1)
    g0, g1 = _mul(mu, mu, ax0, ax1)
    g0 = max(g0, 0.0)
    if ay1 <= 0.0:
        return 0.0, 0.0
    k0, k1 = _mul(kappa, kappa, b0, b1)
    d0, d1 = _mul(mu, mu, ay0, ay1)
    if d0 <= 0.0:
        r0, r1 = (next_down(k0 / d1), math.inf)
    else:
        r0, r1 = _div_positive(k0, k1, d0, d1)
    r0 = max(r0, 0.0)
    if r0 >= 1.0:
        return 0.0, 0.0
    if p == 1.0:
        s0, s1 = next_down(1.0 - r1), next_up(1.0 - r0)
        f0, f1 = max(s0, 0.0), min(s1, 1.0)
    elif p == 2.0:
        q0, q1 = _mul(r0, r1, r0, r1)
        s0, s1 = max(next_down(1.0 - q1), 0.0), min(next_up(1.0 - q0), 1.0)
        f0, f1 = _sqrt(s0, s1)
    else:
        s0, s1 = max(next_down(1.0 - _pow_up(min(r1, 1.0), p)), 0.0), min(next_up(1.0 - _pow_down(r0, p)), 1.0)
        e0, e1 = next_down(1.0 / p), next_up(1.0 / p)  # x^e falls with e for x in [0, 1]
        f0, f1 = _pow_down(s0, e1), min(_pow_up(s1, e0), 1.0)
    a0, a1 = _mul(g0, max(g1, 0.0), f0, f1)
    return max(a0, 0.0), max(a1, 0.0)


@njit(cache=True, inline="always")
def room_at(kappa: float, mu: float, p: float, tv: np.ndarray, along: np.ndarray, ay: np.ndarray, b: float) -> float:
    """The room A(b) in float arithmetic (an estimate: the prover's search, never a proof)."""
    v = math.sqrt(b)
    k = _interval_row(tv, v)
    t = min(max((v - tv[k]) / (tv[k + 1] - tv[k]), 0.0), 1.0)
    return room(kappa, mu, b, p, along[k] + t * (along[k + 1] - along[k]), ay[k] + t * (ay[k + 1] - ay[k]))


@njit(cache=True)
def _slope_range(xs: np.ndarray, ys: np.ndarray, v0: float, v1: float) -> tuple[float, float]:
    """The table's slopes dy/dv on every interval [v0, v1] touches (and 0 beyond its ends), enclosed."""
    lo, hi = math.inf, -math.inf
    for k in range(_interval_row(xs, v0), _interval_row(xs, v1) + 1):
        s0, s1 = _div_positive(next_down(ys[k + 1] - ys[k]), next_up(ys[k + 1] - ys[k]), next_down(xs[k + 1] - xs[k]),
                               next_up(xs[k + 1] - xs[k])) if ys[k + 1] >= ys[k] else (-math.inf, math.inf)
        if ys[k + 1] < ys[k]:
            n0, n1 = _div_positive(next_down(ys[k] - ys[k + 1]), next_up(ys[k] - ys[k + 1]),
                                   next_down(xs[k + 1] - xs[k]), next_up(xs[k + 1] - xs[k]))
            s0, s1 = -n1, -n0
        lo, hi = min(lo, s0), max(hi, s1)
    if v1 > xs[-1] or v0 < xs[0]:  # beyond the table it is constant (its end value): slope 0 too
        lo, hi = min(lo, 0.0), max(hi, 0.0)
    return lo, hi


@njit(cache=True)
def room_slope_interval(kappa: float, mu: float, p: float, b0: float, b1: float, tv: np.ndarray, along: np.ndarray,
                        ay: np.ndarray) -> tuple[float, float]:
    """dA/db enclosed on [b0, b1] (where A is differentiable; at a table speed both one-sided slopes):
    with v = √b, X = ax(v), Y = ay(v) (affine on each table interval, slopes X', Y'), ρ = κ v² / (μ Y),
    g(ρ) = (1 - ρ^p)^(1/p): dA/dv = μ (X' g + X g'(ρ) ρ'), ρ' = κ (2 v Y - v² Y') / (μ Y²), dA/db =
    dA/dv / (2 v). (-inf, inf) where unbounded (v = 0, Y = 0, or the lateral limit inside for p > 1)."""
    if b0 <= 0.0:
        return -math.inf, math.inf
    v0, v1 = _sqrt(b0, b1)
    x0, x1 = lerp_interval(tv, along, v0, v1)
    y0, y1 = lerp_interval(tv, ay, v0, v1)
    if y0 <= 0.0:
        return -math.inf, math.inf
    dx0, dx1 = _slope_range(tv, along, v0, v1)
    dy0, dy1 = _slope_range(tv, ay, v0, v1)
    k0, k1 = _mul(kappa, kappa, b0, b1)
    m0, m1 = _mul(mu, mu, y0, y1)
    r0, r1 = _div_positive(k0, k1, m0, m1)
    r0 = max(r0, 0.0)
    if r0 >= 1.0:
        return 0.0, 0.0  # no room anywhere on the piece
    if p == 1.0:
        g0, g1 = max(next_down(1.0 - r1), 0.0), next_up(1.0 - r0)
        h0, h1 = 1.0, 1.0  # |g'|
    else:
        if r1 >= 1.0:
            return -math.inf, math.inf
        if p == 2.0:
            q0, q1 = _mul(r0, r1, r0, r1)
            g0, g1 = _sqrt(max(next_down(1.0 - q1), 0.0), next_up(1.0 - q0))
            h0, h1 = _div_positive(r0, r1, g0, g1) if g0 > 0.0 else (0.0, math.inf)
        else:
            e0, e1 = next_down(1.0 / p), next_up(1.0 / p)
            s0, s1 = max(next_down(1.0 - _pow_up(r1, p)), 0.0), next_up(1.0 - _pow_down(r0, p))
            g0, g1 = _pow_down(s0, e1), _pow_up(s1, e0)
            if s0 <= 0.0:
                return -math.inf, math.inf
            # |g'| = ρ^(p-1) (1 - ρ^p)^((1-p)/p), both factors rising with ρ
            f0, f1 = next_down((1.0 - p) / p), next_up((1.0 - p) / p)
            # s^e (s in (0, 1], e <= 0) falls with s and with e: least at (s1, f1), greatest at (s0, f0)
            h0, _ = _mul(_pow_down(r0, p - 1.0), _pow_down(r0, p - 1.0), _pow_down(s1, f1), _pow_down(s1, f1))
            _, h1 = _mul(_pow_up(r1, p - 1.0), _pow_up(r1, p - 1.0), _pow_up(s0, f0), _pow_up(s0, f0))
            h0 = max(h0, 0.0)
    # dρ/db = κ / (μ Y) · (1 - v Y' / (2 Y)) and dX/db = X' / (2 v): written in b, so that constant
    # tables give the exact slope -κ X / Y (no v over v, which widened a flat cut's enclosure)
    inv_y = (next_down(1.0 / next_up(2.0 * y1)), next_up(1.0 / next_down(2.0 * y0)))  # 1 / (2 Y)
    inv_v = (next_down(1.0 / next_up(2.0 * v1)), next_up(1.0 / next_down(2.0 * v0)))  # 1 / (2 v)
    t0, t1 = _mul(v0, v1, dy0, dy1)
    t0, t1 = _mul(t0, t1, inv_y[0], inv_y[1])
    q0, q1 = _div_positive(kappa, kappa, m0, m1)
    rp0, rp1 = _mul(q0, q1, next_down(1.0 - t1), next_up(1.0 - t0))
    x_0, x_1 = _mul(dx0, dx1, inv_v[0], inv_v[1])
    a0, a1 = _mul(x_0, x_1, g0, g1)
    c0, c1 = _mul(x0, x1, h0, h1)
    c0, c1 = _mul(c0, c1, rp0, rp1)
    s0, s1 = next_down(a0 - c1), next_up(a1 - c0)
    s0, s1 = _mul(mu, mu, s0, s1)
    if r1 >= 1.0:  # p = 1 with the lateral limit on the piece: past it A = 0, slope 0
        return min(s0, 0.0), max(s1, 0.0)
    return s0, s1


@njit(cache=True, parallel=True)
def rooms_at(points: np.ndarray, brake: np.ndarray, b: np.ndarray, kappa: np.ndarray, mu: np.ndarray, p: float,
             tv: np.ndarray, ax: np.ndarray, axb: np.ndarray, ay: np.ndarray) -> np.ndarray:
    """room_at at each point's b (the braking column where `brake`), on threads."""
    out = np.empty(points.shape[0])
    for c in prange(points.shape[0]):
        i = points[c]
        out[c] = room_at(kappa[i], mu[i], p, tv, axb if brake[c] else ax, ay, max(b[i], 0.0))
    return out


@njit(cache=True)
def upper_hull(xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """The indices of the upper convex hull of the points (xs increasing), left to right."""
    hull = np.empty(xs.shape[0], dtype=np.int64)
    size = 0
    for k in range(xs.shape[0]):
        while size >= 2:
            a, m = hull[size - 2], hull[size - 1]
            if (ys[m] - ys[a]) * (xs[k] - xs[a]) <= (ys[k] - ys[a]) * (xs[m] - xs[a]):
                size -= 1
            else:
                break
        hull[size] = k
        size += 1
    return hull[:size]


CUT_PIECES = 32
  # the first split of [0, B] in a cut's branch and bound
MIN_WIDTH_REL = 2.0 ** -44  # pieces narrower than this share of B are not split again
DISPROOF = 1e-10  # a float value this share above the checker's level ends its search (not proven)


@njit(cache=True, inline="always")
def _value_sup(kappa: float, mu: float, p: float, tv: np.ndarray, along: np.ndarray, ay: np.ndarray, slope: float,
               b: float) -> float:
    """A(b) - slope·b at one b, rounded up."""
    _, a1 = room_interval(kappa, mu, p, b, b, tv, along, ay)
    s0, _ = _mul(slope, slope, b, b)
    return next_up(a1 - s0)


@njit(cache=True)
def _piece_sup(kappa: float, mu: float, p: float, tv: np.ndarray, along: np.ndarray, ay: np.ndarray, slope: float,
               b0: float, b1: float, mid: float) -> float:
    """f = A - slope·b bounded above on [b0, b1]: the least of its enclosure and, from f' enclosed,
    f at the end it rises to (f' of one sign) or f(mid) + max|f'| · (half width) (the mean-value
    form: second order where f is flat, as near a cut's touching point)."""
    _, a1 = room_interval(kappa, mu, p, b0, b1, tv, along, ay)
    s0, _ = _mul(slope, slope, b0, b1)
    bound = next_up(a1 - s0)
    d0, d1 = room_slope_interval(kappa, mu, p, b0, b1, tv, along, ay)
    d0, d1 = next_down(d0 - slope), next_up(d1 - slope)
    if d1 <= 0.0:
        return min(bound, _value_sup(kappa, mu, p, tv, along, ay, slope, b0))
    if d0 >= 0.0:
        return min(bound, _value_sup(kappa, mu, p, tv, along, ay, slope, b1))
    half = next_up(max(mid - b0, b1 - mid))
    spread = next_up(max(-d0, d1) * half)
    return min(bound, next_up(_value_sup(kappa, mu, p, tv, along, ay, slope, mid) + spread))


@njit(cache=True)
def cut_sup(kappa: float, mu: float, p: float, tv: np.ndarray, along: np.ndarray, ay: np.ndarray, slope: float,
            b_top: float, level: float, tol: float) -> float:
    """A proven upper bound on max over b in [0, b_top] of A(b) - slope·b (branch and bound on
    room_interval): pieces are split until their enclosure is <= max(level, best value seen + tol).
    The prover passes level -inf and a tolerance; the checker a cut's intercept as level and tol 0
    (the same splits: it accepts iff the result is <= the intercept), and stops as soon as the cut
    is seen to fail (a value above its level, or a piece too narrow to split still above it: a
    tampered table would otherwise be split down to 2^-44 wherever it rises above the cut)."""
    stack = np.empty((2 * CUT_PIECES + 256, 2))
    top = 0
    for k in range(CUT_PIECES):
        stack[top, 0] = b_top * k / CUT_PIECES
        stack[top, 1] = b_top if k == CUT_PIECES - 1 else b_top * (k + 1) / CUT_PIECES
        top += 1
    best, result = -math.inf, -math.inf
    for k in range(top):  # the best value seen starts from every piece's midpoint (prunes from the first pop)
        mid = 0.5 * (stack[k, 0] + stack[k, 1])
        best = max(best, room_at(kappa, mu, p, tv, along, ay, mid) - slope * mid)
    while top > 0:
        top -= 1
        b0, b1 = stack[top, 0], stack[top, 1]
        mid = 0.5 * (b0 + b1)
        bound = _piece_sup(kappa, mu, p, tv, along, ay, slope, b0, b1, mid)
        best = max(best, room_at(kappa, mu, p, tv, along, ay, mid) - slope * mid)
        if best - level > DISPROOF * (1.0 + abs(level)):
            return best  # the checker's level is exceeded at a point: no proof to look for
        if bound <= max(level, best + tol):
            result = max(result, bound)
        elif b1 - b0 <= MIN_WIDTH_REL * b_top or top >= stack.shape[0] - 2:
            if bound > level > -math.inf:
                return bound  # the checker's level not reached on an unsplittable piece: not proven
            result = max(result, bound)
        else:
            stack[top, 0], stack[top, 1] = b0, mid
            stack[top + 1, 0], stack[top + 1, 1] = mid, b1
            top += 2
    return result


@njit(cache=True, parallel=True)
def cut_sups(points: np.ndarray, brake: np.ndarray, slopes: np.ndarray, levels: np.ndarray, tol: np.ndarray,
             kappa: np.ndarray, mu: np.ndarray, b_top: np.ndarray, p: float, tv: np.ndarray, ax: np.ndarray,
             axb: np.ndarray, ay: np.ndarray) -> np.ndarray:
    """cut_sup for many cuts (point, braking or driving column, slope, level, tolerance), on threads."""
    out = np.empty(points.shape[0])
    for c in prange(points.shape[0]):
        i = points[c]
        out[c] = cut_sup(kappa[i], mu[i], p, tv, axb if brake[c] else ax, ay, slopes[c], b_top[i], levels[c], tol[c])
    return out


@njit(cache=True)
def machine_sup(mv: np.ndarray, ma: np.ndarray, slope: float, v_top: float) -> float:
    """A proven upper bound on max over v in [0, v_top] of ax_mach(v) - slope·v: the piecewise-linear
    table's extremes are at its speeds and at v_top."""
    lo, hi = _on_row(mv, ma, _interval_row(mv, v_top), v_top)
    s0, _ = _mul(slope, slope, v_top, v_top)
    result = next_up(hi - s0)
    for k in range(mv.shape[0]):
        if mv[k] < v_top:
            s0, _ = _mul(slope, slope, mv[k], mv[k])
            result = max(result, next_up(ma[k] - s0))
    return result


@njit(cache=True, parallel=True)
def lateral_tops(kappa: np.ndarray, mu: np.ndarray, v_max: float, tv: np.ndarray, ay: np.ndarray) -> np.ndarray:
    """B_i >= L_i, proven: the float lateral limit raised by 2^-40 of itself, kept where the lateral
    row provably fails at a speed w <= √B_i (so the first crossing lies below), else v_max² rounded up
    (b <= v_max² is a row of its own)."""
    cap = next_up(v_max * v_max)
    out = np.empty(kappa.shape[0])
    for i in prange(kappa.shape[0]):
        big_l = lateral_limit(kappa[i], mu[i], v_max, tv, ay)
        out[i] = cap
        if big_l < v_max * v_max:
            top = next_up(big_l * (1.0 + 2.0 ** -40))
            w = next_down(math.sqrt(top))
            _, ay1 = lerp_interval(tv, ay, w, w)
            w2, _ = _mul(w, w, w, w)
            need0, _ = _mul(kappa[i], kappa[i], w2, w2)
            _, have1 = _mul(mu[i], mu[i], ay1, ay1)
            if need0 > have1:
                out[i] = min(top, cap)
    return out


@njit(cache=True)
def _lateral_holds(b: float, kappa: float, mu: float, v_max: float, tv: np.ndarray, ay: np.ndarray) -> bool:
    """b <= L, proven: b <= v_max² and κ w² <= μ ay(w) at every w <= √b (f = μ ay - κ w² is concave on
    each table interval, so its least value on [0, √b] is at a table speed or at √b)."""
    v2, _ = _mul(v_max, v_max, v_max, v_max)
    if not b <= v2:
        return False
    if kappa <= 0.0:
        return True
    w0, w1 = _sqrt(b, b)
    for k in range(tv.shape[0]):
        if tv[k] >= w1:
            break
        _, x2 = _mul(tv[k], tv[k], tv[k], tv[k])
        _, need = _mul(kappa, kappa, x2, x2)
        have, _ = _mul(mu, mu, ay[k], ay[k])
        if need > have:
            return False
    ay0, _ = lerp_interval(tv, ay, w0, w1)
    have, _ = _mul(mu, mu, ay0, ay0)
    _, need = _mul(kappa, kappa, b, b)
    return need <= have


ROW_NAMES = ("lateral limit", "braking", "driving", "machine", "a stop (zero speed at both ends)", "start bound")


@njit(cache=True)
def profile_rows(b: np.ndarray, kappa: np.ndarray, d: np.ndarray, mu: np.ndarray, closed: bool, mass: float,
                 drag: float, v_max: float, p: float, tv: np.ndarray, ax: np.ndarray, axb: np.ndarray, ay: np.ndarray,
                 mv: np.ndarray, ma: np.ndarray, b_start: float) -> tuple[int, int, float]:
    """(-1, -1, T_up) when profile b [m²/s²] provably meets every exact row of §12 (tables.dp), T_up
    an upper bound of its lap time Σ 2d/(√b_i + √b_j) [s]; else (which row (ROW_NAMES' index), at
    which point or segment, inf). b_start: the start's bound on b_0 (inf: none)."""
    n = b.shape[0]
    if not b[0] <= b_start:
        return 5, 0, math.inf
    for i in range(n):
        if not (b[i] >= 0.0 and _lateral_holds(b[i], kappa[i], mu[i], v_max, tv, ay)):
            return 0, i, math.inf
    segs = n if closed else n - 1
    total = 0.0
    for k in range(segs):
        i, j = k, (k + 1) % n
        # a_k = (b_j - b_i) / (2 d) + k_d (b_i + b_j) / (2 m)
        dif0, dif1 = next_down(b[j] - b[i]), next_up(b[j] - b[i])
        w0, w1 = next_down(2.0 * d[k]), next_up(2.0 * d[k])
        if dif0 >= 0.0:
            q0, q1 = _div_positive(dif0, dif1, w0, w1)
        elif dif1 <= 0.0:
            q0, q1 = _div_positive(-dif1, -dif0, w0, w1)
            q0, q1 = -q1, -q0
        else:
            q0, q1 = next_down(dif0 / w0), next_up(dif1 / w0)
        s0, s1 = next_down(b[i] + b[j]), next_up(b[i] + b[j])
        f0, f1 = _mul(drag, drag, s0, s1)
        f0, f1 = _div_positive(f0, f1, next_down(2.0 * mass), next_up(2.0 * mass))
        a0, a1 = _add(q0, q1, f0, f1)
        brake, _ = room_interval(kappa[j], mu[j], p, b[j], b[j], tv, axb, ay)
        if not next_down(a0 + brake) >= 0.0:
            return 1, k, math.inf
        drive, _ = room_interval(kappa[i], mu[i], p, b[i], b[i], tv, ax, ay)
        if not next_up(a1 - drive) <= 0.0:
            return 2, k, math.inf
        if mv.shape[0] > 0:
            vi0, vi1 = _sqrt(b[i], b[i])
            m0, _ = lerp_interval(mv, ma, vi0, vi1)
            if not a1 <= m0:
                return 3, k, math.inf
        # the segment's time 2 d / (√b_i + √b_j), rounded up
        r0i, _ = _sqrt(b[i], b[i])
        r0j, _ = _sqrt(b[j], b[j])
        denom = next_down(r0i + r0j)
        if not denom > 0.0:
            return 4, k, math.inf
        total = next_up(total + next_up(w1 / denom))
    return -1, -1, total
