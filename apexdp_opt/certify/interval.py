"""Outward-rounded interval arithmetic on numpy arrays, and the compiled interval mat-vec.

Every elementary operation is done in float64 and widened outward by one ulp (`np.nextafter`; in
compiled code and `up` / `down` the same step read off the float's bits, equal on every float),
which contains the exact result of a round-to-nearest operation, subnormals included; where
TwoSum or a power-of-two coefficient shows an operation exact, it is not widened. The mat-vec's
rows are compensated sums of exact products (TwoProduct, Sum2: Ogita, Rump and Oishi, "Accurate sum
and dot product", SIAM J. Sci. Comput. 26, 2005) with their error bound; long sums `math.fsum`
(correctly rounded) and one more ulp.
"""
from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
import scipy.sparse as sp
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

UNIT_ROUNDOFF = 2.0 ** -53


def _bit_cast(to: Any, result: Any, argument: Any) -> Any:
    """A compiled-only function reinterpreting its argument's 64 bits as `result` (no arithmetic)."""
    def typing(typingctx: Any, x: Any) -> Any:
        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            return builder.bitcast(args[0], to)
        return result(argument), codegen
    return intrinsic(typing)


_bits: Any = _bit_cast(ir.IntType(64), types.int64, types.float64)  # a float64's IEEE 754 bits as an int64
_float: Any = _bit_cast(ir.DoubleType(), types.float64, types.int64)  # and back


@numba.njit(cache=True, inline="always")
def next_up(x: float) -> float:
    """np.nextafter(x, inf), by the bits (libm's nextafter is a call: 3 per nonzero made the
    interval mat-vec 12 times a float one). Equal to numpy's on every class of float (tested)."""
    if x != x or x == np.inf:
        return x
    if x == 0.0:
        return 5e-324
    i = _bits(x)
    return _float(i + 1 if x > 0 else i - 1)


@numba.njit(cache=True, inline="always")
def next_down(x: float) -> float:
    """np.nextafter(x, -inf)."""
    return -next_up(-x)


# The elementwise operations on arrays: one compiled loop per arity, the operation picked by a code
# (numba.vectorize's ufuncs, eight of them, rebuilt their wrappers on every import: 0.53 s of each
# certify or verify command, measured), inputs broadcast as numpy broadcasts them.
_DOWN, _UP = 0, 1  # _map1
_SUM_DOWN, _SUM_UP = 0, 1  # _map2
_MUL_LO, _MUL_HI, _DIV_LO, _DIV_HI = 0, 1, 2, 3  # _map4


@numba.njit(cache=True, inline="always")
def _at(v: np.ndarray, i: int) -> float:
    """v[i], or its only entry (a broadcast scalar)."""
    return v[i] if len(v) > 1 else v[0]


@numba.njit(cache=True, error_model="numpy")
def _map1(op: int, x: np.ndarray, out: np.ndarray) -> None:
    for i in range(len(out)):
        out[i] = next_down(x[i]) if op == _DOWN else next_up(x[i])


def _elementwise(kernel: Any, op: int, *args: np.ndarray | float) -> Any:
    """kernel(op, *args, out) over the broadcast of args (float64); a float for scalar inputs."""
    arrays = [np.asarray(a, dtype=float) for a in args]
    shape = np.broadcast_shapes(*(a.shape for a in arrays))
    flat = [a.reshape(-1) if a.size == 1 or a.shape == shape else np.broadcast_to(a, shape).reshape(-1)
            for a in arrays]
    out = np.empty(shape)
    kernel(op, *flat, out.reshape(-1))
    return out[()] if shape == () else out


def down(x: np.ndarray | float) -> np.ndarray:
    """np.nextafter(x, -inf), elementwise (a NaN stays NaN)."""
    return _elementwise(_map1, _DOWN, x)


def up(x: np.ndarray | float) -> np.ndarray:
    """np.nextafter(x, inf), elementwise (see `down`)."""
    return _elementwise(_map1, _UP, x)


@numba.njit(cache=True, inline="always")
def _sum_error(a: float, b: float) -> tuple[float, float]:
    """(fl(a + b), its rounding error by Knuth's TwoSum: error-free in round to nearest; 0 where the
    sum is not finite)."""
    s = a + b
    bb = s - a
    err = (a - (s - bb)) + (b - bb)
    return s, err if math.isfinite(s) else 0.0


@numba.njit(cache=True, inline="always")
def _add_down(a: float, b: float) -> float:
    """The lower end of an interval around the exact a + b: fl(a + b), one ulp down where TwoSum
    shows the rounding went up, none where it is exact."""
    s, err = _sum_error(a, b)
    return next_down(s) if err < 0 else s


