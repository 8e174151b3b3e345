"""Study: how the DP heuristic's lap-time gap to the certified §7 optimum shrinks with refinement.

    python experiments/gap.py --racetracks ../shared/racetracks                # every circuit, x1 x2 x4 x8
    python experiments/gap.py --racetracks ../shared/racetracks --track Monza --factors 1,2
    python experiments/gap.py --racetracks ../shared/racetracks --jobs 2       # on a Dask LocalCluster

Each circuit's racing line, native and resampled to 2x, 4x, 8x its points (periodic spline), is
solved by the DP and by direct Clarabel (Porsche 911 GT3 Slick/RS, combined grip, drag, power).
Only certified optima count; the rest are listed with their status. With --table-car (a car given
as tables, MODEL.md §12) each case is the table DP's lap and its proven bracket instead: the DP's
gap is then an interval as wide as the bracket (its lower end > 0: provably suboptimal). One task per circuit and
factor (apexdp_opt.sweep: --jobs, --scheduler, --resume as in compare.py), appended to
cases.jsonl in --out as it finishes; gap.json, a log-log figure of gap against mean spacing with
the fitted order, and the printed table are derived from that file.
"""
from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from apexdp_opt import build_problem, solve
from apexdp_opt.assets import load_tumftm, match_tumftm, table_car, tumftm_names
from apexdp_opt.cliargs import (Parser, add_car_args, add_convex_method_arg, add_lap_args, add_sweep_args, config_of,
                                lap_model_of, parse_study_args, positive_ints, run_guarded, sweep_status)
from apexdp_opt.crossval import Tolerances
from apexdp_opt.model import CarConfig, SpeedOptions, resampled, track_geometry
from apexdp_opt.outfiles import write_text, write_with
from apexdp_opt.report import gap_record
from apexdp_opt.reportfiles import fmt, print_table
from apexdp_opt.runstore import open_run
from apexdp_opt.sweep import STUDY_WORK, Case, resolve_jobs, run_sweep
from apexdp_opt.tables import relax
from apexdp_opt.tables.bracket import prove_bracket
from apexdp_opt.tables.car import TableCar


def gap_case(config: CarConfig, options: SpeedOptions, racetracks: Path, name: str, factor: int,
             method: str = "clarabel-direct") -> dict[str, Any]:
    """One circuit at one refinement: the certified optimum (by `method`), the DP and the DP's gap to it."""
    base = load_tumftm(racetracks, name)
    track = base if factor == 1 else resampled(base, factor * len(base.racing_line_m))
    problem = build_problem(config, track, options)
    opt, dp = solve(problem, method, "time"), solve(problem, "dp", "time")
    row = {"circuit": name, "factor": factor, "points": problem.n, "method": method,
           "mean_spacing_m": float(np.mean(problem.segment_length_m)), "status": opt.status,
           "solver_status": opt.solver_status, "certified": opt.certified, "optimum_s": opt.lap_time_s,
           "dp_s": dp.lap_time_s, "message": opt.message, "attempts": len(opt.extras.get("attempts", [])) or 1,
           "solve_time_s": opt.solve_time_s, **(opt.extras["proof"].record() if "proof" in opt.extras else {})}
    if opt.success and opt.certified and dp.success:
        row.update(gap_record(problem, dp, opt, Tolerances().clarabel))
    return row


def table_gap_case(car: TableCar, racetracks: Path, name: str, factor: int) -> dict[str, Any]:
    """One circuit at one refinement for a table car: the DP's lap and the bracket proven around the
    optimum of §12's rows (apexdp_opt.tables.bracket), re-checked without a solver."""
    base = load_tumftm(racetracks, name)
    track = base if factor == 1 else resampled(base, factor * len(base.racing_line_m))
    d, kappa = track_geometry(track, True)
    br = prove_bracket(car, relax.Line(np.abs(kappa), d, np.ones(len(kappa)), True))
    verdict = relax.verify(br.document, f"{name} x{factor}")
    return {"circuit": name, "factor": factor, "points": len(kappa), "method": "bracket",
            "mean_spacing_m": float(np.mean(d)), "status": "verified" if verdict.ok else "not verified",
            "solver_status": f"bracket ({len(br.rounds)} rounds, upper from {br.upper_source})", "certified": verdict.ok,
            "optimum_s": None, "dp_s": br.dp_lap_s, "message": verdict.message, "solve_time_s": br.time_s,
            **br.record()}


def main(argv: Sequence[str] | None = None) -> int:
    p = Parser(description=__doc__.split("\n\n")[0])
    p.add_argument("--racetracks", type=Path, help="TUMFTM racetrack-database folder (required; --resume takes it from run.json)")
    p.add_argument("--track", action="append", default=[])
    p.add_argument("--factors", type=positive_ints, default=[1, 2, 4, 8],
                   help="resampling factors of the native point count (default 1,2,4,8)")
    add_car_args(p)
    add_lap_args(p)
    add_convex_method_arg(p)
    p.add_argument("--table-car", metavar="NAME|FILE",
                   help="a car given as tables (MODEL.md §12) instead of --car: each case's DP gap from its proven bracket")
    p.add_argument("--out", type=Path, default=Path("results/gap"))
    add_sweep_args(p)
    args = parse_study_args(p, argv)
    return run_guarded("gap.py", lambda: _run(args))


