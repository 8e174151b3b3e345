"""Certificates (MODEL.md §8): a proven interval around the optimum of one discrete problem, and a
checker that re-verifies it from the inputs. Imports no solver.

The problem certified is the exact §5/§7 problem whose coefficients are the float64 numbers of the
conic build (formulations/conic.py) at the certificate's speed unit: its rows with r = sqrt(b) and
t_k = (h_k/2)² / (r_i + r_j) exactly (h_k = 2 sqrt(2 d_k / unit) as the build rounds it), the power
row on that exact t. Its convex relaxation is the conic problem itself.

- Lower side of P_time (upper side of P_max): weak duality with any y in K*, over a box that holds
  at an optimum: `qᵀx* ≥ -hᵀy + Σ_j min(r_j lo_j, r_j hi_j)`, r = q + Aᵀy.
- Upper side of P_time (lower side of P_max): a profile that meets every exact row, checked in
  interval arithmetic.

Rounding: every elementary operation is done in float64 and widened outward by one ulp
(`np.nextafter`), which contains the exact result of a round-to-nearest operation, subnormals
included; sums of many terms use the γ_n bound of Higham (Accuracy and Stability, §3.1) or
`math.fsum` (correctly rounded) and one more ulp. Measured against exact rational arithmetic in
tests/test_certify.py.
"""
from __future__ import annotations

import gzip
import hashlib
import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numba
import numpy as np
import scipy.sparse as sp

from .errors import ApexError
from .formulations.conic import ConicProblem, build
from .model import CarConfig, Kind, SpeedOptions, SpeedProblem, Track, build_problem, json_safe

FORMAT = "apexdp-certificate/1"
# A certificate proves an optimum when its interval is this narrow (relative): `certified`.
CERTIFY_WIDTH = 1e-7
UNIT_ROUNDOFF = 2.0 ** -53
# The feasible side shrinks a candidate profile by these factors until every row holds with its
# rounding on the safe side: uniform scaling b -> (1 - eps) b keeps every §7 row (MODEL.md §8;
# the ellipse share, the drag and the power rows all scale at least as fast as b), and makes tight
# rows strictly slack. A DP profile on Monza at 10^5 points needs 1e-12 (braking rows whose rhs is
# 5000x below b); the lap time moves by eps/2.
SHRINK = (1e-12, 1e-10, 1e-8)
# Blocks that define r and t rather than constrain the exact problem (r = sqrt b, t = the exact time).
DEFINITIONAL = ("sqrt", "time")


class CertificateError(ApexError):
    """A certificate file that cannot be read or does not describe a problem."""


# --- outward-rounded interval arithmetic on numpy arrays ---------------------------------------
def _dn(x: np.ndarray | float) -> np.ndarray:
    return np.nextafter(x, -np.inf)


def _up(x: np.ndarray | float) -> np.ndarray:
    return np.nextafter(x, np.inf)


def _two_sum(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lo, hi) around the exact a + b: fl(a + b) and, by Knuth's TwoSum (error-free in round to
    nearest), one ulp on the side where the rounding error lies; no widening where it is exact."""
    with np.errstate(invalid="ignore", over="ignore"):
        s = a + b
        bb = s - a
        err = (a - (s - bb)) + (b - bb)
    err = np.where(np.isfinite(s), err, 0.0)
    return np.where(err < 0, _dn(s), s), np.where(err > 0, _up(s), s), s


def _exact_product(v: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Where v·x is exact: a factor is 0, or v is ±2^k and the product stays normal."""
    mant = np.frexp(v)[0]
    with np.errstate(over="ignore", under="ignore"):
        prod = np.abs(v * x)
    normal = (prod >= np.finfo(float).tiny) & np.isfinite(prod)
    return (v == 0) | (x == 0) | ((np.abs(mant) == 0.5) & normal)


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
        return Iv(_two_sum(self.lo, o.lo)[0], _two_sum(self.hi, o.hi)[1])

    def __sub__(self, o: Iv) -> Iv:
        return Iv(_two_sum(self.lo, -o.hi)[0], _two_sum(self.hi, -o.lo)[1])

    def __mul__(self, o: Iv) -> Iv:
        with np.errstate(invalid="ignore"):
            c = np.stack([self.lo * o.lo, self.lo * o.hi, self.hi * o.lo, self.hi * o.hi])
        lo, hi = c.min(axis=0), c.max(axis=0)
        exact = (self.lo == self.hi) & (o.lo == o.hi) & (_exact_product(self.lo, o.lo) | _exact_product(o.lo, self.lo))
        return Iv(np.where(exact, lo, _dn(lo)), np.where(exact, hi, _up(hi)))

    def divide_positive(self, o: Iv) -> Iv:
        """self / o for o > 0 elementwise (the caller checks o.lo > 0)."""
        c = np.stack([self.lo / o.lo, self.lo / o.hi, self.hi / o.lo, self.hi / o.hi])
        return Iv(_dn(c.min(axis=0)), _up(c.max(axis=0)))

    def sqrt(self) -> Iv:
        """sqrt of a nonnegative interval (lo clamped at 0; sqrt(0) = 0 exactly)."""
        lo, hi = np.maximum(self.lo, 0.0), np.maximum(self.hi, 0.0)
        return Iv(np.where(lo == 0, 0.0, np.maximum(0.0, _dn(np.sqrt(lo)))), np.where(hi == 0, 0.0, _up(np.sqrt(hi))))

    def __getitem__(self, idx: Any) -> Iv:
        return Iv(self.lo[idx], self.hi[idx])


