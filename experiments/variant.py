"""Study: does a §7 variant converge faster than §7 (ellipse at the segment's exit for braking,
entry for driving)? Two variants, each still an exact SOCP:

  mean-ellipse  each segment's ellipse on its mean squared speed and mean curvature:
                ||(share_k, kappa_bar_k b_bar_k / (mu g))|| <= 1 + w b_bar_k, b_bar_k = (b_i + b_j)/2
  both-ends     each ellipse checked at both of the segment's ends (§7's rows plus their mirror)

(§7's power row F_k d_k <= P t_k already holds the power at the segment's mean speed, F_k (v_i +
v_j)/2 <= P where the time cone is tight, so a mean-speed power variant is §7 itself.)

    python experiments/variant.py            # the analytic cases, §7 and both variants side by side
    python experiments/variant.py --racetracks ../shared/racetracks --reference results/limit/limit.json \
        --spacings 1,0.5,0.25 --jobs 2        # the 20 circuits' splines against their continuous optima

Each variant rewrites the rows of the §7 conic build (formulations/conic.py) and is solved by
Clarabel. It is a measurement, not a method of the toolkit: the DP's steps would become implicit in
the unknown end (the share depends on both ends) and the NLP would need its own rows before a
variant could be offered, so no certificate is made here: Clarabel's objective is reported as it
is, with its status. The continuous optima come from experiments/limit.py's limit.json
(`--reference`), or are computed (apexdp_opt.continuous) when it is not given.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import clarabel
import numpy as np
import scipy.sparse as sp
from scipy.integrate import solve_ivp

from apexdp_opt import ApexError, Track, build_problem, load_assets
from apexdp_opt.assets import load_tumftm, match_tumftm, tumftm_names
from apexdp_opt.cliargs import (HOW_FLAGS, Parser, add_car_args, add_lap_args, add_sweep_args, config_of, lap_model_of,
                                parse_sweep_args, run_guarded, sweep_status)
from apexdp_opt.continuous import ContinuousModel, continuous_optimum, spline_curve
from apexdp_opt.formulations.clarabel_direct import clarabel_cones
from apexdp_opt.formulations.common import CLARABEL_SETTINGS
from apexdp_opt.formulations.conic import ConicProblem, build
from apexdp_opt.model import G_MPS2, CarConfig, LapModel, SpeedOptions, SpeedProblem
from apexdp_opt.outfiles import write_text
from apexdp_opt.reportfiles import fmt, print_table
from apexdp_opt.runstore import open_run
from apexdp_opt.sweep import STUDY_WORK, Case, resolve_jobs, run_sweep
from limit import resampled_at, spacings_arg  # experiments/ is on the path of a script run from it
from apexdp_opt.references import lateral_limit_sq, orders, stadium_lap_s, stadium_points


def mean_ellipse(problem: SpeedProblem, conic: ConicProblem) -> sp.csc_matrix:
    """The conic build's A with every ellipse row on the segment's mean b and mean curvature."""
    a = conic.a.tocoo()
    keep = np.ones(a.nnz, dtype=bool)
    rows, cols, vals = [a.row], [a.col], [a.data]
    n = problem.n
    i, j = problem.seg_from, problem.seg_to
    for name in ("brake_ellipse", "drive_ellipse"):
        if name not in conic.blocks:
            continue
        block = conic.blocks[name]
        first = np.arange(block.start, block.stop, 3)
        on_b = (a.row >= block.start) & (a.row < block.stop) & (a.col < n)
        # §7's entries sit on b_at (braking at the exit j, driving at the entry i): -n1 on row 3k (the
        # load N/(m g) = 1 + n1 b) and -y_at on row 3k+2 (Y/(mu m g) = y b, y = kappa sq/(mu g)); the
        # variant spreads each over both ends, y at the mean curvature
        sq = conic.unit_mps ** 2
        load = np.full(len(first), problem.normal_load_slope * sq)
        y_mean = 0.5 * (problem.curvature_per_m[i] + problem.curvature_per_m[j]) * sq / problem.lateral_rhs_mps2
        keep &= ~on_b
        for end in (i, j):
            rows += [first, first + 2]
            cols += [end, end]
            vals += [-0.5 * load, -0.5 * y_mean]
    r, c, v = np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)
    mask = np.concatenate([keep, np.ones(len(r) - a.nnz, dtype=bool)])
    return sp.csc_matrix((v[mask], (r[mask], c[mask])), shape=conic.a.shape)


def both_ends(problem: SpeedProblem, conic: ConicProblem) -> tuple[sp.csc_matrix, np.ndarray, list]:
    """The conic build's rows plus each ellipse row mirrored to the segment's other end (braking
    also at the entry i, driving also at the exit j), appended as second-order cones."""
    a = conic.a.tocoo()
    n, sq = problem.n, conic.unit_mps ** 2
    y = problem.curvature_per_m * sq / problem.lateral_rhs_mps2
    extra, rhs = [], []
    for name, other in (("brake_ellipse", problem.seg_from), ("drive_ellipse", problem.seg_to)):
        if name not in conic.blocks:
            continue
        block = conic.blocks[name]
        inside = (a.row >= block.start) & (a.row < block.stop)
        r, c, v = a.row[inside] - block.start, a.col[inside].copy(), a.data[inside].copy()
        on_b = c < n
        seg = r[on_b] // 3
        c[on_b] = other[seg]
        v[on_b & (r % 3 == 2)] = -y[other[seg[r[on_b] % 3 == 2]]]
        extra.append(sp.coo_matrix((v, (r, c)), shape=(block.stop - block.start, a.shape[1])))
        rhs.append(conic.h[block])
    if not extra:
        return conic.a, conic.h, conic.cones
    rows = sum(e.shape[0] for e in extra)
    return (sp.vstack([conic.a, *extra]).tocsc(), np.concatenate([conic.h, *rhs]),
            conic.cones + [("soc", 3)] * (rows // 3))


VARIANTS = {"§7": lambda problem, conic: (conic.a, conic.h, conic.cones),
            "mean-ellipse": lambda problem, conic: (mean_ellipse(problem, conic), conic.h, conic.cones),
            "both-ends": both_ends}


def lap_time(problem: SpeedProblem, variant: str) -> tuple[float, str]:
    """Clarabel's objective [s] and status for the P_time rows of `variant` (VARIANTS)."""
    conic = build(problem, "time")
    a, h, cones = VARIANTS[variant](problem, conic)
    config = clarabel.DefaultSettings()
    config.verbose = False
    for key, value in CLARABEL_SETTINGS.items():
        setattr(config, key, value)
    size = conic.columns["total"]
    sol = clarabel.DefaultSolver(sp.csc_matrix((size, size)), conic.q, a, h, clarabel_cones(cones), config).solve()
    return float(sol.obj_val), str(sol.status)


