"""The `apexdp` command line. Errors in input print one line and exit 2; a solver that does
not solve prints its status and exits 1.

Over 350 lines because it is the one place each of the 12 commands is handled and printed, each
handler a screen or less; what the flags select is apexdp_opt.cliselect, the plumbing cliargs."""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from importlib import metadata
from pathlib import Path
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from .cliargs import Parser, add_line_args, add_table_args, lap_model_of, number, positive_int, run_guarded
from .cliselect import (TableCase, _need, physics_args, problem_args, select_case, select_problem, select_problem_and_track,
                        select_table_case, select_track, selection_args, table_car_args, table_case)
from .assets import load_assets, load_seed_with_gui, load_tumftm, tumftm_names, write_project
from .errors import ApexError, SolverError
from .geometry import band_check, segment_lengths_m
from .methods import CONVEX_METHODS, solve
from .model import KMH_PER_MPS as KMH
from .model import Kind, SpeedProblem, SpeedProfile, build_problems, json_safe
from .dp import solve_dp_batch
from .report import check_out_dir, check_out_file, relative_gap
from .simulate import simulate
from .outfiles import FIGURE_FORMATS, VIDEO_FORMATS, check_format


def _ident(problem: SpeedProblem) -> dict:
    c = problem.car
    return {"car": c.car, "tires": c.tires, "spoiler": c.spoiler, "track": problem.track_name}


def _print(obj: object) -> None:
    """Strict JSON: no NaN or Infinity (json_safe turns them into null; the record's status says why)."""
    print(json.dumps(json_safe(obj), indent=2, allow_nan=False))


# --- commands ------------------------------------------------------------------------------
def cmd_cars(args: argparse.Namespace) -> int:
    assets = load_assets(args.assets)
    rows: list[dict[str, Any]] = [
        {"car": f.name, "tire_options": list(f.tire_options), "spoiler_options": list(f.spoiler_options),
             "mass_kg": f.mass_kg, "tire_grip": f.tire_grip, "braking_decel_mps2": f.braking_decel_mps2,
             "accel_mps2": f.accel_mps2, "downforce_coeff_kg_per_m": f.downforce_coeff_kg_per_m} for f in assets.cars]
    if args.json:
        _print(rows)
    else:
        for r in rows:
            print(f"{r['car']:<24} tires: {'/'.join(r['tire_options']):<12} spoiler: {'/'.join(r['spoiler_options']):<10}"
                  f" m={r['mass_kg']:g} kg mu={r['tire_grip']:g} beta={r['braking_decel_mps2']:g} "
                  f"alpha={r['accel_mps2']:g} C={r['downforce_coeff_kg_per_m']:g}")
    return 0


def cmd_tracks(args: argparse.Namespace) -> int:
    assets = load_assets(args.assets)
    if args.racing_line is not None or args.track is not None:  # the one line or track the flags name
        tracks = [select_track(args, assets)]
    else:
        tracks = list(assets.tracks)
        if args.racetracks is not None:
            tracks += [load_tumftm(args.racetracks, n, 1.0 if args.surface_grip is None else args.surface_grip)
                       for n in tumftm_names(args.racetracks)]
    rows = []
    for t in tracks:
        d = float(segment_lengths_m(t.racing_line_m, t.closed).sum())  # a closed lap includes its closing segment
        rows.append({"track": t.name, "points": len(t.racing_line_m), "length_m": float(d),
                     "road_width_m": t.road_width_m, "surface_grip": t.surface_grip, "closed": t.closed})
    if args.json:
        _print(rows)
    else:
        for r in rows:
            print(f"{r['track']:<16} {r['points']:>5} points {r['length_m']:8.1f} m  width {r['road_width_m']:.2f} m"
                  f"  grip {r['surface_grip']:g}  {'closed' if r['closed'] else 'open'}")
    return 0


def _safe_speed_record(problem: SpeedProblem, method: str, explain: bool = False,
                       **opts: object) -> tuple[dict[str, Any], SpeedProfile]:
    dp = solve(problem, "dp", "max")
    result = dp if method == "dp" else solve(problem, method, "max", **opts)
    rec = {**_ident(problem), **result.to_record(), "dp0_mps": result.initial_speed_mps if result.success else None,
           "limiting_index": dp.extras.get("limiting_index"), "braking_distance_m": dp.extras.get("braking_distance_m")}
    rec["dp0_kmh"] = None if rec["dp0_mps"] is None else rec["dp0_mps"] * KMH
    if explain and "certificate" in result.extras:
        rec["certificate"] = result.extras["certificate"]
    return rec, result


