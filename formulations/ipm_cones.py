"""The cone algebra of formulations/ipm.py, compiled: vectors over G's rows hold n_lin nonnegative
entries, then one triple (x0, x1, x2) per 3-dimensional second-order cone {x0 >= ||(x1, x2)||}.

Jordan product u ∘ v: (u v) on nonnegative entries, (uᵀv, u0 v1 + v0 u1) on a cone; identity e = 1,
(1, 0, 0). Nesterov–Todd scaling of (s, z): W = diag(sqrt(s/z)) on nonnegative entries and
W = beta (2 w wᵀ - J) on a cone, J = diag(1, -1, -1), wᵀJw = 1, with λ = W z = W⁻¹ s
(Vandenberghe 2010, §4: s̄, z̄ normalised, γ, w̄ = (s̄ + J z̄)/(2γ), w = (w̄ + e)/sqrt(2(w̄0 + 1)),
beta = ((sᵀJs)/(zᵀJz))^(1/4)). One loop per operation, each writing into `out` (which may be an
input: every cone reads its entries before it writes them), so that an iteration allocates nothing;
the per-cone helpers (soc_scaling, second_order_term, lin_step, soc_step) are what the method's
three passes over G (formulations/ipm_kkt.py) are made of."""
from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True, inline="always")
def _w_times(w0: float, w1: float, w2: float, beta: float, v0: float, v1: float, v2: float
             ) -> tuple[float, float, float]:
    """W v on one cone."""
    wv = w0 * v0 + w1 * v1 + w2 * v2
    return beta * (2 * w0 * wv - v0), beta * (2 * w1 * wv + v1), beta * (2 * w2 * wv + v2)


@numba.njit(cache=True, inline="always")
def _m_times(w0: float, w1: float, w2: float, v0: float, v1: float, v2: float) -> tuple[float, float, float]:
    """β W⁻¹ v on one cone: β W⁻¹ = 2 Jw wᵀJ - J (no division; the callers scale by 1/β once)."""
    wjv = w0 * v0 - w1 * v1 - w2 * v2
    return 2 * w0 * wjv - v0, -2 * w1 * wjv + v1, -2 * w2 * wjv + v2


@numba.njit(cache=True, inline="always")
def _w_inv_times(w0: float, w1: float, w2: float, inv_beta: float, v0: float, v1: float, v2: float
                 ) -> tuple[float, float, float]:
    """W⁻¹ v on one cone (inv_beta = 1/β)."""
    a0, a1, a2 = _m_times(w0, w1, w2, v0, v1, v2)
    return a0 * inv_beta, a1 * inv_beta, a2 * inv_beta


@numba.njit(cache=True, inline="always")
def w_inv_sq_times(w0: float, w1: float, w2: float, inv_beta_sq: float, v0: float, v1: float, v2: float
                   ) -> tuple[float, float, float]:
    """W⁻² v on one cone (inv_beta_sq = 1/β²)."""
    a0, a1, a2 = _m_times(w0, w1, w2, v0, v1, v2)
    b0, b1, b2 = _m_times(w0, w1, w2, a0, a1, a2)
    return b0 * inv_beta_sq, b1 * inv_beta_sq, b2 * inv_beta_sq


@numba.njit(cache=True, inline="always")
def _lam_divide(l0: float, l1: float, l2: float, v0: float, v1: float, v2: float) -> tuple[float, float, float]:
    """u with λ ∘ u = v on one cone."""
    u0 = (l0 * v0 - l1 * v1 - l2 * v2) / ((l0 - l1) * (l0 + l1) - l2 * l2)
    inv = 1.0 / l0
    return u0, (v1 - u0 * l1) * inv, (v2 - u0 * l2) * inv


