"""Study: every line objective of MODEL.md §11 on every circuit, each line's §7 lap certified the same way.

    python experiments/lines.py --racetracks ../shared/racetracks                     # 20 circuits x 6 lines
    python experiments/lines.py --racetracks ../shared/racetracks --track Monza --objective time
    python experiments/lines.py --racetracks ../shared/racetracks --jobs 2             # on a Dask LocalCluster
    python experiments/lines.py --resume results/lines                                 # finish an interrupted run

One task per circuit and objective (apexdp_opt.sweep: --jobs, --scheduler, --resume as in
compare.py), appended to cases.jsonl in --out as it finishes: the line's status, its dense band
check, its certified lap (interval, DP lap, the DP's proven gap) at the common --spacing-m. The
table per circuit and lines.json are derived from that file; a circuit's minimum-time line is
compared with its database line and its minimum-curvature line (the margins in s).
"""
from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from apexdp_opt.assets import load_tumftm, match_tumftm, tumftm_names
from apexdp_opt.cliargs import (Parser, add_car_args, add_lap_args, add_sweep_args, config_of, lap_model_of,
                                parse_study_args, positive_int, run_guarded, sweep_status, number)
from apexdp_opt.inputs import CarConfig, LapModel
from apexdp_opt.line.api import DEFAULT_SPACING_M, OBJECTIVES, TIME_ROUTES, optimise_line
from apexdp_opt.line.band import DEFAULT_MARGIN_M
from apexdp_opt.outfiles import write_text
from apexdp_opt.reportfiles import fmt, print_table
from apexdp_opt.runstore import open_run
from apexdp_opt.sweep import STUDY_WORK, Case, resolve_jobs, run_sweep


def line_case(config: CarConfig, lap: LapModel, racetracks: Path, name: str, objective: str, margin_m: float,
              spacing_m: float, max_steps: int | None, route: str = "both") -> dict[str, Any]:
    """One circuit's line of one objective: its record (status, band check, certified lap)."""
    result = optimise_line(load_tumftm(racetracks, name), config, objective, margin_m=margin_m, spacing_m=spacing_m,
                           lap=lap, max_steps=max_steps, route=route)
    rec = result.record()
    lap_rec = rec.pop("lap") or {}
    # a solver's per-step history stays in `apexdp line --json`; the study keeps its length
    rec["solvers"] = [{k: (len(v) if isinstance(v, list) else v) for k, v in s.items()} for s in rec["solvers"]]
    return {"circuit": name, **rec, **{f"lap_{k}" if not k.startswith("lap") else k: v for k, v in lap_rec.items()}}


def main(argv: Sequence[str] | None = None) -> int:
    p = Parser(description=__doc__.split("\n\n")[0])
    p.add_argument("--racetracks", type=Path, help="TUMFTM racetrack-database folder (required; --resume takes it from run.json)")
    p.add_argument("--track", action="append", default=[])
    p.add_argument("--objective", action="append", choices=OBJECTIVES, default=[],
                   help="an objective (repeatable; default all)")
    p.add_argument("--margin-m", type=number(0.0), default=DEFAULT_MARGIN_M)
    p.add_argument("--spacing-m", type=number(0.0, low_open=True), default=DEFAULT_SPACING_M)
    p.add_argument("--max-steps", type=positive_int, help="route (a)'s step limit (default the library's)")
    p.add_argument("--route", choices=TIME_ROUTES, default="both", help="the time objective's route(s) (default both)")
    add_car_args(p)
    add_lap_args(p)
    p.add_argument("--out", type=Path, default=Path("results/lines"))
    add_sweep_args(p)
    args = parse_study_args(p, argv)
    return run_guarded("lines.py", lambda: _run(args))


