"""`optimise_line`: one entry point for every line objective of MODEL.md §11, each line checked
inside the band on its resampled curve and its §7 lap certified the same way."""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import ApexError, SolverError
from ..geometry import SplineLine
from ..inputs import CarConfig, LapModel, Track
from .band import DEFAULT_MARGIN_M, REFERENCE_SMOOTHING_M, Band, band_about, band_of, project, smoothed_line
from .laptime import (DEFAULT_LAP_METHOD, LapProof, _proof_of, band_start, certified_lap, control_basis,
                      minimum_time, offset_problem)
from .objectives import LINE_METHODS, iterated_curvature, solve_line

OBJECTIVES = ("centerline", "shortest", "curvature", "curvature-iterated", "time", "database")
TIME_ROUTES = ("nlp", "sequential", "both")
# Routes (a) and (b) pose one problem (the polyline's certified lap over the same control offsets):
# they agree when their proven polyline laps are within this share. Both are local methods on a
# piecewise-smooth value function; (a)'s stop (a predicted decrease below 1e-6 of the lap) is far
# tighter than this, so a larger difference means they ended at different places, not tolerances.
ROUTES_AGREE = 1e-4
CHECK_STEPS = 20  # route "both": route (a)'s steps from route (b)'s line
DEFAULT_SPACING_M = 2.0
# The minimum-time routes optimise on a grid this share of the proof's spacing: the three-point
# curvature of a 2 m grid reads the control B-spline's 6 m waves 36 % low, and IPOPT found wavy
# lines whose polyline lap its spline's proof did not keep (IMS: polyline 43.857 s, resampled 44.264
# s; on a 1 m grid 43.855 and 43.886 s; YasMarina 121.667 against 121.315 s; measured 2026-12-24).
TIME_GRID_SHARE = 0.5
# The polyline laps the routes compare and route (a) accepts its steps on are proven by the
# structured interior-point method (its certificate re-checked without it, as every proof's): on
# Monza's iterated line at 1 m, 0.147 s against Clarabel's 0.842 s, the same lap to 3.5e-11 relative
# (2026-12-24). Every line's own lap (the resampled one reported) is proven by `lap_method`.
STEP_LAP_METHOD = "structured"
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
                  max_steps: int | None = None, route: str = "nlp") -> LineResult:
    """The line of `objective` inside `track`'s band, for `car` (its width) keeping `margin_m` [m]
    from each edge, on a grid of about `spacing_m` [m]; its lap certified at the same spacing.

    :param objective: "centerline", "shortest", "curvature", "curvature-iterated", "time" (MODEL.md §11's
        routes from the iterated minimum-curvature line, on the band about it: `_minimum_time`) or
        "database" (the track's own racing line)
    :param method: the convex line method, "clarabel-direct" or "clarabel" (CVXPY)
    :param lap: the §7 lap model (default LapModel(): drag 0.4 kg/m, 300 kW, combined grip)
    :param lap_method: the convex speed method whose dual certifies each lap
    :param route: objective "time": "nlp" (route (b), IPOPT), "sequential" (route (a), `max_steps`
        steps at most) or "both" (the line with the lower proven lap, both recorded)
    :returns: a LineResult; status "solved" only when the line's optimiser succeeded and its lap is
        certified; otherwise the status says which failed and the line is None
    :raises ModelError: a band the model refuses (band.band_of)"""
    if objective not in OBJECTIVES:
        raise ApexError(f"unknown line objective {objective!r}; valid: {', '.join(OBJECTIVES)}")
    if route not in TIME_ROUTES:
        raise ApexError(f"unknown minimum-time route {route!r}; valid: {', '.join(TIME_ROUTES)}")
    if method not in LINE_METHODS:
        raise SolverError(f"unknown line method {method!r}; valid: {', '.join(LINE_METHODS)}")
    lap = lap or LapModel()
    t0 = time.perf_counter()
    band = band_of(track, spacing_m, car.width_m, margin_m, RESAMPLE_ALLOWANCE_M)
    records: list[dict[str, Any]] = []
    points: np.ndarray | None
    proof: LapProof | None = None  # the time objective proves its candidates itself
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
        start = iterated_curvature(band, method)
        records.append(_solve_record("curvature-iterated", start) | {"iterations": start.extras.get("iterations_history", [])})
        if start.offset_m is None:
            points, status, message = None, "failed", f"the iterated minimum-curvature start failed: {start.solver_status}"
        else:
            points, proof, status, message = _minimum_time(track, band.points_m(start.offset_m), car, lap, lap_method,
                                                           route, max_steps, records, spacing_m, margin_m)
    if points is None:
        return LineResult(objective, method, status if status != "solved" else "failed", message, None, None, None,
                          math.nan, time.perf_counter() - t0, records)
    if proof is None:
        proof = certified_lap(points, band.closed, car, lap, spacing_m, lap_method, track.name, track.surface_grip)
    if not proof.certified:
        status, message = "unproven", f"{message}; lap not certified: {proof.message}"
    # the proven points are the line from here on: the band is checked on their spline
    excess, offsets = band_excess(band_of(track, CHECK_SPACING_M, car.width_m, margin_m), proof.points_m)
    return LineResult(objective, method, status, message, proof.points_m, offsets, proof, excess,
                      time.perf_counter() - t0, records)


