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
from collections.abc import Callable, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, NoReturn


from apexdp_opt import ApexError, load_assets
from apexdp_opt.assets import load_tumftm, tumftm_names
from apexdp_opt.cli import number
from apexdp_opt.crossval import (DEFAULT_PROBLEMS, LAP_DRAG_KG_PER_M, LAP_POWER_KW, PROBLEMS, case_key, run_case,
                                 summarise)
from apexdp_opt.methods import METHODS
from apexdp_opt.model import CarConfig, Track, json_safe_dict, resampled
from apexdp_opt.reportfiles import case_table, make_figures, summary_lines, write_csv, write_markdown
from apexdp_opt.sweep import (CASES_FILE, HOW_FLAGS, Case, add_sweep_args, open_run, parse_sweep_args, resolve_jobs,
                              run_sweep)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        sys.stderr.write(f"compare.py: error: {message}\n")
        raise SystemExit(2)


def _csv_list(valid: Sequence[str]) -> Callable[[str], list[str]]:
    def parse(text: str) -> list[str]:
        items = [t.strip() for t in text.split(",") if t.strip()]
        bad = [t for t in items if t not in valid]
        if bad or not items:
            raise argparse.ArgumentTypeError(f"unknown {bad or text!r}; valid: {','.join(valid)}")
        return items
    return parse


def _parser() -> _Parser:
    p = _Parser(description=__doc__.split("\n\n")[0])
    p.add_argument("--assets", type=Path, help="asset folder (project or seed format); default: built-in")
    p.add_argument("--track", action="append", default=[], help="track filter (prefix, repeatable)")
    p.add_argument("--car", action="append", default=[], help="car filter (prefix, repeatable)")
    p.add_argument("--tires", action="append", default=[], help="tire option filter (repeatable)")
    p.add_argument("--spoiler", action="append", default=[], help="spoiler option filter (repeatable)")
    p.add_argument("--methods", type=_csv_list(METHODS), default=list(METHODS))
    p.add_argument("--problems", type=_csv_list(tuple(PROBLEMS)), default=list(DEFAULT_PROBLEMS))
    p.add_argument("--drag-coeff", type=number(0.0), default=LAP_DRAG_KG_PER_M,
                   help=f"lap problem: drag k_d [kg/m] (default {LAP_DRAG_KG_PER_M})")
    p.add_argument("--power-kw", type=number(0.0, low_open=True), default=LAP_POWER_KW,
                   help=f"lap problem: power [kW] (default {LAP_POWER_KW:g})")
    p.add_argument("--resample", type=int, metavar="N", help="resample each racing line to N points (spline)")
    p.add_argument("--racetracks", type=Path, help="add TUMFTM-format circuits (closed laps)")
    p.add_argument("--tol-clarabel", type=number(0.0, 1.0), default=1e-6, help="relative tolerance on v0 and lap time")
    p.add_argument("--tol-ipopt", type=number(0.0, 1.0), default=1e-5, help="relative tolerance on v0 and lap time")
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


def select_cases(args: argparse.Namespace) -> tuple[list[CarConfig], list[Track]]:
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
    if not configs:
        raise ApexError(f"no configuration matches car={args.car} tires={args.tires} spoiler={args.spoiler}; "
                        f"cars: {', '.join(c.name for c in assets.cars)}")
    return configs, chosen


def settings_of(args: argparse.Namespace) -> dict[str, Any]:
    """What the run computes (run.json; summary.json repeats it): enough to resume it."""
    return {"argv": args.argv, "methods": args.methods, "problems": args.problems, "resample": args.resample,
            "tolerances": {"clarabel": args.tol_clarabel, "ipopt": args.tol_ipopt},
            "lap_model": {"drag_coeff_kg_per_m": args.drag_coeff, "power_kw": args.power_kw, "combined_grip": True,
                          "accel_limited": True}}


def plan(args: argparse.Namespace, configs: list[CarConfig], tracks: list[Track]) -> list[Case]:
    """One task per case, tracks outermost; the first configuration on each track keeps its
    speed profiles for the figures."""
    tols = {"clarabel": args.tol_clarabel, "ipopt": args.tol_ipopt}
    lap = {"drag": args.drag_coeff, "power_w": args.power_kw * 1e3}
    return [Case(case_key(c, t), (c, t, args.methods, args.problems, tols, lap, k == 0),
                 {"car": c.car, "tires": c.tires, "spoiler": c.spoiler, "track": t.name, "closed": t.closed,
                  "n_points": len(t.racing_line_m)})
            for t in tracks for k, c in enumerate(configs)]


def _fail(message: str) -> int:
    sys.stderr.write(f"compare.py: error: {message}\n")
    return 2


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    t0 = time.perf_counter()
    out = args.out or Path("results") / f"compare-{datetime.now(UTC).strftime('%Y%m%dT%H%M%SZ')}"
    settings = settings_of(args)
    try:
        configs, tracks = select_cases(args)
        open_run(out, settings, args.resume is not None)
    except ApexError as exc:
        return _fail(str(exc))
    cases = plan(args, configs, tracks)
    solvers = sum(m != "dp" for m in args.methods) * len(args.problems)
    args.jobs = resolve_jobs(args.jobs, sum(c.fields["n_points"] for c in cases) * solvers, args.scheduler)
    try:
        outcome = run_sweep(run_case, cases, out, jobs=args.jobs, scheduler=args.scheduler,
                            resume=args.resume is not None, progress=not args.quiet,
                            case_timeout_s=args.case_timeout)
    except ApexError as exc:
        return _fail(str(exc))
    if outcome.torn_line is not None:
        then = "--resume runs its case again" if outcome.interrupted else "its case was run again"
        sys.stderr.write(f"compare.py: {out / CASES_FILE}:{outcome.torn_line}: torn last line (an interrupted "
                         f"write); {then}\n")
    figures = make_figures(out, outcome.records, configs, tracks, args.problems,
                           {"drag": args.drag_coeff, "power_w": args.power_kw * 1e3})
    sweep = {"planned": len(cases), "resumed": outcome.resumed, "retried": outcome.retried,
             "interrupted": outcome.interrupted, "torn_line": outcome.torn_line, "jobs": args.jobs,
             "scheduler": args.scheduler}
    summary = json_safe_dict({**summarise(outcome.records, settings, time.perf_counter() - t0, sweep),
                              "figures": [p.name for p in figures]})
    (out / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False), encoding="utf-8")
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
        print("\n".join(case_table(summary)))
        print()
        print("\n".join(summary_lines(summary)))
        print(f"report: {out}/report.md")


if __name__ == "__main__":
    raise SystemExit(main())
