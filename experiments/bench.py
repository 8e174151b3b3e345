"""Benchmark: build and solve times of every method at growing n, measured side by side.

    python experiments/bench.py                         # n = 10^3, 10^4, 10^5 on Monza (closed lap)
    python experiments/bench.py --sizes 1000,10000 --out results/bench.json
    python experiments/bench.py --groups dp,peers --sizes 100000,1000000,10000000   # peers: `make peers` first
    python experiments/bench.py --groups sweep --sizes ""                         # the sweep engine's overhead
    python experiments/bench.py --groups structured --sizes 10000,100000,1000000  # our IPM vs direct Clarabel
    python experiments/bench.py --groups warmstart --sizes 20000,100000           # what a warm start could save
    python experiments/bench.py --groups passfloor --sizes 100000,1000000         # the scale pass vs its memory floor
    python experiments/bench.py --groups line --sizes "" --track Sochi --spacings 3,1  # min curvature vs TUM's opt_min_curv
    python experiments/bench.py --groups continuous --sizes 13000,130000      # the continuous optimum, 1 vs 2 threads
    python experiments/bench.py --groups tables --sizes 10000,100000          # a table car's DP vs TUM's calc_vel_profile
    python experiments/bench.py --groups bracket --sizes 1000,3000,10000      # a table car's proven bracket: prove, verify

A real circuit (TUMFTM Monza from ../shared/racetracks, or --track/--racetracks) is resampled to
each n with a smooth spline. Rows: DP (loop reference vs vectorised), CVXPY+Clarabel vs direct
Clarabel (P_max and P_time with acceleration limits), IPOPT cold vs warm start. Ratios are taken
within one run, each pair timed back to back. Not a test: prints a table and writes JSON.

Over 350 lines because every group (dp, peers, convex, nlp, sweep, load) lives here, so that their
rows share one table, one timer and one JSON file.
"""
from __future__ import annotations

import json
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from functools import partial
from pathlib import Path
from typing import TypeVar

import numba
import numpy as np


from apexdp_opt import SpeedOptions, build_problem, load_assets, solve
from apexdp_opt.assets import load_tumftm
from apexdp_opt.dp import (backward_loop_linear_sq, backward_loop_sq, backward_sq, extension_steps,
                           forward_loop_linear_sq, forward_loop_sq, forward_sq, greatest_profile_sq, solve_dp_batch)
from apexdp_opt.cliargs import Parser, add_car_args, config_of
from apexdp_opt.model import G_MPS2, LapModel, build_problems, resampled, track_geometry
from apexdp_opt.outfiles import write_text
from apexdp_opt.sweep import Case, run_sweep

DEFAULT_RACETRACKS = Path(__file__).resolve().parent.parent.parent / "shared" / "racetracks"


T = TypeVar("T")


class Timing(float):
    """A wall time [s]: the minimum of its calls (the cost on a noisy machine), carrying their
    median and 99th percentile (what a user waits for; every row reports all three)."""

    median_s: float
    p99_s: float

    @classmethod
    def of(cls, samples: list[float]) -> Timing:
        t = cls(min(samples))
        t.median_s, t.p99_s = float(np.median(samples)), float(np.percentile(samples, 99))
        return t


def _timed(fn: Callable[[], T]) -> tuple[T, Timing]:
    t0 = time.perf_counter()
    value = fn()
    return value, Timing.of([time.perf_counter() - t0])


def _best(fn: Callable[[], T], repeat: int = 21) -> tuple[T, Timing]:
    """(value, the Timing of `repeat` calls)."""
    samples = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        value = fn()
        samples.append(time.perf_counter() - t0)
    return value, Timing.of(samples)


def _spread(seconds: float | None) -> dict[str, float | None]:
    """The median and 99th percentile of a Timing (None for a single number)."""
    return {"median_s": getattr(seconds, "median_s", None), "p99_s": getattr(seconds, "p99_s", None)}


def _linear_passes(u: np.ndarray, c: np.ndarray, a: np.ndarray, closed: bool, ob: np.ndarray | None = None,
                   of: np.ndarray | None = None) -> np.ndarray:
    """The compiled linear backward then forward pass (into ob, of when given)."""
    return forward_sq(backward_sq(u, c, closed, out=ob), a, closed, out=of)


def _loop_passes(u: np.ndarray, c: np.ndarray, a: np.ndarray, closed: bool) -> np.ndarray:
    """The reference loops of the same passes."""
    return forward_loop_linear_sq(backward_loop_linear_sq(u, c, closed), a, closed)


def _dp_row(method: str, problem_name: str, n: int, seconds: float, **extra) -> dict:
    return {"group": "dp", "method": method, "problem": problem_name, "status": "solved", "build_s": 0.0,
            "solve_s": seconds, "total_s": seconds, "iterations": None, "ns_per_point": 1e9 * seconds / n,
            **_spread(seconds), **extra}


