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
    columns 0..nb-1 point by point, then border columns), `order` its inverse; the method works in
    that numbering throughout (`to_perm`, `from_perm` at its ends). G is held cone by cone: each
    cone's distinct columns `cols` (permuted numbering, decreasing, -1 padded to k) with its
    dense coefficients (`lin_coef` (n_lin, k) for a nonnegative row, `soc_coef` (n_soc, 3, k) for a
    second-order cone): what the assembly, G x and Gᵀ v read, one pass each. Aeq stays sparse."""

    n_cols: int
    nb: int
    n_border_x: int
    width: int
    pcol: np.ndarray
    order: np.ndarray
    n_lin: int
    n_soc: int
    cols: np.ndarray
    lin_coef: np.ndarray
    soc_coef: np.ndarray
    aeq: sp.csr_matrix

    def to_perm(self, v: np.ndarray) -> np.ndarray:
        """A vector over the columns in the method's numbering."""
        return v[self.order]

    def from_perm(self, v: np.ndarray) -> np.ndarray:
        """Back to conic.build's numbering."""
        return v[self.pcol]

    @property
    def n_eq(self) -> int:
        return self.aeq.shape[0]

    @property
    def n_border(self) -> int:
        return self.n_border_x + self.n_eq

    def g_mul(self, x: np.ndarray) -> np.ndarray:
        """G x (one entry per cone row)."""
        return _g_mul(self.cols, self.lin_coef, self.soc_coef, x)

    def gt_mul(self, v: np.ndarray) -> np.ndarray:
        """Gᵀ v (one entry per column)."""
        return _gt_mul(self.cols, self.lin_coef, self.soc_coef, v, self.n_cols)


def row_split(conic: ConicProblem) -> tuple[np.ndarray, np.ndarray]:
    """(cone rows, zero rows) of conic: the rows of G and of Aeq, each in order."""
    zero = np.concatenate([np.arange(r.start, r.stop) for name, r in conic.blocks.items()
                           if conic.block_cones[name] == "zero"] or [np.zeros(0, dtype=np.int64)]).astype(np.int64)
    keep = np.ones(conic.a.shape[0], dtype=bool)
    keep[zero] = False
    return np.flatnonzero(keep), zero


def structure_of(conic: ConicProblem, n_points: int, closed: bool) -> KKTStructure:
    """Read the layout of `conic` (built by conic.build for a problem of n_points points)."""
    cols = conic.columns
    total = cols["total"]
    stage = np.empty(total, dtype=np.int64)  # the point each column belongs to
    slot = np.empty(total, dtype=np.int64)  # its place within the point's group
    names: list[str] = [name for name in ("b", "r", "t", "p", "q") if name in cols]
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
    if any(dim != 3 for name, dim in conic.cones if name == "soc"):
        raise SolverError("structured solver: only 3-dimensional second-order cones are supported")
    cone_rows, zero = row_split(conic)
    csr = conic.csr
    g = csr[cone_rows] if len(zero) else csr
    n_soc = sum(1 for name, dim in conic.cones if name == "soc")
    n_lin = g.shape[0] - 3 * n_soc
    indptr, indices, data = g.indptr.astype(np.int64), g.indices.astype(np.int64), g.data.astype(float)
    k = _max_columns(indptr, indices, n_lin, n_soc)
    cone_cols = np.full((n_lin + n_soc, k), -1, dtype=np.int64)
    lin_coef, soc_coef = np.zeros((n_lin, k)), np.zeros((n_soc, 3, k))
    _fill_blocks(indptr, indices, data, n_lin, pcol, cone_cols, lin_coef, soc_coef)
    # int32: the products and the assembly stream these every pass (int64 was 1/3 of their bytes)
    cone_cols = np.where(cone_cols >= 0, pcol[np.maximum(cone_cols, 0)], -1).astype(np.int32)
    width = _band_width(cone_cols, nb)
    if width > MAX_BAND:
        raise SolverError(f"structured solver: the rows couple columns {width} apart in point order "
                          f"(at most {MAX_BAND} for the per-point structure of MODEL.md §9); not this problem family")
    order = np.argsort(pcol)
    return KKTStructure(total, nb, int(border.sum()), width, pcol, order, n_lin, n_soc, cone_cols, lin_coef, soc_coef,
                        csr[zero][:, order].tocsr())


