"""P_max and P_time in CVXPY, solved by Clarabel: the conic rows of formulations/conic.py (MODEL.md
§5, §7, declared there once, one block per row kind) rendered as CVXPY constraints, one per block.
Each block's dual comes back in the conic build's row order, so the certificate (MODEL.md §8) is
the same computation as on the direct path."""
from __future__ import annotations

import time
from typing import Any

import cvxpy as cp
import numpy as np

from ..budget import remaining_s
from ..model import Kind, SpeedProblem, SpeedProfile, Status
from .common import CLARABEL_SETTINGS, REFINE_SETTINGS, classify
from .conic import ConicProblem, build
from .outcome import convex_result, merged

CVXPY_STATUS: dict[str, Status] = {cp.OPTIMAL: "solved", cp.OPTIMAL_INACCURATE: "inaccurate", cp.INFEASIBLE: "infeasible",
                cp.INFEASIBLE_INACCURATE: "infeasible"}


# Not parametrised (DPP): measured side by side (2026-12-16, the 24 configurations on one seed
# track, 601 points, twice): with q and h as cp.Parameters (A is the same for every car without
# drag or combined grip) the first solve compiles for 0.7-1.4 s and each later one takes 31 ms
# against 52 ms, so P_time accel-limited took 1.48/2.13 s for the 24 against 1.25/1.26 s
# unparametrised (P_max 0.17 against 0.30 s); with A's entries as a sparse Parameter as well (the
# lap problem's A changes with the car) the first solve took 2.0-2.4 s and each later one 39 ms
# (CVXPY densifies the sparse values on every solve). The break-even lies beyond the 24
# configurations a track has here; the answers were the same bit for bit either way.
def formulate(conic: ConicProblem) -> tuple[cp.Problem, cp.Variable, dict[str, cp.Constraint]]:
    """The CVXPY problem of a conic build: min qᵀx with, per row block, h - A x in its cone
    (zero: ==, nonnegative: >=, second-order: cp.SOC over consecutive triples)."""
    x = cp.Variable(conic.columns["total"], name="x")
    rows: dict[str, cp.Constraint] = {}
    for name, block in conic.blocks.items():
        a, h = conic.a[block], conic.h[block]
        cone = conic.block_cones[name]
        if cone == "zero":
            rows[name] = a @ x == h
        elif cone == "nonneg":
            rows[name] = a @ x <= h
        else:
            slack = cp.reshape(h - a @ x, (a.shape[0] // 3, 3), order="C")
            rows[name] = cp.SOC(slack[:, 0], slack[:, 1:], axis=1)
    return cp.Problem(cp.Minimize(conic.q @ x), list(rows.values())), x, rows


def dual_vector(conic: ConicProblem, rows: dict[str, cp.Constraint]) -> np.ndarray | None:
    """The blocks' duals in the conic build's row order and sign (Clarabel's z: A x + s = h, z in
    K*), or None when CVXPY has none."""
    z = np.zeros(conic.a.shape[0])
    for name, block in conic.blocks.items():
        con = rows[name]
        if con.dual_value is None:
            return None
        if conic.block_cones[name] == "soc3":
            head, tail = con.dual_value
            z[block] = np.column_stack([np.asarray(head), np.asarray(tail)]).ravel()
        else:  # CVXPY's sign on A x == h and A x <= h is z's (checked: test_start_bounds_below_dp0)
            z[block] = np.asarray(con.dual_value)
    return z


def solve_cvxpy(problem: SpeedProblem, kind: Kind = "time") -> SpeedProfile:
    """Solve with CVXPY + Clarabel. Build time includes CVXPY's canonicalisation. A solved result
    without a certificate of width <= CERTIFY_WIDTH is solved once more with
    common.REFINE_SETTINGS (the same problem object); the certified one is kept, else the first,
    the times summed and the message naming both."""
    t0 = time.perf_counter()
    conic = build(problem, kind)
    prob, x, rows = formulate(conic)
    first = _solve_once(problem, conic, prob, x, rows, {}, t0)
    if not first.success or first.certified:
        return first
    refined = _solve_once(problem, conic, prob, x, rows, REFINE_SETTINGS, time.perf_counter())
    chosen = refined if refined.certified else first
    return merged(chosen, [first, refined], f"{first.solver_status}, {refined.solver_status} refined")


def _solve_once(problem: SpeedProblem, conic: ConicProblem, prob: cp.Problem, x: cp.Variable,
                rows: dict[str, cp.Constraint], extra: dict[str, Any], t0: float) -> SpeedProfile:
    """One prob.solve with CLARABEL_SETTINGS | extra, timed from t0."""
    try:
        left = remaining_s()
        prob.solve(solver=cp.CLARABEL, **(CLARABEL_SETTINGS | extra), **({} if left is None else {"time_limit": left}))
        failure = None
    except cp.error.SolverError as exc:
        failure = str(exc)
    wall = time.perf_counter() - t0
    stats = prob.solver_stats
    # CVXPY reports its own status names, not Clarabel's; residuals are not passed through
    raw = prob.status if failure is None else "solver_error"
    status = classify(problem, CVXPY_STATUS.get(raw, "failed"))
    solve_t = float(stats.solve_time) if stats is not None and stats.solve_time is not None else wall
    timing = dict(build_time_s=wall - solve_t, solve_time_s=solve_t, solver_status=raw,
                  iterations=None if stats is None else stats.num_iters)
    z = None if failure is not None or x.value is None else dual_vector(conic, rows)
    label = "clarabel (cvxpy)" if failure is None else f"clarabel failed: {failure}"
    return convex_result(problem, conic, "clarabel", label, raw, status, x.value, z, **timing)
