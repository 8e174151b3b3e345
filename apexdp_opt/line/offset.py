"""A line as offsets n_i along the band's normals (MODEL.md §11): its exact geometry on the grid
and its linearisation about n = 0, as sparse banded operators.

On the grid of equal steps h the derivatives are central differences, n'_i = (n_{i+1} − n_{i−1})/(2h)
and n''_i = (n_{i+1} − 2 n_i + n_{i−1})/h² (periodic on a closed band). An open band has no
curvature row at its two ends (§2: an open line's end curvature is 0), so its operators have N − 2
rows, for points 1 … N − 2.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from collections.abc import Callable

from .band import Band

# The step of the coloured central differences in `stencil_jacobian` [m]: the geometry's rounding
# (coordinates ~1e3 m, an ulp ~1e-13 m, over h² ~ 1-4 m²) is ~1e-10 of its derivatives at this step.
JACOBIAN_STEP_M = 1e-6


def curvature_rows(band: Band) -> np.ndarray:
    """The grid points that carry a curvature row: all N closed, 1 … N − 2 open."""
    return np.arange(band.n) if band.closed else np.arange(1, band.n - 1)


def difference_operators(band: Band) -> tuple[sp.csr_matrix, sp.csr_matrix]:
    """(D1, D2): first and second central differences [1/m, 1/m²], shape (rows, N) with rows =
    `curvature_rows`; tridiagonal (plus the two corner entries on a closed band)."""
    n, h, rows = band.n, band.step_m, curvature_rows(band)
    prev, nxt = (rows - 1) % n, (rows + 1) % n
    r = np.arange(len(rows))
    d1 = sp.csr_matrix((np.concatenate([np.full(len(r), -0.5 / h), np.full(len(r), 0.5 / h)]),
                        (np.concatenate([r, r]), np.concatenate([prev, nxt]))), shape=(len(r), n))
    d2 = sp.csr_matrix((np.concatenate([np.full(len(r), 1 / h ** 2), np.full(len(r), -2 / h ** 2),
                                        np.full(len(r), 1 / h ** 2)]),
                        (np.concatenate([r, r, r]), np.concatenate([prev, rows, nxt]))), shape=(len(r), n))
    return d1, d2


def linear_curvature(band: Band) -> tuple[sp.csr_matrix, np.ndarray]:
    """(M, κ_0) with κ ≈ κ_0 + M n, the curvature linearised about n = 0 [1/m]: κ_0 = κ_c and
    M = diag(κ_c²) + D2 on the curvature rows (MODEL.md §11)."""
    rows = curvature_rows(band)
    kc = band.curvature_per_m
    _, d2 = difference_operators(band)
    diag = sp.csr_matrix((kc[rows] ** 2, (np.arange(len(rows)), rows)), shape=d2.shape)
    return (d2 + diag).tocsr(), kc[rows].copy()


def exact_geometry(band: Band, offset_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(σ', κ) on the curvature rows: the line's arc-length rate ds_line/ds [-] and its signed
    curvature [1/m] from the exact formula of MODEL.md §11,
    κ = [(1 − nκ_c)² κ_c + (1 − nκ_c) n'' + 2 n'² κ_c + n n' κ_c'] / σ'³, σ' = √((1 − nκ_c)² + n'²),
    with n', n'' the grid's central differences. Valid while n κ_c < 1 (the band refuses others)."""
    n = np.asarray(offset_m, dtype=float)
    rows = curvature_rows(band)
    d1, d2 = difference_operators(band)
    kc, dkc, nn = band.curvature_per_m[rows], band.curvature_slope_per_m2[rows], n[rows]
    n1, n2 = d1 @ n, d2 @ n
    a = 1 - nn * kc
    sigma = np.sqrt(a * a + n1 * n1)
    kappa = (a * a * kc + a * n2 + 2 * n1 * n1 * kc + nn * n1 * dkc) / sigma ** 3
    return sigma, kappa


def linearisation_error(band: Band, offset_m: np.ndarray) -> float:
    """max |κ_exact − κ_linear| [1/m] over the curvature rows: how far the convex objectives'
    curvature is from the solution's own."""
    m, k0 = linear_curvature(band)
    return float(np.max(np.abs(exact_geometry(band, offset_m)[1] - (k0 + m @ offset_m)), initial=0.0))


def stencil_jacobian(func: Callable[[np.ndarray], np.ndarray], x: np.ndarray, out_point: np.ndarray,
                     closed: bool) -> sp.csr_matrix:
    """The Jacobian of `func` at x, shape (len(out_point), len(x)), for a func whose output r depends
    on x only at points out_point[r] − 1, out_point[r], out_point[r] + 1 (wrapping when closed): central
    differences, one evaluation pair per colour (every third point; a closed lap's last one or two
    points their own colours), JACOBIAN_STEP_M."""
    n = len(x)
    full = 3 * (n // 3) if closed else n
    colour = np.arange(n) % 3
    colour[full:] = 3 + np.arange(n - full)
    rows, cols, vals = [], [], []
    for c in range(int(colour.max()) + 1):
        pick = colour == c
        delta = np.where(pick, JACOBIAN_STEP_M, 0.0)
        change = (func(x + delta) - func(x - delta)) / (2 * JACOBIAN_STEP_M)
        for off in (-1, 0, 1):  # which perturbed point sits in output r's stencil
            source = out_point + off
            source = source % n if closed else source
            ok = (source >= 0) & (source < n)
            ok[ok] &= pick[source[ok]]
            r = np.flatnonzero(ok)
            rows.append(r)
            cols.append(source[r])
            vals.append(change[r])
    return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                         shape=(len(out_point), n))


def curvature_jacobian(band: Band, offset_m: np.ndarray) -> sp.csr_matrix:
    """∂κ_exact/∂n [1/m²] on the curvature rows (exact_geometry), shape (rows, N), tridiagonal."""
    return stencil_jacobian(lambda n: exact_geometry(band, n)[1], offset_m, curvature_rows(band), band.closed)
