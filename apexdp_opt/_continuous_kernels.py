"""Compiled kernels of the continuous optimum (apexdp_opt.continuous, MODEL.md §10): the curve's
geometry per piece, the car's limits and slopes, the switching-point candidates, the arcs (DOP853 with
dense output, one scalar ODE), the envelope min(L, arcs) and its quadrature. Nothing here allocates
per point beyond the arcs' step records; every function releases the GIL (`nogil`), so independent
arcs and independent pieces run on threads (continuous.py).

The curve's geometry `geo = (kind, breaks, c1, c2, c3)`:
- kind 0, a spline: x(u) = Σ c1[j, k] (u - breaks[k])^(p-j) on piece k (highest power first), y alike
  with c2 (c3 unused); σ = |p'|, κ = |x'y'' - y'x''| / σ³ and its derivative analytic.
- kind 1, Chebyshev series on each piece in t = 2 (u - a) / (b - a) - 1: c1[k] of σ, c2[k] of |κ|,
  c3[k] of dκ/du (continuous.Curve's own functions, fitted to rounding by continuous._fitted).

The car `mp`: MODEL_FIELDS below. An arc's step record (one row of R, float): t_old, h (signed), b at
t_old, and DOP853's seven dense-output coefficients; its integers (I): arc id, piece.
The Butcher tableau is DOP853's (Hairer, Nørsett & Wanner; the numbers taken from scipy's DOP853 class).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit
from scipy.integrate import DOP853

from ._kernels import EPS

MODEL_FIELDS = ("mass_kg", "grip", "downforce_kg_per_m", "braking_mps2", "accel_mps2", "accel_limited",
                "combined_grip", "drag_kg_per_m", "power_w", "speed_cap_sq", "relief", "grip_g")
M, MU, CD, BETA, ALPHA, ACCEL_LIMITED, COMBINED, KD, POWER, CAP_SQ, RELIEF, MU_G = range(len(MODEL_FIELDS))

_A = np.ascontiguousarray(DOP853.A, dtype=np.float64)
_B = np.ascontiguousarray(DOP853.B, dtype=np.float64)
_C = np.ascontiguousarray(DOP853.C, dtype=np.float64)
_E3 = np.ascontiguousarray(DOP853.E3, dtype=np.float64)
_E5 = np.ascontiguousarray(DOP853.E5, dtype=np.float64)
_D = np.ascontiguousarray(DOP853.D, dtype=np.float64)
_AX = np.ascontiguousarray(DOP853.A_EXTRA, dtype=np.float64)
_CX = np.ascontiguousarray(DOP853.C_EXTRA, dtype=np.float64)

GL_X, GL_W = (np.ascontiguousarray(a) for a in np.polynomial.legendre.leggauss(20))
SAMPLES_PER_PIECE = 16  # where the two switching conditions are sampled for sign changes
STOP_ABOVE = 1e-6  # an arc stops once this far above L (relative): well above its integration error
FIRST_STEP = 1e-6  # an arc's first step, as a share of its first piece (off a switching point b' ~ √(L - b))
NEAR_ROOT = 1e-9  # where a root's conditions are also read, as a share of its piece
SAFETY, MIN_FACTOR, MAX_FACTOR = 0.9, 0.2, 10.0
REASON_END, REASON_LIMIT, REASON_REST, REASON_FAILED = 0, 1, 2, 3
RECORD = 10  # floats per step record


# --- geometry --------------------------------------------------------------------------------------
@njit(cache=True, nogil=True, inline="always")
def _clenshaw(c: np.ndarray, k: int, t: float) -> float:
    b1 = 0.0
    b2 = 0.0
    for j in range(c.shape[1] - 1, 0, -1):
        b1, b2 = 2.0 * t * b1 - b2 + c[k, j], b1
    return t * b1 - b2 + c[k, 0]


@njit(cache=True, nogil=True)
def geometry(geo: tuple, k: int, u: float) -> tuple[float, float, float]:
    """(σ = ds/du, |κ| [1/m], d|κ|/du) at u on piece k."""
    kind, breaks, c1, c2, c3 = geo
    if kind == 1:
        a, b = breaks[k], breaks[k + 1]
        t = min(1.0, max(-1.0, 2.0 * (u - a) / (b - a) - 1.0))
        return _clenshaw(c1, k, t), _clenshaw(c2, k, t), _clenshaw(c3, k, t)
    d = u - breaks[k]
    p = c1.shape[0] - 1
    x1 = x2 = x3 = y1 = y2 = y3 = 0.0
    for j in range(p):
        e = p - j
        x1 = x1 * d + c1[j, k] * e
        y1 = y1 * d + c2[j, k] * e
        if j < p - 1:
            x2 = x2 * d + c1[j, k] * e * (e - 1)
            y2 = y2 * d + c2[j, k] * e * (e - 1)
        if j < p - 2:
            x3 = x3 * d + c1[j, k] * e * (e - 1) * (e - 2)
            y3 = y3 * d + c2[j, k] * e * (e - 1) * (e - 2)
    sigma = math.hypot(x1, y1)
    s3 = sigma * sigma * sigma
    cross = x1 * y2 - y1 * x2
    kap = cross / s3
    dk = (x1 * y3 - y1 * x3) / s3 - 3.0 * cross * (x1 * x2 + y1 * y2) / (s3 * sigma * sigma)
    sign = 1.0 if kap > 0 else (-1.0 if kap < 0 else 0.0)
    return sigma, abs(kap), sign * dk


@njit(cache=True, nogil=True)
def piece_of(breaks: np.ndarray, u: float) -> int:
    """The piece holding u (the last one for its end)."""
    k = int(np.searchsorted(breaks, u, side="right")) - 1
    return min(max(k, 0), breaks.shape[0] - 2)


# --- the car ---------------------------------------------------------------------------------------
@njit(cache=True, nogil=True, inline="always")
def lateral(mp: np.ndarray, kap: float) -> float:
    """μ g / (κ - μ C/m) where that is a corner (the rule of _kernels.limit_sq_into), else inf."""
    coeff = kap - mp[RELIEF]
    return mp[MU_G] / coeff if (kap > EPS and coeff > EPS) else np.inf


@njit(cache=True, nogil=True)
def limit(mp: np.ndarray, kap: float, dk_ds: float) -> tuple[float, float]:
    """(L [m²/s²], dL/ds [m/s²]): the lateral limit under the speed cap."""
    lat = lateral(mp, kap)
    if lat < mp[CAP_SQ]:
        return lat, -lat * lat / mp[MU_G] * dk_ds
    return mp[CAP_SQ], 0.0


@njit(cache=True, nogil=True)
def share(mp: np.ndarray, kap: float, b: float) -> float:
    """The longitudinal share of the grip at b: √(N² - Y²) / (m g) with combined grip (factored as
    (N - Y)(N + Y), N - Y = (m/μ)(κ - μC/m)(L_lat - b): exactly 0 on the lateral limit), else 1."""
    if mp[COMBINED] == 0.0:
        return 1.0
    m, mu = mp[M], mp[MU]
    mg = mp[MU_G] / mu * m
    n = mg + mp[CD] * b
    y = m * kap * b / mu
    lat = lateral(mp, kap)
    minus = (m / mu) * (kap - mp[RELIEF]) * (lat - b) if math.isfinite(lat) else n - y
    return math.sqrt(max(minus, 0.0) * (n + y)) / mg


@njit(cache=True, nogil=True)
def power_margin(mp: np.ndarray, kap: float, b: float) -> float:
    """Grip's driving force minus power's, P / √b [N]: > 0 where power binds."""
    return mp[M] * mp[ALPHA] * share(mp, kap, b) - mp[POWER] / math.sqrt(max(b, 1e-300))


@njit(cache=True, nogil=True)
def slopes(mp: np.ndarray, kap: float, b: float) -> tuple[float, float]:
    """(D, B): the largest and smallest db/ds at squared speed b: (2/m)(F - k_d b) for the largest
    driving and the largest braking force."""
    m = mp[M]
    b = max(b, 0.0)
    s = share(mp, kap, b)
    drive = m * mp[ALPHA] * s
    if mp[ACCEL_LIMITED] == 0.0:
        drive = np.inf
    elif math.isfinite(mp[POWER]):
        drive = min(drive, mp[POWER] / math.sqrt(max(b, 1e-300)))
    drag = mp[KD] * b
    return 2.0 / m * (drive - drag), 2.0 / m * (-m * mp[BETA] * s - drag)


@njit(cache=True, nogil=True)
def limit_at(geo: tuple, mp: np.ndarray, k: int, u: float) -> tuple[float, float, float, float]:
    """(L, dL/ds, D at L, B at L) on piece k."""
    sigma, kap, dk = geometry(geo, k, u)
    big_l, dl = limit(mp, kap, dk / sigma)
    d, b = slopes(mp, kap, big_l)
    return big_l, dl, d, b


@njit(cache=True, nogil=True)
def conditions(geo: tuple, mp: np.ndarray, k: int, u: float) -> tuple[float, float, float]:
    """(arrive, leave, L): a driving arc can arrive (D ≥ L') and a braking arc leave (L' ≥ B) where
    both are ≥ 0, each scaled to [-1, 1]."""
    big_l, dl, d, b = limit_at(geo, mp, k, u)
    scale = abs(dl) + abs(d) + abs(b) + 1e-12 * big_l
    return (d - dl) / scale, (dl - b) / scale, big_l


# --- roots -----------------------------------------------------------------------------------------
# Brent's method (Brent 1973, zeroin) by reverse communication, so that one implementation serves
# every function without passing functions (which numba cannot cache): the caller evaluates f where
# asked,   x, done = root_start(st, a, b, f(a), f(b));  while not done: x, done = root_next(st, f(x)).
# Where f has no bracketing finite values (a kink of L at the speed cap, a non-finite side) it is
# bisection on the sign of f. The state st: a, b, c, fa, fb, fc, d, e, xtol, mode, positive, count.
ROOT_STATE = 12
_RA, _RB, _RC, _RFA, _RFB, _RFC, _RD, _RE, _RTOL, _RMODE, _RPOS, _RCOUNT = range(ROOT_STATE)
MAX_ROOT_ITERATIONS = 200


@njit(cache=True, nogil=True)
def root_start(st: np.ndarray, a: float, b: float, fa: float, fb: float) -> tuple[float, bool]:
    """Begin a root search on [a, b] with f(a), f(b): (the next x to evaluate, or the root; done)."""
    if fa == 0.0:
        return a, True
    if fb == 0.0:
        return b, True
    st[_RA], st[_RB], st[_RFA], st[_RFB], st[_RCOUNT] = a, b, fa, fb, 0.0
    if not (math.isfinite(fa) and math.isfinite(fb) and (fa > 0.0) != (fb > 0.0)):
        st[_RMODE], st[_RPOS] = 1.0, 1.0 if fa > 0 else 0.0
        mid = 0.5 * (a + b)
        return mid, mid == a or mid == b
    st[_RMODE] = 0.0
    st[_RC], st[_RFC] = a, fa
    st[_RD] = st[_RE] = b - a
    st[_RTOL] = 1e-15 * max(1.0, abs(a))
    return _brent(st)


@njit(cache=True, nogil=True)
def root_next(st: np.ndarray, fx: float) -> tuple[float, bool]:
    """Continue the search with f at the x last returned."""
    st[_RCOUNT] += 1
    if st[_RMODE] == 1.0:
        mid = 0.5 * (st[_RA] + st[_RB])
        if (fx > 0) == (st[_RPOS] == 1.0):
            st[_RA] = mid
        else:
            st[_RB] = mid
        mid = 0.5 * (st[_RA] + st[_RB])
        return mid, mid == st[_RA] or mid == st[_RB] or st[_RCOUNT] >= MAX_ROOT_ITERATIONS
    st[_RFB] = fx
    if st[_RCOUNT] >= MAX_ROOT_ITERATIONS:
        return st[_RB], True
    return _brent(st)


@njit(cache=True, nogil=True)
def _brent(st: np.ndarray) -> tuple[float, bool]:
    """One pass of zeroin's loop from the state, up to the next evaluation."""
    a, b, c, fa, fb, fc, d, e = st[_RA], st[_RB], st[_RC], st[_RFA], st[_RFB], st[_RFC], st[_RD], st[_RE]
    if (fb > 0) == (fc > 0):
        c, fc = a, fa
        d = e = b - a
    if abs(fc) < abs(fb):
        a, b, c = b, c, b
        fa, fb, fc = fb, fc, fb
    tol = 2.0 * 2.220446049250313e-16 * abs(b) + 0.5 * st[_RTOL]
    m = 0.5 * (c - b)
    if abs(m) <= tol or fb == 0.0:
        return b, True
    if abs(e) >= tol and abs(fa) > abs(fb):
        s = fb / fa
        if a == c:
            p, q = 2.0 * m * s, 1.0 - s
        else:
            q, r = fa / fc, fb / fc
            p = s * (2.0 * m * q * (q - r) - (b - a) * (r - 1.0))
            q = (q - 1.0) * (r - 1.0) * (s - 1.0)
        if p > 0:
            q = -q
        else:
            p = -p
        if 2.0 * p < min(3.0 * m * q - abs(tol * q), abs(e * q)):
            e, d = d, p / q
        else:
            d = e = m
    else:
        d = e = m
    a, fa = b, fb
    b += d if abs(d) > tol else (tol if m > 0 else -tol)
    st[_RA], st[_RB], st[_RC], st[_RFA], st[_RFB], st[_RFC], st[_RD], st[_RE] = a, b, c, fa, fb, fc, d, e
    return b, False


