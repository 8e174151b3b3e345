"""A certificate: proven bounds from a dual vector and a feasible profile, and the checker's core."""
from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..dp import greatest_profile_sq
from ..formulations.conic import ConicProblem
from ..model import Kind, SpeedProblem
from .bounds import box, dual_bound, dual_cone_violation, project_dual
from .feasible import Feasibility, check_profile, shrink_to_feasible
from .interval import UNIT_ROUNDOFF, down, up

# A certificate proves an optimum when its interval is this narrow (relative): `certified`.
CERTIFY_WIDTH = 1e-7

@dataclass
class Certificate:
    """Proven bounds on one problem's optimum and everything needed to re-check them.

    Lap times in s (kind 'time') or initial speeds in m/s (kind 'max'). `dp_gap_*`: the DP's
    proven relative suboptimality (positive: the DP is slower)."""

    kind: Kind
    lower: float
    upper: float
    dp_value: float
    solver_status: str
    unit_mps: float
    dual: np.ndarray
    box_lo: np.ndarray
    box_hi: np.ndarray
    feasible_b: np.ndarray
    feasible_source: str
    verified: bool = False
    failure: str = ""
    fingerprint: str = ""  # of the rows it was proven on (`fingerprint`; the document carries it)
    extras: dict[str, Any] = field(default_factory=dict)

    @property
    def width_rel(self) -> float:
        """upper / lower - 1 (inf when a side is missing)."""
        if not (self.lower > 0 and math.isfinite(self.upper)):
            return math.inf
        return self.upper / self.lower - 1

    @property
    def certified(self) -> bool:
        """Verified and at most CERTIFY_WIDTH wide."""
        return self.verified and self.width_rel <= CERTIFY_WIDTH

    @property
    def dp_gap(self) -> tuple[float, float]:
        """(lower, upper) of the DP's relative gap to the optimum, rounded outward."""
        return gap_interval(self.kind, self.dp_value, self.lower, self.upper)

    def record(self) -> dict[str, Any]:
        """The proven bounds and the DP's gap interval under the CLI's JSON keys (what result rows carry)."""
        return {k: v for k, v in self.claims().items() if k not in ("solver_status", "verified", "certified")}

    def claims(self) -> dict[str, Any]:
        """The claimed bounds under the CLI's JSON keys."""
        gap_lo, gap_hi = self.dp_gap
        names = (("lap_time_lower_s", "lap_time_upper_s", "dp_lap_time_s") if self.kind == "time"
                 else ("initial_speed_lower_mps", "initial_speed_upper_mps", "dp_initial_speed_mps"))
        return {names[0]: self.lower, names[1]: self.upper, "width_rel": self.width_rel, names[2]: self.dp_value,
                "dp_gap_lower": gap_lo, "dp_gap_upper": gap_hi, "solver_status": self.solver_status,
                "verified": self.verified, "certified": self.certified}


def gap_interval(kind: Kind, dp: float, lower: float, upper: float) -> tuple[float, float]:
    """(lower, upper) of the DP's relative gap to an optimum proven in [lower, upper] (positive: the
    DP is slower; for P_max, lower), rounded outward: what a certificate claims and verify re-derives."""
    if kind == "time":
        lo, hi = dp / upper - 1, (dp / lower - 1 if lower > 0 else math.inf)
    else:
        lo, hi = 1 - dp / lower if lower > 0 else -math.inf, 1 - dp / upper
    pad = 4 * UNIT_ROUNDOFF
    return float(down(lo - pad)), float(up(hi + pad))


def dp_value(problem: SpeedProblem, kind: Kind, dp_sq: np.ndarray | None = None) -> float:
    """The DP's lap time [s] (P_time) or initial speed [m/s] (P_max): the value whose gap a
    certificate proves; `dp_sq` the DP's profile [m²/s²] when already computed. The DP is part of
    the checker's trusted code (no solver)."""
    dp_sq = greatest_profile_sq(problem) if dp_sq is None else dp_sq
    return problem.lap_time_s(np.sqrt(dp_sq)) if kind == "time" else math.sqrt(dp_sq[0])


def _objective_bounds(conic: ConicProblem, dual_lower: float, feasible: Feasibility) -> tuple[float, float]:
    """(lower, upper) in reporting units from the conic bound and the feasible side."""
    if conic.kind == "time":
        return dual_lower, feasible.objective if feasible.ok else math.inf
    unit = conic.unit_mps
    b0_up = -dual_lower
    upper = float(up(unit * up(math.sqrt(b0_up)))) if math.isfinite(b0_up) and b0_up >= 0 else math.inf
    lower = float(down(unit * down(math.sqrt(feasible.objective)))) if feasible.ok else 0.0
    return max(lower, 0.0), upper


