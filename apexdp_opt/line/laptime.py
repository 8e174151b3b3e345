"""A line's §7 lap, proven (MODEL.md §8, §11), its sensitivity to the line, and the sequential
convex minimum-time route (§11 (a)).

- `certified_lap`: any line (points) resampled at one spacing by its spline and its §7 lap
  certified by a convex method: the proven interval, the DP's lap and its proven gap.
- `lap_sensitivity`: ∂T*/∂d_k and ∂T*/∂κ_p of the certified optimum on a line's own points, by
  the envelope theorem: with L(x, y; θ) = qᵀx + yᵀ(A(θ) x − h(θ)) at the primal–dual optimum,
  ∂T*/∂θ = yᵀ(∂A/∂θ x − ∂h/∂θ). The rows' derivatives are central differences of conic.build
  itself (one row declaration), each row attributed to the one segment or point it depends on.
- `minimum_time`: trust-region convex steps in the offsets n, driven by ∂T*/∂n (the chain through
  the polyline's chords and three-point curvature), each step accepted only when the new line's
  certified lap is below the old one's certified lower bound.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import scipy.sparse as sp

from ..errors import SolverError
from ..geometry import curvature_per_m, segment_lengths_m
from ..inputs import CarConfig, LapModel, Track, resampled
from ..methods import CONVEX_METHODS, solve
from ..problem import SpeedProblem, build_problem
from .band import Band
from .objectives import LineProgram, bound_rows, solve_program
from .offset import linear_curvature, stencil_jacobian

DEFAULT_LAP_METHOD = "clarabel-direct"


@dataclass(frozen=True)
class LapProof:
    """A line's certified §7 lap: the proven interval [s], the DP's lap and proven gap, the method,
    its status, the points it was proven on (resampled, shape (n, 2) [m]) and their speeds [m/s]."""

    certified: bool
    lower_s: float
    upper_s: float
    dp_lap_s: float
    dp_gap: tuple[float, float]
    method: str
    solver_status: str
    message: str
    points_m: np.ndarray
    speed_mps: np.ndarray | None
    solve_time_s: float

    def record(self) -> dict[str, Any]:
        """The JSON fields of the proof (no arrays)."""
        return {"certified": self.certified, "lap_time_lower_s": self.lower_s, "lap_time_upper_s": self.upper_s,
                "dp_lap_time_s": self.dp_lap_s, "dp_gap_lower": self.dp_gap[0], "dp_gap_upper": self.dp_gap[1],
                "method": self.method, "solver_status": self.solver_status, "n_points": len(self.points_m),
                "message": self.message, "solve_time_s": self.solve_time_s}


def _proof_of(problem: SpeedProblem, method: str) -> tuple[LapProof, Any]:
    if method not in CONVEX_METHODS:
        raise SolverError(f"a line's lap is proven by a convex method ({', '.join(CONVEX_METHODS)}), not {method!r}")
    t0 = time.perf_counter()
    result = solve(problem, method, "time")
    cert = result.extras.get("proof")
    elapsed = time.perf_counter() - t0
    if cert is None or not cert.verified:
        reason = "no dual vector" if cert is None else cert.failure
        return LapProof(False, math.nan, math.nan, math.nan, (math.nan, math.nan), method, result.solver_status,
                        f"{result.status}: {result.message} ({reason})", problem.xy_m, None, elapsed), result
    return LapProof(cert.certified, cert.lower, cert.upper, cert.dp_value, cert.dp_gap, method, result.solver_status,
                    result.message, problem.xy_m, result.speed_mps, elapsed), result


def certified_lap(points_m: np.ndarray, closed: bool, car: CarConfig, lap: LapModel, spacing_m: float,
                  method: str = DEFAULT_LAP_METHOD, name: str = "line", surface_grip: float = 1.0) -> LapProof:
    """The line through `points_m` (shape (m, 2) [m]) resampled by its spline at about `spacing_m`
    (MODEL.md §2: the spline's own curvature and arc lengths) and its §7 lap certified by `method`.
    The same route for every line, whatever produced it."""
    pts = np.asarray(points_m, dtype=float)
    length = float(np.sum(segment_lengths_m(pts, closed)))
    n = max(int(round(length / spacing_m)) + (0 if closed else 1), 8)
    track = resampled(Track(name=name, racing_line_m=pts, surface_grip=surface_grip, closed=closed), n)
    return _proof_of(build_problem(car, track, lap.options(car, closed=closed)), method)[0]


# --- sensitivities -----------------------------------------------------------------------------
# The row blocks whose coefficients depend on segment lengths, one segment per row (per triple in
# the time cones); curvature enters the bound rows (one point each) and the ellipses (their exit or
# entry point). `_owners` attributes each row; a row that changes without an owner is an error.
LENGTH_BLOCKS = ("braking", "accel", "brake_share", "drive_share", "power", "time")
# Relative step of the rows' central differences: their coefficients are affine in d and κ but for
# √d (the time cone) and μg/(κ − μC/m) (the bound row), whose second derivatives make the error
# ~1e-10 relative at this step, far below what the certificate's width resolves.
ROW_STEP = 1e-5


def _owners(problem: SpeedProblem, conic: Any, of: str) -> np.ndarray:
    """For each row of the conic problem, the segment (of='d') or point (of='kappa') whose length or
    curvature it depends on, −1 for none."""
    owner = np.full(conic.a.shape[0], -1)
    i, j = problem.seg_from, problem.seg_to
    for name, rows in conic.blocks.items():
        k = np.arange(rows.stop - rows.start) // (3 if conic.block_cones[name] == "soc3" else 1)
        if of == "d" and name in LENGTH_BLOCKS:
            owner[rows] = k
        elif of == "kappa" and name == "bound":
            owner[rows] = k
        elif of == "kappa" and name == "brake_ellipse":
            owner[rows] = j[k]
        elif of == "kappa" and name == "drive_ellipse":
            owner[rows] = i[k]
    return owner


def lap_sensitivity(problem: SpeedProblem, result: Any) -> tuple[np.ndarray, np.ndarray]:
    """(∂T*/∂d, ∂T*/∂κ): the certified optimum's sensitivity to each segment's length [s/m], shape
    (segments,), and each point's curvature [s·m], shape (n,), from a convex solve `result` of
    `problem` (its extras' primal x and certified dual y). The envelope theorem (module docstring);
    a row whose coefficients change under a perturbation it is not attributed to is an error."""
    from ..formulations.conic import build

    cert, x = result.extras.get("proof"), result.extras.get("primal")
    if cert is None or x is None:
        raise SolverError(f"{result.method}: no primal-dual pair to take sensitivities from ({result.status})")
    y, unit = cert.dual, cert.unit_mps
    out = []
    for of, base in (("d", problem.segment_length_m), ("kappa", problem.curvature_per_m)):
        step = ROW_STEP * np.maximum(np.abs(base), 1e-3 if of == "kappa" else 1e-6)
        field_name = "segment_length_m" if of == "d" else "curvature_per_m"
        plus = build(replace(problem, **{field_name: base + step}), "time", unit)
        minus = build(replace(problem, **{field_name: base - step}), "time", unit)
        change = (plus.a - minus.a) @ x - (plus.h - minus.h)
        owner = _owners(problem, plus, of)
        stray = np.flatnonzero((owner < 0) & (np.abs(change) > 0))
        if len(stray):
            raise SolverError(f"row {int(stray[0])} changes with {of} but is attributed to no segment or point")
        grad = np.zeros(len(base))
        np.add.at(grad, owner[owner >= 0], (y * change)[owner >= 0])
        out.append(grad / (2 * step))
    return out[0], out[1]


def _geometry_jacobians(band: Band, offset_m: np.ndarray) -> tuple[sp.csr_matrix, sp.csr_matrix]:
    """(∂d/∂n, ∂κ/∂n) of the polyline c_i + n_i ν_i (chords, unsigned three-point curvature)."""
    segs = band.n if band.closed else band.n - 1
    jd = stencil_jacobian(lambda n: segment_lengths_m(band.points_m(n), band.closed), offset_m, np.arange(segs),
                          band.closed)
    jk = stencil_jacobian(lambda n: curvature_per_m(band.points_m(n), band.closed), offset_m, np.arange(band.n),
                          band.closed)
    return jd, jk


def offset_problem(band: Band, offset_m: np.ndarray, car: CarConfig, lap: LapModel, surface_grip: float = 1.0
                   ) -> SpeedProblem:
    """The §7 lap problem on the polyline c_i + n_i ν_i of the band's grid (its chords and
    three-point curvature: the line taken as given, MODEL.md §2)."""
    track = Track(name=band.name, racing_line_m=band.points_m(offset_m), surface_grip=surface_grip, closed=band.closed)
    return build_problem(car, track, lap.options(car, closed=band.closed))


def lap_gradient(band: Band, offset_m: np.ndarray, problem: SpeedProblem, result: Any) -> np.ndarray:
    """∂T*/∂n [s/m], shape (N,): the envelope sensitivities chained through the polyline's geometry."""
    dt_dd, dt_dk = lap_sensitivity(problem, result)
    jd, jk = _geometry_jacobians(band, offset_m)
    return jd.T @ dt_dd + jk.T @ dt_dk


# --- route (a): sequential convex steps --------------------------------------------------------
# The step's proximal terms: (λ/2)(h ||M δ||² + h ||δ||²/ℓ⁴), M the linearised curvature operator
# (a smooth step: jagged offsets cost curvature, which costs time) and ℓ = 50 m beyond which a smooth
# shift is damped by the second term alone. λ is halved after a step that achieves at least
# GOOD_RATIO of its predicted decrease, multiplied by 4 after a rejected one.
SMOOTH_LENGTH_M = 50.0
# Steps live on a cubic B-spline of control offsets this far apart (`control_basis`): steps in the
# grid's own offsets grew a grid-scale zig-zag (Monza at 2 m, 60 steps: three-point curvature
# alternating 0.0103 / 0.0010 / 0.0102 1/m at 9 mm amplitude) that the polyline's lap rewards and
# the spline of the same points does not (polyline lap 102.78 s, resampled 103.38 s).
CONTROL_SPACING_M = 5.0
# ... and at least this many grid steps apart: route (b) at 4 m with controls 5 m apart reached a
# polyline lap of 101.71 s on Monza whose resampled curve certifies at 103.57 s (measured)
CONTROL_STEPS = 3
FIRST_STEP_M = 1.0
GOOD_RATIO = 0.5
STOP_REL = 1e-6  # stop when a step's predicted decrease is below this share of the lap
MAX_STEPS = 150
MAX_REJECTIONS = 8


@dataclass(frozen=True)
class TimeSolve:
    """Route (a)'s outcome: status ("solved": stationary to STOP_REL; "stopped": the step limit; "failed":
    no step accepted or a lap not proven), offsets on the band [m], the last proof, the history."""

    status: str
    message: str
    offset_m: np.ndarray | None
    proof: LapProof | None
    steps: int
    solve_time_s: float
    history: list[dict[str, Any]] = field(default_factory=list)


def control_basis(band: Band, spacing_m: float = CONTROL_SPACING_M) -> sp.csr_matrix:
    """B, shape (N, controls): the uniform cubic B-spline basis (periodic on a closed band, clamped
    open) that carries a step δ = B δz from control offsets about max(spacing_m, CONTROL_STEPS grid
    steps) apart onto the grid."""
    n = band.n
    controls = max(int(round(band.length_m / max(spacing_m, CONTROL_STEPS * band.step_m))), 4)
    t = np.arange(n) * (controls / (n if band.closed else n - 1))
    j = np.floor(t).astype(int)
    u = t - j
    weights = [(1 - u) ** 3 / 6, (3 * u ** 3 - 6 * u ** 2 + 4) / 6, (-3 * u ** 3 + 3 * u ** 2 + 3 * u + 1) / 6, u ** 3 / 6]
    size = controls if band.closed else controls + 1
    rows, cols, vals = [], [], []
    for k, w in enumerate(weights):
        c = j + k - 1
        c = c % size if band.closed else np.clip(c, 0, size - 1)
        rows.append(np.arange(n))
        cols.append(c)
        vals.append(w)
    return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, size))