@njit(cache=True, nogil=True)
def _condition(geo: tuple, mp: np.ndarray, k: int, which: int, x: float) -> float:
    arrive, leave, _ = conditions(geo, mp, k, x)
    return arrive if which == 0 else leave


@njit(cache=True, nogil=True)
def candidates(geo: tuple, mp: np.ndarray, closed: bool) -> tuple[np.ndarray, np.ndarray]:
    """(u, b) where b* may touch L (a superset: see continuous.py), unsorted, possibly repeated; at a
    break b is the lower of L's one-sided values (a jump of L: a driving arc arrives at, or a braking
    arc leaves, the lower side)."""
    breaks = geo[1]
    n = breaks.shape[0] - 1
    out_u = np.empty(64)
    out_b = np.empty(64)
    count = 0
    tol = 1e-9
    arrive = np.empty(SAMPLES_PER_PIECE + 1)
    leave = np.empty(SAMPLES_PER_PIECE + 1)
    big = np.empty(SAMPLES_PER_PIECE + 1)
    grid = np.empty(SAMPLES_PER_PIECE + 1)
    st = np.empty(ROOT_STATE)
    found_u = np.empty(2 * SAMPLES_PER_PIECE + 1)  # one piece's candidates
    found_b = np.empty(2 * SAMPLES_PER_PIECE + 1)
    for k in range(n):
        lo, hi = breaks[k], breaks[k + 1]
        for i in range(SAMPLES_PER_PIECE + 1):
            grid[i] = lo + (hi - lo) * i / SAMPLES_PER_PIECE
            arrive[i], leave[i], big[i] = conditions(geo, mp, k, grid[i])
        found = 0
        prev = k - 1 if k > 0 else (n - 1 if closed else -1)
        if prev < 0:
            if leave[0] >= -tol:
                found_u[found], found_b[found] = lo, big[0]
                found += 1
        else:
            arrive_left, _, left_l = conditions(geo, mp, prev, breaks[prev + 1])
            b_here = min(left_l, big[0])
            ok_in = left_l > b_here * (1 + 1e-12) or arrive_left >= -tol
            ok_out = big[0] > b_here * (1 + 1e-12) or leave[0] >= -tol
            if ok_in and ok_out and math.isfinite(b_here):
                found_u[found], found_b[found] = lo, b_here
                found += 1
        for which in range(2):
            vals = arrive if which == 0 else leave
            for i in range(SAMPLES_PER_PIECE):
                if np.sign(vals[i]) != np.sign(vals[i + 1]):
                    x, done = root_start(st, grid[i], grid[i + 1], vals[i], vals[i + 1])
                    while not done:
                        x, done = root_next(st, _condition(geo, mp, k, which, x))
                    # both conditions at the root or arbitrarily close to it: without drag D = B = 0
                    # and both are ±L'/|L'|, so at a smooth minimum of L one of them is -1 at any
                    # root short of L' = 0 exactly; each is read just left and right as well
                    amax = cmax = -np.inf
                    b_root = np.nan
                    for j in range(3):
                        at = x + (j - 1) * NEAR_ROOT * (hi - lo)
                        at = min(hi, max(lo, at))
                        a_j, c_j, l_j = conditions(geo, mp, k, at)
                        amax, cmax = max(amax, a_j), max(cmax, c_j)
                        if j == 1:
                            b_root = l_j
                    if amax >= -1e-6 and cmax >= -1e-6 and math.isfinite(b_root):
                        found_u[found], found_b[found] = x, b_root
                        found += 1
        if count + found + 1 > out_u.shape[0]:
            grow = max(2 * out_u.shape[0], count + found + 1)
            nu, nb = np.empty(grow), np.empty(grow)
            nu[:count], nb[:count] = out_u[:count], out_b[:count]
            out_u, out_b = nu, nb
        out_u[count:count + found] = found_u[:found]
        out_b[count:count + found] = found_b[:found]
        count += found
    if not closed:
        _, _, big_end = conditions(geo, mp, n - 1, breaks[n])
        if count + 1 > out_u.shape[0]:
            nu, nb = np.empty(count + 1), np.empty(count + 1)
            nu[:count], nb[:count] = out_u[:count], out_b[:count]
            out_u, out_b = nu, nb
        out_u[count], out_b[count] = breaks[n], big_end
        count += 1
    return out_u[:count].copy(), out_b[:count].copy()


