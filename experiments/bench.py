"""Benchmark: build and solve times of every method at growing n, measured side by side.

    python experiments/bench.py                         # n = 10^3, 10^4, 10^5 on Monza (closed lap)
    python experiments/bench.py --sizes 1000,10000 --out results/bench.json

A real circuit (TUMFTM Monza from ../shared/racetracks, or --track/--racetracks) is resampled to
each n with a smooth spline. Rows: DP (loop reference vs vectorised), CVXPY+Clarabel vs direct
Clarabel (P_max and P_time with acceleration limits), IPOPT cold vs warm start. Ratios are taken
within one run, each pair timed back to back. Not a test: prints a table and writes JSON.
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from apexdp_opt import SpeedOptions, build_problem, load_assets, solve  # noqa: E402
from apexdp_opt.assets import load_tumftm  # noqa: E402
from apexdp_opt.model import resampled  # noqa: E402
from apexdp_opt.dp import backward_loop_linear_sq, backward_sq, forward_loop_linear_sq, forward_sq  # noqa: E402

DEFAULT_RACETRACKS = Path(__file__).resolve().parent.parent.parent / "shared" / "racetracks"


def _timed(fn):
    t0 = time.perf_counter()
    value = fn()
    return value, time.perf_counter() - t0


def bench_dp(problem) -> list[dict]:
    u, c, a = problem.upper_bound_sq(), problem.braking_rhs_m2ps2, problem.accel_rhs_m2ps2
    loop, t_loop = _timed(lambda: forward_loop_linear_sq(backward_loop_linear_sq(u, c, True), a, True))
    vec, t_vec = _timed(lambda: forward_sq(backward_sq(u, c, True), a, True))
    rel = float(np.max(np.abs(vec - loop) / loop))
    return [{"group": "dp", "method": "dp-loop", "problem": "time-accel", "status": "solved", "build_s": 0.0,
             "solve_s": t_loop, "total_s": t_loop, "iterations": None},
            {"group": "dp", "method": "dp-vectorised", "problem": "time-accel", "status": "solved", "build_s": 0.0,
             "solve_s": t_vec, "total_s": t_vec, "iterations": None, "speedup_vs_loop": t_loop / t_vec,
             "max_rel_diff_vs_loop": rel}]


def _row(group: str, method: str, problem_name: str, res, ref_speed: np.ndarray | None, **extra) -> dict:
    row = {"group": group, "method": method, "problem": problem_name, "status": res.status,
           "solver_status": res.solver_status, "build_s": res.build_time_s, "solve_s": res.solve_time_s,
           "total_s": res.build_time_s + res.solve_time_s, "iterations": res.iterations, **extra}
    if res.success and ref_speed is not None:
        k = 1 if problem_name == "max" else len(ref_speed)
        row["max_rel_diff_vs_dp"] = float(np.max(np.abs(res.speed_mps[:k] - ref_speed[:k]) / ref_speed[:k]))
    return row


def bench_size(track, config, n: int, groups: set[str]) -> list[dict]:
    tr = resampled(track, n)
    rows = []
    for name, accel in (("max", False), ("time-accel", True)):
        problem = build_problem(config, tr, SpeedOptions(accel_limited=accel))
        kind = "max" if name == "max" else "time"
        ref = solve(problem, "dp", kind)
        if "dp" in groups and name == "time-accel":
            rows += bench_dp(problem)
        if "convex" in groups:
            # back to back, so the ratio sees the same machine load
            cvx = solve(problem, "clarabel", kind)
            direct = solve(problem, "clarabel-direct", kind)
            rows.append(_row("convex", "clarabel (cvxpy)", name, cvx, ref.speed_mps))
            rows.append(_row("convex", "clarabel-direct", name, direct, ref.speed_mps,
                             speedup_vs_cvxpy=(cvx.build_time_s + cvx.solve_time_s)
                             / (direct.build_time_s + direct.solve_time_s)))
        if "nlp" in groups:
            cold = solve(problem, "ipopt", kind)
            warm = solve(problem, "ipopt", kind, warm_start=True)
            rows.append(_row("nlp", "ipopt cold", name, cold, ref.speed_mps))
            rows.append(_row("nlp", "ipopt warm", name, warm, ref.speed_mps,
                             speedup_vs_cold=(cold.build_time_s + cold.solve_time_s)
                             / (warm.build_time_s + warm.solve_time_s)))
    for r in rows:
        r["n"] = n
    return rows


def print_table(rows: list[dict]) -> None:
    head = f"{'n':>7} {'method':<18} {'problem':<11} {'status':<16} {'build s':>9} {'solve s':>9} {'total s':>9} {'iter':>5} {'rel diff':>9}  ratio"
    print(head)
    for r in rows:
        ratio = next((f"{k.replace('speedup_vs_', 'x vs ')}={v:.2f}" for k, v in r.items() if k.startswith("speedup")), "")
        diff = r.get("max_rel_diff_vs_dp", r.get("max_rel_diff_vs_loop"))
        print(f"{r['n']:>7} {r['method']:<18} {r['problem']:<11} {r.get('solver_status', r['status']):<16} "
              f"{r['build_s']:9.3f} {r['solve_s']:9.3f} {r['total_s']:9.3f} {r['iterations'] if r['iterations'] is not None else '-':>5} "
              f"{'-' if diff is None else format(diff, '.1e'):>9}  {ratio}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sizes", default="1000,10000,100000")
    p.add_argument("--racetracks", type=Path, default=DEFAULT_RACETRACKS)
    p.add_argument("--track", default="Monza")
    p.add_argument("--car", default="Porsche 911 GT3")
    p.add_argument("--groups", default="dp,convex,nlp", help="subset of dp,convex,nlp")
    p.add_argument("--out", type=Path, default=Path("results/bench.json"))
    args = p.parse_args(argv)
    sizes = [int(s) for s in args.sizes.split(",")]
    groups = set(args.groups.split(","))
    assets = load_assets()
    config = assets.car(args.car).configure("Slick", assets.car(args.car).spoiler_options[-1])
    track = load_tumftm(args.racetracks, args.track) if args.racetracks.is_dir() else assets.tracks[0]
    rows = []
    for n in sizes:
        new = bench_size(track, config, n, groups)
        print_table(new)
        sys.stdout.flush()
        rows += new
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"track": track.name, "closed": track.closed, "config": config.label,
                                    "platform": platform.platform(), "python": platform.python_version(),
                                    "rows": rows}, indent=2))
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