def bench_dp(track, config, n: int) -> list[dict]:
    """Compiled kernels against the reference loops (loops only where they finish in seconds)."""
    rows = []
    tr = resampled(track, n)
    for closed in (False, True):
        p = build_problem(config, tr, SpeedOptions(accel_limited=True, closed=closed))
        u, c, a = p.upper_bound_sq(), p.braking_rhs_m2ps2, p.accel_rhs_m2ps2
        kern, t_kern = _best(partial(_linear_passes, u, c, a, closed))
        label = "closed" if closed else "open"
        extra = {}
        if n <= 100_000:
            loop, t_loop = _timed(partial(_loop_passes, u, c, a, closed))
            extra = {"speedup_vs_loop": t_loop / t_kern, "max_rel_diff_vs_loop": float(np.max(np.abs(kern - loop) / loop))}
        rows.append(_dp_row("dp-kernel", f"linear-{label}", n, t_kern, **extra))
        # the same passes into reused outputs (out=): without a fresh array's page faults
        ob, of = np.empty_like(u), np.empty_like(u)
        _, t_out = _best(partial(_linear_passes, u, c, a, closed, ob, of))
        rows.append(_dp_row("dp-kernel out=", f"linear-{label}", n, t_out))
    p = build_problem(config, tr, LapModel().options(config))
    ext, t_ext = _best(lambda: greatest_profile_sq(p))
    extra = {}
    if n <= 10_000:
        brake, drive = extension_steps(p)
        loop, t_loop = _timed(lambda: forward_loop_sq(backward_loop_sq(p.upper_bound_sq(), brake, True), drive, True))
        extra = {"speedup_vs_loop": t_loop / t_ext, "max_rel_diff_vs_loop": float(np.max(np.abs(ext - loop) / loop))}
    rows.append(_dp_row("dp-kernel", "lap-§7-closed", n, t_ext, **extra))
    # the memory limit for reference: one copy of an n-point float array (read 8 B, write 8 B per point)
    src, dst = np.random.default_rng(0).random(n), np.empty(n)
    _, t_copy = _best(lambda: np.copyto(dst, src))
    rows.append(_dp_row("array copy", "memory limit", n, t_copy))
    configs = load_assets().configurations()
    # 10 calls where they are cheap: on this machine single calls vary up to 2x (min 23, median 27, max 50 ms)
    _, t_batch = _best(lambda: solve_dp_batch(build_problems(configs, tr, SpeedOptions(accel_limited=True)), "time"),
                       10 if n <= 1_000_000 else 3)
    rows.append(_dp_row(f"dp-batch x{len(configs)}", "linear-closed", n * len(configs), t_batch,
                        batch_total_s=t_batch))
    return rows


# peers are slow: above these sizes a run would take minutes (tph 9 s at 1e5, toppra 0.7 s at 3e4)
TPH_MAX_N = 100_000
TOPPRA_MAX_N = 30_000


def _peer_row(method: str, problem_name: str, n: int, seconds: float | None, status: str, **extra) -> dict:
    return {"group": "peers", "method": method, "problem": problem_name, "status": status, "build_s": 0.0,
            "solve_s": seconds, "total_s": seconds, "iterations": None,
            "ns_per_point": None if seconds is None else 1e9 * seconds / n, **_spread(seconds), **extra}


def bench_peers(track, config, n: int) -> list[dict]:
    """Side by side with TUMFTM trajectory_planning_helpers (tph) and toppra on the same models,
    lap times compared, ratios from one run. `make peers` installs both."""
    rows = []
    tr = resampled(track, n)
    # tph's gg diagram has one longitudinal limit: alpha = beta; its ellipse (dyn_model_exp 2) with
    # ax_max = beta s(v), ay_max = mu g s(v), s = 1 + C v²/(m g) is MODEL.md §7's combined grip
    same = replace(config, accel_mps2=config.braking_decel_mps2)
    p = build_problem(same, tr, SpeedOptions(accel_limited=True, combined_grip=True, closed=True))
    ours, t_ours = _best(lambda: greatest_profile_sq(p))
    lap_ours = p.lap_time_s(np.sqrt(ours))
    rows.append(_peer_row("apexdp dp-kernel", "ellipse-closed", n, t_ours, "solved", lap_time_s=lap_ours))
    try:
        from trajectory_planning_helpers.calc_vel_profile import calc_vel_profile
    except ImportError:
        rows.append(_peer_row("tph calc_vel_profile", "ellipse-closed", n, None, "not installed (make peers)"))
    else:
        if n <= TPH_MAX_N:
            v = np.linspace(0.0, p.speed_cap_mps, 301)  # 1 m/s rows: np.interp of s(v) costs ~1e-5 of lap time
            s_v = 1 + p.downforce_coeff_kg_per_m * v * v / (p.mass_kg * G_MPS2)
            ggv = np.column_stack([v, p.braking_decel_mps2 * s_v, p.grip * G_MPS2 * s_v])
            machines = np.array([[0.0, 1e3], [p.speed_cap_mps, 1e3]])  # the tyres limit, as in our model
            tph, t_tph = _timed(lambda: calc_vel_profile(machines, p.curvature_per_m, p.segment_length_m, True, 0.0,
                                                         p.mass_kg, ggv=ggv, v_max=p.speed_cap_mps, dyn_model_exp=2.0))
            lap = p.lap_time_s(tph)
            rows.append(_peer_row("tph calc_vel_profile", "ellipse-closed", n, t_tph, "solved", lap_time_s=lap,
                                  lap_rel_diff_vs_ours=(lap - lap_ours) / lap_ours, ours_faster_x=t_tph / t_ours))
        else:
            rows.append(_peer_row("tph calc_vel_profile", "ellipse-closed", n, None, f"skipped (n > {TPH_MAX_N})"))
    # toppra: the linear model on an open line (1-D path q(s) = s, velocity limit L(s), acceleration
    # -beta..alpha), start and end speeds fixed to the DP's (less 1e-6)
    lin = build_problem(config, tr, SpeedOptions(accel_limited=True, closed=False))
    base, t_base = _best(lambda: greatest_profile_sq(lin))
    v_base = np.sqrt(base)
    rows.append(_peer_row("apexdp dp-kernel", "linear-open", n, t_base, "solved", lap_time_s=lin.lap_time_s(v_base)))
    try:
        import toppra
        import toppra.algorithm
        import toppra.constraint
    except ImportError:
        rows.append(_peer_row("toppra seidel", "linear-open", n, None, "not installed (make peers)"))
        return rows
    if n > TOPPRA_MAX_N:
        rows.append(_peer_row("toppra seidel", "linear-open", n, None, f"skipped (n > {TOPPRA_MAX_N})"))
        return rows
    s_m, limit = lin.distance_m, lin.local_limit_mps()

    def run_toppra() -> np.ndarray | None:
        path = toppra.SplineInterpolator(s_m, s_m[:, None])
        vel = toppra.constraint.JointVelocityConstraintVarying(
            lambda s: np.array([[-1.0, 1.0]]) * np.interp(s, s_m, limit))
        acc = toppra.constraint.JointAccelerationConstraint(np.array([[-lin.braking_decel_mps2, lin.accel_mps2]]))
        algo = toppra.algorithm.TOPPRA([vel, acc], path, gridpoints=s_m, solver_wrapper="seidel")
        # the DP's own end speeds sit exactly on toppra's controllable-set bounds, where its seidel
        # solver fails numerically (seen at 1e3 and 1e4 points); 1e-6 below them it solves
        _, sd, _ = algo.compute_parameterization(float(v_base[0]) * (1 - 1e-6), float(v_base[-1]) * (1 - 1e-6))
        return None if sd is None or np.isnan(sd).any() else np.asarray(sd)

    tp, t_tp = _timed(run_toppra)
    if tp is None or len(tp) != n:
        rows.append(_peer_row("toppra seidel", "linear-open", n, t_tp, "failed (no parameterization)"))
    else:
        lap = lin.lap_time_s(tp)
        rows.append(_peer_row("toppra seidel", "linear-open", n, t_tp, "solved", lap_time_s=lap,
                              lap_rel_diff_vs_ours=(lap - lin.lap_time_s(v_base)) / lin.lap_time_s(v_base),
                              ours_faster_x=t_tp / t_base))
    return rows


