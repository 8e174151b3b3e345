"""The model's inputs (MODEL.md §1): car families and their configurations, tracks, how a
problem is posed (SpeedOptions) and the lap model; the units and constants they are stated in."""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Literal

import numpy as np

from .errors import ModelError
from .geometry import LineGeometry, _frozen, resample

G_MPS2 = 9.81
SPEED_CAP_MPS = 300.0
MAIN = "Main"
SLICK_GRIP = 2.0
SPOILER_DOWNFORCE_KG_PER_M = 1.0
KMH_PER_MPS = 3.6  # the one place the unit is defined; km/h only at the edges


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
    drag_coeff_kg_per_m: float = 0.0  # optional, project TOML only (MODEL.md §7)
    power_kw: float | None = None  # optional, project TOML only

    def configurations(self) -> list[CarConfig]:
        """Every (tire, spoiler) combination, Main first."""
        return [self.configure(t, s) for t in self.tire_options for s in self.spoiler_options]

    def configure(self, tires: str = MAIN, spoiler: str = MAIN) -> CarConfig:
        """The configuration with these options (names matched case-insensitively)."""
        tires = _pick_option(tires, self.tire_options, f"{self.name} tires")
        spoiler = _pick_option(spoiler, self.spoiler_options, f"{self.name} spoiler")
        grip = self.tire_grip if tires == MAIN else max(self.tire_grip, SLICK_GRIP)
        downforce = self.downforce_coeff_kg_per_m + (0.0 if spoiler == MAIN else SPOILER_DOWNFORCE_KG_PER_M)
        return CarConfig(self.name, tires, spoiler, self.mass_kg, grip, self.braking_decel_mps2,
                         self.accel_mps2, downforce, self.width_m, self.drag_coeff_kg_per_m,
                         None if self.power_kw is None else self.power_kw * 1e3)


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
    drag_coeff_kg_per_m: float = 0.0  # the car's own k_d, used by `lap_options`
    power_w: float | None = None

    def lap_options(self, drag_coeff_kg_per_m: float | None = None, power_w: float | None = None,
                    **options: Any) -> SpeedOptions:
        """SpeedOptions for the lap-time problem with this car's own drag and power unless given."""
        drag = self.drag_coeff_kg_per_m if drag_coeff_kg_per_m is None else drag_coeff_kg_per_m
        power = self.power_w if power_w is None else power_w
        accel = bool(options.pop("accel_limited", True))
        return SpeedOptions(accel_limited=accel, drag_coeff_kg_per_m=drag, power_w=power if accel else None,
                            **options)

    @property
    def label(self) -> str:
        """`Car [tires/spoiler]`, e.g. for tables."""
        return f"{self.car} [{self.tires}/{self.spoiler}]"


@dataclass(frozen=True)
class Track:
    """A racing line (the path) with optional centerline band. Positions in metres.

    `geometry`: None (the points are the line: three-point curvature, chords), or the curve the
    points were sampled from (`resampled`: the spline's curvature and arc lengths, MODEL.md §2);
    it describes `racing_line_m` and must be replaced with it."""

    name: str
    racing_line_m: np.ndarray
    surface_grip: float = 1.0
    road_width_m: float = float("nan")
    centerline_m: np.ndarray | None = None
    width_right_m: np.ndarray | None = None
    width_left_m: np.ndarray | None = None
    closed: bool = False
    source: str = ""
    geometry: LineGeometry | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "racing_line_m", _frozen(self.racing_line_m))
        if self.geometry is not None:
            defect = self.geometry.defect(len(self.racing_line_m))
            if defect is not None:
                raise ModelError(f"track {self.name!r}: geometry field {defect[0]!r} entry {defect[1]}: {defect[2]}")
        for name in ("centerline_m", "width_right_m", "width_left_m"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, _frozen(getattr(self, name)))


def resampled(track: Track, n_points: int, closed: bool | None = None) -> Track:
    """The track with its racing line resampled to n_points by a smooth spline (closed: a
    periodic one; `closed` overrides the track's own flag, e.g. to study a seed line as a lap),
    carrying the spline's curvature and arc lengths (`geometry.resample`) to every method.

    :param track: any Track
    :param n_points: points of the new racing line (>= 3), shape (n_points, 2) [m]
    :param closed: None (the track's own flag), or force open / closed"""
    is_closed = track.closed if closed is None else closed
    points, geometry = resample(track.racing_line_m, n_points, is_closed)
    return replace(track, racing_line_m=points, geometry=geometry)


