"""The prover of a table car's bracket (MODEL.md §12): T_lower <= T* <= T_upper for the exact discrete
lap, proven, and with it the DP's worst-case gap.

Lower side: the outer relaxation of tables.relax, solved by Clarabel in rounds of cuts (outer
approximation): round 0 cuts every point's room at the DP's speed and at SEED_SHARES of its range,
each later round at the relaxed optimum's speed wherever the relaxation's acceleration exceeds
the room there by more than CUT_TOLERANCE of the table's largest acceleration; each cut has two
slopes (the room's tangent, and the facet of the sampled upper hull above that speed: the concave
envelope's slope where the room is not concave), its intercept proven by branch and bound (tables.cuts.cut_sup). Machine cuts:
the facets of the machine table's upper hull in v. Every round's dual is projected and bounded
(certify.bounds), the best kept. Upper side: the DP's profile and any other (IPOPT's), each
repaired (_feasible) and checked on the exact rows in interval arithmetic; the least lap.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import clarabel
import numpy as np
import scipy.sparse as sp
from numba import njit, prange

from ..certify.bounds import project_dual
from ..certify.interval import down, up
from ..formulations.clarabel_direct import clarabel_cones
from ..formulations.common import CLARABEL_SETTINGS
from .car import TableCar
from .cuts import cut_sups, machine_sup, room_at, rooms_at, upper_hull
from .dp import segment_accelerations, solve_tables
from .relax import SPEED_UNIT_MPS, Cuts, Line, document, machine_top, proven_lower, proven_upper, relaxation, tops

CUT_TOLERANCE = 1e-9  # a relaxed acceleration this share of max ax above the room gets a cut
INTERCEPT_TOLERANCE = 1e-11  # a cut's intercept is proven within this share of max ax of its supremum
MAX_ROUNDS = 12
SHRINK = (1e-9, 1e-7, 1e-5)  # the feasible side's (1 - ε), tried in order
HULL_SAMPLES = 64
SEED_SHARES = (0.125, 0.25, 0.5, 0.75, 0.875, 1.0)  # round 0's cuts, as shares of each point's B


@njit(cache=True, parallel=True)
def _slopes(points: np.ndarray, brake: np.ndarray, at: np.ndarray, kappa: np.ndarray, mu: np.ndarray,
            b_top: np.ndarray, p: float, tv: np.ndarray, ax: np.ndarray, axb: np.ndarray, ay: np.ndarray) -> np.ndarray:
    """Two slopes per (point, column, b): the room's tangent at b (central difference) and the
    slope of the sampled upper hull's facet above b (float estimates: cut_sup proves the cut)."""
    out = np.empty((points.shape[0], 2))
    g = HULL_SAMPLES
    for c in prange(points.shape[0]):
        i = points[c]
        along = axb if brake[c] else ax
        top = b_top[i]
        b = min(max(at[c], 0.0), top)
        h = 1e-7 * top
        lo, hi = max(b - h, 0.0), min(b + h, top)
        out[c, 0] = (room_at(kappa[i], mu[i], p, tv, along, ay, hi) - room_at(kappa[i], mu[i], p, tv, along, ay, lo)) / (hi - lo)
        xs = np.empty(g + 1)
        ys = np.empty(g + 1)
        for k in range(g + 1):
            xs[k] = top * k / g
            ys[k] = room_at(kappa[i], mu[i], p, tv, along, ay, xs[k])
        hull = upper_hull(xs, ys)
        out[c, 1] = out[c, 0]
        for f in range(hull.shape[0] - 1):
            a, m = hull[f], hull[f + 1]
            if xs[a] <= b <= xs[m] and m - a > 1:  # b under a facet spanning a dip: the envelope's slope
                out[c, 1] = (ys[m] - ys[a]) / (xs[m] - xs[a])
    return out


def _tyre_cuts(car: TableCar, line: Line, b_top: np.ndarray, points: np.ndarray, brake: np.ndarray,
               at: np.ndarray) -> tuple[np.ndarray, ...]:
    """New cuts (point, brake, slope, intercept) at these speeds [m²/s²], intercepts proven."""
    tv, ax, axb, ay, _, _ = car.arrays()
    kappa, mu = line.curvature_per_m, line.friction
    slopes = _slopes(points, brake, at, kappa, mu, b_top, car.exponent, tv, ax, axb, ay)
    points2, brake2 = np.repeat(points, 2), np.repeat(brake, 2)
    s = slopes.ravel()
    # the tangent always, the hull's slope only where it differs (a dip below the envelope)
    keep = np.isfinite(slopes) & np.column_stack([np.ones(len(points), bool), slopes[:, 1] != slopes[:, 0]])
    keep = keep.ravel()
    points2, brake2, s = points2[keep], brake2[keep], s[keep]
    scale = mu[points2] * max(float(ax.max()), float(axb.max()))
    c = cut_sups(points2, brake2, s, np.full(len(s), -np.inf), INTERCEPT_TOLERANCE * scale, kappa, mu, b_top,
                 car.exponent, tv, ax, axb, ay)
    return points2, brake2, s, c