def band_start(band: Band, basis: sp.csr_matrix, method: str = "clarabel-direct") -> np.ndarray | None:
    """The offsets [m] of the line on the control B-spline `basis` that bends the band's reference
    least into the band (route (a)'s step program from n = 0 without a gradient: min h‖M B z‖² +
    h‖B z‖²/ℓ⁴ with lo ≤ B z ≤ hi): the minimum-time routes' start on a band about another line,
    whose reference can come closer to an edge than the band allows. Clipping the reference would
    put the bound's kinks into the line; the nearest offsets alone (min ‖B z‖²) bend it sharply
    where it meets a bound (IMS at 1 m: 52.48 s against the reference's 44.0 s). None when
    Clarabel does not solve it."""
    curvature_basis = (linear_curvature(band)[0] @ basis).tocsr()
    zero = np.zeros(band.n)
    out = solve_program(_step_program(band, basis, curvature_basis, zero, zero, 1.0), method)
    return None if out.offset_m is None else np.clip(basis @ out.offset_m, band.offset_lo_m, band.offset_hi_m)


def _step_program(band: Band, basis: sp.csr_matrix, curvature_basis: sp.csr_matrix, offset_m: np.ndarray,
                  grad: np.ndarray, lam: float) -> LineProgram:
    """The step QP in the control offsets δz (δ = B δz on the grid): min gᵀBδz + the proximal
    terms, lo − n ≤ B δz ≤ hi − n; `curvature_basis` is M B (M the linearised curvature operator)."""
    w = math.sqrt(lam * band.step_m / 2)
    ls = sp.vstack([w * curvature_basis, (w / SMOOTH_LENGTH_M ** 2) * basis]).tocsr()
    a, g = bound_rows(basis, band.offset_lo_m - offset_m, band.offset_hi_m - offset_m)
    return LineProgram("curvature", basis.shape[1], ls, np.zeros(ls.shape[0]), basis.T @ grad, a, g, 2 * band.n, 0)


