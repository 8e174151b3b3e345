"""Study: the proven bracket of a table car's lap (MODEL.md §12) on every circuit, beside the DP and IPOPT.

    python experiments/brackets.py --racetracks ../shared/racetracks              # the 20 circuits at 2 m
    python experiments/brackets.py --racetracks ../shared/racetracks --track Monza --spacing-m 5
    python experiments/brackets.py --racetracks ../shared/racetracks --jobs 2     # on a Dask LocalCluster

The car (the built-in table car assets/table-cars/study-car.toml, its tables also written to --out as
ggv.csv and ax_max_machines.csv): a g-g-v
whose lateral limit falls with speed (15 -> 10.5 m/s² from 0 to 90 m/s: not homothetic, not a
downforce car) and longitudinal 12.5 -> 9.5, exponent 1.5, and a machine curve of a 350 kW
powertrain with four gear-shift dips of 15 %; 1160 kg, drag 0.854 kg/m, v_max 90 m/s. Each
circuit's racing line is resampled at --spacing-m; per circuit: the DP's lap, IPOPT's (from the
DP's profile, the tables as C² B-splines through the same rows (--ipopt-tables); its status and its
excess over the exact rows), and the bracket (tables.bracket.prove_bracket with
IPOPT's profile as a candidate for the upper side), re-checked by the solver-free checker. One task
per circuit (apexdp_opt.sweep: --jobs, --scheduler, --resume), appended to cases.jsonl in --out;
brackets.json and the printed table come from that file.
"""
from __future__ import annotations

import argparse
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from apexdp_opt.assets import load_tumftm, match_tumftm, table_car, tumftm_names
from apexdp_opt.cliargs import Parser, add_sweep_args, parse_study_args, run_guarded, sweep_status
from apexdp_opt.model import resampled
from apexdp_opt.outfiles import write_text
from apexdp_opt.problem import track_geometry
from apexdp_opt.reportfiles import fmt, print_table
from apexdp_opt.runstore import open_run
from apexdp_opt.sweep import STUDY_WORK, Case, resolve_jobs, run_sweep
from apexdp_opt.tables.bracket import prove_bracket
from apexdp_opt.tables.car import GGV_COLUMNS, MACHINE_COLUMNS, TableCar
from apexdp_opt.tables.dp import solve_tables
from apexdp_opt.tables.nlp import solve_tables_nlp
from apexdp_opt.tables.relax import Line, verify


def study_car() -> TableCar:
    """The study's table car: the built-in assets/table-cars/study-car.toml (its formulas in the
    file's header; the module's docstring)."""
    return table_car("study")


def bracket_case(racetracks: Path, name: str, spacing_m: float, interpolation: str) -> dict[str, Any]:
    """One circuit: DP, IPOPT and the proven bracket of the study car."""
    car = study_car()
    base = load_tumftm(racetracks, name)
    d0, _ = track_geometry(base, True)
    track = resampled(base, max(8, round(float(np.sum(d0)) / spacing_m)))
    d, kappa = track_geometry(track, True)
    line = Line(np.abs(kappa), d, np.ones(len(kappa)), True)
    dp = solve_tables(car, line.curvature_per_m, d, True)
    nlp = solve_tables_nlp(car, line.curvature_per_m, d, True, interpolation=interpolation)
    usable = bool(np.all(np.isfinite(nlp.speed_mps)) and np.all(nlp.speed_mps > 0))  # any profile can be repaired
    br = prove_bracket(car, line, others={"ipopt": nlp.speed_mps} if usable else None)
    verdict = verify(br.document)
    ipopt_lap = float(np.sum(2 * d / (nlp.speed_mps + np.roll(nlp.speed_mps, -1)))) if nlp.status == "solved" else math.nan
    return {"circuit": name, "points": line.n, "mean_spacing_m": float(np.mean(d)), "dp_s": dp.lap_time_s,
            "ipopt_status": nlp.ipopt_status, "ipopt_s": ipopt_lap, "ipopt_row_excess": nlp.row_excess,
            "lower_s": br.lower_s, "upper_s": br.upper_s, "width_rel": br.width_rel, "upper_source": br.upper_source,
            "dp_gap_lower": br.dp_gap[0], "dp_gap_upper": br.dp_gap[1],
            "ipopt_below_lower_rel": (br.lower_s - ipopt_lap) / br.lower_s if nlp.status == "solved" else math.nan,
            "rounds": len(br.rounds), "cuts": br.rounds[-1]["cuts"], "prove_time_s": br.time_s,
            "verified": verdict.ok, "verdict": verdict.message}