# --- arcs ------------------------------------------------------------------------------------------
@njit(cache=True, nogil=True, inline="always")
def _rhs(geo: tuple, mp: np.ndarray, k: int, direction: int, u: float, b: float) -> float:
    sigma, kap, _ = geometry(geo, k, u)
    d, br = slopes(mp, kap, b)
    return (d if direction > 0 else br) * sigma


@njit(cache=True, nogil=True)
def _step(geo: tuple, mp: np.ndarray, k: int, direction: int, t: float, y: float, f: float, h: float,
          rtol: float, atol: float, kk: np.ndarray) -> tuple[float, float, float]:
    """One DOP853 step of size h (signed) from (t, y) with y' = f: (y_new, f_new, error norm); the
    stages stay in kk[:13]."""
    kk[0] = f
    for s in range(1, 12):
        dy = 0.0
        for j in range(s):
            dy += _A[s, j] * kk[j]
        kk[s] = _rhs(geo, mp, k, direction, t + _C[s] * h, y + h * dy)
    acc = 0.0
    for j in range(12):
        acc += _B[j] * kk[j]
    y_new = y + h * acc
    f_new = _rhs(geo, mp, k, direction, t + h, y_new)
    kk[12] = f_new
    e5 = e3 = 0.0
    for j in range(13):
        e5 += _E5[j] * kk[j]
        e3 += _E3[j] * kk[j]
    scale = atol + max(abs(y), abs(y_new)) * rtol
    e5, e3 = e5 / scale, e3 / scale
    if e5 == 0.0 and e3 == 0.0:
        return y_new, f_new, 0.0
    return y_new, f_new, abs(h) * e5 * e5 / math.sqrt(e5 * e5 + 0.01 * e3 * e3)


