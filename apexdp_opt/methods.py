"""One entry point for every method: `solve(problem, method, kind)` -> SpeedProfile."""
from __future__ import annotations

from typing import Callable

from .dp import solve_dp
from .errors import SolverError
from .model import SpeedProblem, SpeedProfile

METHODS = ("dp", "clarabel", "clarabel-direct", "ipopt")
KINDS = ("max", "time")


def _solver(method: str) -> Callable[..., SpeedProfile]:
    if method == "dp":
        return solve_dp
    if method == "clarabel":
        from formulations.convex import solve_cvxpy
        return solve_cvxpy
    if method == "clarabel-direct":
        from formulations.clarabel_direct import solve_direct
        return solve_direct
    if method == "ipopt":
        from formulations.nlp import solve_nlp
        return solve_nlp
    raise SolverError(f"unknown method {method!r}; valid: {', '.join(METHODS)}")


def solve(problem: SpeedProblem, method: str = "dp", kind: str = "time", **options: object) -> SpeedProfile:
    """Solve P_max (`kind='max'`) or P_time (`kind='time'`) with the named method.

    Method-specific options (e.g. `warm_start=True` for ipopt) pass through.
    """
    if kind not in KINDS:
        raise SolverError(f"unknown problem {kind!r}; valid: {', '.join(KINDS)}")
    solver = _solver(method)
    if problem.has_extensions and method.startswith("clarabel"):
        raise SolverError("drag and power limits have no convex formulation; use dp or ipopt")
    return solver(problem, kind, **options)
