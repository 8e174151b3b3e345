"""P_max and P_time by the toolkit's own primal-dual interior-point method on the conic rows of
formulations/conic.py, its Newton systems solved in O(n) by formulations/ipm_kkt.py (MODEL.md §9).

    min qᵀx  s.t.  G x + s = h, s ∈ K (nonnegative and 3-dimensional second-order cones),  Aeq x = beq

The algorithm is the path-following method of CVXOPT's coneqp (Vandenberghe, "The CVXOPT linear and
quadratic cone program solvers", 2010) for a linear objective: an infeasible start (the two
least-squares problems of §3.3 there, shifted into the cone), Nesterov–Todd scaling W per cone
(λ = W z = W⁻ᵀ s), and Mehrotra's predictor–corrector: an affine step, the centring σ = (1 - α)³,
and the second-order correction (W⁻ᵀ Δs_a) ∘ (W Δz_a). Each Newton system is reduced to the normal
form (Gᵀ W⁻² G + δ I) Δx = ... and solved by the band/border factorisation, then refined against
the unregularised system. Nothing it returns is trusted for itself: the result is `solved` only
when its dual proves the optimum to CERTIFY_WIDTH (MODEL.md §8), like every convex method here.

Statuses (Clarabel's names, so that one map serves both): Solved (its own tolerances met),
AlmostSolved (100 times looser met by the last iterate when progress stopped), PrimalInfeasible (a Farkas ray: z in K,
Gᵀz + Aeqᵀy = 0 to 1e-8 relative, hᵀz + beqᵀy < 0), MaxIterations, MaxTime (the case budget),
NumericalError (a non-finite iterate or factor), InsufficientProgress (steps too short).
"""
from __future__ import annotations

import ctypes
import math
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from typing import Any

import numba
import numpy as np
from threadpoolctl import threadpool_limits

from ..budget import remaining_s
from ..certify.feasible import point_x
from ..dp import greatest_profile_sq
from ..model import Kind, SpeedProblem, SpeedProfile
from .common import clarabel_status, classify, speed_unit_mps
from . import ipm_cones as cone_ops
from .conic import ConicProblem, build
from .ipm_kkt import KKTSolver, KKTStructure, row_split, structure_of
from .outcome import convex_result

# Tolerances: the gap 1e-9 relative to the objective (floor 1e-12 for an objective at 0), the
# residuals 1e-9 relative to max(1, ||h||∞) and max(1, ||q||∞). A gap of 1e-10 took Monza's 10^6-point lap into
# NumericalError at gap 3.4e-8 (cones within 1e-15 of their boundary), its fallback iterate then
# certified at 8.7e-9 only after a second look; the certificate, not this, decides what counts.
# threads: the passes' workers (0: numba's thread count, i.e. the cores, or a sweep worker's share of
# them, cluster.core_share); results do not depend on it.
IPM_SETTINGS: dict[str, float] = {"max_iter": 200, "tol_feas": 1e-9, "tol_gap_abs": 1e-12, "tol_gap_rel": 1e-9,
                                  "static_reg": 1e-11, "step_fraction": 0.99, "refine_steps": 2,
                                  "time_limit": math.inf, "warm_start": 1.0, "warm_shift": 0.1, "threads": 0.0}


@dataclass
class IPMOutcome:
    """What one run of the method returns: its raw status, the final x, the dual z over every row
    of A (zero-cone rows included, in conic row order), iteration count and residuals."""

    status: str
    x: np.ndarray
    z: np.ndarray
    iterations: int
    primal_residual: float
    dual_residual: float
    gap: float
    time_s: float