def main(argv: Sequence[str] | None = None) -> int:
    p = Parser(description=__doc__.split("\n\n")[0])
    p.add_argument("--racetracks", type=Path, help="TUMFTM racetrack-database folder (required; --resume takes it from run.json)")
    p.add_argument("--track", action="append", default=[])
    p.add_argument("--spacing-m", type=float, default=2.0, help="resampling spacing of each racing line (default 2 m)")
    p.add_argument("--ipopt-tables", choices=("bspline", "linear"), default="bspline",
                   help="IPOPT's tables: CasADi's cubic B-spline through the rows (default: on the study car's 91 "
                        "rows with their kinks the linear ones did not converge in 3000 iterations on Norisring, "
                        "measured; the B-spline in 173), or the linear ones (the exact rows)")
    p.add_argument("--out", type=Path, default=Path("results/brackets"))
    add_sweep_args(p)
    args = parse_study_args(p, argv)
    return run_guarded("brackets.py", lambda: _run(args))


def _write_tables(out: Path, car: TableCar) -> None:
    """The study car's tables in TUMFTM's format, for `apexdp tables --ggv ... --ax-machines ...`."""
    for name, table, columns in (("ggv.csv", car.ggv, GGV_COLUMNS), ("ax_max_machines.csv", car.machines, MACHINE_COLUMNS)):
        assert table is not None
        rows = np.column_stack([table.v_mps, *(table.columns[c] for c in columns[1:])])
        write_text(out / name, f"# {', '.join(columns)}\n" + "".join(", ".join(repr(float(x)) for x in r) + "\n"
                                                               for r in rows))


def _run(args: argparse.Namespace) -> int:
    names = [match_tumftm(args.racetracks, t) for t in args.track] or tumftm_names(args.racetracks)
    open_run(args.out, {"argv": args.argv}, args.resume is not None)
    _write_tables(args.out, study_car())
    cases = [Case(name, (args.racetracks, name, args.spacing_m, args.ipopt_tables), {"circuit": name})
             for name in names]
    jobs = resolve_jobs(args.jobs, STUDY_WORK if len(cases) > 1 else 0, args.scheduler)
    outcome = run_sweep(bracket_case, cases, args.out, jobs=jobs, scheduler=args.scheduler,
                        resume=args.resume is not None, progress=not args.quiet, case_timeout_s=args.case_timeout)
    rows = outcome.records

    def line(r: dict[str, Any]) -> str:
        return (f"{r['circuit']:<14} {r['points']:>6} {fmt(r['dp_s'], '11.5f')} {fmt(r['ipopt_s'], '11.5f')} "
                f"{fmt(r['ipopt_row_excess'], '8.1e')} "
                f"[{fmt(r['lower_s'], '.5f')}, {fmt(r['upper_s'], '.5f')}] {fmt(r['width_rel'], '8.2e')} "
                f"{fmt(r['dp_gap_upper'], '8.2e')} {fmt(r['ipopt_below_lower_rel'], '9.1e')} "
                f"{fmt(r['prove_time_s'], '6.1f')} {'verified' if r['verified'] else 'NOT verified'}")

    print_table(rows, f"{'circuit':<14} {'points':>6} {'DP s':>11} {'IPOPT s':>11} {'excess':>8} {'proven bracket s':>24} "
                      f"{'width':>8} {'DP gap<=':>8} {'IPOPT<lo':>9} {'prove s':>6} check", line)
    done = [r for r in rows if r["error"] is None]
    summary = {"cases": len(rows), "verified": sum(r["verified"] for r in done),
               "widest": max((r["width_rel"] for r in done), default=math.nan),
               "narrowest": min((r["width_rel"] for r in done), default=math.nan),
               "ipopt_below_lower": sum((r["ipopt_below_lower_rel"] or 0.0) > 0 for r in done), "rows": rows}
    write_text(args.out / "brackets.json", json.dumps(summary, indent=1, default=str))
    print(f"verified {summary['verified']} of {len(rows)}; widths {summary['narrowest']:.2e} .. {summary['widest']:.2e}; "
          f"IPOPT's lap below the proven lower bound on {summary['ipopt_below_lower']} (its rows' excess: see the table)")
    return sweep_status(outcome.interrupted, bool(outcome.failed))


if __name__ == "__main__":
    raise SystemExit(main())