@njit(cache=True, nogil=True)
def _dense(geo: tuple, mp: np.ndarray, k: int, direction: int, t: float, y: float, y_new: float, f: float,
           f_new: float, h: float, kk: np.ndarray, row: np.ndarray) -> None:
    """The step's record: t_old, h, y_old and DOP853's seven dense-output coefficients."""
    for s in range(3):
        dy = 0.0
        for j in range(13 + s):
            dy += _AX[s, j] * kk[j]
        kk[13 + s] = _rhs(geo, mp, k, direction, t + _CX[s] * h, y + h * dy)
    delta = y_new - y
    row[0], row[1], row[2] = t, h, y
    row[3] = delta
    row[4] = h * f - delta
    row[5] = 2.0 * delta - h * (f_new + f)
    for i in range(4):
        acc = 0.0
        for j in range(16):
            acc += _D[i, j] * kk[j]
        row[6 + i] = h * acc


@njit(cache=True, nogil=True, inline="always")
def dense_value(row: np.ndarray, u: float) -> float:
    """b at u from one step record (DOP853's interpolant)."""
    x = (u - row[0]) / row[1]
    y = 0.0
    for i in range(7):
        y += row[9 - i]
        y *= x if i % 2 == 0 else 1.0 - x
    return y + row[2]