class Cones:
    """The cone algebra (formulations/ipm_cones.py) on vectors over G's rows: n_lin nonnegative
    entries, then n_soc triples."""

    def __init__(self, n_lin: int, n_soc: int) -> None:
        self.n_lin, self.n_soc = n_lin, n_soc
        self.degree = n_lin + n_soc

    def violation(self, v: np.ndarray) -> float:
        """max over cones of how far v is outside (>= 0 outside; < 0: that far inside)."""
        return float(cone_ops.violation(v, self.n_lin))

    def violation_shifted(self, v: np.ndarray, shift: float) -> float:
        """violation(v + shift e), e the cone's identity, without forming it."""
        return float(cone_ops.violation_shifted(v, shift, self.n_lin))

    def shift(self, v: np.ndarray, shift: float) -> None:
        """v += shift e in place."""
        v[:self.n_lin] += shift
        v[self.n_lin::3] += shift

    def max_step(self, pairs: tuple[tuple[np.ndarray, np.ndarray], ...], cap: float = math.inf) -> float:
        """The largest alpha <= cap with x + alpha d in the cone for every (x, d) of `pairs` (each x
        inside; inf when no d leaves)."""
        for x, d in pairs:
            cap = float(cone_ops.max_step(x, d, self.n_lin, cap))
        return cap


class Scaling:
    """Nesterov–Todd scaling of one iterate, its arrays reused from iteration to iteration: W =
    diag(w_lin) on the nonnegative rows (d_lin = 1 / w_lin² = z / s), W = beta (2 w wᵀ - J)
    on each cone (w with wᵀJw = 1), and λ = W z = W⁻¹ s, which is not stored: the kernels form it
    from the iterate (`s`, `z`, kept by reference) where they need it — on a nonnegative row only
    as λ² = s z and λ w = s, on a cone as W z (an array over the cone rows less: 144 MB at 10^6
    points, and w_lin's 48 MB). The method's scaling (lin=False) holds no d_lin either: its passes
    form z / s where they use it (another 48 MB; ipm_kkt._lin_scaling); `of` and `unit` (the
    start's W = I, the tests' reference) hold it."""

    def __init__(self, cones: Cones, lin: bool = True) -> None:
        self.cones = cones
        self.d_lin = np.empty(cones.n_lin if lin else 0)
        self.w_soc, self.beta = np.empty((cones.n_soc, 3)), np.empty(cones.n_soc)
        self.s, self.z = np.zeros(0), np.zeros(0)

    def update(self, s: np.ndarray, z: np.ndarray) -> Scaling:
        """The scaling of (s, z) (both strictly inside the cone, else FloatingPointError)."""
        if not cone_ops.nt_scaling(s, z, self.cones.n_lin, self.d_lin, self.w_soc, self.beta):
            raise FloatingPointError("an iterate left the interior of the cone")
        self.s, self.z = s, z
        return self

    @classmethod
    def of(cls, cones: Cones, s: np.ndarray, z: np.ndarray) -> Scaling:
        return cls(cones).update(s, z)

    @classmethod
    def unit(cls, cones: Cones) -> Scaling:
        """W = I (no iterate)."""
        sc = cls(cones)
        sc.d_lin[:], sc.w_soc[:], sc.beta[:] = 1.0, (1.0, 0.0, 0.0), 1.0
        return sc


@dataclass(frozen=True)
class SplitRows:
    """The conic rows split: h over the cone rows in the structure's order (G is held by the
    KKTStructure), Aeq, beq (zero rows), and where each sits in A."""

    h: np.ndarray
    aeq: Any
    aeq_t: Any
    beq: np.ndarray
    row_order: np.ndarray
    zero_rows: np.ndarray

    @property
    def cone_rows(self) -> np.ndarray:
        """The rows of A each entry of h is (the zero rows come first)."""
        return len(self.zero_rows) + self.row_order.astype(np.int64)

    @property
    def n_rows(self) -> int:
        """A's rows."""
        return len(self.h) + len(self.zero_rows)


def split_rows(conic: ConicProblem, st: KKTStructure) -> SplitRows:
    """conic's rows split for the method (Aeq's columns in the structure's numbering)."""
    _, zero = row_split(conic)
    return SplitRows(conic.h[len(zero):][st.row_order], st.aeq, st.aeq.T.tocsr(), conic.h[zero], st.row_order,
                     zero)  # zero rows first


def _max_abs(v: np.ndarray) -> float:
    return float(cone_ops.max_abs(v))