def _machine_cuts(car: TableCar, b_top: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The machine table's upper hull in v on [0, v_top]: one cut per facet, intercepts proven."""
    if car.machines is None:
        return np.zeros(0), np.zeros(0)
    _, _, _, _, mv, ma = car.arrays()
    v_top = machine_top(b_top)
    xs = np.append(mv[mv < v_top], v_top)
    ys = np.interp(xs, mv, ma)
    hull = upper_hull(xs, ys)
    slopes = np.diff(ys[hull]) / np.diff(xs[hull]) if len(hull) > 1 else np.zeros(1)
    return slopes, np.array([machine_sup(mv, ma, float(s), v_top) for s in slopes])


def _violations(car: TableCar, line: Line, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(points, brake) where profile b's acceleration exceeds the room by more than CUT_TOLERANCE."""
    tv, ax, axb, ay, _, _ = car.arrays()
    i = np.arange(len(line.segment_length_m))
    j = (i + 1) % line.n
    acc = segment_accelerations(b, line.segment_length_m, car.mass_kg, car.drag_kg_per_m)
    rooms = rooms_at(np.concatenate([i, j]), np.repeat([False, True], len(i)), b, line.curvature_per_m,
                     line.friction, car.exponent, tv, ax, axb, ay)
    drive, brake = rooms[:len(i)], rooms[len(i):]
    tol = CUT_TOLERANCE * max(float(ax.max()), float(axb.max()))
    over_d, over_b = acc - drive > tol, -acc - brake > tol
    return np.concatenate([i[over_d], j[over_b]]), np.concatenate([np.zeros(over_d.sum(), bool), np.ones(over_b.sum(), bool)])


@dataclass(frozen=True)
class Bracket:
    """A proven bracket: T_lower <= T* <= T_upper [s] of the exact discrete lap, the DP's lap and
    its proven gap interval (relative), which profile gave the upper side, the rounds' records
    (Clarabel's status, its lower bound, cuts), and the certificate document (tables.relax.verify)."""

    lower_s: float
    upper_s: float
    dp_lap_s: float
    dp_gap: tuple[float, float]
    upper_source: str
    rounds: list[dict[str, Any]]
    document: dict[str, Any] = field(repr=False)
    time_s: float = 0.0

    @property
    def width_rel(self) -> float:
        return (self.upper_s - self.lower_s) / self.lower_s if self.lower_s > 0 else math.inf

    @property
    def proven(self) -> bool:
        return math.isfinite(self.lower_s) and math.isfinite(self.upper_s)

    def record(self) -> dict[str, Any]:
        """The bracket as a report's fields (the CLI's JSON, compare.py's and gap.py's records)."""
        return {"lap_time_lower_s": self.lower_s, "lap_time_upper_s": self.upper_s, "width_rel": self.width_rel,
                "dp_lap_time_s": self.dp_lap_s, "dp_gap_lower": self.dp_gap[0], "dp_gap_upper": self.dp_gap[1],
                "upper_source": self.upper_source, "rounds": self.rounds, "prove_time_s": self.time_s}


def _feasible(car: TableCar, line: Line, b: np.ndarray) -> tuple[np.ndarray, float, str]:
    """Profile b [m²/s²] made provably feasible, the better of two repairs at the first ε of SHRINK
    that proves: b (1 - ε) itself (the rows' terms scale with it, the rooms barely move), and the
    DP's passes of the car shrunk by (1 - ε) under b (1 - ε) as caps (feasible by construction; the
    DP of a table car is not continuous in the car: on a random stadium a 1e-12 shrink moved its
    lap by 1.4e-3, hypothesis found it). (b, T_upper, "") or (b, inf, why not)."""
    best: tuple[np.ndarray, float, str] = (b, math.inf, "no repair proven")
    for eps in SHRINK:
        scaled = b * (1.0 - eps)
        repaired = solve_tables(car.scaled(1.0 - eps), line.curvature_per_m, line.segment_length_m, line.closed,
                                line.friction, line.start, line.initial_speed_mps, check=False, caps=scaled).speed_mps ** 2
        for candidate in (scaled, repaired):
            upper, why = proven_upper(car, line, candidate)
            if upper < best[1]:
                best = (candidate, upper, "")
            elif not math.isfinite(best[1]):
                best = (candidate, math.inf, why)
        if math.isfinite(best[1]):
            break
    return best


def _solve(conic: Any) -> tuple[np.ndarray, np.ndarray, str, int]:
    config = clarabel.DefaultSettings()
    config.verbose = False
    for key, value in CLARABEL_SETTINGS.items():
        setattr(config, key, value)
    size = conic.columns["total"]
    solver = clarabel.DefaultSolver(sp.csc_matrix((size, size)), conic.q, conic.a, conic.h,
                                    clarabel_cones(conic.cones), config)
    sol = solver.solve()
    return np.asarray(sol.x), np.asarray(sol.z), str(sol.status), int(sol.iterations)


def prove_bracket(car: TableCar, line: Line, others: dict[str, np.ndarray] | None = None,
                  max_rounds: int = MAX_ROUNDS) -> Bracket:
    """The bracket of the exact discrete lap for `car` on `line`; `others`: more candidate
    profiles by name (speeds [m/s], e.g. IPOPT's), each repaired under the DP's passes and proven."""
    if not line.closed and line.start == "exactly":
        raise ValueError("a bracket needs a free or at_most start (the feasible side lowers the DP's profile)")
    t0 = time.perf_counter()
    dp = solve_tables(car, line.curvature_per_m, line.segment_length_m, line.closed, line.friction, line.start,
                      line.initial_speed_mps, check=False)
    candidates = {"dp": _feasible(car, line, dp.speed_mps ** 2)}
    for name, speed in (others or {}).items():
        candidates[f"{name} (repaired)"] = _feasible(car, line, np.asarray(speed, dtype=float) ** 2)
    source = min(candidates, key=lambda k: candidates[k][1])
    feasible_b, upper, _ = candidates[source]
    b_top = tops(car, line)
    n = line.n
    # round 0: at the DP's speed and at SEED_SHARES of each point's range, both columns
    seeds = np.concatenate([dp.speed_mps[:, None] ** 2, b_top[:, None] * np.asarray(SEED_SHARES)[None, :]], axis=1)
    at = np.tile(seeds.ravel(), 2)
    points = np.tile(np.repeat(np.arange(n), seeds.shape[1]), 2)
    brake = np.repeat([False, True], n * seeds.shape[1])
    parts = [_tyre_cuts(car, line, b_top, points, brake, at)]
    ms, mc = _machine_cuts(car, b_top)
    best: tuple[float, np.ndarray, Cuts] | None = None
    rounds: list[dict[str, Any]] = []
    for r in range(max_rounds):
        point, brk, slope, intercept = (np.concatenate([part[k] for part in parts]) for k in range(4))
        cuts = Cuts(point, brk, slope, intercept, ms, mc)
        conic = relaxation(car, line, cuts, b_top)
        x, z, status, iterations = _solve(conic)
        y = project_dual(conic, z) if z.size else np.zeros(conic.a.shape[0])
        lower, why = proven_lower(conic, y, b_top, upper) if math.isfinite(upper) else (-math.inf, "no feasible side")
        rounds.append({"round": r, "solver_status": status, "iterations": iterations, "cuts": len(cuts),
                       "lower_s": lower, **({"failure": why} if why else {})})
        if best is None or lower > best[0]:
            best = (lower, y, cuts)
        if not x.size:
            break
        pts, brk = _violations(car, line, x[:n] * SPEED_UNIT_MPS ** 2)
        if not len(pts) or (len(rounds) > 1 and lower - rounds[-2]["lower_s"] <= 1e-12 * abs(lower)):
            break
        parts.append(_tyre_cuts(car, line, b_top, pts, brk, x[:n][pts] * SPEED_UNIT_MPS ** 2))
    assert best is not None
    lower, y, cuts = best
    gap_hi = float(up((dp.lap_time_s - lower) / lower)) if lower > 0 and math.isfinite(upper) else math.inf
    gap_lo = float(down((dp.lap_time_s - upper) / upper)) if math.isfinite(upper) else -math.inf
    claims = {"lap_time_lower_s": lower, "lap_time_upper_s": upper, "dp_lap_time_s": dp.lap_time_s,
              "dp_gap_lower": gap_lo, "dp_gap_upper": gap_hi,
              "width_rel": float(up((upper - lower) / lower)) if lower > 0 else math.inf}
    doc = document(car, line, cuts, y, feasible_b, claims, {"feasible_source": source, "rounds": rounds})
    return Bracket(lower, upper, dp.lap_time_s, (gap_lo, gap_hi), source, rounds, doc, time.perf_counter() - t0)