@numba.njit(cache=True, inline="always")
def _cone_rows(c: int, n_lin: int) -> tuple[int, int]:
    return (c, c + 1) if c < n_lin else (n_lin + 3 * (c - n_lin), n_lin + 3 * (c - n_lin) + 3)


@numba.njit(cache=True)
def _max_columns(indptr: np.ndarray, indices: np.ndarray, n_lin: int, n_soc: int) -> int:
    """The most distinct columns one cone touches."""
    k = 1
    seen = np.empty(indptr[-1] - indptr[0] + 1, dtype=np.int64)
    for c in range(n_lin + n_soc):
        r0, r1 = _cone_rows(c, n_lin)
        count = 0
        for e in range(indptr[r0], indptr[r1]):
            new = True
            for a in range(count):
                if seen[a] == indices[e]:
                    new = False
                    break
            if new:
                seen[count] = indices[e]
                count += 1
        k = max(k, count)
    return k


@numba.njit(cache=True)
def _fill_blocks(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray, n_lin: int, pcol: np.ndarray,
                 cone_cols: np.ndarray, lin_coef: np.ndarray, soc_coef: np.ndarray) -> None:
    """Each cone's distinct columns in decreasing pcol and its dense coefficients (duplicates summed)."""
    k = cone_cols.shape[1]
    for c in range(cone_cols.shape[0]):
        r0, r1 = _cone_rows(c, n_lin)
        count = 0
        for e in range(indptr[r0], indptr[r1]):  # insert each new column, keeping decreasing pcol
            j = indices[e]
            new = True
            for a in range(count):
                if cone_cols[c, a] == j:
                    new = False
                    break
            if not new:
                continue
            at = count
            while at > 0 and pcol[cone_cols[c, at - 1]] < pcol[j]:
                cone_cols[c, at] = cone_cols[c, at - 1]
                at -= 1
            cone_cols[c, at] = j
            count += 1
        for r in range(r0, r1):
            for e in range(indptr[r], indptr[r + 1]):
                a = 0
                while a < k - 1 and cone_cols[c, a] != indices[e]:
                    a += 1
                if c < n_lin:
                    lin_coef[c, a] += data[e]
                else:
                    soc_coef[c - n_lin, r - r0, a] += data[e]


@numba.njit(cache=True)
def _band_width(cone_cols: np.ndarray, nb: int) -> int:
    """Largest distance between two band columns that one cone touches (permuted numbering)."""
    width = 0
    for c in range(cone_cols.shape[0]):
        lo, hi = nb, -1
        for a in range(cone_cols.shape[1]):
            j = cone_cols[c, a]
            if 0 <= j < nb:
                lo = min(lo, j)
                hi = max(hi, j)
        if hi >= 0:
            width = max(width, hi - lo)
    return width


@numba.njit(cache=True)
def _g_mul(cone_cols: np.ndarray, lin_coef: np.ndarray, soc_coef: np.ndarray, x: np.ndarray) -> np.ndarray:
    """G x. Serial: with prange it was 4x slower beside a busy second core (a sweep's other
    worker), measured at 10^5 points; serial it is within 1.3x of scipy's CSR product."""
    n_lin, n_soc, k = lin_coef.shape[0], soc_coef.shape[0], cone_cols.shape[1]
    out = np.empty(n_lin + 3 * n_soc)
    for c in range(n_lin):
        acc = 0.0
        for a in range(k):
            j = cone_cols[c, a]
            if j >= 0:
                acc += lin_coef[c, a] * x[j]
        out[c] = acc
    xs = np.zeros(k)
    for c in range(n_soc):
        for a in range(k):
            j = cone_cols[n_lin + c, a]
            xs[a] = x[j] if j >= 0 else 0.0
        for r in range(3):
            acc = 0.0
            for a in range(k):
                acc += soc_coef[c, r, a] * xs[a]
            out[n_lin + 3 * c + r] = acc
    return out