# TUM's opt_min_curv inverts a dense 4N x 4N spline matrix: it runs in a child process under this
# address-space limit, so that a size it cannot hold is reported as out of memory, not a crash
TPH_LINE_MEMORY_GB = 16


def _tph_min_curv(reftrack: np.ndarray, w_veh: float, kappa_bound: float) -> tuple[np.ndarray, np.ndarray, float, float]:
    """TUM's minimum curvature on a closed reference (x, y, w_right, w_left): (alpha along its normals
    [m], the normals, its own curvature error, seconds for calc_splines + opt_min_curv)."""
    from trajectory_planning_helpers.calc_splines import calc_splines
    from trajectory_planning_helpers.opt_min_curv import opt_min_curv

    t0 = time.perf_counter()
    _, _, m, normvec = calc_splines(path=np.vstack([reftrack[:, :2], reftrack[:1, :2]]))
    alpha, error = opt_min_curv(reftrack, normvec, m, kappa_bound, w_veh, closed=True)
    return alpha, normvec, float(error), time.perf_counter() - t0


def _limited(gb: float) -> None:
    import resource

    resource.setrlimit(resource.RLIMIT_AS, (int(gb * 2 ** 30), int(gb * 2 ** 30)))


def bench_line(track, config, spacing_m: float) -> list[dict]:
    """Minimum curvature (MODEL.md §11) on `track`'s band at `spacing_m`: ours (the banded QP by Clarabel,
    its solve and the band's construction) beside TUM's opt_min_curv (trajectory_planning_helpers, its
    dense spline matrix and quadprog) on the same reference points, widths and car width (the car's
    width plus both margins as TUM's w_veh; its curvature bound set far above any corner, 10 1/m):
    times, the offsets' difference, each line's linearised objective on our linearisation and each
    line's exact h Σ κ² on our grid. `make peers` installs TUM's package."""
    from concurrent.futures import ProcessPoolExecutor
    import multiprocessing

    from apexdp_opt.line.band import DEFAULT_MARGIN_M, band_of
    from apexdp_opt.line.objectives import declare, solve_program
    from apexdp_opt.line.offset import exact_geometry

    band, t_band = _timed(lambda: band_of(track, spacing_m, config.width_m, DEFAULT_MARGIN_M))
    prog = declare(band, "curvature")
    ours, t_ours = _best(lambda: solve_program(prog), repeat=5)
    if ours.offset_m is None:
        return [{"group": "line", "problem": f"min-curvature {spacing_m:g} m", "n": band.n, "method": "apexdp clarabel-direct",
                 "status": ours.solver_status, "build_s": t_band, "solve_s": t_ours, "total_s": None, "iterations": None}]
    n_ours = ours.offset_m

    def exact(n: np.ndarray) -> float:
        kappa = exact_geometry(band, n)[1]
        return float(band.step_m * kappa @ kappa)

    base = {"group": "line", "problem": f"min-curvature {spacing_m:g} m", "n": band.n, "build_s": t_band,
            "iterations": None}
    rows = [base | {"method": "apexdp clarabel-direct", "status": ours.solver_status, "solve_s": t_ours,
                    "total_s": t_band + t_ours, "objective_linear": prog.value(n_ours),
                    "objective_exact": exact(n_ours)}]
    reftrack = np.column_stack([band.xy_m, band.width_right_m, band.width_left_m])
    try:
        import trajectory_planning_helpers  # noqa: F401
    except ImportError:
        return rows + [base | {"method": "tph opt_min_curv", "status": "not installed (make peers)", "solve_s": None,
                               "total_s": None}]
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"), initializer=_limited,
                             initargs=(TPH_LINE_MEMORY_GB,)) as pool:
        try:
            alpha, normvec, error, t_tph = pool.submit(_tph_min_curv, reftrack, config.width_m + 2 * DEFAULT_MARGIN_M,
                                                       10.0).result()
        except MemoryError:
            return rows + [base | {"method": "tph opt_min_curv", "status": f"out of memory ({TPH_LINE_MEMORY_GB} GB)",
                                   "solve_s": None, "total_s": None}]
        except Exception as exc:  # the child died (the OS's out-of-memory killer) or raised
            return rows + [base | {"method": "tph opt_min_curv", "status": f"failed: {type(exc).__name__}: {exc}",
                                   "solve_s": None, "total_s": None}]
    # TUM's line in our offsets: its points projected on our normals (its normals point right)
    points = band.xy_m + alpha[:, None] * normvec
    n_tph = np.einsum("ij,ij->i", points - band.xy_m, band.normal)
    return rows + [base | {"method": "tph opt_min_curv", "status": "solved", "solve_s": t_tph, "total_s": t_tph,
                           "objective_linear": prog.value(n_tph), "objective_exact": exact(n_tph),
                           "tph_curvature_error": error, "max_offset_diff_m": float(np.max(np.abs(n_tph - n_ours))),
                           "ours_faster_x": t_tph / (t_band + t_ours), "solve_ratio": t_tph / t_ours}]


