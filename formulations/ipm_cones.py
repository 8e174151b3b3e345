"""The cone algebra of formulations/ipm.py, compiled: vectors over G's rows hold n_lin nonnegative
entries, then one triple (x0, x1, x2) per 3-dimensional second-order cone {x0 >= ||(x1, x2)||}.

Jordan product u ∘ v: (u v) on nonnegative entries, (uᵀv, u0 v1 + v0 u1) on a cone; identity e = 1,
(1, 0, 0). Nesterov–Todd scaling of (s, z): W = diag(sqrt(s/z)) on nonnegative entries and
W = beta (2 w wᵀ - J) on a cone, J = diag(1, -1, -1), wᵀJw = 1, with λ = W z = W⁻¹ s
(Vandenberghe 2010, §4: s̄, z̄ normalised, γ, w̄ = (s̄ + J z̄)/(2γ), w = (w̄ + e)/sqrt(2(w̄0 + 1)),
beta = ((sᵀJs)/(zᵀJz))^(1/4)). One loop per operation, each writing into `out` (which may be an
input: every cone reads its entries before it writes them), so that an iteration allocates nothing;
the method's two right-hand sides are one fused pass each (`newton_rhs`, `complementarity_rhs`)."""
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
    test on nonnegative entries, the first positive root of (x0 + a d0)² - ||x1 + a d1||² on a
    cone. An entry or cone still inside at the step found so far needs no division or root (the
    segment between two points of a convex cone is in it): 41 -> 12 ms at 10^6 points, measured."""
    step = cap
    for i in range(n_lin):
        if x[i] + step * d[i] < 0:
            step = -x[i] / d[i]
    for k in range(n_lin, len(x), 3):
        x0, x1, x2, d0, d1, d2 = x[k], x[k + 1], x[k + 2], d[k], d[k + 1], d[k + 2]
        y0, y1, y2 = x0 + step * d0, x1 + step * d1, x2 + step * d2
        if y0 >= 0 and (y0 - y1) * (y0 + y1) >= y2 * y2:
            continue
        a = d0 * d0 - d1 * d1 - d2 * d2
        b = 2.0 * (x0 * d0 - x1 * d1 - x2 * d2)
        c = max((x0 - x1) * (x0 + x1) - x2 * x2, 0.0)
        if a > 0 and d0 > 0:
            continue  # d inside the cone
        if a == 0.0:
            if b < 0:
                step = min(step, -c / b)
            continue
        disc = max(b * b - 4.0 * a * c, 0.0)
        q = -0.5 * (b + math.copysign(math.sqrt(disc), b))
        first = np.inf
        for root in (q / a, c / q if q != 0.0 else np.inf):
            if root > 0:
                first = min(first, root)
        step = min(step, first)
    return step


@numba.njit(cache=True)
def nt_scaling(s: np.ndarray, z: np.ndarray, n_lin: int, d_lin: np.ndarray, w_soc: np.ndarray,
               beta: np.ndarray) -> bool:
    """Fill the scaling of (s, z) in place: d_lin = 1 / w_lin² = z / s, and each cone's w, beta;
    False when an iterate is not strictly inside the cone. Divisions are reciprocals taken once and
    multiplied (they, not memory, bounded these kernels: 4 per cone here, 1 in each kernel below)."""
    for i in range(n_lin):
        if not (s[i] > 0 and z[i] > 0):
            return False
        d_lin[i] = z[i] / s[i]
    for c in range(len(beta)):
        k = n_lin + 3 * c
        s_det = (s[k] - s[k + 1]) * (s[k] + s[k + 1]) - s[k + 2] * s[k + 2]
        z_det = (z[k] - z[k + 1]) * (z[k] + z[k + 1]) - z[k + 2] * z[k + 2]
        if not (s_det > 0 and z_det > 0 and s[k] > 0 and z[k] > 0):
            return False
        sn, zn = math.sqrt(s_det), math.sqrt(z_det)
        i_s, i_z = 1.0 / sn, 1.0 / zn
        sb0, sb1, sb2 = s[k] * i_s, s[k + 1] * i_s, s[k + 2] * i_s
        zb0, zb1, zb2 = z[k] * i_z, z[k + 1] * i_z, z[k + 2] * i_z
        half_inv_gamma = 0.5 / math.sqrt((1.0 + sb0 * zb0 + sb1 * zb1 + sb2 * zb2) / 2.0)
        wb0, wb1, wb2 = (sb0 + zb0) * half_inv_gamma, (sb1 - zb1) * half_inv_gamma, (sb2 - zb2) * half_inv_gamma
        inv_norm = 1.0 / math.sqrt(2.0 * (wb0 + 1.0))
        w_soc[c, 0], w_soc[c, 1], w_soc[c, 2] = (wb0 + 1.0) * inv_norm, wb1 * inv_norm, wb2 * inv_norm
        beta[c] = math.sqrt(sn * i_z)
    return True


@numba.njit(cache=True, inline="always")
def _lam(w_soc: np.ndarray, beta: np.ndarray, z: np.ndarray, c: int, k: int) -> tuple[float, float, float]:
    """λ = W z on cone c (its rows from k)."""
    return _w_times(w_soc[c, 0], w_soc[c, 1], w_soc[c, 2], beta[c], z[k], z[k + 1], z[k + 2])


@numba.njit(cache=True)
def complementarity_rhs(s: np.ndarray, z: np.ndarray, w_soc: np.ndarray, beta: np.ndarray, ds: np.ndarray,
                        dz: np.ndarray, sigma_mu: float, corrector: bool, n_lin: int, out: np.ndarray) -> None:
    """out = -λ ∘ λ (the affine step), or with `corrector` -λ ∘ λ + σμ e - (W⁻¹ Δs) ∘ (W Δz)
    (Mehrotra's combined step, Δs, Δz the affine step's): on a nonnegative entry λ² = s z and the
    product is Δs Δz, on a cone λ = W z and the product (β W⁻¹ Δs) ∘ (W Δz / β), β cancelling."""
    for i in range(n_lin):
        v = -s[i] * z[i]
        if corrector:
            v += sigma_mu - ds[i] * dz[i]
        out[i] = v
    for c in range(w_soc.shape[0]):
        k = n_lin + 3 * c
        l0, l1, l2 = _lam(w_soc, beta, z, c, k)
        o0, o1, o2 = -(l0 * l0 + l1 * l1 + l2 * l2), -2.0 * l0 * l1, -2.0 * l0 * l2
        if corrector:
            w0, w1, w2 = w_soc[c, 0], w_soc[c, 1], w_soc[c, 2]
            a0, a1, a2 = _m_times(w0, w1, w2, ds[k], ds[k + 1], ds[k + 2])
            c0, c1, c2 = _w_times(w0, w1, w2, 1.0, dz[k], dz[k + 1], dz[k + 2])
            o0 += sigma_mu - (a0 * c0 + a1 * c1 + a2 * c2)
            o1 -= a0 * c1 + c0 * a1
            o2 -= a0 * c2 + c0 * a2
        out[k], out[k + 1], out[k + 2] = o0, o1, o2


@numba.njit(cache=True)
def newton_rhs(s: np.ndarray, z: np.ndarray, d_lin: np.ndarray, w_soc: np.ndarray, beta: np.ndarray,
               rz: np.ndarray, d_s: np.ndarray, n_lin: int, out: np.ndarray) -> None:
    """out = W⁻² rz + W⁻¹ (λ \\ d_s): W⁻² c for the c of the Newton system's reduced form
    G Δx - W² Δz = -c, c = rz + W (λ \\ d_s) (on a nonnegative entry W⁻¹ λ⁻¹ = 1 / s). `out` may
    be `d_s`."""
    for i in range(n_lin):
        out[i] = rz[i] * d_lin[i] + d_s[i] / s[i]
    for c in range(len(beta)):
        k = n_lin + 3 * c
        w0, w1, w2 = w_soc[c, 0], w_soc[c, 1], w_soc[c, 2]
        ib = 1.0 / beta[c]
        l0, l1, l2 = _lam(w_soc, beta, z, c, k)
        u0, u1, u2 = _lam_divide(l0, l1, l2, d_s[k], d_s[k + 1], d_s[k + 2])
        a0, a1, a2 = w_inv_sq_times(w0, w1, w2, ib * ib, rz[k], rz[k + 1], rz[k + 2])
        b0, b1, b2 = _w_inv_times(w0, w1, w2, ib, u0, u1, u2)
        out[k], out[k + 1], out[k + 2] = a0 + b0, a1 + b1, a2 + b2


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