def _minimum_time(track: Track, start_m: np.ndarray, car: CarConfig, lap: LapModel, lap_method: str, route: str,
                  max_steps: int | None, records: list[dict[str, Any]], spacing_m: float, margin_m: float
                  ) -> tuple[np.ndarray | None, LapProof | None, str, str]:
    """Route (a), (b) or both from the iterated minimum-curvature line `start_m` (its points [m]),
    on the band about that line smoothed (`band.band_about`, `band.smoothed_line`): (the chosen
    line's points, its certified lap at `spacing_m`, status, message), each route's record appended.
    The line is the candidate whose resampled lap is proven lowest; the message states how far
    apart the two routes ended.

    The band about the start rather than the centerline's: where the centerline turns tighter than
    the line (YasMarina's 90° corners at 8 m radius against the line's 25 m), a smooth line is a fast
    wave of offsets along the centerline's normals that the control B-spline cannot follow: fitted to
    the database's line (3 cm at most) its lap there was 134.86 s against the line's own 122.32 s;
    about the smoothed start the same fit costs 0.4 s, and route (b) ends at 121.62 s against 124.89
    s on the centerline's band (measured 2026-12-24)."""
    from scipy.spatial import cKDTree

    from .nlp import minimum_time_nlp  # CasADi: only when route (b) runs (the CLI's parser imports this module)

    surface_grip = track.surface_grip
    reference = smoothed_line(start_m, track.closed)
    bands = {share: band_about(track, reference, share * spacing_m, car.width_m, margin_m, RESAMPLE_ALLOWANCE_M)
             for share in sorted({1.0, TIME_GRID_SHARE})}
    coarse, band = bands[1.0], bands[TIME_GRID_SHARE]
    start = band_start(band, control_basis(band))
    if start is None:
        return None, None, "failed", "the start on the band about the smoothed start line: Clarabel did not solve it"
    records.append({"objective": "time", "route": "reference", "smoothing_m": REFERENCE_SMOOTHING_M,
                    "grid_points": band.n, "step_m": band.step_m,
                    "largest_shift_m": float(np.max(cKDTree(reference).query(start_m)[0]))})
    laps: dict[str, tuple[float, np.ndarray]] = {}  # the routes' proven polyline laps on `band`, their offsets
    lines = {"start (iterated minimum curvature, smoothed)": band.points_m(start)}  # the candidates' points
    notes = []
    if route in ("nlp", "both"):
        # first on the proof's grid, then on `band` from its line: IPOPT on Sakhir's 1 m grid from the
        # start did not converge in 300 s of CPU time; from the 2 m line, 53 iterations, 3.4 s
        coarse_start = band_start(coarse, control_basis(coarse)) if coarse is not band else None
        first = None if coarse_start is None else minimum_time_nlp(coarse, coarse_start, car, lap, surface_grip)
        guess = start
        if first is not None:
            records.append(_nlp_record("nlp on the proof's grid", first))
            notes.append(f"route (b) on the proof's grid: IPOPT {first.solver_status} in {first.iterations} iterations")
            if first.offset_m is not None:
                lines["nlp on the proof's grid"] = coarse.points_m(first.offset_m)
                guess = _regrid(coarse, first.offset_m, band)
        nlp = minimum_time_nlp(band, guess, car, lap, surface_grip)
        records.append(_nlp_record("nlp", nlp))
        notes.append(f"route (b): IPOPT {nlp.solver_status} in {nlp.iterations} iterations")
        if nlp.offset_m is not None:
            proof = _proof_of(offset_problem(band, nlp.offset_m, car, lap, surface_grip), STEP_LAP_METHOD)[0]
            if proof.certified:
                laps["nlp"] = (proof.upper_s, nlp.offset_m)
                records[-1]["polyline_lap_upper_s"] = proof.upper_s
    if route in ("sequential", "both"):
        run = minimum_time(band, start, car, lap, STEP_LAP_METHOD, **({} if max_steps is None else {"max_steps": max_steps}),
                           surface_grip=surface_grip)
        records.append({"objective": "time", "route": "sequential", "status": run.status, "message": run.message,
                        "steps": run.steps, "solve_time_s": run.solve_time_s, "history": run.history,
                        "polyline_lap_upper_s": None if run.proof is None else run.proof.upper_s})
        notes.append(f"route (a): {run.status}: {run.message}")
        if run.status != "failed" and run.offset_m is not None and run.proof is not None:
            laps["sequential"] = (run.proof.upper_s, run.offset_m)
    if route == "both" and "nlp" in laps:
        # (a) started at (b)'s line: a certified lower lap there would show (b) stopped short
        check = minimum_time(band, laps["nlp"][1], car, lap, STEP_LAP_METHOD, max_steps=CHECK_STEPS, surface_grip=surface_grip)
        gain = (laps["nlp"][0] - check.proof.upper_s) / laps["nlp"][0] if check.proof is not None else math.nan
        records.append({"objective": "time", "route": "sequential from nlp", "status": check.status,
                        "message": check.message, "steps": check.steps, "solve_time_s": check.solve_time_s,
                        "relative_gain": gain})
        if check.proof is not None and check.proof.certified and not any(h.get("accepted") for h in check.history):
            notes.append(f"(a) from (b)'s line: no lower certified lap in {check.steps} steps (b's line is locally "
                         "optimal as far as (a) sees)")
        else:
            notes.append(f"(a) from (b)'s line: {check.status} after {check.steps} steps, certified gain {gain:.1e}")
        if check.offset_m is not None and check.proof is not None and check.status != "failed":
            laps["sequential from nlp"] = (check.proof.upper_s, check.offset_m)
    if not laps and len(lines) == 1:
        return None, None, "failed", "; ".join(notes)
    if "sequential" in laps and "nlp" in laps:
        a, b = laps["sequential"][0], laps["nlp"][0]
        notes.append(f"polyline laps: (a) {a:.6f} s, (b) {b:.6f} s, apart {abs(a - b) / b:.2e} "
                     f"({'agree' if abs(a - b) <= ROUTES_AGREE * b else 'two different ends: both reported'})")
    # the line is chosen on the lap every line is proven by (resampled at the common spacing), the
    # start among the candidates: a polyline optimum that does not carry over to its curve is not kept
    lines |= {name: band.points_m(off) for name, (_, off) in laps.items()}
    proven = {name: certified_lap(points, band.closed, car, lap, spacing_m, lap_method, band.name, surface_grip)
              for name, points in lines.items()}
    records.append({"objective": "time", "route": "choice", "resampled_lap_upper_s":
                    {k: (p.upper_s if p.certified else None) for k, p in proven.items()}})
    best = min((k for k in proven if proven[k].certified), key=lambda k: proven[k].upper_s, default=None)
    if best is None:
        return None, None, "failed", "; ".join(notes + ["no candidate's resampled lap is certified"])
    notes.append(f"the line of {best} (resampled lap {proven[best].upper_s:.6f} s)")
    return lines[best], proven[best], "solved", "; ".join(notes)


def _regrid(source: Band, offset_m: np.ndarray, target: Band) -> np.ndarray:
    """Offsets [m] on `source`'s grid carried to `target`'s (two grids of one reference: linear in
    arc length, periodic on a closed lap), inside `target`'s bounds."""
    s = target.step_m * np.arange(target.n)
    out = np.interp(s, source.step_m * np.arange(source.n), offset_m, period=source.length_m if source.closed else None)
    return np.clip(out, target.offset_lo_m, target.offset_hi_m)


def _nlp_record(route: str, out: Any) -> dict[str, Any]:
    return {"objective": "time", "route": route, "status": out.status, "solver_status": out.solver_status,
            "lap_time_s": out.lap_time_s, "iterations": out.iterations, "solve_time_s": out.solve_time_s, **out.extras}


def _solve_record(objective: str, out: Any) -> dict[str, Any]:
    return {"objective": objective, "method": out.method, "status": out.status, "solver_status": out.solver_status,
            "objective_value": out.objective, "solve_time_s": out.solve_time_s, "iterations": out.iterations,
            **{k: v for k, v in out.extras.items() if k != "iterations_history"}}