def _versus(rec: dict[str, Any], problem: SpeedProblem, result: SpeedProfile, args: argparse.Namespace,
            kind: Kind) -> None:
    """--vs: the other method's answer and the DP's relative gap to it (positive: DP slower)."""
    if args.vs is None:
        return
    other = solve(problem, args.vs, kind)
    rec["vs"] = other.to_record()
    rec["gap_to_optimum"] = relative_gap(result, other, kind)


def _table_safe_speed(args: argparse.Namespace) -> int:
    """safe-speed --table-car: dp[0] of the table DP (the greatest start its passes allow; a proven
    safe speed, its profile meeting every row; the maximum where the steps are monotone, MODEL.md §12)."""
    from .tables.dp import solve_tables

    case = select_table_case(args)
    if args.method != "dp":
        raise ApexError(f"safe-speed --table-car is the table DP's dp[0]; --method {args.method} does not apply")
    t0 = time.perf_counter()
    res = solve_tables(case.car, case.kappa, case.d, case.closed, case.friction)
    v0 = float(res.speed_mps[0])
    rec = {"track": case.track.name, "car": case.car.name, "closed": case.closed, "points": len(case.kappa),
           "method": "dp", "status": res.status, "success": res.status == "solved", "dp0_mps": v0, "dp0_kmh": v0 * KMH,
           "row_excess_rel": res.row_excess, "solve_time_s": time.perf_counter() - t0,
           "message": "the table DP's start speed: safe (its profile meets every §12 row from it); the maximum "
                      "where the steps are monotone in their known end (MODEL.md §12)"}
    if args.json:
        _print(rec)
    else:
        print(f"{case.label}: maximum safe initial speed (table DP) {v0 * KMH:.3f} km/h ({v0:.6f} m/s), "
              f"rows met to {res.row_excess:.1e}")
    return 0 if rec["success"] else 1


def cmd_safe_speed(args: argparse.Namespace) -> int:
    if args.table_car is not None:
        return _table_safe_speed(args)
    _, problem = select_problem(args)
    rec, result = _safe_speed_record(problem, args.method, args.explain, **_method_opts(args))
    _versus(rec, problem, result, args, "max")
    if args.json:
        _print(rec)
    elif result.success:
        print(f"{problem.label}: maximum safe initial speed {rec['dp0_kmh']:.3f} km/h ({rec['dp0_mps']:.6f} m/s)"
              f" [{args.method}: {result.solver_status}, {result.solve_time_s * 1e3:.1f} ms]")
        print(f"  limited by point {rec['limiting_index']}, {rec['braking_distance_m']:.1f} m of braking ahead")
        if args.explain:
            _print_certificate(rec.get("certificate"))
    else:
        print(f"{problem.label}: {args.method} {result.status}: {result.message}")
    return 0 if result.success else 1


def _print_certificate(cert: dict | None) -> None:
    if cert is None:
        print("  (no dual certificate for this method)")
        return
    print(f"  binding lateral/cap rows: {cert['binding_lateral']}; binding braking rows: "
          f"{_ranges(cert['binding_braking'])}")
    print(f"  matches DP limiting corner and braking chain: {cert['matches_dp']}")


def _ranges(idx: list[int]) -> str:
    """[1, 2, 3, 7] -> "1-3, 7"."""
    runs: list[list[int]] = []
    for k in idx:
        if runs and k == runs[-1][1] + 1:
            runs[-1][1] = k
        else:
            runs.append([k, k])
    return ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in runs) or "none"


def _method_opts(args: argparse.Namespace) -> dict:
    return {"warm_start": True} if args.method == "ipopt" and args.warm_start else {}


