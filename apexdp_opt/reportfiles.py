"""The cross-validation report files of experiments/compare.py, all derived from the case
records (cases.jsonl): the printed tables, cases.csv, report.md and the figures."""
from __future__ import annotations

import csv
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .crossval import CONVEX_REFERENCES, config_name, options_for
from .dp import solve_dp
from .model import KMH_PER_MPS as KMH
from .model import CarConfig, LapModel, SpeedOptions, Track, build_problem
from .outfiles import replacing, write_text


def fmt(v: float | None, spec: str) -> str:
    """`v` formatted by `spec`, or "-" when there is no value."""
    return "-" if v is None else format(v, spec)


def print_table(records: list[dict[str, Any]], header: str, line: Callable[[dict[str, Any]], str]) -> None:
    """A study's printed table: the header, then one line per case record (`line`), a failed
    case's line naming its error."""
    print(header)
    for r in records:
        print(f"{r['case_key']:<17} case failed: {r['error']}" if r["error"] is not None else line(r))


def _kmh(v_mps: float | None) -> float | None:
    return None if v_mps is None else v_mps * KMH


def case_table(summary: dict[str, Any], markdown: bool = False) -> list[str]:
    """P_max per case: dp[0] and every method's v0 with its differences, status and time."""
    methods = [m for m in summary["methods"] if m != "dp"]
    head = ["configuration", "track", "dp[0] km/h"]
    for m in methods:
        head += [f"{m} v0 km/h", "abs m/s", "rel", "status", "ms"]
    lines = []
    for rec in summary["cases"]:
        if rec["error"] is not None or "max/dp" not in rec["results"]:
            continue
        dp = rec["results"]["max/dp"]
        cells = [config_name(rec), rec["track"], fmt(_kmh(dp["initial_speed_mps"]), ".3f")]
        for m in methods:
            r = rec["results"][f"max/{m}"]
            cells += [fmt(_kmh(r["initial_speed_mps"]), ".3f"), fmt(r.get("abs_diff_mps"), ".1e"),
                      fmt(r.get("rel_diff"), ".1e"), r["solver_status"],
                      f"{1e3 * (r['build_time_s'] + r['solve_time_s']):.0f}"]
        lines.append(cells)
    return text_table(head, lines, markdown)


def text_table(head: list[str], lines: list[list[str]], markdown: bool) -> list[str]:
    if markdown:
        return ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)] + ["| " + " | ".join(c) + " |" for c in lines]
    widths = [max(len(str(x)) for x in col) for col in zip(head, *lines, strict=True)] if lines else [len(h) for h in head]
    return ["  ".join(str(x).ljust(w) for x, w in zip(row, widths, strict=True)) for row in [head, *lines]]


def lap_table(summary: dict[str, Any], markdown: bool = False) -> list[str]:
    """The lap problem (§7) per case: the proven interval of the optimum (MODEL.md §8) and the
    method whose certificate proves it, the DP's lap and proven gap, and every other method's lap
    time with its relative distance to the interval (0 inside; negative below it)."""
    others = [m for m in summary["methods"] if m != "dp"]
    head = ["configuration", "track", "points", "optimum s [lower, upper]", "width", "proven by", "DP lap s",
            "DP gap [lower, upper]", *(f"{m} lap s (to interval)" for m in others)]
    lines = []
    for rec in summary["cases"]:
        results = rec.get("results", {})
        if rec["error"] is not None or "lap/dp" not in results:
            continue
        ref = next((m for m in others if results[f"lap/{m}"].get("reference")), None)
        cells = [config_name(rec), rec["track"], str(rec["n_points"])]
        if ref is None:
            cells += ["not proven", "-", "-"]
        else:
            r = results[f"lap/{ref}"]
            cells += [f"[{fmt(r.get('lap_time_lower_s'), '.9f')}, {fmt(r.get('lap_time_upper_s'), '.9f')}]",
                      fmt(r.get("width_rel"), ".1e"), f"{ref} ({r['solver_status']})"]
        dp = results["lap/dp"]
        cells += [fmt(dp["lap_time_s"], ".6f"), f"[{fmt(dp.get('dp_gap_lower'), '.3e')}, {fmt(dp.get('dp_gap_upper'), '.3e')}]"]
        for m in others:
            r = results[f"lap/{m}"]
            cells.append("proves it" if m == ref else f"{fmt(r.get('lap_time_s'), '.6f')} "
                         f"({fmt(r.get('to_interval_rel'), '+.1e')}" + ("" if r["within_tol"] else f", {r['status']}") + ")")
        lines.append(cells)
    return text_table(head, lines, markdown)