@njit(cache=True, nogil=True)
def _push(rec: np.ndarray, ids: np.ndarray, n: int, row: np.ndarray, arc: int, k: int
          ) -> tuple[np.ndarray, np.ndarray, int]:
    if n == rec.shape[0]:
        bigger = np.empty((2 * n + 16, RECORD))
        bigger[:n] = rec[:n]
        more = np.empty((2 * n + 16, 2), dtype=np.int64)
        more[:n] = ids[:n]
        rec, ids = bigger, more
    rec[n, :] = row
    ids[n, 0], ids[n, 1] = arc, k
    return rec, ids, n + 1


@njit(cache=True, nogil=True)
def _margin(geo: tuple, mp: np.ndarray, k: int, row: np.ndarray, x: float) -> float:
    return power_margin(mp, geometry(geo, k, x)[1], dense_value(row, x))


@njit(cache=True, nogil=True)
def _accepted(geo: tuple, mp: np.ndarray, k: int, direction: int, t: float, y: float, f: float, h_abs: float,
              end: float, rtol: float, atol: float, kk: np.ndarray) -> tuple[float, float, float, float, float, bool]:
    """One accepted DOP853 step from (t, y) towards `end`, its size controlled as DOP853's: (t_new,
    y_new, f_new, h, the next step size, ok); not ok when the step falls below 10 ulp of t."""
    min_step = 10.0 * abs(np.nextafter(t, direction * np.inf) - t)
    h_abs = max(h_abs, min_step)
    rejected = False
    while True:
        if h_abs < min_step:
            return t, y, f, 0.0, h_abs, False
        t_new = t + direction * h_abs
        if direction * (t_new - end) > 0:
            t_new = end
        h = t_new - t
        y_new, f_new, err = _step(geo, mp, k, direction, t, y, f, h, rtol, atol, kk)
        if err < 1.0:
            factor = MAX_FACTOR if err == 0.0 else min(MAX_FACTOR, SAFETY * err ** -0.125)
            if rejected:
                factor = min(1.0, factor)
            return t_new, y_new, f_new, h, abs(h) * factor, True
        h_abs = abs(h) * max(MIN_FACTOR, SAFETY * err ** -0.125)
        rejected = True


@njit(cache=True, nogil=True)
def _integrate(geo: tuple, mp: np.ndarray, k: int, direction: int, u: float, b: float, end: float, h_abs: float,
               rtol: float, stop_above: bool, watch: bool, side: bool, rec: np.ndarray, ids: np.ndarray, n: int,
               arc_id: int, kk: np.ndarray, row: np.ndarray
               ) -> tuple[float, float, int, float, bool, np.ndarray, np.ndarray, int]:
    """DOP853 from (u, b) towards `end` on piece k, every accepted step recorded: (where it stopped, b
    there, reason, the next step size, whether it stopped at a power kink, rec, ids, n). With `watch`
    the step where the power margin's sign leaves `side` is cut at the margin's root on its dense
    output and integrated again to the cut (the force has a kink there: without the cut DOP853
    carried 5e-7 of error past it on Monza at rtol 1e-10), and it stops there."""
    atol = rtol * max(b, 1.0)
    t, y = u, b
    f = _rhs(geo, mp, k, direction, t, y)
    st = np.empty(ROOT_STATE)
    while t != end:
        t_new, y_new, f_new, h, h_abs, ok = _accepted(geo, mp, k, direction, t, y, f, h_abs, end, rtol, atol, kk)
        if not ok:
            return t, y, REASON_FAILED, h_abs, False, rec, ids, n
        _dense(geo, mp, k, direction, t, y, y_new, f, f_new, h, kk, row)
        if watch and (power_margin(mp, geometry(geo, k, t_new)[1], y_new) > 0) != side:
            lo, hi = min(t, t_new), max(t, t_new)
            cut, done = root_start(st, lo, hi, _margin(geo, mp, k, row, lo), _margin(geo, mp, k, row, hi))
            while not done:
                cut, done = root_next(st, _margin(geo, mp, k, row, cut))
            # the step's stages straddled the kink: integrate again from its start to the cut
            step = abs(h)
            while t != cut:
                t1, y1, f1, h1, step, ok = _accepted(geo, mp, k, direction, t, y, f, step, cut, rtol, atol, kk)
                if not ok:
                    return t, y, REASON_FAILED, step, False, rec, ids, n
                _dense(geo, mp, k, direction, t, y, y1, f, f1, h1, kk, row)
                rec, ids, n = _push(rec, ids, n, row, arc_id, k)
                t, y, f = t1, y1, f1
            return t, y, REASON_END, step, True, rec, ids, n
        rec, ids, n = _push(rec, ids, n, row, arc_id, k)
        t, y, f = t_new, y_new, f_new
        if stop_above and y > limit_at(geo, mp, k, t)[0] * (1 + STOP_ABOVE):
            return t, y, REASON_LIMIT, h_abs, False, rec, ids, n
        if y <= 0:
            return t, y, REASON_REST, h_abs, False, rec, ids, n
    return t, y, REASON_END, h_abs, False, rec, ids, n