def variant_case(config: CarConfig, options: SpeedOptions, track: Track, spacings: list[float],
                 reference_s: float | None) -> dict[str, Any]:
    """One circuit's spline resampled at each spacing, §7 and both variants by Clarabel, each lap's
    relative error against the continuous optimum (computed when reference_s is None) and the
    observed orders."""
    if reference_s is None:
        ref = continuous_optimum(spline_curve(track.racing_line_m, track.closed, track.name),
                                 ContinuousModel.of(config, options, track.surface_grip))
        reference_s = ref.lap_time_s if ref.status == "solved" else math.nan
    rows: list[dict[str, Any]] = []
    for h in spacings:
        problem = build_problem(config, resampled_at(track, h), options)
        for name in VARIANTS:
            t, status = lap_time(problem, name)
            rows.append({"spacing_m": h, "points": problem.n, "variant": name, "lap_s": t, "status": status,
                         "rel_error": (t - reference_s) / reference_s})
    out: dict[str, Any] = {"circuit": track.name, "continuous_lap_s": reference_s, "rows": rows}
    for name in VARIANTS:
        errs = [float(r["rel_error"]) for r in rows if r["variant"] == name]
        ok = all(r["status"] in ("Solved", "AlmostSolved") for r in rows if r["variant"] == name) and all(e != 0 for e in errs)
        out[f"orders[{name}]"] = orders(spacings, errs).tolist() if ok and all(
            (e > 0) == (errs[0] > 0) for e in errs) else None
    return out