def _run(args: argparse.Namespace) -> int:
    config, lap = config_of(args), lap_model_of(args)
    names = [match_tumftm(args.racetracks, t) for t in args.track] or tumftm_names(args.racetracks)
    objectives = args.objective or list(OBJECTIVES)
    open_run(args.out, {"argv": args.argv}, args.resume is not None)
    cases = [Case(f"{name} {objective}", (config, lap, args.racetracks, name, objective, args.margin_m, args.spacing_m,
                                          args.max_steps, args.route), {"circuit": name, "objective": objective})
             for name in names for objective in objectives]
    jobs = resolve_jobs(args.jobs, STUDY_WORK if len(cases) > 1 else 0, args.scheduler)
    outcome = run_sweep(line_case, cases, args.out, jobs=jobs, scheduler=args.scheduler, resume=args.resume is not None,
                        progress=not args.quiet, case_timeout_s=args.case_timeout)
    rows = outcome.records

    def line(r: dict[str, Any]) -> str:
        if r["error"] is not None:
            return f"{r['circuit']:<14} {r['objective']:<19} failed: {r['error']}"
        interval = f"[{fmt(r.get('lap_time_lower_s'), '.6f')}, {fmt(r.get('lap_time_upper_s'), '.6f')}]"
        return (f"{r['circuit']:<14} {r['objective']:<19} {r['status']:<10} {interval:>25} "
                f"{fmt(r.get('dp_lap_time_s'), '11.5f')} {fmt(r.get('dp_gap_upper'), '9.2e')} "
                f"{fmt(r.get('band_excess_m', float('nan')) * 1e3, '8.1f')} {fmt(r.get('solve_time_s'), '7.1f')}")

    print_table(rows, f"{'circuit':<14} {'line':<19} {'status':<10} {'lap s (proven interval)':>25} {'DP s':>11} "
                      f"{'DP gap <=':>9} {'out mm':>8} {'time s':>7}", line)
    margins = []
    for name in names:
        by = {r["objective"]: r for r in rows if r["circuit"] == name and r["error"] is None and r.get("lap_certified")}
        if "time" in by:
            t = by["time"]["lap_time_upper_s"]
            margins.append({"circuit": name, "time_upper_s": t,
                            **{f"faster_than_{o}_s": by[o]["lap_time_lower_s"] - t for o in ("database", "curvature")
                               if o in by}})
    for m in margins:
        print(f"{m['circuit']:<14} minimum-time line proven faster than: " + ", ".join(
            f"{k[12:-2]} by {v:.4f} s" for k, v in m.items() if k.startswith("faster_than")))
    write_text(args.out / "lines.md", _markdown(rows, names, margins))
    write_text(args.out / "lines.json", json.dumps({"config": config.label, "lap_model": lap.record(),
                                                    "complete": not outcome.interrupted and len(rows) == len(cases),
                                                    "rows": rows, "margins": margins}, indent=1, default=str))
    return sweep_status(outcome.interrupted, bool(outcome.failed))


def _markdown(rows: list[dict[str, Any]], names: list[str], margins: list[dict[str, Any]]) -> str:
    """The results page: one table of every circuit's certified laps by line, then the minimum-time
    line's proven margins and where each line stands against the band."""
    order = ("centerline", "shortest", "curvature", "curvature-iterated", "time", "database")
    by = {(r["circuit"], r["objective"]): r for r in rows}

    def cell(r: dict[str, Any] | None) -> str:
        if r is None:
            return "—"
        if r["error"] is not None:
            return f"{r['status']}"
        if not r.get("lap_certified"):
            return f"{r['status']}, not certified"
        return f"{r['lap_time_upper_s']:.3f}" + ("" if r["band_excess_m"] <= 0 else f" (out {r['band_excess_m']:.2f} m)")

    lines = ["| circuit | " + " | ".join(order) + " |", "|---" * (len(order) + 1) + "|"]
    lines += [f"| {name} | " + " | ".join(cell(by.get((name, o))) for o in order) + " |" for name in names]
    lines += ["", "| circuit | minimum time [s] | faster than the database line by [s] | faster than minimum curvature by [s] |",
              "|---|---|---|---|"]
    lines += [f"| {m['circuit']} | {m['time_upper_s']:.3f} | {m.get('faster_than_database_s', float('nan')):.3f} | "
              f"{m.get('faster_than_curvature_s', float('nan')):.3f} |" for m in margins]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
