"""Study: drag, power limits and combined grip (MODEL.md §7). DP (forward-backward with the same
§7 rows) against IPOPT cold and warm; differences reported, not asserted. For the certified
optimum and the DP gap use `compare.py --problems lap`.

    python experiments/extensions.py                      # seed tracks, open and closed
    python experiments/extensions.py --racetracks ../shared/racetracks --track Monza
    python experiments/extensions.py --racetracks ../shared/racetracks --track Monza --resample 4000
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from apexdp_opt import SpeedOptions, build_problem, load_assets, solve
from apexdp_opt.assets import load_tumftm
from apexdp_opt.model import resampled

# ½ rho c_x A for a road car (rho 1.2 kg/m³, c_x 0.33, A 2.0 m²) and two power levels
MODELS = {"plain": {}, "drag": {"drag_coeff_kg_per_m": 0.4},
          "drag+300kW": {"drag_coeff_kg_per_m": 0.4, "power_w": 300e3},
          "drag+60kW": {"drag_coeff_kg_per_m": 0.4, "power_w": 60e3},
          "ellipse": {"combined_grip": True},
          "ellipse+drag+300kW": {"combined_grip": True, "drag_coeff_kg_per_m": 0.4, "power_w": 300e3}}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--racetracks", type=Path)
    p.add_argument("--track", action="append", default=[])
    p.add_argument("--car", default="Porsche 911 GT3")
    p.add_argument("--resample", type=int, metavar="N", help="resample every line to N points (spline)")
    p.add_argument("--out", type=Path, default=Path("results/extensions.json"))
    args = p.parse_args(argv)
    assets = load_assets()
    config = assets.car(args.car).configure("Slick", assets.car(args.car).spoiler_options[-1])
    tracks = [(t, closed) for t in assets.tracks for closed in (None, True)]
    if args.racetracks:
        tracks = [(load_tumftm(args.racetracks, name), None) for name in args.track or ["Monza"]]
    if args.resample:
        tracks = [(resampled(t, args.resample, t.closed or bool(c)), c) for t, c in tracks]
    rows = []
    print(f"{config.label}, P_time with acceleration limits")
    print(f"{'track':<16} {'lap':<6} {'model':<18} {'DP lap s':>9} {'cold lap s':>10} {'cold rel':>9} {'warm lap s':>10}"
          f" {'warm rel':>9} {'max |dv| m/s':>12}  statuses")
    for track, closed in tracks:
        for name, ext in MODELS.items():
            problem = build_problem(config, track, SpeedOptions(accel_limited=True, closed=closed, **ext))
            dp = solve(problem, "dp", "time")
            cold, warm = solve(problem, "ipopt", "time"), solve(problem, "ipopt", "time", warm_start=True)
            row = {"track": track.name, "closed": problem.closed, "model": name, "dp_lap_s": dp.lap_time_s,
                   "cold_lap_s": cold.lap_time_s, "warm_lap_s": warm.lap_time_s, "cold_status": cold.solver_status,
                   "warm_status": warm.solver_status}
            for key, res in (("cold", cold), ("warm", warm)):
                row[f"{key}_rel"] = None if not res.success else (res.lap_time_s - dp.lap_time_s) / dp.lap_time_s
            row["max_abs_dv_warm_mps"] = None if not warm.success else float(np.max(np.abs(warm.speed_mps - dp.speed_mps)))
            rows.append(row)
            f = lambda v, s: "-" if v is None else format(v, s)
            print(f"{track.name:<16} {'closed' if problem.closed else 'open':<6} {name:<18} {dp.lap_time_s:9.4f} "
                  f"{f(cold.lap_time_s, '10.4f')} {f(row['cold_rel'], '9.1e')} {f(warm.lap_time_s, '10.4f')} "
                  f"{f(row['warm_rel'], '9.1e')} {f(row['max_abs_dv_warm_mps'], '12.1e')}  "
                  f"{cold.solver_status}/{warm.solver_status}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"config": config.label, "rows": rows}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
