"""The Newton system of formulations/ipm.py in O(n) (MODEL.md §9): its structure read off the conic
rows once, then per iteration the normal matrix assembled, factorised and solved, all compiled.

    [[H, Aeqᵀ], [Aeq, 0]] [dx; dy] = [f; g],   H = Gᵀ M G + δ I,   M = (WᵀW)⁻¹ per cone

G holds the nonnegative and second-order rows of conic.build, Aeq its zero-cone rows (an exact start).

**Structure.** Columns are ordered point by point: (b_i, r_i) then segment i's own t_i, p_i, q_i (the
segment leaving point i). Every cone of conic.build touches one point or one segment's clique
{b_i, r_i, b_j, r_j, t_k, p_k, q_k} with j = i + 1, so in this order H is a band matrix of half-width
<= 5 (a 2 x 2 coupling between neighbouring points, each segment's 3 x 3 block between them).
Eliminating t_k, p_k, q_k right after (b_k, r_k), as a band Cholesky does in this order, is the
per-segment Schur complement of §9: its fill stays inside the band, and what it leaves is the
block-tridiagonal system in the points. A closed lap's last segment couples point n-1 with point
0: (b_0, r_0) are then a border (columns after the band), and so are the rows of Aeq. The band is
factorised once per iteration; the border (at most 3 columns) by its Schur complement
S = F - Eᵀ B⁻¹ E, a small dense solve. Work and memory O(n).

The structure is read off A's sparsity and the block layout (`ConicProblem.columns`): a row that
couples columns more than MAX_BAND apart in this order (not this problem family) is refused with an
error naming it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
import scipy.sparse as sp

from ..errors import SolverError
from .conic import ConicProblem

MAX_BAND = 8  # the §5/§7 rows need 5; a wider band means a matrix this solver was not written for


@dataclass(frozen=True)
class KKTStructure:
    """How one conic problem's Newton system is laid out: `pcol[j]` is column j's place (band
    columns 0..nb-1 point by point, then border columns), G and Aeq by rows with permuted columns."""

    n_cols: int
    nb: int
    n_border_x: int
    n_eq: int
    width: int
    pcol: np.ndarray
    g_indptr: np.ndarray
    g_indices: np.ndarray  # permuted column of each entry
    g_data: np.ndarray
    n_lin: int
    n_soc: int
    eq_indptr: np.ndarray
    eq_indices: np.ndarray
    eq_data: np.ndarray

    @property
    def n_border(self) -> int:
        return self.n_border_x + self.n_eq


def structure_of(conic: ConicProblem, n_points: int, closed: bool) -> KKTStructure:
    """Read the layout of `conic` (built by conic.build for a problem of n_points points)."""
    cols = conic.columns
    total = cols["total"]
    stage = np.empty(total, dtype=np.int64)  # the point each column belongs to
    slot = np.empty(total, dtype=np.int64)  # its place within the point's group
    names = [name for name in ("b", "r", "t", "p", "q") if name in cols]
    bounds = sorted((cols[name], name) for name in names) + [(total, "")]
    for (start, name), (stop, _) in zip(bounds[:-1], bounds[1:], strict=True):
        stage[start:stop] = np.arange(stop - start)
        slot[start:stop] = names.index(name)
    if stage.max(initial=0) >= n_points:
        raise SolverError("structured solver: a variable block is longer than the number of points")
    border = (stage == 0) & (slot < (2 if "r" in cols else 1)) if closed else np.zeros(total, dtype=bool)
    order = np.lexsort((slot, stage))  # point by point, slot by slot
    band_order = order[~border[order]]
    border_order = order[border[order]]
    pcol = np.empty(total, dtype=np.int64)
    pcol[band_order] = np.arange(len(band_order))
    pcol[border_order] = len(band_order) + np.arange(len(border_order))
    nb = len(band_order)
    zero_rows = np.concatenate([np.arange(r.start, r.stop) for name, r in conic.blocks.items()
                                if conic.block_cones[name] == "zero"] or [np.zeros(0, dtype=np.int64)])
    csr = conic.csr
    keep = np.ones(csr.shape[0], dtype=bool)
    keep[zero_rows] = False
    g = csr[np.flatnonzero(keep)] if len(zero_rows) else csr
    n_soc = sum(1 for name, dim in conic.cones if name == "soc")
    n_lin = g.shape[0] - 3 * n_soc
    if any(dim != 3 for name, dim in conic.cones if name == "soc"):
        raise SolverError("structured solver: only 3-dimensional second-order cones are supported")
    g_pc = pcol[g.indices]
    width = _band_width(g.indptr, g_pc, n_lin, n_soc, nb)
    if width > MAX_BAND:
        raise SolverError(f"structured solver: the rows couple columns {width} apart in point order "
                          f"(at most {MAX_BAND} for the per-point structure of MODEL.md §9); not this problem family")
    eq = csr[zero_rows]
    return KKTStructure(total, nb, int(border.sum()), len(zero_rows), width, pcol, g.indptr.astype(np.int64),
                        g_pc, g.data.astype(float), n_lin, n_soc, eq.indptr.astype(np.int64),
                        pcol[eq.indices], eq.data.astype(float))


@numba.njit(cache=True)
def _band_width(indptr: np.ndarray, pc: np.ndarray, n_lin: int, n_soc: int, nb: int) -> int:
    """Largest distance between two band columns that one cone (a row, or three rows) touches."""
    width = 0
    n_cones = n_lin + n_soc
    for c in range(n_cones):
        r0, r1 = (c, c + 1) if c < n_lin else (n_lin + 3 * (c - n_lin), n_lin + 3 * (c - n_lin) + 3)
        lo, hi = nb, -1
        for e in range(indptr[r0], indptr[r1]):
            if pc[e] < nb:
                lo = min(lo, pc[e])
                hi = max(hi, pc[e])
        if hi >= 0:
            width = max(width, hi - lo)
    return width


@numba.njit(cache=True)
def soc_inv_sq(w: np.ndarray, beta: float, out: np.ndarray) -> None:
    """out = (WᵀW)⁻¹ = W⁻² for the NT scaling W = beta (2 w wᵀ - J) (wᵀJw = 1): with u = Jw,
    W⁻² = (4 (wᵀw) u uᵀ - 2 u wᵀ - 2 w uᵀ + I) / beta²."""
    u0, u1, u2 = w[0], -w[1], -w[2]
    ww = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    u = (u0, u1, u2)
    inv_b2 = 1.0 / (beta * beta)
    for a in range(3):
        for b in range(3):
            out[a, b] = (4.0 * ww * u[a] * u[b] - 2.0 * u[a] * w[b] - 2.0 * w[a] * u[b] + (1.0 if a == b else 0.0)) * inv_b2


@numba.njit(cache=True)
def _add(ab: np.ndarray, border: np.ndarray, nb: int, c1: int, c2: int, val: float) -> None:
    """H[c1, c2] += val for c1 >= c2: the band (lower, by columns: ab[c2, c1 - c2]) or the border
    (`border` rows nb.., columns: band and border columns)."""
    if c1 < nb:
        ab[c2, c1 - c2] += val
    else:
        border[c1 - nb, c2] += val


@numba.njit(cache=True)
def assemble(st_indptr: np.ndarray, st_pc: np.ndarray, st_data: np.ndarray, n_lin: int, n_soc: int,
             d_lin: np.ndarray, w_soc: np.ndarray, beta_soc: np.ndarray, delta: float, nb: int,
             ab: np.ndarray, border: np.ndarray) -> None:
    """H = Gᵀ M G + delta I into the band `ab` (nb, width + 1) and the border rows `border`
    (n_border_x, nb + n_border_x), both overwritten: a nonnegative row contributes d (a aᵀ), a
    second-order cone G_cᵀ W_c⁻² G_c. Only the lower triangle is formed."""
    ab[:, :] = 0.0
    border[:, :] = 0.0
    ab[:, 0] = delta
    for k in range(border.shape[0]):
        border[k, nb + k] = delta
    for r in range(n_lin):
        d = d_lin[r]
        for e1 in range(st_indptr[r], st_indptr[r + 1]):
            c1, v1 = st_pc[e1], st_data[e1] * d
            for e2 in range(st_indptr[r], st_indptr[r + 1]):
                c2 = st_pc[e2]
                if c1 >= c2:
                    _add(ab, border, nb, c1, c2, v1 * st_data[e2])
    m = np.empty((3, 3))
    for c in range(n_soc):
        soc_inv_sq(w_soc[c], beta_soc[c], m)
        base = n_lin + 3 * c
        for a in range(3):
            for e1 in range(st_indptr[base + a], st_indptr[base + a + 1]):
                c1, v1 = st_pc[e1], st_data[e1]
                for b in range(3):
                    mab = m[a, b] * v1
                    for e2 in range(st_indptr[base + b], st_indptr[base + b + 1]):
                        c2 = st_pc[e2]
                        if c1 >= c2:
                            _add(ab, border, nb, c1, c2, mab * st_data[e2])


@numba.njit(cache=True)
def band_cholesky(ab: np.ndarray) -> int:
    """In place: the lower band Cholesky factor of the symmetric positive definite band matrix in
    ab, stored by columns (ab[j, d] = H[j + d, j], half-width ab.shape[1] - 1, each column's band
    contiguous); the diagonal is stored inverted (1 / L_jj: the solves multiply, a division costs
    as much as the rest of a row). A pivot that is not positive (a matrix the regularisation did
    not keep definite) is replaced by 1e-300 and counted; the count is returned (the caller treats
    any as a failure)."""
    n, w = ab.shape[0], ab.shape[1] - 1
    bumped = 0
    for j in range(n):
        ajj = ab[j, 0]
        if not ajj > 1e-300:
            ajj = 1e-300
            bumped += 1
        inv = 1.0 / np.sqrt(ajj)
        ab[j, 0] = inv
        m = min(w, n - 1 - j)
        for i in range(1, m + 1):
            ab[j, i] *= inv
        # the trailing update: column j's contribution to the next m columns (the Schur complement)
        for k in range(1, m + 1):
            lk = ab[j, k]
            if lk != 0.0:
                for i in range(k, m + 1):
                    ab[j + k, i - k] -= ab[j, i] * lk
    return bumped


@numba.njit(cache=True)
def band_solve(ab: np.ndarray, x: np.ndarray) -> None:
    """In place: x <- (L Lᵀ)⁻¹ x for the factor in ab (band_cholesky's layout); x of shape (n,)."""
    n, w = ab.shape[0], ab.shape[1] - 1
    for j in range(n):  # L y = x
        xj = x[j] * ab[j, 0]
        x[j] = xj
        for i in range(1, min(w, n - 1 - j) + 1):
            x[j + i] -= ab[j, i] * xj
    for j in range(n - 1, -1, -1):  # Lᵀ x = y
        acc = x[j]
        for i in range(1, min(w, n - 1 - j) + 1):
            acc -= ab[j, i] * x[j + i]
        x[j] = acc * ab[j, 0]


class KKTSolver:
    """The factorised Newton system of one iteration (MODEL.md §9): `solve(f, g)` returns
    (dx, dy) for [[H, Aeqᵀ], [Aeq, 0]] [dx; dy] = [f; g], f and dx in the problem's column order."""

    def __init__(self, st: KKTStructure, d_lin: np.ndarray, w_soc: np.ndarray, beta_soc: np.ndarray,
                 delta: float) -> None:
        self.st = st
        nb, kx = st.nb, st.n_border_x
        self.ab = np.empty((nb, st.width + 1))
        rows = np.empty((kx, nb + kx))
        assemble(st.g_indptr, st.g_indices, st.g_data, st.n_lin, st.n_soc, d_lin, w_soc, beta_soc, delta, nb,
                 self.ab, rows)
        k = st.n_border
        # E (nb, k): the band rows of the border columns: x-border columns, then Aeq's rows transposed
        e = np.zeros((nb, k))
        f = np.zeros((k, k))
        e[:, :kx] = rows[:, :nb].T
        f[:kx, :kx] = np.tril(rows[:, nb:])
        f[:kx, :kx] += np.tril(f[:kx, :kx], -1).T
        for r in range(st.n_eq):
            for at in range(st.eq_indptr[r], st.eq_indptr[r + 1]):
                c, v = st.eq_indices[at], st.eq_data[at]
                if c < nb:
                    e[c, kx + r] += v
                else:
                    f[c - nb, kx + r] += v
                    f[kx + r, c - nb] += v
        self.bumped = band_cholesky(self.ab)
        self.e = e
        if k:
            self.x = np.array(e.T)  # B⁻¹ E, one column at a time (rows of its transpose)
            for col in self.x:
                band_solve(self.ab, col)
            self.x = self.x.T
            self.schur = f - e.T @ self.x
        self.stable = (self.bumped == 0 and bool(np.all(np.isfinite(self.ab)))
                       and (k == 0 or bool(np.all(np.isfinite(self.schur)))))

    def solve(self, f: np.ndarray, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        st = self.st
        nb, kx = st.nb, st.n_border_x
        fp = np.empty(st.n_cols)
        fp[st.pcol] = f
        u = fp[:nb].copy()
        band_solve(self.ab, u)
        v = np.zeros(0)
        if st.n_border:
            rhs = np.concatenate([fp[nb:], g]) - self.e.T @ u
            v = np.linalg.solve(self.schur, rhs)
            u -= self.x @ v
        xp = np.concatenate([u, v[:kx]])
        return xp[st.pcol], v[kx:]


def normal_matvec(g: sp.csr_matrix, g_t: sp.csr_matrix, apply_m, v: np.ndarray) -> np.ndarray:
    """Gᵀ M G v (no regularisation): the matrix iterative refinement measures against."""
    return g_t @ apply_m(g @ v)
