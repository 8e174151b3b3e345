"""Study: how far each discrete lap time is from the continuous model it discretises.

    python experiments/limit.py --racetracks ../shared/racetracks --jobs 2            # all 20 circuits
    python experiments/limit.py --racetracks ../shared/racetracks --track Monza --spacings 1,0.5,0.25
    python experiments/limit.py --racing-line line.csv --closed --surface-grip 1.1 --car Porsche --json

For every circuit (or a bare line), its racing line is resampled (a periodic spline on a closed
lap, the same curve at every spacing) to each `--spacings` value in metres, and the §7 lap problem
(combined grip, drag, power; `--drag-coeff`, `--power-kw`) is solved by direct Clarabel, whose
certificate (MODEL.md §8) proves the discrete optimum to <= 1e-7, and by the DP. From the three
finest spacings (a constant ratio r): the observed order p = log((T1 - T2)/(T2 - T3)) / log r, a
Richardson estimate of the continuous lap time T3 + (T3 - T2)/(r^p - 1) with the size of that
correction as its error estimate (checked against the continuous optimum of the same spline,
apexdp_opt.continuous: `richardson_bar_holds`), and the DP's proven gap at each spacing. Every
resampling carries the spline's own curvature and arc lengths (MODEL.md §2), so every spacing sees
one curve; `--dp-points` adds the DP alone at those point counts (e.g. 10^6 and 10^7).
One task per circuit (apexdp_opt.sweep: --jobs, --scheduler, --resume, --case-timeout); cases.jsonl,
limit.json, a figure of both errors against spacing, and the printed table go to --out.
"""
from __future__ import annotations

import argparse
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from apexdp_opt import ApexError, build_problem, solve
from apexdp_opt.assets import load_bare_line, load_tumftm, match_tumftm, tumftm_names
from apexdp_opt.cliargs import (HOW_FLAGS, Parser, add_car_args, add_convex_method_arg, add_lap_args, add_sweep_args,
                                config_of, lap_model_of, number, parse_sweep_args, run_guarded, sweep_status)
from apexdp_opt.geometry import curvature_per_m, segment_lengths_m
from apexdp_opt.model import CarConfig, SpeedOptions, Track, resampled
from apexdp_opt.outfiles import write_text, write_with
from apexdp_opt.continuous import ContinuousModel, continuous_optimum, jumps_of, spline_curve
from apexdp_opt.references import orders, richardson
from apexdp_opt.reportfiles import fmt, print_table
from apexdp_opt.runstore import open_run
from apexdp_opt.sweep import STUDY_WORK, Case, resolve_jobs, run_sweep


def observed_order(times: Sequence[float], ratio: float) -> float | None:
    """p from the last three lap times at spacings h·r², h·r, h (None when the differences do not
    shrink monotonically: no asymptotic range yet)."""
    d1, d2 = times[-3] - times[-2], times[-2] - times[-1]
    if d1 == 0 or d2 == 0 or (d1 > 0) != (d2 > 0) or abs(d2) >= abs(d1):
        return None
    return math.log(d1 / d2) / math.log(ratio)


def line_length_m(track: Track) -> float:
    """The given line's length by its chords [m]: what a spacing h in metres divides."""
    return float(np.sum(segment_lengths_m(track.racing_line_m, track.closed)))


def resampled_at(track: Track, spacing_m: float) -> Track:
    """The track's spline resampled to points about spacing_m apart (at least 3)."""
    return resampled(track, max(3, int(round(line_length_m(track) / spacing_m))))


