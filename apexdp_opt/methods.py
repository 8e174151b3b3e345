"""One entry point for every method: `solve(problem, method, kind)` -> SpeedProfile.

Dependencies run one way: model, dp <- formulations <- methods. The formulations are imported
on first use (CVXPY and CasADi take a second to import), each declares the options it takes.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass
from collections.abc import Callable

from .errors import SolverError
from .model import SpeedProblem, SpeedProfile

KINDS = ("max", "time")


@dataclass(frozen=True)
class Method:
    """A solver behind the common interface: `module.function(problem, kind, **options)`."""

    name: str
    module: str
    function: str
    options: tuple[str, ...] = ()
    description: str = ""

    def load(self) -> Callable[..., SpeedProfile]:
        return getattr(importlib.import_module(self.module, __package__), self.function)


REGISTRY = {m.name: m for m in (
    Method("dp", ".dp", "solve_dp", (), "backward-forward dynamic programming (compiled)"),
    Method("clarabel", ".formulations.convex", "solve_cvxpy", (), "CVXPY SOCP solved by Clarabel"),
    Method("clarabel-direct", ".formulations.clarabel_direct", "solve_direct", ("settings",),
           "the same SOCP built directly as Clarabel matrices"),
    Method("ipopt", ".formulations.nlp", "solve_nlp", ("warm_start",), "CasADi NLP in speeds, IPOPT"),
    Method("structured", ".formulations.ipm", "solve_structured", ("settings",),
           "the same SOCP by our interior-point method, its Newton systems solved in O(n) (MODEL.md §9)"),
)}
METHODS = tuple(REGISTRY)
# The methods that solve the conic rows and return a dual, so a certificate (MODEL.md §8)
CONVEX_METHODS = ("clarabel-direct", "clarabel", "structured")


def solve(problem: SpeedProblem, method: str = "dp", kind: str = "time", **options: object) -> SpeedProfile:
    """Solve P_max (`kind='max'`) or P_time (`kind='time'`) with the named method.

    :param problem: the one problem definition every method takes (n points)
    :param method: "dp", "clarabel" (CVXPY), "clarabel-direct", "ipopt" or "structured"
    :param kind: "max" or "time"
    :returns: a SpeedProfile: speed_mps shape (n,) [m/s] when solved, lap_time_s [s], the
        solver's status and times; the convex methods add extras["proof"] (a certify.Certificate)

    Method-specific options (e.g. `warm_start=True` for ipopt) pass through; an option the
    method does not take is an error, not ignored.
    """
    if kind not in KINDS:
        raise SolverError(f"unknown problem kind {kind!r}; valid: {', '.join(KINDS)}")
    if method not in REGISTRY:
        raise SolverError(f"unknown method {method!r}; valid: {', '.join(METHODS)}")
    spec = REGISTRY[method]
    unknown = sorted(set(options) - set(spec.options))
    if unknown:
        raise SolverError(f"method {method} does not take {', '.join(unknown)}; "
                          f"it takes: {', '.join(spec.options) or 'no options'}")
    return spec.load()(problem, kind, **options)