def _gamma(k: int) -> float:
    """γ_k = k u / (1 - k u): the relative error bound of a k-term float sum or dot product."""
    return k * UNIT_ROUNDOFF / (1 - k * UNIT_ROUNDOFF)


@numba.njit(cache=True)
def _exact_term(v: float, x: float) -> bool:
    """v·x is exact: a factor is 0, or v is ±2^k and the product stays normal."""
    if v == 0.0 or x == 0.0:
        return True
    prod = abs(v * x)
    return math.frexp(v)[0] in (0.5, -0.5) and 2.2250738585072014e-308 <= prod < np.inf


@numba.njit(cache=True)
def _sub_exact(a: float, b: float) -> tuple[float, float]:
    """[lo, hi] around a - b: fl(a - b) widened by one ulp on the side of its rounding error
    (Knuth's TwoSum, error-free in round to nearest), not at all when it is exact."""
    s = a - b
    bb = s - a
    err = (a - (s - bb)) + (-b - bb)
    if not np.isfinite(s) or err == 0.0:
        return s, s
    return (np.nextafter(s, -np.inf), s) if err < 0 else (s, np.nextafter(s, np.inf))


@numba.njit(cache=True)
def _matvec_into(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray, xl: np.ndarray, xh: np.ndarray,
                 gamma: float, lo: np.ndarray, hi: np.ndarray, h: np.ndarray) -> None:
    """lo, hi <- A x (h empty) or h - A x (h given, one entry per row)."""
    slack = len(h) > 0
    for row in range(len(indptr) - 1):
        sl, sh, mag, terms = 0.0, 0.0, 0.0, 0
        for k in range(indptr[row], indptr[row + 1]):
            v, a, b = data[k], xl[indices[k]], xh[indices[k]]
            pl, ph = (v * a, v * b) if v >= 0 else (v * b, v * a)
            if not (a == b and _exact_term(v, a)):
                pl, ph = np.nextafter(pl, -np.inf), np.nextafter(ph, np.inf)
            if pl != 0.0 or ph != 0.0:
                terms += 1
            sl += pl
            sh += ph
            mag += max(abs(pl), abs(ph))
        if terms > 1:
            err = np.nextafter(2.0 * gamma * mag, np.inf)
            sl, sh = np.nextafter(sl - err, -np.inf), np.nextafter(sh + err, np.inf)
        if slack:
            lo[row], hi[row] = _sub_exact(h[row], sh)[0], _sub_exact(h[row], sl)[1]
        else:
            lo[row], hi[row] = sl, sh


def slack(a: sp.csr_matrix, h: np.ndarray, x: Iv) -> Iv:
    """h - A x for interval x, outward rounded (see `matvec`)."""
    return _matvec(a, x, np.ascontiguousarray(h, dtype=float))


def matvec(a: sp.csr_matrix, x: Iv) -> Iv:
    """A x for interval x, outward rounded: per nonzero an interval product (exact where a factor
    is 0 or the coefficient a power of two), per row a float sum widened by 2 γ_k Σ|terms| (k the
    longest row; the factor 2 covers the rounding of Σ|terms| itself) and one ulp, unless the row
    has at most one nonzero term (then the sum is that term). Compiled: one pass over A."""
    return _matvec(a, x, np.empty(0))


def _matvec(a: sp.csr_matrix, x: Iv, h: np.ndarray) -> Iv:
    k = int(np.max(np.diff(a.indptr), initial=1))
    lo, hi = np.empty(a.shape[0]), np.empty(a.shape[0])
    _matvec_into(a.indptr, a.indices, a.data, np.ascontiguousarray(x.lo, dtype=float),
                 np.ascontiguousarray(x.hi, dtype=float), _gamma(k), lo, hi, h)
    return Iv(lo, hi)


def _fsum_dn(x: np.ndarray) -> float:
    return float(_dn(math.fsum(x.tolist())))


def _fsum_up(x: np.ndarray) -> float:
    return float(_up(math.fsum(x.tolist())))