@numba.njit(cache=True)
def _gt_mul(cone_cols: np.ndarray, lin_coef: np.ndarray, soc_coef: np.ndarray, v: np.ndarray,
            n_cols: int) -> np.ndarray:
    n_lin, n_soc, k = lin_coef.shape[0], soc_coef.shape[0], cone_cols.shape[1]
    out = np.zeros(n_cols)
    for c in range(n_lin):
        for a in range(k):
            j = cone_cols[c, a]
            if j >= 0:
                out[j] += lin_coef[c, a] * v[c]
    for c in range(n_soc):
        base = n_lin + 3 * c
        for a in range(k):
            j = cone_cols[n_lin + c, a]
            if j >= 0:
                out[j] += soc_coef[c, 0, a] * v[base] + soc_coef[c, 1, a] * v[base + 1] + soc_coef[c, 2, a] * v[base + 2]
    return out


@numba.njit(cache=True, inline="always")
def soc_inv_sq(w: np.ndarray, beta: float, out: np.ndarray) -> None:
    """out = (WᵀW)⁻¹ = W⁻² for the NT scaling W = beta (2 w wᵀ - J) (wᵀJw = 1): with u = Jw,
    W⁻² = (4 (wᵀw) u uᵀ - 2 u wᵀ - 2 w uᵀ + I) / beta²."""
    w0, w1, w2 = w[0], w[1], w[2]
    u0, u1, u2 = w0, -w1, -w2
    f = 4.0 * (w0 * w0 + w1 * w1 + w2 * w2)
    ib = 1.0 / (beta * beta)
    out[0, 0] = (f * u0 * u0 - 4.0 * u0 * w0 + 1.0) * ib
    out[1, 1] = (f * u1 * u1 - 4.0 * u1 * w1 + 1.0) * ib
    out[2, 2] = (f * u2 * u2 - 4.0 * u2 * w2 + 1.0) * ib
    out[0, 1] = out[1, 0] = (f * u0 * u1 - 2.0 * (u0 * w1 + w0 * u1)) * ib
    out[0, 2] = out[2, 0] = (f * u0 * u2 - 2.0 * (u0 * w2 + w0 * u2)) * ib
    out[1, 2] = out[2, 1] = (f * u1 * u2 - 2.0 * (u1 * w2 + w1 * u2)) * ib


@numba.njit(cache=True)
def assemble(cone_cols: np.ndarray, lin_coef: np.ndarray, soc_coef: np.ndarray,
             d_lin: np.ndarray, w_soc: np.ndarray, beta_soc: np.ndarray, delta: float, nb: int,
             ab: np.ndarray, border: np.ndarray) -> None:
    """H = Gᵀ M G + delta I into the band `ab` (nb, width + 1: ab[c2, c1 - c2] = H[c1, c2]) and the
    border rows `border` (n_border_x, nb + n_border_x: border[c1 - nb, c2]), both overwritten: a
    nonnegative row contributes d a aᵀ, a second-order cone C_cᵀ W_c⁻² C_c (C_c its dense 3 x k
    block). A cone's columns are in
    decreasing order, so (a, b >= a) is always the lower triangle."""
    ab[:, :] = 0.0
    border[:, :] = 0.0
    ab[:, 0] = delta
    for k in range(border.shape[0]):
        border[k, nb + k] = delta
    n_lin, n_soc, kk = lin_coef.shape[0], soc_coef.shape[0], cone_cols.shape[1]
    for c in range(n_lin):
        d = d_lin[c]
        for a in range(kk):
            ja = cone_cols[c, a]
            if ja < 0:
                break
            va = lin_coef[c, a] * d
            for b in range(a, kk):
                jb = cone_cols[c, b]
                if jb < 0:
                    break
                c1, c2 = ja, jb  # c1 >= c2: the lower triangle, in the band or the border
                if c1 < nb:
                    ab[c2, c1 - c2] += va * lin_coef[c, b]
                else:
                    border[c1 - nb, c2] += va * lin_coef[c, b]
    m = np.empty((3, 3))
    mc = np.empty((3, kk))
    for c in range(n_soc):
        soc_inv_sq(w_soc[c], beta_soc[c], m)
        for r in range(3):
            for b in range(kk):
                mc[r, b] = m[r, 0] * soc_coef[c, 0, b] + m[r, 1] * soc_coef[c, 1, b] + m[r, 2] * soc_coef[c, 2, b]
        for a in range(kk):
            ja = cone_cols[n_lin + c, a]
            if ja < 0:
                break
            for b in range(a, kk):
                jb = cone_cols[n_lin + c, b]
                if jb < 0:
                    break
                val = soc_coef[c, 0, a] * mc[0, b] + soc_coef[c, 1, a] * mc[1, b] + soc_coef[c, 2, a] * mc[2, b]
                c1, c2 = ja, jb
                if c1 < nb:
                    ab[c2, c1 - c2] += val
                else:
                    border[c1 - nb, c2] += val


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
    """In place: x <- (L Lᵀ)⁻¹ x for the factor in ab (band_cholesky's layout); x of shape (n,).
    The forward sweep in dot-product form (each x_j accumulated in a register from the w before
    it), the backward one likewise."""
    n, w = ab.shape[0], ab.shape[1] - 1
    for j in range(n):  # L y = x
        acc = x[j]
        for i in range(1, min(w, j) + 1):
            acc -= ab[j - i, i] * x[j - i]
        x[j] = acc * ab[j, 0]
    for j in range(n - 1, -1, -1):  # Lᵀ x = y
        acc = x[j]
        for i in range(1, min(w, n - 1 - j) + 1):
            acc -= ab[j, i] * x[j + i]
        x[j] = acc * ab[j, 0]