@numba.njit(cache=True, inline="always")
def _add_up(a: float, b: float) -> float:
    """The upper end (see _add_down)."""
    s, err = _sum_error(a, b)
    return next_up(s) if err > 0 else s


@numba.njit(cache=True, error_model="numpy")
def _map2(op: int, a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    for i in range(len(out)):
        out[i] = _add_down(_at(a, i), _at(b, i)) if op == _SUM_DOWN else _add_up(_at(a, i), _at(b, i))


@dataclass(frozen=True)
class Iv:
    """Interval arrays [lo, hi] (elementwise lo <= exact <= hi)."""

    lo: np.ndarray
    hi: np.ndarray

    @staticmethod
    def point(x: np.ndarray | float) -> Iv:
        x = np.asarray(x, dtype=float)
        return Iv(x, x)

    def __add__(self, o: Iv) -> Iv:
        """Outward rounded (a NaN or an overflow stays in the interval, as in every operation here)."""
        return Iv(_elementwise(_map2, _SUM_DOWN, self.lo, o.lo), _elementwise(_map2, _SUM_UP, self.hi, o.hi))

    def __sub__(self, o: Iv) -> Iv:
        return Iv(_elementwise(_map2, _SUM_DOWN, self.lo, -o.hi), _elementwise(_map2, _SUM_UP, self.hi, -o.lo))

    def __mul__(self, o: Iv) -> Iv:
        """The four products' range, widened by an ulp unless the product is exact (points, a power of
        two); at least 0 for nonnegative factors (widening or underflow never takes it below); inf·0 is
        NaN, and stays in the interval."""
        return Iv(_elementwise(_map4, _MUL_LO, self.lo, self.hi, o.lo, o.hi),
                  _elementwise(_map4, _MUL_HI, self.lo, self.hi, o.lo, o.hi))

    def divide_positive(self, o: Iv) -> Iv:
        """self / o for o > 0 elementwise (the caller checks o.lo > 0)."""
        return Iv(_elementwise(_map4, _DIV_LO, self.lo, self.hi, o.lo, o.hi),
                  _elementwise(_map4, _DIV_HI, self.lo, self.hi, o.lo, o.hi))

    def sqrt(self) -> Iv:
        """sqrt of a nonnegative interval (lo clamped at 0; sqrt(0) = 0 exactly)."""
        lo, hi = np.maximum(self.lo, 0.0), np.maximum(self.hi, 0.0)
        return Iv(np.where(lo == 0, 0.0, np.maximum(0.0, down(np.sqrt(lo)))), np.where(hi == 0, 0.0, up(np.sqrt(hi))))

    def __getitem__(self, idx: Any) -> Iv:
        return Iv(self.lo[idx], self.hi[idx])


def outside_soc(lo3: np.ndarray, hi3: np.ndarray) -> np.ndarray:
    """Per row of interval triples (lo3, hi3, shape (k, 3)): True unless every point of the box
    provably lies in the second-order cone x0 >= ||(x1, x2)|| (rounding on the safe side): head =
    [max(lo0, 0), hi0], tail_c the box's range of |x_c|, outside when lo0 < 0 or head² < tail_1² +
    tail_2² is possible, each product and sum outward rounded as `Iv` rounds them (a NaN: outside).
    Compiled (one pass; in numpy intervals 107 ms for 4·10^6 cones, measured)."""
    out = np.empty(lo3.shape[0], dtype=np.bool_)
    with np.errstate(invalid="ignore"):  # the compiled comparisons flag a NaN as invalid; not an error here
        _outside_soc(np.ascontiguousarray(lo3, dtype=float), np.ascontiguousarray(hi3, dtype=float), out)
    return out


@numba.njit(cache=True)
def _outside_soc(lo3: np.ndarray, hi3: np.ndarray, out: np.ndarray) -> None:
    for k in range(lo3.shape[0]):
        l0, h0 = lo3[k, 0], hi3[k, 0]
        if not (l0 == l0 and h0 == h0):
            out[k] = True
            continue
        head = max(l0, 0.0)
        hsq = _times_lo(head, h0, head, h0)  # (Iv([head, h0]) * Iv([head, h0])).lo
        need = 0.0
        bad = False
        for c in (1, 2):
            a, b = lo3[k, c], hi3[k, c]
            if not (a == a and b == b):
                bad = True
            t_lo = min(abs(a), abs(b)) if a * b > 0 else 0.0
            t_hi = max(abs(a), abs(b))
            sq = _times_hi(t_lo, t_hi, t_lo, t_hi)  # (tail_c * tail_c).hi
            need = sq if c == 1 else _add_up(need, sq)
        out[k] = bad or l0 < 0 or not hsq >= need  # a NaN (0·inf in a product) is outside


def _gamma(k: int) -> float:
    """γ_k = k u / (1 - k u): the relative error bound of a k-term float sum or dot product."""
    return k * UNIT_ROUNDOFF / (1 - k * UNIT_ROUNDOFF)


@numba.njit(cache=True, inline="always")
def _power_of_two(v: float) -> bool:
    """v is ±2^k (subnormal powers included; not 0, inf or NaN): frexp(v)[0] is ±0.5, read off
    the bits (frexp is a libm call)."""
    bits = _bits(v)
    exponent, mantissa = (bits >> 52) & 0x7FF, bits & 0xFFFFFFFFFFFFF
    if exponent == 0x7FF:
        return False
    return mantissa == 0 if exponent else mantissa != 0 and mantissa & (mantissa - 1) == 0


@numba.njit(cache=True, inline="always")
def _exact_term(v: float, x: float) -> bool:
    """v·x is exact: a factor is 0, or v is ±2^k and the product stays normal."""
    if v == 0.0 or x == 0.0:
        return True
    prod = abs(v * x)
    return _power_of_two(v) and 2.2250738585072014e-308 <= prod < np.inf


@numba.njit(cache=True, inline="always")
def _range4(a: float, b: float, c: float, d: float) -> tuple[float, float]:
    """(min, max) of four floats, NaN if one is (as numpy's min and max over them)."""
    if a != a or b != b or c != c or d != d:
        return np.nan, np.nan
    return min(min(a, b), min(c, d)), max(max(a, b), max(c, d))


@numba.njit(cache=True, inline="always")
def _product_exact(alo: float, ahi: float, blo: float, bhi: float) -> bool:
    return alo == ahi and blo == bhi and (_exact_term(alo, blo) or _exact_term(blo, alo))


@numba.njit(cache=True, inline="always")
def _times_lo(alo: float, ahi: float, blo: float, bhi: float) -> float:
    """The lower end of [alo, ahi]·[blo, bhi] (Iv.__mul__)."""
    lo = _range4(alo * blo, alo * bhi, ahi * blo, ahi * bhi)[0]
    if not _product_exact(alo, ahi, blo, bhi):
        lo = next_down(lo)
    if lo != lo:
        return lo
    return max(lo, 0.0) if alo >= 0 and blo >= 0 else lo


@numba.njit(cache=True, inline="always")
def _times_hi(alo: float, ahi: float, blo: float, bhi: float) -> float:
    """The upper end of [alo, ahi]·[blo, bhi] (Iv.__mul__)."""
    hi = _range4(alo * blo, alo * bhi, ahi * blo, ahi * bhi)[1]
    return hi if _product_exact(alo, ahi, blo, bhi) else next_up(hi)


@numba.njit(cache=True, inline="always")
def _quotient(alo: float, ahi: float, blo: float, bhi: float, upper: bool) -> float:
    """An end of [alo, ahi] / [blo, bhi], blo > 0: the lower one, or with `upper` the upper one."""
    lo, hi = _range4(alo / blo, alo / bhi, ahi / blo, ahi / bhi)
    return next_up(hi) if upper else next_down(lo)


@numba.njit(cache=True, error_model="numpy")
def _map4(op: int, alo: np.ndarray, ahi: np.ndarray, blo: np.ndarray, bhi: np.ndarray, out: np.ndarray) -> None:
    for i in range(len(out)):
        a, b, c, d = _at(alo, i), _at(ahi, i), _at(blo, i), _at(bhi, i)
        if op == _MUL_LO:
            out[i] = _times_lo(a, b, c, d)
        elif op == _MUL_HI:
            out[i] = _times_hi(a, b, c, d)
        else:
            out[i] = _quotient(a, b, c, d, op == _DIV_HI)


# Dekker's TwoProduct with Veltkamp's splitting is error-free in round to nearest while neither the
# split overflows nor the error term leaves the normal range: both factors within [2^-400, 2^400]
# (outside it a product is rounded outward as an interval's end is)
_SPLIT = 134217729.0  # 2^27 + 1
_TINY, _HUGE = 2.0 ** -400, 2.0 ** 400


@numba.njit(cache=True, inline="always")
def _product_error(a: float, b: float) -> tuple[float, float]:
    """(fl(a b), the exact error a b - fl(a b)): Dekker's TwoProduct (no FMA: numba does not
    contract without fastmath), for |a|, |b| in [_TINY, _HUGE]."""
    p = a * b
    c = _SPLIT * a
    ah = c - (c - a)
    al = a - ah
    c = _SPLIT * b
    bh = c - (c - b)
    bl = b - bh
    return p, ((ah * bh - p) + ah * bl + al * bh) + al * bl


@numba.njit(cache=True, inline="always")
def _accumulate(s: float, c: float, tmag: float, v: float) -> tuple[float, float, float]:
    """One step of Sum2: s + v by TwoSum, its error added to c and its magnitude to tmag."""
    s, t = _sum_error(s, v)
    return s, c + t, tmag + abs(t)


@numba.njit(cache=True, inline="always")
def _enclosed(s: float, c: float, tmag: float, gamma: float, upper: bool) -> float:
    """An end of an interval around s + T, T the exact sum of the TwoSum errors whose float sum is c
    and whose magnitudes sum to tmag: s itself when every step was exact (tmag = 0), else
    fl(s + c) widened by 2 (u |fl(s + c)| + γ tmag) (the rounding of c's sum, of s + c and of that
    bound; the smallest subnormal for underflow) and one ulp. A sum that is not finite (overflow, or
    an infinite or NaN term) encloses nothing: -inf or inf, never a NaN that a test `< 0` lets by."""
    r = s + c
    if not math.isfinite(r):
        return math.inf if upper else -math.inf
    if tmag == 0.0:
        return s
    err = next_up(2.0 * (UNIT_ROUNDOFF * abs(r) + gamma * tmag) + 5e-324)
    return next_up(r + err) if upper else next_down(r - err)


@numba.njit(cache=True, nogil=True)
def _matvec_into(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray, xl: np.ndarray, xh: np.ndarray,
                 gamma: float, lo: np.ndarray, hi: np.ndarray, h: np.ndarray, row_lo: int, row_hi: int) -> None:
    """lo, hi <- A x (h empty) or h - A x (h given, one entry per row), rows row_lo..row_hi-1.

    Each row is summed as compensated sums (Ogita, Rump and Oishi's Sum2): its point terms v·x as
    the exact pairs TwoProduct gives, in one sum that both ends share, and its interval terms (or
    point terms out of TwoProduct's range) by their outward-rounded ends, in one sum per end. So a
    row whose terms cancel, such as a tight power row b_j - b_i + ... at 10^6 points, is enclosed
    to about an ulp of its value, not of its terms. `gamma` is γ of the longest row's summand count
    (two per term)."""
    slack = len(h) > 0
    for row in range(row_lo, row_hi):
        # (sum, its TwoSum errors' float sum, their magnitudes, all exact) of the point terms, the
        # lower and the upper ends of the interval terms
        sp, cp, tp = 0.0, 0.0, 0.0
        sl, cl, tl = 0.0, 0.0, 0.0
        sh, ch, th = 0.0, 0.0, 0.0
        for k in range(indptr[row], indptr[row + 1]):
            v, a, b = data[k], xl[indices[k]], xh[indices[k]]
            if a == b and _TINY <= abs(v) <= _HUGE and _TINY <= abs(a) <= _HUGE:
                p, e = _product_error(v, a)
                sp, cp, tp = _accumulate(sp, cp, tp, p)
                sp, cp, tp = _accumulate(sp, cp, tp, e)  # (e = 0 adds nothing, exactly)
                continue
            pl, ph = (v * a, v * b) if v >= 0 else (v * b, v * a)
            if not (a == b and _exact_term(v, a)):
                pl, ph = next_down(pl), next_up(ph)
            sl, cl, tl = _accumulate(sl, cl, tl, pl)
            sh, ch, th = _accumulate(sh, ch, th, ph)
        s, t = _sum_error(sp, sl)  # the lower end: the point terms' sum and the lower ends'
        low = _enclosed(s, cp + cl + t, tp + tl + abs(t), gamma, False)
        s, t = _sum_error(sp, sh)
        high = _enclosed(s, cp + ch + t, tp + th + abs(t), gamma, True)
        if slack:
            lo[row], hi[row] = _add_down(h[row], -high), _add_up(h[row], -low)  # h - A x, outward
        else:
            lo[row], hi[row] = low, high


def slack(a: sp.csr_matrix, h: np.ndarray, x: Iv, rows: slice | None = None) -> Iv:
    """h - A x for interval x, outward rounded (see `matvec`); only `rows` (a slice, step 1) when given."""
    return _matvec(a, x, np.ascontiguousarray(h, dtype=float), rows)


def matvec(a: sp.csr_matrix, x: Iv) -> Iv:
    """A x for interval x, outward rounded: per nonzero the exact product of a point term
    (TwoProduct) or an interval product's outward ends (exact where a factor is 0 or the
    coefficient a power of two), per row their compensated sum (Sum2) widened by its error bound,
    not at all where every step was exact (_matvec_into). Compiled: one pass over A."""
    return _matvec(a, x, np.empty(0))


# From this many rows the mat-vec's rows run in numba's thread count of ranges (every row on its own:
# the results do not depend on the split). Monza §7 at 10^6 points, A's 27M nonzeros: 370 -> 200 ms
# on two threads (measured 2026-12-18).
PARALLEL_ROWS = 200_000
_POOLS: dict[int, ThreadPoolExecutor] = {}


def _matvec(a: sp.csr_matrix, x: Iv, h: np.ndarray, rows: slice | None = None) -> Iv:
    """Rows `rows` (all when None) of A x, or of h - A x with h (over all of A's rows) given."""
    k = int(np.max(np.diff(a.indptr), initial=1))
    first, stop = (0, a.shape[0]) if rows is None else (rows.start, rows.stop)
    n = stop - first
    lo, hi = np.empty(n), np.empty(n)
    # the row range as a view of A's rows (indptr sliced: indices and data stay shared)
    args = (a.indptr[first:stop + 1], a.indices, a.data, np.ascontiguousarray(x.lo, dtype=float),
            np.ascontiguousarray(x.hi, dtype=float), _gamma(2 * k), lo, hi, h[first:stop] if len(h) else h)
    threads = numba.get_num_threads() if n >= PARALLEL_ROWS else 1
    cuts = np.linspace(0, n, threads + 1).astype(np.int64)
    if threads == 1:
        _matvec_into(*args, 0, n)
    else:
        if threads not in _POOLS:
            _POOLS[threads] = ThreadPoolExecutor(max_workers=threads, thread_name_prefix="apexdp-interval")
        list(_POOLS[threads].map(lambda t: _matvec_into(*args, int(cuts[t]), int(cuts[t + 1])), range(threads)))
    return Iv(lo, hi)


PARTIALS = 128  # Shewchuk's partials are non-overlapping: at most ~41 for float64's exponent range


@numba.njit(cache=True)
def _exact_sum(x: np.ndarray) -> tuple[float, bool]:
    """CPython's math.fsum (Shewchuk's partials, then the half-even correction across partials;
    Modules/mathmodule.c), compiled: the same correctly rounded sum, bit for bit (tested). False
    (and 0.0) for what math.fsum treats specially (a non-finite summand or sum, intermediate
    overflow) or more partials than PARTIALS: the caller then asks math.fsum itself."""
    p = np.empty(PARTIALS)
    n = 0
    for k in range(len(x)):
        v = x[k]
        if not math.isfinite(v):
            return 0.0, False
        i = 0
        for j in range(n):
            y = p[j]
            if abs(v) < abs(y):
                v, y = y, v
            hi = v + y
            lo = y - (hi - v)
            if lo != 0.0:
                p[i] = lo
                i += 1
            v = hi
        n = i
        if v != 0.0:
            if not math.isfinite(v) or n == PARTIALS:
                return 0.0, False
            p[n] = v
            n += 1
    hi = 0.0
    lo = 0.0
    if n > 0:
        n -= 1
        hi = p[n]
        while n > 0:  # from the top, until a sum is inexact
            v = hi
            n -= 1
            y = p[n]
            hi = v + y
            lo = y - (hi - v)
            if lo != 0.0:
                break
        if n > 0 and ((lo < 0.0 and p[n - 1] < 0.0) or (lo > 0.0 and p[n - 1] > 0.0)):
            y = lo * 2.0  # half-even rounding across partials
            v = hi + y
            if y == v - hi:
                hi = v
    return hi, True


def _fsum(x: np.ndarray) -> float:
    """math.fsum (correctly rounded), compiled (_exact_sum: 1.8·10^7 entries 0.37 s, where math.fsum
    over the array's buffer took 0.91 s, measured side by side), math.fsum itself for what
    _exact_sum declines."""
    arr = np.ascontiguousarray(x, dtype=float).ravel()
    value, ok = _exact_sum(arr)
    return value if ok else math.fsum(arr.data)


def fsum_down(x: np.ndarray) -> float:
    return float(down(_fsum(x)))


def fsum_up(x: np.ndarray) -> float:
    return float(up(_fsum(x)))