def cmd_profile(args: argparse.Namespace) -> int:
    if args.table_car is not None:
        case = select_table_case(args)
        rec, speed = _table_profile(case, args.method, args.initial_speed_kmh)
        rec |= {"speed_mps": speed, "friction_map": None if args.friction_map is None else str(args.friction_map)}
        if args.json:
            _print(rec)
        else:
            _print_table_profile(rec, speed, " (certify --table-car proves how far from the optimum)")
        return 0 if rec["success"] else 1
    _, problem = select_problem(args)
    result = solve(problem, args.method, "time", **_method_opts(args))
    rec = {**_ident(problem), **result.to_record(speeds=True), "accel_limited": problem.options.accel_limited,
           "closed": problem.closed, "combined_grip": problem.options.combined_grip,
           "drag_coeff_kg_per_m": problem.options.drag_coeff_kg_per_m,
           "power_kw": None if problem.options.power_w is None else problem.options.power_w / 1e3}
    _versus(rec, problem, result, args, "time")
    if args.json:
        _print(rec)
    elif result.success and result.speed_mps is not None:
        v = result.speed_mps
        print(f"{problem.label} ({args.method}, {'accel-limited' if problem.options.accel_limited else 'braking only'},"
              f" {'closed' if problem.closed else 'open'}): lap time {result.lap_time_s:.6f} s")
        print(f"  speed km/h: start {v[0] * KMH:.2f}  min {v.min() * KMH:.2f}  max {v.max() * KMH:.2f}"
              f"  [{result.message}; {result.solve_time_s * 1e3:.1f} ms]")
        if "gap_to_optimum" in rec:
            gap = rec["gap_to_optimum"]
            print(f"  vs {args.vs}: {rec['vs']['status']}, lap {rec['vs']['lap_time_s']}, DP gap "
                  f"{'-' if gap is None else format(gap, '.3e')}")
    else:
        print(f"{problem.label}: {args.method} {result.status}: {result.message}")
    return 0 if result.success else 1


def cmd_table(args: argparse.Namespace) -> int:
    assets = load_assets(args.assets)
    tracks = [select_track(args, assets)] if (args.track or args.racing_line) else list(assets.tracks)
    rows = []
    for track in tracks:
        problems = build_problems(assets.configurations(), track)
        for problem, res in zip(problems, solve_dp_batch(problems, "max"), strict=True):
            v0 = res.initial_speed_mps
            if not res.success or v0 is None:
                raise SolverError(f"{problem.label}: dp {res.status}: {res.message}")
            rows.append({**_ident(problem), "dp0_mps": v0, "dp0_kmh": v0 * KMH,
                         "limiting_index": res.extras["limiting_index"]})
    if args.json:
        _print(rows)
        return 0
    print(f"{'track':<16} {'car':<24} {'tires':<6} {'spoiler':<7} {'dp0 km/h':>9} {'dp0 m/s':>9} {'j*':>5}")
    for r in rows:
        print(f"{r['track']:<16} {r['car']:<24} {r['tires']:<6} {r['spoiler']:<7} {r['dp0_kmh']:9.3f} "
              f"{r['dp0_mps']:9.4f} {r['limiting_index']:5d}")
    for track in tracks:
        sub = [r for r in rows if r["track"] == track.name]
        lo, hi = min(sub, key=lambda r: r["dp0_kmh"]), max(sub, key=lambda r: r["dp0_kmh"])
        avg = sum(r["dp0_kmh"] for r in sub) / len(sub)
        print(f"{track.name}: min {lo['dp0_kmh']:.3f} km/h ({lo['car']} {lo['tires']}/{lo['spoiler']}), "
              f"max {hi['dp0_kmh']:.3f} km/h ({hi['car']} {hi['tires']}/{hi['spoiler']}), average {avg:.3f} km/h")
    return 0


def cmd_simulate(args: argparse.Namespace) -> int:
    if args.table_car is not None:
        from .tables.simulate import simulate_tables

        case = select_table_case(args)
        result = simulate_tables(case.car, case.track.racing_line_m, case.kappa, case.d, case.closed,
                                 args.speed_kmh / KMH, case.friction)
        label, ident = case.label, {"track": case.track.name, "car": case.car.name}
    else:
        _, problem = select_problem(args)
        result = simulate(problem, args.speed_kmh / KMH)
        label, ident = problem.label, _ident(problem)
    rec: dict[str, Any] = {**ident, "success": result.success, "state": result.state, "failed_index": result.failed_index,
           "total_time_s": result.total_time_s, "dp0_mps": result.dp0_mps, "dp0_kmh": result.dp0_mps * KMH,
           "initial_speed_mps": result.initial_speed_mps, "message": result.message}
    if args.frames:
        rec["frames"] = [f.__dict__ for f in result.frames]
    if args.json:
        _print(rec)
    else:
        total = "unbounded" if not math.isfinite(result.total_time_s) else f"{result.total_time_s:.3f} s"
        print(f"{label} from {args.speed_kmh:g} km/h (dp[0] = {result.dp0_mps * KMH:.3f} km/h): "
              f"{'success' if result.success else result.state.upper()} - {result.message}; total time {total}")
    return 0


