"""Study: how the DP heuristic's lap-time gap to the certified §7 optimum shrinks with refinement.

    python experiments/gap.py --racetracks ../shared/racetracks                # every circuit, x1 x2 x4 x8
    python experiments/gap.py --racetracks ../shared/racetracks --track Monza --factors 1,2

Each circuit's racing line, native and resampled to 2x, 4x, 8x its points (periodic spline), is
solved by the DP and by direct Clarabel (Porsche 911 GT3 Slick/RS, combined grip, drag, power).
Only certified optima count; the rest are listed with their status. Writes gap.json, a log-log
figure of gap against mean spacing with the fitted order, and prints a table.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from apexdp_opt import build_problem, load_assets, solve
from apexdp_opt.assets import load_tumftm, tumftm_names
from apexdp_opt.model import resampled
from apexdp_opt.report import check_out_dir, gap_record


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--racetracks", type=Path, required=True)
    p.add_argument("--track", action="append", default=[])
    p.add_argument("--factors", default="1,2,4,8", help="resampling factors of the native point count")
    p.add_argument("--drag-coeff", type=float, default=0.4)
    p.add_argument("--power-kw", type=float, default=300.0)
    p.add_argument("--out", type=Path, default=Path("results/gap"))
    args = p.parse_args(argv)
    check_out_dir(args.out)
    family = load_assets().car("Porsche 911 GT3")
    config = family.configure("Slick", family.spoiler_options[-1])
    options = config.lap_options(drag_coeff_kg_per_m=args.drag_coeff, power_w=args.power_kw * 1e3, combined_grip=True)
    names = args.track or tumftm_names(args.racetracks)
    rows = []
    print(f"{'circuit':<14} {'x':>2} {'points':>6} {'spacing m':>9} {'optimum s':>11} {'DP s':>11} {'gap':>9}  status")
    for name in names:
        base = load_tumftm(args.racetracks, name)
        for factor in (int(f) for f in args.factors.split(",")):
            track = base if factor == 1 else resampled(base, factor * len(base.racing_line_m))
            problem = build_problem(config, track, options)
            opt, dp = solve(problem, "clarabel-direct", "time"), solve(problem, "dp", "time")
            row = {"circuit": name, "factor": factor, "points": problem.n,
                   "mean_spacing_m": float(np.mean(problem.segment_length_m)), "status": opt.status,
                   "certified": opt.certified, "optimum_s": opt.lap_time_s, "dp_s": dp.lap_time_s,
                   "message": opt.message}
            if opt.success and opt.certified and dp.success:
                row.update(gap_record(problem, dp, opt, 1e-6))
            rows.append(row)
            gap = row.get("gap_to_optimum")
            print(f"{name:<14} {factor:>2} {problem.n:>6} {row['mean_spacing_m']:9.3f} "
                  f"{opt.lap_time_s if opt.lap_time_s else float('nan'):11.5f} {dp.lap_time_s:11.5f} "
                  f"{'-' if gap is None else format(gap, '9.2e'):>9}  {opt.solver_status}"
                  f"{'' if opt.certified else ' (not certified)'}")
            sys.stdout.flush()
    ok = [r for r in rows if r.get("gap_to_optimum") is not None and r["gap_to_optimum"] > 0]
    fit = None
    if len(ok) >= 2:
        slope, intercept = np.polyfit(np.log([r["mean_spacing_m"] for r in ok]), np.log([r["gap_to_optimum"] for r in ok]), 1)
        fit = {"order": float(slope), "intercept": float(intercept), "points": len(ok)}
        print(f"fitted order: gap ~ spacing^{slope:.2f} over {len(ok)} certified cases")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "gap.json").write_text(json.dumps({"config": config.label, "options": repr(options), "fit": fit,
                                                   "rows": rows}, indent=2, allow_nan=False, default=str))
    if ok:
        import matplotlib
        matplotlib.use("Agg")
        from matplotlib.figure import Figure

        fig = Figure(figsize=(7, 5), layout="constrained")
        ax = fig.subplots()
        for name in dict.fromkeys(r["circuit"] for r in ok):
            sub = [r for r in ok if r["circuit"] == name]
            ax.loglog([r["mean_spacing_m"] for r in sub], [r["gap_to_optimum"] for r in sub], "o-", lw=0.8, ms=3,
                      label=name if len(names) <= 10 else None)
        if fit:
            s = np.array([min(r["mean_spacing_m"] for r in ok), max(r["mean_spacing_m"] for r in ok)])
            ax.loglog(s, np.exp(fit["intercept"]) * s ** fit["order"], "k--", label=f"fit: order {fit['order']:.2f}")
        ax.set_xlabel("mean spacing [m]")
        ax.set_ylabel("DP lap-time gap to the certified optimum")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
        fig.savefig(args.out / "gap_vs_spacing.png", dpi=110)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
