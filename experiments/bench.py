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

from apexdp_opt import SpeedOptions, build_problem, load_assets, solve
from apexdp_opt.assets import load_tumftm
from apexdp_opt.dp import (backward_loop_linear_sq, backward_loop_sq, backward_sq, extension_steps,
                           forward_loop_linear_sq, forward_loop_sq, forward_sq, greatest_profile_sq, solve_dp_batch)
from apexdp_opt.model import build_problems, resampled

DEFAULT_RACETRACKS = Path(__file__).resolve().parent.parent.parent / "shared" / "racetracks"


def _timed(fn):
    t0 = time.perf_counter()
    value = fn()
    return value, time.perf_counter() - t0


def _best(fn, repeat: int = 5) -> tuple[object, float]:
    """(value, min wall time of `repeat` calls): the machine is noisy, the minimum is the cost."""
    best, value = float("inf"), None
    for _ in range(repeat):
        value, t = _timed(fn)
        best = min(best, t)
    return value, best


def _dp_row(method: str, problem_name: str, n: int, seconds: float, **extra) -> dict:
    return {"group": "dp", "method": method, "problem": problem_name, "status": "solved", "build_s": 0.0,
            "solve_s": seconds, "total_s": seconds, "iterations": None, "ns_per_point": 1e9 * seconds / n, **extra}


def bench_dp(track, config, n: int) -> list[dict]:
    """Compiled kernels against the reference loops (loops only where they finish in seconds)."""
    rows = []
    tr = resampled(track, n)
    for closed in (False, True):
        p = build_problem(config, tr, SpeedOptions(accel_limited=True, closed=closed))
        u, c, a = p.upper_bound_sq(), p.braking_rhs_m2ps2, p.accel_rhs_m2ps2
        kern, t_kern = _best(lambda u=u, c=c, a=a, closed=closed: forward_sq(backward_sq(u, c, closed), a, closed))
        label = "closed" if closed else "open"
        extra = {}
        if n <= 100_000:
            loop, t_loop = _timed(lambda u=u, c=c, a=a, closed=closed:
                                  forward_loop_linear_sq(backward_loop_linear_sq(u, c, closed), a, closed))
            extra = {"speedup_vs_loop": t_loop / t_kern, "max_rel_diff_vs_loop": float(np.max(np.abs(kern - loop) / loop))}
        rows.append(_dp_row("dp-kernel", f"linear-{label}", n, t_kern, **extra))
    p = build_problem(config, tr, config.lap_options(drag_coeff_kg_per_m=0.4, power_w=300e3, combined_grip=True))
    ext, t_ext = _best(lambda: greatest_profile_sq(p))
    extra = {}
    if n <= 10_000:
        brake, drive = extension_steps(p)
        loop, t_loop = _timed(lambda: forward_loop_sq(backward_loop_sq(p.upper_bound_sq(), brake, True), drive, True))
        extra = {"speedup_vs_loop": t_loop / t_ext, "max_rel_diff_vs_loop": float(np.max(np.abs(ext - loop) / loop))}
    rows.append(_dp_row("dp-kernel", "lap-§7-closed", n, t_ext, **extra))
    configs = load_assets().configurations()
    _, t_batch = _best(lambda: solve_dp_batch(build_problems(configs, tr, SpeedOptions(accel_limited=True)), "time"), 3)
    rows.append(_dp_row(f"dp-batch x{len(configs)}", "linear-closed", n * len(configs), t_batch,
                        batch_total_s=t_batch))
    return rows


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
    if "dp" in groups:
        rows += bench_dp(track, config, n)
    lap = config.lap_options(drag_coeff_kg_per_m=0.4, power_w=300e3, combined_grip=True)
    for name, options in (("max", SpeedOptions()), ("time-accel", SpeedOptions(accel_limited=True)), ("lap", lap)):
        if not ({"convex", "nlp"} & groups):
            break
        problem = build_problem(config, tr, options)
        kind = "max" if name == "max" else "time"
        ref = solve(problem, "clarabel-direct" if name == "lap" else "dp", kind)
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
    head = (f"{'n':>9} {'method':<18} {'problem':<14} {'status':<16} {'build s':>9} {'solve s':>9} {'total s':>9} "
            f"{'iter':>5} {'ns/pt':>8} {'rel diff':>9}  ratio")
    print(head)
    for r in rows:
        ratio = next((f"{k.replace('speedup_vs_', 'x vs ')}={v:.2f}" for k, v in r.items() if k.startswith("speedup")), "")
        diff = r.get("max_rel_diff_vs_dp", r.get("max_rel_diff_vs_loop"))
        it = r["iterations"] if r["iterations"] is not None else "-"
        ns = format(r["ns_per_point"], ".2f") if "ns_per_point" in r else "-"
        print(f"{r['n']:>9} {r['method']:<18} {r['problem']:<14} {r.get('solver_status', r['status']):<16} "
              f"{r['build_s']:9.4f} {r['solve_s']:9.4f} {r['total_s']:9.4f} {it:>5} {ns:>8} "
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
    # first calls load (or, on a fresh clone, compile) the numba kernels: reported, not hidden
    small = build_problem(config, resampled(track, 200), config.lap_options(drag_coeff_kg_per_m=0.4, power_w=300e3,
                                                                            combined_grip=True))
    _, t_first = _timed(lambda: (greatest_profile_sq(small), solve(small, "dp", "time"),
                                 solve_dp_batch(build_problems([config, config], resampled(track, 200)))))
    print(f"first DP calls (numba cache load or compile): {t_first:.2f} s")
    rows = [{"group": "dp", "method": "first-call", "problem": "compile/load", "status": "solved", "build_s": 0.0,
             "solve_s": t_first, "total_s": t_first, "iterations": None, "n": 200}]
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