def cmd_import_seed(args: argparse.Namespace) -> int:
    check_out_dir(args.out, "--out")
    assets, gui = load_seed_with_gui(args.dir)
    for track in assets.tracks:
        anchors = gui.get(track.name, {}).get("image_anchors", [])
        if anchors:  # the original loader's rule, kept; said so that a misread centerline shows
            print(f"{track.source}/TrackSpec.txt: the two lines beside the surface grip, "
                  f"{' and '.join(f'{x:g} {y:g}' for x, y in anchors)}, read as the GUI's image anchors")
    written = write_project(assets, args.out, gui)
    print(f"wrote {len(assets.cars)} cars ({len(assets.configurations())} configurations) and "
          f"{len(assets.tracks)} tracks: {len(written)} files under {args.out}")
    return 0


def cmd_check_track(args: argparse.Namespace) -> int:
    assets = load_assets(args.assets)
    tracks = [select_track(args, assets)] if (args.track or args.racing_line) else list(assets.tracks)
    rows = [{"track": t.name, "points": len(t.racing_line_m), **band_check(t)} for t in tracks]
    if args.json:
        _print(rows)
    else:
        for r in rows:
            if "message" in r:
                print(f"{r['track']}: {r['message']}")
            elif r["within_band"]:
                print(f"{r['track']}: racing line strays up to {r['max_offset_m']:.3f} m from the centerline; all "
                      f"{r['points']} points inside the band (nearest an edge: point {r['worst_index']}, "
                      f"{-r['max_excess_m']:.3f} m inside the half-width {r['half_width_m']:.3f} m)")
            else:
                print(f"{r['track']}: racing line strays up to {r['max_offset_m']:.3f} m from the centerline; "
                      f"{r['points_outside']} of {r['points']} points outside the band, worst at point "
                      f"{r['worst_index']} by {r['max_excess_m']:.3f} m beyond the half-width {r['half_width_m']:.3f} m")
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    import matplotlib
    matplotlib.use("Agg")
    from .plots import save, static_figure

    check_format(args.out, FIGURE_FORMATS)
    check_out_file(args.out, "--out")
    problem, track = select_problem_and_track(args)
    sim = None if args.speed_kmh is None else simulate(problem, args.speed_kmh / KMH)
    fig = static_figure(problem, track, args.kind, sim)
    print(f"wrote {save(fig, args.out)}")
    return 0


def cmd_animate(args: argparse.Namespace) -> int:
    import matplotlib
    matplotlib.use("Agg")
    from .animation import save_animation

    check_format(args.out, VIDEO_FORMATS)
    check_out_file(args.out, "--out")
    problem, track = select_problem_and_track(args)
    sim = simulate(problem, args.speed_kmh / KMH)
    frames = save_animation(problem, track, sim, args.out, args.fps, args.speedup)
    print(f"wrote {args.out}: {frames} frames at {args.fps} fps, speed-up {args.speedup:g}; {sim.message}")
    return 0


def _table_certify(args: argparse.Namespace) -> int:
    """certify --table-car: the proven bracket of MODEL.md §12 (apexdp_opt.tables.bracket), written
    and re-checked without a solver."""
    case = select_table_case(args)
    if args.kind != "time":
        raise ApexError("certify --table-car proves the lap's bracket (--kind time); P_max is not built for table cars")
    if args.initial_speed_kmh is not None:
        raise ApexError("certify --table-car needs a free start (the proven feasible side lowers the DP's profile)")
    rec, _ = _table_profile(case, "dp", None)
    rec["bracket"], verified = _table_bracket(case, args.out, None)
    if args.json:
        _print(rec)
    else:
        print(f"{case.label} ({len(case.kappa)} points, §12 lap): DP lap {rec['lap_time_s']:.9f} s")
        _print_bracket(rec["bracket"])
    return 0 if verified else 1


