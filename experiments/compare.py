"""Cross-validation report: DP against Clarabel (CVXPY and direct) and IPOPT on every case.

    python experiments/compare.py                 # every built-in configuration x track
    python experiments/compare.py --racetracks ../shared/racetracks --track Monza --jobs 2 --out R
    python experiments/compare.py --resume R      # after a Ctrl-C or a crash: run the cases not in R yet

For each case (car configuration x track) and problem (max: P_max; time: P_time braking only;
time-accel: P_time with acceleration limits; lap: the MODEL.md §7 lap-time problem, acceleration
limits + combined grip + drag + power) every method solves the same SpeedProblem
(apexdp_opt.crossval). One task per case, run in this process (--jobs 1), on an embedded Dask
LocalCluster (--jobs N) or on a running Dask scheduler (--scheduler ADDRESS); each finished case
is appended at once to cases.jsonl in --out (default results/compare-<UTC timestamp>/), and
summary.json, cases.csv, report.md and the PNG figures are derived from that file at the end.
Exit status: 0 when every case agrees within tolerance, 1 when any disagrees, a solver or a case
fails (named in the report), 130 when interrupted (the finished cases are kept), 2 on bad input.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from apexdp_opt import ApexError, load_assets
from apexdp_opt.assets import load_tumftm, tumftm_names
from apexdp_opt.cliargs import (HOW_FLAGS, Parser, add_lap_args, add_sweep_args, csv_list, lap_model_of, number,
                                parse_sweep_args, run_guarded)
from apexdp_opt.assets import BUILTIN_TABLE_CARS, table_car
from apexdp_opt.crossval import DEFAULT_PROBLEMS, PROBLEMS, CaseSpec, Tolerances, summarise
from apexdp_opt.tables.car import TableCar
from apexdp_opt.tables.crossval import PROBLEM as TABLES
from apexdp_opt.tables.crossval import TableCaseSpec, run_compare_case, tables_table
from apexdp_opt.methods import METHODS
from apexdp_opt.model import CarConfig, Track, json_safe_dict, resampled
from apexdp_opt.outfiles import write_text
from apexdp_opt.reportfiles import case_table, lap_table, make_figures, summary_lines, write_csv, write_markdown
from apexdp_opt.runstore import CASES_FILE, open_run
from apexdp_opt.sweep import Case, resolve_jobs, run_sweep

# The main job's methods. The structured IPM is not among them: it made `make compare` 14 % slower
# (16.2 and 16.8 s against 14.7 and 14.2 s, alternately, 2026-12-18), over the 10 % allowed, while
# every one of its 144 answers agreed with the DP and was certified (docs/methods.md); with its
# warm start 18.8 and 18.3 s against 18.5 and 15.4 (+9 %, within this machine's noise of the limit).
DEFAULT_METHODS = tuple(m for m in METHODS if m != "structured")


def _parser() -> Parser:
    p = Parser(description=__doc__.split("\n\n")[0])
    p.add_argument("--assets", type=Path, help="asset folder (project or seed format); default: built-in")
    p.add_argument("--track", action="append", default=[], help="track filter (prefix, repeatable)")
    p.add_argument("--car", action="append", default=[], help="car filter (prefix, repeatable)")
    p.add_argument("--tires", action="append", default=[], help="tire option filter (repeatable)")
    p.add_argument("--spoiler", action="append", default=[], help="spoiler option filter (repeatable)")
    p.add_argument("--methods", type=csv_list(METHODS), default=list(DEFAULT_METHODS),
                   help=f"default {','.join(DEFAULT_METHODS)}; also: structured")
    p.add_argument("--problems", type=csv_list(tuple(PROBLEMS)), default=list(DEFAULT_PROBLEMS))
    add_lap_args(p)
    p.add_argument("--resample", type=int, metavar="N", help="resample each racing line to N points (spline)")
    p.add_argument("--racetracks", type=Path, help="add TUMFTM-format circuits (closed laps)")
    p.add_argument("--table-cars", default="all",
                   help="cars given as tables (MODEL.md §12) among the cases, each with its proven bracket: "
                        "comma-separated built-in names or files, 'all' (default: every built-in one) or 'none'")
    p.add_argument("--tol-clarabel", type=number(0.0, 1.0), default=Tolerances.clarabel,
                   help="relative tolerance on v0 and lap time")
    p.add_argument("--tol-ipopt", type=number(0.0, 1.0), default=Tolerances.ipopt,
                   help="relative tolerance on v0 and lap time")
    p.add_argument("--out", type=Path, help="report folder; default results/compare-<UTC timestamp>")
    p.add_argument("--json", action="store_true", help="print summary.json to stdout instead of the tables")
    add_sweep_args(p)
    return p


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = _parser()
    args = parse_sweep_args(p, argv, (*HOW_FLAGS, "--json"))
    if "dp" not in args.methods:
        args.methods = ["dp", *args.methods]  # the reference every method is compared with
    if args.resample is not None and args.resample < 3:
        p.error("--resample needs N >= 3")
    return args


def _matches(name: str, filters: list[str]) -> bool:
    return not filters or any(name.lower().startswith(f.lower()) for f in filters)


def select_cases(args: argparse.Namespace, table_cars: list[TableCar]) -> tuple[list[CarConfig], list[Track]]:
    assets = load_assets(args.assets)
    tracks = list(assets.tracks)
    if args.racetracks is not None:
        tracks += [load_tumftm(args.racetracks, n) for n in tumftm_names(args.racetracks)]
    chosen = [t for t in tracks if _matches(t.name, args.track)]
    if not chosen:
        raise ApexError(f"no track matches {args.track}; valid: {', '.join(t.name for t in tracks)}")
    if args.resample is not None:
        chosen = [resampled(t, args.resample) for t in chosen]
    configs = [c for c in assets.configurations() if _matches(c.car, args.car)
               and (not args.tires or c.tires.lower() in {t.lower() for t in args.tires})
               and (not args.spoiler or c.spoiler.lower() in {s.lower() for s in args.spoiler})]
    if not configs and not table_cars:
        raise ApexError(f"no configuration matches car={args.car} tires={args.tires} spoiler={args.spoiler}; "
                        f"cars: {', '.join(c.name for c in assets.cars)}")
    return configs, chosen


def table_cars_of(args: argparse.Namespace) -> list[TableCar]:
    """The table cars --table-cars names that the --car, --tires and --spoiler filters keep."""
    if args.table_cars == "none" or args.tires or args.spoiler:
        return []
    specs = [str(p) for p in sorted(BUILTIN_TABLE_CARS.glob("*.toml"))] if args.table_cars == "all" else \
        [s.strip() for s in args.table_cars.split(",")]
    return [car for car in map(table_car, specs) if _matches(car.name, args.car)]


def settings_of(args: argparse.Namespace, table_cars: list[TableCar]) -> dict[str, Any]:
    """What the run computes (run.json; summary.json repeats it): enough to resume it."""
    problems = args.problems + ([TABLES] if table_cars else [])
    return {"argv": args.argv, "methods": args.methods, "problems": problems, "resample": args.resample,
            "tolerances": asdict(tolerances_of(args)), "lap_model": lap_model_of(args).record(),
            "table_cars": [car.name for car in table_cars]}


def tolerances_of(args: argparse.Namespace) -> Tolerances:
    return Tolerances(clarabel=args.tol_clarabel, ipopt=args.tol_ipopt)


def plan(args: argparse.Namespace, configs: list[CarConfig], tracks: list[Track],
         table_cars: list[TableCar]) -> list[Case]:
    """One task per case, tracks outermost; the first configuration on each track keeps its
    speed profiles for the figures; then each table car on each track."""
    tols, lap = tolerances_of(args), lap_model_of(args)
    specs: list[CaseSpec | TableCaseSpec] = [
        CaseSpec(c, t, tuple(args.methods), tuple(args.problems), tols, lap, keep_speeds=k == 0)
        for t in tracks for k, c in enumerate(configs)]
    specs += [TableCaseSpec(car, t, tols) for t in tracks for car in table_cars]
    return [Case(spec.key, (spec,), spec.fields) for spec in specs]


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    return run_guarded("compare.py", lambda: _run(args))


def _run(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    out = args.out or Path("results") / f"compare-{datetime.now(UTC).strftime('%Y%m%dT%H%M%SZ')}"
    table_cars = table_cars_of(args)
    configs, tracks = select_cases(args, table_cars)
    settings = settings_of(args, table_cars)
    open_run(out, settings, args.resume is not None)
    cases = plan(args, configs, tracks, table_cars)
    solvers = sum(m != "dp" for m in args.methods) * len(args.problems)
    args.jobs = resolve_jobs(args.jobs, sum(c.fields["n_points"] for c in cases) * solvers, args.scheduler)
    outcome = run_sweep(run_compare_case, cases, out, jobs=args.jobs, scheduler=args.scheduler,
                        resume=args.resume is not None, progress=not args.quiet, case_timeout_s=args.case_timeout)
    if outcome.torn_line is not None:
        then = "--resume runs its case again" if outcome.interrupted else "its case was run again"
        sys.stderr.write(f"compare.py: {out / CASES_FILE}:{outcome.torn_line}: torn last line (an interrupted "
                         f"write); {then}\n")
    figures = make_figures(out, outcome.records, configs, tracks, args.problems, lap_model_of(args))
    sweep = {"planned": len(cases), "resumed": outcome.resumed, "retried": outcome.retried,
             "interrupted": outcome.interrupted, "torn_line": outcome.torn_line, "jobs": args.jobs,
             "scheduler": args.scheduler}
    summary = json_safe_dict({**summarise(outcome.records, settings, time.perf_counter() - t0, sweep),
                              "figures": [p.name for p in figures]})
    write_text(out / "summary.json", json.dumps(summary, indent=2, allow_nan=False))
    write_csv(out / "cases.csv", summary)
    write_markdown(out / "report.md", summary, figures)
    try:
        _print_report(summary, out, args.json)
    except BrokenPipeError:  # e.g. `compare.py --json | head`: the report files are written; stop quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return int(summary["exit_status"])


def _print_report(summary: dict[str, Any], out: Path, as_json: bool) -> None:
    if as_json:
        print(json.dumps(summary, indent=2, allow_nan=False))
    else:
        for problem, table in (("max", case_table), ("lap", lap_table), (TABLES, tables_table)):
            if problem in summary["problems"]:
                print("\n".join(table(summary)))
                print()
        print("\n".join(summary_lines(summary)))
        print(f"report: {out}/report.md")


if __name__ == "__main__":
    raise SystemExit(main())