@njit(cache=True, nogil=True)
def arc(geo: tuple, mp: np.ndarray, closed: bool, u0: float, b0: float, direction: int, stop_above: bool,
        rtol: float, rec: np.ndarray, ids: np.ndarray, n: int, arc_id: int, passed: np.ndarray
        ) -> tuple[float, float, bool, np.ndarray, np.ndarray, int]:
    """The maximum-driving (direction +1) or maximum-braking (-1, integrated backward) arc from (u0,
    b0), piece by piece, until it rises above L by STOP_ABOVE (unless not `stop_above`), reaches the
    open path's end, or (closed) has gone once round: (its last u, b there, failed, rec, ids, n).
    `passed[j]` holds the least b at which an arc of this direction went on through break j (the
    wrap of a closed lap is break n either way); an arc that reaches a break at or above it stops
    there: two solutions of one scalar ODE do not cross, so from there on it is nowhere below that
    arc (at 130 750 points the spline's knots near each apex gave clusters of candidates whose long
    arcs ran side by side: 6.1 GB of records). A fresh array of inf for an arc alone."""
    breaks = geo[1]
    n_pieces = breaks.shape[0] - 1
    span = breaks[n_pieces] - breaks[0]
    kk = np.empty(16)
    row = np.empty(RECORD)
    k = piece_of(breaks, u0)
    if direction < 0 and u0 == breaks[k]:  # backward from a piece's start: into the piece before
        if k == 0 and not closed:
            return u0, b0, False, rec, ids, n
        if k > 0:
            k -= 1
        else:
            k, u0 = n_pieces - 1, breaks[n_pieces]
    if direction > 0 and u0 == breaks[k + 1]:  # forward from the path's end
        if not closed:
            return u0, b0, False, rec, ids, n
        k, u0 = 0, breaks[0]
    watch = direction > 0 and math.isfinite(mp[POWER]) and mp[ACCEL_LIMITED] != 0.0
    u, b = u0, b0
    travelled = 0.0
    h_abs = -1.0
    side = False
    while True:
        end = breaks[k + 1] if direction > 0 else breaks[k]
        kinked = False
        while u != end:
            if h_abs < 0:  # the arc's first step
                h_abs = FIRST_STEP * abs(end - u)
            if watch:  # which side of the power kink the arc is on: after a cut, the other one
                side = (not side) if kinked else power_margin(mp, geometry(geo, k, u)[1], b) > 0
            u_new, b, reason, h_abs, kinked, rec, ids, n = _integrate(geo, mp, k, direction, u, b, end, h_abs, rtol,
                                                                      stop_above, watch, side, rec, ids, n, arc_id,
                                                                      kk, row)
            travelled += abs(u_new - u)
            u = u_new
            if reason != REASON_END:
                return u, b, reason == REASON_FAILED, rec, ids, n
        if travelled >= span * (1 - 1e-12):
            return u, b, False, rec, ids, n
        at = k + 1 if direction > 0 else k  # the break it goes on through
        if direction > 0:
            if k + 1 < n_pieces:
                k += 1
            elif closed:
                k, u = 0, breaks[0]
            else:
                return u, b, False, rec, ids, n
        else:
            if k > 0:
                k -= 1
            elif closed:
                k, u = n_pieces - 1, breaks[n_pieces]
            else:
                return u, b, False, rec, ids, n
        if b >= passed[at]:
            return u, b, False, rec, ids, n
        passed[at] = b


@njit(cache=True, nogil=True)
def arcs(geo: tuple, mp: np.ndarray, closed: bool, u0: np.ndarray, b0: np.ndarray, direction: np.ndarray,
         arc_id: np.ndarray, rtol: float) -> tuple[np.ndarray, np.ndarray, int]:
    """The arcs from (u0[i], b0[i]) in direction[i], recorded under arc_id[i], in that order, each
    stopped where an earlier one of its direction went through a break below it (`arc`): (rec, ids,
    failures)."""
    rec = np.empty((max(16, 8 * u0.shape[0]), RECORD))
    ids = np.empty((rec.shape[0], 2), dtype=np.int64)
    n = 0
    failures = 0
    breaks = geo[1]
    forward = np.full(breaks.shape[0], np.inf)
    backward = np.full(breaks.shape[0], np.inf)
    for i in range(u0.shape[0]):
        passed = forward if direction[i] > 0 else backward
        _, _, failed, rec, ids, n = arc(geo, mp, closed, u0[i], b0[i], direction[i], True, rtol, rec, ids, n,
                                        arc_id[i], passed)
        failures += failed
    return rec[:n].copy(), ids[:n].copy(), failures


@njit(cache=True, nogil=True)
def _orbit_excess(geo: tuple, mp: np.ndarray, u0: float, rtol: float, b0: float) -> float:
    rec = np.empty((16, RECORD))
    ids = np.empty((16, 2), dtype=np.int64)
    _, b_end, _, _, _, _ = arc(geo, mp, True, u0, b0, 1, False, rtol, rec, ids, 0, 0, np.full(geo[1].shape[0], np.inf))
    return b_end - b0