def cmd_certify(args: argparse.Namespace) -> int:
    from . import certify

    check_out_file(args.out, "--out")
    if args.table_car is not None:
        return _table_certify(args)
    _, track, problem = select_case(args)
    result = solve(problem, args.method, args.kind)
    cert = result.extras.get("proof")
    if cert is None:
        print(f"{problem.label}: {args.method} gave no dual vector to certify with: {result.status}: {result.message}")
        return 1
    if not cert.verified:  # nothing proven: no file (it could not be re-checked), the reason, exit 1
        print(f"{problem.label}: no certificate written: {cert.failure} ({args.method}: {result.solver_status}, "
              f"{result.status})")
        return 1
    resampling = None if args.resample is None else {"points": args.resample, "source": track.source}
    certify.write(args.out, certify.document(problem, cert, track.surface_grip, _version(), resampling))
    rec = {**_ident(problem), "kind": args.kind, "method": args.method, "n_points": problem.n, **cert.claims(),
           "certificate_file": str(args.out), "message": "", "iterations": result.iterations,
           "solve_time_s": result.solve_time_s, "proof_time_s": cert.extras.get("time_s")}
    label, n, lo, hi, width, status = problem.label, problem.n, cert.lower, cert.upper, cert.width_rel, cert.solver_status
    # the re-check reads the file alone: the solve's arrays (its dual and box, 232 MB at 10^6 points)
    # and the problem are not held through it
    del result, cert, problem, track
    t0 = time.perf_counter()
    verdict = certify.verify(certify.read(args.out), str(args.out))
    rec |= {"verified": verdict.ok, "certified": verdict.ok and rec["certified"], "message": verdict.message,
            "verify_time_s": time.perf_counter() - t0}
    if args.json:
        _print(rec)
    else:
        unit = "s" if args.kind == "time" else "m/s"
        print(f"{label} ({n} points, P_{args.kind}): optimum in [{lo:.10g}, {hi:.10g}] {unit}, "
              f"width {width:.2e}; DP gap in [{rec['dp_gap_lower']:.4e}, {rec['dp_gap_upper']:.4e}]")
        print(f"  dual from {args.method} ({status}); {args.out}: "
              f"{'verified' if verdict.ok else 'NOT verified'} ({verdict.message})")
    return 0 if verdict.ok else 1


def cmd_continuous(args: argparse.Namespace) -> int:
    from .continuous import ContinuousModel, line_optimum

    if args.resample is not None:
        raise ApexError("--resample does not apply: the continuous optimum is taken on the line's own spline")
    _, track, problem = select_case(args)
    o = problem.options
    result = line_optimum(problem.xy_m, problem.closed, ContinuousModel.of(problem.car, o, track.surface_grip),
                          o.start, o.initial_speed_mps, problem.track_name)
    rec = {**_ident(problem), "closed": problem.closed, "n_given_points": problem.n, **result.record()}
    if result.curvature_jumps:
        first = result.curvature_jumps[0]
        sys.stderr.write(f"apexdp: warning: {problem.track_name}: the curvature jumps at point {first['point']} "
                         f"(s = {first['s_m']:.3f} m) and {len(result.curvature_jumps) - 1} more: no bar holds for a "
                         f"spline through these points; give the line as a curvature function\n")
    if args.json:
        _print(rec)
    elif result.status == "solved":
        print(f"{problem.label}: continuous optimum {result.lap_time_s:.10f} s (error {result.lap_time_error_s:.1e} s, "
              f"of it {result.interpolation_error_s:.1e} s from interpolating the points) over {result.length_m:.3f} m "
              f"of the line's spline; {result.message}")
    else:
        print(f"{problem.label}: {result.status}: {result.message}")
    return 0 if result.status == "solved" else 1


