"""Cross-validation of one case (car configuration x track): every method on every compare
problem, each answer compared with the reference, and the summary over many cases. The report
files written from these records are in `report.py`; experiments/compare.py is the driver.

Problems: max (P_max), time (P_time, braking only), time-accel (P_time with acceleration limits)
and lap (MODEL.md §7: acceleration limits + combined grip + drag + power). On the first three the
DP is exact and the reference; on lap the reference is the certified convex optimum (a verified
certificate of width <= 1e-7, MODEL.md §8), the DP must not beat it (that would be an infeasible
DP), and the DP's gap to it is reported with its proven interval.
"""
from __future__ import annotations

import math
import platform
from dataclasses import dataclass
from datetime import UTC, datetime
from importlib import metadata
from typing import Any

import numpy as np

from .methods import CONVEX_METHODS, solve
from .model import KMH_PER_MPS as KMH
from .model import CarConfig, Kind, LapModel, SpeedOptions, Track, build_problem
from .report import agreement, gap_record

PROBLEMS: dict[str, tuple[Kind, bool]] = {"max": ("max", False), "time": ("time", False),
                                          "time-accel": ("time", True), "lap": ("time", True)}
DEFAULT_PROBLEMS = ["max", "time", "time-accel"]  # lap: --problems lap (IPOPT on combined grip takes seconds)
CONVEX_REFERENCES = CONVEX_METHODS  # the certified optimum of the lap problem: the first of these run
# The per-point profile tolerance is this many times the method's tolerance on v0 / lap time
# (the test suites use 1e-5 and 1e-4 per point for Clarabel and IPOPT).
POINT_TOL_FACTOR = 10.0
SCHEMA_VERSION = 2  # 2: rows are SpeedProfile.to_record (initial_speed_mps), cases carry case_key/error/retried


@dataclass(frozen=True)
class Tolerances:
    """The relative tolerance on v0 and lap time each solver is held to against the reference."""

    clarabel: float = 1e-6
    ipopt: float = 1e-5

    def of(self, method: str) -> float:
        """A method's tolerance (0 for the reference DP)."""
        return 0.0 if method == "dp" else self.ipopt if method == "ipopt" else self.clarabel


def options_for(name: str, config: CarConfig, lap: LapModel) -> SpeedOptions:
    """The SpeedOptions of one compare problem."""
    if name == "lap":
        return lap.options(config)
    return SpeedOptions(accel_limited=PROBLEMS[name][1])


@dataclass(frozen=True)
class CaseSpec:
    """One compare case: a configuration on a track, the methods and problems to run, the
    tolerances and lap model, and whether to keep the P_time profiles (for the figures)."""

    config: CarConfig
    track: Track
    methods: tuple[str, ...]
    problems: tuple[str, ...]
    tolerances: Tolerances = Tolerances()
    lap: LapModel = LapModel()
    keep_speeds: bool = False

    @property
    def key(self) -> str:
        """What identifies the case in cases.jsonl (resume matches on it)."""
        return case_key(self.config, self.track)

    @property
    def fields(self) -> dict[str, Any]:
        """What names the case in its record, also when it fails."""
        return {"car": self.config.car, "tires": self.config.tires, "spoiler": self.config.spoiler,
                "track": self.track.name, "closed": self.track.closed, "n_points": len(self.track.racing_line_m)}


def case_key(config: CarConfig, track: Track) -> str:
    """What identifies a case in cases.jsonl (resume matches on it)."""
    return f"{config.car} {config.tires}/{config.spoiler} on {track.name} @{len(track.racing_line_m)}"