def limit_case(config: CarConfig, options: SpeedOptions, track: Track, spacings: list[float],
               method: str = "clarabel-direct", reference: bool = True, dp_points: Sequence[int] = ()) -> dict[str, Any]:
    """One line at every spacing: the certified discrete lap time (by `method`), the DP's lap and
    proven gap, each against the continuous optimum of the same spline (apexdp_opt.continuous; not
    computed with reference=False: its fields are then NaN/None), the observed orders, and the
    Richardson estimate with its bar checked against that reference; and the DP alone on the spline
    resampled to each of `dp_points` (the DP's lap minus the continuous optimum, `dp_rows`)."""
    length = line_length_m(track)
    xy = track.racing_line_m
    jumps = jumps_of(curvature_per_m(xy, track.closed), segment_lengths_m(xy, track.closed), track.closed)
    ref = continuous_optimum(spline_curve(track.racing_line_m, track.closed, track.name),
                             ContinuousModel.of(config, options, track.surface_grip), options.start,
                             options.initial_speed_mps) if reference else None
    exact = ref.lap_time_s if ref is not None and ref.status == "solved" else math.nan
    rows = []
    for h in spacings:
        line = resampled_at(track, h)
        problem = build_problem(config, line, options)
        opt, dp = solve(problem, method, "time"), solve(problem, "dp", "time")
        proof = opt.extras.get("proof")
        record: dict[str, Any] = {} if proof is None else proof.record()
        mid = 0.5 * (record["lap_time_lower_s"] + record["lap_time_upper_s"]) if opt.certified else math.nan
        dp_lap = math.nan if dp.lap_time_s is None else dp.lap_time_s
        rows.append({"spacing_m": h, "points": problem.n, "certified": bool(opt.certified),
                     "solver_status": opt.solver_status, "dp_lap_s": dp.lap_time_s,
                     "opt_minus_continuous_s": mid - exact, "dp_minus_continuous_s": dp_lap - exact, **record})
    dp_rows = []
    for n in dp_points:  # the spline's own geometry at every n (MODEL.md §2): no rounding floor
        dp = solve(build_problem(config, resampled(track, n), options), "dp", "time")
        lap = math.nan if dp.lap_time_s is None else dp.lap_time_s
        dp_rows.append({"points": n, "spacing_m": length / n, "dp_status": dp.status, "dp_lap_s": dp.lap_time_s,
                        "dp_minus_continuous_s": lap - exact})
    times = [0.5 * (r["lap_time_lower_s"] + r["lap_time_upper_s"]) if r["certified"] else math.nan for r in rows]
    ratio = spacings[-2] / spacings[-1]
    order = observed_order(times, ratio) if all(math.isfinite(t) for t in times[-3:]) else None
    estimate = error = None
    if order is not None:
        estimate, error = richardson(times, ratio, order)
    opt_err = [r["opt_minus_continuous_s"] for r in rows]
    dp_err = [r["dp_minus_continuous_s"] for r in rows]
    finite = all(math.isfinite(e) and e > 0 for e in opt_err + dp_err)
    dp_rel = dp_err[-1] / exact if finite else math.nan
    return {"circuit": track.name, "length_m": length, "spacings_m": spacings, "lap_times_s": times,
            "curvature_jumps": jumps, "claims": claims(jumps),
            "continuous_status": None if ref is None else ref.status, "continuous_lap_s": exact,
            "continuous_lap_error_s": None if ref is None else ref.lap_time_error_s,
            "switching_points": None if ref is None else len(ref.switching_points),
            "orders_vs_continuous": orders(spacings, opt_err).tolist() if finite else None,
            "dp_orders_vs_continuous": orders(spacings, dp_err).tolist() if finite else None,
            # first order continues (measured): the spacing where the DP's own lap is within 1e-6
            "dp_spacing_for_1e-6_m": spacings[-1] * 1e-6 / dp_rel if finite else None,
            "richardson_order": order, "richardson_estimate_s": estimate, "richardson_error_s": error,
            "richardson_bar_holds": None if estimate is None or error is None or not math.isfinite(exact) else bool(
                abs(estimate - exact) <= error),
            "rows": rows, "dp_rows": dp_rows}