def cmd_line(args: argparse.Namespace) -> int:
    from .line.files import write_line
    from .line.api import optimise_line

    for path, flag in ((args.out, "--out"), (args.figure, "--figure")):
        if path is not None:
            check_out_file(path, flag)
    if args.figure is not None:
        check_format(args.figure, FIGURE_FORMATS, "--figure")
    assets = load_assets(args.assets) if args.assets else load_assets()
    track = select_track(args, assets)
    car = assets.car(_need(args.car, "--car")).configure(args.tires, args.spoiler)
    result = optimise_line(track, car, args.objective, args.method, args.margin_m, args.spacing_m, lap_model_of(args),
                           max_steps=args.max_steps, route=args.route)
    rec = {"track": track.name, "car": car.label, "margin_m": args.margin_m, "spacing_m": args.spacing_m,
           "lap_model": lap_model_of(args).record(), **result.record()}
    if result.points_m is not None and args.out is not None:
        write_line(args.out, result, rec)
        rec["line_file"] = str(args.out)
    if result.points_m is not None and args.figure is not None:
        from .plots import line_figure, save

        lines: dict[str, tuple[np.ndarray, np.ndarray | None]] = {
            args.objective: (result.points_m, None if result.lap is None else result.lap.speed_mps)}
        if track.centerline_m is not None:
            lines["centerline"] = (track.centerline_m, None)
        if args.objective != "database":
            lines["database"] = (track.racing_line_m, None)
        save(line_figure(track, lines, track.closed), args.figure)
        rec["figure"] = str(args.figure)
    if args.json:
        _print(rec)
    elif result.lap is not None:
        lap = result.lap
        print(f"{car.label} on {track.name}: {args.objective} line ({result.status}: {result.message}), "
              f"lap in [{lap.lower_s:.9g}, {lap.upper_s:.9g}] s ({'certified' if lap.certified else 'NOT certified'}, "
              f"{len(lap.points_m)} points), DP {lap.dp_lap_s:.9g} s; band excess {result.band_excess_m * 1e3:.1f} mm "
              f"({'inside' if result.band_excess_m <= 0 else 'OUTSIDE'}); {result.solve_time_s:.2f} s")
    else:
        print(f"{car.label} on {track.name}: {args.objective} line: {result.status}: {result.message}")
    return 0 if result.success and result.band_excess_m <= 0 else 1


def _table_profile(case: TableCase, method: str, initial_speed_kmh: float | None) -> tuple[dict[str, Any], np.ndarray]:
    """The table car's lap (MODEL.md §12) by the DP or IPOPT: (its record, its speeds [m/s])."""
    from .tables.dp import solve_tables

    t0 = time.perf_counter()
    if method == "ipopt":
        if initial_speed_kmh is not None:
            raise ApexError("--initial-speed-kmh applies to --method dp only (the table NLP has a free start)")
        from .tables.nlp import solve_tables_nlp

        got = solve_tables_nlp(case.car, case.kappa, case.d, case.closed, case.friction)
        status, message = got.status, f"IPOPT {got.ipopt_status} in {got.iterations} iterations (a local optimum)"
        speed, lap, excess = got.speed_mps, got.lap_time_s, got.row_excess
    elif method == "dp":
        res = solve_tables(case.car, case.kappa, case.d, case.closed, case.friction,
                           "exactly" if initial_speed_kmh is not None else "free",
                           None if initial_speed_kmh is None else initial_speed_kmh / KMH)
        status, message = res.status, res.message
        speed, lap, excess = res.speed_mps, res.lap_time_s, res.row_excess
    else:
        raise ApexError(f"a table car is solved by --method dp or ipopt (MODEL.md §12), not {method}; "
                        "`certify --table-car` proves its bracket")
    car = case.car
    rec = {"track": case.track.name, "car": car.name, "closed": case.closed, "points": len(case.kappa),
           "exponent": car.exponent, "mass_kg": car.mass_kg, "drag_coeff_kg_per_m": car.drag_kg_per_m,
           "v_max_mps": car.v_max_mps, "surface_grip": case.track.surface_grip, "method": method, "status": status,
           "success": status == "solved", "message": message, "lap_time_s": lap, "row_excess_rel": excess,
           "speed_min_mps": float(speed.min()), "speed_max_mps": float(speed.max()),
           "solve_time_s": time.perf_counter() - t0}
    return rec, speed


def _table_bracket(case: TableCase, out: Path, nlp_speed: np.ndarray | None) -> tuple[dict[str, Any], bool]:
    """Prove the table car's bracket (MODEL.md §12), write it to `out` and re-check the file without
    a solver: (the bracket's record, verified)."""
    from .tables import relax
    from .tables.bracket import prove_bracket

    line = relax.Line(np.abs(case.kappa), case.d, case.friction, case.closed)
    br = prove_bracket(case.car, line, others=None if nlp_speed is None else {"ipopt": nlp_speed})
    relax.write(out, br.document | {"package_version": _version(), "track_name": case.track.name})
    t1 = time.perf_counter()
    verdict = relax.verify(relax.read(out), str(out))
    return {"file": str(out), **br.record(), "verified": verdict.ok, "message": verdict.message,
            "verify_time_s": time.perf_counter() - t1}, verdict.ok