def _run(args: argparse.Namespace) -> int:
    config = config_of(args)
    options = lap_model_of(args).options(config)
    # named circuits checked before any case runs (an unknown one is bad input, not 2 failed cases)
    names = [match_tumftm(args.racetracks, t) for t in args.track] or tumftm_names(args.racetracks)
    factors = args.factors
    open_run(args.out, {"argv": args.argv}, args.resume is not None)
    table = None if args.table_car is None else table_car(args.table_car)
    cases = [Case(f"{name} x{factor}", (config, options, args.racetracks, name, factor, args.method) if table is None
                  else (table, args.racetracks, name, factor), {"circuit": name})
             for name in names for factor in factors]
    jobs = resolve_jobs(args.jobs, STUDY_WORK if len(cases) > 1 else 0, args.scheduler)
    outcome = run_sweep(gap_case if table is None else table_gap_case, cases, args.out, jobs=jobs,
                        scheduler=args.scheduler,
                        resume=args.resume is not None, progress=not args.quiet,
                        case_timeout_s=args.case_timeout)
    rows = outcome.records
    def line(r: dict[str, Any]) -> str:
        interval = f"[{fmt(r.get('lap_time_lower_s'), '.7f')}, {fmt(r.get('lap_time_upper_s'), '.7f')}]"
        gap = f"[{fmt(r.get('dp_gap_lower'), '.3e')}, {fmt(r.get('dp_gap_upper'), '.3e')}]"
        return (f"{r['circuit']:<14} {r['factor']:>2} {r['points']:>6} {r['mean_spacing_m']:9.3f} {interval:>27} "
                f"{fmt(r.get('width_rel'), '8.1e')} {fmt(r['dp_s'], '11.5f')} {gap:>21}  {r['solver_status']}"
                f"{'' if r['certified'] else ' (not certified)'}")

    print_table(rows, f"{'circuit':<14} {'x':>2} {'points':>6} {'spacing m':>9} {'optimum s (proven interval)':>27} "
                      f"{'width':>8} {'DP s':>11} {'DP gap (proven)':>21}  status", line)
    certified = [r for r in rows if r["error"] is None and r["certified"]]
    print(f"certified (a verified certificate{' of width <= 1e-7' if table is None else ''}): {len(certified)} of "
          f"{len(rows)}; widest "
          f"{max((r['width_rel'] for r in certified), default=float('nan')):.2e}")
    # the fit runs on the proven interval's midpoint (its width, <= 1e-7 relative, is far below the gaps)
    for r in certified:
        if r.get("dp_gap_lower") is not None:
            r["gap_proven_mid"] = 0.5 * (r["dp_gap_lower"] + r["dp_gap_upper"])
    ok = [r for r in certified if r.get("gap_proven_mid") is not None and r["dp_gap_lower"] > 0]  # provably suboptimal
    fit = None
    if len(ok) >= 2:
        slope, intercept = np.polyfit(np.log([r["mean_spacing_m"] for r in ok]), np.log([r["gap_proven_mid"] for r in ok]), 1)
        fit = {"order": float(slope), "intercept": float(intercept), "points": len(ok)}
        print(f"fitted order: gap ~ spacing^{slope:.2f} over {len(ok)} certified cases")
    write_text(args.out / "gap.json", json.dumps({"config": config.label if table is None else table.name,
                                                  "options": repr(options) if table is None else "MODEL.md §12",
                                                  "fit": fit,
                                                  "complete": not outcome.interrupted and len(rows) == len(cases),
                                                  "rows": rows}, indent=2, allow_nan=False, default=str))
    if ok:
        import matplotlib
        matplotlib.use("Agg")
        from matplotlib.figure import Figure

        fig = Figure(figsize=(7, 5), layout="constrained")
        ax = fig.subplots()
        circuits = list(dict.fromkeys(r["circuit"] for r in ok))
        colours = matplotlib.colormaps["tab20"]
        for k, name in enumerate(circuits):  # every circuit labelled: 20 colours x 3 markers
            sub = [r for r in ok if r["circuit"] == name]
            ax.loglog([r["mean_spacing_m"] for r in sub], [r["gap_proven_mid"] for r in sub], lw=0.8, ms=4,
                      marker="osD"[k // 20 % 3], color=colours(k % 20), label=name)
        if fit:
            s = np.array([min(r["mean_spacing_m"] for r in ok), max(r["mean_spacing_m"] for r in ok)])
            ax.loglog(s, np.exp(fit["intercept"]) * s ** fit["order"], "k--", label=f"fit: order {fit['order']:.2f}")
        ax.set_xlabel("mean spacing [m]")
        ax.set_ylabel("DP lap-time gap to the optimum (proven, midpoint)")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=6, ncol=2, loc="lower right")
        write_with(args.out / "gap_vs_spacing.png", lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    return sweep_status(outcome.interrupted, bool(outcome.failed))


if __name__ == "__main__":
    raise SystemExit(main())
