"""The dual side of a certificate (MODEL.md §8): the projection onto K*, the membership check, the
weak-duality bound over a box, and the box itself (a speed envelope every feasible profile meets)."""
from __future__ import annotations

import math

import numba
import numpy as np

from ..formulations.conic import ConicProblem
from ..model import SpeedProblem
from .interval import Iv, down, fsum_down, fsum_up, matvec, next_down, next_up, outside_soc, slack, up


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
            c[:, 0] = np.maximum(c[:, 0], up(np.hypot(c[:, 1], c[:, 2]) * (1 + 2.0 ** -50)))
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
            bad = outside_soc(c, c)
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
        terms = down(np.where(np.isnan(corners), -np.inf, corners).min(axis=0))
    # a column whose every row has y = 0 and q_j = 0 has r_j = 0 exactly: its term is 0 whatever
    # its box (P_max's t, free, once the time and power rows' entries are 0)
    if np.any(np.isnan(corners)):
        exact_zero = (abs(at) @ (y != 0).astype(float) == 0) & (conic.q == 0)
        terms[exact_zero] = 0.0
    if np.any(np.isneginf(terms)):
        return -math.inf
    return float(down(fsum_down(terms) - fsum_up(up(conic.h * y))))


@numba.njit(cache=True)
def _share_sq_max(n0: float, n1: float, y: float, bo: float) -> float:
    """An upper bound on max over b in [0, bo] of (n0 + n1 b)² - (y b)² (n0, n1, y, bo >= 0), every
    operation rounded on the safe side. Concave (y² > n1² provably): the vertex value unless the
    vertex lies provably beyond bo, where the quadratic still rises; otherwise term by term:
    n0² + 2 n0 n1 bo + max(0, n1² - y²) bo²."""
    den_lo = next_down(next_down(y * y) - next_up(n1 * n1))
    if den_lo > 0.0:
        s0 = next_up(n0 + n1 * bo)
        yb = next_down(y * bo)
        end = next_up(next_up(s0 * s0) - next_down(yb * yb))
        vertex_lo = next_down(next_down(n0 * n1) / next_up(next_up(y * y) - next_down(n1 * n1)))
        if vertex_lo > bo:
            return end
        return max(end, next_up(next_up(next_up(n0 * n0) * next_up(y * y)) / den_lo))
    lead = max(0.0, next_up(next_up(n1 * n1) - next_down(y * y)))
    return next_up(next_up(next_up(n0 * n0) + next_up(next_up(2.0 * n0 * n1) * bo)) + next_up(lead * next_up(bo * bo)))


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
            share = next_up(np.sqrt(_share_sq_max(n0[k], n1[k], y[k], bo))) if a_s[k] != 0.0 else 0.0
            num = next_up(next_up(h[k] - next_down(a_o[k] * bo)) - next_down(a_s[k] * share))
            val = next_up(num / a_t[k])
            t = target[k]
            if val < bound[t]:
                bound[t] = max(val, 0.0)


def _row_coefficients(conic: ConicProblem, block: str, cols: list[np.ndarray]) -> list[np.ndarray]:
    """Per row of `block`, the coefficient in column cols[c][row] for each c."""
    sub = conic.block_csr(block)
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
        hi[conic.column("r", n)] = up(np.sqrt(envelope))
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
