"""The one result type every method returns (`SpeedProfile`, cf. scipy's OptimizeResult) and the
strict-JSON helpers its records go through."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from .inputs import KMH_PER_MPS

if TYPE_CHECKING:
    from .problem import SpeedProblem

Status = Literal["solved", "inaccurate", "infeasible", "stalled", "failed"]
Kind = Literal["max", "time"]


@dataclass(frozen=True)
class SpeedProfile:
    """Result of any method on a SpeedProblem (cf. scipy's OptimizeResult). Build it with
    `SpeedProfile.of` (the one constructor path) and report it with `to_record`.

    `kind` is "max" (P_max) or "time" (P_time). `speed_mps` is the optimal profile for P_time; for
    P_max only `speed_mps[0]` is the answer (the rest is one feasible profile). `solver_status`
    is the solver's own status string. `relaxation_slack` and `certified` are set by the convex
    methods: certified means a certificate (MODEL.md §8, `extras["proof"]`) was built and verified
    with a relative width <= certify.CERTIFY_WIDTH; the slack (MODEL.md §7) is information only.
    """

    method: str
    kind: Kind
    status: Status
    message: str
    speed_mps: np.ndarray | None
    lap_time_s: float | None
    build_time_s: float = 0.0
    solve_time_s: float = 0.0
    solver_status: str = ""
    iterations: int | None = None
    primal_residual: float | None = None
    dual_residual: float | None = None
    objective: float | None = None
    relaxation_slack: float | None = None
    certified: bool | None = None
    extras: dict = field(default_factory=dict)

    @classmethod
    def of(cls, problem: SpeedProblem, method: str, kind: Kind, status: Status, message: str,
           speed_mps: np.ndarray | None = None, lap_time_s: float | None = None, **fields: Any) -> SpeedProfile:
        """A result for `problem`: speeds are kept only for a solved or inaccurate status; the lap
        time is `problem.lap_time_s` (the batch DP passes the same function's value, taken in its
        kernel); a profile that stands still somewhere is `stalled`."""
        if status not in ("solved", "inaccurate") or speed_mps is None:
            return cls(method, kind, status, message, None, None, **fields)
        speed = np.asarray(speed_mps, dtype=float)
        lap = problem.lap_time_s(speed) if lap_time_s is None else lap_time_s
        if not math.isfinite(lap):
            k = int(np.argmax(speed[problem.seg_from] + speed[problem.seg_to] <= 0))
            return cls(method, kind, "stalled", f"stalled: the profile stands still on segment {k} (from point "
                       f"{problem.seg_from[k]}), the lap time is unbounded", speed, None, **fields)
        return cls(method, kind, status, message, speed, lap, **fields)

    @property
    def success(self) -> bool:
        """Only an exact solve counts; 'inaccurate' is reported, not passed off as a result."""
        return self.status == "solved"

    @property
    def initial_speed_mps(self) -> float | None:
        """The first speed, speed_mps[0], in m/s (for P_max the answer), or None without a profile."""
        return None if self.speed_mps is None else float(self.speed_mps[0])

    def to_record(self, speeds: bool = False) -> dict[str, Any]:
        """Plain JSON-safe dict (non-finite numbers become None); `speeds` adds the profile."""
        v0 = self.initial_speed_mps if self.success else None
        rec = {"method": self.method, "kind": self.kind, "status": self.status, "message": self.message,
               "solver_status": self.solver_status, "lap_time_s": self.lap_time_s if self.kind == "time" else None,
               "initial_speed_mps": v0, "initial_speed_kmh": None if v0 is None else v0 * KMH_PER_MPS,
               "build_time_s": self.build_time_s, "solve_time_s": self.solve_time_s, "iterations": self.iterations,
               "primal_residual": self.primal_residual, "dual_residual": self.dual_residual,
               "objective": self.objective, "relaxation_slack": self.relaxation_slack, "certified": self.certified}
        proof = self.extras.get("proof")  # a certify.Certificate (MODEL.md §8), from the convex methods
        if proof is not None:
            rec.update(proof.record())
        if speeds:
            rec["speed_mps"] = None if self.speed_mps is None else self.speed_mps.tolist()
        return json_safe_dict(rec)


def json_safe_dict(record: dict[str, Any]) -> dict[str, Any]:
    """`json_safe` of a record (a dict with string keys)."""
    return {str(k): json_safe(v) for k, v in record.items()}


def json_safe(value: object) -> object:
    """numpy scalars and arrays to Python, NaN and ±inf to None, recursively: output that a strict
    JSON parser accepts (every writer also passes allow_nan=False)."""
    if isinstance(value, dict):
        return json_safe_dict(value)
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value
