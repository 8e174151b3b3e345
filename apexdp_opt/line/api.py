"""`optimise_line`: one entry point for every line objective of MODEL.md §11, each line checked
inside the band on its resampled curve and its §7 lap certified the same way."""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import ApexError, SolverError
from ..geometry import SplineLine, segment_lengths_m
from ..inputs import CarConfig, LapModel, Track
from .band import DEFAULT_MARGIN_M, Band, band_of, project
from .laptime import DEFAULT_LAP_METHOD, LapProof, certified_lap, minimum_time
from .objectives import LINE_METHODS, iterated_curvature, solve_line

OBJECTIVES = ("centerline", "shortest", "curvature", "curvature-iterated", "time", "database")
DEFAULT_SPACING_M = 2.0
# The dense check's steps: the centerline band at 0.1 m, the line's spline sampled 8 times per point.
CHECK_SPACING_M = 0.1
CHECK_SAMPLES = 8
# The optimisers keep this much more than the margin from each edge at the grid points, so that the
# resampled curve between them stays inside the admissible band: measured at Monza 2 m without it,
# the curves' excess on the dense check was 2.9 cm (curvature), 7.9 cm (iterated), 4.8 cm (time),
# 5.9 cm (shortest's kinks).
RESAMPLE_ALLOWANCE_M = 0.1


@dataclass(frozen=True)
class LineResult:
    """A line and its proof: the points its lap was proven on (the line resampled at the common
    spacing, shape (m, 2) [m]), their offsets from the centerline [m]
    (projected on the band's dense grid, left positive), the certified §7 lap, the dense band check
    (`band_excess_m`: the resampled curve's largest excess over the admissible band, negative inside)
    and each solver's record."""

    objective: str
    method: str
    status: str
    message: str
    points_m: np.ndarray | None
    offset_m: np.ndarray | None
    lap: LapProof | None
    band_excess_m: float
    solve_time_s: float
    records: list[dict[str, Any]] = field(default_factory=list)

    @property
    def success(self) -> bool:
        return self.status == "solved"

    def record(self) -> dict[str, Any]:
        """JSON fields (no arrays)."""
        return {"objective": self.objective, "method": self.method, "status": self.status, "message": self.message,
                "n_points": None if self.points_m is None else len(self.points_m), "band_excess_m": self.band_excess_m,
                "inside_band": bool(self.band_excess_m <= 0.0), "solve_time_s": self.solve_time_s,
                "lap": None if self.lap is None else self.lap.record(), "solvers": self.records}


def band_excess(check: Band, points_m: np.ndarray) -> tuple[float, np.ndarray]:
    """(largest excess [m] of the points' spline over the admissible offsets, the points' own
    offsets [m]): the spline sampled CHECK_SAMPLES times per point, each sample projected on the
    nearest point of the dense band `check` (offset along its normal)."""
    dense, _ = SplineLine.of(points_m, check.closed).sample(CHECK_SAMPLES * len(points_m))
    off, k = project(check, dense)
    excess = float(np.max(np.maximum(off - check.offset_hi_m[k], check.offset_lo_m[k] - off)))
    return excess, project(check, points_m)[0]