class _Newton:
    """The Newton systems of one iteration, their buffers allocated once. With the scaling W of the
    iterate and λ = W z, CVXOPT's step (Δx, Δy, Δz, Δs) for a complementarity right-hand side d_s,
    λ ∘ (W Δz + W⁻¹ Δs) = d_s, reduces to G Δx - W² Δz = -c, c = rz + W (λ \\ d_s), and the normal
    form (Gᵀ W⁻² G + δ I) Δx = -rx - Gᵀ W⁻² c. Both of Mehrotra's right-hand sides have closed forms
    under NT scaling (W λ = s, W⁻¹ (λ \\ e) = s⁻¹): the affine one (d_s = -λ∘λ) W⁻² c = W⁻² rz - z,
    the combined one (d_s = -λ∘λ + σμ e - (W⁻¹ Δs_a) ∘ (W Δz_a)) W⁻² c = W⁻² rz - z + σμ s⁻¹ - t,
    t the second-order term. So an iteration is three passes over G (KKTStructure.scale_pass,
    affine_pass, step_pass) and two band sweeps and a half, where forming each right-hand side, its
    product with Gᵀ, the scaling, the normal matrix, the residuals and each step length had a pass of
    their own (17.8 against 10.5 kB streamed per point and iteration, counted)."""

    def __init__(self, rows: SplitRows, st: KKTStructure, cones: Cones, delta: float, refine_steps: int,
                 tol: float, threads: int = 1) -> None:
        self.rows, self.st, self.refine_steps, self.tol, self.threads = rows, st, refine_steps, tol, threads
        self.kkt = KKTSolver(st, delta, threads)
        self.sc = Scaling(cones, lin=False)
        # W⁻² c of the affine step, then less the second-order term: it lives in the Δs buffer the
        # caller passes to `scale` (every pass reads a cone's u before it writes that cone's Δs, and u
        # is dead from the step pass until the next scale pass writes it: 144 MB less at 10^6 points)
        self.u = np.zeros(0)
        self.x = np.zeros(0)  # the iterate's x (by reference, from `scale`): the passes form rz from it
        self.f_a, self.gs, self.gt = (np.empty(st.n_cols) for _ in range(3))
        # f (the combined right-hand side, then the refinement's check) overwrites f_a, which combine
        # reads last; cx (the refinement's correction) lives in gs, dead after combine: 80 MB less at
        # 10^6 points
        self.f, self.cx = self.f_a, self.gs

    def scale(self, alpha: float, ds: np.ndarray, dz: np.ndarray, s: np.ndarray, z: np.ndarray, x: np.ndarray,
              y: np.ndarray, q: np.ndarray, rx: np.ndarray) -> tuple[float, float, float, bool]:
        """Step (s, z) by alpha (ds, dz); the residuals (max |rz|; rx with Aeqᵀ y) of the new iterate
        and its scaling, normal matrix and affine right-hand side (KKTStructure.scale_pass; u into ds,
        which `combined` then overwrites with the step's Δs). x, s, z are held by reference until
        the next call (the other passes read them). Returns (sᵀz, hᵀz, max |rz|, inside)."""
        rows, st, sc = self.rows, self.st, self.sc
        self.u = ds
        out = st.scale_pass(alpha, ds, dz, s, z, x, rows.h, q, rx, sc.w_soc, sc.beta, self.kkt, self.u, self.f_a,
                            self.gs, self.threads)
        sc.s, sc.z, self.x = s, z, x
        if st.n_eq:
            ay = rows.aeq_t @ y
            rx += ay
            self.f_a -= ay
        return out

    def affine(self, ry: np.ndarray, dx: np.ndarray) -> float:
        """Factorise (the affine right-hand side forward-solved in the same sweep), the affine step's
        Δx into dx, and its step to the cone's boundary (<= 1); FloatingPointError when the
        factorisation is not finite."""
        st, sc, nb = self.st, self.sc, self.st.nb
        dx[:] = self.f_a
        if not self.kkt.factor(dx[:nb]):
            raise FloatingPointError("the factorisation is not finite")
        self.kkt.solve(dx, -ry, out=dx, forwarded=True)
        return st.affine_pass(sc.w_soc, sc.beta, dx, self.x, self.rows.h, sc.s, sc.z, self.u, self.gt, self.threads)

    def combined(self, sigma_mu: float, rx: np.ndarray, ry: np.ndarray, dx: np.ndarray, dz: np.ndarray,
                 ds: np.ndarray, cap: float, refine: bool = True) -> tuple[np.ndarray, float, bool]:
        """Mehrotra's combined step into dx, dz, ds (f = f_a - σμ Gᵀ s⁻¹ + Gᵀ t); returns (Δy, its
        step to the cone's boundary (<= cap), whether Δz is finite).

        Refined only while its error is not small against what the step is to remove (the residual
        rx, or the tolerance): early iterations need none, the last ones need it. Always checked:
        gating the check on rx (below 1e-8) let the drift start above it and grow (a 7-point lap,
        dual residual 2e-8 -> 12 in 15 iterations, NumericalError; measured). Δz is refined
        incrementally: recomputing it as W⁻²(G Δx + c) from a refined Δx multiplies the rounding of
        G Δx by W⁻², which reaches 1e16 on the active rows near the optimum (the dual residual then
        grew from 1e-10 to 1e-1 in four iterations, measured); a correction δ of Δx moves Δz by
        W⁻² G δ, a product of small terms. Small means a tenth of rx, floored at 1e-2 tol_feas
        (relative to ||q||∞): a step then removes at least 90 % of what it would with an exact solve.
        At a hundredth (floored at 1e-3 tol_feas), Monza §7 at 10^6 points took 16 refinements, each a
        KKT solve and a step pass (~0.11 s). It now takes 14 (one in each of the last 14 iterations;
        counted again 2026-12-22, the first count's 10 was wrong), with the same 30 iterations and
        width (4.18e-9). At 10^5 points the lap and time-accel keep their iterations, and their widths
        stay within 1 %. All 144 `make compare` cases and all 80 gap-study cases were certified, the
        widest at 6.1e-10 and 1.38e-9 (measured 2026-12-22)."""
        rows, st, sc, f, cx = self.rows, self.st, self.sc, self.f, self.cx
        cone_ops.combine(self.f_a, -sigma_mu, self.gs, self.gt, f)
        _, dy = self.kkt.solve(f, -ry, out=dx)
        checked = refine and self.refine_steps > 0
        step, finite = st.step_pass(sc.w_soc, sc.beta, dx, self.u, sigma_mu, self.x, rows.h, sc.s, sc.z, dz, ds,
                                    False, cap, rx, f if checked else None, self.threads)
        good_enough = 0.1 * max(_max_abs(rx), self.tol)
        for _ in range(self.refine_steps if checked else 0):
            if st.n_eq:
                f += rows.aeq_t @ dy
            e2 = ry + rows.aeq @ dx
            if max(_max_abs(f), _max_abs(e2)) <= good_enough:
                break
            f *= -1.0
            _, cy = self.kkt.solve(f, -e2, out=cx)
            step, finite = st.step_pass(sc.w_soc, sc.beta, cx, self.u, 0.0, self.x, rows.h, sc.s, sc.z, dz, ds,
                                        True, cap, rx, f, self.threads)  # f: the new check
            dx += cx
            dy = dy + cy
        return dy, step, finite


