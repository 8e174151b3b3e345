"""Compiled DP passes (numba, cached on disk). The same arithmetic, in the same order, as the
reference loops and steps of apexdp_opt.dp, which stay the readable definition.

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
from numba import get_thread_id, njit, prange

from .geometry import EPS

NEWTON_ITERATIONS = 60  # the power root converges in < 10; the cap only guards a NaN input
SETTLE_REL = 1e-14  # a closed lap's forward pass is settled when its start value moves less


@njit(cache=True)
def _argmin(a: np.ndarray) -> int:
    k = 0
    for i in range(1, a.shape[0]):
        if a[i] < a[k]:
            k = i
    return k


@njit(cache=True)
def backward_linear_into(u: np.ndarray, c: np.ndarray, closed: bool, out: np.ndarray) -> None:
    n = u.shape[0]
    last = _argmin(u) if closed else n - 1
    nxt = u[last]
    out[last] = nxt
    for i in range(last - 1, -1, -1):
        v = nxt + c[i]
        nxt = u[i] if u[i] < v else v
        out[i] = nxt
    if closed:  # on round: point n-1 brakes into point 0, then down to last + 1
        for i in range(n - 1, last, -1):
            v = nxt + c[i]
            nxt = u[i] if u[i] < v else v
            out[i] = nxt


@njit(cache=True)
def forward_linear_into(bnd: np.ndarray, a: np.ndarray, closed: bool, out: np.ndarray) -> None:
    n = bnd.shape[0]
    first = _argmin(bnd) if closed else 0
    prev = bnd[first]
    out[first] = prev
    for i in range(first + 1, n):
        v = prev + a[i - 1]
        prev = bnd[i] if bnd[i] < v else v
        out[i] = prev
    if closed:  # on round: point n-1 drives into point 0, then up to first - 1
        for i in range(0, first):
            v = prev + a[i - 1 if i > 0 else n - 1]
            prev = bnd[i] if bnd[i] < v else v
            out[i] = prev


# --- the same passes split into chunks run in parallel, then fixed up in order -----------------
# A chunk's local pass starts as if nothing entered it (B = U at its first point). The true value
# is min(local, what the chain from the previous chunk brings), and rounding is monotone, so
# fl(min(a, b) + c) = min(fl(a + c), fl(b + c)): the fix-up walks the chunk from its entry while
# the incoming chain still wins and stops at the first point where it does not (from there on the
# local values are the true ones). Bitwise the sequential result, in two half-length chains.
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


# Chunks are runs of the visiting order (position p = 0..n-1 from the start point, across the
# seam of a closed lap) of nearly equal length, each starting at the lowest bound within 1/16 of
# a chunk of the equal split: there the incoming chain rarely wins, so the fix-up stops at once
# (on Monza at 1e7 the equal split put a boundary in a braking zone: 1.6M fix-up steps).
@njit(cache=True)
def _boundaries(a: np.ndarray, origin: int, step: int, parts: int) -> np.ndarray:
    """Chunk starts (positions; a final n) for the run visiting origin + step*p (mod n)."""
    n = a.shape[0]
    size = (n + parts - 1) // parts
    count = (n + size - 1) // size
    starts = np.empty(count + 1, dtype=np.int64)
    starts[0], starts[count] = 0, n
    w = size // 16
    for k in range(1, count):
        best, best_p = np.inf, k * size
        for p in range(max(k * size - w, starts[k - 1] + 1), min(k * size + w + 1, n)):
            i = origin + step * p
            i += n if i < 0 else (-n if i >= n else 0)
            if a[i] < best:
                best, best_p = a[i], p
        starts[k] = best_p
    return starts


@njit(parallel=True, cache=True)
def backward_linear_chunked(u: np.ndarray, c: np.ndarray, closed: bool, out: np.ndarray, parts: int) -> None:
    n = u.shape[0]
    last = _argmin_chunked(u, parts) if closed else n - 1  # position p visits point last - p (mod n)
    starts = _boundaries(u, last, -1, parts)
    count = starts.shape[0] - 1
    for k in prange(count):
        i = last - starts[k]
        i += n if i < 0 else 0
        nxt = u[i]
        out[i] = nxt
        for p in range(starts[k] + 1, starts[k + 1]):
            i = last - p
            i += n if i < 0 else 0
            v = nxt + c[i]
            nxt = u[i] if u[i] < v else v
            out[i] = nxt
    for k in range(1, count):
        j = last - (starts[k] - 1)
        x = out[j + n if j < 0 else j]
        for p in range(starts[k], starts[k + 1]):
            i = last - p
            i += n if i < 0 else 0
            v = x + c[i]
            if not v < out[i]:
                break
            out[i] = x = v


@njit(parallel=True, cache=True)
def forward_linear_chunked(bnd: np.ndarray, a: np.ndarray, closed: bool, out: np.ndarray, parts: int) -> None:
    n = bnd.shape[0]
    first = _argmin_chunked(bnd, parts) if closed else 0  # position p visits point first + p (mod n)
    starts = _boundaries(bnd, first, 1, parts)
    count = starts.shape[0] - 1
    for k in prange(count):
        i = first + starts[k]
        i -= n if i >= n else 0
        prev = bnd[i]
        out[i] = prev
        for p in range(starts[k] + 1, starts[k + 1]):
            i = first + p
            i -= n if i >= n else 0
            v = prev + a[i - 1 if i > 0 else n - 1]
            prev = bnd[i] if bnd[i] < v else v
            out[i] = prev
    for k in range(1, count):
        j = first + starts[k] - 1
        x = out[j - n if j >= n else j]
        for p in range(starts[k], starts[k + 1]):
            i = first + p
            i -= n if i >= n else 0
            v = x + a[i - 1 if i > 0 else n - 1]
            if not v < out[i]:
                break
            out[i] = x = v


@njit(cache=True)
def _limiting_run(u: np.ndarray, c: np.ndarray, lim: np.ndarray, start: int, stop: int, nxt: float,
                  who: int) -> tuple[float, int]:
    """limiting_linear over i = start down to stop + 1, carrying (B_{i+1}, its limit)."""
    for i in range(start, stop, -1):
        v = nxt + c[i]
        if u[i] <= v:
            nxt, who = u[i], i
        else:
            nxt = v
        lim[i] = who
    return nxt, who


@njit(cache=True)
def limiting_linear(u: np.ndarray, c: np.ndarray, closed: bool) -> np.ndarray:
    """lim[i] = i where U_i <= B_{i+1} + c_i (the point is its own limit, nearest first), else lim[i+1]."""
    n = u.shape[0]
    lim = np.empty(n, dtype=np.int64)
    last = _argmin(u) if closed else n - 1
    lim[last] = last
    nxt, who = _limiting_run(u, c, lim, last - 1, -1, u[last], last)
    if closed:  # on round: point n-1 brakes into point 0, then down to last + 1
        _limiting_run(u, c, lim, n - 1, last, nxt, who)
    return lim


@njit(parallel=True, cache=True, error_model="numpy")
def batch_linear_into(kappa: np.ndarray, shift: np.ndarray, rhs: np.ndarray, cap_sq: np.ndarray,
                      start_sq: np.ndarray, beta: np.ndarray, alpha: np.ndarray, d: np.ndarray, closed: bool,
                      scratch: np.ndarray, speed: np.ndarray, lap: np.ndarray, limiter: np.ndarray,
                      limiter_upper: np.ndarray, first_sq: np.ndarray) -> None:
    """Many configurations on one geometry, one per thread, everything fused: the bounds U
    (SpeedProblem.limit_sq, term for term: rhs / (kappa - shift) at cornering points, else the cap,
    then start_sq >= 0 folded into U_0), the backward and forward passes (alpha < 0: no forward
    pass), speeds, lap time (summed in order), the limiting point j* (first B_i >= U_i) with U_j*
    and the squared start speed. `scratch`: (threads, 4, n) work space."""
    p_count, n, m = shift.shape[0], kappa.shape[0], d.shape[0]
    for p in prange(p_count):
        work = scratch[get_thread_id()]
        u, back, f, c = work[0], work[1], work[2], work[3, :m]
        for i in range(n):
            coeff = kappa[i] - shift[p]
            v = rhs[p] / coeff if (kappa[i] > EPS and coeff > EPS) else cap_sq[p]
            u[i] = v if v < cap_sq[p] else cap_sq[p]
        if start_sq[p] >= 0 and start_sq[p] < u[0]:
            u[0] = start_sq[p]
        for k in range(m):
            c[k] = 2.0 * beta[p] * d[k]
        backward_linear_into(u, c, closed, back)
        j = 0
        while j < n - 1 and back[j] < u[j]:
            j += 1
        limiter[p], limiter_upper[p] = j, u[j]
        if alpha[p] >= 0:
            for k in range(m):
                c[k] = 2.0 * alpha[p] * d[k]
            forward_linear_into(back, c, closed, f)
        else:
            f = back
        first_sq[p] = f[0]
        for i in range(n):
            speed[p, i] = math.sqrt(f[i] if f[i] > 0.0 else 0.0)
        total = 0.0
        for k in range(m):
            total += 2 * d[k] / (speed[p, k] + speed[p, k + 1 if k + 1 < n else 0])
        lap[p] = total


# --- MODEL.md §7 steps (see apexdp_opt.dp.extension_steps) -----------------------------------
# The reference steps divide by 1 - delta and 1 + delta and scale b by C/(m g) and kappa/(mu g);
# the kernels multiply by precomputed reciprocals and ratios (dp._ext_args): <= 1 ulp per step,
# and the loops are split at the seam instead of taking indices modulo n (an integer division
# per point). Measured on Monza 1e5, combined grip + drag + power, closed: 122 -> SEE_README ns/pt.
@njit(cache=True)
def _ellipse(limit: float, b: float, kappa_g: float, df_w: float, combined: bool) -> float:
    if not combined:
        return limit
    s = 1 + df_w * b
    r = kappa_g * b
    return limit * math.sqrt(max(0.0, s * s - r * r))


@njit(cache=True)
def power_root(b_from: float, b_high: float, one_plus: float, one_minus: float, rhs: float) -> float:
    longitudinal = b_high * one_plus - b_from * one_minus
    # (v_i + v_j)² <= 2 (b_i + b_j): when even that bound meets the row, b_high is the answer
    # without a square root (the common case: power binds only at high speed)
    if longitudinal <= 0 or longitudinal * longitudinal * 2 * (b_from + b_high) <= rhs * rhs:
        return b_high
    v_from = math.sqrt(b_from)
    v = math.sqrt(b_high)
    # A closer start from above: for v >= v_i the row's left side is at least
    # (v²(1+delta) - b_i(1-delta))·2 v_i, whose root v_hat is therefore >= the root. Newton from
    # v_hat takes 1-2 steps on a short segment instead of 4-6 from v_high.
    if v_from > 0:
        v_hat = math.sqrt((rhs / (2 * v_from) + b_from * one_minus) / one_plus)
        if v_from <= v_hat < v:
            v = v_hat
    for _ in range(NEWTON_ITERATIONS):
        longitudinal = v * v * one_plus - b_from * one_minus
        excess = longitudinal * (v_from + v) - rhs
        if excess <= 0:
            break
        slope = 2 * v * one_plus * (v_from + v) + longitudinal
        v_next = v - excess / slope
        if v_next >= v:
            break
        v = v_next
    return min(b_high, v * v)


@njit(cache=True)
def _brake(out: np.ndarray, u: np.ndarray, i: int, j: int, inv_one_minus: np.ndarray, one_plus: np.ndarray,
           two_d: np.ndarray, kappa_g: np.ndarray, df_w: float, combined: bool, beta: float) -> None:
    a = _ellipse(beta, out[j], kappa_g[j], df_w, combined)
    v = (out[j] * one_plus[i] + two_d[i] * a) * inv_one_minus[i]
    out[i] = u[i] if u[i] < v else v


@njit(cache=True)
def backward_ext_into(u: np.ndarray, inv_one_minus: np.ndarray, one_plus: np.ndarray, two_d: np.ndarray,
                      kappa_g: np.ndarray, df_w: float, combined: bool, beta: float, closed: bool,
                      out: np.ndarray) -> None:
    n = u.shape[0]
    out[:] = u
    last = _argmin(u) if closed else n - 1
    for i in range(last - 1, -1, -1):
        _brake(out, u, i, i + 1, inv_one_minus, one_plus, two_d, kappa_g, df_w, combined, beta)
    if closed and last < n - 1:  # on round: point n-1 brakes into point 0, then down to last + 1
        _brake(out, u, n - 1, 0, inv_one_minus, one_plus, two_d, kappa_g, df_w, combined, beta)
        for i in range(n - 2, last, -1):
            _brake(out, u, i, i + 1, inv_one_minus, one_plus, two_d, kappa_g, df_w, combined, beta)


@njit(cache=True)
def _drive(b: float, k: int, inv_one_plus: np.ndarray, one_plus: np.ndarray, one_minus: np.ndarray,
           two_d: np.ndarray, kappa_g: np.ndarray, df_w: float, combined: bool, power_coeff: np.ndarray,
           has_power: bool, alpha: float) -> float:
    a = _ellipse(alpha, b, kappa_g[k], df_w, combined)
    b_next = max(0.0, (b * one_minus[k] + two_d[k] * a) * inv_one_plus[k])
    if has_power:
        return power_root(b, b_next, one_plus[k], one_minus[k], power_coeff[k])
    return b_next


@njit(cache=True)
def _forward_from(out: np.ndarray, bnd: np.ndarray, start: int, stop: int, inv_one_plus: np.ndarray,
                  one_plus: np.ndarray, one_minus: np.ndarray, two_d: np.ndarray, kappa_g: np.ndarray, df_w: float,
                  combined: bool, power_coeff: np.ndarray, has_power: bool, alpha: float) -> None:
    """out[i] = min(bnd[i], drive(out[i-1])) for i in start..stop-1 (start >= 1)."""
    prev = out[start - 1]
    for i in range(start, stop):
        v = _drive(prev, i - 1, inv_one_plus, one_plus, one_minus, two_d, kappa_g, df_w, combined, power_coeff,
                   has_power, alpha)
        prev = bnd[i] if bnd[i] < v else v
        out[i] = prev


@njit(cache=True)
def forward_ext_into(bnd: np.ndarray, inv_one_plus: np.ndarray, one_plus: np.ndarray, one_minus: np.ndarray,
                     two_d: np.ndarray, kappa_g: np.ndarray, df_w: float, combined: bool, power_coeff: np.ndarray,
                     has_power: bool, alpha: float, closed: bool, max_laps: int, out: np.ndarray) -> int:
    """Fills `out` with the profile; returns the laps used (max_laps + 1: not settled)."""
    n = bnd.shape[0]
    out[:] = bnd
    first = _argmin(bnd) if closed else 0
    for lap in range(1, max_laps + 1):
        _forward_from(out, bnd, first + 1, n, inv_one_plus, one_plus, one_minus, two_d, kappa_g, df_w, combined,
                      power_coeff, has_power, alpha)
        if not closed:
            return lap
        if first > 0:  # on round: point n-1 drives into point 0, then up to first - 1
            v = _drive(out[n - 1], n - 1, inv_one_plus, one_plus, one_minus, two_d, kappa_g, df_w, combined,
                       power_coeff, has_power, alpha)
            out[0] = bnd[0] if bnd[0] < v else v
            _forward_from(out, bnd, 1, first, inv_one_plus, one_plus, one_minus, two_d, kappa_g, df_w, combined,
                          power_coeff, has_power, alpha)
        k = first - 1 if first > 0 else n - 1
        v = _drive(out[k], k, inv_one_plus, one_plus, one_minus, two_d, kappa_g, df_w, combined, power_coeff,
                   has_power, alpha)
        again = bnd[first] if bnd[first] < v else v
        if again >= out[first] * (1 - SETTLE_REL):
            out[first] = min(out[first], again)
            return lap
        out[first] = again
    return max_laps + 1
