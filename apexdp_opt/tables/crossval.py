"""compare.py's table-car cases (MODEL.md §12): a car given as tables on a track, its lap by the
DP and by IPOPT on the same rows (its tables as cubic B-splines through the rows, the route that
converges on many-row tables: docs/tables.md), and the proven bracket [T_lower, T_upper] they are held to: the
bracket verified without a solver (its row is the reference), IPOPT's lap inside or above it
(never below the proven lower bound beyond its tolerance) and within tolerance of the DP's where
the DP is exact. Records have the shape apexdp_opt.crossval.summarise reads (problem "tables")."""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..crossval import CaseSpec, Tolerances, interval_distance, run_case
from ..model import Track, track_geometry
from . import relax
from .bracket import prove_bracket
from .car import TableCar
from .dp import solve_tables
from .nlp import solve_tables_nlp

PROBLEM = "tables"
METHODS = ("dp", "ipopt", "bracket")


@dataclass(frozen=True)
class TableCaseSpec:
    """One table-car case of compare.py: `car` on `track` (its surface grip the friction factor)."""

    car: TableCar
    track: Track
    tolerances: Tolerances = Tolerances()

    @property
    def key(self) -> str:
        return f"{self.car.name} tables on {self.track.name} @{len(self.track.racing_line_m)}"

    @property
    def fields(self) -> dict[str, Any]:
        return {"car": self.car.name, "tires": PROBLEM, "spoiler": "-", "track": self.track.name,
                "closed": self.track.closed, "n_points": len(self.track.racing_line_m)}


def run_table_case(spec: TableCaseSpec) -> dict[str, Any]:
    """The DP, IPOPT and the bracket of one table case (compare.py's record)."""
    track, car = spec.track, spec.car
    d, kappa = track_geometry(track, track.closed)
    mu = np.full(len(kappa), track.surface_grip)
    t0 = time.perf_counter()
    dp = solve_tables(car, kappa, d, track.closed, mu)
    t_dp = time.perf_counter() - t0
    t0 = time.perf_counter()
    nlp = solve_tables_nlp(car, kappa, d, track.closed, mu, interpolation="bspline")
    t_nlp = time.perf_counter() - t0
    converged = nlp.status in ("solved", "inaccurate")
    line = relax.Line(np.abs(kappa), d, mu, track.closed)
    br = prove_bracket(car, line, others={"ipopt": nlp.speed_mps} if converged else None)
    t0 = time.perf_counter()
    verdict = relax.verify(br.document, spec.key)
    t_check = time.perf_counter() - t0
    interval = _Interval(br.lower_s, br.upper_s)

    def row(method: str, status: str, lap: float, seconds: float, **extra: Any) -> dict[str, Any]:
        return {"problem": PROBLEM, "method": method, "status": status, "solver_status": status,
                "lap_time_s": lap if math.isfinite(lap) else None, "build_time_s": 0.0, "solve_time_s": seconds,
                **extra}

    results = {
        f"{PROBLEM}/bracket": row("bracket", "verified" if verdict.ok else "not verified", math.nan, br.time_s,
                                  reference=True, within_tol=verdict.ok, reason="" if verdict.ok else verdict.message,
                                  verify_time_s=t_check, **br.record()),
        f"{PROBLEM}/dp": row("dp", dp.status, dp.lap_time_s, t_dp, row_excess=dp.row_excess,
                             dp_gap_lower=br.dp_gap[0], dp_gap_upper=br.dp_gap[1],
                             within_tol=dp.status == "solved" and verdict.ok, reason="" if verdict.ok else "no bracket"),
    }
    tol = spec.tolerances.ipopt
    below = converged and nlp.lap_time_s < br.lower_s * (1 - tol)
    results[f"{PROBLEM}/ipopt"] = row(
        "ipopt", nlp.status, nlp.lap_time_s, t_nlp, iterations=nlp.iterations, row_excess=nlp.row_excess,
        rel_diff=abs(nlp.lap_time_s - dp.lap_time_s) / dp.lap_time_s if converged else None,
        lap_rel_diff=(nlp.lap_time_s - dp.lap_time_s) / dp.lap_time_s if converged else None,
        to_interval_rel=interval_distance(nlp.lap_time_s, interval) if converged else None,
        within_tol=converged and not below,
        reason=("" if converged and not below else f"IPOPT {nlp.ipopt_status}" if not converged else
                f"lap {nlp.lap_time_s:.9f} s below the proven lower bound {br.lower_s:.9f} s beyond {tol:g}"))
    return {**spec.fields, "dp0_mps": None, "limiting_index": None, "results": results}


def run_compare_case(spec: CaseSpec | TableCaseSpec) -> dict[str, Any]:
    """compare.py's one task: a seed configuration's case (crossval.run_case) or a table car's."""
    return run_table_case(spec) if isinstance(spec, TableCaseSpec) else run_case(spec)


@dataclass(frozen=True)
class _Interval:
    """What interval_distance reads of a proof."""

    lower: float
    upper: float


def tables_table(summary: dict[str, Any], markdown: bool = False) -> list[str]:
    """The table-car cases: the proven bracket, its width and where its upper side came from, the
    DP's lap and proven gap, IPOPT's lap with its distance to the bracket (0 inside, + above)."""
    from ..reportfiles import fmt, text_table

    head = ["table car", "track", "points", "optimum s [lower, upper]", "width", "upper from", "DP lap s",
            "DP gap [lower, upper]", "ipopt lap s (to bracket)", "verified"]
    lines = []
    for rec in summary["cases"]:
        res = rec.get("results", {})
        if rec["error"] is not None or f"{PROBLEM}/bracket" not in res:
            continue
        b, dp, nlp = res[f"{PROBLEM}/bracket"], res[f"{PROBLEM}/dp"], res[f"{PROBLEM}/ipopt"]
        lines.append([rec["car"], rec["track"], str(rec["n_points"]),
                      f"[{fmt(b['lap_time_lower_s'], '.9f')}, {fmt(b['lap_time_upper_s'], '.9f')}]",
                      fmt(b["width_rel"], ".1e"), str(b["upper_source"]), fmt(dp["lap_time_s"], ".6f"),
                      f"[{fmt(dp['dp_gap_lower'], '.2e')}, {fmt(dp['dp_gap_upper'], '.2e')}]",
                      f"{fmt(nlp['lap_time_s'], '.6f')} ({fmt(nlp.get('to_interval_rel'), '+.1e')})"
                      + ("" if nlp["within_tol"] else f", {nlp['reason']}"), b["status"]])
    return text_table(head, lines, markdown)
