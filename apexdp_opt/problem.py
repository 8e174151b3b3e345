"""The one problem definition every method consumes (MODEL.md §2, §5, §7): a `SpeedProblem` is
built once from (car configuration, track, options); DP, Clarabel and IPOPT each translate it and
return a `SpeedProfile` (apexdp_opt.result)."""
from __future__ import annotations

import math
import weakref
from dataclasses import dataclass, replace
from typing import Any, TypeAlias

import numpy as np

from .errors import ModelError
from .geometry import EPS, curvature_per_m, line_defect, path_distance_m, segment_lengths_m
from .inputs import G_MPS2, CarConfig, SpeedOptions, Track, _frozen, check_car

# The §7 rows below are written once for every backend: a float, a numpy array, a CasADi or a
# CVXPY expression all pass through the same arithmetic.
Expr: TypeAlias = Any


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
    # True: segment lengths and curvature are the sampled curve's own (a resampled line's spline,
    # MODEL.md §2), not the three-point values of xy_m, so a certificate must carry them
    curve_geometry: bool = False

    def __post_init__(self) -> None:
        for name in ("xy_m", "segment_length_m", "curvature_per_m"):
            object.__setattr__(self, name, _frozen(getattr(self, name)))

    # --- sizes and indices -------------------------------------------------------------
    @property
    def n(self) -> int:
        """Number of racing-line points."""
        return len(self.curvature_per_m)

    @property
    def closed(self) -> bool:
        """A closed lap: the last point joins the first."""
        return bool(self.options.closed)

    @property
    def seg_from(self) -> np.ndarray:
        """Index of each segment's first point (i)."""
        return np.arange(len(self.segment_length_m))

    @property
    def seg_to(self) -> np.ndarray:
        """Index of each segment's second point (j = i + 1, wrapping on a closed lap)."""
        j = np.arange(1, len(self.segment_length_m) + 1)
        if self.closed:
            j[-1] = 0
        return j

    @property
    def distance_m(self) -> np.ndarray:
        """Distance along the line at each point [m], 0 at point 0."""
        return path_distance_m(self.segment_length_m, self.n)

    # --- physics shortcuts -------------------------------------------------------------
    @property
    def mass_kg(self) -> float:
        """Car mass m [kg]."""
        return self.car.mass_kg

    @property
    def downforce_coeff_kg_per_m(self) -> float:
        """Downforce coefficient C [kg/m]: downforce C v² [N]."""
        return self.car.downforce_coeff_kg_per_m

    @property
    def braking_decel_mps2(self) -> float:
        """Braking limit beta [m/s²]."""
        return self.car.braking_decel_mps2

    @property
    def accel_mps2(self) -> float:
        """Driving limit alpha [m/s²]."""
        return self.car.accel_mps2

    @property
    def speed_cap_mps(self) -> float:
        """The speed cap V_cap [m/s] on every point."""
        return self.options.speed_cap_mps

    # --- canonical squared-speed rows (MODEL.md §5) -------------------------------------
    @property
    def downforce_relief_per_m(self) -> float:
        """mu C / m [1/m]: how much downforce lowers the curvature the lateral row sees."""
        return self.grip * self.downforce_coeff_kg_per_m / self.mass_kg

    @property
    def lateral_coeff_per_m(self) -> np.ndarray:
        """kappa_i - mu C / m [1/m]: lateral row is  b_i · coeff_i <= mu g  where coeff_i > EPS."""
        return self.curvature_per_m - self.downforce_relief_per_m

    @property
    def lateral_rhs_mps2(self) -> float:
        """mu g [m/s²]: right side of the lateral row."""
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
        return None if self.options.start == "free" or v0 is None else float(v0) ** 2

    @property
    def has_extensions(self) -> bool:
        """Drag, power or combined grip (MODEL.md §7): the DP is a heuristic there."""
        o = self.options
        return o.drag_coeff_kg_per_m > 0 or self.has_power or o.combined_grip

    # --- MODEL.md §7, stated once. Plain arithmetic: numpy arrays and CasADi expressions alike;
    # the convex builds take coefficients of the affine rows by evaluating them (see `affine`).
    @property
    def drag_share(self) -> np.ndarray:
        """delta_k = k_d d_k / m [-] per segment: how much of the segment's kinetic-energy change
        drag takes. The discretisation needs delta < 1 (checked by build_problem)."""
        return self.options.drag_coeff_kg_per_m * self.segment_length_m / self.mass_kg

    def longitudinal_m2ps2(self, b_from: Expr, b_to: Expr, seg: Any = slice(None), length_m: Expr | None = None) -> Expr:
        """2 d_k F_k / m [m²/s²] on segment k: F_k = m (b_j - b_i)/(2 d_k) + k_d (b_i + b_j)/2 is the
        tyre force with drag at the mean squared speed. Without drag: b_j - b_i. `length_m`: the
        segments' lengths d as an expression (a line being optimised, apexdp_opt.line.nlp) instead
        of the problem's own."""
        delta = self.drag_share[seg] if length_m is None else self.options.drag_coeff_kg_per_m * length_m / self.mass_kg
        return b_to * (1 + delta) - b_from * (1 - delta)

    def tyre_force_n(self, b_from: Expr, b_to: Expr, seg: Any = slice(None)) -> Expr:
        """F_k [N]: the tyre's longitudinal force on segment k (positive driving)."""
        return self.mass_kg * self.longitudinal_m2ps2(b_from, b_to, seg) / (2 * self.segment_length_m[seg])

    @property
    def normal_load_slope(self) -> float:
        """C / (m g) [s²/m²]: how much each unit of squared speed adds to N / (m g). Stated once:
        the ellipse amplifies any rounding difference near its edge, so every route (the loads,
        the DP's ellipse share in apexdp_opt._kernels) uses this same number."""
        return self.downforce_coeff_kg_per_m / (self.mass_kg * G_MPS2)

    def normal_load_ratio(self, b: Expr) -> Expr:
        """N(b) / (m g) = 1 + C b / (m g): normal load with downforce over weight."""
        return 1 + self.normal_load_slope * b

    def lateral_load_ratio(self, b: Expr, curvature_per_m: Expr) -> Expr:
        """Y / (mu m g) = kappa b / (mu g): lateral demand over the grip of the car's weight,
        as (kappa / (mu g))·b (see normal_load_slope)."""
        return (curvature_per_m / self.lateral_rhs_mps2) * b

    def lateral_usage(self, b: Expr, curvature_per_m: Expr) -> Expr:
        """Y / (mu N): the lateral share of the friction ellipse (1 on the pure-lateral limit)."""
        return self.lateral_load_ratio(b, curvature_per_m) / self.normal_load_ratio(b)

    def ellipse_excess(self, accel_mps2: Expr, limit_mps2: float, b: Expr, curvature_per_m: Expr) -> Expr:
        """(a/limit)² + (Y/(mu m g))² - (N/mg)² <= 0: the friction ellipse ||((g/limit) F, Y/mu)|| <= N
        divided by m g, with a = max(0, ±F)/m the braking or driving use."""
        s, r = self.normal_load_ratio(b), self.lateral_load_ratio(b, curvature_per_m)
        return (accel_mps2 / limit_mps2) ** 2 + r * r - s * s

    @property
    def has_power(self) -> bool:
        """The power row is on (a power limit with acceleration limits)."""
        return self.options.accel_limited and self.options.power_w is not None

    def power_rhs_m2ps2(self, time_s: Expr) -> Expr:
        """Right side of the power row in longitudinal units: F_k d_k <= P t_k  <=>
        longitudinal_m2ps2 <= 2 P t_k / m."""
        power_w = self.options.power_w
        assert power_w is not None, "power_rhs_m2ps2 needs options.power_w"
        return 2 * power_w * time_s / self.mass_kg

    def segment_time_s(self, v_from: Expr, v_to: Expr, seg: Any = slice(None), length_m: Expr | None = None) -> Expr:
        """t_k = 2 d_k / (v_i + v_j) [s]: uniform acceleration on the segment (`length_m` as in
        longitudinal_m2ps2)."""
        return 2 * (self.segment_length_m[seg] if length_m is None else length_m) / (v_from + v_to)

    def limit_sq(self) -> np.ndarray:
        """L_i² [m²/s²]: mu g / (kappa_i - mu C/m) at cornering points (kappa_i > EPS and
        kappa_i - mu C/m > EPS), else V_cap²; never above V_cap² (the convex box 0 <= b <= V_cap²
        bounds every point, so L is capped the same way)."""
        from ._kernels import limit_sq_into  # compiled: one pass instead of numpy's eight

        u = np.empty(self.n)
        limit_sq_into(self.curvature_per_m, self.downforce_relief_per_m, self.lateral_rhs_mps2,
                      self.speed_cap_mps ** 2, u)
        return u

    def local_limit_mps(self) -> np.ndarray:
        """L_i [m/s]: the local speed limit, sqrt of `limit_sq`."""
        return np.sqrt(self.limit_sq())

    def upper_bound_sq(self) -> np.ndarray:
        """U_i: the per-point bound on b_i (`limit_sq`), with the start bound folded into U_0."""
        u = self.limit_sq()
        if self.start_bound_sq is not None:
            u[0] = min(u[0], self.start_bound_sq)
        return u

    def lap_time_s(self, speed_mps: np.ndarray) -> float:
        """Σ 2 d_k / (v_from + v_to) [s] (segment_time_s summed, compensated: apexdp_opt._kernels,
        the one lap-time route of every method); inf when the car stands still on a segment."""
        from ._kernels import lap_time_s

        return float(lap_time_s(np.ascontiguousarray(speed_mps, dtype=float), self.segment_length_m, self.closed))

    @property
    def label(self) -> str:
        """`Car [tires/spoiler] on Track`."""
        return f"{self.car.label} on {self.track_name}"


