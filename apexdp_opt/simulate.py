"""Forward simulation from a chosen initial speed (MODEL.md §4)."""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .dp import safe_target_mps
from .geometry import EPS
from .errors import ModelError
from .model import KMH_PER_MPS, SpeedProblem

FAIL_MARGIN_MPS = 0.1 / KMH_PER_MPS
TARGET_TOL_MPS = 1e-6
COAST_OUT_S = 2.0


@dataclass(frozen=True)
class Frame:
    """The car at one racing-line point."""

    index: int
    x_m: float
    y_m: float
    speed_mps: float
    local_limit_mps: float
    target_mps: float
    curvature_per_m: float
    accel_mps2: float
    state: str  # "Braking", "Accelerating", "Coasting", "Finished", "Failed", "Stalled"
    elapsed_s: float
    lateral_accel_mps2: float
    downforce_n: float


@dataclass(frozen=True)
class SimulationResult:
    """Frames plus a summary. `total_time_s` includes the 2 s coast-out on failure."""

    frames: list[Frame]
    success: bool
    failed_index: int | None
    message: str
    total_time_s: float  # inf when stalled
    dp0_mps: float
    initial_speed_mps: float
    state: str = "completed"  # "completed", "failed" (too fast) or "stalled" (standing, cannot accelerate)


def simulate(problem: SpeedProblem, initial_speed_mps: float) -> SimulationResult:
    """Drive the line from `initial_speed_mps`, braking/accelerating toward the DP target.

    A closed lap also drives the closing segment back to point 0.

    :param problem: the problem (n points); its DP target is safe_target_mps(problem)
    :param initial_speed_mps: the start speed [m/s], finite and >= 0
    :returns: a SimulationResult: success, the state it ended in ("ok", "braking", ..., "failed",
        "stalled"), failed_index (the point where a too-fast car leaves its limit, else None),
        total_time_s [s] and one frame per point (speed [m/s], time [s], state)
    :raises ModelError: a NaN, infinite or negative initial speed"""
    if not (initial_speed_mps >= 0 and math.isfinite(initial_speed_mps)):
        raise ModelError(f"initial speed must be a finite number >= 0 m/s, got {initial_speed_mps}")
    limit = problem.local_limit_mps()
    dp = safe_target_mps(problem)
    d, kappa, xy, n = problem.segment_length_m, problem.curvature_per_m, problem.xy_m, problem.n
    beta, alpha, c = problem.braking_decel_mps2, problem.accel_mps2, problem.downforce_coeff_kg_per_m
    v, elapsed, frames = float(initial_speed_mps), 0.0, []
    for i in range(n):
        has_next = i < len(d)
        target = float(dp[(i + 1) % n]) if has_next else float(limit[i])
        if v > limit[i] + FAIL_MARGIN_MPS:
            frames.append(Frame(i, xy[i, 0], xy[i, 1], v, limit[i], target, kappa[i], 0.0, "Failed", elapsed,
                                v * v * kappa[i], c * v * v))
            return SimulationResult(frames, False, i,
                                    f"failed at point {i}: {v * KMH_PER_MPS:.2f} km/h is above the local limit "
                                    f"{limit[i] * KMH_PER_MPS:.2f} km/h", elapsed + COAST_OUT_S, float(dp[0]),
                                    float(initial_speed_mps), "failed")
        v = min(v, float(limit[i]))
        if not has_next:
            frames.append(Frame(i, xy[i, 0], xy[i, 1], v, limit[i], target, kappa[i], 0.0, "Finished", elapsed,
                                v * v * kappa[i], c * v * v))
            break
        a, state = 0.0, "Coasting"
        if v > target + TARGET_TOL_MPS:
            state = "Braking"
            a = float(np.clip((target**2 - v**2) / (2 * d[i]), -beta, 0.0)) if d[i] > EPS else 0.0
        elif v < target - TARGET_TOL_MPS:
            state = "Accelerating"
            a = float(np.clip((target**2 - v**2) / (2 * d[i]), 0.0, alpha)) if d[i] > EPS else 0.0
        frames.append(Frame(i, xy[i, 0], xy[i, 1], v, limit[i], target, kappa[i], a, state, elapsed,
                            v * v * kappa[i], c * v * v))
        v_next = float(np.sqrt(max(0.0, v * v + 2 * a * d[i])))
        if state == "Accelerating":
            v_next = min(v_next, target)
        mean = 0.5 * (v + v_next)
        if mean <= EPS:  # standing still with nothing to move the car: MODEL.md §4's 0 s would hide it
            frames[-1] = replace(frames[-1], state="Stalled")
            return SimulationResult(frames, False, i, f"stalled at point {i}: the car stands still and cannot "
                                    f"accelerate (accel {alpha:g} m/s²); the run never ends", math.inf,
                                    float(dp[0]), float(initial_speed_mps), "stalled")
        elapsed += d[i] / mean
        v = v_next
    if problem.closed:
        frames.append(Frame(n, xy[0, 0], xy[0, 1], v, limit[0], float(dp[0]), kappa[0], 0.0, "Finished", elapsed,
                            v * v * kappa[0], c * v * v))
    return SimulationResult(frames, True, None, "completed the line", elapsed, float(dp[0]),
                            float(initial_speed_mps))
