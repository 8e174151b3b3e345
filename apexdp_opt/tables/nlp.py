"""MODEL.md §12's rows for IPOPT (CasADi): the table car's speed profile as a nonlinear program,
beside its DP (tables.dp). Variables: the speeds v_i (in units of NLP_SPEED_UNIT_MPS), and per
segment the tyre's driving and braking parts f_k, r_k >= 0 with f_k >= a_k, r_k >= -a_k, so that
the combined limit is smooth for every p in [1, 2]:
  (f_k / (μ_i ax(v_i)))^p + (κ_i v_i² / (μ_i ay(v_i)))^p <= 1      (driving, at the entry i)
  (r_k / (μ_j axb(v_j)))^p + (κ_j v_j² / (μ_j ay(v_j)))^p <= 1     (braking, at the exit j)
  f_k <= ax_mach(v_i),  v <= v_max  (the lateral limit κ v² <= μ ay(v) is implied),
minimising Σ 2 d_k / (v_i + v_j). The tables are CasADi's linear interpolants (their kinks kept,
the same functions as the DP's; their derivatives jump at the rows' speeds). IPOPT starts from the
DP's profile (feasible); its answer is a local optimum, reported with IPOPT's own status.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..formulations.nlp import IPOPT_OPTIONS, IPOPT_STATUS, NLP_SPEED_UNIT_MPS, SPEED_FLOOR_MPS
from .car import TableCar
from .dp import row_excess, segment_accelerations, solve_tables


PART_START_MPS2 = 1e-6


@dataclass(frozen=True)
class TableNLPResult:
    """IPOPT's answer: status (IPOPT's return status mapped as the speed NLP's: solved,
    inaccurate, infeasible, else failed), its raw status, speeds [m/s], lap time [s], the largest
    relative excess over §12's exact rows (tables.dp.row_excess), iterations."""

    status: str
    ipopt_status: str
    speed_mps: np.ndarray
    lap_time_s: float
    row_excess: float
    iterations: int


BSPLINE_MIN_ROWS = 8  # CasADi's cubic B-spline interpolant needs 2·3 + 2 rows


def _interpolant(name: str, xs: np.ndarray, ys: np.ndarray, interpolation: str) -> ca.Function:
    """A table as a CasADi function of v: linear (inline), or a cubic B-spline through its rows where
    it has BSPLINE_MIN_ROWS of them (a shorter table stays linear: few kinks, and CasADi refuses)."""
    if interpolation == "linear" or len(xs) < BSPLINE_MIN_ROWS:
        return ca.interpolant(name, "linear", [xs], ys, {"inline": True})
    return ca.interpolant(name, "bspline", [xs], ys)


