"""Cross-validation report: DP against Clarabel (CVXPY and direct) and IPOPT on every case.

    python experiments/compare.py                 # every built-in configuration x track
    python experiments/compare.py --racetracks ../shared/racetracks --track Monza --json

For each case (car configuration x track) and problem (max: P_max; time: P_time braking only;
time-accel: P_time with acceleration limits; lap: the MODEL.md §7 lap-time problem, acceleration
limits + combined grip + drag + power) every method solves the same SpeedProblem. On max, time
and time-accel every answer is compared with the DP's (exact there). On lap the reference is the
certified convex optimum: Clarabel (both paths) and IPOPT must agree with it, the DP must not be
faster than it (that would be an infeasible DP), and the DP's gap to it is reported per case.
Writes summary.json, cases.csv, report.md and PNG figures to
--out (default results/compare-<UTC timestamp>/). Exit status: 0 when every case agrees within
tolerance, 1 when any disagrees or a solver fails (named in the report), 2 on bad input.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from datetime import datetime, UTC
from importlib import metadata
from pathlib import Path
from collections.abc import Sequence

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from apexdp_opt import ApexError, SpeedOptions, Track, build_problem, load_assets, solve
from apexdp_opt.cli import number
from apexdp_opt.assets import load_tumftm, tumftm_names
from apexdp_opt.model import resampled
from apexdp_opt.model import CarConfig, json_safe

from apexdp_opt.methods import METHODS
from apexdp_opt.model import KMH_PER_MPS as KMH
from apexdp_opt.report import agreement, check_out_dir, gap_record

PROBLEMS = {"max": ("max", False), "time": ("time", False), "time-accel": ("time", True), "lap": ("time", True)}
DEFAULT_PROBLEMS = ["max", "time", "time-accel"]  # lap: --problems lap (IPOPT on combined grip takes seconds)
# the lap problem's defaults: k_d = ½ rho c_x A for rho 1.2 kg/m³, c_x 0.33, A 2.0 m²; a 300 kW engine
LAP_DRAG_KG_PER_M = 0.4
LAP_POWER_KW = 300.0
# The per-point profile tolerance is this many times the method's tolerance on v0 / lap time
# (the test suites use 1e-5 and 1e-4 per point for Clarabel and IPOPT).
POINT_TOL_FACTOR = 10.0
SCHEMA_VERSION = 1


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:
        sys.stderr.write(f"compare.py: error: {message}\n")
        raise SystemExit(2)


def _csv_list(valid: Sequence[str]):
    def parse(text: str) -> list[str]:
        items = [t.strip() for t in text.split(",") if t.strip()]
        bad = [t for t in items if t not in valid]
        if bad or not items:
            raise argparse.ArgumentTypeError(f"unknown {bad or text!r}; valid: {','.join(valid)}")
        return items
    return parse


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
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
    p.add_argument("--jobs", type=int, default=1, help="cases in parallel processes")
    p.add_argument("--out", type=Path, help="report folder; default results/compare-<UTC timestamp>")
    p.add_argument("--json", action="store_true", help="print summary.json to stdout instead of the tables")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    args = p.parse_args(argv)
    if "dp" not in args.methods:
        args.methods = ["dp"] + args.methods  # the reference every method is compared with
    if args.resample is not None and args.resample < 3:
        p.error("--resample needs N >= 3")
    if args.jobs < 1:
        p.error("--jobs needs N >= 1")
    args.argv = list(sys.argv[1:] if argv is None else argv)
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


def tolerance(method: str, args_tol: dict[str, float]) -> float:
    return 0.0 if method == "dp" else args_tol["ipopt" if method == "ipopt" else "clarabel"]


def options_for(name: str, config: CarConfig, lap: dict[str, float]) -> SpeedOptions:
    """The SpeedOptions of one compare problem."""
    if name == "lap":
        return config.lap_options(drag_coeff_kg_per_m=lap["drag"], power_w=lap["power_w"], combined_grip=True)
    return SpeedOptions(accel_limited=PROBLEMS[name][1])


def run_case(config: CarConfig, track: Track, methods: list[str], problems: list[str],
             tols: dict[str, float], lap: dict[str, float] | None = None) -> dict:
    """Every method on every problem of one case; speeds kept for the figures."""
    lap = lap or {"drag": LAP_DRAG_KG_PER_M, "power_w": LAP_POWER_KW * 1e3}
    record = {"car": config.car, "tires": config.tires, "spoiler": config.spoiler, "track": track.name,
              "closed": track.closed, "n_points": len(track.racing_line_m), "results": {}, "speeds": {}}
    safe = solve(build_problem(config, track), "dp", "max")
    record["dp0_mps"], record["limiting_index"] = safe.initial_speed_mps, safe.extras["limiting_index"]
    for name in problems:
        kind = PROBLEMS[name][0]
        problem = build_problem(config, track, options_for(name, config, lap))
        results = {method: solve(problem, method, kind) for method in methods}
        if name == "lap":
            # the certified convex optimum is the reference; the DP is a heuristic there
            ref_name = next((m for m in ("clarabel-direct", "clarabel") if m in results), None)
            ref = results.get(ref_name) if ref_name else None
        else:
            ref = results["dp"]
        for method, res in results.items():
            row = {"method": method, "problem": name, "status": res.status, "solver_status": res.solver_status,
                   "message": res.message, "iterations": res.iterations, "build_time_s": res.build_time_s,
                   "solve_time_s": res.solve_time_s, "v0_mps": res.initial_speed_mps,
                   "lap_time_s": res.lap_time_s if kind == "time" else None,
                   "relaxation_slack": res.relaxation_slack, "certified": res.certified}
            if name == "lap" and (ref is None or not ref.success or not ref.certified):
                row["within_tol"], row["reason"] = False, ("no certified convex optimum to compare with: "
                                                           + ("no convex method run" if ref is None else ref.message))
            elif name == "lap" and method == "dp":
                row.update(gap_record(problem, res, ref, tols["clarabel"]))
            elif method != "dp" or name == "lap":
                row.update(agreement(res, ref, kind, tolerance(method, tols), POINT_TOL_FACTOR))
            else:
                row["within_tol"], row["reason"] = res.success, "" if res.success else f"{res.status}: {res.message}"
            if res.success and kind == "time":
                record["speeds"].setdefault(name, {})[method] = res.speed_mps.tolist()
            record["results"][f"{name}/{method}"] = row
    return record


def _versions() -> dict[str, str]:
    out = {}
    for pkg in ("apexdp-opt", "numpy", "scipy", "cvxpy", "clarabel", "casadi", "matplotlib"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def summarise(records: list[dict], args: argparse.Namespace, tols: dict[str, float], elapsed: float) -> dict:
    worst, within = {}, {}
    failures = []
    for rec in records:
        for key, row in rec["results"].items():
            if row["method"] == "dp" and row["problem"] != "lap":
                continue
            value = row.get("max_point_rel_diff", row.get("rel_diff"))
            w = worst.setdefault(key.replace("/", " / "), {"rel_diff": 0.0, "case": None}) if row["method"] != "dp" else {}
            if w and value is not None and value >= w["rel_diff"]:
                w.update(rel_diff=value, case=_case_name(rec), v0_rel_diff=row.get("rel_diff"),
                         lap_rel_diff=row.get("lap_rel_diff"))
            c = within.setdefault(key.replace("/", " / "), [0, 0])
            c[0] += bool(row["within_tol"])
            c[1] += 1
            if not row["within_tol"]:
                failures.append({"case": _case_name(rec), "problem": row["problem"], "method": row["method"],
                                 "reason": row["reason"]})
    per_track = {}
    for name in dict.fromkeys(r["track"] for r in records):
        sub = [r for r in records if r["track"] == name and r["dp0_mps"] is not None]
        if sub:
            lo, hi = min(sub, key=lambda r: r["dp0_mps"]), max(sub, key=lambda r: r["dp0_mps"])
            per_track[name] = {"min_kmh": lo["dp0_mps"] * KMH, "min_config": _config_name(lo),
                               "max_kmh": hi["dp0_mps"] * KMH, "max_config": _config_name(hi),
                               "mean_kmh": float(np.mean([r["dp0_mps"] for r in sub])) * KMH, "cases": len(sub)}
    return {
        "schema_version": SCHEMA_VERSION,
        "generated_utc": datetime.now(UTC).isoformat(timespec="seconds"),
        "command": " ".join(["experiments/compare.py"] + args.argv),
        "argv": args.argv,
        "lap_model": {"drag_coeff_kg_per_m": args.drag_coeff, "power_kw": args.power_kw, "combined_grip": True,
                      "accel_limited": True} if "lap" in args.problems else None,
        "dp_gap": dp_gap_summary(records),
        "tolerances": {"clarabel": tols["clarabel"], "ipopt": tols["ipopt"], "point_factor": POINT_TOL_FACTOR},
        "methods": args.methods, "problems": args.problems, "resample": args.resample,
        "versions": _versions(),
        "platform": {"python": platform.python_version(), "system": platform.platform(),
                     "machine": platform.machine()},
        "n_cases": len(records),
        "worst": worst,
        "within_tolerance": {k: {"ok": v[0], "total": v[1]} for k, v in within.items()},
        "dp0_per_track": per_track,
        "failures": failures,
        "total_time_s": elapsed,
        "exit_status": 1 if failures else 0,
        "cases": [{k: v for k, v in r.items() if k != "speeds"} for r in records],
    }


def dp_gap_summary(records: list[dict]) -> dict | None:
    """The DP heuristic's lap-time gap to the certified optimum over the lap cases."""
    rows = [(r, r["results"]["lap/dp"]) for r in records if "lap/dp" in r["results"]]
    rows = [(r, row) for r, row in rows if row.get("gap_to_optimum") is not None]
    if not rows:
        return None
    gaps = np.array([row["gap_to_optimum"] for _, row in rows])
    worst_rec, worst = max(rows, key=lambda x: x[1]["gap_to_optimum"])
    return {"cases": len(rows), "worst": float(gaps.max()), "median": float(np.median(gaps)),
            "worst_case": _case_name(worst_rec), "worst_deficit_mps": worst["max_deficit_mps"],
            "worst_deficit_index": worst["max_deficit_index"],
            "worst_deficit_distance_m": worst["max_deficit_distance_m"],
            "per_case": [{"case": _case_name(r), "gap": row["gap_to_optimum"], "max_deficit_mps": row["max_deficit_mps"],
                          "max_deficit_index": row["max_deficit_index"],
                          "max_deficit_distance_m": row["max_deficit_distance_m"]} for r, row in rows]}