def claims(jumps: list[dict[str, float]]) -> str:
    """What a case can claim: every row compares with the continuous optimum of the line's spline
    (what each resampling samples); where the points' curvature jumps that spline overshoots each jump
    (13-14 %), so nothing is claimed for the curve of straights and arcs the points came from."""
    if not jumps:
        return "the spline's continuous optimum and every discrete lap's distance from it"
    return (f"the spline's continuous optimum and every discrete lap's distance from it; not the lap of the line "
            f"the points came from: its curvature jumps at {len(jumps)} point(s) (first at s = {jumps[0]['s_m']:.3f} m), "
            f"where the spline overshoots (give it as a curvature function: apexdp_opt.curvature_curve)")


def spacings_arg(text: str) -> list[float]:
    values = [float(v) for v in text.split(",")]
    if len(values) < 3 or any(not (v > 0 and math.isfinite(v)) for v in values) or values != sorted(values, reverse=True):
        raise argparse.ArgumentTypeError(f"expected >= 3 decreasing spacings in metres, e.g. 2,1,0.5; got {text!r}")
    ratios = [a / b for a, b in zip(values[-3:-1], values[-2:], strict=True)]
    if abs(ratios[0] - ratios[1]) > 1e-9 * ratios[0]:
        raise argparse.ArgumentTypeError(f"the three finest spacings need a constant ratio, got {text!r}")
    return values


def _counts(text: str) -> list[int]:
    try:
        given = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected point counts such as 1000000,10000000; got {text!r}") from None
    if any(not (math.isfinite(v) and v == int(v)) for v in given):
        raise argparse.ArgumentTypeError(f"point counts must be whole numbers; got {text!r}")
    values = [int(v) for v in given]
    if any(v < 3 or v > 50_000_000 for v in values):
        raise argparse.ArgumentTypeError(f"point counts must lie in [3, 5e7]; got {text!r}")
    return values


def main(argv: Sequence[str] | None = None) -> int:
    p = Parser(description=__doc__.split("\n\n")[0])
    p.add_argument("--racetracks", type=Path, help="TUMFTM racetrack-database folder")
    p.add_argument("--track", action="append", default=[], help="circuit name (repeatable; default all)")
    p.add_argument("--racing-line", type=Path, help="a bare points file instead of the circuits")
    p.add_argument("--closed", action="store_true", help="with --racing-line: a closed lap")
    p.add_argument("--surface-grip", type=number(0.0, low_open=True), default=1.0)
    add_car_args(p)
    p.add_argument("--spacings", type=spacings_arg, default=[2.0, 1.0, 0.5], help="metres, decreasing (default 2,1,0.5)")
    add_lap_args(p, power_zero_is_none=True)
    add_convex_method_arg(p)
    p.add_argument("--dp-points", type=_counts, default=[], metavar="N,N,...",
                   help="also the DP alone on the spline resampled to these point counts, e.g. 1000000,10000000")
    p.add_argument("--json", action="store_true", help="print limit.json's cases on stdout")
    p.add_argument("--out", type=Path, default=Path("results/limit"))
    add_sweep_args(p)
    args = parse_sweep_args(p, argv, (*HOW_FLAGS, "--json"))
    return run_guarded("limit.py", lambda: _run(args))


