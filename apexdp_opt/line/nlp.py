"""Route (b) of MODEL.md §11: the minimum lap time as one CasADi/IPOPT NLP in the speeds and the line.

Variables: the speeds v_i [m/s] at the grid's points and the control offsets z of the same cubic
B-spline as route (a) (laptime.control_basis), n = B z. The line's geometry is the polyline
c_i + n_i ν_i's own (chords, three-point curvature, written as expressions), and every speed row is
formulations.nlp.speed_rows, the §6/§7 rows of the speed NLP itself with that geometry, the lateral
row squared. The band's bounds are linear rows on n. Both routes therefore pose one problem:
T*(B z) over z (route (a) moves n = B z by steps B δz from a start on the B-spline).

Deviation from §11: §11 writes route (b) in curvilinear coordinates (n, the heading ξ, dt/ds = (1 −
nκ_c)/(v cos ξ)); this NLP keeps the offsets on its band's grid and takes the heading and
curvature from the offset points themselves, which is the same line to O(h²) and exactly the
geometry route (a) and the speed problems use.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
import scipy.sparse as sp

from ..formulations.nlp import (IPOPT_OPTIONS, IPOPT_STATUS, NLP_SPEED_UNIT_MPS, SPEED_FLOOR_MPS, initial_guess_mps,
                               speed_rows)
from ..inputs import CarConfig, LapModel
from .band import Band
from .laptime import control_basis, offset_problem


# IPOPT's attempts in turn: its monotone barrier (the speed NLP's setting) within a minute, then the
# adaptive one. Measured at 2 m (2026-12-24): monotone Monza 46 iterations 1.0 s, Austin 451 / 16 s,
# Hockenheim 370 / 270 s, Montreal over 600 s; adaptive Monza 548 / 20 s, Austin 819 / 28 s,
# Hockenheim 464 / 23 s, Montreal 1099 / 29 s, every solved lap the same to 1e-7.
ATTEMPTS: tuple[dict[str, Any], ...] = ({"ipopt.max_cpu_time": 60.0},
                                        {"ipopt.mu_strategy": "adaptive", "ipopt.max_cpu_time": 240.0})


@dataclass(frozen=True)
class NlpLine:
    """Route (b)'s outcome: IPOPT's status ("solved" only for Solve_Succeeded), the offsets [m] (None
    unless solved), its lap on the polyline [s], iterations, times [s]."""

    status: str
    solver_status: str
    offset_m: np.ndarray | None
    lap_time_s: float
    iterations: int
    solve_time_s: float
    extras: dict[str, Any] = field(default_factory=dict)


def _polyline_geometry(cx: Any, cy: Any, closed: bool) -> tuple[Any, Any]:
    """(chords d_k, signed three-point curvature κ_i) of the points (cx, cy) as CasADi expressions;
    an open line's end curvatures are 0 (MODEL.md §2)."""
    n = cx.shape[0]
    nxt = np.r_[np.arange(1, n), 0] if closed else np.arange(1, n)
    seg_from = np.arange(n) if closed else np.arange(n - 1)
    dx, dy = cx[ca.DM(nxt)] - cx[ca.DM(seg_from)], cy[ca.DM(nxt)] - cy[ca.DM(seg_from)]
    d = ca.sqrt(dx**2 + dy**2)
    mid = np.arange(n) if closed else np.arange(1, n - 1)
    prev, after = (mid - 1) % n, (mid + 1) % n
    ax, ay = cx[ca.DM(mid)] - cx[ca.DM(prev)], cy[ca.DM(mid)] - cy[ca.DM(prev)]
    bx, by = cx[ca.DM(after)] - cx[ca.DM(mid)], cy[ca.DM(after)] - cy[ca.DM(mid)]
    ex, ey = cx[ca.DM(after)] - cx[ca.DM(prev)], cy[ca.DM(after)] - cy[ca.DM(prev)]
    kappa_mid = 2 * (ax * by - ay * bx) / ca.sqrt((ax**2 + ay**2) * (bx**2 + by**2) * (ex**2 + ey**2))
    kappa = kappa_mid if closed else ca.vertcat(0, kappa_mid, 0)
    return d, kappa