def _config_name(rec: dict) -> str:
    return f"{rec['car']} {rec['tires']}/{rec['spoiler']}"


def _case_name(rec: dict) -> str:
    return f"{_config_name(rec)} on {rec['track']}"


def _fmt(v: float | None, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def case_table(summary: dict, markdown: bool = False) -> list[str]:
    methods = [m for m in summary["methods"] if m != "dp"]
    head = ["configuration", "track", "dp[0] km/h"]
    for m in methods:
        head += [f"{m} v0 km/h", "abs m/s", "rel", "status", "ms"]
    lines = []
    for rec in summary["cases"]:
        if "max/dp" not in rec["results"]:
            continue
        dp = rec["results"]["max/dp"]
        cells = [_config_name(rec), rec["track"], _fmt(dp["v0_mps"] and dp["v0_mps"] * KMH, ".3f")]
        for m in methods:
            r = rec["results"][f"max/{m}"]
            cells += [_fmt(r["v0_mps"] and r["v0_mps"] * KMH, ".3f"), _fmt(r.get("abs_diff_mps"), ".1e"),
                      _fmt(r.get("rel_diff"), ".1e"), r["solver_status"], f"{1e3 * (r['build_time_s'] + r['solve_time_s']):.0f}"]
        lines.append(cells)
    if markdown:
        return ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)] + ["| " + " | ".join(c) + " |" for c in lines]
    widths = [max(len(str(x)) for x in col) for col in zip(head, *lines, strict=True)] if lines else [len(h) for h in head]
    return ["  ".join(str(x).ljust(w) for x, w in zip(row, widths, strict=True)) for row in [head] + lines]