def minimum_time(band: Band, start_offset_m: np.ndarray, car: CarConfig, lap: LapModel,
                 method: str = DEFAULT_LAP_METHOD, max_steps: int = MAX_STEPS, surface_grip: float = 1.0) -> TimeSolve:
    """Route (a) of MODEL.md §11 from `start_offset_m` (a line on the control B-spline: `band_start`): see the module
    docstring. Every accepted line's lap is certified, and is below the last one's proven lower bound."""
    t0 = time.perf_counter()
    n_cur = np.clip(np.asarray(start_offset_m, dtype=float), band.offset_lo_m, band.offset_hi_m)
    problem = offset_problem(band, n_cur, car, lap, surface_grip)
    proof, result = _proof_of(problem, method)
    if not proof.certified:
        return TimeSolve("failed", f"the start line's lap is not proven: {proof.message}", None, proof, 0,
                         time.perf_counter() - t0)
    history: list[dict[str, Any]] = [{"step": 0, "lap_upper_s": proof.upper_s, "lap_lower_s": proof.lower_s}]
    lam: float | None = None
    basis = control_basis(band)
    curvature_basis = (linear_curvature(band)[0] @ basis).tocsr()
    grad = lap_gradient(band, n_cur, problem, result)
    rejections, status, message, steps = 0, "stopped", f"step limit {max_steps} reached", 0
    for steps in range(1, max_steps + 1):
        if lam is None:  # scale λ so that the first step moves about FIRST_STEP_M
            trial = solve_program(_step_program(band, basis, curvature_basis, n_cur, grad, 1.0), "clarabel-direct")
            if trial.offset_m is None:
                return TimeSolve("failed", f"step QP: {trial.solver_status}", n_cur, proof, steps, time.perf_counter() - t0,
                                 history)
            lam = max(float(np.max(np.abs(basis @ trial.offset_m))), 1e-12) / FIRST_STEP_M
        step = solve_program(_step_program(band, basis, curvature_basis, n_cur, grad, lam), "clarabel-direct")
        if step.offset_m is None:
            return TimeSolve("failed", f"step QP: {step.solver_status}", n_cur, proof, steps, time.perf_counter() - t0,
                             history)
        delta = basis @ step.offset_m
        predicted = -float(grad @ delta)
        if predicted <= STOP_REL * proof.upper_s:
            status, message = "solved", (f"stationary: the step's predicted decrease {predicted:.2e} s is below "
                                         f"{STOP_REL:g} of the lap")
            break
        n_new = np.clip(n_cur + delta, band.offset_lo_m, band.offset_hi_m)
        prob_new = offset_problem(band, n_new, car, lap, surface_grip)
        proof_new, res_new = _proof_of(prob_new, method)
        accepted = proof_new.certified and proof_new.upper_s < proof.lower_s
        history.append({"step": steps, "lambda": lam, "predicted_s": predicted, "max_move_m": float(np.max(np.abs(delta))),
                        "lap_upper_s": proof_new.upper_s, "lap_lower_s": proof_new.lower_s, "accepted": accepted,
                        "solver_status": proof_new.solver_status})
        if accepted:
            ratio = (proof.upper_s - proof_new.upper_s) / predicted
            n_cur, problem, proof, result = n_new, prob_new, proof_new, res_new
            grad = lap_gradient(band, n_cur, problem, result)
            rejections = 0
            if ratio >= GOOD_RATIO:
                lam /= 2
        else:
            rejections += 1
            lam *= 4
            if rejections > MAX_REJECTIONS:
                status, message = "solved", f"no lower certified lap within {MAX_REJECTIONS} shrinking steps: stationary"
                break
    accepted_steps = sum(1 for h in history if h.get("accepted"))
    if accepted_steps == 0:
        status, message = "failed", f"no step accepted ({message})"
    return TimeSolve(status, message, n_cur, proof, steps, time.perf_counter() - t0, history)