# A line's geometry (its defect check, segment lengths and curvature), computed once per racing-line
# array and open/closed: compare.py builds each case's problem for every option set and once more
# for its figures, and at 10^7 points one geometry costs ~2.6 s. Keyed by the array's identity
# (Track keeps its racing line as a read-only array) and dropped with it.
_GEOMETRY: dict[tuple[int, bool, bool], tuple[weakref.ref, tuple[int, str] | None, np.ndarray, np.ndarray]] = {}


def _geometry(xy: np.ndarray, closed: bool,
              points_only: bool = False) -> tuple[tuple[int, str] | None, np.ndarray, np.ndarray]:
    """(line_defect, segment lengths, curvature) of a line; lengths and curvature read-only
    (`points_only`: the defect alone, for a line that carries its own geometry)."""
    key = (id(xy), closed, points_only)
    hit = _GEOMETRY.get(key)
    if hit is not None and hit[0]() is xy:
        return hit[1], hit[2], hit[3]
    defect = line_defect(xy, closed)
    d, kappa = (np.empty(0), np.empty(0)) if defect is not None or points_only else (
        _frozen(segment_lengths_m(xy, closed)), _frozen(curvature_per_m(xy, closed)))
    if not xy.flags.writeable:  # only a frozen line can be trusted to stay the same
        _GEOMETRY[key] = (weakref.ref(xy, lambda _: _GEOMETRY.pop(key, None)), defect, d, kappa)
    return defect, d, kappa