def _print_bracket(b: dict[str, Any]) -> None:
    print(f"  proven: {b['lap_time_lower_s']:.9f} s <= T* <= {b['lap_time_upper_s']:.9f} s (width "
          f"{b['width_rel']:.2e}, upper side from {b['upper_source']}); the DP's gap in [{b['dp_gap_lower']:.2e}, "
          f"{b['dp_gap_upper']:.2e}]; {b['file']}: {'verified' if b['verified'] else 'NOT verified'} ({b['message']})")


def _print_table_profile(rec: dict[str, Any], speed: np.ndarray, note: str) -> None:
    if rec["status"] != "solved":
        print(f"{rec['track']} / {rec['car']}: {rec['method']} {rec['status']}: {rec['message']}")
        return
    print(f"{rec['track']} ({rec['points']} points), table car {rec['car']}: {rec['method']} lap {rec['lap_time_s']:.6f} s, "
          f"speeds {speed.min() * KMH:.1f}-{speed.max() * KMH:.1f} km/h, rows met to {rec['row_excess_rel']:.1e} "
          f"(relative); {'a heuristic' if rec['method'] == 'dp' else 'a local optimum'} on §12's rows{note}")


def cmd_tables(args: argparse.Namespace) -> int:
    from .tables.car import TableCar

    car = TableCar.of_files(args.ggv, args.ax_machines, args.mass_kg, args.drag_coeff, args.v_max_kmh / KMH,
                            args.ggv_exponent, name=str(args.ggv))
    case = table_case(car, args)
    if args.bracket is not None:
        check_out_file(args.bracket, "--bracket")
        if args.initial_speed_kmh is not None:
            raise ApexError("--bracket needs a free start (the proven feasible side lowers the DP's profile)")
    rec, speed = _table_profile(case, args.method, args.initial_speed_kmh)
    rec |= {"ggv": str(args.ggv), "ax_machines": None if args.ax_machines is None else str(args.ax_machines),
            "friction_map": None if args.friction_map is None else str(args.friction_map)}
    verified = True
    if args.bracket is not None:
        nlp = speed if args.method == "ipopt" and rec["status"] in ("solved", "inaccurate") else None
        rec["bracket"], verified = _table_bracket(case, args.bracket, nlp)
    if args.json:
        _print(rec)
    else:
        _print_table_profile(rec, speed, "" if args.bracket is not None else
                             " (--bracket FILE proves how far from the optimum)")
        if args.bracket is not None:
            _print_bracket(rec["bracket"])
    return 0 if rec["status"] == "solved" and verified else 1


def cmd_verify(args: argparse.Namespace) -> int:
    from . import certify
    from .tables import relax

    t0 = time.perf_counter()
    if relax.is_bracket(args.file):
        verdict: Any = relax.verify(relax.read(args.file), str(args.file))
    else:
        verdict = certify.verify(certify.read(args.file), str(args.file))
    rec = {"certificate_file": str(args.file), "verified": verdict.ok, "message": verdict.message,
           "proven_lower": verdict.lower, "proven_upper": verdict.upper, "verify_time_s": time.perf_counter() - t0}
    if args.json:
        _print(rec)
    else:
        print(f"{args.file}: {'verified' if verdict.ok else 'REJECTED'}: {verdict.message}")
    return 0 if verdict.ok else 1


def _version() -> str:
    try:
        return metadata.version("apexdp-opt")
    except metadata.PackageNotFoundError:
        return "unknown"


def cmd_view(args: argparse.Namespace) -> int:
    from .viewer import run_viewer

    run_viewer(load_assets(args.assets), args.car, args.track, args.speed_kmh, args.speedup)
    return 0


def _no_car(p: argparse.ArgumentParser) -> None:
    selection_args(p, car=False)