@numba.njit(cache=True, inline="always")
def second_order_term(w0: float, w1: float, w2: float, beta: float, z0: float, z1: float, z2: float, ds0: float,
                      ds1: float, ds2: float, dz0: float, dz1: float, dz2: float) -> tuple[float, float, float]:
    """W⁻¹ (λ \\ ((W⁻¹ Δs) ∘ (W Δz))) on one cone, λ = W z: Mehrotra's second-order term as it
    enters the Newton system's right-hand side (the product formed as (β W⁻¹ Δs) ∘ (W Δz / β))."""
    a0, a1, a2 = _m_times(w0, w1, w2, ds0, ds1, ds2)
    c0, c1, c2 = _w_times(w0, w1, w2, 1.0, dz0, dz1, dz2)
    l0, l1, l2 = _w_times(w0, w1, w2, beta, z0, z1, z2)
    u0, u1, u2 = _lam_divide(l0, l1, l2, a0 * c0 + a1 * c1 + a2 * c2, a0 * c1 + c0 * a1, a0 * c2 + c0 * a2)
    return _w_inv_times(w0, w1, w2, 1.0 / beta, u0, u1, u2)


@numba.njit(cache=True, inline="always")
def soc_scaling(s0: float, s1: float, s2: float, z0: float, z1: float, z2: float
                ) -> tuple[bool, float, float, float, float, float]:
    """The NT scaling of one cone: (inside, w0, w1, w2, beta, 1 / det s), det s = sᵀJs (so that
    s⁻¹ = J s / det s). Divisions are reciprocals taken once and multiplied (they, not memory,
    bounded the scaling: 4 per cone)."""
    s_det = (s0 - s1) * (s0 + s1) - s2 * s2
    z_det = (z0 - z1) * (z0 + z1) - z2 * z2
    inside = s_det > 0 and z_det > 0 and s0 > 0 and z0 > 0
    sn, zn = math.sqrt(s_det), math.sqrt(z_det)
    i_s, i_z = 1.0 / sn, 1.0 / zn
    sb0, sb1, sb2 = s0 * i_s, s1 * i_s, s2 * i_s
    zb0, zb1, zb2 = z0 * i_z, z1 * i_z, z2 * i_z
    half_inv_gamma = 0.5 / math.sqrt((1.0 + sb0 * zb0 + sb1 * zb1 + sb2 * zb2) / 2.0)
    wb0, wb1, wb2 = (sb0 + zb0) * half_inv_gamma, (sb1 - zb1) * half_inv_gamma, (sb2 - zb2) * half_inv_gamma
    inv_norm = 1.0 / math.sqrt(2.0 * (wb0 + 1.0))
    return inside, (wb0 + 1.0) * inv_norm, wb1 * inv_norm, wb2 * inv_norm, math.sqrt(sn * i_z), i_s * i_s


@numba.njit(cache=True, inline="always")
def lin_step(x: float, d: float, step: float) -> float:
    """The step to the boundary of one nonnegative entry, if below `step` (x >= 0)."""
    return -x / d if x + step * d < 0 else step


@numba.njit(cache=True, inline="always")
def soc_step(x0: float, x1: float, x2: float, d0: float, d1: float, d2: float, step: float) -> float:
    """min(step, the first positive root of (x0 + a d0)² - ||x1 + a d1||²) on one cone (x inside).
    A cone still inside at `step` needs no root (the segment between two points of a convex cone
    is in it): 41 -> 12 ms over the cones at 10^6 points, measured."""
    y0, y1, y2 = x0 + step * d0, x1 + step * d1, x2 + step * d2
    if y0 >= 0 and (y0 - y1) * (y0 + y1) >= y2 * y2:
        return step
    a = d0 * d0 - d1 * d1 - d2 * d2
    b = 2.0 * (x0 * d0 - x1 * d1 - x2 * d2)
    c = max((x0 - x1) * (x0 + x1) - x2 * x2, 0.0)
    if a > 0 and d0 > 0:
        return step  # d inside the cone
    if a == 0.0:
        return min(step, -c / b) if b < 0 else step
    disc = max(b * b - 4.0 * a * c, 0.0)
    q = -0.5 * (b + math.copysign(math.sqrt(disc), b))
    first = np.inf
    for root in (q / a, c / q if q != 0.0 else np.inf):
        if root > 0:
            first = min(first, root)
    return min(step, first)