@njit(cache=True, nogil=True)
def periodic_orbit(geo: tuple, mp: np.ndarray, rtol: float, arc_id: int) -> tuple[np.ndarray, np.ndarray, int, bool]:
    """Where b* touches L nowhere on a closed lap, b* is a periodic maximum-driving arc: b(u0) the fixed
    point of the one-lap return map (increasing), u0 the break where L is least, by Brent's method on
    P(b) - b, the arcs not stopped above L: (rec, ids, failures, found); not found when P(L(u0)) >= L(u0)."""
    breaks = geo[1]
    best, u0 = np.inf, breaks[0]
    for k in range(breaks.shape[0] - 1):
        value = limit_at(geo, mp, k, breaks[k])[0]
        if value < best:
            best, u0 = value, breaks[k]
    rec = np.empty((16, RECORD))
    ids = np.empty((16, 2), dtype=np.int64)
    top = _orbit_excess(geo, mp, u0, rtol, best) if math.isfinite(best) else 0.0
    if top >= 0:
        return rec[:0], ids[:0], 0, False
    st = np.empty(ROOT_STATE)
    low = 1e-9 * best
    b0, done = root_start(st, low, best, _orbit_excess(geo, mp, u0, rtol, low), top)
    while not done:
        b0, done = root_next(st, _orbit_excess(geo, mp, u0, rtol, b0))
    _, _, failed, rec, ids, n = arc(geo, mp, True, u0, b0, 1, False, rtol, rec, ids, 0, arc_id,
                                    np.full(breaks.shape[0], np.inf))
    return rec[:n].copy(), ids[:n].copy(), int(failed), True


# --- the envelope and its quadrature -----------------------------------------------------------------
@njit(cache=True, nogil=True)
def envelope(geo: tuple, mp: np.ndarray, rec: np.ndarray, ids: np.ndarray, first: np.ndarray, k: int, u: float
             ) -> tuple[float, int]:
    """(b*, which): min(L, every recorded step of piece k covering u) at u, and its member (-1: L,
    else the arc id). The records of piece k are rec[first[k]:first[k + 1]]."""
    best = limit_at(geo, mp, k, u)[0]
    which = -1
    for r in range(first[k], first[k + 1]):
        t0, h = rec[r, 0], rec[r, 1]
        lo, hi = (t0, t0 + h) if h > 0 else (t0 + h, t0)
        if lo <= u <= hi:
            v = dense_value(rec[r], u)
            if v < best:
                best, which = v, ids[r, 0]
    return best, which


@njit(cache=True, nogil=True)
def member(geo: tuple, mp: np.ndarray, rec: np.ndarray, ids: np.ndarray, first: np.ndarray, k: int, u: float,
           which: int) -> float:
    """b of one member of the envelope at u (L for -1; inf where that arc does not cover u)."""
    if which < 0:
        return limit_at(geo, mp, k, u)[0]
    return arcs_min(rec, ids, first, k, u, which)


@njit(cache=True, nogil=True)
def _switch(geo: tuple, mp: np.ndarray, rec: np.ndarray, ids: np.ndarray, first: np.ndarray, k: int, w0: int,
            w1: int, x: float) -> float:
    f0 = member(geo, mp, rec, ids, first, k, x, w0)
    f1 = member(geo, mp, rec, ids, first, k, x, w1)
    if math.isfinite(f0 - f1):
        return f0 - f1
    return 1.0 if f0 > f1 else -1.0


@njit(cache=True, nogil=True)
def _gauss(geo: tuple, mp: np.ndarray, rec: np.ndarray, ids: np.ndarray, first: np.ndarray, k: int, p0: float,
           p1: float, rest_u: float, rest_span: float) -> tuple[float, float]:
    """20-point Gauss–Legendre of σ / √b* over [p0, p1]: (value, least b* seen). With rest_span > 0
    the interval is in τ and u = rest_u + rest_span τ² (du = 2 rest_span τ dτ): a part starting at rest."""
    total = 0.0
    low = np.inf
    for i in range(GL_X.shape[0]):
        x = 0.5 * (p1 - p0) * GL_X[i] + 0.5 * (p0 + p1)
        jac = 1.0
        if rest_span > 0:
            jac = 2.0 * rest_span * x
            x = rest_u + rest_span * x * x
        b, _ = envelope(geo, mp, rec, ids, first, k, x)
        sigma = geometry(geo, k, x)[0]
        low = min(low, b)
        total += GL_W[i] * jac * sigma / math.sqrt(max(b, 0.0)) if b > 0 else np.inf
    return 0.5 * (p1 - p0) * total, low


@njit(cache=True, nogil=True)
def _quadrature(geo: tuple, mp: np.ndarray, rec: np.ndarray, ids: np.ndarray, first: np.ndarray, k: int,
                p0: float, p1: float) -> tuple[float, float]:
    """∫ σ / √b* du over [p0, p1], a part inside one step record of the active arc (or on L): 20-point
    Gauss–Legendre, in τ (u = p0 + (p1 - p0) τ²) where the part starts at rest: (value, least b*).
    Within one DOP853 step b* is its degree-7 dense output, so one rule suffices: halving each part
    until the halves agreed to 1e-15 (what the Python construction needed, whose parts spanned many
    steps) moved no lap by more than 3e-14 of it (Monza, Austin, IMS, a stadium, a start at rest)."""
    rest_u, rest_span = 0.0, 0.0
    b_start = envelope(geo, mp, rec, ids, first, k, p0)[0]
    if b_start <= 1e-12 * max(1.0, envelope(geo, mp, rec, ids, first, k, p1)[0]):
        rest_u, rest_span, p0, p1 = p0, p1 - p0, 0.0, 1.0
    return _gauss(geo, mp, rec, ids, first, k, p0, p1, rest_u, rest_span)