def build_parser() -> argparse.ArgumentParser:
    """The `apexdp` parser: one subcommand per cmd_* function."""
    parser = Parser(prog="apexdp", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)

    def command(name: str, func: Callable[[argparse.Namespace], int], help: str,
                *groups: Callable[[argparse.ArgumentParser], None]) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help)
        for add in groups:
            add(p)
        p.set_defaults(func=func)
        return p

    p = command("cars", cmd_cars, "list car families and options")
    p.add_argument("--assets", type=Path)
    p.add_argument("--json", action="store_true")
    command("tracks", cmd_tracks, "list tracks", _no_car)
    p = command("safe-speed", cmd_safe_speed, "maximum safe initial speed dp[0]", selection_args, problem_args,
                table_car_args)
    p.add_argument("--explain", action="store_true", help="clarabel: binding constraints from the duals")
    command("profile", cmd_profile, "minimum-time speed profile", selection_args, problem_args, table_car_args)
    p = command("certify", cmd_certify, "prove an interval around the optimum (MODEL.md §8) and write a certificate",
                selection_args, physics_args, table_car_args)
    p.add_argument("--kind", choices=("time", "max"), default="time", help="P_time (lap time) or P_max (initial speed)")
    p.add_argument("--method", choices=CONVEX_METHODS, default="clarabel-direct",
                   help="the solve whose dual vector gives the bound")
    p.add_argument("--out", type=Path, required=True,
                   help="certificate file: .json, .json.gz (gzip) or .npz (binary, for large problems)")
    command("continuous", cmd_continuous, "the continuous optimum of the line's spline (MODEL.md §10)",
            selection_args, physics_args)
    p = command("line", cmd_line, "the racing line inside the road band (MODEL.md §11), its lap certified", selection_args)
    add_line_args(p)
    p = command("tables", cmd_tables, "the DP for a car given as tables (MODEL.md §12: g-g-v, machines, friction)",
                _no_car)
    add_table_args(p)
    p.add_argument("--resample", type=positive_int, metavar="N", help="resample the racing line to N points")
    p.add_argument("--method", choices=("dp", "ipopt"), default="dp",
                   help="the DP (default) or IPOPT on the same rows from the DP's profile")
    p.add_argument("--bracket", type=Path, metavar="FILE",
                   help="prove T_lower <= T* <= T_upper (MODEL.md §12) and write the certificate (.json or .json.gz; "
                        "`apexdp verify FILE` re-checks it); with --method ipopt its profile joins the upper side")
    p = command("verify", cmd_verify, "re-check a certificate file without any solver")
    p.add_argument("file", type=Path)
    p.add_argument("--json", action="store_true")
    command("table", cmd_table, "dp[0] for every configuration x track", _no_car)
    p = command("simulate", cmd_simulate, "forward simulation from an initial speed", selection_args, table_car_args)
    p.add_argument("--speed-kmh", type=number(0.0), required=True)
    p.add_argument("--frames", action="store_true", help="include every frame in --json output")
    p = command("import-seed", cmd_import_seed, "convert an original ApexDP folder to the project format")
    p.add_argument("dir", type=Path)
    p.add_argument("--out", type=Path, required=True)
    command("check-track", cmd_check_track, "how far the racing line strays from the centerline band", _no_car)
    p = command("plot", cmd_plot, "static figures: track map, speed along distance, lateral grip", selection_args)
    p.add_argument("--speed-kmh", type=number(0.0), help="also simulate from this initial speed")
    p.add_argument("--kind", choices=("all", "map", "speed", "lateral"), default="all")
    p.add_argument("--out", type=Path, required=True, help="output file; format by extension (" + ", ".join(FIGURE_FORMATS) + ")")
    p = command("animate", cmd_animate, "animate the forward simulation (GIF, or MP4 with ffmpeg)", selection_args)
    p.add_argument("--speed-kmh", type=number(0.0), required=True)
    p.add_argument("--out", type=Path, required=True, help="video file; format by extension (" + ", ".join(VIDEO_FORMATS) + ")")
    p.add_argument("--fps", type=positive_int, default=20, help="frames per second (integer)")
    p.add_argument("--speedup", type=number(0.0, 1e4, low_open=True), default=1.0,
                   help="simulated seconds per real second")
    p = command("view", cmd_view, "interactive viewer window (needs a display)")
    p.add_argument("--assets", type=Path)
    p.add_argument("--car")
    p.add_argument("--track")
    p.add_argument("--speed-kmh", type=number(0.0))
    p.add_argument("--speedup", type=number(0.0, 1e4, low_open=True), default=1.0)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command; bad input prints one line and returns 2, never a traceback."""
    args = build_parser().parse_args(argv)
    return run_guarded("apexdp", lambda: args.func(args))


if __name__ == "__main__":
    raise SystemExit(main())