def bench_continuous(track, config, n: int) -> list[dict]:
    """The continuous optimum as `apexdp continuous` computes it (line_optimum: the cubic at two
    tolerances and the quintic) on `track`'s racing line (n = 0: its own points; else its spline
    resampled to n points, a smooth closed line), on one thread and on all this process may use,
    side by side; each once (they take seconds). The Python construction it replaced is in git
    (before 8219485): docs/limit.md has both timed in one session."""
    from apexdp_opt.continuous import ContinuousModel, line_optimum

    xy = track.racing_line_m if n == 0 else resampled(track, n).racing_line_m
    model = ContinuousModel.of(config, LapModel().options(config), track.surface_grip)
    rows: list[dict] = []
    laps, times = [], []
    for threads in (1, None):
        res, t = _timed(partial(line_optimum, xy, track.closed, model, name=track.name, threads=threads))
        times.append(float(t))
        laps.append(res.lap_time_s)
        rows.append({"group": "continuous", "method": f"line_optimum {'1 thread' if threads == 1 else 'threads'}",
                     "problem": "given points" if n == 0 else "spline at n", "n": len(xy), "status": res.status,
                     "build_s": 0.0, "solve_s": t, "total_s": t, "iterations": None, "ns_per_point": 1e9 * t / len(xy),
                     "lap_time_s": res.lap_time_s, "lap_time_error_s": res.lap_time_error_s, "arcs": res.arcs,
                     **_spread(t)})
    rows[1]["speedup_vs_1_thread"] = times[0] / times[1]
    rows[1]["lap_rel_diff_vs_1_thread"] = (laps[1] - laps[0]) / laps[0]
    return rows


def bench_tables(track, n: int) -> list[dict]:
    """The DP of a car given as tables (MODEL.md §12) on `track`'s spline resampled to n points,
    beside TUM's calc_vel_profile (trajectory_planning_helpers; `make peers`) on the same κ and
    segment lengths: constant g-g-v 13 m/s², the reference folder's machine table, 1160 kg, 0.854
    kg/m, p = 1, 70 m/s (the numbers of TUM's published profiles, MODEL.md §12); times and the
    largest relative difference of the two profiles."""
    from apexdp_opt.tables.car import Table, TableCar, read_machines
    from apexdp_opt.tables.dp import solve_tables

    machines = read_machines(DEFAULT_RACETRACKS / "reference-profiles" / "ax_max_machines.csv")
    ggv = Table("ggv 13", np.array([0.0, 80.0]), {"ax_max_mps2": np.array([13.0, 13.0]),
                                                  "ay_max_mps2": np.array([13.0, 13.0])}, [1, 2])
    car = TableCar("TUM reference", 1160.0, 0.854, 70.0, 1.0, ggv, machines)
    d, kappa = track_geometry(resampled(track, n), True)
    solve_tables(car, kappa[:10], d[:10], True)  # compiled or loaded before the clock
    res, t_ours = _best(lambda: solve_tables(car, kappa, d, True, check=False), repeat=5)
    speed, lap = res.speed_mps, res.lap_time_s
    excess = solve_tables(car, kappa, d, True).row_excess  # the rows' check, outside the clock
    base = {"group": "tables", "problem": "ggv 13, TUM machines", "n": n, "build_s": 0.0, "iterations": None}
    rows = [base | {"method": "apexdp dp-tables", "status": "solved", "solve_s": t_ours, "total_s": t_ours,
                    "ns_per_point": 1e9 * t_ours / n, "lap_time_s": lap, "row_excess": excess, **_spread(t_ours)}]
    try:
        import trajectory_planning_helpers as tph
    except ImportError:
        return rows + [base | {"method": "tph calc_vel_profile", "status": "not installed (make peers)",
                               "solve_s": None, "total_s": None}]
    mach = np.column_stack([machines.v_mps, machines.columns["ax_max_machines_mps2"]])
    tum_ggv = np.array([[0.0, 13.0, 13.0], [80.0, 13.0, 13.0]])
    vx, t_tph = _timed(lambda: tph.calc_vel_profile.calc_vel_profile(
        ax_max_machines=mach, kappa=kappa, el_lengths=d, closed=True, drag_coeff=0.854, m_veh=1160.0, ggv=tum_ggv,
        v_max=70.0, dyn_model_exp=1.0))
    lap_tph = float(np.sum(2 * d / (vx + np.roll(vx, -1))))
    return rows + [base | {"method": "tph calc_vel_profile", "status": "solved", "solve_s": t_tph, "total_s": t_tph,
                           "ns_per_point": 1e9 * t_tph / n, "lap_time_s": lap_tph, "ours_faster_x": t_tph / t_ours,
                           "lap_rel_diff_vs_ours": (lap_tph - lap) / lap,
                           "max_rel_diff_vs_ours": float(np.max(np.abs(vx - speed) / speed))}]