def solve_tables_nlp(car: TableCar, kappa: np.ndarray, d: np.ndarray, closed: bool,
                     friction: np.ndarray | None = None, max_iter: int | None = None,
                     interpolation: str = "linear") -> TableNLPResult:
    """IPOPT on §12's rows (free start and end on an open line), from the DP's profile; `max_iter`
    overrides IPOPT's iteration limit (formulations.nlp.IPOPT_OPTIONS). `interpolation` "linear"
    (the DP's own tables, kinks kept) or "bspline" (CasADi's cubic B-spline through the same rows:
    C², not the exact rows between them; its profile is then a candidate to repair, not an answer
    to the exact rows, and its row excess says how far; tables of fewer than BSPLINE_MIN_ROWS rows
    stay linear)."""
    kappa = np.ascontiguousarray(np.abs(kappa), dtype=float)
    d = np.ascontiguousarray(d, dtype=float)
    n = len(kappa)
    mu = np.ones(n) if friction is None else np.ascontiguousarray(friction, dtype=float)
    tv, ax, axb, ay, mv, ma = car.arrays()
    f_ax, f_axb, f_ay = (_interpolant(name, tv, ys, interpolation) for name, ys in (("ax", ax), ("axb", axb), ("ay", ay)))
    m, kd, p = car.mass_kg, car.drag_kg_per_m, car.exponent
    segs = n if closed else n - 1
    i = np.arange(segs)
    j = (i + 1) % n
    x = ca.MX.sym("x", n + 2 * segs)
    v = x[:n] * NLP_SPEED_UNIT_MPS
    f_drive, r_brake = x[n:n + segs], x[n + segs:]
    vi, vj = v[ca.DM(i.tolist())], v[ca.DM(j.tolist())]
    acc = (vj**2 - vi**2) / (2 * d) + kd * (vi**2 + vj**2) / (2 * m)
    ay_i, ay_j = f_ay(vi), f_ay(vj)
    # (κ v² / (μ ay))^p as κ^p (v² / (μ ay))^p: on a straight (κ = 0) the pow of an exact 0 has a NaN
    # Hessian for 1 < p < 2 (IPOPT stopped with Invalid_Number_Detected, measured); the same value
    lat_i_p = kappa[i] ** p * (vi**2 / (mu[i] * ay_i))**p
    lat_j_p = kappa[j] ** p * (vj**2 / (mu[j] * ay_j))**p
    # the lateral row κ v² <= μ ay(v) is implied at every point (each is a segment's entry or exit,
    # and f, r >= 0): no row of its own
    rows = [f_drive - acc, r_brake + acc,
            (f_drive / (mu[i] * f_ax(vi)))**p + lat_i_p,
            (r_brake / (mu[j] * f_axb(vj)))**p + lat_j_p]
    lower = [np.zeros(segs), np.zeros(segs), np.full(segs, -np.inf), np.full(segs, -np.inf)]
    upper = [np.full(segs, np.inf), np.full(segs, np.inf), np.ones(segs), np.ones(segs)]
    if len(mv):
        f_m = _interpolant("mach", mv, ma, interpolation)
        rows.append(f_drive - f_m(vi))
        lower.append(np.full(segs, -np.inf))
        upper.append(np.zeros(segs))
    lap = ca.sum1(2 * d / (vi + vj))
    solver = ca.nlpsol("tables", "ipopt", {"x": x, "f": lap, "g": ca.vertcat(*rows)}, IPOPT_OPTIONS
                       | ({} if max_iter is None else {"ipopt.max_iter": max_iter}))
    start = solve_tables(car, kappa, d, closed, friction, check=False).speed_mps
    b0 = start**2
    a0 = segment_accelerations(b0, d, m, kd)
    # the parts start just inside f, r > 0: for 1 < p < 2 the Hessian of f^p is infinite at f = 0
    # (IPOPT stopped with Invalid_Number_Detected on a p = 1.5 table, measured)
    x0 = np.concatenate([np.maximum(start, SPEED_FLOOR_MPS) / NLP_SPEED_UNIT_MPS, np.maximum(a0, 0.0) + PART_START_MPS2,
                         np.maximum(-a0, 0.0) + PART_START_MPS2])
    lbx = np.concatenate([np.full(n, SPEED_FLOOR_MPS / NLP_SPEED_UNIT_MPS), np.zeros(2 * segs)])
    ubx = np.concatenate([np.full(n, car.v_max_mps / NLP_SPEED_UNIT_MPS), np.full(2 * segs, np.inf)])
    sol = solver(x0=x0, lbx=lbx, ubx=ubx, lbg=np.concatenate(lower), ubg=np.concatenate(upper))
    stats = solver.stats()
    raw = str(stats["return_status"])
    speed = np.asarray(sol["x"]).ravel()[:n] * NLP_SPEED_UNIT_MPS
    excess = float(row_excess(speed**2, kappa, d, mu, closed, m, kd, car.v_max_mps, p, tv, ax, axb, ay, mv, ma))
    status = IPOPT_STATUS.get(raw, "failed")
    lap_s = float(np.sum(2 * d / (speed[i] + speed[j]))) if status == "solved" else math.inf
    return TableNLPResult(status, raw, speed, lap_s, excess, int(stats.get("iter_count", -1)))
