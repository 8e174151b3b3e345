"""How two results are compared (one definition for compare.py, the studies and the tests) and the
checks a report writer makes before computing anything."""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from .errors import ApexError
from .model import Kind, SpeedProblem, SpeedProfile


def agreement(res: SpeedProfile, ref: SpeedProfile, kind: Kind, tol: float,
              point_factor: float = 10.0) -> dict[str, Any]:
    """Relative differences of `res` from `ref` and whether they are within `tol` (v0 for P_max;
    lap time within tol and every point within point_factor·tol for P_time)."""
    if not res.success:
        return {"within_tol": False, "reason": f"{res.status}: {res.message}"}
    if not ref.success:
        return {"within_tol": False, "reason": f"reference {ref.method} {ref.status}: {ref.message}"}
    assert res.speed_mps is not None and ref.speed_mps is not None, "a solved result has its speeds"
    assert res.lap_time_s is not None and ref.lap_time_s is not None, "and its lap time"
    row: dict[str, Any] = {"abs_diff_mps": abs(float(res.speed_mps[0]) - float(ref.speed_mps[0]))}
    row["rel_diff"] = row["abs_diff_mps"] / float(ref.speed_mps[0])
    if kind == "max":
        row["within_tol"] = row["rel_diff"] <= tol
        row["reason"] = "" if row["within_tol"] else f"v0 differs by {row['rel_diff']:.3g} > {tol:g}"
        return row
    row["lap_rel_diff"] = abs(res.lap_time_s - ref.lap_time_s) / ref.lap_time_s
    row["max_point_rel_diff"] = float(np.max(np.abs(res.speed_mps - ref.speed_mps) / ref.speed_mps))
    row["within_tol"] = row["lap_rel_diff"] <= tol and row["max_point_rel_diff"] <= point_factor * tol
    row["reason"] = "" if row["within_tol"] else (
        f"lap time differs from {ref.method} by {row['lap_rel_diff']:.3g} (tol {tol:g}), worst point by "
        f"{row['max_point_rel_diff']:.3g} (tol {point_factor * tol:g})")
    return row


def relative_gap(res: SpeedProfile, ref: SpeedProfile, kind: Kind) -> float | None:
    """How far `res` falls short of `ref`, relative (positive: `res` is worse): its lap-time excess
    for P_time, its initial-speed shortfall for P_max; None unless both solved."""
    if not (res.success and ref.success):
        return None
    pair = (res.lap_time_s, ref.lap_time_s) if kind == "time" else (ref.initial_speed_mps, res.initial_speed_mps)
    worse, better = pair
    assert worse is not None and better is not None, "a solved result has a lap time and speeds"
    return (worse - better) / better


def gap_record(problem: SpeedProblem, dp: SpeedProfile, optimum: SpeedProfile, tol: float) -> dict[str, Any]:
    """The DP heuristic against a certified optimum of the same §7 problem: its relative lap-time
    gap to the solver's profile (>= -tol, else the DP profile would beat an optimum: infeasible, a
    failure), its proven gap interval from the optimum's certificate, and where its speed falls
    furthest below the optimum's."""
    if not dp.success:
        return {"within_tol": False, "reason": f"{dp.status}: {dp.message}"}
    gap = relative_gap(dp, optimum, "time")
    assert gap is not None, "gap_record needs a solved optimum"
    assert optimum.speed_mps is not None and dp.speed_mps is not None, "solved results have speeds"
    deficit = optimum.speed_mps - dp.speed_mps
    worst = int(np.argmax(deficit))
    ok = gap >= -tol
    proof = optimum.extras.get("proof")  # certify.Certificate: the DP's proven gap interval (MODEL.md §8)
    proven = {} if proof is None else dict(zip(("dp_gap_lower", "dp_gap_upper"), proof.dp_gap, strict=True))
    return {"gap_to_optimum": gap, **proven, "max_deficit_mps": float(deficit[worst]), "max_deficit_index": worst,
            "max_deficit_distance_m": float(problem.distance_m[worst]), "within_tol": ok,
            "reason": "" if ok else f"DP lap {dp.lap_time_s:.9g} s is faster than the certified optimum "
                                    f"{optimum.lap_time_s:.9g} s by {-gap:.3g} > {tol:g}: the DP profile is infeasible"}


def check_out_dir(path: Path, flag: str = "--out") -> None:
    """Fail before any computing when `path` cannot be a folder we write into."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ApexError(f"{flag} {path}: exists and is not a folder")
    probe = path
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir() or not os.access(probe, os.W_OK | os.X_OK):
        raise ApexError(f"{flag} {path}: not writable ({probe} does not allow writing)")


def check_out_file(path: Path, flag: str = "--out") -> None:
    """Fail before any computing when `path` cannot be written as a file."""
    path = Path(path)
    if path.is_dir():
        raise ApexError(f"{flag} {path}: is a folder, expected a file name")
    check_out_dir(path.parent, flag)
    if path.exists() and not os.access(path, os.W_OK):
        raise ApexError(f"{flag} {path}: not writable")