def run_case(spec: CaseSpec) -> dict[str, Any]:
    """Every method on every problem of one case."""
    config, track, tols = spec.config, spec.track, spec.tolerances
    record: dict[str, Any] = {**spec.fields, "results": {}}
    speeds: dict[str, dict[str, list[float]]] = {}
    safe = solve(build_problem(config, track), "dp", "max")
    record["dp0_mps"], record["limiting_index"] = safe.initial_speed_mps, safe.extras.get("limiting_index")
    for name in spec.problems:
        kind = PROBLEMS[name][0]
        problem = build_problem(config, track, options_for(name, config, spec.lap))
        results = {method: solve(problem, method, kind) for method in spec.methods}
        ref = (next((results[m] for m in CONVEX_REFERENCES if m in results), None) if name == "lap"
               else results["dp"])
        for method, res in results.items():
            row: dict[str, Any] = {**res.to_record(), "problem": name}
            if name == "lap" and (ref is None or not ref.success or not ref.certified):
                row["within_tol"], row["reason"] = False, ("no certified convex optimum to compare with: "
                                                           + ("no convex method run" if ref is None else ref.message))
            elif ref is not None and name == "lap" and method == "dp":
                row.update(gap_record(problem, res, ref, tols.clarabel))
            elif ref is not None and name == "lap" and res is ref:
                row["reference"], row["within_tol"], row["reason"] = True, True, ""  # certified: it is the interval
            elif ref is not None and method != "dp":
                row.update(agreement(res, ref, kind, tols.of(method), POINT_TOL_FACTOR))
                if name == "lap":
                    row["to_interval_rel"] = interval_distance(res.lap_time_s, ref.extras["proof"])
            else:
                row["within_tol"], row["reason"] = res.success, "" if res.success else f"{res.status}: {res.message}"
            if spec.keep_speeds and res.success and kind == "time" and res.speed_mps is not None:
                speeds.setdefault(name, {})[method] = res.speed_mps.tolist()
            record["results"][f"{name}/{method}"] = row
    if spec.keep_speeds:
        record["speeds"] = speeds
    return record


def interval_distance(lap_time_s: float | None, proof: Any) -> float | None:
    """A lap time's relative distance to a proven interval [lower, upper]: 0 inside, (T - upper) /
    upper above it (slower than the optimum can be), (T - lower) / lower below it (negative: faster
    than the optimum can be, so not feasible for the discrete problem)."""
    if lap_time_s is None or not math.isfinite(lap_time_s):
        return None
    if lap_time_s > proof.upper:
        return (lap_time_s - proof.upper) / proof.upper
    if lap_time_s < proof.lower:
        return (lap_time_s - proof.lower) / proof.lower
    return 0.0


def config_name(rec: dict[str, Any]) -> str:
    return f"{rec['car']} {rec['tires']}/{rec['spoiler']}"


def case_name(rec: dict[str, Any]) -> str:
    return f"{config_name(rec)} on {rec['track']}"


