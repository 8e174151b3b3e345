"""Forward simulation from a chosen initial speed (MODEL.md §4)."""
from __future__ import annotations

import math
from collections.abc import Callable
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


# A step: (the point i, the speed v there [m/s], the target at the next point [m/s]) ->
# (the net acceleration over segment i [m/s²], the speed at the next point [m/s])
Step = Callable[[int, float, float], tuple[float, float]]


@dataclass(frozen=True)
class Drive:
    """What the simulation reads of a car on a line: per point the local limit and the safe target
    (the braking-only DP) [m/s]; the braking and driving steps (Step); the downforce at a speed [N]
    (NaN where the car does not model it); the driving limit in words (for a stalled car)."""

    limit_mps: np.ndarray
    target_mps: np.ndarray
    brake: Step
    drive: Step
    downforce_n: Callable[[float], float]
    drive_text: str


def simulate(problem: SpeedProblem, initial_speed_mps: float) -> SimulationResult:
    """Drive the line from `initial_speed_mps`, braking/accelerating toward the DP target.

    A closed lap also drives the closing segment back to point 0.

    :param problem: the problem (n points); its DP target is safe_target_mps(problem)
    :param initial_speed_mps: the start speed [m/s], finite and >= 0
    :returns: a SimulationResult: success, the state it ended in ("ok", "braking", ..., "failed",
        "stalled"), failed_index (the point where a too-fast car leaves its limit, else None),
        total_time_s [s] and one frame per point (speed [m/s], time [s], state)
    :raises ModelError: a NaN, infinite or negative initial speed"""
    d = problem.segment_length_m
    beta, alpha, c = problem.braking_decel_mps2, problem.accel_mps2, problem.downforce_coeff_kg_per_m

    def clipped(lo: float, hi: float) -> Step:  # MODEL.md §4: the acceleration toward the target, clipped
        def step(i: int, v: float, target: float) -> tuple[float, float]:
            a = float(np.clip((target**2 - v**2) / (2 * d[i]), lo, hi)) if d[i] > EPS else 0.0
            return a, float(np.sqrt(max(0.0, v * v + 2 * a * d[i])))
        return step

    drive = Drive(problem.local_limit_mps(), safe_target_mps(problem), clipped(-beta, 0.0), clipped(0.0, alpha),
                  lambda v: c * v * v, f"accel {alpha:g} m/s²")
    return drive_line(drive, problem.xy_m, d, problem.curvature_per_m, problem.closed, initial_speed_mps)


def drive_line(drive: Drive, xy: np.ndarray, d: np.ndarray, kappa: np.ndarray, closed: bool,
               initial_speed_mps: float) -> SimulationResult:
    """The forward simulation (MODEL.md §4) of any car (Drive) on a line of points xy [m] with
    segment lengths d [m] (n closed, n - 1 open) and curvature κ [1/m]: see simulate.
    :raises ModelError: a NaN, infinite or negative initial speed"""
    if not (initial_speed_mps >= 0 and math.isfinite(initial_speed_mps)):
        raise ModelError(f"initial speed must be a finite number >= 0 m/s, got {initial_speed_mps}")
    limit, dp, force = drive.limit_mps, drive.target_mps, drive.downforce_n
    n = len(xy)
    v, elapsed, frames = float(initial_speed_mps), 0.0, []
    for i in range(n):
        has_next = i < len(d)
        target = float(dp[(i + 1) % n]) if has_next else float(limit[i])
        if v > limit[i] + FAIL_MARGIN_MPS:
            frames.append(Frame(i, xy[i, 0], xy[i, 1], v, limit[i], target, kappa[i], 0.0, "Failed", elapsed,
                                v * v * kappa[i], force(v)))
            return SimulationResult(frames, False, i,
                                    f"failed at point {i}: {v * KMH_PER_MPS:.2f} km/h is above the local limit "
                                    f"{limit[i] * KMH_PER_MPS:.2f} km/h", elapsed + COAST_OUT_S, float(dp[0]),
                                    float(initial_speed_mps), "failed")
        v = min(v, float(limit[i]))
        if not has_next:
            frames.append(Frame(i, xy[i, 0], xy[i, 1], v, limit[i], target, kappa[i], 0.0, "Finished", elapsed,
                                v * v * kappa[i], force(v)))
            break
        a, state, v_next = 0.0, "Coasting", v
        if v > target + TARGET_TOL_MPS:
            state = "Braking"
            a, v_next = drive.brake(i, v, target)
        elif v < target - TARGET_TOL_MPS:
            state = "Accelerating"
            a, v_next = drive.drive(i, v, target)
            v_next = min(v_next, target)
        frames.append(Frame(i, xy[i, 0], xy[i, 1], v, limit[i], target, kappa[i], a, state, elapsed,
                            v * v * kappa[i], force(v)))
        mean = 0.5 * (v + v_next)
        if mean <= EPS:  # standing still with nothing to move the car: MODEL.md §4's 0 s would hide it
            frames[-1] = replace(frames[-1], state="Stalled")
            return SimulationResult(frames, False, i, f"stalled at point {i}: the car stands still and cannot "
                                    f"accelerate ({drive.drive_text}); the run never ends", math.inf,
                                    float(dp[0]), float(initial_speed_mps), "stalled")
        elapsed += d[i] / mean
        v = v_next
    if closed:
        frames.append(Frame(n, xy[0, 0], xy[0, 1], v, limit[0], float(dp[0]), kappa[0], 0.0, "Finished", elapsed,
                            v * v * kappa[0], force(v)))
    return SimulationResult(frames, True, None, "completed the line", elapsed, float(dp[0]),
                            float(initial_speed_mps))