# --- the dual side -----------------------------------------------------------------------------
def project_dual(conic: ConicProblem, z: np.ndarray) -> np.ndarray:
    """z projected onto K* (free on zero rows, >= 0 on nonnegative rows, onto each second-order
    cone), each cone's first entry then raised by a relative 2^-50 so that the checker's rounded
    membership test passes. P_max with a power row: the time and power rows' entries set to 0 (the
    bound of the problem without the power row, a relaxation: t is unbounded in P_max, so any
    other entry there leaves the box bound at -inf)."""
    y = np.array(z, dtype=float)
    for name, rows in conic.blocks.items():
        cone = conic.block_cones[name]
        if conic.kind == "max" and name in ("time", "power"):
            y[rows] = 0.0
        elif cone == "nonneg":
            y[rows] = np.maximum(y[rows], 0.0)
        elif cone == "soc3":
            c = y[rows].reshape(-1, 3)
            norm = np.hypot(c[:, 1], c[:, 2])
            outside = norm > c[:, 0]
            scale = np.where(norm > 0, (c[:, 0] + norm) / 2 / np.where(norm > 0, norm, 1.0), 0.0)
            polar = norm <= -c[:, 0]
            proj = np.column_stack([(c[:, 0] + norm) / 2, c[:, 1] * scale, c[:, 2] * scale])
            c = np.where(outside[:, None], np.where(polar[:, None], 0.0, proj), c)
            c[:, 0] = np.maximum(c[:, 0], _up(np.hypot(c[:, 1], c[:, 2]) * (1 + 2.0 ** -50)))
            y[rows] = c.ravel()
    return y


def dual_cone_violation(conic: ConicProblem, y: np.ndarray) -> str | None:
    """None when y is provably in K*, else which entry fails (rounding on the safe side)."""
    for name, rows in conic.blocks.items():
        cone, part = conic.block_cones[name], y[rows]
        if cone == "nonneg" and np.any(part < 0):
            k = int(np.argmax(part < 0))
            return f"dual entry {rows.start + k} ({name} row {k}) is {part[k]:.3g} < 0 on a nonnegative row"
        if cone == "soc3":
            c = part.reshape(-1, 3)
            sq = Iv.point(c[:, 0]) * Iv.point(c[:, 0])
            rest = Iv.point(c[:, 1]) * Iv.point(c[:, 1]) + Iv.point(c[:, 2]) * Iv.point(c[:, 2])
            bad = (c[:, 0] < 0) | ((sq.lo < rest.hi) & ((c[:, 1] != 0) | (c[:, 2] != 0)))
            if np.any(bad):
                k = int(np.argmax(bad))
                return (f"dual entries {rows.start + 3 * k}-{rows.start + 3 * k + 2} ({name} cone {k}) are not in the "
                        f"second-order cone ({c[k, 0]:.6g} < ||({c[k, 1]:.6g}, {c[k, 2]:.6g})||)")
    return None


