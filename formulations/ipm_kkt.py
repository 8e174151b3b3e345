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
S = F - YᵀY, Y = L⁻¹ E forward-solved in the factorisation's sweep, a small dense solve. Work and
memory O(n). The method's iteration is three passes over G (scale_pass, affine_pass, step_pass),
each in chunks of cones that may run on several threads (_in_phases).

The structure is read off A's sparsity and the block layout (`ConicProblem.columns`): a row that
couples columns more than MAX_BAND apart in this order (not this problem family) is refused with an
error naming it.
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import math

import numba
import numpy as np
import scipy.sparse as sp

from ..errors import SolverError
from .conic import ConicProblem
from .ipm_cones import lin_step, second_order_term, soc_scaling, soc_step, w_inv_sq_times

MAX_BAND = 5  # what the §5/§7 rows need; the band kernels are written for it (a narrower band is padded)
# the most distinct columns one cone of §5/§7 touches (a braking, driving or power row: b_i, b_j and
# a share or t_k; a time cone: t_k, r_i, r_j): the products and the assembly are compiled for it,
# fewer padded with -1 (a constant trip count lets the compiler unroll: 5.2 -> 4.0 ms for Gᵀ v at
# 10^5 points, measured)
CONE_COLUMNS = 3
CHUNKS = 8  # the cones' chunks for the passes (KKTStructure._in_phases): even, and fixed, so that
# results do not depend on the thread count
# below this many band columns one chunk: Monza §7 / time-accel per iteration, one thread against two
# (same session): 10^4 points 13.5 / 6.9 ms against 15.6 / 8.3 (the chunks' calls cost more than a
# second core saves), 10^5 points 129 / 68.9 against 128 / 67.1, 10^6 1317 against 1140 ms
CHUNK_MIN_COLUMNS = 400_000
# The band is factorised from both ends at once (KKTSolver): its upper part T = [0, m) top-down, its
# lower part B = [split, nb) bottom-up, the MAX_BAND columns S = [m, split) between them a border of
# their own, so that each part's fill into S stays in the MAX_BAND rows next to it. T's entries are
# stored by column (ab[j, d] = H[j + d, j]) and B's by row (ab[j, d] = H[j, j - d]): B's rows read
# bottom-up (ab[split:][::-1]) are then the reversed part stored by column, and one kernel factors
# both. (B stored reversed instead, the assembly writing its rows downwards, made the scale pass 22 %
# slower at 10^6 points; a kernel indexing rows either way, the factorisation 97 -> 160 ms: measured.)
# Below SPLIT_MIN_COLUMNS band columns the band is not split: there the parts run one after the
# other (a second thread costs more than it saves: 10^4 points, the factorisation 1.4 ms in one sweep,
# 2.4 ms on two threads), and B's rows written by row cost the scale pass 6 % (P_time at 10^5 points,
# measured). Read by structure_of (KKTStructure.split).
SPLIT_MIN_COLUMNS = CHUNK_MIN_COLUMNS


def band_split(nb: int) -> int:
    """Where B starts (m + MAX_BAND, m = (nb - MAX_BAND) // 2); nb when the band is not split."""
    return nb if nb < max(SPLIT_MIN_COLUMNS, 3 * MAX_BAND) else (nb - MAX_BAND) // 2 + MAX_BAND


@numba.njit(cache=True, inline="always")
def _band_slot(ja: int, jb: int, split: int) -> int:
    """The row of ab holding H[ja, jb] (ja >= jb, both band columns; diagonal ja - jb): column jb's
    above B, row ja's inside it."""
    return jb if jb < split else ja


@dataclass(frozen=True)
class KKTStructure:
    """How one conic problem's Newton system is laid out: `pcol[j]` is column j's place (band
    columns 0..nb-1 point by point, then border columns), `order` its inverse; the method works in
    that numbering throughout (`to_perm`, `from_perm` at its ends). G is held cone by cone: each
    cone's distinct columns `cols` (permuted numbering, decreasing, -1 padded to k) with its
    dense coefficients (`lin_coef` (n_lin, k) for a nonnegative row, `soc_coef` (n_soc, 3, k) for a
    second-order cone): what the assembly, G x and Gᵀ v read, one pass each. Aeq stays sparse.
    The cones are held point by point (`row_order`: G's rows in the method's order, as indices into
    conic.build's cone rows), each family interleaved with the others, so that the columns a pass
    reads or writes stay in cache; in conic.build's block order every family was a pass over x, Gᵀ v
    or the band of its own. `chunks`: the cones cut into ranges for the passes (_chunk_bounds)."""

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
    row_order: np.ndarray
    chunks: np.ndarray
    split: int  # where the band's part B starts (band_split; nb: not split)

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

    @property
    def n_rows(self) -> int:
        return self.n_lin + 3 * self.n_soc

    def g_mul(self, x: np.ndarray, sign: float = 1.0, plus: np.ndarray | None = None,
              minus: np.ndarray | None = None, out: np.ndarray | None = None) -> np.ndarray:
        """sign G x + plus - minus (one entry per cone row), into `out` when given."""
        out = np.empty(self.n_rows) if out is None else out
        _g_mul(self.cols, self.lin_coef, self.soc_coef, x, sign, _NONE if plus is None else plus,
               _NONE if minus is None else minus, out)
        return out

    def gt_mul(self, v: np.ndarray, sign: float = 1.0, base: np.ndarray | None = None,
               out: np.ndarray | None = None) -> np.ndarray:
        """sign (base + Gᵀ v) (one entry per column), into `out` when given."""
        out = np.empty(self.n_cols) if out is None else out
        _gt_mul(self.cols, self.lin_coef, self.soc_coef, v, sign, _NONE if base is None else base, out)
        return out

    def scale_pass(self, alpha: float, ds: np.ndarray, dz: np.ndarray, s: np.ndarray, z: np.ndarray,
                   x: np.ndarray, h: np.ndarray, q: np.ndarray, rx: np.ndarray, w_soc: np.ndarray,
                   beta: np.ndarray, kkt: KKTSolver, u: np.ndarray, f: np.ndarray, gs: np.ndarray, threads: int = 1
                   ) -> tuple[float, float, float, bool]:
        """One pass over G: s += alpha ds, z += alpha dz (none when alpha = 0); the residuals rz = G x + s
        - h (measured, not stored: the other passes form it again from x, s and h) and rx = q + Gᵀ z;
        the cones' NT scaling of (s, z) into (w_soc, beta) (a nonnegative row's d = z / s is formed
        where used); H for it into kkt's buffers; the affine step's u = W⁻² rz - z (W⁻² c, c = rz + W (λ
        \\ -λ∘λ) = rz - s) and f = -rx - Gᵀ u; gs = Gᵀ s⁻¹ (the centring term's, W⁻¹ (λ \\ e) = s⁻¹
        under NT scaling). u may be ds (each cone's ds is read before its u is written). Returns (sᵀz,
        hᵀz (the infeasibility test's), max |rz| (NaN if rz has one), whether (s, z) is strictly inside
        the cone)."""
        nb = self.nb
        _clear_corner(kkt.delta, kkt.corner)
        rx[nb:], f[nb:], gs[nb:] = q[nb:], -q[nb:], 0.0  # the border's columns (the chunks start the band's)
        parts = self._in_phases(_scale_pass, threads, self.cols, self.lin_coef, self.soc_coef, alpha, ds, dz, s, z, x,
                                h, q, rx, w_soc, beta, kkt.delta, self.nb, self.split, kkt.ab, kkt.e, kkt.corner, u, f,
                                gs)
        gap, hz = math.fsum(p[0] for p in parts), math.fsum(p[4] for p in parts)
        worst = math.nan if any(p[2] for p in parts) else max(p[1] for p in parts)
        return gap, hz, worst, all(p[3] for p in parts)

    def affine_pass(self, w_soc: np.ndarray, beta: np.ndarray, dx: np.ndarray, x: np.ndarray, h: np.ndarray,
                    s: np.ndarray, z: np.ndarray, u: np.ndarray, gt: np.ndarray, threads: int = 1) -> float:
        """From the affine step's dx (Δz = W⁻² G dx + u, Δs = -rz - G dx, rz = G x + s - h, formed per
        cone and not stored): the step to the cone's boundary (<= 1); Mehrotra's second-order term
        t = W⁻¹ (λ \\ ((W⁻¹ Δs) ∘ (W Δz))) taken off u in place, and gt = Gᵀ t."""
        gt[self.nb:] = 0.0
        return min(self._in_phases(_affine_pass, threads, self.cols, self.lin_coef, self.soc_coef, w_soc, beta, dx,
                                   x, h, s, z, u, gt))

    def step_pass(self, w_soc: np.ndarray, beta: np.ndarray, dx: np.ndarray, u: np.ndarray, sigma_mu: float,
                  x: np.ndarray, h: np.ndarray, s: np.ndarray, z: np.ndarray, dz: np.ndarray, ds: np.ndarray,
                  accumulate: bool, cap: float, base: np.ndarray | None = None, check: np.ndarray | None = None,
                  threads: int = 1) -> tuple[float, bool]:
        """The combined step's dz = W⁻² G dx + u + σμ s⁻¹, ds = -rz - G dx (rz = G x + s - h) in place, or with
        `accumulate` (a refinement's correction dx) dz += W⁻² G dx, ds -= G dx; with `check` (one
        entry per column) check = base + Gᵀ dz in the same pass. Returns the step to the cone's
        boundary along (ds, dz) (<= cap) and whether dz is finite."""
        if check is not None:
            assert base is not None
            check[self.nb:] = base[self.nb:]
        parts = self._in_phases(_step_pass, threads, self.cols, self.lin_coef, self.soc_coef, w_soc, beta, dx, u,
                                sigma_mu, x, h, s, z, dz, ds, accumulate, _NONE if base is None else base,
                                _NONE if check is None else check, cap)
        return min(p[0] for p in parts), all(p[1] for p in parts)

    def _in_phases(self, kernel: Any, threads: int, *args: Any) -> list[Any]:
        """kernel(*args, *chunk) on each chunk of cones (`chunks`: lin_lo, lin_hi, soc_lo, soc_hi,
        col_lo, col_hi), the even
        chunks first, then the odd ones, whatever the thread count (so that every sum is taken in
        the same order, and results do not depend on it); with threads > 1 each phase's chunks run
        concurrently (no two of a phase touch a common column: see _chunk_bounds). The chunks'
        results in chunk order."""
        order = [*range(0, len(self.chunks), 2), *range(1, len(self.chunks), 2)]
        results: list[Any] = [None] * len(self.chunks)
        if threads <= 1 or len(self.chunks) == 1:
            for t in order:
                results[t] = kernel(*args, *self.chunks[t])
            return results
        pool = _pool(threads)
        half = (len(order) + 1) // 2
        for phase in (order[:half], order[half:]):
            for t, out in zip(phase, pool.map(lambda t: kernel(*args, *self.chunks[t]), phase), strict=True):
                results[t] = out
        return results