@dataclass
class Start:
    """A primal–dual start in the method's numbering (x over st's columns, y over the zero rows, s and z
    over the cone rows in st's order), e.g. an earlier solve's iterate: `inside` checks that s and z
    are strictly inside the cone and returns them. `of_solution` makes one from a solution of
    conic.build's numbering, s = h - G x, both s and z moved `shift` along the cone's identity past
    their violation."""

    x: np.ndarray
    y: np.ndarray
    s: np.ndarray
    z: np.ndarray

    @classmethod
    def of_solution(cls, st: KKTStructure, rows: SplitRows, x: np.ndarray, z: np.ndarray, shift: float) -> Start:
        """From x (conic.build's columns) and z (over A's rows: IPMOutcome's), shifted by `shift` > 0."""
        cones = Cones(st.n_lin, st.n_soc)
        xm = st.to_perm(x)
        s, zc = st.g_mul(xm, -1.0, rows.h), z[rows.cone_rows]
        for v in (s, zc):
            cones.shift(v, shift + max(cones.violation(v), 0.0))
        return cls(xm, z[rows.zero_rows].copy(), s, zc)

    def inside(self, cones: Cones) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(x, y, s, z), or ValueError naming the vector that is not strictly inside the cone."""
        for name, v in (("s", self.s), ("z", self.z)):
            worst = cones.violation(v)
            if not worst < 0:
                raise ValueError(f"the start's {name} is not strictly inside the cone (violation {worst:.3g})")
        return self.x, self.y, self.s, self.z


def _initial_point(rows: SplitRows, st: KKTStructure, cones: Cones, q: np.ndarray, delta: float
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """CVXOPT's starting point: x, s from min ||s|| s.t. G x + s = h, Aeq x = beq; z, y from min
    ||z|| s.t. Gᵀz + Aeqᵀy + q = 0; s and z shifted into the cone's interior (by 1 + their
    violation) when they are not in it."""
    unit = Scaling.unit(cones)
    kkt = KKTSolver(st, delta)
    kkt.assemble(unit.d_lin, unit.w_soc, unit.beta)
    kkt.factor()
    x, _ = kkt.solve(st.gt_mul(rows.h), rows.beq)
    s = st.g_mul(x, -1.0, rows.h)
    u, y = kkt.solve(-q, np.zeros(len(rows.beq)))
    z = st.g_mul(u)
    for v in (s, z):
        shift = cones.violation(v)
        if shift >= -1e-8:
            cones.shift(v, 1.0 + shift)
    return x, y, s, z


def interior_point(q: np.ndarray, st: KKTStructure, rows: SplitRows, settings: dict[str, float] | None = None,
                   x0: np.ndarray | None = None, start: Start | None = None) -> IPMOutcome:
    """Run the method on one conic problem (its objective q in the structure's numbering, `st.to_perm`
    of conic.build's; its structure `st`, its rows split; A itself is not read); see the module
    docstring for the algorithm and the statuses. `x0` (the structure's numbering too): a primal
    start, its slacks shifted into the cone by settings["warm_shift"] (x10 until inside); taken
    over as the iterate (overwritten) when it is used. `start`: a whole primal–dual start instead
    (Start; taken over), for warm-start studies (experiments/bench.py --groups warmstart). Every vector of
    an iteration lives in buffers allocated here once (at 10^6 points one vector over the cone rows
    is 144 MB): four over the cone rows (s, z, Δs, Δz; u lives in Δs, rz is formed where used)."""
    opt = IPM_SETTINGS | (settings or {})
    t0 = time.perf_counter()
    cones = Cones(st.n_lin, st.n_soc)
    h, beq = rows.h, rows.beq
    delta = opt["static_reg"]
    if start is not None:
        x, y, s, z = start.inside(cones)
    else:
        x, y, s, z = _initial_point(rows, st, cones, q, delta)
    if start is None and x0 is not None and np.all(np.isfinite(x0)):
        sw = st.g_mul(x0, -1.0, h)
        shift = opt["warm_shift"]
        while cones.violation_shifted(sw, shift) >= 0 and shift < 1e3:
            shift *= 10
        if shift < 1e3:
            cones.shift(sw, shift)
            x, s = x0, sw
    h_scale = max(1.0, _max_abs(h), _max_abs(beq))
    q_scale = max(1.0, _max_abs(q))
    newton = _Newton(rows, st, cones, delta, int(opt["refine_steps"]), 1e-2 * opt["tol_feas"] * q_scale,
                     int(opt["threads"]) or numba.get_num_threads())
    rx, dx = np.empty(st.n_cols), np.empty(st.n_cols)
    dz, ds = np.empty(st.n_rows), np.empty(st.n_rows)
    status, it = "MaxIterations", 0
    pres = dres = gap = math.inf
    loose = False  # whether the iterate (the last measured) meets 100x the tolerances
    stalls = 0
    alpha = 0.0  # no step yet: the residuals, scaling and normal matrix of the start
    for it in range(int(opt["max_iter"]) + 1):
        gap, hz, rz_max, inside = newton.scale(alpha, ds, dz, s, z, x, y, q, rx)
        ry = rows.aeq @ x - beq
        pcost = float(q @ x)
        pres = max(rz_max, _max_abs(ry)) / h_scale
        dres = _max_abs(rx) / q_scale
        # the gap relative to the objective however small it is (a certificate's width is relative:
        # with max(1, |pcost|) a 3-point lap of 0.0083 s stopped at 1.2e-7 relative, uncertifiable;
        # found by hypothesis), tol_gap_abs its floor for an objective at 0
        gap_tol = max(opt["tol_gap_rel"] * abs(pcost), opt["tol_gap_abs"])
        # 100x the tolerances: the fallback below (False where a residual is not finite)
        loose = pres <= 100 * opt["tol_feas"] and dres <= 100 * opt["tol_feas"] and gap <= 100 * gap_tol
        if not (math.isfinite(pres) and math.isfinite(dres) and math.isfinite(gap)):
            status = "NumericalError"
            break
        if pres <= opt["tol_feas"] and dres <= opt["tol_feas"] and gap <= gap_tol:
            status = "Solved"
            break
        ray = -(hz + float(beq @ y))
        if ray > 0 and cone_ops.max_abs_diff(rx, q) <= 1e-8 * ray:  # Gᵀz + Aeqᵀy = rx - q
            status = "PrimalInfeasible"
            break
        if it == opt["max_iter"]:
            status = "MaxIterations"
            break
        left = remaining_s()
        if time.perf_counter() - t0 > min(opt["time_limit"], math.inf if left is None else left):
            status = "MaxTime"
            break
        try:
            if not inside:
                raise FloatingPointError("an iterate left the interior of the cone")
            alpha_a = newton.affine(ry, dx)
            sigma = min(1.0, max(0.0, 1.0 - alpha_a)) ** 3
            dy, step, finite = newton.combined(sigma * gap / cones.degree, rx, ry, dx, dz, ds,
                                               1.0 / opt["step_fraction"])
            alpha = min(1.0, opt["step_fraction"] * step)
        except (FloatingPointError, np.linalg.LinAlgError, ZeroDivisionError):
            status = "NumericalError"
            break
        if not (alpha > 0 and finite and cone_ops.all_finite(dx)):
            status = "NumericalError"
            break
        stalls = stalls + 1 if alpha < 1e-8 else 0
        if stalls >= 3:
            status = "InsufficientProgress"
            break
        cone_ops.axpy(alpha, dx, x)
        y = y + alpha * dy
    # a breakdown after the iterate met the loose tolerances: that iterate (every break above comes
    # before x, y, z are stepped) is the result, AlmostSolved. No copy of an earlier loose iterate is
    # kept (184 MB at 10^6 points): one that is not loose any more ends as the failure it is
    if status in ("NumericalError", "InsufficientProgress") and loose:
        status = "AlmostSolved"
    del newton, dz, ds, s  # the iteration's buffers, before the outcome's z and x are allocated
    z_full = np.empty(rows.n_rows)
    cone_ops.scatter(z, rows.row_order, len(rows.zero_rows), z_full)
    z_full[rows.zero_rows] = y
    return IPMOutcome(status, st.from_perm(x), z_full, it, pres, dres, gap, time.perf_counter() - t0)


def _dp_start(problem: SpeedProblem, conic: ConicProblem) -> np.ndarray | None:
    """The DP's profile as a primal start (a hair inside: b (1 - 1e-6)), with the r, t and shares
    the certificate builds for a profile; None where it stands still. Measured, Monza §7: 30 -> 26
    iterations at 10^4 points, 39 -> 26 at 10^5 (13.4 -> 8.6 s); the certificate, not the start,
    is what makes a result trustworthy."""
    built = point_x(problem, conic, greatest_profile_sq(problem) / conic.unit_mps ** 2 * (1 - 1e-6))
    if isinstance(built, str):
        return None
    x, _ = built
    return 0.5 * (x.lo + x.hi)


@contextmanager
def _heap_kept() -> Iterator[None]:
    """glibc only: while the method runs, big arrays come from the heap and freed memory stays
    there. By default an array over 32 MB is a fresh mmap, whose pages the kernel faults in and
    zeroes on first touch, for every temporary of every iteration: at 10^6 points (vectors of
    1.4e8 bytes) 5.8 s per iteration, 3.5 s with this (measured side by side). Restored and the
    heap trimmed afterwards; a no-op where there is no glibc."""
    try:
        libc = ctypes.CDLL("libc.so.6")
        mallopt, trim = libc.mallopt, libc.malloc_trim
    except (OSError, AttributeError):
        yield
        return
    m_trim_threshold, m_top_pad, m_mmap_max = -1, -2, -4
    mallopt(m_mmap_max, 0)
    mallopt(m_trim_threshold, 2 ** 30)
    mallopt(m_top_pad, 2 ** 28)
    try:
        yield
    finally:
        mallopt(m_mmap_max, 65536)  # glibc's defaults
        mallopt(m_trim_threshold, 128 * 1024)
        mallopt(m_top_pad, 128 * 1024)
        trim(0)


def prepared(problem: SpeedProblem, kind: Kind, settings: dict[str, float] | None = None
             ) -> tuple[KKTStructure, SplitRows, np.ndarray, np.ndarray | None]:
    """conic.build's rows for the method: (structure, rows split, q, the DP's start or None when it
    is off or stands still), q and the start in the method's numbering only (conic.build's copies:
    80 MB at 10^6 points). A is not kept through the method (0.5 GB at 10^6 points)."""
    conic = build(problem, kind, speed_unit_mps(kind))
    st = structure_of(conic, problem.n, problem.closed)
    rows = split_rows(conic, st)
    x0 = _dp_start(problem, conic) if (IPM_SETTINGS | (settings or {}))["warm_start"] else None
    return st, rows, st.to_perm(conic.q), None if x0 is None else st.to_perm(x0)


def run(q: np.ndarray, st: KKTStructure, rows: SplitRows, settings: dict[str, float] | None = None,
        x0: np.ndarray | None = None, start: Start | None = None) -> IPMOutcome:
    """interior_point with its big arrays from the heap (_heap_kept) and BLAS on one thread:
    OpenBLAS's idle workers spin on a core after each call (the iteration's dot products), and the
    passes' two threads then shared the other core. Monza §7 at 10^5 points: scale pass 33.6 -> 19.0
    ms, affine 15.2 -> 9.0, step 13.7 -> 8.3, the solve 2.60 -> 1.83 s (measured 2026-12-18)."""
    with _heap_kept(), threadpool_limits(limits=1, user_api="blas"):
        return interior_point(q, st, rows, settings, x0, start)


def solve_structured(problem: SpeedProblem, kind: Kind = "time", settings: dict[str, float] | None = None
                     ) -> SpeedProfile:
    """Solve P_max ('max') or P_time ('time') with the structured interior-point method.

    :param problem: any SpeedProblem (n points; open or closed, every row family of §5/§7)
    :param kind: "max" or "time"
    :param settings: overrides of IPM_SETTINGS (e.g. {"max_iter": 50})
    :returns: a SpeedProfile (speed_mps shape (n,) [m/s]) that is `solved` only when its dual proves
        the optimum to CERTIFY_WIDTH (extras["proof"]); a status met by its own tolerances alone is
        reported as inaccurate, never as a result
    :raises SolverError: when the conic rows do not have the per-point structure (MODEL.md §9)"""
    t0 = time.perf_counter()
    unit = speed_unit_mps(kind)
    st, rows, q, x0 = prepared(problem, kind, settings)
    build_t = time.perf_counter() - t0  # the DP's start included
    out = run(q, st, rows, settings, x0)
    extras = {"ipm_seconds_per_iteration": out.time_s / max(out.iterations, 1), "ipm_band_width": st.width}
    del st, rows  # the method's copy of G and h (0.9 GB at 10^6 points) is not held through the proof
    t1 = time.perf_counter()
    conic = build(problem, kind, unit)
    build_t += time.perf_counter() - t1
    result = convex_result(problem, conic, "structured", "structured IPM", out.status,
                           classify(problem, clarabel_status(out.status)), out.x, out.z, build_time_s=build_t,
                           solve_time_s=out.time_s, solver_status=out.status, iterations=out.iterations,
                           primal_residual=out.primal_residual, dual_residual=out.dual_residual)
    result = replace(result, extras=result.extras | extras)
    if result.status == "solved" and not result.certified:
        cert = result.extras["proof"]
        return replace(result, status="inaccurate", speed_mps=result.speed_mps,
                       message=f"structured IPM: {out.status} by its own tolerances, but its certificate does not "
                               f"prove the optimum ({result.message.split('; ', 1)[-1]}); not counted as a solution",
                       certified=False) if cert is not None else result
    return result
