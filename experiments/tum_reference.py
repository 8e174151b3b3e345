"""TUMFTM's published velocity profiles (../shared/racetracks/reference-profiles) reproduced by their own
calc_vel_profile, and the table DP beside it on the same geometry, both converged in spacing.

    make peers && python experiments/tum_reference.py --racetracks ../shared/racetracks

TUM's pipeline (global_racetrajectory_optimization; read, not copied): the race line (reference +
alpha · normal) rebuilt by trajectory_planning_helpers.create_raceline at a 2 m step, its curvature
analytic (calc_head_curv_an), calc_vel_profile with a constant g-g-v of 13 m/s², the folder's
ax_max_machines.csv, 1160 kg, 0.854 kg/m, p = 1, 70 m/s on the closed lap; the file then holds,
at each reference point's s (the race line's spline lengths), the profile's value at the nearest
interpolated point (their export_traj_ltpl). The table DP (apexdp_opt.tables.dp) runs on the same
κ and segment lengths; both are refined (steps 2, 1, ... m) to show their difference is the two
discretisations' (TUM's steps at the start speed of each step, ours the rows of MODEL.md §12);
at 2 m the bracket (tables.bracket) proves how far the DP is from the optimum of those rows.
"""
from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from apexdp_opt.cliargs import Parser, run_guarded
from apexdp_opt.tables.car import Table, TableCar, read_machines
from apexdp_opt.tables.bracket import prove_bracket
from apexdp_opt.tables.dp import solve_tables
from apexdp_opt.tables.nlp import solve_tables_nlp
from apexdp_opt.tables.relax import Line, verify

GGV_MPS2 = 13.0


def _lap(v: np.ndarray, d: np.ndarray) -> float:
    return float(np.sum(2 * d / (v + np.roll(v, -1))))


def _geometry(tph: Any, ref: np.ndarray, normvec: np.ndarray, alpha: np.ndarray,
              step: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """TUM's race line rebuilt at `step` [m]: analytic curvature, segment lengths (closed), s of each point."""
    _, _, cx, cy, inds, tvals, s_points, _, el = tph.create_raceline.create_raceline(
        refline=ref, normvectors=normvec, alpha=alpha, stepsize_interp=step)
    _, kappa = tph.calc_head_curv_an.calc_head_curv_an(coeffs_x=cx, coeffs_y=cy, ind_spls=inds, t_spls=tvals)
    return kappa, el, s_points


def _tum(tph: Any, mach: np.ndarray, ggv: np.ndarray, kappa: np.ndarray, el: np.ndarray) -> np.ndarray:
    """TUM's calc_vel_profile with the published profiles' car (the module's docstring) [m/s]."""
    return tph.calc_vel_profile.calc_vel_profile(ax_max_machines=mach, kappa=kappa, el_lengths=el, closed=True,
                                                 drag_coeff=0.854, m_veh=1160.0, ggv=ggv, v_max=70.0,
                                                 dyn_model_exp=1.0)


def main(argv: Sequence[str] | None = None) -> int:
    p = Parser(description=__doc__.split("\n\n")[0])
    p.add_argument("--racetracks", type=Path, default=Path("../shared/racetracks"))
    p.add_argument("--profile", action="append", default=[], help="lvms, millbrook (default both)")
    p.add_argument("--steps", default="2,1,0.5,0.25,0.125", help="race-line steps [m] of the convergence table")
    args = p.parse_args(argv)
    return run_guarded("tum_reference.py", lambda: _run(args))


def _run(args: argparse.Namespace) -> int:
    import trajectory_planning_helpers as tph  # a peer: make peers

    folder = args.racetracks / "reference-profiles"
    machines = read_machines(folder / "ax_max_machines.csv")
    mach = np.column_stack([machines.v_mps, machines.columns["ax_max_machines_mps2"]])
    ggv = np.array([[0.0, GGV_MPS2, GGV_MPS2], [100.0, GGV_MPS2, GGV_MPS2]])
    car = TableCar("TUM reference", 1160.0, 0.854, 70.0, 1.0,
                   Table("ggv 13", ggv[:, 0], {"ax_max_mps2": ggv[:, 1], "ay_max_mps2": ggv[:, 2]}, [1, 2]), machines)
    for name in args.profile or ["lvms", "millbrook"]:
        rows = np.loadtxt(folder / f"traj_ltpl_cl_{name}.csv", comments="#", delimiter=";")[:-1]
        ref, normvec, alpha, s_file, vx_file = rows[:, 0:2], rows[:, 4:6], rows[:, 6], rows[:, 7], rows[:, 10]

        kappa, el, s_points = _geometry(tph, ref, normvec, alpha, 2.0)
        vx = _tum(tph, mach, ggv, kappa, el)
        nearest = np.abs(s_points[None, :] - s_file[:, None]).argmin(axis=1)
        rel = np.abs(vx[nearest] - vx_file) / vx_file
        ours = solve_tables(car, np.abs(kappa), el, True)
        print(f"{name}: {len(vx_file)} file points; TUM's calc_vel_profile on their geometry reproduces the file to "
              f"{rel.max():.2e} (largest) / {np.median(rel):.1e} (median) relative; the table DP on the same geometry: "
              f"lap {ours.lap_time_s:.6f} s vs TUM's {_lap(vx, el):.6f} s")
        nlp = solve_tables_nlp(car, np.abs(kappa), el, True, interpolation="bspline")
        br = prove_bracket(car, Line(np.abs(kappa), el, np.ones(len(kappa)), True), others={"ipopt": nlp.speed_mps})
        print(f"  proven (MODEL.md §12's rows on this geometry): {br.lower_s:.7f} s <= T* <= {br.upper_s:.7f} s, width "
              f"{br.width_rel:.2e}, the DP's gap <= {br.dp_gap[1]:.2e} (upper side from {br.upper_source}; "
              f"{'verified' if verify(br.document).ok else 'NOT verified'} without a solver)")
        print(f"  {'step m':>7} {'points':>7} {'TUM lap s':>12} {'DP lap s':>12} {'lap diff':>10} {'point diff':>10}")
        for step in (float(s) for s in args.steps.split(",") if s):
            kappa, el, _ = _geometry(tph, ref, normvec, alpha, step)
            v_t = _tum(tph, mach, ggv, kappa, el)
            res = solve_tables(car, np.abs(kappa), el, True)
            lap_t = _lap(v_t, el)
            print(f"  {step:7.3f} {len(kappa):7d} {lap_t:12.6f} {res.lap_time_s:12.6f} "
                  f"{(lap_t - res.lap_time_s) / res.lap_time_s:10.2e} "
                  f"{np.max(np.abs(v_t - res.speed_mps) / res.speed_mps):10.2e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