def bench_bracket(track, n: int) -> list[dict]:
    """The proven bracket (MODEL.md §12) of experiments/brackets.py's table car on `track`'s spline
    resampled to n points: the prover's time (DP, rounds of cuts with Clarabel, the repaired side)
    and the solver-free checker's, the width and the size of the relaxation."""
    import brackets

    from apexdp_opt.tables.bracket import prove_bracket
    from apexdp_opt.tables.relax import Line, verify

    car = brackets.study_car()
    d, kappa = track_geometry(resampled(track, n), True)
    line = Line(np.abs(kappa), d, np.ones(n), True)
    prove_bracket(car, Line(line.curvature_per_m[:50], d[:50], np.ones(50), True), max_rounds=1)  # compiled first
    br, t_prove = _timed(lambda: prove_bracket(car, line))
    verdict, t_verify = _timed(lambda: verify(br.document))
    base = {"group": "bracket", "problem": car.name, "n": n, "build_s": 0.0, "iterations": len(br.rounds),
            "width_rel": br.width_rel, "cuts": br.rounds[-1]["cuts"], "lap_time_s": br.upper_s}
    return [base | {"method": "prove_bracket", "status": "proven" if br.proven else "not proven", "solve_s": t_prove,
                    "total_s": t_prove},
            base | {"method": "verify (no solver)", "status": "verified" if verdict.ok else "rejected",
                    "solve_s": t_verify, "total_s": t_verify}]


def bench_sweep(tasks: int = 200) -> list[dict]:
    """The sweep engine's own cost: a trivial task (dict of one pair) through run_sweep in this
    process and on an embedded LocalCluster of 2 workers. Start-up is a run of one case; the
    per-task overhead is the marginal time of `tasks` more."""
    import tempfile

    rows = []
    for jobs in (1, 2):
        times = []
        for count in (1, tasks + 1):
            with tempfile.TemporaryDirectory() as out:
                cases = [Case(f"t{k}", ([("k", k)],)) for k in range(count)]
                _, t = _timed(partial(run_sweep, dict, cases, Path(out), jobs=jobs, progress=False))
                times.append(t)
        label = "in-process" if jobs == 1 else "LocalCluster x2"
        rows.append({"group": "sweep", "method": f"run_sweep {label}", "problem": f"{tasks} trivial tasks",
                     "status": "solved", "build_s": times[0], "solve_s": times[1] - times[0], "total_s": times[1],
                     "iterations": None, "n": tasks, "startup_s": times[0],
                     "per_task_ms": 1e3 * (times[1] - times[0]) / tasks})
    return rows


def _row(group: str, method: str, problem_name: str, res, ref_speed: np.ndarray | None, **extra) -> dict:
    row = {"group": group, "method": method, "problem": problem_name, "status": res.status,
           "solver_status": res.solver_status, "build_s": res.build_time_s, "solve_s": res.solve_time_s,
           "total_s": res.build_time_s + res.solve_time_s, "iterations": res.iterations, **extra}
    if res.success and ref_speed is not None:
        k = 1 if problem_name == "max" else len(ref_speed)
        row["max_rel_diff_vs_dp"] = float(np.max(np.abs(res.speed_mps[:k] - ref_speed[:k]) / ref_speed[:k]))
    return row


# Direct Clarabel beside the structured IPM up to here: at 10^6 points it would need ~18 GB and
# ~10 min (extrapolated from 10^5: 1.8 GB, 31 s; docs/benchmarks.md), more than this machine has.
STRUCTURED_CLARABEL_MAX_N = 100_000


def _structured_row(method: str, name: str, res, **extra) -> dict:
    proof = res.extras.get("proof")
    return {**_row("structured", method, name, res, None, **extra),
            "s_per_iteration": res.solve_time_s / max(res.iterations or 1, 1), "certified": res.certified,
            "width_rel": None if proof is None else proof.width_rel,
            "lap_time_s": res.lap_time_s, "proof_s": None if proof is None else proof.extras.get("time_s")}


