"""Continuous references (tests/test_continuum.py, experiments/variant.py): the §7 car's lap
times in closed form where the continuous optimum has one, and the observed order and Richardson
estimate of a sequence of discrete lap times.

Continuous model (combined grip, downforce): the lateral limit L² = mu g / (1/R - mu C/m); along a
straight the friction ellipse with no lateral demand gives F <= m alpha (1 + w b) driving and
m beta (1 + w b) braking, w = C/(m g): db/ds = 2 alpha (1 + w b) out of a corner, -2 beta (1 + w b)
into the next.
"""
from __future__ import annotations

import math

import numpy as np

from .model import G_MPS2, CarConfig


def lateral_limit_sq(car: CarConfig, radius_m: float) -> float:
    """L² [m²/s²] on a circle of radius R with downforce."""
    mu, c, m = car.tire_grip_total, car.downforce_coeff_kg_per_m, car.mass_kg
    return mu * G_MPS2 / (1 / radius_m - mu * c / m)


def time_on_exponential_branch(b0: float, k: float, inv_w: float, length_m: float) -> float:
    """∫_0^length ds / sqrt(b(s)) for b(s) = (b0 + 1/w) e^{k s} - 1/w (db/ds = k (1 + w b)):
    (2 / (k sqrt(1/w))) [arctan(sqrt(b(s) w))]_0^length."""
    a = b0 + inv_w
    u0, u1 = math.sqrt(a - inv_w), math.sqrt(a * math.exp(k * length_m) - inv_w)
    root = math.sqrt(inv_w)
    return 2 / (k * root) * (math.atan(u1 / root) - math.atan(u0 / root))


def stadium_lap_s(car: CarConfig, straight_m: float, radius_m: float) -> float:
    """Two straights and two semicircles: the arcs at L, each straight driving out of one arc and
    braking into the next; the branches meet where alpha s = beta (S - s)."""
    w = car.downforce_coeff_kg_per_m / (car.mass_kg * G_MPS2)
    l2, alpha, beta = lateral_limit_sq(car, radius_m), car.accel_mps2, car.braking_decel_mps2
    meet = beta * straight_m / (alpha + beta)
    straight = (time_on_exponential_branch(l2, 2 * alpha * w, 1 / w, meet)
                + time_on_exponential_branch(l2, 2 * beta * w, 1 / w, straight_m - meet))
    return 2 * math.pi * radius_m / math.sqrt(l2) + 2 * straight


def orders(spacings: list[float] | np.ndarray, errors: list[float]) -> np.ndarray:
    """The observed order between consecutive spacings: log(e1/e2) / log(h1/h2)."""
    e, h = np.abs(errors), np.asarray(spacings)
    return np.log(e[:-1] / e[1:]) / np.log(h[:-1] / h[1:])


def richardson(values: list[float], ratio: float, order: float) -> tuple[float, float]:
    """(estimate, error estimate) of the limit from the last two values at spacings h·ratio, h."""
    coarse, fine = values[-2], values[-1]
    step = (fine - coarse) / (ratio ** order - 1)
    return fine + step, abs(step)




def stadium_points(straight_m: float, radius_m: float, spacing_m: float) -> np.ndarray:
    """Two straights joined by two exact semicircles, sampled on the curve every ~spacing_m
    (closed; the first straight starts at (0, -R))."""
    perimeter = 2 * straight_m + 2 * math.pi * radius_m
    n = int(round(perimeter / spacing_m))
    out = np.empty((n, 2))
    for k, s in enumerate(np.arange(n) * perimeter / n):
        if s < straight_m:
            out[k] = (s, -radius_m)
        elif s < straight_m + math.pi * radius_m:
            a = (s - straight_m) / radius_m - math.pi / 2
            out[k] = (straight_m + radius_m * math.cos(a), radius_m * math.sin(a))
        elif s < 2 * straight_m + math.pi * radius_m:
            out[k] = (straight_m - (s - straight_m - math.pi * radius_m), radius_m)
        else:
            a = (s - 2 * straight_m - math.pi * radius_m) / radius_m + math.pi / 2
            out[k] = (radius_m * math.cos(a), radius_m * math.sin(a))
    return out