def track_geometry(track: Track, closed: bool) -> tuple[np.ndarray, np.ndarray]:
    """(segment lengths [m], curvature [1/m]) of the track's line driven open or as a closed lap:
    its sampled curve's own geometry, else the points' chords and three-point curvature; the points
    checked as a drivable line either way.
    :raises ModelError: naming the track and the point it rejects"""
    xy = np.asarray(track.racing_line_m, dtype=float)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise ModelError(f"track {track.name!r}: racing line must be an array of (x, y) points")
    if track.geometry is None:
        defect, d, kappa = _geometry(xy, closed)
    else:  # a sampled curve's own geometry; the points are still checked as a drivable line
        defect = _geometry(xy, closed, points_only=True)[0]
        if defect is None:
            try:
                d, kappa = track.geometry.for_path(closed)
            except ValueError as exc:
                raise ModelError(f"track {track.name!r}: {exc}") from None
    if defect is not None:
        raise ModelError(f"track {track.name!r}: racing line point {defect[0]}: {defect[1]}")
    return d, kappa


def build_problem(car: CarConfig, track: Track, options: SpeedOptions | None = None) -> SpeedProblem:
    """Geometry and limits of (car, track, options), checked for values the model rejects.

    :param car: one configuration (mass [kg], grip [-], beta, alpha [m/s²], C [kg/m])
    :param track: its racing line, shape (n, 2) [m], and surface grip
    :param options: how the problem is posed (default: braking only, free start)
    :returns: a SpeedProblem with segment_length_m shape (n - 1,) open or (n,) closed [m] and
        curvature_per_m shape (n,) [1/m]; a line's geometry is computed once per track array
    :raises ModelError: naming the track, point or field the model rejects"""
    options = options or SpeedOptions()
    closed = track.closed if options.closed is None else options.closed
    if closed != options.closed:
        options = replace(options, closed=closed)
    xy = np.asarray(track.racing_line_m, dtype=float)
    d, kappa = track_geometry(track, closed)
    check_car(car)
    if not (track.surface_grip > 0 and math.isfinite(track.surface_grip)):
        raise ModelError(f"track {track.name!r}: surface_grip must be a finite number > 0, got {track.surface_grip}")
    if options.combined_grip and not (car.braking_decel_mps2 > 0 and car.accel_mps2 > 0):
        raise ModelError(f"{car.label}: combined grip needs braking and acceleration limits > 0")
    drag_bound = car.mass_kg / float(np.max(d))
    if not options.drag_coeff_kg_per_m < drag_bound:
        # beyond it the discretised braking row (1 - k d/m) b_i <= ... changes sign: drag alone
        # would stop the car within the segment, which the one-segment model cannot represent
        raise ModelError(f"drag_coeff_kg_per_m = {options.drag_coeff_kg_per_m:g} is not below m / d_max = "
                         f"{drag_bound:.6g} kg/m for {car.label} on {track.name!r} (longest segment "
                         f"{np.max(d):.6g} m): resample the line finer or lower the drag")
    return SpeedProblem(car=car, track_name=track.name, options=options, xy_m=xy, segment_length_m=d,
                        curvature_per_m=kappa, grip=car.tire_grip_total * track.surface_grip,
                        curve_geometry=track.geometry is not None)


def build_problems(cars: list[CarConfig], track: Track, options: SpeedOptions | None = None) -> list[SpeedProblem]:
    """One problem per car configuration on one track, the geometry computed and checked once
    (what `solve_dp_batch` and `apexdp table` use).

    :param cars: the configurations, in order
    :param track: the track they share (racing line shape (n, 2) [m])
    :param options: the options they share (default: braking only, free start)
    :returns: one SpeedProblem per car, sharing one read-only geometry (as build_problem)
    :raises ModelError: as build_problem, naming the car"""
    if not cars:
        return []
    first = build_problem(cars[0], track, options)
    out = [first]
    for car in cars[1:]:
        check_car(car)
        if first.options.drag_coeff_kg_per_m >= car.mass_kg / float(np.max(first.segment_length_m)) or (
                first.options.combined_grip and not (car.braking_decel_mps2 > 0 and car.accel_mps2 > 0)):
            out.append(build_problem(car, track, options))  # the full check names the reason
            continue
        out.append(replace(first, car=car, grip=car.tire_grip_total * track.surface_grip))
    return out