def summary_lines(summary: dict[str, Any]) -> list[str]:
    """The printed summary: worst disagreements, dp[0] per track, the DP gap, every failure."""
    out = [f"{summary['n_cases']} of {summary['planned_cases']} cases, methods {','.join(summary['methods'])}, "
           f"problems {','.join(summary['problems'])}; tolerances clarabel {summary['tolerances']['clarabel']:g}, "
           f"ipopt {summary['tolerances']['ipopt']:g} (per point x{summary['tolerances']['point_factor']:g})"]
    sweep = summary["sweep"]
    if sweep["resumed"] or sweep["retried"] or sweep["torn_line"]:
        out.append(f"resumed {sweep['resumed']} cases from cases.jsonl"
                   + (f"; torn line {sweep['torn_line']} rerun" if sweep["torn_line"] else "")
                   + (f"; retried after a worker died: {', '.join(sweep['retried'])}" if sweep["retried"] else ""))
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
                   f"{gap['median']:.3e}; proven: every gap in [{fmt(gap.get('proven_lower_min'), '.3e')}, "
                   f"{fmt(gap.get('proven_upper_max'), '.3e')}], widest interval {fmt(gap.get('proven_width_max'), '.1e')}")
    for f in summary["failures"]:
        where = f" [{f['problem']}/{f['method']}]" if f["problem"] else ""
        out.append(f"DISAGREES: {f['case']}{where}: {f['reason']}")
    if not summary["complete"]:
        out.append(f"INCOMPLETE: {summary['n_cases']} of {summary['planned_cases']} cases"
                   + (" (interrupted; --resume completes the run)" if sweep["interrupted"] else ""))
    out.append(f"total time {summary['total_time_s']:.1f} s; exit status {summary['exit_status']}")
    return out


CSV_FIELDS = ["car", "tires", "spoiler", "track", "closed", "n_points", "problem", "method", "status", "solver_status",
              "initial_speed_mps", "abs_diff_mps", "rel_diff", "lap_time_s", "lap_rel_diff", "max_point_rel_diff",
              "lap_time_lower_s", "lap_time_upper_s", "initial_speed_lower_mps", "initial_speed_upper_mps", "width_rel",
              "dp_gap_lower", "dp_gap_upper", "gap_to_optimum", "relaxation_slack", "certified", "iterations",
              "build_time_s", "solve_time_s", "within_tol", "reason"]


def write_csv(path: Path, summary: dict[str, Any]) -> None:
    """cases.csv: one row per case, problem and method (a failed case: one row with its error)."""
    with replacing(path) as tmp, tmp.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=CSV_FIELDS, extrasaction="ignore")
        w.writeheader()
        for rec in summary["cases"]:
            ident = {k: rec.get(k) for k in CSV_FIELDS[:6]}
            if rec["error"] is not None:
                w.writerow({**ident, "status": "failed", "within_tol": False, "reason": rec["error"]})
            for row in rec.get("results", {}).values():
                w.writerow({**ident, **row})


