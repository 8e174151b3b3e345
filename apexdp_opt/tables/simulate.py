"""The forward simulation (MODEL.md §4) of a car given as tables (MODEL.md §12): from a chosen
initial speed toward the braking-only DP's target, each segment on §12's rows — driving by the DP's
explicit step at the entry (tyre room under the machine table, then drag), braking by the least
exit speed the braking row allows (the row is implicit in the exit speed: bisection) — and failing
where the car is above a point's lateral limit. The loop is apexdp_opt.simulate's, shared."""
from __future__ import annotations

import math

import numpy as np

from ..simulate import Drive, SimulationResult, drive_line
from .car import TableCar
from .dp import braking_speeds, limits, room, tyre_acceleration

BISECTIONS = 80  # halvings of the braking step's interval: below an ulp of b from any start


def simulate_tables(car: TableCar, xy: np.ndarray, kappa: np.ndarray, d: np.ndarray, closed: bool,
                    initial_speed_mps: float, friction: np.ndarray | None = None) -> SimulationResult:
    """Drive the line (points xy [m], curvature κ [1/m], segment lengths d [m]: n closed, n - 1 open)
    from `initial_speed_mps` [m/s] with table car `car` and a friction factor per point (default 1).
    Frames carry no downforce (NaN: a table car's downforce is inside its g-g-v diagram).
    :raises ModelError: a NaN, infinite or negative initial speed"""
    k = np.abs(np.asarray(kappa, dtype=float))
    mu = np.ones(len(k)) if friction is None else np.asarray(friction, dtype=float)
    tv, ax, axb, ay, mv, ma = car.arrays()
    n, mass, drag, p = len(k), car.mass_kg, car.drag_kg_per_m, car.exponent

    def tyre(i: int, b: float, along: np.ndarray) -> float:
        v = math.sqrt(b)
        return float(room(k[i], mu[i], b, p, float(np.interp(v, tv, along)), float(np.interp(v, tv, ay))))

    def drive(i: int, v: float, target: float) -> tuple[float, float]:
        b, delta = v * v, drag * d[i] / mass
        a = tyre(i, b, ax)
        if len(mv):
            a = min(a, float(np.interp(v, mv, ma)))
        b_next = min(target * target, max(0.0, b * (1 - delta) / (1 + delta) + a * 2 * d[i] / (1 + delta)))
        return (b_next - b) / (2 * d[i]), math.sqrt(b_next)

    def brake(i: int, v: float, target: float) -> tuple[float, float]:
        b, j = v * v, (i + 1) % n

        def row(b_next: float) -> float:  # tyre acceleration + braking room at the exit: >= 0 where allowed
            return float(tyre_acceleration(b, b_next, d[i], mass, drag)) + tyre(j, b_next, axb)

        lo, hi = target * target, b * (1 - drag * d[i] / mass) / (1 + drag * d[i] / mass)  # hi: coasting
        if row(lo) < 0:  # the target is out of reach: the least exit the row allows (coasting meets it)
            for _ in range(BISECTIONS if row(hi) > 0 else 0):
                mid = 0.5 * (lo + hi)
                lo, hi = (lo, mid) if row(mid) >= 0 else (mid, hi)
            lo = hi
        b_next = max(lo, 0.0)
        return (b_next - b) / (2 * d[i]), math.sqrt(b_next)

    limit = np.sqrt(limits(k, mu, car.v_max_mps, tv, ay))
    start = float(np.interp(0.0, tv, ax)) if not len(mv) else min(float(np.interp(0.0, tv, ax)), float(ma[0]))
    table = Drive(limit, braking_speeds(car, k, d, closed, friction), brake, drive, lambda v: math.nan,
                  f"the tables' driving limit at 0 m/s is {start:g} m/s²")
    return drive_line(table, np.asarray(xy, dtype=float), np.asarray(d, dtype=float), np.asarray(kappa, dtype=float),
                      closed, initial_speed_mps)