def optimise_line(track: Track, car: CarConfig, objective: str = "curvature", method: str = "clarabel-direct",
                  margin_m: float = DEFAULT_MARGIN_M, spacing_m: float = DEFAULT_SPACING_M,
                  lap: LapModel | None = None, lap_method: str = DEFAULT_LAP_METHOD,
                  max_steps: int | None = None) -> LineResult:
    """The line of `objective` inside `track`'s band, for `car` (its width) keeping `margin_m` [m]
    from each edge, on a grid of about `spacing_m` [m]; its lap certified at the same spacing.

    :param objective: "centerline", "shortest", "curvature", "curvature-iterated", "time" (route (a)
        of MODEL.md §11 from the minimum-curvature line) or "database" (the track's own racing line)
    :param method: the convex line method, "clarabel-direct" or "clarabel" (CVXPY)
    :param lap: the §7 lap model (default LapModel(): drag 0.4 kg/m, 300 kW, combined grip)
    :param lap_method: the convex speed method whose dual certifies each lap
    :returns: a LineResult; status "solved" only when the line's optimiser succeeded and its lap is
        certified; otherwise the status says which failed and the line is None
    :raises ModelError: a band the model refuses (band.band_of)"""
    if objective not in OBJECTIVES:
        raise ApexError(f"unknown line objective {objective!r}; valid: {', '.join(OBJECTIVES)}")
    if method not in LINE_METHODS:
        raise SolverError(f"unknown line method {method!r}; valid: {', '.join(LINE_METHODS)}")
    lap = lap or LapModel()
    t0 = time.perf_counter()
    band_of(track, spacing_m, car.width_m, margin_m)  # the band's errors name the user's margin
    band = band_of(track, spacing_m, car.width_m, margin_m + RESAMPLE_ALLOWANCE_M)
    records: list[dict[str, Any]] = []
    points: np.ndarray | None
    status, message = "solved", ""
    if objective == "centerline":
        points = band.points_m(np.zeros(band.n))
    elif objective == "database":
        points = np.asarray(track.racing_line_m, dtype=float)
    elif objective in ("shortest", "curvature"):
        out = solve_line(band, objective, method)  # type: ignore[arg-type]
        records.append(_solve_record(objective, out))
        points = None if out.offset_m is None else band.points_m(out.offset_m)
        status, message = out.status, f"{method}: {out.solver_status}"
    elif objective == "curvature-iterated":
        out = iterated_curvature(band, method)
        records.append(_solve_record(objective, out) | {"iterations": out.extras.get("iterations_history", [])})
        points = None if out.offset_m is None else band.points_m(out.offset_m)
        status, message = out.status, f"{method}: {out.solver_status}, {len(out.extras.get('iterations_history', []))} QPs"
    else:
        start = solve_line(band, "curvature", method)
        records.append(_solve_record("curvature", start))
        if start.offset_m is None:
            points, status, message = None, "failed", f"the minimum-curvature start failed: {start.solver_status}"
        else:
            run = minimum_time(band, start.offset_m, car, lap, lap_method,
                               **({} if max_steps is None else {"max_steps": max_steps}), surface_grip=track.surface_grip)
            records.append({"objective": "time", "route": "sequential convex", "status": run.status, "message": run.message,
                            "steps": run.steps, "solve_time_s": run.solve_time_s, "history": run.history})
            points = None if run.offset_m is None or run.status == "failed" else band.points_m(run.offset_m)
            status = "solved" if run.status in ("solved", "stopped") else run.status
            message = f"route (a): {run.status}: {run.message}"
    if points is None:
        return LineResult(objective, method, status if status != "solved" else "failed", message, None, None, None,
                          math.nan, time.perf_counter() - t0, records)
    proof = certified_lap(points, band.closed, car, lap, spacing_m, lap_method, track.name, track.surface_grip)
    if not proof.certified:
        status, message = "unproven", f"{message}; lap not certified: {proof.message}"
    # the proven points are the line from here on: the band is checked on their spline
    excess, offsets = band_excess(band_of(track, CHECK_SPACING_M, car.width_m, margin_m), proof.points_m)
    return LineResult(objective, method, status, message, proof.points_m, offsets, proof, excess,
                      time.perf_counter() - t0, records)


def _solve_record(objective: str, out: Any) -> dict[str, Any]:
    return {"objective": objective, "method": out.method, "status": out.status, "solver_status": out.solver_status,
            "objective_value": out.objective, "solve_time_s": out.solve_time_s, "iterations": out.iterations,
            **{k: v for k, v in out.extras.items() if k != "iterations_history"}}


def line_length_m(points_m: np.ndarray, closed: bool) -> float:
    """The polyline's length [m]."""
    return float(np.sum(segment_lengths_m(points_m, closed)))