def write_markdown(path: Path, summary: dict[str, Any], figures: list[Path]) -> None:
    """report.md: the summary, then a section per problem that was run (the P_max table, the P_time
    agreement per case, the lap problem's proven intervals, the table cars' brackets), and the figures."""
    from .tables.crossval import PROBLEM, tables_table

    lines = ["# apexdp-opt cross-validation report", "",
             f"Generated {summary['generated_utc']} by `{summary['command']}` on {summary['platform']['system']}"
             f" (Python {summary['platform']['python']}).", "",
             "Versions: " + ", ".join(f"{k} {v}" for k, v in summary["versions"].items()), "",
             "## Summary", "", "```", *summary_lines(summary), "```", ""]
    if "max" in summary["problems"]:
        lines += ["## Maximum safe initial speed per case (P_max)", "", *case_table(summary, markdown=True), ""]
    others = [m for m in summary["methods"] if m != "dp"]
    timed = [p for p in ("time", "time-accel") if p in summary["problems"]]
    if timed:
        lines += ["## Minimum-time profiles (P_time)", "", "| configuration | track | problem | DP lap s | "
                  + " | ".join(f"{m} worst point rel / lap rel" for m in others) + " |",
                  "|---|---|---|---|" + "---|" * len(others)]
    for rec in summary["cases"]:
        for prob in timed:
            if rec["error"] is not None or f"{prob}/dp" not in rec["results"]:
                continue
            cells = [config_name(rec), rec["track"], prob, fmt(rec["results"][f"{prob}/dp"]["lap_time_s"], ".4f")]
            for m in others:
                r = rec["results"][f"{prob}/{m}"]
                cells.append(f"{fmt(r.get('max_point_rel_diff'), '.1e')} / {fmt(r.get('lap_rel_diff'), '.1e')}"
                             + ("" if r["within_tol"] else f" **{r['status']}**"))
            lines.append("| " + " | ".join(cells) + " |")
    if "lap" in summary["problems"]:
        lines += ["", "## Lap problem (§7): proven intervals (MODEL.md §8)", "",
                  "The optimum's interval is proven by the first certified convex method (a certificate verified "
                  "without the solver, width <= 1e-7); the DP's gap interval follows from it, and every other "
                  "method's lap time is placed against it.", "", *lap_table(summary, markdown=True)]
    if PROBLEM in summary["problems"]:
        lines += ["", "## Cars as tables (§12): proven brackets", "",
                  "The optimum of §12's discrete rows lies in the bracket, proven by an outer convex relaxation "
                  "(lower) and a profile meeting the exact rows in interval arithmetic (upper), re-checked without "
                  "a solver; the DP's gap follows from it, and IPOPT's lap is placed against it.", "",
                  *tables_table(summary, markdown=True)]
    lines += ["", "## Figures", "", *[f"![{p.stem}]({p.name})" for p in figures], ""]
    write_text(path, "\n".join(lines))


