"""Study: drag, power limits and combined grip (MODEL.md §7). DP (forward-backward with the same
§7 rows) against IPOPT cold and warm; differences reported, not asserted. For the certified
optimum and the DP gap use `compare.py --problems lap`.

    python experiments/extensions.py                      # seed tracks, open and closed
    python experiments/extensions.py --racetracks ../shared/racetracks --track Monza
    python experiments/extensions.py --racetracks ../shared/racetracks --track Monza --resample 4000

One task per track (all models inside it) on apexdp_opt.sweep (--jobs, --scheduler, --resume as
in compare.py); cases.jsonl and extensions.json in --out (default results/extensions/).
"""
from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from apexdp_opt import SpeedOptions, build_problem, load_assets, solve
from apexdp_opt.assets import load_tumftm, match_tumftm
from apexdp_opt.cliargs import Parser, add_car_args, add_sweep_args, config_of, parse_sweep_args, run_guarded, sweep_status
from apexdp_opt.model import CarConfig, LapModel, Track, resampled
from apexdp_opt.outfiles import write_text
from apexdp_opt.report import relative_gap
from apexdp_opt.reportfiles import fmt
from apexdp_opt.runstore import open_run
from apexdp_opt.sweep import STUDY_WORK, Case, resolve_jobs, run_sweep

# The lap model's drag and power (LapModel's defaults: a road car's ½ rho c_x A, 300 kW), one at a
# time and together, a weaker engine, and the friction ellipse
_DRAG = {"drag_coeff_kg_per_m": LapModel().drag_coeff_kg_per_m}
_POWER = {"power_w": LapModel().power_w}
MODELS: dict[str, dict[str, Any]] = {"plain": {}, "drag": _DRAG, "drag+300kW": _DRAG | _POWER,
                                     "drag+60kW": _DRAG | {"power_w": 60e3}, "ellipse": {"combined_grip": True},
                                     "ellipse+drag+300kW": {"combined_grip": True} | _DRAG | _POWER}


def extension_case(config: CarConfig, track: Track, closed: bool | None) -> dict[str, Any]:
    """Every model on one track: DP, IPOPT cold and warm, and their relative lap-time differences."""
    rows = []
    for name, ext in MODELS.items():
        problem = build_problem(config, track, SpeedOptions(accel_limited=True, closed=closed, **ext))
        dp = solve(problem, "dp", "time")
        cold, warm = solve(problem, "ipopt", "time"), solve(problem, "ipopt", "time", warm_start=True)
        row = {"track": track.name, "closed": problem.closed, "model": name, "dp_status": dp.status,
               "dp_lap_s": dp.lap_time_s, "cold_lap_s": cold.lap_time_s, "warm_lap_s": warm.lap_time_s,
               "cold_status": cold.solver_status, "warm_status": warm.solver_status}
        for key, res in (("cold", cold), ("warm", warm)):
            row[f"{key}_rel"] = relative_gap(res, dp, "time")
        row["max_abs_dv_warm_mps"] = (float(np.max(np.abs(warm.speed_mps - dp.speed_mps)))
                                      if warm.success and dp.success and warm.speed_mps is not None
                                      and dp.speed_mps is not None else None)
        rows.append(row)
    return {"rows": rows}


def main(argv: Sequence[str] | None = None) -> int:
    p = Parser(description=__doc__.split("\n\n")[0])
    p.add_argument("--racetracks", type=Path)
    p.add_argument("--track", action="append", default=[])
    add_car_args(p)
    p.add_argument("--resample", type=int, metavar="N", help="resample every line to N points (spline)")
    p.add_argument("--out", type=Path, default=Path("results/extensions"))
    add_sweep_args(p)
    args = parse_sweep_args(p, argv)
    return run_guarded("extensions.py", lambda: _run(args))


def _run(args: argparse.Namespace) -> int:
    config = config_of(args)
    tracks = [(t, closed) for t in load_assets().tracks for closed in (None, True)]
    if args.racetracks:
        tracks = [(load_tumftm(args.racetracks, match_tumftm(args.racetracks, name)), None) for name in args.track or ["Monza"]]
    if args.resample:
        tracks = [(resampled(t, args.resample, t.closed or bool(c)), c) for t, c in tracks]
    open_run(args.out, {"argv": args.argv}, args.resume is not None)
    cases = [Case(f"{t.name} {'closed' if c or t.closed else 'open'} @{len(t.racing_line_m)}", (config, t, c),
                  {"track": t.name}) for t, c in tracks]
    jobs = resolve_jobs(args.jobs, STUDY_WORK if len(cases) > 1 else 0, args.scheduler)
    outcome = run_sweep(extension_case, cases, args.out, jobs=jobs,
                        scheduler=args.scheduler,
                        resume=args.resume is not None, progress=not args.quiet,
                        case_timeout_s=args.case_timeout)
    print(f"{config.label}, P_time with acceleration limits; relative differences of IPOPT from the DP")
    print(f"{'track':<16} {'lap':<6} {'model':<18} {'DP lap s':>9} {'cold lap s':>10} {'cold rel':>9} {'warm lap s':>10}"
          f" {'warm rel':>9} {'max |dv| m/s':>12}  statuses")
    rows = []
    for rec in outcome.records:
        if rec["error"] is not None:
            print(f"{rec['case_key']}: case failed: {rec['error']}")
            continue
        rows += rec["rows"]
        for row in rec["rows"]:
            print(f"{row['track']:<16} {'closed' if row['closed'] else 'open':<6} {row['model']:<18} "
                  f"{fmt(row['dp_lap_s'], '9.4f')} {fmt(row['cold_lap_s'], '10.4f')} {fmt(row['cold_rel'], '9.1e')} "
                  f"{fmt(row['warm_lap_s'], '10.4f')} {fmt(row['warm_rel'], '9.1e')} {fmt(row['max_abs_dv_warm_mps'], '12.1e')}"
                  f"  {row['cold_status']}/{row['warm_status']}")
    write_text(args.out / "extensions.json", json.dumps({"config": config.label, "rows": rows}, indent=2,
                                                        allow_nan=False))
    return sweep_status(outcome.interrupted, bool(outcome.failed))


if __name__ == "__main__":
    raise SystemExit(main())
