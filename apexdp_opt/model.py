"""Inputs, the one problem definition every method consumes, and the one result type.

MODEL.md §1-2. A `SpeedProblem` is built once from (car configuration, track, options); DP,
Clarabel and IPOPT each translate it and return a `SpeedProfile`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from .errors import ModelError
from .geometry import EPS, curvature_per_m, path_distance_m, resample, segment_lengths_m

G_MPS2 = 9.81
SPEED_CAP_MPS = 300.0
MAIN = "Main"
SLICK_GRIP = 2.0
SPOILER_DOWNFORCE_KG_PER_M = 1.0


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.flags.writeable = False
    return a


@dataclass(frozen=True)
class CarFamily:
    """A car with its option lists. Option effects: MODEL.md §1."""

    name: str
    width_m: float
    mass_kg: float
    tire_grip: float
    braking_decel_mps2: float
    accel_mps2: float
    downforce_coeff_kg_per_m: float
    tire_options: tuple[str, ...] = (MAIN,)
    spoiler_options: tuple[str, ...] = (MAIN,)

    def configurations(self) -> list["CarConfig"]:
        """Every (tire, spoiler) combination, Main first."""
        return [self.configure(t, s) for t in self.tire_options for s in self.spoiler_options]

    def configure(self, tires: str = MAIN, spoiler: str = MAIN) -> "CarConfig":
        """The configuration with these options (names matched case-insensitively)."""
        tires = _pick_option(tires, self.tire_options, f"{self.name} tires")
        spoiler = _pick_option(spoiler, self.spoiler_options, f"{self.name} spoiler")
        grip = self.tire_grip if tires == MAIN else max(self.tire_grip, SLICK_GRIP)
        downforce = self.downforce_coeff_kg_per_m + (0.0 if spoiler == MAIN else SPOILER_DOWNFORCE_KG_PER_M)
        return CarConfig(self.name, tires, spoiler, self.mass_kg, grip, self.braking_decel_mps2,
                         self.accel_mps2, downforce, self.width_m)


def _pick_option(name: str, options: tuple[str, ...], what: str) -> str:
    for o in options:
        if o.lower() == name.lower():
            return o
    raise ModelError(f"unknown {what} option {name!r}; valid: {', '.join(options)}")


@dataclass(frozen=True)
class CarConfig:
    """One configuration of a car: the numbers the physics uses."""

    car: str
    tires: str
    spoiler: str
    mass_kg: float
    tire_grip_total: float
    braking_decel_mps2: float
    accel_mps2: float
    downforce_coeff_kg_per_m: float
    width_m: float = 2.0

    @property
    def label(self) -> str:
        return f"{self.car} [{self.tires}/{self.spoiler}]"


@dataclass(frozen=True)
class Track:
    """A racing line (the path) with optional centerline band. Positions in metres."""

    name: str
    racing_line_m: np.ndarray
    surface_grip: float = 1.0
    road_width_m: float = float("nan")
    centerline_m: np.ndarray | None = None
    width_right_m: np.ndarray | None = None
    width_left_m: np.ndarray | None = None
    closed: bool = False
    source: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "racing_line_m", _frozen(self.racing_line_m))
        for name in ("centerline_m", "width_right_m", "width_left_m"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, _frozen(getattr(self, name)))


def resampled(track: Track, n_points: int, closed: bool | None = None) -> Track:
    """The track with its racing line resampled to n_points by a smooth spline (closed: a
    periodic one; `closed` overrides the track's own flag, e.g. to study a seed line as a lap)."""
    is_closed = track.closed if closed is None else closed
    return replace(track, racing_line_m=resample(track.racing_line_m, n_points, is_closed))


StartCondition = Literal["free", "at_most", "exactly"]


@dataclass(frozen=True)
class SpeedOptions:
    """How the problem is posed. Drag, power and combined grip are the extensions that no convex
    formulation covers (dp and ipopt only; off by default)."""

    accel_limited: bool = False
    closed: bool | None = None  # None: take it from the track
    start: StartCondition = "free"
    initial_speed_mps: float | None = None
    speed_cap_mps: float = SPEED_CAP_MPS
    drag_coeff_kg_per_m: float = 0.0  # ½·rho·c_x·A, drag force = k v² [N]
    power_w: float | None = None
    combined_grip: bool = False  # friction ellipse, MODEL.md §7 (see SpeedProblem.grip_scale)

    def __post_init__(self) -> None:
        if self.start != "free" and (self.initial_speed_mps is None or not self.initial_speed_mps >= 0):
            raise ModelError(f"start condition {self.start!r} needs an initial speed >= 0")
        if self.drag_coeff_kg_per_m < 0 or (self.power_w is not None and not self.power_w > 0):
            raise ModelError("drag coefficient must be >= 0 and power > 0")


@dataclass(frozen=True)
class SpeedProblem:
    """The canonical problem (MODEL.md §2, §5): per-point lateral rows and per-segment
    braking/acceleration rows, in squared-speed form, plus everything needed to report.

    Segment k joins point `seg_from[k]` to `seg_to[k]` (open: k -> k+1; closed: wraps).
    """

    car: CarConfig
    track_name: str
    options: SpeedOptions
    xy_m: np.ndarray
    segment_length_m: np.ndarray
    curvature_per_m: np.ndarray
    grip: float

    def __post_init__(self) -> None:
        for name in ("xy_m", "segment_length_m", "curvature_per_m"):
            object.__setattr__(self, name, _frozen(getattr(self, name)))

    # --- sizes and indices -------------------------------------------------------------
    @property
    def n(self) -> int:
        return len(self.curvature_per_m)

    @property
    def closed(self) -> bool:
        return bool(self.options.closed)

    @property
    def seg_from(self) -> np.ndarray:
        return np.arange(len(self.segment_length_m))

    @property
    def seg_to(self) -> np.ndarray:
        return (self.seg_from + 1) % self.n

    @property
    def distance_m(self) -> np.ndarray:
        return path_distance_m(self.segment_length_m, self.n)

    # --- physics shortcuts -------------------------------------------------------------
    @property
    def mass_kg(self) -> float:
        return self.car.mass_kg

    @property
    def downforce_coeff_kg_per_m(self) -> float:
        return self.car.downforce_coeff_kg_per_m

    @property
    def braking_decel_mps2(self) -> float:
        return self.car.braking_decel_mps2

    @property
    def accel_mps2(self) -> float:
        return self.car.accel_mps2

    @property
    def speed_cap_mps(self) -> float:
        return self.options.speed_cap_mps

    # --- canonical squared-speed rows (MODEL.md §5) -------------------------------------
    @property
    def lateral_coeff_per_m(self) -> np.ndarray:
        """kappa_i - mu C / m [1/m]: lateral row is  b_i · coeff_i <= mu g  where coeff_i > EPS."""
        return self.curvature_per_m - self.grip * self.downforce_coeff_kg_per_m / self.mass_kg

    @property
    def lateral_rhs_mps2(self) -> float:
        return self.grip * G_MPS2

    @property
    def cornering(self) -> np.ndarray:
        """Points where the lateral row is active (kappa > EPS and coefficient > EPS)."""
        return (self.curvature_per_m > EPS) & (self.lateral_coeff_per_m > EPS)

    @property
    def braking_rhs_m2ps2(self) -> np.ndarray:
        """2 beta d_k: b_from - b_to <= this."""
        return 2.0 * self.braking_decel_mps2 * self.segment_length_m

    @property
    def accel_rhs_m2ps2(self) -> np.ndarray:
        """2 alpha d_k: b_to - b_from <= this (only when options.accel_limited)."""
        return 2.0 * self.accel_mps2 * self.segment_length_m

    @property
    def start_bound_sq(self) -> float | None:
        """Upper bound on b_0 from the start condition, or None when free."""
        v0 = self.options.initial_speed_mps
        return None if self.options.start == "free" else float(v0) ** 2

    @property
    def has_extensions(self) -> bool:
        o = self.options
        return o.drag_coeff_kg_per_m > 0 or o.power_w is not None or o.combined_grip

    # --- combined grip (MODEL.md §7); plain arithmetic so that CasADi expressions work too ---
    def grip_scale(self, b):
        """(m g + C b) / (m g): normal load over weight at squared speed b. With combined grip the
        longitudinal limits are beta·scale and alpha·scale, the lateral one mu (g + C b/m)."""
        return 1 + self.downforce_coeff_kg_per_m * b / (self.mass_kg * G_MPS2)

    def lateral_usage(self, b, curvature_per_m):
        """a_y / a_y,max = b kappa / (mu (g + C b / m)): the lateral share of the friction ellipse."""
        return b * curvature_per_m / (self.grip * (G_MPS2 + self.downforce_coeff_kg_per_m * b / self.mass_kg))

    def local_limit_mps(self) -> np.ndarray:
        """L_i = sqrt(mu g / (kappa_i - mu C/m)) at cornering points, else V_cap; never above
        V_cap (the convex box 0 <= b <= V_cap² bounds every point, so we cap L the same way)."""
        coeff = self.lateral_coeff_per_m
        with np.errstate(divide="ignore"):
            lat = np.where(self.cornering, np.sqrt(self.lateral_rhs_mps2 / np.where(self.cornering, coeff, 1.0)), np.inf)
        return np.minimum(lat, self.speed_cap_mps)

    def upper_bound_sq(self) -> np.ndarray:
        """U_i: the per-point bound on b_i, with the start bound folded into U_0."""
        u = self.local_limit_mps() ** 2
        if self.start_bound_sq is not None:
            u[0] = min(u[0], self.start_bound_sq)
        return u

    def lap_time_s(self, speed_mps: np.ndarray) -> float:
        """Σ 2 d_k / (v_from + v_to) [s]: uniform acceleration on each segment."""
        vsum = speed_mps[self.seg_from] + speed_mps[self.seg_to]
        with np.errstate(divide="ignore"):
            return float(np.sum(np.where(self.segment_length_m > 0, 2.0 * self.segment_length_m / vsum, 0.0)))

    @property
    def label(self) -> str:
        return f"{self.car.label} on {self.track_name}"


def build_problem(car: CarConfig, track: Track, options: SpeedOptions | None = None) -> SpeedProblem:
    """Geometry and limits of (car, track, options), checked for values the model rejects."""
    options = options or SpeedOptions()
    closed = track.closed if options.closed is None else options.closed
    if closed != options.closed:
        options = replace(options, closed=closed)
    xy = np.asarray(track.racing_line_m, dtype=float)
    if xy.ndim != 2 or xy.shape[1] != 2 or len(xy) < 3:
        raise ModelError(f"track {track.name!r}: racing line needs at least 3 points (x, y)")
    if not np.all(np.isfinite(xy)):
        raise ModelError(f"track {track.name!r}: racing line has non-finite coordinates")
    for label, value in (("mass_kg", car.mass_kg), ("tire_grip_total", car.tire_grip_total),
                         ("surface_grip", track.surface_grip)):
        if not value > 0 or not math.isfinite(value):
            raise ModelError(f"{car.label}/{track.name}: {label} must be positive, got {value}")
    for label, value in (("braking_decel_mps2", car.braking_decel_mps2), ("accel_mps2", car.accel_mps2),
                         ("downforce_coeff_kg_per_m", car.downforce_coeff_kg_per_m)):
        if not value >= 0 or not math.isfinite(value):
            raise ModelError(f"{car.label}: {label} must be >= 0, got {value}")
    if options.combined_grip and not (car.braking_decel_mps2 > 0 and car.accel_mps2 > 0):
        raise ModelError(f"{car.label}: combined grip needs braking and acceleration limits > 0")
    return SpeedProblem(car=car, track_name=track.name, options=options, xy_m=xy,
                        segment_length_m=segment_lengths_m(xy, closed),
                        curvature_per_m=curvature_per_m(xy, closed),
                        grip=car.tire_grip_total * track.surface_grip)


Status = Literal["solved", "inaccurate", "infeasible", "failed"]


@dataclass(frozen=True)
class SpeedProfile:
    """Result of any method on a SpeedProblem (cf. scipy's OptimizeResult).

    `speed_mps` is the optimal profile for P_time; for P_max only `speed_mps[0]` is the answer
    (the rest is one feasible profile). `solver_status` is the solver's own status string.
    """

    method: str
    problem: Literal["max", "time"]
    status: Status
    message: str
    speed_mps: np.ndarray | None
    lap_time_s: float | None
    build_time_s: float = 0.0
    solve_time_s: float = 0.0
    solver_status: str = ""
    iterations: int | None = None
    primal_residual: float | None = None
    dual_residual: float | None = None
    objective: float | None = None
    extras: dict = field(default_factory=dict)

    @property
    def success(self) -> bool:
        """Only an exact solve counts; 'inaccurate' is reported, not passed off as a result."""
        return self.status == "solved"

    @property
    def initial_speed_mps(self) -> float | None:
        return None if self.speed_mps is None else float(self.speed_mps[0])