StartCondition = Literal["free", "at_most", "exactly"]


@dataclass(frozen=True)
class SpeedOptions:
    """How the problem is posed. Drag, power and combined grip are the lap-time extensions of
    MODEL.md §7 (every method solves them; off by default)."""

    accel_limited: bool = False
    closed: bool | None = None  # None: take it from the track
    start: StartCondition = "free"
    initial_speed_mps: float | None = None
    speed_cap_mps: float = SPEED_CAP_MPS
    drag_coeff_kg_per_m: float = 0.0  # k_d = ½·rho·c_x·A, drag force = k_d v² [N]
    power_w: float | None = None  # work on a segment <= P × time on it (accel-limited problems)
    combined_grip: bool = False  # friction ellipse with downforce-scaled normal load, MODEL.md §7

    def __post_init__(self) -> None:
        def finite(name: str, value: float | None, low: float, strict: bool) -> None:
            if value is None:
                return
            ok = math.isfinite(value) and (value > low if strict else value >= low)
            if not ok:
                raise ModelError(f"{name} must be a finite number {'>' if strict else '>='} {low:g}, got {value!r}")
        finite("initial_speed_mps", self.initial_speed_mps, 0.0, False)
        finite("speed_cap_mps", self.speed_cap_mps, 0.0, True)
        finite("drag_coeff_kg_per_m", self.drag_coeff_kg_per_m, 0.0, False)
        finite("power_w", self.power_w, 0.0, True)
        if self.start not in ("free", "at_most", "exactly"):
            raise ModelError(f"unknown start condition {self.start!r}; valid: free, at_most, exactly")
        if self.start != "free" and self.initial_speed_mps is None:
            raise ModelError(f"start condition {self.start!r} needs an initial speed >= 0")
        if self.power_w is not None and not self.accel_limited:
            raise ModelError("a power limit needs acceleration limits (accel_limited=True): MODEL.md §7")


@dataclass(frozen=True)
class LapModel:
    """The lap-time problem's model beyond the car (MODEL.md §7), the same for every car of a run:
    drag k_d [kg/m], power P [W] (None: each car's own) and combined grip, with acceleration
    limits. The defaults, stated here once: k_d = ½ rho c_x A for rho 1.2 kg/m³, c_x 0.33 and
    A 2.0 m²; a 300 kW engine; the friction ellipse."""

    drag_coeff_kg_per_m: float = 0.4
    power_w: float | None = 300e3
    combined_grip: bool = True

    def options(self, config: CarConfig, **options: Any) -> SpeedOptions:
        """The SpeedOptions of the lap problem for `config` (further SpeedOptions fields as keywords)."""
        return config.lap_options(drag_coeff_kg_per_m=self.drag_coeff_kg_per_m, power_w=self.power_w,
                                  combined_grip=self.combined_grip, **options)

    def record(self) -> dict[str, Any]:
        """How reports state it: drag [kg/m], power [kW], combined grip, accel-limited."""
        return {"drag_coeff_kg_per_m": self.drag_coeff_kg_per_m,
                "power_kw": None if self.power_w is None else self.power_w / 1e3,
                "combined_grip": self.combined_grip, "accel_limited": True}


def check_car(car: CarConfig) -> None:
    """Raise ModelError naming the first field of `car` the model cannot use."""
    for label, value, strict in (("mass_kg", car.mass_kg, True), ("tire_grip_total", car.tire_grip_total, True),
                                 ("braking_decel_mps2", car.braking_decel_mps2, False),
                                 ("accel_mps2", car.accel_mps2, False),
                                 ("downforce_coeff_kg_per_m", car.downforce_coeff_kg_per_m, False)):
        if not math.isfinite(value) or not (value > 0 if strict else value >= 0):
            raise ModelError(f"{car.label}: {label} must be a finite number {'>' if strict else '>='} 0, got {value}")