def dual_bound(conic: ConicProblem, y: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """A rigorous lower bound on min qᵀx over the conic problem, given y in K* and a box lo <= x <= hi
    that holds at an optimum: -hᵀy + Σ_j min over the box of r_j x_j, r = q + Aᵀy (MODEL.md §8)."""
    at = conic.csr_t
    r = matvec(at, Iv.point(y)) + Iv.point(conic.q)
    with np.errstate(invalid="ignore"):
        corners = np.stack([r.lo * lo, r.hi * lo, r.lo * hi, r.hi * hi])
        terms = _dn(np.where(np.isnan(corners), -np.inf, corners).min(axis=0))
    # a column whose every row has y = 0 and q_j = 0 has r_j = 0 exactly: its term is 0 whatever
    # its box (P_max's t, free, once the time and power rows' entries are 0)
    if np.any(np.isnan(corners)):
        exact_zero = (abs(at) @ (y != 0).astype(float) == 0) & (conic.q == 0)
        terms[exact_zero] = 0.0
    if np.any(np.isneginf(terms)):
        return -math.inf
    return float(_dn(_fsum_dn(terms) - _fsum_up(_up(conic.h * y))))


@numba.njit(cache=True)
def _u(x: float) -> float:
    return np.nextafter(x, np.inf)


@numba.njit(cache=True)
def _d(x: float) -> float:
    return np.nextafter(x, -np.inf)


@numba.njit(cache=True)
def _share_sq_max(n0: float, n1: float, y: float, bo: float) -> float:
    """An upper bound on max over b in [0, bo] of (n0 + n1 b)² - (y b)² (n0, n1, y, bo >= 0), every
    operation rounded on the safe side. Concave (y² > n1² provably): the vertex value unless the
    vertex lies provably beyond bo, where the quadratic still rises; otherwise term by term:
    n0² + 2 n0 n1 bo + max(0, n1² - y²) bo²."""
    den_lo = _d(_d(y * y) - _u(n1 * n1))
    if den_lo > 0.0:
        s0 = _u(n0 + n1 * bo)
        yb = _d(y * bo)
        end = _u(_u(s0 * s0) - _d(yb * yb))
        vertex_lo = _d(_d(n0 * n1) / _u(_u(y * y) - _d(n1 * n1)))
        if vertex_lo > bo:
            return end
        return max(end, _u(_u(_u(n0 * n0) * _u(y * y)) / den_lo))
    lead = max(0.0, _u(_u(n1 * n1) - _d(y * y)))
    return _u(_u(_u(n0 * n0) + _u(_u(2.0 * n0 * n1) * bo)) + _u(lead * _u(bo * bo)))


@numba.njit(cache=True)
def _envelope_pass(bound: np.ndarray, target: np.ndarray, other: np.ndarray, a_t: np.ndarray, a_o: np.ndarray,
                   a_s: np.ndarray, h: np.ndarray, n0: np.ndarray, n1: np.ndarray, y: np.ndarray, order: np.ndarray,
                   laps: int) -> None:
    """Lower `bound` in place along one row kind: for segment k (in `order`, `laps` times round),
    a_t b_target + a_o b_other + a_s share <= h with a_t > 0 >= a_o, a_s, and share² <= (n0 + n1
    b_other)² - (y b_other)² (the ellipse; a_s = 0 without one), so b_target <= (h - a_o B_other -
    a_s sqrt(max over [0, B_other] of that quadratic)) / a_t: valid for every feasible profile
    whatever the order; every operation rounded up."""
    for _ in range(laps):
        for k in order:
            bo = bound[other[k]]
            share = _u(np.sqrt(_share_sq_max(n0[k], n1[k], y[k], bo))) if a_s[k] != 0.0 else 0.0
            num = _u(_u(h[k] - _d(a_o[k] * bo)) - _d(a_s[k] * share))
            val = _u(num / a_t[k])
            t = target[k]
            if val < bound[t]:
                bound[t] = max(val, 0.0)


def _row_coefficients(conic: ConicProblem, block: str, cols: list[np.ndarray]) -> list[np.ndarray]:
    """Per row of `block`, the coefficient in column cols[c][row] for each c."""
    sub = conic.csr[conic.blocks[block]]
    rows = np.arange(sub.shape[0])
    return [np.asarray(sub[rows, c]).ravel() for c in cols]


def speed_envelope(problem: SpeedProblem, conic: ConicProblem) -> np.ndarray:
    """Upper bounds on b [unit²] that every feasible profile meets: the bound row, then a backward
    pass of the braking rows and a forward pass of the driving rows (twice round a closed lap),
    each step bounding the ellipse share by the quadratic's maximum over [0, B] and rounded up."""
    n, m = problem.n, len(problem.segment_length_m)
    bound = conic.h[conic.blocks["bound"]].copy()
    i, j, seg = problem.seg_from, problem.seg_to, np.arange(m)
    col = conic.columns
    laps = 2 if problem.closed else 1
    for block, share, ellipse, target, other, order in (("braking", "p", "brake_ellipse", i, j, seg[::-1]),
                                                        ("accel", "q", "drive_ellipse", j, i, seg)):
        if block not in conic.blocks:
            continue
        cols = [target, other] + ([col[share] + seg] if share in col else [])
        coeffs = _row_coefficients(conic, block, cols)
        a_t, a_o = coeffs[0], coeffs[1]
        a_s = coeffs[2] if share in col else np.zeros(m)
        if not (np.all(a_t > 0) and np.all(a_o <= 0) and np.all(a_s <= 0)):
            continue  # not the sign pattern the pass relies on (cannot happen for §7 rows with delta < 1)
        h = conic.h[conic.blocks[block]]
        n0, n1, y = np.zeros(m), np.zeros(m), np.zeros(m)
        if share in col:
            rows = conic.blocks[ellipse]
            first = np.arange(rows.start, rows.stop, 3)
            sub = conic.csr
            n0 = conic.h[first]
            n1 = -np.asarray(sub[first, other]).ravel()
            y = -np.asarray(sub[first + 2, other]).ravel()
        _envelope_pass(bound, target.astype(np.int64), other.astype(np.int64), a_t, a_o, a_s, h, n0, n1, y,
                       order.astype(np.int64), laps)
    return bound[:n]


def box(problem: SpeedProblem, conic: ConicProblem, time_upper_s: float) -> tuple[np.ndarray, np.ndarray]:
    """A box lo <= x <= hi that holds at an optimum (MODEL.md §8): 0 <= b_i <= the speed envelope
    (every feasible b meets it), 0 <= r_i <= its square root (an optimum keeps r = sqrt b: raising r
    only loosens the time cones), 0 <= t_k <= time_upper_s (t_k >= 0 and Σ t = T* <= any feasible
    lap time; P_max: t free), ellipse shares 0 <= p_k <= the ellipse's normal-load entry at the
    envelope. The tighter the box, the less the dual's residual costs: on Monza (§7, 1152 points)
    the bound row alone (the 300 m/s cap on straights) left the bound 1.0e-8 below the optimum."""
    n, m = problem.n, len(problem.segment_length_m)
    col = conic.columns
    lo, hi = np.zeros(col["total"]), np.full(col["total"], np.inf)
    envelope = speed_envelope(problem, conic)
    hi[:n] = envelope
    if "r" in col:
        hi[conic.column("r", n)] = _up(np.sqrt(envelope))
        t = conic.column("t", m)
        if conic.kind == "time":
            hi[t] = time_upper_s
        else:
            lo[t] = -np.inf
    b_box = Iv(lo.copy(), hi.copy())
    b_box.lo[n:], b_box.hi[n:] = 0.0, 0.0
    for share, ellipse in (("p", "brake_ellipse"), ("q", "drive_ellipse")):
        if share in col:
            rows = conic.blocks[ellipse]
            first = np.arange(rows.start, rows.stop, 3)
            load = slack(conic.csr[first], conic.h[first], b_box)
            hi[conic.column(share, m)] = load.hi
    return lo, hi


# --- the feasible side -------------------------------------------------------------------------
@dataclass(frozen=True)
class Feasibility:
    """A profile's check: `ok` when every exact row holds; `objective` is the rigorous upper bound
    on its lap time [s] (P_time) or lower bound on b_0 in unit² (P_max); `failure` names the first
    row that does not hold."""

    ok: bool
    objective: float
    failure: str = ""


def _point_x(problem: SpeedProblem, conic: ConicProblem, b: np.ndarray) -> tuple[Iv, Iv | None] | str:
    """x as intervals for squared speeds b (unit²): r = sqrt b, t the exact segment times, the
    ellipse shares the least each braking / driving row needs (rounded up); and the time interval."""
    n, m = problem.n, len(problem.segment_length_m)
    col = conic.columns
    lo, hi = np.zeros(col["total"]), np.zeros(col["total"])
    lo[:n] = hi[:n] = b
    times = None
    if "r" in col:
        r = Iv.point(b).sqrt()
        i, j = problem.seg_from, problem.seg_to
        u = r[i] + r[j]
        if np.any(u.lo <= 0):
            k = int(np.argmax(u.lo <= 0))
            return f"the profile stands still on segment {k}"
        rows = conic.blocks["time"]
        half = Iv.point(conic.h[rows.start + 1: rows.stop: 3] / 2)  # h/2 is exact (a power of two)
        times = (half * half).divide_positive(u)
        sl = conic.column("r", n)
        lo[sl], hi[sl] = r.lo, r.hi
        sl = conic.column("t", m)
        lo[sl], hi[sl] = times.lo, times.hi
    x = Iv(lo, hi)  # the shares are 0 here
    shares = [(share, block) for share, block in (("p", "braking"), ("q", "accel")) if share in col]
    for share, block in shares:
        rows, sh = conic.blocks[block], conic.column(share, m)
        sub = conic.block_csr[block]
        coeff = -sub[:, sh].diagonal()  # > 0: the share's coefficient in its row
        need = (matvec(sub, x) - Iv.point(conic.h[rows])).divide_positive(Iv.point(coeff))  # x's shares are 0 here
        x.lo[sh] = x.hi[sh] = np.maximum(0.0, _up(_up(need.hi) * (1 + 2.0 ** -48)))
    return x, times


def check_profile(problem: SpeedProblem, conic: ConicProblem, b: np.ndarray) -> Feasibility:
    """Whether squared speeds b (in conic.unit_mps², one per point) meet every exact row, rounding on
    the safe side, and their objective bound."""
    b = np.asarray(b, dtype=float)
    if b.shape != (problem.n,) or not np.all(np.isfinite(b)) or np.any(b < 0):
        return Feasibility(False, math.nan, "the profile is not n finite squared speeds >= 0")
    built = _point_x(problem, conic, b)
    if isinstance(built, str):
        return Feasibility(False, math.nan, built)
    x, times = built
    slack_all = slack(conic.csr, conic.h, x)
    for name, rows in conic.blocks.items():
        if name in DEFINITIONAL:
            continue
        s = slack_all[rows]
        cone = conic.block_cones[name]
        if cone == "zero":
            bad = (s.lo != 0) | (s.hi != 0)
        elif cone == "nonneg":
            bad = s.lo < 0
        else:
            lo3, hi3 = s.lo.reshape(-1, 3), s.hi.reshape(-1, 3)
            head = Iv(np.maximum(lo3[:, 0], 0.0), hi3[:, 0])
            tail = [Iv(np.where(lo3[:, c] * hi3[:, c] > 0, np.minimum(np.abs(lo3[:, c]), np.abs(hi3[:, c])), 0.0),
                       np.maximum(np.abs(lo3[:, c]), np.abs(hi3[:, c]))) for c in (1, 2)]
            need = tail[0] * tail[0] + tail[1] * tail[1]
            bad = np.repeat((lo3[:, 0] < 0) | ((head * head).lo < need.hi), 3)
        if np.any(bad):
            k = int(np.argmax(bad))
            if cone == "soc3":
                return Feasibility(False, math.nan, f"row {name} {k // 3} does not hold (cone slack "
                                                    f"({s.lo[k]:.6g}, {s.lo[k + 1]:.6g}, {s.lo[k + 2]:.6g}))")
            return Feasibility(False, math.nan, f"row {name} {k} does not hold (slack in [{s.lo[k]:.3g}, {s.hi[k]:.3g}])")
    if conic.kind == "time":
        assert times is not None
        return Feasibility(True, _fsum_up(times.hi))
    return Feasibility(True, float(b[0]))


def shrink_to_feasible(problem: SpeedProblem, conic: ConicProblem, b: np.ndarray) -> tuple[np.ndarray, Feasibility]:
    """The first of b·(1 - eps), eps in SHRINK, that check_profile accepts (b_0 kept when the start
    speed is fixed), with its check; the last check when none is accepted."""
    check = Feasibility(False, math.nan, "no candidate")
    cand = b
    for eps in SHRINK:
        cand = b * (1 - eps)
        if problem.options.start == "exactly":
            cand[0] = b[0]
        check = check_profile(problem, conic, cand)
        if check.ok:
            return cand, check
    return cand, check


# --- the certificate ---------------------------------------------------------------------------
@dataclass
class Certificate:
    """Proven bounds on one problem's optimum and everything needed to re-check them.

    Lap times in s (kind 'time') or initial speeds in m/s (kind 'max'). `dp_gap_*`: the DP's
    proven relative suboptimality (positive: the DP is slower)."""

    kind: Kind
    lower: float
    upper: float
    dp_value: float
    solver_status: str
    unit_mps: float
    dual: np.ndarray
    box_lo: np.ndarray
    box_hi: np.ndarray
    feasible_b: np.ndarray
    feasible_source: str
    verified: bool = False
    failure: str = ""
    extras: dict[str, Any] = field(default_factory=dict)

    @property
    def width_rel(self) -> float:
        """upper / lower - 1 (inf when a side is missing)."""
        if not (self.lower > 0 and math.isfinite(self.upper)):
            return math.inf
        return self.upper / self.lower - 1

    @property
    def certified(self) -> bool:
        """Verified and at most CERTIFY_WIDTH wide."""
        return self.verified and self.width_rel <= CERTIFY_WIDTH

    @property
    def dp_gap(self) -> tuple[float, float]:
        """(lower, upper) of the DP's relative gap to the optimum, rounded outward."""
        d = self.dp_value
        if self.kind == "time":
            lo, hi = d / self.upper - 1, (d / self.lower - 1 if self.lower > 0 else math.inf)
        else:
            lo, hi = 1 - d / self.lower if self.lower > 0 else -math.inf, 1 - d / self.upper
        pad = 4 * UNIT_ROUNDOFF
        return float(_dn(lo - pad)), float(_up(hi + pad))

    def record(self) -> dict[str, Any]:
        """The proven bounds and the DP's gap interval under the CLI's JSON keys (what result rows carry)."""
        return {k: v for k, v in self.claims().items() if k not in ("solver_status", "verified", "certified")}

    def claims(self) -> dict[str, Any]:
        """The claimed bounds under the CLI's JSON keys."""
        gap_lo, gap_hi = self.dp_gap
        names = (("lap_time_lower_s", "lap_time_upper_s", "dp_lap_time_s") if self.kind == "time"
                 else ("initial_speed_lower_mps", "initial_speed_upper_mps", "dp_initial_speed_mps"))
        return {names[0]: self.lower, names[1]: self.upper, "width_rel": self.width_rel, names[2]: self.dp_value,
                "dp_gap_lower": gap_lo, "dp_gap_upper": gap_hi, "solver_status": self.solver_status,
                "verified": self.verified, "certified": self.certified}


def _objective_bounds(conic: ConicProblem, dual_lower: float, feasible: Feasibility) -> tuple[float, float]:
    """(lower, upper) in reporting units from the conic bound and the feasible side."""
    if conic.kind == "time":
        return dual_lower, feasible.objective if feasible.ok else math.inf
    unit = conic.unit_mps
    b0_up = -dual_lower
    upper = float(_up(unit * _up(math.sqrt(b0_up)))) if math.isfinite(b0_up) and b0_up >= 0 else math.inf
    lower = float(_dn(unit * _dn(math.sqrt(feasible.objective)))) if feasible.ok else 0.0
    return max(lower, 0.0), upper


def proven_bounds(problem: SpeedProblem, conic: ConicProblem, y: np.ndarray, b: np.ndarray,
                  box_lo_hi: tuple[np.ndarray, np.ndarray] | None = None,
                  feasible: Feasibility | None = None) -> tuple[float, float, str, np.ndarray, np.ndarray]:
    """(lower, upper, failure, lo, hi): what the dual y, the box and the feasible profile b prove,
    each checked first (failure "" when all hold): the checker's core. `verify` passes the file's
    box, which must contain the one the rows imply; `prove` passes none (the implied box is used)
    and its own check of b (`feasible`, computed by this module's check_profile on the same b)."""
    feasible = check_profile(problem, conic, b) if feasible is None else feasible
    if not feasible.ok:
        return (0.0 if conic.kind == "max" else -math.inf, math.inf, f"the feasible profile fails: {feasible.failure}",
                np.zeros(0), np.zeros(0))
    need_lo, need_hi = box(problem, conic, feasible.objective)
    lo, hi = (need_lo, need_hi) if box_lo_hi is None else box_lo_hi
    loose = (lo > need_lo) | (hi < need_hi)
    if np.any(loose):
        k = int(np.argmax(loose))
        return -math.inf, math.inf, (f"box entry {k} [{lo[k]:.6g}, {hi[k]:.6g}] is not implied by the rows "
                                     f"(they give [{need_lo[k]:.6g}, {need_hi[k]:.6g}])"), lo, hi
    bad = dual_cone_violation(conic, y)
    if bad is not None:
        return -math.inf, math.inf, f"the dual vector is not in K*: {bad}", lo, hi
    lower, upper = _objective_bounds(conic, dual_bound(conic, y, lo, hi), feasible)
    return lower, upper, "", lo, hi


def prove(problem: SpeedProblem, conic: ConicProblem, z: np.ndarray, candidates: dict[str, np.ndarray],
          dp_value: float, solver_status: str) -> Certificate:
    """A certificate from a dual vector z (any; it is projected onto K*) and candidate profiles
    (squared speeds [m²/s²] by source name, e.g. the DP's and a solver's repaired profile): the
    best candidate that meets every exact row after shrink_to_feasible gives the feasible side.
    `verified`: the checker's core (proven_bounds) accepted the result."""
    sq = conic.unit_mps ** 2
    # the best candidate by its float objective first; the next only when it fails the check
    def value(b_m2: np.ndarray) -> float:
        return problem.lap_time_s(np.sqrt(np.maximum(b_m2, 0.0))) if conic.kind == "time" else -float(b_m2[0])
    ranked = sorted(candidates.items(), key=lambda item: value(item[1]))
    b, feasible, source = np.zeros(problem.n), Feasibility(False, math.nan, "no candidate profile"), "none"
    for name, b_m2 in ranked:
        b, feasible = shrink_to_feasible(problem, conic, np.asarray(b_m2, dtype=float) / sq)
        source = name
        if feasible.ok:
            break
    y = project_dual(conic, z)
    lower, upper, failure, lo, hi = proven_bounds(problem, conic, y, b, feasible=feasible)
    if not (math.isfinite(lower) and math.isfinite(upper)) and not failure:
        failure = "the dual bound is unbounded (a box side is infinite where the reduced cost is negative)"
    return Certificate(conic.kind, lower, upper, dp_value, solver_status, conic.unit_mps, y, lo, hi, b, source,
                       verified=not failure, failure=failure)


# --- the file ----------------------------------------------------------------------------------
def fingerprint(conic: ConicProblem) -> str:
    """SHA-256 of the exact arrays (q, A, h, cones): the rows a certificate was made for."""
    a = conic.a.tocsc()
    a.sort_indices()
    digest = hashlib.sha256()
    for arr in (conic.q, a.indptr.astype(np.int64), a.indices.astype(np.int64), a.data, conic.h):
        digest.update(np.ascontiguousarray(arr).tobytes())
    digest.update(json.dumps([conic.kind, conic.unit_mps, conic.cones]).encode())
    return digest.hexdigest()


def _inputs(problem: SpeedProblem, surface_grip: float, resampling: dict[str, Any] | None) -> dict[str, Any]:
    return {"track_name": problem.track_name, "points_m": problem.xy_m.tolist(), "closed": problem.closed,
            "surface_grip": surface_grip, "car": asdict(problem.car), "options": asdict(problem.options),
            "resampling": resampling}


def document(problem: SpeedProblem, cert: Certificate, surface_grip: float, version: str,
             resampling: dict[str, Any] | None = None) -> dict[str, Any]:
    """The certificate as one self-contained JSON document (arrays as lists)."""
    conic = build(problem, cert.kind, cert.unit_mps)
    return {"format": FORMAT, "package_version": version, "kind": cert.kind,
            "inputs": _inputs(problem, surface_grip, resampling), "speed_unit_mps": cert.unit_mps,
            "fingerprint": fingerprint(conic), "dual": cert.dual.tolist(),
            "box": {"lo": json_safe(cert.box_lo), "hi": [None if math.isinf(v) else v for v in cert.box_hi.tolist()]},
            "feasible_b": cert.feasible_b.tolist(), "feasible_source": cert.feasible_source,
            **{k: v for k, v in cert.claims().items() if k not in ("verified", "certified")}}


def write(path: Path, doc: dict[str, Any]) -> None:
    """Write a certificate document (gzip when the name ends in .gz)."""
    text = json.dumps(json_safe(doc), allow_nan=False)
    if path.suffix == ".gz":
        with gzip.open(path, "wt", encoding="utf-8") as fh:
            fh.write(text)
    else:
        path.write_text(text, encoding="utf-8")


def read(path: Path) -> dict[str, Any]:
    """A certificate document; CertificateError naming the file when it cannot be read."""
    try:
        if path.suffix == ".gz":
            with gzip.open(path, "rt", encoding="utf-8") as fh:
                doc = json.load(fh)
        else:
            doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError, EOFError) as exc:
        raise CertificateError(f"{path}: cannot read a certificate: {exc}") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise CertificateError(f"{path}: not an {FORMAT} document (field 'format')")
    return doc