def bench_structured(track, config, n: int) -> list[dict]:
    """The structured IPM and direct Clarabel side by side (issue 26): P_time on the linear model
    with acceleration limits, and the §7 lap (LapModel: drag, power, combined grip); iterations, time
    per iteration, the certificate's width. Clarabel only up to STRUCTURED_CLARABEL_MAX_N points."""
    tr = resampled(track, n)
    rows = []
    for name, options in (("time-accel", SpeedOptions(accel_limited=True)), ("lap", LapModel().options(config))):
        # its kernels' first call in a process loads numba's cache (or compiles): not timed
        solve(build_problem(config, resampled(track, 200), options), "structured", "time")
        problem = build_problem(config, tr, options)
        ours = solve(problem, "structured", "time")
        if n > STRUCTURED_CLARABEL_MAX_N:
            rows.append(_structured_row("structured", name, ours))
            rows.append({"group": "structured", "method": "clarabel-direct", "problem": name,
                         "status": f"not run (n > {STRUCTURED_CLARABEL_MAX_N}: ~18 GB at 10^6)", "build_s": None,
                         "solve_s": None, "total_s": None, "iterations": None})
            continue
        theirs = solve(problem, "clarabel-direct", "time")  # back to back: the same machine load
        rows.append(_structured_row("structured", name, ours, speedup_vs_clarabel=(
            theirs.solve_time_s + theirs.build_time_s) / (ours.solve_time_s + ours.build_time_s)))
        rows.append(_structured_row("clarabel-direct", name, theirs))
    return rows


# The warm-start study's starts: the method's own optimum moved `shift` into the cone, and then
# `rows` random nonnegative rows (seed 0) moved `bump` more in both s and z (a start right everywhere
# but at a few cones, as an interpolated coarse solve would be at its switching points)
WARM_STARTS = ((1e-2, 0, 0.0), (1e-3, 0, 0.0), (1e-4, 0, 0.0), (1e-4, 20, 0.1), (1e-4, 200, 0.1))


def bench_warmstart(track, config, n: int) -> list[dict]:
    """What any warm start could save the structured IPM (the §7 lap): iterations from CVXOPT's cold
    start, from the DP's profile (the default) and from the method's own optimum (WARM_STARTS), the
    bound on what a start from a coarser solve or an earlier case could do. Iterations and solve
    times only: these runs are not certified (the default run's certificate is in the structured group)."""
    from apexdp_opt.formulations import ipm

    problem = build_problem(config, resampled(track, n), LapModel().options(config))
    solve(build_problem(config, resampled(track, 200), problem.options), "structured", "time")  # numba's cache
    st, rows, q, x0 = ipm.prepared(problem, "time")

    def row(label: str, out: ipm.IPMOutcome) -> dict:
        return {"group": "warmstart", "method": label, "problem": "lap", "status": out.status,
                "solver_status": out.status, "build_s": None, "solve_s": out.time_s, "total_s": out.time_s,
                "iterations": out.iterations, "n": n}

    optimum = ipm.run(q, st, rows, None, x0)
    out = [row("DP start", optimum), row("cold start", ipm.run(q, st, rows))]
    rng = np.random.default_rng(0)
    for shift, count, bump in WARM_STARTS:
        start = ipm.Start.of_solution(st, rows, optimum.x, optimum.z, shift)
        picked = rng.choice(st.n_lin, count, replace=False)
        start.s[picked] += bump
        start.z[picked] += bump
        label = f"optimum+{shift:.0e}" + (f" {count} off" if count else "")  # off: bumped by `bump`
        out.append(row(label, ipm.run(q, st, rows, None, None, start)))
    return out


