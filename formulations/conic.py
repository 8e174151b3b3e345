"""The convex rows of MODEL.md §5 and §7, declared once: the conic form that every convex path renders.

  min qᵀx  s.t.  A x + s = h,  s ∈ K   (K: zero, nonnegative and second-order cones)

Variables, in order: b (n, squared speed in the square of common.speed_unit_mps(kind)); when timed
(P_time, or any power row) r (n, r_i <= sqrt(b_i), in that unit) and t (segments, t_k >= 2 d_k /
(r_from + r_to), seconds); with combined grip the ellipse shares p (braking, segments) and,
accel-limited, q (driving, segments). The lateral row and the speed cap are merged into one bound
row per point. formulations/clarabel_direct.py hands the arrays to Clarabel, formulations/convex.py
renders the same rows in CVXPY, apexdp_opt/certify.py rebuilds them to check a certificate. Imports
no solver.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
import scipy.sparse as sp

from ..model import Kind, SpeedProblem
from .common import affine, speed_unit_mps

Cone = tuple[str, int]  # ("zero" | "nonneg" | "soc", dimension)


@dataclass(frozen=True)
class ConicProblem:
    """One convex problem as arrays: objective q (columns), A (rows x columns, CSC), h (rows), the
    cone list in row order, each named row block's rows and each variable block's first column
    (`columns`, with "total"); `unit_mps` is the speed unit of b and r."""

    kind: Kind
    unit_mps: float
    q: np.ndarray
    a: sp.csc_matrix
    h: np.ndarray
    cones: list[Cone]
    blocks: dict[str, slice]
    block_cones: dict[str, str]  # "zero", "nonneg" or "soc3" (consecutive triples) per row block
    columns: dict[str, int]

    @cached_property
    def csr(self) -> sp.csr_matrix:
        """A by rows (computed once)."""
        return self.a.tocsr()

    def block_csr(self, name: str) -> sp.csr_matrix:
        """Row block `name` of A by rows: views of csr's indices and data, its own indptr (scipy's
        row slicing copied the block, 35 ms each at 10^6 points, ten times per certificate)."""
        csr, rows = self.csr, self.blocks[name]
        lo, hi = csr.indptr[rows.start], csr.indptr[rows.stop]
        return sp.csr_matrix((csr.data[lo:hi], csr.indices[lo:hi], csr.indptr[rows.start:rows.stop + 1] - lo),
                             shape=(rows.stop - rows.start, csr.shape[1]), copy=False)

    @cached_property
    def csr_t(self) -> sp.csr_matrix:
        """Aᵀ by rows (computed once)."""
        return self.a.T.tocsr()

    def column(self, name: str, count: int) -> slice:
        """The columns of variable block `name` (count entries), e.g. column("t", m)."""
        return slice(self.columns[name], self.columns[name] + count)


Entries = list[tuple[np.ndarray, np.ndarray, Any]]  # (row, column, value: array or float)


class Rows:
    """Accumulates sparse rows (A x + s = h) block by block with their cones, remembering where
    each block sits. Blocks must be added zero cone first, then nonnegative, then second-order."""

    def __init__(self) -> None:
        self.rows: list[np.ndarray] = []
        self.cols: list[np.ndarray] = []
        self.vals: list[np.ndarray] = []
        self.rhs: list[np.ndarray] = []
        self.cones: list[Cone] = []
        self.count = 0
        self.where: dict[str, slice] = {}
        self.cone_of: dict[str, str] = {}

    def add(self, name: str, n_rows: int, entries: Entries, rhs: np.ndarray | float, cone: str = "nonneg") -> None:
        """entries: (local row, column, value) triplets; rhs broadcast to n_rows; cone 'zero',
        'nonneg' or 'soc3' (n_rows / 3 cones of dimension 3)."""
        for r, c, v in entries:
            self.rows.append(self.count + np.asarray(r))
            self.cols.append(np.asarray(c))
            self.vals.append(np.broadcast_to(np.asarray(v, dtype=float), np.shape(r)))
        self.rhs.append(np.broadcast_to(np.asarray(rhs, dtype=float), (n_rows,)))
        if cone == "soc3":
            self.cones += [("soc", 3)] * (n_rows // 3)
        elif self.cones and self.cones[-1][0] == "nonneg" and cone == "nonneg":
            self.cones[-1] = ("nonneg", self.cones[-1][1] + n_rows)
        else:
            self.cones.append((cone, n_rows))
        self.where[name] = slice(self.count, self.count + n_rows)
        self.cone_of[name] = cone
        self.count += n_rows

    def matrix(self, n_vars: int) -> tuple[sp.csc_matrix, np.ndarray]:
        # int32 triplets (the CSC matrix has int32 indices anyway), each list freed once joined: at
        # 10^6 points the build peaked at 2.0 GB with int64 ones (measured)
        index = np.int32 if max(self.count, n_vars) < 2 ** 31 else np.int64
        rows = np.concatenate(self.rows, dtype=index, casting="same_kind")
        self.rows = []
        cols = np.concatenate(self.cols, dtype=index, casting="same_kind")
        self.cols = []
        vals = np.concatenate(self.vals)
        self.vals = []
        a = sp.csc_matrix((vals, (rows, cols)), shape=(self.count, n_vars))
        return a, np.concatenate(self.rhs)


def _layout(problem: SpeedProblem, kind: Kind) -> dict[str, int]:
    """First column of each variable block (absent blocks are not in the dict) and the total."""
    n, m = problem.n, len(problem.segment_length_m)
    cols, at = {"b": 0}, n
    blocks = []
    if kind == "time" or problem.has_power:
        blocks += [("r", n), ("t", m)]
    if problem.options.combined_grip:
        blocks.append(("p", m))
        if problem.options.accel_limited:
            blocks.append(("q", m))
    for name, size in blocks:
        cols[name], at = at, at + size
    cols["total"] = at
    return cols


def build(problem: SpeedProblem, kind: Kind, unit: float | None = None) -> ConicProblem:
    """The conic form of P_max ('max') or P_time ('time') for `problem`, speeds in `unit` [m/s]
    (default common.speed_unit_mps(kind)). Deterministic: the same problem gives the same arrays,
    bit for bit (what a certificate's fingerprint relies on)."""
    n, m = problem.n, len(problem.segment_length_m)
    i, j, seg, pts = problem.seg_from, problem.seg_to, np.arange(m), np.arange(n)
    col = _layout(problem, kind)
    unit = speed_unit_mps(kind) if unit is None else unit
    sq = unit * unit
    combined, accel = problem.options.combined_grip, problem.options.accel_limited
    # the §7 rows' coefficients, read off the problem's arithmetic: longitudinal 2dF/m = ci b_i + cj b_j
    _, (ci, cj) = affine(problem.longitudinal_m2ps2, 2)
    n0, (n1,) = affine(lambda x: problem.normal_load_ratio(sq * x), 1)
    _, (y1,) = affine(lambda x: problem.lateral_load_ratio(sq * x, problem.curvature_per_m), 1)
    long_plus = [(seg, i, ci), (seg, j, cj)]
    long_minus = [(seg, i, -ci), (seg, j, -cj)]
    rows = Rows()
    start = problem.start_bound_sq  # None when the start is free
    if start is not None and problem.options.start == "exactly":
        rows.add("start", 1, [(np.array([0]), np.array([0]), 1.0)], start / sq, "zero")
    # lateral and cap in one row per point: b_i <= L_i² (the lateral row divided by its positive
    # coefficient kappa_i - mu C/m, then the minimum with V_cap²): n rows instead of n + corners
    rows.add("bound", n, [(pts, pts, 1.0)], problem.limit_sq() / sq)
    if "r" not in col:
        rows.add("lower", n, [(pts, pts, -1.0)], 0.0)  # with r, b >= r² >= 0 follows from the cone
    if not combined:
        # braking: -2dF/m <= 2 beta d   (no drag: b_i - b_{i+1} <= 2 beta d_i)
        rows.add("braking", m, long_minus, problem.braking_rhs_m2ps2 / sq)
        if accel:
            # driving: 2dF/m <= 2 alpha d
            rows.add("accel", m, long_plus, problem.accel_rhs_m2ps2 / sq)
    else:
        # braking within the ellipse share p_k >= 0: -2dF/m <= 2 beta d p_k
        rows.add("braking", m, long_minus + [(seg, col["p"] + seg, -problem.braking_rhs_m2ps2 / sq)], 0.0)
        rows.add("brake_share", m, [(seg, col["p"] + seg, -1.0)], 0.0)
        if accel:
            rows.add("accel", m, long_plus + [(seg, col["q"] + seg, -problem.accel_rhs_m2ps2 / sq)], 0.0)
            rows.add("drive_share", m, [(seg, col["q"] + seg, -1.0)], 0.0)
    if problem.has_power:
        # power: F_k d_k <= P t_k, i.e. 2dF/m - 2 P t_k / m <= 0
        rows.add("power", m, long_plus + [(seg, col["t"] + seg, -problem.power_rhs_m2ps2(1.0) / sq)], 0.0)
    if start is not None and problem.options.start == "at_most":
        rows.add("start", 1, [(np.array([0]), np.array([0]), 1.0)], start / sq)
    q = np.zeros(col["total"])
    if kind == "max":
        q[0] = -1.0  # maximise b_0
    else:
        q[col["t"]:col["t"] + m] = 1.0
    if "r" in col:
        # r_i² <= b_i:  ||(2 r_i, b_i - 1)|| <= b_i + 1   (slack = (b+1, 2r, b-1))
        three = 3 * pts
        rows.add("sqrt", 3 * n, [(three, pts, -1.0), (three + 1, col["r"] + pts, -2.0), (three + 2, pts, -1.0)],
                 np.tile([1.0, 0.0, -1.0], n), "soc3")
        # t_k (r_i + r_j) >= w_k = 2 d_k / unit:  ||(2 sqrt(w_k), t_k - u_k)|| <= t_k + u_k
        w = 2.0 * problem.segment_length_m / unit
        t_at, r_at, three = col["t"], col["r"], 3 * seg
        rows.add("time", 3 * m, [(three, t_at + seg, -1.0), (three, r_at + i, -1.0), (three, r_at + j, -1.0),
                                 (three + 2, t_at + seg, -1.0), (three + 2, r_at + i, 1.0),
                                 (three + 2, r_at + j, 1.0)],
                 np.column_stack([np.zeros(m), 2.0 * np.sqrt(w), np.zeros(m)]).ravel(), "soc3")
    if combined:
        # ||(share_k, Y/(mu m g))|| <= N/(m g), at the exit j (braking) and the entry i (driving)
        for name, share, at in (("brake_ellipse", "p", j), ("drive_ellipse", "q", i)):
            if share not in col:
                continue
            three = 3 * seg
            rows.add(name, 3 * m, [(three, at, -float(n1)), (three + 1, col[share] + seg, -1.0),
                                   (three + 2, at, -y1[at])],
                     np.column_stack([np.full(m, float(n0)), np.zeros(m), np.zeros(m)]).ravel(), "soc3")
    a, h = rows.matrix(col["total"])
    return ConicProblem(kind, unit, q, a, h, rows.cones, rows.where, rows.cone_of, col)