def make_figures(out: Path, records: list[dict[str, Any]], configs: Sequence[CarConfig], tracks: Sequence[Track],
                 problems: list[str], lap: LapModel) -> list[Path]:
    """Per track, from the case that kept its speeds: the P_time profiles and their differences,
    the lap problem's DP deficit, the map; over all cases: dp[0] against each solver's v0."""
    from matplotlib.figure import Figure

    from .plots import METHOD_COLOURS, envelope_indices, plot_differences, plot_speeds, plot_track_map, save

    paths = []
    shown = next((p for p in ("time-accel", "time") if p in problems), None)
    for track in tracks:
        rec = next((r for r in records if r["track"] == track.name and "speeds" in r and r["error"] is None), None)
        if rec is None:
            continue
        config = next(c for c in configs if (c.car, c.tires, c.spoiler) == (rec["car"], rec["tires"], rec["spoiler"]))
        problem = build_problem(config, track, SpeedOptions(accel_limited=shown == "time-accel"))
        slug = track.name.lower().replace(" ", "-")
        if shown is not None and rec["speeds"].get(shown):
            speeds = {m: np.array(v) for m, v in rec["speeds"][shown].items()}
            fig = Figure(figsize=(10, 6.5))
            top, bottom = fig.subplots(2, 1, sharex=True, height_ratios=[3, 2])
            plot_speeds(top, problem, {m.upper() if m == "dp" else m: v for m, v in speeds.items()})
            top.set_title(f"{config_name(rec)} on {track.name}: P_time {shown}")
            plot_differences(bottom, problem, speeds["dp"], {m: v for m, v in speeds.items() if m != "dp"})
            paths.append(save(fig, out / f"speed_{slug}.png"))
        lap_speeds = rec["speeds"].get("lap", {})
        ref = next((m for m in CONVEX_REFERENCES if m in lap_speeds), None)
        if "dp" in lap_speeds and ref is not None:
            lap_problem = build_problem(config, track, options_for("lap", config, lap))
            s_m, opt, dpv = lap_problem.distance_m, np.array(lap_speeds[ref]) * KMH, np.array(lap_speeds["dp"]) * KMH
            fig = Figure(figsize=(10, 5), layout="constrained")
            ax = fig.subplots()
            keep = envelope_indices([opt, dpv, opt - dpv])
            s_m, opt, dpv = s_m[keep], opt[keep], dpv[keep]
            ax.plot(s_m, opt, lw=1.2, label=f"certified optimum ({ref})", color=METHOD_COLOURS[ref])
            ax.plot(s_m, dpv, lw=1.0, ls="--", label="DP forward-backward", color=METHOD_COLOURS["dp"])
            ax.fill_between(s_m, dpv, opt, where=opt > dpv, color="0.4", alpha=0.35, label="DP deficit")
            ax.set_xlabel("distance [m]")
            ax.set_ylabel("speed [km/h]")
            gap = rec["results"]["lap/dp"].get("gap_to_optimum")
            ax.set_title(f"{config_name(rec)} on {track.name}: lap problem (§7), DP gap {fmt(gap, '.2e')}")
            ax.legend(fontsize=8)
            ax.grid(alpha=0.3)
            paths.append(save(fig, out / f"lap_gap_{slug}.png"))
        dp_speed = solve_dp(problem, "time").speed_mps
        if dp_speed is not None:
            fig = Figure(figsize=(8, 7))
            ax = fig.subplots()
            lc = plot_track_map(ax, problem, track, dp_speed, limiting_index=rec.get("limiting_index"))
            fig.colorbar(lc, ax=ax, label="DP speed [km/h]")
            ax.set_title(f"{config_name(rec)} on {track.name}")
            paths.append(save(fig, out / f"map_{slug}.png"))
    fig = Figure(figsize=(6.5, 6))
    ax = fig.subplots()
    for method, marker in (("clarabel", "o"), ("clarabel-direct", "s"), ("ipopt", "x"), ("structured", "^")):
        pairs = [(r["results"]["max/dp"]["initial_speed_mps"], r["results"][f"max/{method}"]["initial_speed_mps"])
                 for r in records if r["error"] is None and f"max/{method}" in r["results"]
                 and r["results"][f"max/{method}"]["initial_speed_mps"] is not None]
        if pairs:
            x, y = np.array(pairs).T * KMH
            ax.plot(x, y, marker, mfc="none", label=method, color=METHOD_COLOURS[method])
    if ax.lines:
        lo = min(float(np.min(ln.get_xdata())) for ln in ax.lines) * 0.97
        hi = max(float(np.max(ln.get_xdata())) for ln in ax.lines) * 1.03
        ax.plot([lo, hi], [lo, hi], color="0.5", lw=0.8, label="y = x")
        ax.set_xlabel("DP dp[0] [km/h]")
        ax.set_ylabel("solver v0 [km/h]")
        ax.legend()
        ax.grid(alpha=0.3)
        ax.set_title("maximum safe initial speed: DP vs solvers")
        paths.append(save(fig, out / "dp0_vs_solver.png"))
    return paths