def summary_lines(summary: dict) -> list[str]:
    out = [f"{summary['n_cases']} cases, methods {','.join(summary['methods'])}, problems {','.join(summary['problems'])};"
           f" tolerances clarabel {summary['tolerances']['clarabel']:g}, ipopt {summary['tolerances']['ipopt']:g}"
           f" (per point x{summary['tolerances']['point_factor']:g})"]
    out.append("worst relative disagreement with the reference (DP; on lap the certified optimum) "
               "(v0 for max, worst point for time):")
    for key, w in summary["worst"].items():
        ok = summary["within_tolerance"][key]
        out.append(f"  {key:<28} {w['rel_diff']:.2e}  ({w['case']})  within tolerance: {ok['ok']}/{ok['total']}")
    for track, t in summary["dp0_per_track"].items():
        out.append(f"dp[0] on {track}: min {t['min_kmh']:.3f} km/h ({t['min_config']}), max {t['max_kmh']:.3f} km/h "
                   f"({t['max_config']}), mean {t['mean_kmh']:.3f} km/h over {t['cases']} configurations")
    gap = summary.get("dp_gap")
    if gap:
        out.append(f"lap problem (§7, {summary['lap_model']}): DP gap to the certified optimum over {gap['cases']} "
                   f"cases: worst {gap['worst']:.3e} ({gap['worst_case']}, largest deficit {gap['worst_deficit_mps']:.3f} "
                   f"m/s at point {gap['worst_deficit_index']}, {gap['worst_deficit_distance_m']:.0f} m), median "
                   f"{gap['median']:.3e}")
    for f in summary["failures"]:
        out.append(f"DISAGREES: {f['case']} [{f['problem']}/{f['method']}]: {f['reason']}")
    out.append(f"total time {summary['total_time_s']:.1f} s; exit status {summary['exit_status']}")
    return out