@njit(cache=True, nogil=True)
def lap_time(geo: tuple, mp: np.ndarray, rec: np.ndarray, ids: np.ndarray, first: np.ndarray, k0: int, k1: int
             ) -> tuple[float, float]:
    """(∫ σ / √b* du, least b*) over pieces k0 … k1 - 1: each piece cut at its records' ends (so that
    every part lies inside one step of each arc), each part split where the envelope's member changes
    (Brent on the two members' difference, sampled 9 points apart)."""
    breaks = geo[1]
    total = 0.0
    lowest = np.inf
    grid = np.empty(9)
    which = np.empty(9, dtype=np.int64)
    st = np.empty(ROOT_STATE)
    for k in range(k0, k1):
        lo, hi = breaks[k], breaks[k + 1]
        m = first[k + 1] - first[k]
        cuts = np.empty(2 * m + 2)
        cuts[0], cuts[1] = lo, hi
        c = 2
        for r in range(first[k], first[k + 1]):
            for end in (rec[r, 0], rec[r, 0] + rec[r, 1]):
                if lo < end < hi:
                    cuts[c] = end
                    c += 1
        cuts = np.unique(cuts[:c])
        for j in range(cuts.shape[0] - 1):
            a0, a1 = cuts[j], cuts[j + 1]
            for i in range(9):
                grid[i] = a0 + (a1 - a0) * i / 8.0
                _, which[i] = envelope(geo, mp, rec, ids, first, k, grid[i])
            grid[8] = a1
            start = a0
            for i in range(8):
                if which[i] != which[i + 1]:
                    w0, w1 = which[i], which[i + 1]
                    cut, done = root_start(st, grid[i], grid[i + 1], _switch(geo, mp, rec, ids, first, k, w0, w1, grid[i]),
                                           _switch(geo, mp, rec, ids, first, k, w0, w1, grid[i + 1]))
                    while not done:
                        cut, done = root_next(st, _switch(geo, mp, rec, ids, first, k, w0, w1, cut))
                    if cut > start:
                        value, low = _quadrature(geo, mp, rec, ids, first, k, start, cut)
                        total += value
                        lowest = min(lowest, low)
                        start = cut
            if a1 > start:
                value, low = _quadrature(geo, mp, rec, ids, first, k, start, a1)
                total += value
                lowest = min(lowest, low)
    return total, lowest


@njit(cache=True, nogil=True)
def envelope_at(geo: tuple, mp: np.ndarray, rec: np.ndarray, ids: np.ndarray, first: np.ndarray, u: np.ndarray
                ) -> np.ndarray:
    """b* at every u (each in the piece that holds it)."""
    out = np.empty(u.shape[0])
    for i in range(u.shape[0]):
        out[i] = envelope(geo, mp, rec, ids, first, piece_of(geo[1], u[i]), u[i])[0]
    return out


@njit(cache=True, nogil=True)
def touching(geo: tuple, mp: np.ndarray, rec: np.ndarray, ids: np.ndarray, first: np.ndarray, cu: np.ndarray,
             cb: np.ndarray) -> np.ndarray:
    """Which candidates (u, L) the envelope reaches (to 1e-9 relative): at a break the piece before's
    records count as well."""
    out = np.zeros(cu.shape[0], dtype=np.bool_)
    for i in range(cu.shape[0]):
        k = piece_of(geo[1], cu[i])
        b_star = envelope(geo, mp, rec, ids, first, k, cu[i])[0]
        if k > 0:
            b_star = min(b_star, arcs_min(rec, ids, first, k - 1, cu[i], ANY_ARC))
        out[i] = math.isfinite(cb[i]) and b_star >= cb[i] * (1 - 1e-9)
    return out


ANY_ARC = -2


@njit(cache=True, nogil=True)
def arcs_min(rec: np.ndarray, ids: np.ndarray, first: np.ndarray, k: int, u: float, which: int) -> float:
    """The least value at u of arc `which`'s records of piece k (of every arc's with ANY_ARC; inf
    where none covers u)."""
    best = np.inf
    for r in range(first[k], first[k + 1]):
        if which != ANY_ARC and ids[r, 0] != which:
            continue
        t0, h = rec[r, 0], rec[r, 1]
        lo, hi = (t0, t0 + h) if h > 0 else (t0 + h, t0)
        if lo <= u <= hi:
            best = min(best, dense_value(rec[r], u))
    return best


@njit(cache=True, nogil=True)
def piece_lengths(geo: tuple) -> np.ndarray:
    """Arc length [m] of every piece (20-point Gauss–Legendre of σ)."""
    breaks = geo[1]
    out = np.empty(breaks.shape[0] - 1)
    for k in range(out.shape[0]):
        out[k] = partial_length(geo, k, breaks[k], breaks[k + 1])
    return out


@njit(cache=True, nogil=True)
def partial_length(geo: tuple, k: int, a: float, b: float) -> float:
    """Arc length [m] of piece k over [a, b]."""
    total = 0.0
    for i in range(GL_X.shape[0]):
        total += GL_W[i] * geometry(geo, k, 0.5 * (b - a) * GL_X[i] + 0.5 * (a + b))[0]
    return 0.5 * (b - a) * total


@njit(cache=True, nogil=True)
def arc_lengths(geo: tuple, starts: np.ndarray, u: np.ndarray) -> np.ndarray:
    """s [m] at every parameter u: the pieces before it plus its part of its own."""
    out = np.empty(u.shape[0])
    for i in range(u.shape[0]):
        k = piece_of(geo[1], u[i])
        out[i] = starts[k] + partial_length(geo, k, geo[1][k], u[i])
    return out
