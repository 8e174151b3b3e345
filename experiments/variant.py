"""Study: does a §7 variant with each segment's ellipse on its mean squared speed and mean
curvature converge faster than §7 (ellipse at the segment's exit for braking, entry for driving)?

    python experiments/variant.py            # the analytic cases, §7 and the variant side by side

The variant stays an exact SOCP: each ellipse row ||(share_k, kappa_bar_k b_bar_k / (mu g))|| <=
1 + w b_bar_k with b_bar_k = (b_i + b_j)/2, kappa_bar_k = (kappa_i + kappa_j)/2, written here by
rewriting the ellipse rows of the §7 conic build (formulations/conic.py) and solved by Clarabel.
It is a measurement, not a method of the toolkit: the DP's steps would become implicit in the
unknown end (its share depends on both ends) and the NLP would need its own rows before the
variant could be offered (issue 22's condition), so no certificate is made here: Clarabel's
`Solved` objective is reported as it is.
"""
from __future__ import annotations

import math
import sys

import clarabel
import numpy as np
import scipy.sparse as sp
from scipy.integrate import solve_ivp

from apexdp_opt import Track, build_problem, load_assets
from apexdp_opt.formulations.clarabel_direct import clarabel_cones
from apexdp_opt.formulations.common import CLARABEL_SETTINGS
from apexdp_opt.formulations.conic import ConicProblem, build
from apexdp_opt.model import G_MPS2, LapModel, SpeedProblem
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


def lap_time(problem: SpeedProblem, variant: bool) -> tuple[float, str]:
    conic = build(problem, "time")
    a = mean_ellipse(problem, conic) if variant else conic.a
    config = clarabel.DefaultSettings()
    config.verbose = False
    for key, value in CLARABEL_SETTINGS.items():
        setattr(config, key, value)
    size = conic.columns["total"]
    sol = clarabel.DefaultSolver(sp.csc_matrix((size, size)), conic.q, a, conic.h, clarabel_cones(conic.cones),
                                 config).solve()
    return float(sol.obj_val), str(sol.status)


def main() -> int:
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
    print(f"{'case':<28} {'h m':>7} {'§7 rel error':>13} {'variant rel error':>18}  statuses")
    for name, exact, spacings, make in cases:
        errors: dict[bool, list[float]] = {False: [], True: []}
        for h in spacings:
            p = make(h)
            results = {v: lap_time(p, v) for v in (False, True)}
            for v, (t, _) in results.items():
                errors[v].append((t - exact) / exact)
            print(f"{name:<28} {h:7.3f} {errors[False][-1]:13.3e} {errors[True][-1]:18.3e}  "
                  f"{results[False][1]}, {results[True][1]}")
        print(f"{'':<28} observed orders: §7 {np.round(orders(spacings, errors[False]), 2).tolist()}, variant "
              f"{np.round(orders(spacings, errors[True]), 2).tolist()}")
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
