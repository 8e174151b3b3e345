"""One place that turns a convex solve's raw output (x, z, status) into a SpeedProfile, with its
certificate (MODEL.md §8): the CVXPY path and the direct Clarabel path both end here."""
from __future__ import annotations

import time
from dataclasses import replace
from typing import Any

import numpy as np

from ..certify import CERTIFY_WIDTH, Certificate, dp_value, prove
from ..dp import backward_profile_sq, forward_profile_sq, greatest_profile_sq
from ..model import SpeedProblem, SpeedProfile, Status
from .common import binding_rows, relaxation_slack, status_message
from .conic import ConicProblem


def repaired_sq(problem: SpeedProblem, b_m2: np.ndarray) -> np.ndarray:
    """A solver's squared speeds [m²/s²] made feasible for every exact row: the DP's passes with
    them as the upper bounds (MODEL.md §8), which moves them only where a row was violated."""
    upper = np.minimum(problem.upper_bound_sq(), np.maximum(b_m2, 0.0))
    return forward_profile_sq(problem, backward_profile_sq(problem, upper))


def certificate_of(problem: SpeedProblem, conic: ConicProblem, x: np.ndarray, z: np.ndarray,
                   solver_status: str) -> Certificate:
    """The certificate of one solve: its dual z, and for the feasible side the best of the DP's
    profile and the solver's profile repaired."""
    b_m2 = conic.unit_mps ** 2 * x[: problem.n]
    dp_sq = greatest_profile_sq(problem)
    candidates = {"dp": dp_sq}
    if np.all(np.isfinite(b_m2)):
        candidates["solver (repaired)"] = repaired_sq(problem, b_m2)
    return prove(problem, conic, z, candidates, dp_value(problem, conic.kind, dp_sq), solver_status)


def convex_result(problem: SpeedProblem, conic: ConicProblem, method: str, label: str, raw: str, status: Status,
                  x: np.ndarray | None, z: np.ndarray | None, **timing: Any) -> SpeedProfile:
    """The SpeedProfile of a convex solve. A certificate is built whenever the solver returned
    vectors (whatever its status): `certified` means it verified with width <= CERTIFY_WIDTH, and a
    certified AlmostSolved counts as solved (its dual proves the optimum; the status stays in
    `solver_status`). The profile is the solver's own (the cross-validation object)."""
    kind = conic.kind
    message = status_message(problem, status, raw, label)
    usable = x is not None and z is not None and np.all(np.isfinite(x)) and np.all(np.isfinite(z))
    if status == "infeasible" or not usable:
        return SpeedProfile.of(problem, method, kind, status, message, **timing)
    assert x is not None and z is not None
    t0 = time.perf_counter()
    cert = certificate_of(problem, conic, x, z, raw)
    cert.extras["time_s"] = time.perf_counter() - t0
    if status != "solved" and not cert.certified:
        return SpeedProfile.of(problem, method, kind, status, f"{message}; {_verdict(cert)}",
                               extras={"proof": cert}, **timing)
    unit = conic.unit_mps
    speed = unit * np.sqrt(np.maximum(x[: problem.n], 0.0))
    # the solver's own x (conic.build's numbering) beside its certified dual (cert.dual): what the
    # envelope-theorem sensitivities of a line's lap (apexdp_opt.line.laptime) are read from
    extras: dict[str, Any] = {"proof": cert, "primal": x}
    if kind == "max" and not problem.has_extensions:
        extras["certificate"] = binding_rows(problem, z[conic.blocks["bound"]], z[conic.blocks["braking"]])
    t = x[conic.column("t", len(problem.segment_length_m))] if "t" in conic.columns else None
    slack = relaxation_slack(problem, kind, speed, t)
    objective = float(speed[0]) if kind == "max" else float(conic.q @ x)
    if status != "solved":
        message = f"{label}: {raw}, but its dual proves the optimum"
    return SpeedProfile.of(problem, method, kind, "solved", f"{message}; {_verdict(cert)}", speed,
                           objective=objective, extras=extras, relaxation_slack=slack, certified=cert.certified,
                           **timing)


def _verdict(cert: Certificate) -> str:
    unit = "s" if cert.kind == "time" else "m/s"
    if not cert.verified:
        return f"no certificate ({cert.failure})"
    proven = f"optimum in [{cert.lower:.10g}, {cert.upper:.10g}] {unit}, width {cert.width_rel:.1e}"
    if cert.certified:
        return f"certified: {proven}"
    bound = "lower" if cert.kind == "time" else "upper"
    return f"not certified ({proven} > {CERTIFY_WIDTH:g}): a proven {bound} bound only"


def merged(chosen: SpeedProfile, tries: list[SpeedProfile], tried: str,
           extras: dict[str, Any] | None = None) -> SpeedProfile:
    """`chosen` (one of `tries`) reporting every attempt: their times and iterations summed,
    `tried` (what each attempt was) in the message, `extras` added."""
    return replace(chosen, message=f"{chosen.message} (attempts: {tried})",
                   build_time_s=sum(a.build_time_s for a in tries),
                   solve_time_s=sum(a.solve_time_s for a in tries),
                   iterations=sum(a.iterations or 0 for a in tries), extras=chosen.extras | (extras or {}))