@numba.njit(cache=True, nogil=True, fastmath=True)
def _stream(v: np.ndarray, part: int, parts: int, write: bool, acc: float) -> float:
    """Part `part` of `parts` of a flat array streamed in order: read (G's cones) or read and written
    (the vectors over rows and columns, H's band, the NT scaling), almost no arithmetic (fastmath: the
    read's sum vectorised, not one chain of dependent additions, which bounded it at ~6 GB/s)."""
    for k in range(len(v) * part // parts, len(v) * (part + 1) // parts):
        if write:
            v[k] = 0.5 * v[k] + acc
        else:
            acc += v[k]
    return acc


def _streamed(read: tuple, written: tuple, part: int, parts: int) -> float:
    """_stream over every array: the scale pass's memory floor, one thread's part."""
    acc = 0.0
    for a in read:
        acc = _stream(a.reshape(-1), part, parts, False, acc)
    for a in written:
        acc = _stream(a.reshape(-1), part, parts, True, acc)
    return acc


def bench_passfloor(track, config, n: int) -> list[dict]:
    """The structured IPM's scale pass (the §7 lap, on a start inside the cone) against its memory
    floor, a kernel streaming the same arrays (_streamed), on one thread and two: how far the pass is
    from being bound by memory (medians of 9 calls)."""
    from concurrent.futures import ThreadPoolExecutor

    from apexdp_opt.formulations import ipm
    from apexdp_opt.formulations.ipm_kkt import KKTSolver

    problem = build_problem(config, resampled(track, n), LapModel().options(config))
    st, rows, q, x0 = ipm.prepared(problem, "time")
    if x0 is None:
        raise ValueError("the DP's profile stands still: no start to time the pass on")
    start = ipm.Start.of_solution(st, rows, st.from_perm(x0), np.ones(rows.n_rows), 1.0)
    x, s, z = start.x, start.s, start.z
    kkt = KKTSolver(st, ipm.IPM_SETTINGS["static_reg"])
    w_soc, beta = np.empty((st.n_soc, 3)), np.empty(st.n_soc)
    ds, dz, u = np.zeros_like(s), np.zeros_like(s), np.empty_like(s)
    rx, f, gs = (np.empty(st.n_cols) for _ in range(3))
    # what the pass reads only, and what it writes (or updates in place)
    read, written = (st.cols, st.lin_coef, st.soc_coef, ds, dz, rows.h, x), (s, z, u, kkt.ab, rx, f, gs, w_soc, beta)
    pool = ThreadPoolExecutor(2)
    out = []
    for threads in (1, 2):
        _, real = _best(partial(st.scale_pass, 0.0, ds, dz, s, z, x, rows.h, q, rx, w_soc, beta, kkt, u, f, gs,
                                threads), 9)
        def streamed(threads: int = threads) -> list[float]:
            return list(pool.map(lambda k: _streamed(read, written, k, threads), range(threads)))

        _, floor = _best(streamed, 9)
        nbytes = sum(a.nbytes for a in (*read, *written))
        for method, t in (("scale pass", real), ("memory floor", floor)):
            out.append({"group": "passfloor", "method": f"{method}, {threads} thr", "problem": "lap",
                        "status": "timed", "build_s": None, "solve_s": t.median_s, "total_s": t.median_s,
                        "iterations": None, "n": n, "gbytes": nbytes / 1e9,
                        **({"speedup_vs_floor": floor.median_s / real.median_s} if method == "scale pass" else {})})
    pool.shutdown()
    return out


def bench_size(track, config, n: int, groups: set[str]) -> list[dict]:
    tr = resampled(track, n)
    rows = []
    if "dp" in groups:
        rows += bench_dp(track, config, n)
    if "peers" in groups:
        rows += bench_peers(track, config, n)
    if "structured" in groups:
        rows += bench_structured(track, config, n)
    if "warmstart" in groups:
        rows += bench_warmstart(track, config, n)
    if "passfloor" in groups:
        rows += bench_passfloor(track, config, n)
    lap = LapModel().options(config)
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


def bench_load(track, config, sizes: list[int], calls: int = 200) -> list[dict]:
    """The DP's passes (dp.greatest_profile_sq, what solve(problem, "dp", ...) runs) on the §7 lap,
    idle and beside one busy process per core, for
    each chunking: as chosen by measurement (chunking.ChunkChooser, the default), always in chunks, always
    sequential; 50 warm-up calls, then `calls` timed. Target (issue 20): beside the busy processes
    the default's median within 1.3x of its fair share ((cores + 1)/cores x its idle median) and its
    99th percentile within 3x of its median."""
    import os
    import subprocess

    from apexdp_opt import dp as dpm

    cores = os.cpu_count() or 1
    rows = []
    for n in sizes:
        p = build_problem(config, resampled(track, n), LapModel().options(config))
        idle: dict[str, float] = {}
        for loaded in (False, True):
            busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(cores if loaded else 0)]
            try:
                time.sleep(0.5 if loaded else 0.0)
                for mode, parts in (("chosen", None), ("chunks", dpm.numba.get_num_threads()), ("sequential", 1)):
                    run = partial(dpm.greatest_profile_sq, p, parts)  # what solve(p, "dp", ...) runs
                    for _ in range(50):
                        run()
                    _, t = _best(run, calls)
                    if not loaded:
                        idle[mode] = t.median_s
                    row = _dp_row(f"dp {mode}", "lap-§7 " + ("beside busy" if loaded else "idle"), n, t) | {"n": n}
                    if loaded:
                        fair = (cores + 1) / cores * idle["chosen"]
                        row.update(median_vs_fair_share=t.median_s / fair, p99_vs_median=t.p99_s / t.median_s,
                                   median_vs_idle=t.median_s / idle["chosen"])
                    rows.append(row)
            finally:
                for proc in busy:
                    proc.kill()
    return rows


def print_table(rows: list[dict]) -> None:
    head = (f"{'n':>9} {'method':<20} {'problem':<14} {'status':<16} {'build s':>9} {'solve s':>9} {'total s':>9} "
            f"{'median s':>9} {'p99 s':>9} {'iter':>5} {'ns/pt':>8} {'rel diff':>9}  ratio")
    print(head)
    for r in rows:
        ratio = next((f"{k.replace('speedup_vs_', 'x vs ')}={v:.2f}" for k, v in r.items() if k.startswith("speedup")), "")
        if r["group"] == "line" and "ours_faster_x" in r:
            ratio = f"apexdp {r['ours_faster_x']:.0f}x faster in all, {r['solve_ratio']:.0f}x in the solve"
        elif "ours_faster_x" in r:
            ratio = f"apexdp {r['ours_faster_x']:.0f}x faster; lap {r['lap_time_s']:.4f} s ({r['lap_rel_diff_vs_ours']:+.1e})"
        elif r["group"] == "peers" and r.get("lap_time_s") is not None:
            ratio = f"lap {r['lap_time_s']:.4f} s"
        elif r["group"] == "structured" and r.get("s_per_iteration") is not None:
            ratio = (f"{r['s_per_iteration']:.4f} s/iter, width {r['width_rel']:.1e}"
                     f"{'' if r['certified'] else ' NOT certified'}" + (f", {ratio}" if ratio else ""))
        diff = r.get("max_rel_diff_vs_dp", r.get("max_rel_diff_vs_loop"))
        it = r["iterations"] if r["iterations"] is not None else "-"
        ns = format(r["ns_per_point"], ".2f") if r.get("ns_per_point") is not None else "-"
        times = " ".join("        -" if r.get(k) is None else f"{r[k]:9.4f}"
                         for k in ("build_s", "solve_s", "total_s", "median_s", "p99_s"))
        print(f"{r['n']:>9} {r['method']:<20} {r['problem']:<14} {r.get('solver_status', r['status']):<16} "
              f"{times} {it:>5} {ns:>8} "
              f"{'-' if diff is None else format(diff, '.1e'):>9}  {ratio}")