@dataclass(frozen=True)
class Verdict:
    """The checker's answer: `ok` when the file proves its claimed bounds; `message` says which
    bound fails and by how much, or what was proven."""

    ok: bool
    message: str
    lower: float = math.nan
    upper: float = math.nan


def _problem_of(doc: dict[str, Any], where: str) -> SpeedProblem:
    try:
        inp = doc["inputs"]
        track = Track(inp["track_name"], np.array(inp["points_m"], dtype=float), surface_grip=float(inp["surface_grip"]),
                      closed=bool(inp["closed"]))
        return build_problem(CarConfig(**inp["car"]), track, SpeedOptions(**inp["options"]))
    except (KeyError, TypeError, ValueError) as exc:
        raise CertificateError(f"{where}: field 'inputs': {exc}") from None


def _array(doc: dict[str, Any], key: str, size: int, where: str, none_as: float = math.nan) -> np.ndarray:
    try:
        value = doc[key] if "." not in key else doc[key.split(".")[0]][key.split(".")[1]]
        out = np.array([none_as if v is None else v for v in value], dtype=float)
    except (KeyError, TypeError, ValueError) as exc:
        raise CertificateError(f"{where}: field {key!r}: {exc}") from None
    if out.shape != (size,):
        raise CertificateError(f"{where}: field {key!r} has {out.size} entries, the rebuilt rows need {size}")
    return out