def _run(args: argparse.Namespace) -> int:
    if (args.racetracks is None) == (args.racing_line is None):
        raise ApexError("give --racetracks DIR or --racing-line FILE")
    config = config_of(args)
    options = lap_model_of(args).options(config)
    if args.racing_line is not None:
        tracks = [load_bare_line(args.racing_line, args.surface_grip, closed=args.closed)]
    else:
        names = [match_tumftm(args.racetracks, t) for t in args.track] or tumftm_names(args.racetracks)
        tracks = [load_tumftm(args.racetracks, n, args.surface_grip) for n in names]
    open_run(args.out, {"argv": args.argv}, args.resume is not None)
    cases = [Case(t.name, (config, options, t, args.spacings, args.method, True, args.dp_points), {"circuit": t.name})
             for t in tracks]
    jobs = resolve_jobs(args.jobs, STUDY_WORK if len(cases) > 1 else 0, args.scheduler)
    outcome = run_sweep(limit_case, cases, args.out, jobs=jobs,
                        scheduler=args.scheduler,
                        resume=args.resume is not None, progress=not args.quiet, case_timeout_s=args.case_timeout)
    records = outcome.records
    summary = {"config": config.label, "options": repr(options), "spacings_m": args.spacings, "cases": records,
               "complete": not outcome.interrupted and len(records) == len(cases)}
    write_text(args.out / "limit.json", json.dumps(summary, indent=2, allow_nan=False))
    if args.json:
        print(json.dumps(records, indent=2, allow_nan=False))
    else:
        def line(r: dict[str, Any]) -> str:
            finest = r["rows"][-1]
            return (f"{r['circuit']:<14} {fmt(r['continuous_lap_s'], '.9f'):>14} {fmt(r['continuous_lap_error_s'], '7.1e')} "
                    f"{', '.join(fmt(x['opt_minus_continuous_s'], '.2e') for x in r['rows']):<48} "
                    f"{fmt((r['orders_vs_continuous'] or [None])[-1], '5.2f')} "
                    f"{fmt(finest['dp_minus_continuous_s'], '9.2e')} {fmt(r['dp_spacing_for_1e-6_m'], '9.2e')} "
                    f"{fmt(r['richardson_estimate_s'], '.6f')} +- {fmt(r['richardson_error_s'], '.1e')} "
                    f"{'' if r['richardson_bar_holds'] is None else ('holds' if r['richardson_bar_holds'] else 'MISSES')}"
                    + "".join(f"  DP@{x['points']:.0e} {fmt(x['dp_minus_continuous_s'], '+.2e')}" for x in r.get("dp_rows", [])))

        print_table(records, f"{'circuit':<14} {'continuous s':>14} {'+-':>7} {'§7 minus continuous, coarse to fine [s]':<48} "
                             f"{'order':>5} {'DP-cont.':>9} {'DP 1e-6 h':>9} Richardson estimate (bar vs reference)", line)
        for r in records:
            if r.get("curvature_jumps"):
                print(f"{r['circuit']}: claims {r['claims']}")
    _figure(args.out, [r for r in records if r["error"] is None and r["orders_vs_continuous"] is not None])
    return sweep_status(outcome.interrupted, bool(outcome.failed))


def _figure(out: Path, records: list[dict[str, Any]]) -> None:
    """Both errors against spacing, relative to the continuous optimum of each circuit's spline:
    the certified discrete optimum's and the DP's, one colour per circuit."""
    if not records:
        return
    import matplotlib
    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 5), layout="constrained")
    left, right = fig.subplots(1, 2, sharex=True, sharey=True)
    colours = matplotlib.colormaps["tab20"]
    for k, r in enumerate(records):
        h, exact = r["spacings_m"], r["continuous_lap_s"]
        style = dict(color=colours(k % 20), marker="osD"[k // 20 % 3], lw=0.8, ms=4, label=r["circuit"])
        left.loglog(h, [row["opt_minus_continuous_s"] / exact for row in r["rows"]], **style)
        right.loglog(h, [row["dp_minus_continuous_s"] / exact for row in r["rows"]], **style)
    left.set_title("§7 certified optimum minus the continuous optimum")
    right.set_title("DP lap minus the continuous optimum")
    for ax in (left, right):
        ax.set_xlabel("spacing [m]")
        ax.grid(alpha=0.3, which="both")
    left.set_ylabel("relative to the lap")
    right.legend(fontsize=6, ncol=2, loc="lower right")
    write_with(out / "limit_vs_spacing.png", lambda tmp: fig.savefig(tmp, dpi=110, format="png"))


if __name__ == "__main__":
    raise SystemExit(main())
