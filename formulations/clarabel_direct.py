"""P_max and P_time solved by Clarabel directly on the conic rows of formulations/conic.py (no CVXPY
canonicalisation; for large n)."""
from __future__ import annotations

import hashlib
import time
from collections import OrderedDict
from typing import Any

import clarabel
import numpy as np
import scipy.sparse as sp

from ..budget import remaining_s
from ..model import Kind, SpeedProblem, SpeedProfile
from .common import CLARABEL_SETTINGS, REFINE_SETTINGS, clarabel_status, classify, speed_unit_mps
from .conic import Cone, ConicProblem, build
from .outcome import convex_result, merged

_CONES = {"zero": clarabel.ZeroConeT, "nonneg": clarabel.NonnegativeConeT, "soc": clarabel.SecondOrderConeT}


def clarabel_cones(cones: list[Cone]) -> list[Any]:
    """The conic build's cone list as Clarabel cone objects."""
    return [_CONES[name](dim) for name, dim in cones]


# P_time again at these units, in order, when Clarabel ends in numerical trouble (not a budget
# stop): at the edge of its accuracy the outcome depends on the scaling and no unit wins
# everywhere. Measured (2026-12-15): the Monza 10^5 lap SOCP AlmostSolved at 60 and 30 m/s, Solved
# at 90 (slack 1.3e-7: a lower bound, not certified); Hockenheim 3·10^4 AlmostSolved at 60 and 90,
# Solved at 30; the gap study's 80 cases need none.
RETRY_UNITS_MPS = (90.0, 30.0)
RETRY_STATUSES = ("AlmostSolved", "NumericalError", "InsufficientProgress")


def solve_direct(problem: SpeedProblem, kind: Kind = "time", settings: dict | None = None) -> SpeedProfile:
    """Solve with Clarabel directly; reports Clarabel's status, iterations and residuals.

    `settings` overrides fields of clarabel.DefaultSettings after CLARABEL_SETTINGS (e.g. {"max_iter": 50}).
    A solve without a certificate of width <= CERTIFY_WIDTH (MODEL.md §8) is tried again: P_time
    that ends in RETRY_STATUSES at RETRY_UNITS_MPS, in order; a Solved one once more with
    common.REFINE_SETTINGS. The result is the first certified attempt's, else the last Solved
    one's, else the last one's, with every attempt's time and iterations summed and each attempt
    listed in extras["attempts"] and the message."""
    units = [*RETRY_UNITS_MPS] if kind == "time" else []
    attempts: list[SpeedProfile] = []
    record: list[dict[str, Any]] = []
    unit, refined = speed_unit_mps(kind), False
    while True:
        attempts.append(_solve_at(problem, kind, (settings or {}) | (REFINE_SETTINGS if refined else {}), unit))
        last = attempts[-1]
        record.append({"speed_unit_mps": unit, "solver_status": last.solver_status, "iterations": last.iterations,
                       "refined": refined})
        if last.certified:
            break
        if last.solver_status in RETRY_STATUSES and units:
            unit = units.pop(0)
        elif last.success and not refined:
            unit, refined = speed_unit_mps(kind), True
        else:
            break
    if len(attempts) == 1:
        return attempts[0]
    chosen = next((a for a in attempts if a.certified), None) or next(
        (a for a in reversed(attempts) if a.success), attempts[-1])
    tried = ", ".join(f"{r['solver_status']} at {r['speed_unit_mps']:g} m/s{' refined' if r['refined'] else ''}"
                      for r in record)
    return merged(chosen, attempts, tried, {"attempts": record})


def _solve_at(problem: SpeedProblem, kind: Kind, settings: dict | None, unit: float) -> SpeedProfile:
    """One Clarabel solve with speeds in `unit` [m/s]."""
    t0 = time.perf_counter()
    conic = build(problem, kind, unit)
    config = clarabel.DefaultSettings()
    config.verbose = False
    left = remaining_s()
    chosen = CLARABEL_SETTINGS | (settings or {})
    for key, value in (chosen | ({} if left is None else {"time_limit": left})).items():
        setattr(config, key, value)
    solver = _solver_for(conic, config, chosen)
    build_t = time.perf_counter() - t0
    t1 = time.perf_counter()
    sol = solver.solve()
    solve_t = time.perf_counter() - t1
    raw = str(sol.status)
    x, z = np.asarray(sol.x), np.asarray(sol.z)
    return convex_result(problem, conic, "clarabel-direct", "clarabel (direct)", raw,
                         classify(problem, clarabel_status(raw)), x if x.size else None, z if z.size else None,
                         build_time_s=build_t, solve_time_s=solve_t, solver_status=raw,
                         iterations=int(sol.iterations), primal_residual=float(sol.r_prim),
                         dual_residual=float(sol.r_dual))


# One Clarabel solver per constraint matrix (A with its cones), updated in place (DefaultSolver
# .update: q, b, settings) when only those change, as between the cars of a sweep without drag or
# combined grip (A's entries are then 0 and ±1): Clarabel keeps its symbolic analysis of the KKT
# system. Measured (2026-12-16, 24 cars on Highway Rise, 601 points, twice each): P_time
# accel-limited 0.594/0.559 -> 0.465/0.481 s, P_max 0.127/0.124 -> 0.101/0.100 s, every iterate the
# same bit for bit (tested). A's values are not updated: Clarabel keeps the first data's
# equilibration, so an updated A gave answers 1e-8 off a new solver's (the §7 lap problem). A few
# entries (compare interleaves three problem kinds per car), and only solvers of at most
# CACHE_MAX_COLUMNS variables (10^4 points or so): a 10^5-point solver holds its factorisation
# (~10^2 MB), and the P_time retries at other units would otherwise keep up to four of them alive,
# to save an analysis that is a small part of such a solve.
_SOLVERS: OrderedDict[bytes, Any] = OrderedDict()
SOLVER_CACHE_SIZE = 4
CACHE_MAX_COLUMNS = 50_000


def _solver_for(conic: ConicProblem, config: Any, chosen: dict[str, Any]) -> Any:
    """A Clarabel solver holding this conic problem: a cached one with the same A, cones and
    `chosen` settings (some cannot be updated, e.g. equilibrate_enable), given this q, h and
    `config` (its time limit), or a new one."""
    a, size = conic.a, conic.columns["total"]

    def new() -> Any:
        return clarabel.DefaultSolver(sp.csc_matrix((size, size)), conic.q, a, conic.h, clarabel_cones(conic.cones),
                                      config)

    if size > CACHE_MAX_COLUMNS:
        return new()
    digest = hashlib.blake2b(repr((a.shape, conic.cones, sorted(chosen.items()))).encode(), digest_size=16)
    for part in (a.indptr, a.indices, a.data):
        digest.update(np.ascontiguousarray(part).tobytes())
    key = digest.digest()
    solver = _SOLVERS.pop(key, None)
    if solver is not None and solver.is_data_update_allowed():
        solver.update(q=conic.q, b=conic.h, settings=config)
    else:
        solver = new()
    _SOLVERS[key] = solver
    while len(_SOLVERS) > SOLVER_CACHE_SIZE:
        _SOLVERS.popitem(last=False)
    return solver