def proven_bounds(problem: SpeedProblem, conic: ConicProblem, y: np.ndarray, b: np.ndarray,
                  box_lo_hi: tuple[np.ndarray, np.ndarray] | None = None,
                  feasible: Feasibility | None = None) -> tuple[float, float, str, np.ndarray, np.ndarray]:
    """(lower, upper, failure, lo, hi): what the dual y, the box and the feasible profile b prove,
    each checked first (failure "" when all hold): the checker's core. `verify` passes the file's
    box, which must contain the one the rows imply; `prove` passes none (the implied box is used)
    and its own check of b (`feasible`, computed by this module's check_profile on the same b)."""
    feasible = check_profile(problem, conic, b) if feasible is None else feasible
    if not feasible.ok:
        return (0.0 if conic.kind == "max" else -math.inf, math.inf, f"the feasible profile fails: {feasible.failure}",
                np.zeros(0), np.zeros(0))
    need_lo, need_hi = box(problem, conic, feasible.objective)
    lo, hi = (need_lo, need_hi) if box_lo_hi is None else box_lo_hi
    loose = (lo > need_lo) | (hi < need_hi)
    if np.any(loose):
        k = int(np.argmax(loose))
        return -math.inf, math.inf, (f"box entry {k} [{lo[k]:.6g}, {hi[k]:.6g}] is not implied by the rows "
                                     f"(they give [{need_lo[k]:.6g}, {need_hi[k]:.6g}])"), lo, hi
    bad = dual_cone_violation(conic, y)
    if bad is not None:
        return -math.inf, math.inf, f"the dual vector is not in K*: {bad}", lo, hi
    lower, upper = _objective_bounds(conic, dual_bound(conic, y, lo, hi), feasible)
    return lower, upper, "", lo, hi


def prove(problem: SpeedProblem, conic: ConicProblem, z: np.ndarray, candidates: dict[str, np.ndarray],
          dp_value: float, solver_status: str) -> Certificate:
    """A certificate from a dual vector z (any; it is projected onto K*) and candidate profiles
    (squared speeds [m²/s²] by source name, e.g. the DP's and a solver's repaired profile): the
    best candidate that meets every exact row after shrink_to_feasible gives the feasible side.
    `verified`: the checker's core (proven_bounds) accepted the result."""
    sq = conic.unit_mps ** 2
    # the best candidate by its float objective first; the next only when it fails the check
    def value(b_m2: np.ndarray) -> float:
        return problem.lap_time_s(np.sqrt(np.maximum(b_m2, 0.0))) if conic.kind == "time" else -float(b_m2[0])
    ranked = sorted(candidates.items(), key=lambda item: value(item[1]))
    b, feasible, source = np.zeros(problem.n), Feasibility(False, math.nan, "no candidate profile"), "none"
    for name, b_m2 in ranked:
        b, feasible = shrink_to_feasible(problem, conic, np.asarray(b_m2, dtype=float) / sq)
        source = name
        if feasible.ok:
            break
    y = project_dual(conic, z)
    lower, upper, failure, lo, hi = proven_bounds(problem, conic, y, b, feasible=feasible)
    if not (math.isfinite(lower) and math.isfinite(upper)) and not failure:
        failure = "the dual bound is unbounded (a box side is infinite where the reduced cost is negative)"
    return Certificate(conic.kind, lower, upper, dp_value, solver_status, conic.unit_mps, y, lo, hi, b, source,
                       verified=not failure, failure=failure, fingerprint=fingerprint(conic))


def fingerprint(conic: ConicProblem) -> str:
    """SHA-256 of the exact arrays (q, A, h) and the cones of each row block: the rows a
    certificate was made for."""
    a = conic.a.tocsc()
    a.sort_indices()
    digest = hashlib.sha256()
    # indices as little-endian int32 whatever scipy chose (int64 past 2^31 entries): a third fewer
    # bytes to hash than int64 everywhere, the same digest on every platform
    index = np.dtype("<i4") if a.nnz < 2 ** 31 else np.dtype("<i8")
    for arr in (conic.q, a.indptr.astype(index, copy=False), a.indices.astype(index, copy=False), a.data, conic.h):
        digest.update(np.ascontiguousarray(arr).data)  # its bytes read in place (tobytes copied 0.4 GB at 10^6 points)
    # the cones by row block (each block one cone family: they determine the cone list); the list
    # itself as JSON took 1.2 s at 10^6 points (4·10^6 entries), a tenth of `verify`
    blocks = [[name, rows.start, rows.stop, conic.block_cones[name]] for name, rows in conic.blocks.items()]
    digest.update(json.dumps([conic.kind, conic.unit_mps, blocks]).encode())
    return digest.hexdigest()