def verify(doc: dict[str, Any], where: str = "certificate") -> Verdict:
    """Re-check a certificate document from its inputs: rebuild the rows, check the fingerprint, the
    feasible profile, the box and the dual's cone membership, recompute both sides, and compare
    them with the claims. Raises CertificateError when the document does not describe a problem."""
    kind = doc.get("kind")
    if kind not in ("time", "max"):
        raise CertificateError(f"{where}: field 'kind' must be 'time' or 'max', got {kind!r}")
    problem = _problem_of(doc, where)
    try:
        unit = float(doc["speed_unit_mps"])
    except (KeyError, TypeError, ValueError) as exc:
        raise CertificateError(f"{where}: field 'speed_unit_mps': {exc}") from None
    conic = build(problem, kind, unit)
    if doc.get("fingerprint") != fingerprint(conic):
        return Verdict(False, "the rows rebuilt from the inputs differ from those the certificate was made for "
                              "(fingerprint mismatch)")
    total, rows = conic.columns["total"], conic.a.shape[0]
    y = _array(doc, "dual", rows, where)
    b = _array(doc, "feasible_b", problem.n, where)
    lo = _array(doc, "box.lo", total, where, -math.inf)
    hi = _array(doc, "box.hi", total, where, math.inf)
    lower, upper, failure, _, _ = proven_bounds(problem, conic, y, b, (lo, hi))
    if failure:
        return Verdict(False, failure)
    names = ("lap_time_lower_s", "lap_time_upper_s", "s") if kind == "time" else (
        "initial_speed_lower_mps", "initial_speed_upper_mps", "m/s")
    try:
        claim_lo, claim_hi = float(doc[names[0]]), float(doc[names[1]])
    except (KeyError, TypeError, ValueError) as exc:
        raise CertificateError(f"{where}: claims {names[0]}, {names[1]}: {exc}") from None
    if claim_lo > lower:
        return Verdict(False, f"{names[0]} = {claim_lo!r} {names[2]} is not proven: the dual proves only {lower!r} "
                              f"(short by {claim_lo - lower:.3g} {names[2]})", lower, upper)
    if claim_hi < upper:
        return Verdict(False, f"{names[1]} = {claim_hi!r} {names[2]} is not proven: the feasible profile proves only "
                              f"{upper!r} (over by {upper - claim_hi:.3g} {names[2]})", lower, upper)
    return Verdict(True, f"proven: {claim_lo!r} <= optimum <= {claim_hi!r} {names[2]} (width {claim_hi / claim_lo - 1:.3g})",
                   lower, upper)
