"""The DP's physics at one point and on one segment (MODEL.md §2, §7), stated once as plain
scalar functions that numba compiles: the compiled passes (apexdp_opt._kernels) inline them, and the
reference loops (apexdp_opt.dp) call the same functions, so both do the same arithmetic by
construction.

A braking step gives the largest b_i [m²/s²] at a segment's start that can brake to b_j at its end,
a driving step the largest b_j reachable from b_i: the §7 rows longitudinal(b_i, b_j) =
b_j (1 + delta) - b_i (1 - delta) against 2 d a(b) with a(b) = limit·ellipse_share(b), solved for
the unknown end (linear in it), written b·keep + gain·share; the power row lowers a driving step
to its root (`power_root`).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .geometry import EPS

NEWTON_ITERATIONS = 60  # the power root converges in < 10; the cap only guards a NaN input
# Newton from above on the power row's cubic f (convex, and f' >= 2(1+delta) v (v_i + v) where
# f > 0): the error after a step of size s is at most about (f''/2f') s² <= 1.5 s²/v, so once
# s <= 2^-30 v what is left is below 2^-59 v and one more evaluation would only confirm it
# (the loop used to end with that evaluation and a division that made no progress: 1.7 divisions
# per root on Monza 10^5 at 300 kW, now 1.1). Measured side by side: the driving pass 38.8 -> 31.6
# ns/pt sequential, 20.5 -> 17.2 with 2 threads; the profile moved by at most 3.7e-13 (rounding
# carried along the chain), the lap time by 4e-14.
CONVERGED_STEP = 2.0**-30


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