def write_csv(path: Path, summary: dict) -> None:
    fields = ["car", "tires", "spoiler", "track", "closed", "n_points", "problem", "method", "status", "solver_status",
              "v0_mps", "abs_diff_mps", "rel_diff", "lap_time_s", "lap_rel_diff", "max_point_rel_diff", "iterations",
              "build_time_s", "solve_time_s", "within_tol", "reason"]
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields, extrasaction="ignore")
        w.writeheader()
        for rec in summary["cases"]:
            for row in rec["results"].values():
                w.writerow({**{k: rec[k] for k in fields[:6]}, **row})


def make_figures(out: Path, records: list[dict], configs: list[CarConfig], tracks: list[Track],
                 problems: list[str], lap: dict[str, float] | None = None) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    from apexdp_opt.plots import plot_differences, plot_speeds, plot_track_map, save

    paths = []
    shown = next((p for p in ("time-accel", "time") if p in problems), None)
    for track in tracks:
        rec = next(r for r in records if r["track"] == track.name)
        config = next(c for c in configs if (c.car, c.tires, c.spoiler) == (rec["car"], rec["tires"], rec["spoiler"]))
        problem = build_problem(config, track, SpeedOptions(accel_limited=shown == "time-accel"))
        slug = track.name.lower().replace(" ", "-")
        dp_speed = solve(problem, "dp", "time").speed_mps
        if shown is not None and rec["speeds"].get(shown):
            speeds = {m: np.array(v) for m, v in rec["speeds"][shown].items()}
            fig = Figure(figsize=(10, 6.5))
            top, bottom = fig.subplots(2, 1, sharex=True, height_ratios=[3, 2])
            plot_speeds(top, problem, {m.upper() if m == "dp" else m: v for m, v in speeds.items()})
            top.set_title(f"{_config_name(rec)} on {track.name}: P_time {shown}")
            plot_differences(bottom, problem, speeds["dp"], {m: v for m, v in speeds.items() if m != "dp"})
            paths.append(save(fig, out / f"speed_{slug}.png"))
        lap_speeds = rec["speeds"].get("lap", {})
        ref = next((m for m in ("clarabel-direct", "clarabel") if m in lap_speeds), None)
        if lap is not None and "dp" in lap_speeds and ref is not None:
            lap_problem = build_problem(config, track, options_for("lap", config, lap))
            s_m, opt, dpv = lap_problem.distance_m, np.array(lap_speeds[ref]) * KMH, np.array(lap_speeds["dp"]) * KMH
            fig = Figure(figsize=(10, 5), layout="constrained")
            ax = fig.subplots()
            ax.plot(s_m, opt, lw=1.2, label=f"certified optimum ({ref})")
            ax.plot(s_m, dpv, lw=1.0, ls="--", label="DP forward-backward")
            ax.fill_between(s_m, dpv, opt, where=opt > dpv, color="tab:red", alpha=0.35, label="DP deficit")
            ax.set_xlabel("distance [m]")
            ax.set_ylabel("speed [km/h]")
            ax.set_title(f"{_config_name(rec)} on {track.name}: lap problem (§7), DP gap "
                         f"{rec['results']['lap/dp'].get('gap_to_optimum', float('nan')):.2e}")
            ax.legend(fontsize=8)
            ax.grid(alpha=0.3)
            paths.append(save(fig, out / f"lap_gap_{slug}.png"))
        fig = Figure(figsize=(8, 7))
        ax = fig.subplots()
        lc = plot_track_map(ax, problem, track, dp_speed, limiting_index=rec.get("limiting_index"))
        fig.colorbar(lc, ax=ax, label="DP speed [km/h]")
        ax.set_title(f"{_config_name(rec)} on {track.name}")
        paths.append(save(fig, out / f"map_{slug}.png"))
    fig = Figure(figsize=(6.5, 6))
    ax = fig.subplots()
    for method, marker in (("clarabel", "o"), ("clarabel-direct", "s"), ("ipopt", "x")):
        pairs = [(r["results"]["max/dp"]["v0_mps"], r["results"][f"max/{method}"]["v0_mps"]) for r in records
                 if f"max/{method}" in r["results"] and r["results"][f"max/{method}"]["v0_mps"] is not None]
        if pairs:
            x, y = np.array(pairs).T * KMH
            ax.plot(x, y, marker, mfc="none", label=method)
    if ax.lines:
        lim = [min(ln.get_xdata().min() for ln in ax.lines) * 0.97, max(ln.get_xdata().max() for ln in ax.lines) * 1.03]
        ax.plot(lim, lim, color="0.5", lw=0.8, label="y = x")
        ax.set_xlabel("DP dp[0] [km/h]")
        ax.set_ylabel("solver v0 [km/h]")
        ax.legend()
        ax.grid(alpha=0.3)
        ax.set_title("maximum safe initial speed: DP vs solvers")
        paths.append(save(fig, out / "dp0_vs_solver.png"))
    return paths