def versions() -> dict[str, str]:
    out = {}
    for pkg in ("apexdp-opt", "numpy", "scipy", "cvxpy", "clarabel", "casadi", "numba", "dask", "matplotlib"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def summarise(records: list[dict[str, Any]], settings: dict[str, Any], elapsed_s: float,
              sweep: dict[str, Any]) -> dict[str, Any]:
    """summary.json from the case records (cases.jsonl); `settings` are the run's (run.json) and
    `sweep` what the engine reports (resumed, retried, interrupted, planned cases)."""
    worst: dict[str, dict[str, Any]] = {}
    within: dict[str, list[int]] = {}
    failures = []
    for rec in records:
        if rec["error"] is not None:
            failures.append({"case": rec["case_key"], "problem": None, "method": None,
                             "reason": f"case failed: {rec['error']}"})
            continue
        for key, row in rec["results"].items():
            if row["method"] == "dp" and row["problem"] != "lap" or row.get("reference"):
                continue  # the reference itself: nothing to compare it with
            label = key.replace("/", " / ")
            value = row.get("max_point_rel_diff", row.get("rel_diff"))
            if row["method"] != "dp":
                w = worst.setdefault(label, {"rel_diff": 0.0, "case": None})
                if value is not None and value >= w["rel_diff"]:
                    w.update(rel_diff=value, case=case_name(rec), v0_rel_diff=row.get("rel_diff"),
                             lap_rel_diff=row.get("lap_rel_diff"))
            c = within.setdefault(label, [0, 0])
            c[0] += bool(row["within_tol"])
            c[1] += 1
            if not row["within_tol"]:
                failures.append({"case": case_name(rec), "problem": row["problem"], "method": row["method"],
                                 "reason": row["reason"]})
    solved = [r for r in records if r["error"] is None]
    per_track = {}
    for name in dict.fromkeys(r["track"] for r in solved if "max" in settings["problems"]):
        sub = [r for r in solved if r["track"] == name and r["dp0_mps"] is not None]
        if sub:
            lo, hi = min(sub, key=lambda r: r["dp0_mps"]), max(sub, key=lambda r: r["dp0_mps"])
            per_track[name] = {"min_kmh": lo["dp0_mps"] * KMH, "min_config": config_name(lo),
                               "max_kmh": hi["dp0_mps"] * KMH, "max_config": config_name(hi),
                               "mean_kmh": float(np.mean([r["dp0_mps"] for r in sub])) * KMH, "cases": len(sub)}
    incomplete = sweep["interrupted"] or len(records) < sweep["planned"]
    return {
        "schema_version": SCHEMA_VERSION,
        "generated_utc": datetime.now(UTC).isoformat(timespec="seconds"),
        "command": " ".join(["experiments/compare.py", *settings["argv"]]),
        "argv": settings["argv"],
        "lap_model": settings["lap_model"] if "lap" in settings["problems"] else None,
        "dp_gap": dp_gap_summary(solved),
        "tolerances": {**settings["tolerances"], "point_factor": POINT_TOL_FACTOR},
        "methods": settings["methods"], "problems": settings["problems"], "resample": settings["resample"],
        "versions": versions(),
        "platform": {"python": platform.python_version(), "system": platform.platform(),
                     "machine": platform.machine()},
        "n_cases": len(records),
        "planned_cases": sweep["planned"],
        "complete": not incomplete,
        "sweep": sweep,
        "worst": worst,
        "within_tolerance": {k: {"ok": v[0], "total": v[1]} for k, v in within.items()},
        "dp0_per_track": per_track,
        "failures": failures,
        "total_time_s": elapsed_s,
        "exit_status": 130 if sweep["interrupted"] else (1 if failures or incomplete else 0),
        "cases": [{k: v for k, v in r.items() if k != "speeds"} for r in records],
    }


def dp_gap_summary(records: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The DP heuristic's lap-time gap to the certified optimum over the lap cases."""
    rows = [(r, r["results"]["lap/dp"]) for r in records if "lap/dp" in r["results"]]
    rows = [(r, row) for r, row in rows if row.get("gap_to_optimum") is not None]
    if not rows:
        return None
    gaps = np.array([row["gap_to_optimum"] for _, row in rows])
    worst_rec, worst = max(rows, key=lambda x: x[1]["gap_to_optimum"])
    proven = [row for _, row in rows if row.get("dp_gap_lower") is not None and row.get("dp_gap_upper") is not None]
    bounds = {} if len(proven) < len(rows) else {
        "proven_lower_min": min(r["dp_gap_lower"] for r in proven), "proven_upper_max": max(r["dp_gap_upper"] for r in proven),
        "proven_width_max": max(r["dp_gap_upper"] - r["dp_gap_lower"] for r in proven)}
    return {"cases": len(rows), "worst": float(gaps.max()), "median": float(np.median(gaps)), **bounds,
            "worst_case": case_name(worst_rec), "worst_deficit_mps": worst["max_deficit_mps"],
            "worst_deficit_index": worst["max_deficit_index"],
            "worst_deficit_distance_m": worst["max_deficit_distance_m"],
            "per_case": [{"case": case_name(r), "gap": row["gap_to_optimum"], "max_deficit_mps": row["max_deficit_mps"],
                          "max_deficit_index": row["max_deficit_index"],
                          "max_deficit_distance_m": row["max_deficit_distance_m"],
                          "proven_gap": [row.get("dp_gap_lower"), row.get("dp_gap_upper")]} for r, row in rows]}