def main(argv: list[str] | None = None) -> int:
    p = Parser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sizes", default="1000,10000,100000")
    p.add_argument("--racetracks", type=Path, default=DEFAULT_RACETRACKS)
    p.add_argument("--track", default="Monza")
    add_car_args(p)
    p.add_argument("--groups", default="dp,convex,nlp",
                   help="subset of dp,peers,convex,nlp,structured,warmstart,passfloor,sweep,load,line,continuous,tables,"
                        "bracket")
    p.add_argument("--spacings", type=lambda t: [float(x) for x in t.split(",") if x], default=[3.0, 1.0],
                   help="line group: grid spacings [m] (default 3,1)")
    p.add_argument("--out", type=Path, default=Path("results/bench.json"))
    args = p.parse_args(argv)
    sizes = [int(s) for s in args.sizes.split(",") if s]
    groups = set(args.groups.split(","))
    assets = load_assets()
    config = config_of(args)
    track = load_tumftm(args.racetracks, args.track) if args.racetracks.is_dir() else assets.tracks[0]
    print(f"track: {track.name} ({len(track.racing_line_m)} points, resampled to each n)"
          + ("" if args.racetracks.is_dir() else f"; {args.racetracks} not found, so the first built-in track"))
    # first calls load (or, on a fresh clone, compile) the numba kernels: reported, not hidden
    small = build_problem(config, resampled(track, 200), LapModel().options(config))
    _, t_first = _timed(lambda: (greatest_profile_sq(small), solve(small, "dp", "time"),
                                 solve_dp_batch(build_problems([config, config], resampled(track, 200)))))
    print(f"first DP calls (numba cache load or compile): {t_first:.2f} s")
    rows = [{"group": "dp", "method": "first-call", "problem": "compile/load", "status": "solved", "build_s": 0.0,
             "solve_s": t_first, "total_s": t_first, "iterations": None, "n": 200}]
    if "sweep" in groups:
        new = bench_sweep()
        print_table(new)
        for r in new:
            print(f"  {r['method']}: start-up {r['startup_s']:.2f} s, {r['per_task_ms']:.2f} ms per task")
        rows += new
    if "line" in groups:
        for spacing in args.spacings:
            new = bench_line(track, config, spacing)
            print_table(new)
            for r in new:
                extra = {k: r[k] for k in ("objective_linear", "objective_exact", "max_offset_diff_m", "ours_faster_x",
                                           "solve_ratio") if k in r}
                print(f"  {r['method']} {r['problem']}: " + ", ".join(f"{k} {v:.6g}" for k, v in extra.items()))
            rows += new
        groups = groups - {"line"}
    if "tables" in groups:
        for n in sizes:
            new = bench_tables(track, n)
            print_table(new)
            rows += new
        groups = groups - {"tables"}
    if "bracket" in groups:
        for n in sizes:
            new = bench_bracket(track, n)
            print_table(new)
            print(f"  n={n}: width {new[0]['width_rel']:.3e}, {new[0]['iterations']} rounds, {new[0]['cuts']} cuts")
            rows += new
        groups = groups - {"bracket"}
    if "continuous" in groups:
        for n in [0, *sizes]:
            new = bench_continuous(track, config, n)
            print_table(new)
            for r in new:
                print(f"  {r['method']} n={r['n']}: {r['status']}, lap {r['lap_time_s']:.10f} s +- "
                      f"{r['lap_time_error_s']:.1e}, {r['arcs']} arcs")
            rows += new
        groups = groups - {"continuous"}
    if "load" in groups:
        new = bench_load(track, config, [n for n in sizes if n >= 10_000] or [10_000])
        print_table(new)
        for r in new:
            if "median_vs_fair_share" in r:
                print(f"  {r['method']} n={r['n']}: median {r['median_vs_fair_share']:.2f}x fair share "
                      f"({r['median_vs_idle']:.2f}x idle), p99 {r['p99_vs_median']:.2f}x median")
        rows += new
        groups = groups - {"load"}
    for n in sizes if groups else []:
        new = bench_size(track, config, n, groups)
        print_table(new)
        sys.stdout.flush()
        rows += new
    write_text(args.out, json.dumps({"track": track.name, "closed": track.closed, "config": config.label,
                                "platform": platform.platform(), "python": platform.python_version(),
                                "rows": rows}, indent=2))
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