def analytic() -> int:
    car = load_assets().car("Porsche 911 GT3").configure("Slick", "RS")
    w = car.downforce_coeff_kg_per_m / (car.mass_kg * G_MPS2)
    cases = []
    straight, radius = 200.0, 200.0 / math.pi
    cases.append(("stadium (exact arcs)", stadium_lap_s(car, straight, radius), [800.0 / n for n in (400, 800, 1600)],
                  lambda h: build_problem(car, Track("stadium", stadium_points(straight, radius, h), closed=True),
                                          car.lap_options(combined_grip=True))))
    r = 50.0
    cases.append(("circle", 2 * math.pi * r / math.sqrt(lateral_limit_sq(car, r)), [2 * math.pi * r / n for n in (100, 200, 400)],
                  lambda h: build_problem(car, Track("circle", r * np.column_stack(
                      [np.cos(np.linspace(0, 2 * np.pi, round(2 * math.pi * r / h), endpoint=False)),
                       np.sin(np.linspace(0, 2 * np.pi, round(2 * math.pi * r / h), endpoint=False))]), closed=True),
                      car.lap_options(combined_grip=True))))
    lap = LapModel()  # its drag and power on a straight
    power, drag, length, v0 = lap.power_w, lap.drag_coeff_kg_per_m, 1500.0, 5.0

    def rhs(_s: float, y: np.ndarray) -> list[float]:
        v = y[0]
        return [(min(car.accel_mps2 * (1 + w * v * v), power / (car.mass_kg * v)) - drag * v * v / car.mass_kg) / v,
                1 / v]

    exact_straight = float(solve_ivp(rhs, (0.0, length), [v0, 0.0], method="DOP853", rtol=1e-12, atol=1e-12).y[1, -1])
    cases.append(("straight, drag and 300 kW", exact_straight, [length / (n - 1) for n in (751, 1501, 3001)],
                  lambda h: build_problem(car, Track("straight", np.column_stack(
                      [np.linspace(0, length, round(length / h) + 1), np.zeros(round(length / h) + 1)])),
                      car.lap_options(combined_grip=True, drag_coeff_kg_per_m=drag, power_w=power,
                                      start="exactly", initial_speed_mps=v0))))
    print(f"{'case':<28} {'h m':>7} " + " ".join(f"{v + ' rel error':>22}" for v in VARIANTS) + "  statuses")
    for name, exact, spacings, make in cases:
        errors: dict[str, list[float]] = {v: [] for v in VARIANTS}
        for h in spacings:
            p = make(h)
            results = {v: lap_time(p, v) for v in VARIANTS}
            for v, (t, _) in results.items():
                errors[v].append((t - exact) / exact)
            print(f"{name:<28} {h:7.3f} " + " ".join(f"{errors[v][-1]:22.3e}" for v in VARIANTS)
                  + "  " + ", ".join(r[1] for r in results.values()))
        print(f"{'':<28} observed orders: " + "; ".join(
            f"{v} {np.round(orders(spacings, errors[v]), 2).tolist()}" for v in VARIANTS))
    sys.stdout.flush()
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    p = Parser(description=__doc__.split("\n\n")[0])
    p.add_argument("--racetracks", type=Path, help="TUMFTM racetrack-database folder (default: the analytic cases)")
    p.add_argument("--track", action="append", default=[], help="circuit name (repeatable; default all)")
    p.add_argument("--reference", type=Path, help="limit.json of experiments/limit.py: the continuous optima")
    p.add_argument("--spacings", type=spacings_arg, default=[1.0, 0.5, 0.25], help="metres, decreasing")
    add_car_args(p)
    add_lap_args(p, power_zero_is_none=True)
    p.add_argument("--out", type=Path, default=Path("results/variant"))
    add_sweep_args(p)
    args = parse_sweep_args(p, argv, HOW_FLAGS)
    if args.racetracks is None:
        return analytic()
    return run_guarded("variant.py", lambda: _run(args))


def _references(path: Path | None) -> dict[str, float]:
    if path is None:
        return {}
    try:
        cases = json.loads(path.read_text())["cases"]
        return {c["circuit"]: float(c["continuous_lap_s"]) for c in cases if c.get("continuous_status") == "solved"}
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ApexError(f"{path}: not a limit.json with the circuits' continuous optima ({exc})") from None


def _run(args: argparse.Namespace) -> int:
    config = config_of(args)
    options = lap_model_of(args).options(config)
    names = [match_tumftm(args.racetracks, t) for t in args.track] or tumftm_names(args.racetracks)
    refs = _references(args.reference)
    tracks = [load_tumftm(args.racetracks, n) for n in names]
    open_run(args.out, {"argv": args.argv}, args.resume is not None)
    cases = [Case(t.name, (config, options, t, args.spacings, refs.get(t.name)), {"circuit": t.name}) for t in tracks]
    jobs = resolve_jobs(args.jobs, STUDY_WORK if len(cases) > 1 else 0, args.scheduler)
    outcome = run_sweep(variant_case, cases, args.out, jobs=jobs, scheduler=args.scheduler,
                        resume=args.resume is not None, progress=not args.quiet, case_timeout_s=args.case_timeout)
    write_text(args.out / "variant.json", json.dumps({"config": config.label, "options": repr(options),
                                                       "spacings_m": args.spacings, "cases": outcome.records},
                                                      indent=2, allow_nan=False))

    def line(r: dict[str, Any]) -> str:
        cells = []
        for v in VARIANTS:
            errs = [x["rel_error"] for x in r["rows"] if x["variant"] == v]
            o = r[f"orders[{v}]"]
            cells.append(" / ".join(f"{e:+.2e}" for e in errs) + f" ({fmt(o[-1] if o else None, '.2f')})")
        return f"{r['circuit']:<14} " + "  ".join(f"{c:<40}" for c in cells)

    print_table(outcome.records, f"{'circuit':<14} " + "  ".join(f"{v + ' rel. error coarse to fine (order)':<40}"
                                                                 for v in VARIANTS), line)
    return sweep_status(outcome.interrupted, bool(outcome.failed))


if __name__ == "__main__":
    raise SystemExit(main())