def basis_fit(basis: sp.csr_matrix, offset_m: np.ndarray) -> np.ndarray:
    """The control offsets z [m] whose B-spline B z is nearest `offset_m` in least squares."""
    from scipy.sparse.linalg import lsqr

    return np.asarray(lsqr(basis, offset_m, atol=1e-12, btol=1e-12)[0])


def minimum_time_nlp(band: Band, start_offset_m: np.ndarray, car: CarConfig, lap: LapModel,
                     surface_grip: float = 1.0, max_iter: int = 3000) -> NlpLine:
    """Route (b) from `start_offset_m` (fitted on the control B-spline, `basis_fit`), the speeds started
    at a constant fraction of the slowest limit (formulations.nlp.initial_guess_mps, cold: the DP's
    profile sits on the ellipse's kinks), IPOPT tried with ATTEMPTS in turn (extras["attempts"]). Only
    Solve_Succeeded counts; anything else is reported with its status and no line."""
    t0 = time.perf_counter()
    n0 = np.clip(np.asarray(start_offset_m, dtype=float), band.offset_lo_m, band.offset_hi_m)
    problem = offset_problem(band, n0, car, lap, surface_grip)  # the physics (and the start's DP profile)
    basis = control_basis(band)
    size = basis.shape[1]
    x = ca.MX.sym("x", band.n + size)
    v = NLP_SPEED_UNIT_MPS * x[: band.n]
    z = x[band.n:]
    bm = ca.DM(basis)
    offset = ca.mtimes(bm, z)
    cx = band.xy_m[:, 0] + offset * band.normal[:, 0]
    cy = band.xy_m[:, 1] + offset * band.normal[:, 1]
    d, kappa = _polyline_geometry(cx, cy, band.closed)
    g, lbg, ubg, lap_time = speed_rows(problem, v, d, kappa)
    g.append(offset)
    lbg.append(band.offset_lo_m)
    ubg.append(band.offset_hi_m)
    lbx = np.concatenate([np.full(band.n, SPEED_FLOOR_MPS / NLP_SPEED_UNIT_MPS), np.full(size, -np.inf)])
    ubx = np.concatenate([np.full(band.n, problem.speed_cap_mps / NLP_SPEED_UNIT_MPS), np.full(size, np.inf)])
    x0 = np.concatenate([initial_guess_mps(problem, False) / NLP_SPEED_UNIT_MPS, basis_fit(basis, n0)])
    nlp = {"x": x, "f": lap_time, "g": ca.vertcat(*g)}
    bounds = {"lbx": lbx, "ubx": ubx, "lbg": np.concatenate(lbg), "ubg": np.concatenate(ubg)}
    build = time.perf_counter() - t0
    attempts: list[dict[str, Any]] = []
    for settings in ATTEMPTS:
        solver = ca.nlpsol("apexdp_line", "ipopt", nlp, IPOPT_OPTIONS | {"ipopt.max_iter": max_iter, "ipopt.tol": 1e-8}
                           | settings)
        sol = solver(x0=np.clip(x0, lbx, ubx), **bounds)
        stats = solver.stats()
        raw = str(stats["return_status"])
        attempts.append({"settings": settings, "solver_status": raw, "iterations": int(stats.get("iter_count", -1))})
        if IPOPT_STATUS.get(raw, "failed") == "solved":
            break
    status = IPOPT_STATUS.get(raw, "failed")
    xs = np.asarray(sol["x"]).ravel()
    offsets = basis @ xs[band.n:]
    elapsed = time.perf_counter() - t0
    extras = {"build_time_s": build, "controls": size, "attempts": attempts}
    iterations = sum(a["iterations"] for a in attempts)
    if status != "solved":
        return NlpLine(status, raw, None, float(sol["f"]), iterations, elapsed, extras)
    return NlpLine("solved", raw, np.clip(offsets, band.offset_lo_m, band.offset_hi_m), float(sol["f"]), iterations,
                   elapsed, extras)