def write_markdown(path: Path, summary: dict, figures: list[Path]) -> None:
    lines = ["# apexdp-opt cross-validation report", "",
             f"Generated {summary['generated_utc']} by `{summary['command']}` on {summary['platform']['system']}"
             f" (Python {summary['platform']['python']}).", "",
             "Versions: " + ", ".join(f"{k} {v}" for k, v in summary["versions"].items()), "",
             "## Summary", "", "```"] + summary_lines(summary) + ["```", "",
             "## Maximum safe initial speed per case (P_max)", ""] + case_table(summary, markdown=True) + [""]
    lines += ["## Minimum-time profiles (P_time)", "", "| configuration | track | problem | DP lap s | "
              + " | ".join(f"{m} worst point rel / lap rel" for m in summary["methods"] if m != "dp") + " |",
              "|---|---|---|---|" + "---|" * (len(summary["methods"]) - 1)]
    for rec in summary["cases"]:
        for prob in ("time", "time-accel", "lap"):
            if f"{prob}/dp" not in rec["results"]:
                continue
            cells = [_config_name(rec), rec["track"], prob, _fmt(rec["results"][f"{prob}/dp"]["lap_time_s"], ".4f")]
            for m in summary["methods"]:
                if m != "dp":
                    r = rec["results"][f"{prob}/{m}"]
                    cells.append(f"{_fmt(r.get('max_point_rel_diff'), '.1e')} / {_fmt(r.get('lap_rel_diff'), '.1e')}"
                                 + ("" if r["within_tol"] else f" **{r['status']}**"))
            lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "## Figures", ""] + [f"![{p.stem}]({p.name})" for p in figures] + [""]
    path.write_text("\n".join(lines), encoding="utf-8")


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    t0 = time.perf_counter()
    out = args.out or Path("results") / f"compare-{datetime.now(UTC).strftime('%Y%m%dT%H%M%SZ')}"
    try:
        check_out_dir(out)
        configs, tracks = select_cases(args)
    except ApexError as exc:
        sys.stderr.write(f"compare.py: error: {exc}\n")
        return 2
    lap = {"drag": args.drag_coeff, "power_w": args.power_kw * 1e3}
    from tqdm import tqdm

    tols = {"clarabel": args.tol_clarabel, "ipopt": args.tol_ipopt}
    cases = [(c, t) for t in tracks for c in configs]
    bar = tqdm(total=len(cases), file=sys.stderr, disable=args.quiet or not sys.stderr.isatty(), unit="case")
    if args.jobs == 1:
        records = []
        for c, t in cases:
            records.append(run_case(c, t, args.methods, args.problems, tols, lap))
            bar.update()
    else:
        with ProcessPoolExecutor(max_workers=args.jobs) as pool:
            futures = [pool.submit(run_case, c, t, args.methods, args.problems, tols, lap) for c, t in cases]
            records = []
            for f in futures:
                records.append(f.result())
                bar.update()
    bar.close()
    out.mkdir(parents=True, exist_ok=True)
    figures = make_figures(out, records, configs, tracks, args.problems, lap)
    summary = summarise(records, args, tols, time.perf_counter() - t0)
    summary["figures"] = [p.name for p in figures]
    summary = json_safe(summary)
    (out / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False), encoding="utf-8")
    write_csv(out / "cases.csv", summary)
    write_markdown(out / "report.md", summary, figures)
    try:
        _print_report(summary, out, args.json)
    except BrokenPipeError:  # e.g. `compare.py --json | head`: the report files are written; stop quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return summary["exit_status"]


def _print_report(summary: dict, out: Path, as_json: bool) -> None:
    if as_json:
        print(json.dumps(summary, indent=2, allow_nan=False))
    else:
        print("\n".join(case_table(summary)))
        print()
        print("\n".join(summary_lines(summary)))
        print(f"report: {out}/report.md")


if __name__ == "__main__":
    raise SystemExit(main())