_POOLS: dict[int, ThreadPoolExecutor] = {}


def _pool(threads: int) -> ThreadPoolExecutor:
    """A pool of `threads` workers, made once (the passes' kernels release the GIL)."""
    if threads not in _POOLS:
        _POOLS[threads] = ThreadPoolExecutor(max_workers=threads, thread_name_prefix="apexdp-ipm")
    return _POOLS[threads]


_NONE = np.zeros(0)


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
    names: list[str] = [name for name in ("b", "r", "t", "p", "q") if name in cols]
    bounds = sorted((cols[name], name) for name in names) + [(total, "")]
    length = {name: stop - start for (start, name), (stop, _) in zip(bounds[:-1], bounds[1:], strict=True)}
    if max(length.values(), default=0) > n_points:
        raise SolverError("structured solver: a variable block is longer than the number of points")
    # point by point, slot by slot (b, r, t, p, q): a table of (point, slot) -> column, read row by
    # row (O(n); a lexsort of the columns' (point, slot) keys took 0.5 s at 10^6 points)
    table = np.full((max(length.values(), default=0), len(names)), -1, dtype=np.int64)
    for k, name in enumerate(names):
        table[:length[name], k] = cols[name] + np.arange(length[name])
    order = table.ravel()
    order = order[order >= 0]
    n_border_x = (2 if "r" in cols else 1) if closed else 0  # (b_0, r_0): point 0's first slots
    border_order, band_order = order[:n_border_x], order[n_border_x:]
    pcol: np.ndarray = np.empty(total, dtype=_index_type(total))  # (with `order`: 40 MB less at 10^6 points than int64)
    pcol[band_order] = np.arange(len(band_order))
    pcol[border_order] = len(band_order) + np.arange(len(border_order))
    nb = len(band_order)
    # the cones by row block (the list itself has an entry per cone: 4·10^6 at 10^6 points, 1.2 s to walk)
    families = [(conic.blocks[name], conic.block_cones[name]) for name in conic.blocks]
    if any(cone not in ("zero", "nonneg", "soc3") for _, cone in families):
        raise SolverError("structured solver: only nonnegative and 3-dimensional second-order cones are supported")
    soc_start = min((r.start for r, cone in families if cone == "soc3"), default=conic.a.shape[0])
    if any(r.stop > soc_start for r, cone in families if cone != "soc3"):
        raise SolverError("structured solver: the second-order cones must come last (conic.build's block order)")
    n_soc = sum((r.stop - r.start) // 3 for r, cone in families if cone == "soc3")
    cone_rows, zero = row_split(conic)
    if not np.array_equal(zero, np.arange(len(zero))):
        raise SolverError("structured solver: the zero-cone rows must come first (conic.build's block order)")
    csr = conic.csr
    # G's rows are csr's after the zero rows: read in place (copies of them cost 0.7 GB at 10^6 points)
    indptr, indices, data = csr.indptr[len(zero):], csr.indices, csr.data
    n_lin = len(cone_rows) - 3 * n_soc
    k = _max_columns(indptr, indices, n_lin, n_soc)
    if k > CONE_COLUMNS:
        raise SolverError(f"structured solver: a cone touches {k} columns (at most {CONE_COLUMNS} in the rows of "
                          "MODEL.md §5/§7); not this problem family")
    # the cones point by point: each keyed at the first band column it touches, a stable counting
    # sort of the keys, each cone's block written straight into its place (int32 columns: the passes
    # stream these every iteration, int64 was 1/3 of their bytes); 2.9 -> 1.2 s at 10^6 points,
    # where an argsort and reordered copies of the blocks took the time and a copy of them the memory
    keys = _cone_keys(indptr, indices, n_lin, n_lin + n_soc, pcol, nb)
    lin_at, soc_at = _stable_order(keys, 0, n_lin, nb), _stable_order(keys, n_lin, n_lin + n_soc, nb)
    cone_cols: np.ndarray = np.empty((n_lin + n_soc, CONE_COLUMNS), dtype=_index_type(total))
    lin_coef, soc_coef = np.empty((n_lin, CONE_COLUMNS)), np.empty((n_soc, 3, CONE_COLUMNS))
    _fill_blocks(indptr, indices, data, n_lin, pcol, lin_at, soc_at, cone_cols, lin_coef, soc_coef)
    width = _band_width(cone_cols, nb)
    if width > MAX_BAND:
        raise SolverError(f"structured solver: the rows couple columns {width} apart in point order "
                          f"(at most {MAX_BAND} for the per-point structure of MODEL.md §9); not this problem family")
    lin_keys, soc_keys = keys[:n_lin][lin_at], keys[n_lin:][soc_at]
    del keys
    border_keys = np.concatenate([lin_keys, soc_keys])[_touches_border(cone_cols, nb)]
    chunks = _chunk_bounds(lin_keys, soc_keys, border_keys, nb, MAX_BAND)
    order = np.empty(total, dtype=_index_type(total))
    order[pcol] = np.arange(total)  # pcol's inverse
    aeq = csr[zero][:, order].tocsr() if len(zero) else sp.csr_matrix((0, total))  # (an empty one's column
    # permutation took 0.2 s at 10^6 points)
    return KKTStructure(total, nb, n_border_x, width, pcol, order, n_lin, n_soc, cone_cols, lin_coef, soc_coef, aeq,
                        _row_order(lin_at, soc_at, n_lin, _index_type(len(cone_rows))), chunks, band_split(nb))


def _index_type(count: int) -> type:
    """int32 for indices below 2^31 (half the bytes of int64), else int64."""
    return np.int32 if count < 2 ** 31 else np.int64


def _chunk_bounds(lin_keys: np.ndarray, soc_keys: np.ndarray, border_keys: np.ndarray, nb: int, width: int
                  ) -> np.ndarray:
    """CHUNKS ranges of cones (rows: lin_lo, lin_hi, soc_lo, soc_hi, col_lo, col_hi), cut at band
    columns spread
    evenly over the band (the keys sorted; `border_keys` those of the cones that touch a border
    column). A cone keyed at column c touches band columns c .. c + width only, so two chunks with
    one between them touch no common band column or band row of H when each spans more than
    `width` columns, and the border columns are touched only by the first and the last chunk
    (different phases: CHUNKS is even). Where that does not hold (a short band, a cone away from
    both ends on a border column) one chunk, as below CHUNK_MIN_COLUMNS. [col_lo, col_hi): the band
    columns (entries of the Gᵀ vectors, rows of H) a chunk starts before its cones add to them: an
    even chunk its own and the next (odd) chunk's, which no chunk of its phase touches, so that
    the passes need no serial clearing (at 10^6 points 56 ms of H alone per iteration)."""
    cuts = np.linspace(0, nb, CHUNKS + 1).round().astype(np.int64)
    ends = len(border_keys) == 0 or bool(np.all((border_keys < cuts[1]) | (border_keys >= cuts[-2])))
    if nb < max(CHUNKS * 4 * (width + 1), CHUNK_MIN_COLUMNS) or not ends:
        return np.array([[0, len(lin_keys), 0, len(soc_keys), 0, nb]], dtype=np.int64)
    lin, soc = np.searchsorted(lin_keys, cuts), np.searchsorted(soc_keys, cuts)
    lin[-1], soc[-1] = len(lin_keys), len(soc_keys)
    even = np.arange(CHUNKS) % 2 == 0  # an even chunk starts its own band columns and the next chunk's
    start = np.where(even, cuts[:-1], 0)
    stop = np.where(even, cuts[np.minimum(np.arange(CHUNKS) + 2, CHUNKS)], 0)
    return np.column_stack([lin[:-1], lin[1:], soc[:-1], soc[1:], start, stop]).astype(np.int64)


@numba.njit(cache=True, inline="always")
def _cone_rows(c: int, n_lin: int) -> tuple[int, int]:
    return (c, c + 1) if c < n_lin else (n_lin + 3 * (c - n_lin), n_lin + 3 * (c - n_lin) + 3)


@numba.njit(cache=True)
def _max_columns(indptr: np.ndarray, indices: np.ndarray, n_lin: int, n_soc: int) -> int:
    """The most distinct columns one cone touches."""
    k, most = 1, 1
    for c in range(n_lin + n_soc):
        r0, r1 = _cone_rows(c, n_lin)
        most = max(most, indptr[r1] - indptr[r0])
    seen = np.empty(most, dtype=np.int64)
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
def _cone_keys(indptr: np.ndarray, indices: np.ndarray, n_lin: int, n_cones: int, pcol: np.ndarray, nb: int
               ) -> np.ndarray:
    """Each cone's key: the first band column it touches in the method's numbering (0 for a cone on
    border columns only)."""
    keys = np.empty(n_cones, dtype=np.int64)
    for c in range(n_cones):
        r0, r1 = _cone_rows(c, n_lin)
        first = nb
        for e in range(indptr[r0], indptr[r1]):
            first = min(first, pcol[indices[e]])
        keys[c] = first if first < nb else 0
    return keys


@numba.njit(cache=True)
def _stable_order(keys: np.ndarray, lo: int, hi: int, nb: int) -> np.ndarray:
    """The cones lo..hi-1 ordered by key, stably (within a key conic.build's order), as offsets from
    lo: a counting sort (keys in 0..nb-1), the permutation np.argsort(kind="stable") gives."""
    start = np.zeros(nb + 1, dtype=np.int64)
    for c in range(lo, hi):
        start[keys[c] + 1] += 1
    for k in range(nb):
        start[k + 1] += start[k]
    at = np.empty(hi - lo, dtype=np.int64)
    for c in range(lo, hi):
        at[start[keys[c]]] = c - lo
        start[keys[c]] += 1
    return at


@numba.njit(cache=True)
def _fill_blocks(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray, n_lin: int, pcol: np.ndarray,
                 lin_at: np.ndarray, soc_at: np.ndarray, cone_cols: np.ndarray, lin_coef: np.ndarray,
                 soc_coef: np.ndarray) -> None:
    """Row k of the blocks is cone lin_at[k] (nonnegative) or soc_at[k - n_lin] (second-order): its
    distinct columns in the method's numbering, decreasing, -1 padded, and its dense coefficients
    (duplicates summed, 0 padded)."""
    k = cone_cols.shape[1]
    for at in range(cone_cols.shape[0]):
        c = lin_at[at] if at < n_lin else n_lin + soc_at[at - n_lin]
        r0, r1 = _cone_rows(c, n_lin)
        count = 0
        for e in range(indptr[r0], indptr[r1]):  # insert each new column, keeping decreasing order
            j = pcol[indices[e]]
            new = True
            for a in range(count):
                if cone_cols[at, a] == j:
                    new = False
                    break
            if not new:
                continue
            slot = count
            while slot > 0 and cone_cols[at, slot - 1] < j:
                cone_cols[at, slot] = cone_cols[at, slot - 1]
                slot -= 1
            cone_cols[at, slot] = j
            count += 1
        for a in range(count, k):
            cone_cols[at, a] = -1
        if at < n_lin:
            for a in range(k):
                lin_coef[at, a] = 0.0
        else:
            for r in range(3):
                for a in range(k):
                    soc_coef[at - n_lin, r, a] = 0.0
        for r in range(r0, r1):
            for e in range(indptr[r], indptr[r + 1]):
                j = pcol[indices[e]]
                a = 0
                while a < k - 1 and cone_cols[at, a] != j:
                    a += 1
                if at < n_lin:
                    lin_coef[at, a] += data[e]
                else:
                    soc_coef[at - n_lin, r - r0, a] += data[e]


@numba.njit(cache=True)
def _touches_border(cone_cols: np.ndarray, nb: int) -> np.ndarray:
    """Whether each cone touches a border column."""
    out = np.zeros(cone_cols.shape[0], dtype=np.bool_)
    for c in range(cone_cols.shape[0]):
        for a in range(cone_cols.shape[1]):
            out[c] |= cone_cols[c, a] >= nb
    return out


def _row_order(lin_at: np.ndarray, soc_at: np.ndarray, n_lin: int, index: type) -> np.ndarray:
    """G's rows in the method's order as indices into conic.build's cone rows (a cone's three rows
    together)."""
    out: np.ndarray = np.empty(n_lin + 3 * len(soc_at), dtype=index)
    out[:n_lin] = lin_at
    for r in range(3):
        out[n_lin + r::3] = n_lin + 3 * soc_at + r
    return out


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


@numba.njit(cache=True, inline="always")
def _gather(cone_cols: np.ndarray, c: int, x: np.ndarray) -> tuple[float, float, float]:
    """x at cone c's CONE_COLUMNS columns (0 for padding)."""
    j0, j1, j2 = cone_cols[c, 0], cone_cols[c, 1], cone_cols[c, 2]
    return x[j0] if j0 >= 0 else 0.0, x[j1] if j1 >= 0 else 0.0, x[j2] if j2 >= 0 else 0.0


@numba.njit(cache=True, inline="always")
def _lin_row(lin_coef: np.ndarray, c: int, x0: float, x1: float, x2: float) -> float:
    """Nonnegative row c of G times x, from x at its columns (_gather)."""
    return lin_coef[c, 0] * x0 + lin_coef[c, 1] * x1 + lin_coef[c, 2] * x2


@numba.njit(cache=True, inline="always")
def _soc_row(soc_coef: np.ndarray, c: int, r: int, x0: float, x1: float, x2: float) -> float:
    """Row r of cone c of G times x, from x at its columns (_gather)."""
    return soc_coef[c, r, 0] * x0 + soc_coef[c, r, 1] * x1 + soc_coef[c, r, 2] * x2


@numba.njit(cache=True, inline="always")
def _soc_scaled(cone_cols: np.ndarray, soc_coef: np.ndarray, n_lin: int, c: int, w_soc: np.ndarray, beta: np.ndarray,
                v: np.ndarray) -> tuple[float, float, float, float, float, float]:
    """Cone c's three rows of G v and W⁻² of them: (g0, g1, g2, m0, m1, m2)."""
    x0, x1, x2 = _gather(cone_cols, n_lin + c, v)
    g0, g1, g2 = (_soc_row(soc_coef, c, 0, x0, x1, x2), _soc_row(soc_coef, c, 1, x0, x1, x2),
                  _soc_row(soc_coef, c, 2, x0, x1, x2))
    b = beta[c]
    m0, m1, m2 = w_inv_sq_times(w_soc[c, 0], w_soc[c, 1], w_soc[c, 2], 1.0 / (b * b), g0, g1, g2)
    return g0, g1, g2, m0, m1, m2


@numba.njit(cache=True, inline="always")
def _lin_residual(cone_cols: np.ndarray, lin_coef: np.ndarray, c: int, x: np.ndarray, sc: float, h: np.ndarray
                  ) -> float:
    """Nonnegative row c of rz = G x + s - h (sc: s there). One definition for every pass, so that the
    affine and step passes form bit for bit the residual the scale pass measured (rz is not stored:
    144 MB less at 10^6 points)."""
    x0, x1, x2 = _gather(cone_cols, c, x)
    return _lin_row(lin_coef, c, x0, x1, x2) + sc - h[c]


@numba.njit(cache=True, inline="always")
def _soc_residual(cone_cols: np.ndarray, soc_coef: np.ndarray, n_lin: int, c: int, x: np.ndarray, s0: float,
                  s1: float, s2: float, h: np.ndarray) -> tuple[float, float, float]:
    """Cone c's three rows of rz = G x + s - h (s0..s2: s there), as _lin_residual."""
    x0, x1, x2 = _gather(cone_cols, n_lin + c, x)
    at = n_lin + 3 * c
    return (_soc_row(soc_coef, c, 0, x0, x1, x2) + s0 - h[at], _soc_row(soc_coef, c, 1, x0, x1, x2) + s1 - h[at + 1],
            _soc_row(soc_coef, c, 2, x0, x1, x2) + s2 - h[at + 2])


@numba.njit(cache=True, inline="always")
def _lin_scaling(sc: float, zc: float) -> tuple[float, float]:
    """(1 / s, d = z / s = 1 / w²) on a nonnegative row: not stored (48 MB less at 10^6 points), formed
    where used, the same bits in every pass."""
    inv_s = 1.0 / sc
    return inv_s, zc * inv_s


@numba.njit(cache=True, inline="always")
def _scatter_lin(cone_cols: np.ndarray, lin_coef: np.ndarray, c: int, v: float, out: np.ndarray) -> None:
    """out += v · (nonnegative row c of G)ᵀ."""
    for a in range(CONE_COLUMNS):
        j = cone_cols[c, a]
        if j >= 0:
            out[j] += lin_coef[c, a] * v


@numba.njit(cache=True, inline="always")
def _scatter_soc(cone_cols: np.ndarray, soc_coef: np.ndarray, n_lin: int, c: int, v0: float, v1: float, v2: float,
                 out: np.ndarray) -> None:
    """out += (cone c's three rows of G)ᵀ (v0, v1, v2)."""
    for a in range(CONE_COLUMNS):
        j = cone_cols[n_lin + c, a]
        if j >= 0:
            out[j] += soc_coef[c, 0, a] * v0 + soc_coef[c, 1, a] * v1 + soc_coef[c, 2, a] * v2


@numba.njit(cache=True)
def _g_mul(cone_cols: np.ndarray, lin_coef: np.ndarray, soc_coef: np.ndarray, x: np.ndarray, sign: float,
           plus: np.ndarray, minus: np.ndarray, out: np.ndarray) -> None:
    """out = sign G x + plus - minus (`plus`, `minus` empty for none): the nonnegative rows, then
    each cone's three rows from one gather (one loop over all rows, with a divmod per row, took
    8.0 against 5.7 ms at 10^5 points, measured). Serial: the start's products only; the method's
    three passes run in chunks on a thread pool (KKTStructure._in_phases). numba's own threads
    (prange) on the earlier elementwise kernels had cost more than they saved: the whole §7 solve on
    Monza 5.68 against 3.70 s at 10^5 points (OpenMP's threads spin between regions and slow the
    serial band solves), 3.75 with OMP_WAIT_POLICY=PASSIVE (measured 2026-12-18)."""
    n_lin, n_soc = lin_coef.shape[0], soc_coef.shape[0]
    add, sub = len(plus) > 0, len(minus) > 0
    for row in range(n_lin):
        x0, x1, x2 = _gather(cone_cols, row, x)
        acc = sign * _lin_row(lin_coef, row, x0, x1, x2)
        if add:
            acc += plus[row]
        if sub:
            acc -= minus[row]
        out[row] = acc
    for c in range(n_soc):  # a cone's three rows from one gather
        x0, x1, x2 = _gather(cone_cols, n_lin + c, x)
        for r in range(3):
            row = n_lin + 3 * c + r
            acc = sign * _soc_row(soc_coef, c, r, x0, x1, x2)
            if add:
                acc += plus[row]
            if sub:
                acc -= minus[row]
            out[row] = acc


@numba.njit(cache=True, inline="always")
def _assemble_lin(cone_cols: np.ndarray, lin_coef: np.ndarray, c: int, d: float, nb: int, split: int,
                  ab: np.ndarray, e: np.ndarray, corner: np.ndarray) -> None:
    """H += d a aᵀ for nonnegative row c (a its row of G). A cone's columns are in decreasing order,
    so (a, b >= a) is always the lower triangle."""
    for a in range(CONE_COLUMNS):
        ja = cone_cols[c, a]
        if ja < 0:
            break
        va = lin_coef[c, a] * d
        for b in range(a, CONE_COLUMNS):
            jb = cone_cols[c, b]
            if jb < 0:
                break
            val = va * lin_coef[c, b]
            if ja < nb:  # the lower triangle (ja >= jb) in the band, the border's band rows or the corner
                ab[_band_slot(ja, jb, split), ja - jb] += val
            elif jb < nb:
                e[jb, ja - nb] += val
            else:
                corner[ja - nb, jb - nb] += val


# The second-order cones go through the passes in blocks of BLOCK: per cone the indexed work (the
# gathers, the scatters into H and the Gᵀ vectors), per block the cone algebra (NT scaling, H's
# entries, the second-order term) in loops of their own over scratch rows, one per component, which
# the compiler vectorises (4 cones per AVX2 instruction; in the per-cone loop the long dependent
# chains of square roots and divisions ran one cone at a time). Monza §7 at 10^5 points, one thread:
# the scale pass 48 -> 33 ms, the affine pass 18.8 -> 15.3 ms (measured 2026-12-18); results bitwise
# unchanged.
BLOCK = 128
_NT_ROWS = 11  # _nt_block's scratch: s (0..2), z (3..5) in; w (6..8), beta (9), 1/det s (10) out
_H_ROWS = 19  # _soc_h_block's: C_c row-major (0..8), w (9..11), 1/β² (12) in; H's six entries (13..18) out
_T_ROWS = 16  # _second_order_block's: w (0..2), β (3), z (4..6), Δs (7..9), Δz (10..12) in; t (13..15) out


@numba.njit(cache=True, error_model="numpy")
def _nt_block(nt: np.ndarray, m: int) -> int:
    """The NT scaling (soc_scaling) of m cones in `nt` (_NT_ROWS); the count of cones not inside."""
    bad = 0
    for i in range(m):
        ok, nt[6, i], nt[7, i], nt[8, i], nt[9, i], nt[10, i] = soc_scaling(nt[0, i], nt[1, i], nt[2, i], nt[3, i],
                                                                          nt[4, i], nt[5, i])
        bad += not ok
    return bad


@numba.njit(cache=True, inline="always")
def _load_h(hb: np.ndarray, i: int, soc_coef: np.ndarray, c: int, w0: float, w1: float, w2: float,
            inv_beta_sq: float) -> None:
    """Cone c's block C_c and scaling into column i of `hb` (_H_ROWS)."""
    for r in range(3):
        for a in range(CONE_COLUMNS):
            hb[3 * r + a, i] = soc_coef[c, r, a]
    hb[9, i], hb[10, i], hb[11, i], hb[12, i] = w0, w1, w2, inv_beta_sq


@numba.njit(cache=True, error_model="numpy")
def _soc_h_block(hb: np.ndarray, m: int) -> None:
    """C_cᵀ W_c⁻² C_c of m cones (`hb`, _H_ROWS; CONE_COLUMNS = 3): W⁻² C_c column by column (the one
    W⁻² of ipm_cones), then the six entries (a, b >= a) row-major."""
    for i in range(m):
        w0, w1, w2, ib2 = hb[9, i], hb[10, i], hb[11, i], hb[12, i]
        m00, m10, m20 = w_inv_sq_times(w0, w1, w2, ib2, hb[0, i], hb[3, i], hb[6, i])
        m01, m11, m21 = w_inv_sq_times(w0, w1, w2, ib2, hb[1, i], hb[4, i], hb[7, i])
        m02, m12, m22 = w_inv_sq_times(w0, w1, w2, ib2, hb[2, i], hb[5, i], hb[8, i])
        hb[13, i] = hb[0, i] * m00 + hb[3, i] * m10 + hb[6, i] * m20
        hb[14, i] = hb[0, i] * m01 + hb[3, i] * m11 + hb[6, i] * m21
        hb[15, i] = hb[0, i] * m02 + hb[3, i] * m12 + hb[6, i] * m22
        hb[16, i] = hb[1, i] * m01 + hb[4, i] * m11 + hb[7, i] * m21
        hb[17, i] = hb[1, i] * m02 + hb[4, i] * m12 + hb[7, i] * m22
        hb[18, i] = hb[2, i] * m02 + hb[5, i] * m12 + hb[8, i] * m22


@numba.njit(cache=True, inline="always")
def _add_h_block(cone_cols: np.ndarray, row0: int, hb: np.ndarray, m: int, nb: int, split: int, ab: np.ndarray,
                 e: np.ndarray, corner: np.ndarray) -> None:
    """H += C_cᵀ W_c⁻² C_c for the m cones in rows row0.. of cone_cols, their loaded `hb`."""
    _soc_h_block(hb, m)
    for i in range(m):
        k = 13
        for a in range(CONE_COLUMNS):
            ja = cone_cols[row0 + i, a]
            if ja < 0:
                break
            for b in range(a, CONE_COLUMNS):
                jb = cone_cols[row0 + i, b]
                if jb < 0:
                    break
                val = hb[k + b - a, i]
                if ja < nb:  # as in _assemble_lin (a helper for these four lines, inlined two levels deep,
                    ab[_band_slot(ja, jb, split), ja - jb] += val  # was a call: the assembly 4x slower)
                elif jb < nb:
                    e[jb, ja - nb] += val
                else:
                    corner[ja - nb, jb - nb] += val
            k += CONE_COLUMNS - a


@numba.njit(cache=True, error_model="numpy")
def _second_order_block(tb: np.ndarray, m: int) -> None:
    """Mehrotra's second-order term (second_order_term) of m cones in `tb` (_T_ROWS)."""
    for i in range(m):
        tb[13, i], tb[14, i], tb[15, i] = second_order_term(tb[0, i], tb[1, i], tb[2, i], tb[3, i], tb[4, i], tb[5, i],
                                                            tb[6, i], tb[7, i], tb[8, i], tb[9, i], tb[10, i],
                                                            tb[11, i], tb[12, i])


@numba.njit(cache=True)
def _clear(delta: float, split: int, ab: np.ndarray, e: np.ndarray, corner: np.ndarray) -> None:
    """H = delta I before the cones are added (the border's Aeq columns of `e` untouched)."""
    _clear_band(0, ab.shape[0], delta, split, ab, e, corner.shape[0])
    _clear_corner(delta, corner)


@numba.njit(cache=True, inline="always")
def _clear_band(lo: int, hi: int, delta: float, split: int, ab: np.ndarray, e: np.ndarray, kx: int) -> None:
    """Band columns lo..hi-1 of H (H[j + d, j], d <= MAX_BAND, wherever _band_slot keeps them; and
    the border's columns' band rows) to delta I."""
    nb = ab.shape[0]
    for j in range(lo, min(hi, split)):  # T and S: column j's entries in row j
        ab[j, 0] = delta
        for d in range(1, ab.shape[1]):
            ab[j, d] = 0.0
        for k in range(kx):
            e[j, k] = 0.0
    lo_b = max(lo, split)
    for r in range(lo_b, min(hi + MAX_BAND, nb)):  # B by rows: row r's entries (r, r - d) of columns lo_b..hi-1
        for d in range(max(0, r - hi + 1), min(MAX_BAND, r - lo_b) + 1):
            ab[r, d] = delta if d == 0 else 0.0
    for j in range(lo_b, hi):
        for k in range(kx):
            e[j, k] = 0.0


@numba.njit(cache=True)
def _clear_corner(delta: float, corner: np.ndarray) -> None:
    """The border's corner of H to delta I."""
    corner[:, :] = 0.0
    for k in range(corner.shape[0]):
        corner[k, k] = delta


@numba.njit(cache=True, error_model="numpy")
def assemble(cone_cols: np.ndarray, lin_coef: np.ndarray, soc_coef: np.ndarray,
             d_lin: np.ndarray, w_soc: np.ndarray, beta_soc: np.ndarray, delta: float, nb: int, split: int,
             ab: np.ndarray, e: np.ndarray, corner: np.ndarray) -> None:
    """H = Gᵀ M G + delta I into the band `ab` (nb, MAX_BAND + 1: ab[_band_slot(c1, c2), c1 - c2] =
    H[c1, c2]), the border columns' band rows `e` (nb, >= n_border_x: e[c2, c1 - nb]; columns beyond n_border_x
    untouched) and their lower corner `corner` (n_border_x, n_border_x: corner[c1 - nb, c2 - nb]),
    all three overwritten: a nonnegative row contributes d a aᵀ, a second-order cone C_cᵀ W_c⁻² C_c.
    For a given scaling (the start's W = I, the tests); the method's iterations assemble inside
    _scale_pass."""
    _clear(delta, split, ab, e, corner)
    n_lin = lin_coef.shape[0]
    for c in range(n_lin):
        _assemble_lin(cone_cols, lin_coef, c, d_lin[c], nb, split, ab, e, corner)
    hb = np.empty((_H_ROWS, BLOCK))
    n_soc = soc_coef.shape[0]
    for c_lo in range(0, n_soc, BLOCK):
        m = min(BLOCK, n_soc - c_lo)
        for i in range(m):
            c = c_lo + i
            ib = 1.0 / beta_soc[c]
            _load_h(hb, i, soc_coef, c, w_soc[c, 0], w_soc[c, 1], w_soc[c, 2], ib * ib)
        _add_h_block(cone_cols, n_lin + c_lo, hb, m, nb, split, ab, e, corner)


@numba.njit(cache=True, error_model="numpy", nogil=True)
def _scale_pass(cone_cols: np.ndarray, lin_coef: np.ndarray, soc_coef: np.ndarray, alpha: float, ds: np.ndarray,
                dz: np.ndarray, s: np.ndarray, z: np.ndarray, x: np.ndarray, h: np.ndarray, q: np.ndarray,
                rx: np.ndarray, w_soc: np.ndarray, beta: np.ndarray, delta: float, nb: int, split: int, ab: np.ndarray,
                e: np.ndarray, corner: np.ndarray, u: np.ndarray, f: np.ndarray, gs: np.ndarray, lin_lo: int,
                lin_hi: int, soc_lo: int, soc_hi: int, col_lo: int, col_hi: int) -> tuple[float, float, bool, bool, float]:
    """KKTStructure.scale_pass on one chunk of cones, which first starts band columns col_lo..col_hi-1
    of rx, f, gs and H (the border's columns started by the caller): one pass over G and the cone
    rows where the step on (s, z), the residuals, the NT scaling, the normal matrix and the affine
    step's right-hand side were nine. Returns the chunk's (sᵀz, max |rz|, a NaN in rz, inside, hᵀz)."""
    n_lin = lin_coef.shape[0]
    _clear_band(col_lo, col_hi, delta, split, ab, e, corner.shape[0])
    for j in range(col_lo, col_hi):
        rx[j], f[j], gs[j] = q[j], -q[j], 0.0
    step = alpha != 0.0
    gap, worst, nan, inside, hz = 0.0, 0.0, False, True, 0.0
    for c in range(lin_lo, lin_hi):
        if step:
            s[c] += alpha * ds[c]
            z[c] += alpha * dz[c]
        sc, zc = s[c], z[c]
        r = _lin_residual(cone_cols, lin_coef, c, x, sc, h)
        hz += h[c] * zc
        nan |= r != r
        worst = max(worst, abs(r))
        gap += sc * zc
        inside &= sc > 0 and zc > 0
        inv_s, d = _lin_scaling(sc, zc)
        ua = r * d - zc  # W⁻² rz - z
        u[c] = ua
        _scatter_lin(cone_cols, lin_coef, c, zc, rx)
        _scatter_lin(cone_cols, lin_coef, c, -(zc + ua), f)
        _scatter_lin(cone_cols, lin_coef, c, inv_s, gs)
        _assemble_lin(cone_cols, lin_coef, c, d, nb, split, ab, e, corner)
    nt, hb = np.empty((_NT_ROWS, BLOCK)), np.empty((_H_ROWS, BLOCK))
    for c_lo in range(soc_lo, soc_hi, BLOCK):
        m = min(BLOCK, soc_hi - c_lo)
        for i in range(m):  # the step; the block's (s, z) component by component
            at = n_lin + 3 * (c_lo + i)
            for k in range(3):
                if step:
                    s[at + k] += alpha * ds[at + k]
                    z[at + k] += alpha * dz[at + k]
                nt[k, i], nt[3 + k, i] = s[at + k], z[at + k]
        inside &= _nt_block(nt, m) == 0
        for i in range(m):
            c = c_lo + i
            at = n_lin + 3 * c
            s0, s1, s2, z0, z1, z2 = nt[0, i], nt[1, i], nt[2, i], nt[3, i], nt[4, i], nt[5, i]
            r0, r1, r2 = _soc_residual(cone_cols, soc_coef, n_lin, c, x, s0, s1, s2, h)
            nan |= (r0 != r0) or (r1 != r1) or (r2 != r2)
            worst = max(worst, abs(r0), abs(r1), abs(r2))
            gap += s0 * z0 + s1 * z1 + s2 * z2
            hz += h[at] * z0 + h[at + 1] * z1 + h[at + 2] * z2
            w0, w1, w2, b, inv_det = nt[6, i], nt[7, i], nt[8, i], nt[9, i], nt[10, i]
            w_soc[c, 0], w_soc[c, 1], w_soc[c, 2], beta[c] = w0, w1, w2, b
            ib2 = 1.0 / (b * b)
            a0, a1, a2 = w_inv_sq_times(w0, w1, w2, ib2, r0, r1, r2)
            u0, u1, u2 = a0 - z0, a1 - z1, a2 - z2
            u[at], u[at + 1], u[at + 2] = u0, u1, u2
            _scatter_soc(cone_cols, soc_coef, n_lin, c, z0, z1, z2, rx)
            _scatter_soc(cone_cols, soc_coef, n_lin, c, -(z0 + u0), -(z1 + u1), -(z2 + u2), f)
            _scatter_soc(cone_cols, soc_coef, n_lin, c, s0 * inv_det, -s1 * inv_det, -s2 * inv_det, gs)  # s⁻¹
            _load_h(hb, i, soc_coef, c, w0, w1, w2, ib2)
        _add_h_block(cone_cols, n_lin + c_lo, hb, m, nb, split, ab, e, corner)
    return gap, worst, nan, inside, hz


@numba.njit(cache=True, error_model="numpy", nogil=True)
def _affine_pass(cone_cols: np.ndarray, lin_coef: np.ndarray, soc_coef: np.ndarray, w_soc: np.ndarray,
                 beta: np.ndarray, dx: np.ndarray, x: np.ndarray, h: np.ndarray, s: np.ndarray, z: np.ndarray,
                 u: np.ndarray, gt: np.ndarray, lin_lo: int, lin_hi: int, soc_lo: int, soc_hi: int, col_lo: int,
                 col_hi: int) -> float:
    """KKTStructure.affine_pass on one chunk of cones, gt's band columns col_lo..col_hi-1 zeroed first
    (the affine Δz, Δs formed where used, never stored)."""
    n_lin = lin_coef.shape[0]
    gt[col_lo:col_hi] = 0.0
    step = 1.0
    for c in range(lin_lo, lin_hi):
        x0, x1, x2 = _gather(cone_cols, c, dx)
        g = _lin_row(lin_coef, c, x0, x1, x2)
        sc, zc = s[c], z[c]
        _, d = _lin_scaling(sc, zc)
        dzc, dsc = g * d + u[c], -_lin_residual(cone_cols, lin_coef, c, x, sc, h) - g
        step = lin_step(zc, dzc, lin_step(sc, dsc, step))
        t = dsc * dzc / sc  # W⁻¹ (λ \\ (Δs Δz)) = Δs Δz / s on a nonnegative row
        u[c] -= t
        _scatter_lin(cone_cols, lin_coef, c, t, gt)
    tb = np.empty((_T_ROWS, BLOCK))
    for c_lo in range(soc_lo, soc_hi, BLOCK):
        m = min(BLOCK, soc_hi - c_lo)
        for i in range(m):
            c = c_lo + i
            at = n_lin + 3 * c
            g0, g1, g2, m0, m1, m2 = _soc_scaled(cone_cols, soc_coef, n_lin, c, w_soc, beta, dx)
            dz0, dz1, dz2 = m0 + u[at], m1 + u[at + 1], m2 + u[at + 2]
            s0, s1, s2 = s[at], s[at + 1], s[at + 2]
            r0, r1, r2 = _soc_residual(cone_cols, soc_coef, n_lin, c, x, s0, s1, s2, h)
            ds0, ds1, ds2 = -r0 - g0, -r1 - g1, -r2 - g2
            z0, z1, z2 = z[at], z[at + 1], z[at + 2]
            step = soc_step(s0, s1, s2, ds0, ds1, ds2, step)
            step = soc_step(z0, z1, z2, dz0, dz1, dz2, step)
            tb[0, i], tb[1, i], tb[2, i], tb[3, i] = w_soc[c, 0], w_soc[c, 1], w_soc[c, 2], beta[c]
            tb[4, i], tb[5, i], tb[6, i] = z0, z1, z2
            tb[7, i], tb[8, i], tb[9, i] = ds0, ds1, ds2
            tb[10, i], tb[11, i], tb[12, i] = dz0, dz1, dz2
        _second_order_block(tb, m)
        for i in range(m):
            c = c_lo + i
            at = n_lin + 3 * c
            t0, t1, t2 = tb[13, i], tb[14, i], tb[15, i]
            u[at], u[at + 1], u[at + 2] = u[at] - t0, u[at + 1] - t1, u[at + 2] - t2
            _scatter_soc(cone_cols, soc_coef, n_lin, c, t0, t1, t2, gt)
    return step


@numba.njit(cache=True, error_model="numpy", nogil=True)
def _step_pass(cone_cols: np.ndarray, lin_coef: np.ndarray, soc_coef: np.ndarray, w_soc: np.ndarray,
               beta: np.ndarray, dx: np.ndarray, u: np.ndarray, sigma_mu: float, x: np.ndarray, h: np.ndarray,
               s: np.ndarray, z: np.ndarray, dz: np.ndarray, ds: np.ndarray, accumulate: bool,
               base: np.ndarray, check: np.ndarray, cap: float, lin_lo: int, lin_hi: int, soc_lo: int,
               soc_hi: int, col_lo: int, col_hi: int) -> tuple[float, bool]:
    """KKTStructure.step_pass on one chunk of cones, check's band columns col_lo..col_hi-1 started at
    base first."""
    n_lin = lin_coef.shape[0]
    checked = len(check) > 0
    if checked:
        check[col_lo:col_hi] = base[col_lo:col_hi]
    step, finite = cap, True
    for c in range(lin_lo, lin_hi):
        x0, x1, x2 = _gather(cone_cols, c, dx)
        g = _lin_row(lin_coef, c, x0, x1, x2)
        sc, zc = s[c], z[c]
        _, d = _lin_scaling(sc, zc)
        if accumulate:
            dzc, dsc = dz[c] + g * d, ds[c] - g
        else:
            dzc, dsc = g * d + u[c] + sigma_mu / sc, -_lin_residual(cone_cols, lin_coef, c, x, sc, h) - g
        dz[c], ds[c] = dzc, dsc
        finite &= math.isfinite(dzc)
        step = lin_step(zc, dzc, lin_step(sc, dsc, step))
        if checked:
            _scatter_lin(cone_cols, lin_coef, c, dzc, check)
    for c in range(soc_lo, soc_hi):
        at = n_lin + 3 * c
        g0, g1, g2, m0, m1, m2 = _soc_scaled(cone_cols, soc_coef, n_lin, c, w_soc, beta, dx)
        s0, s1, s2 = s[at], s[at + 1], s[at + 2]
        if accumulate:
            dz0, dz1, dz2 = dz[at] + m0, dz[at + 1] + m1, dz[at + 2] + m2
            ds0, ds1, ds2 = ds[at] - g0, ds[at + 1] - g1, ds[at + 2] - g2
        else:
            k = sigma_mu / ((s0 - s1) * (s0 + s1) - s2 * s2)  # σμ s⁻¹ = σμ J s / det s
            dz0, dz1, dz2 = m0 + u[at] + k * s0, m1 + u[at + 1] - k * s1, m2 + u[at + 2] - k * s2
            r0, r1, r2 = _soc_residual(cone_cols, soc_coef, n_lin, c, x, s0, s1, s2, h)
            ds0, ds1, ds2 = -r0 - g0, -r1 - g1, -r2 - g2
        dz[at], dz[at + 1], dz[at + 2] = dz0, dz1, dz2
        ds[at], ds[at + 1], ds[at + 2] = ds0, ds1, ds2
        finite &= math.isfinite(dz0) and math.isfinite(dz1) and math.isfinite(dz2)
        step = soc_step(s0, s1, s2, ds0, ds1, ds2, step)
        step = soc_step(z[at], z[at + 1], z[at + 2], dz0, dz1, dz2, step)
        if checked:
            _scatter_soc(cone_cols, soc_coef, n_lin, c, dz0, dz1, dz2, check)
    return step, finite


@numba.njit(cache=True)
def _gt_mul(cone_cols: np.ndarray, lin_coef: np.ndarray, soc_coef: np.ndarray, v: np.ndarray, sign: float,
            base: np.ndarray, out: np.ndarray) -> None:
    """out = sign (base + Gᵀ v) (`base` empty for none)."""
    n_lin, n_soc = lin_coef.shape[0], soc_coef.shape[0]
    if len(base):
        out[:] = base
    else:
        out[:] = 0.0
    for c in range(n_lin):
        _scatter_lin(cone_cols, lin_coef, c, v[c], out)
    for c in range(n_soc):
        at = n_lin + 3 * c
        _scatter_soc(cone_cols, soc_coef, n_lin, c, v[at], v[at + 1], v[at + 2], out)
    if sign != 1.0:
        for j in range(len(out)):
            out[j] *= sign


@numba.njit(cache=True, nogil=True)
def band_factor(ab: np.ndarray, ys: np.ndarray, y: np.ndarray) -> int:
    """In place: the lower band Cholesky factor of the symmetric positive definite band matrix in
    ab (n, MAX_BAND + 1), stored by columns (ab[j, d] = H[j + d, j], each column's band contiguous;
    the diagonal stored inverted, 1 / L_jj: the solves multiply), and in the same sweep the forward
    solves ys <- L⁻¹ ys (n, k: the border's columns) and y <- L⁻¹ y (the affine step's right-hand
    side; empty for none). The sweep is bound by its pivots' chain (a root and a division per
    column), so the forward solves ride along at no measurable cost; they were 2.7 band sweeps more
    per iteration. Column j's five multipliers are held in registers for its trailing update. A
    pivot that is not a positive finite number (a matrix the regularisation did not keep definite)
    is replaced by 1e-300 and counted; the count is returned (the caller treats any as a failure)."""
    n, k = ab.shape[0], ys.shape[1]
    has_y = len(y) > 0
    bumped = 0
    for j in range(n):
        ajj = ab[j, 0]
        if not 1e-300 < ajj < np.inf:
            ajj = 1e-300
            bumped += 1
        inv = 1.0 / np.sqrt(ajj)
        ab[j, 0] = inv
        if j + 5 < n:
            l1, l2, l3, l4, l5 = ab[j, 1] * inv, ab[j, 2] * inv, ab[j, 3] * inv, ab[j, 4] * inv, ab[j, 5] * inv
            ab[j, 1], ab[j, 2], ab[j, 3], ab[j, 4], ab[j, 5] = l1, l2, l3, l4, l5
            ab[j + 1, 0] -= l1 * l1
            ab[j + 1, 1] -= l2 * l1
            ab[j + 1, 2] -= l3 * l1
            ab[j + 1, 3] -= l4 * l1
            ab[j + 1, 4] -= l5 * l1
            ab[j + 2, 0] -= l2 * l2
            ab[j + 2, 1] -= l3 * l2
            ab[j + 2, 2] -= l4 * l2
            ab[j + 2, 3] -= l5 * l2
            ab[j + 3, 0] -= l3 * l3
            ab[j + 3, 1] -= l4 * l3
            ab[j + 3, 2] -= l5 * l3
            ab[j + 4, 0] -= l4 * l4
            ab[j + 4, 1] -= l5 * l4
            ab[j + 5, 0] -= l5 * l5
            for c in range(k):
                v = ys[j, c] * inv
                ys[j, c] = v
                ys[j + 1, c] -= l1 * v
                ys[j + 2, c] -= l2 * v
                ys[j + 3, c] -= l3 * v
                ys[j + 4, c] -= l4 * v
                ys[j + 5, c] -= l5 * v
            if has_y:
                v = y[j] * inv
                y[j] = v
                y[j + 1] -= l1 * v
                y[j + 2] -= l2 * v
                y[j + 3] -= l3 * v
                y[j + 4] -= l4 * v
                y[j + 5] -= l5 * v
            continue
        m = n - 1 - j  # the last columns: the band runs off the matrix
        for i in range(1, m + 1):
            ab[j, i] *= inv
        for a in range(1, m + 1):
            for i in range(a, m + 1):
                ab[j + a, i - a] -= ab[j, i] * ab[j, a]
        for c in range(k):
            ys[j, c] *= inv
            for i in range(1, m + 1):
                ys[j + i, c] -= ab[j, i] * ys[j, c]
        if has_y:
            y[j] *= inv
            for i in range(1, m + 1):
                y[j + i] -= ab[j, i] * y[j]
    return bumped


@numba.njit(cache=True, nogil=True)
def band_forward(ab: np.ndarray, x: np.ndarray) -> None:
    """In place: x <- L⁻¹ x for the factor in ab (band_factor's layout). The sweep keeps the last
    five unknowns in registers and subtracts the nearest last, so that only one multiply-add waits
    on the unknown just found (10 -> 4.5 ms for both sweeps at n = 5·10^5, measured)."""
    n = ab.shape[0]
    w = 5
    for j in range(min(w, n)):
        acc = x[j]
        for i in range(1, j + 1):
            acc -= ab[j - i, i] * x[j - i]
        x[j] = acc * ab[j, 0]
    if n > w:
        x1, x2, x3, x4, x5 = x[4], x[3], x[2], x[1], x[0]
        for j in range(w, n):
            acc = x[j] - ab[j - 5, 5] * x5 - ab[j - 4, 4] * x4 - ab[j - 3, 3] * x3 - ab[j - 2, 2] * x2
            v = (acc - ab[j - 1, 1] * x1) * ab[j, 0]
            x[j] = v
            x5, x4, x3, x2, x1 = x4, x3, x2, x1, v


@numba.njit(cache=True, inline="always")
def _less(x: np.ndarray, ys: np.ndarray, v: np.ndarray, j: int) -> float:
    """x[j] - ys[j] · v."""
    acc = x[j]
    for c in range(len(v)):
        acc -= ys[j, c] * v[c]
    return acc


@numba.njit(cache=True, nogil=True)
def band_backward(ab: np.ndarray, x: np.ndarray, ys: np.ndarray, v: np.ndarray) -> None:
    """In place: x <- L⁻ᵀ (x - ys v) for the factor in ab (ys (n, len(v)) the border's forward-solved
    columns, v its solution; v empty for none), each row's product taken as the sweep reaches it."""
    n = ab.shape[0]
    w = 5
    for j in range(n - 1, n - 1 - min(w, n), -1):
        acc = _less(x, ys, v, j)
        for i in range(1, n - j):
            acc -= ab[j, i] * x[j + i]
        x[j] = acc * ab[j, 0]
    if n > w:
        x1, x2, x3, x4, x5 = x[n - 5], x[n - 4], x[n - 3], x[n - 2], x[n - 1]
        for j in range(n - 1 - w, -1, -1):
            acc = _less(x, ys, v, j) - ab[j, 5] * x5 - ab[j, 4] * x4 - ab[j, 3] * x3 - ab[j, 2] * x2
            vj = (acc - ab[j, 1] * x1) * ab[j, 0]
            x[j] = vj
            x5, x4, x3, x2, x1 = x4, x3, x2, x1, vj


class KKTSolver:
    """The Newton system of one problem (MODEL.md §9), its buffers allocated once: H assembled into
    `ab`, `e`, `corner` (by `assemble` or the method's scale pass), then `factor()` per iteration
    and `solve(f, g)` for (dx, dy) with [[H, Aeqᵀ], [Aeq, 0]] [dx; dy] = [f; g], f and dx in the
    structure's numbering.

    The band is eliminated from both ends (band_split): T = [0, m) top-down (T = L Lᵀ) and B =
    [split, nb) bottom-up (B reversed = R Rᵀ), on two threads when `threads` > 1 (each part's sweep
    is one chain of pivots: the factorisation 112 -> 68 ms at 10^6 points); what couples them is
    the separator S = [m, split) and the border [[B, E], [Eᵀ, F]] (E the border columns' band rows).
    With Y = L⁻¹ E_T, R⁻¹ E_B, and Y_S = L⁻¹ H[T, S], R⁻¹ H[B, S] (nonzero only in the MAX_BAND rows
    of each part next to S: a triangular solve with the trailing block of its factor), the Schur
    complement over (S, border) is [[H_SS, E_S], [E_Sᵀ, F]] - [Y_S, Y]ᵀ[Y_S, Y] (K = |S| + k
    unknowns): y = L⁻¹ f, v = M⁻¹ (f_(S, border) - [Y_S, Y]ᵀ y), dx = L⁻ᵀ (y - [Y_S, Y] v) per part,
    so that neither S nor the border costs a sweep of its own."""

    def __init__(self, st: KKTStructure, delta: float, threads: int = 1) -> None:
        self.st, self.delta, self.threads = st, delta, threads
        nb, kx, k = st.nb, st.n_border_x, st.n_border
        self.split = st.split
        self.m = self.split - MAX_BAND if self.split < nb else nb  # T = [0, m), S = [m, split)
        self.ab = np.empty((nb, MAX_BAND + 1))  # (B's slots past its end are never written nor read)
        self.corner = np.empty((kx, kx))
        self.e = np.zeros((nb, k))  # the band rows of the border columns (x-border, then Aeqᵀ); Y once factorised
        self.f_eq = np.zeros((k, k))  # the border's block of Aeq (fixed; the x-border corner added per factor)
        ks = self.split - self.m
        self.schur = np.zeros((ks + k, ks + k))
        self.y_t, self.y_b = np.zeros((MAX_BAND, ks)), np.zeros((MAX_BAND, ks))  # Y_S's nonzero rows
        self.stable = False
        aeq = st.aeq
        band: list[tuple[int, int, float]] = []  # Aeq's entries in band rows: restored before each factorisation
        for r in range(st.n_eq):
            for at in range(aeq.indptr[r], aeq.indptr[r + 1]):
                c, v = int(aeq.indices[at]), float(aeq.data[at])
                if c < nb:
                    band.append((c, kx + r, v))
                else:
                    self.f_eq[c - nb, kx + r] += v
                    self.f_eq[kx + r, c - nb] += v
        self.eq_rows = np.array([b[0] for b in band], dtype=np.int64)
        self.eq_cols = np.array([b[1] for b in band], dtype=np.int64)
        self.eq_vals = np.array([b[2] for b in band])

    def assemble(self, d_lin: np.ndarray, w_soc: np.ndarray, beta_soc: np.ndarray) -> None:
        """H for a given scaling (d_lin = 1 / w_lin², w_soc, beta) into the buffers."""
        st = self.st
        assemble(st.cols, st.lin_coef, st.soc_coef, d_lin, w_soc, beta_soc, self.delta, st.nb, st.split, self.ab, self.e,
                 self.corner)

    def _both(self, kernel: Any, *parts: tuple[Any, Any]) -> list[Any]:
        """kernel on T's arguments and on B's (bottom-up views: _lower), at once on two threads when
        `threads` > 1."""
        calls = [[p[0] for p in parts], [p[1] for p in parts]]
        if self.threads <= 1 or self.split == self.st.nb:  # (split only from SPLIT_MIN_COLUMNS up)
            return [kernel(*a) for a in calls]
        return list(_pool(self.threads).map(lambda a: kernel(*a), calls))

    def _lower(self, v: np.ndarray) -> np.ndarray:
        """B's rows of a band vector, of e or of ab, bottom-up (a view)."""
        return v[self.split:self.st.nb][::-1]

    def factor(self, forward: np.ndarray | None = None) -> bool:
        """Factorise the assembled H; `forward` (band entries of a right-hand side) is forward-solved in
        the same sweep, for solve(..., forwarded=True). Whether the factorisation is finite and
        needed no pivot replaced (`stable`)."""
        st, e, ab, m, split, w = self.st, self.e, self.ab, self.m, self.split, MAX_BAND
        kx, ks = st.n_border_x, split - m
        f = self.f_eq.copy()
        low = np.tril(self.corner)
        f[:kx, :kx] += low + np.tril(low, -1).T
        e[:, kx:] = 0.0
        e[self.eq_rows, self.eq_cols] = self.eq_vals
        fwd = (_NONE, _NONE) if forward is None else (forward[:m], self._lower(forward))
        ab_b, e_b = self._lower(ab), self._lower(e)
        bumped = sum(self._both(band_factor, (ab[:m], ab_b), (e[:m], e_b), fwd))
        schur = self.schur
        e_lo = e[split:]  # (B's rows in storage order for the products: a reversed view costs BLAS a copy)
        schur[ks:, ks:] = f - e[:m].T @ e[:m] - e_lo.T @ e_lo
        if ks:
            h_ss = np.empty((ks, ks))
            _separator(ab, m, self.y_t, self.y_b, h_ss)
            schur[:ks, :ks] = h_ss - self.y_t.T @ self.y_t - self.y_b.T @ self.y_b
            schur[:ks, ks:] = e[m:split] - self.y_t.T @ e[m - w:m] - self.y_b.T @ e_b[len(e_b) - w:]
            schur[ks:, :ks] = schur[:ks, ks:].T
        self.stable = bumped == 0 and bool(np.all(np.isfinite(schur)))
        return self.stable

    def solve(self, f: np.ndarray, g: np.ndarray, out: np.ndarray | None = None, forwarded: bool = False
              ) -> tuple[np.ndarray, np.ndarray]:
        """(dx, dy); dx into `out` when given (it may be f). `forwarded`: f's band entries are already
        L⁻¹ f_band (factor's `forward`)."""
        st, e, ab, m, split, w = self.st, self.e, self.ab, self.m, self.split, MAX_BAND
        nb, kx, ks = st.nb, st.n_border_x, split - m
        dx = np.empty(st.n_cols) if out is None else out
        tail = np.concatenate([f[nb:], g])
        if dx is not f:
            dx[:nb] = f[:nb]
        u_t, u_b, ab_b, e_b = dx[:m], self._lower(dx), self._lower(ab), self._lower(e)
        if not forwarded:
            self._both(band_forward, (ab[:m], ab_b), (u_t, u_b))
        v: np.ndarray = _NONE
        if ks + st.n_border:
            rhs = np.concatenate([dx[m:split], tail - e[:m].T @ u_t - e[split:].T @ dx[split:nb]])
            if ks:
                rhs[:ks] -= self.y_t.T @ u_t[m - w:] + self.y_b.T @ u_b[len(u_b) - w:]
            v = np.asarray(np.linalg.solve(self.schur, rhs), dtype=float)
            if ks:
                u_t[m - w:] -= self.y_t @ v[:ks]
                u_b[len(u_b) - w:] -= self.y_b @ v[:ks]
                dx[m:split] = v[:ks]
        v_border = v[ks:]
        self._both(band_backward, (ab[:m], ab_b), (u_t, u_b), (e[:m], e_b), (v_border, v_border))
        dx[nb:] = v_border[:kx]
        return dx, v_border[kx:]


@numba.njit(cache=True)
def _separator(ab: np.ndarray, m: int, y_t: np.ndarray, y_b: np.ndarray, h_ss: np.ndarray) -> None:
    """For the factorised parts (KKTSolver.factor): H_SS into h_ss, and Y_S = L⁻¹ H[T, S], R⁻¹ H[B, S]
    on the MAX_BAND rows of each part next to S (its other rows are 0) into y_t, y_b: H[T's last
    rows, S] and H[B's last rows bottom-up (rows split + w - 1 - t), S] are read raw from S's own
    rows of ab (in neither part), then solved with each factor's trailing block (T's rows m - w + j
    by column, B's rows split + w - 1 - j by row; diagonals inverted)."""
    w = MAX_BAND
    split = m + w
    y_t[:, :] = 0.0
    y_b[:, :] = 0.0
    for a in range(w):
        for t in range(w):
            if a <= t:  # H[m + a, m - w + t]
                y_t[t, a] = ab[m - w + t, w + a - t]
            if a + t >= w - 1:  # H[split + w - 1 - t, m + a]
                y_b[t, a] = ab[m + a, 2 * w - 1 - t - a]
        for b in range(a, w):  # H[m + b, m + a]
            h_ss[b, a] = h_ss[a, b] = ab[m + a, b - a]
    for j in range(w):
        for a in range(w):
            y_t[j, a] *= ab[m - w + j, 0]
            y_b[j, a] *= ab[split + w - 1 - j, 0]
            for i in range(1, w - j):
                y_t[j + i, a] -= ab[m - w + j, i] * y_t[j, a]
                y_b[j + i, a] -= ab[split + w - 1 - j, i] * y_b[j, a]