@numba.njit(cache=True)
def violation_shifted(v: np.ndarray, shift: float, n_lin: int) -> float:
    """max over cones of how far v + shift e is outside (< 0: that far inside)."""
    worst = -np.inf
    for i in range(n_lin):
        worst = max(worst, -(v[i] + shift))
    for k in range(n_lin, len(v), 3):
        worst = max(worst, math.hypot(v[k + 1], v[k + 2]) - (v[k] + shift))
    return worst


@numba.njit(cache=True)
def violation(v: np.ndarray, n_lin: int) -> float:
    """max over cones of how far v is outside (< 0: that far inside)."""
    return violation_shifted(v, 0.0, n_lin)


@numba.njit(cache=True)
def max_step(x: np.ndarray, d: np.ndarray, n_lin: int, cap: float) -> float:
    """The largest alpha <= cap with x + alpha d in the cone (x inside; cap = inf for none): a ratio
    test on nonnegative entries, the first positive root on a cone (lin_step, soc_step)."""
    step = cap
    for i in range(n_lin):
        step = lin_step(x[i], d[i], step)
    for k in range(n_lin, len(x), 3):
        step = soc_step(x[k], x[k + 1], x[k + 2], d[k], d[k + 1], d[k + 2], step)
    return step


@numba.njit(cache=True)
def nt_scaling(s: np.ndarray, z: np.ndarray, n_lin: int, d_lin: np.ndarray, w_soc: np.ndarray,
               beta: np.ndarray) -> bool:
    """Fill the scaling of (s, z) in place: d_lin = 1 / w_lin² = z / s, and each cone's w, beta
    (soc_scaling); False when an iterate is not strictly inside the cone."""
    for i in range(n_lin):
        if not (s[i] > 0 and z[i] > 0):
            return False
        d_lin[i] = z[i] * (1.0 / s[i])
    for c in range(len(beta)):
        k = n_lin + 3 * c
        inside, w_soc[c, 0], w_soc[c, 1], w_soc[c, 2], beta[c], _ = soc_scaling(s[k], s[k + 1], s[k + 2], z[k],
                                                                                 z[k + 1], z[k + 2])
        if not inside:
            return False
    return True


@numba.njit(cache=True)
def combine(base: np.ndarray, alpha: float, d: np.ndarray, e: np.ndarray, out: np.ndarray) -> None:
    """out = base + alpha d + e (as out = base; axpy(alpha, d, out); axpy(1, e, out)), one pass."""
    for i in range(len(out)):
        out[i] = (base[i] + alpha * d[i]) + e[i]


@numba.njit(cache=True)
def max_abs_diff(u: np.ndarray, v: np.ndarray) -> float:
    """max |u_i - v_i| (0 for none; NaN if any difference is NaN), no temporary."""
    m = 0.0
    for i in range(len(u)):
        a = abs(u[i] - v[i])
        if a > m:
            m = a
        elif a != a:
            return np.nan
    return m


@numba.njit(cache=True)
def axpy(alpha: float, d: np.ndarray, x: np.ndarray) -> None:
    """x += alpha d, in place."""
    for i in range(len(x)):
        x[i] += alpha * d[i]


@numba.njit(cache=True)
def all_finite(v: np.ndarray) -> bool:
    """Whether every entry is finite (one pass, no temporary)."""
    for x in v:
        if not math.isfinite(x):
            return False
    return True


@numba.njit(cache=True)
def max_abs(v: np.ndarray) -> float:
    """max |v_i| (0 for none; NaN if any is NaN), in one pass: numpy's max(abs(v)) made a
    temporary of v's size (32 against 9 ms over the cone rows at 10^6 points, measured)."""
    m = 0.0
    for x in v:
        a = abs(x)
        if a > m:
            m = a
        elif a != a:
            return np.nan
    return m


@numba.njit(cache=True)
def scatter(v: np.ndarray, index: np.ndarray, offset: int, out: np.ndarray) -> None:
    """out[offset + index[i]] = v[i] (no index temporary: at 10^6 points numpy's would be 0.14 GB)."""
    for i in range(len(v)):
        out[offset + index[i]] = v[i]