class KKTSolver:
    """The factorised Newton system of one iteration (MODEL.md §9): `solve(f, g)` returns
    (dx, dy) for [[H, Aeqᵀ], [Aeq, 0]] [dx; dy] = [f; g], f and dx in the structure's numbering."""

    def __init__(self, st: KKTStructure, d_lin: np.ndarray, w_soc: np.ndarray, beta_soc: np.ndarray,
                 delta: float) -> None:
        self.st = st
        nb, kx = st.nb, st.n_border_x
        self.ab = np.empty((nb, st.width + 1))
        rows = np.empty((kx, nb + kx))
        assemble(st.cols, st.lin_coef, st.soc_coef, d_lin, w_soc, beta_soc, delta, nb, self.ab, rows)
        k = st.n_border
        # E (nb, k): the band rows of the border columns: x-border columns, then Aeq's rows transposed
        e = np.zeros((nb, k))
        f = np.zeros((k, k))
        e[:, :kx] = rows[:, :nb].T
        f[:kx, :kx] = np.tril(rows[:, nb:])
        f[:kx, :kx] += np.tril(f[:kx, :kx], -1).T
        aeq = st.aeq
        for r in range(st.n_eq):
            for at in range(aeq.indptr[r], aeq.indptr[r + 1]):
                c, v = aeq.indices[at], aeq.data[at]
                if c < nb:
                    e[c, kx + r] += v
                else:
                    f[c - nb, kx + r] += v
                    f[kx + r, c - nb] += v
        self.bumped = band_cholesky(self.ab)
        self.e = e
        if k:
            # B⁻¹ E column by column (one pass over the factor for k columns at once was slower: 24
            # against 2 x 9.6 ms at 10^5 points, its inner loop over k not vectorised)
            cols = np.array(e.T)
            for col in cols:
                band_solve(self.ab, col)
            self.x = cols.T
            self.schur = f - e.T @ self.x
        self.stable = (self.bumped == 0 and bool(np.all(np.isfinite(self.ab)))
                       and (k == 0 or bool(np.all(np.isfinite(self.schur)))))

    def solve(self, f: np.ndarray, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        st = self.st
        nb, kx = st.nb, st.n_border_x
        u = f[:nb].copy()
        band_solve(self.ab, u)
        v = np.zeros(0)
        if st.n_border:
            rhs = np.concatenate([f[nb:], g]) - self.e.T @ u
            v = np.linalg.solve(self.schur, rhs)
            u -= self.x @ v
        return np.concatenate([u, v[:kx]]), v[kx:]
