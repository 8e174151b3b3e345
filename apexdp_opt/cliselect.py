"""What a command's flags select: the assets, the track (named, a bare points file, or a TUMFTM
circuit), the car configuration and the SpeedProblem with its options; the flags that say so,
shared by the `apexdp` commands (apexdp_opt.cli)."""
from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .assets import AssetSet, load_assets, load_bare_line, load_tumftm, match_tumftm
from .cliargs import number, positive_int
from .errors import ApexError
from .geometry import ROUNDING_WARN, band_check, rounding_share
from .methods import METHODS
from .model import KMH_PER_MPS as KMH
from .model import MAIN, SpeedProblem, Track, build_problem, resampled, track_geometry
from .tables.car import TableCar


def selection_args(p: argparse.ArgumentParser, car: bool = True) -> None:
    p.add_argument("--assets", type=Path, help="asset folder (project or seed format); default: built-in")
    p.add_argument("--track", help="track name (case-insensitive, unambiguous prefix)")
    p.add_argument("--racing-line", type=Path, help="bare points file (x y per line) instead of a named track")
    p.add_argument("--surface-grip", type=number(0.0, low_open=True),
                   help="surface grip for --racing-line/--racetracks (default 1.0; named tracks carry their own)")
    p.add_argument("--racetracks", type=Path, help="TUMFTM racetrack-database folder (closed laps)")
    if car:
        p.add_argument("--car", help="car name (case-insensitive, unambiguous prefix)")
        p.add_argument("--tires", default=MAIN)
        p.add_argument("--spoiler", default=MAIN)
    p.add_argument("--json", action="store_true", help="machine-readable output")


def problem_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--method", choices=METHODS, default="dp")
    p.add_argument("--warm-start", action="store_true", help="ipopt: start from the DP profile")
    p.add_argument("--vs", choices=[m for m in METHODS if m != "dp"],
                   help="with --method dp: also solve with this method and report the DP's gap to it")
    physics_args(p)


def physics_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--resample", type=positive_int, metavar="N",
                   help="resample the racing line to N points (smooth spline; periodic on a closed lap)")
    p.add_argument("--accel-limited", action="store_true", help="add the acceleration limit (forward pass)")
    p.add_argument("--closed", action="store_true", help="treat the line as a closed lap")
    p.add_argument("--initial-speed-kmh", type=number(0.0), help="start exactly at this speed")
    p.add_argument("--drag-coeff", type=number(0.0), help="drag k = ½ rho c_x A [kg/m] (default: the car's own, else 0)")
    p.add_argument("--power-kw", type=number(0.0, low_open=True),
                   help="power limit [kW], needs --accel-limited (default: the car's own, else none)")
    p.add_argument("--combined-grip", action="store_true", help="friction ellipse, MODEL.md §7")


def _need(value: str | None, flag: str) -> str:
    if value is None:
        raise ApexError(f"{flag} is required")
    return value


def select_track(args: argparse.Namespace, assets: AssetSet) -> Track:
    grip = 1.0 if args.surface_grip is None else args.surface_grip
    if args.racing_line is not None:
        return load_bare_line(args.racing_line, grip, closed=bool(getattr(args, "closed", False)))
    if args.surface_grip is not None:
        raise ApexError("--surface-grip applies to --racing-line and --racetracks only; a named track has its own")
    if args.racetracks is not None:
        track = load_tumftm(args.racetracks, match_tumftm(args.racetracks, _need(args.track, "--track")), grip)
        band = band_check(track)
        if band.get("points_outside", 0) > len(track.racing_line_m) // 2:  # another circuit's file, most likely
            sys.stderr.write(f"apexdp: warning: {track.name}: {band['points_outside']} of {len(track.racing_line_m)} "
                             f"racing-line points lie outside the track's band (up to {band['max_excess_m']:.1f} m): "
                             "is it this circuit's raceline? (apexdp check-track)\n")
        return track
    return assets.track(_need(args.track, "--track"))


def _warn_if_rounding_matters(problem: SpeedProblem) -> None:
    """A line taken as given, so dense that its coordinates' rounding moves its three-point
    curvature (MODEL.md §2), gets a warning, once, on stderr."""
    if problem.curve_geometry:
        return  # a resampled line carries the spline's own curvature
    share = rounding_share(problem.xy_m, problem.segment_length_m, problem.curvature_per_m, problem.closed)
    if share > ROUNDING_WARN:
        sys.stderr.write(f"apexdp: warning: {problem.track_name}: points this dense ({problem.n}) carry their coordinates' "
                         f"rounding into the three-point curvature (median {share:.1e} of it at the corners, over "
                         f"{ROUNDING_WARN:g}); give the coarser source line with --resample N, which takes the "
                         "spline's own curvature (MODEL.md §2)\n")


def select_problem(args: argparse.Namespace) -> tuple[AssetSet, SpeedProblem]:
    assets, _, problem = select_case(args)
    return assets, problem


def select_case(args: argparse.Namespace) -> tuple[AssetSet, Track, SpeedProblem]:
    """The assets, the track (resampled when --resample N is given) and the problem the flags name."""
    assets = load_assets(args.assets)
    car = assets.car(_need(args.car, "--car")).configure(args.tires, args.spoiler)
    track = select_track(args, assets)
    if getattr(args, "resample", None) is not None:
        track = resampled(track, args.resample, closed=True if getattr(args, "closed", False) else None)
    v0 = getattr(args, "initial_speed_kmh", None)
    accel = getattr(args, "accel_limited", False)
    if getattr(args, "power_kw", None) is not None and not accel:
        raise ApexError("--power-kw needs --accel-limited (the power row limits driving: MODEL.md §7)")
    if getattr(args, "warm_start", False) and getattr(args, "method", None) != "ipopt":
        raise ApexError(f"--warm-start applies to --method ipopt only, not {args.method}")
    if getattr(args, "vs", None) is not None and getattr(args, "method", None) != "dp":
        raise ApexError(f"--vs compares the dp with another method; it needs --method dp, not {args.method}")
    power = getattr(args, "power_kw", None)
    options = car.lap_options(
        accel_limited=accel, drag_coeff_kg_per_m=getattr(args, "drag_coeff", None),
        power_w=None if power is None else power * 1e3,
        closed=True if getattr(args, "closed", False) else None,
        start="free" if v0 is None else "exactly", initial_speed_mps=None if v0 is None else v0 / KMH,
        combined_grip=getattr(args, "combined_grip", False))
    problem = build_problem(car, track, options)
    _warn_if_rounding_matters(problem)
    return assets, track, problem


def select_problem_and_track(args: argparse.Namespace) -> tuple[SpeedProblem, Track]:
    assets, problem = select_problem(args)
    return problem, select_track(args, assets)


# --- a car given as tables (MODEL.md §12) on a command that also takes the seed car --------------
def table_car_args(p: argparse.ArgumentParser) -> None:
    """--table-car and --friction-map: the car as tables instead of --car (profile, safe-speed,
    simulate, certify)."""
    p.add_argument("--table-car", metavar="NAME|FILE",
                   help="a car given as tables (MODEL.md §12): a built-in name or a .toml/.json file "
                        "(assets/README.md) instead of --car; the lap model is §12's")
    p.add_argument("--friction-map", type=Path,
                   help="with --table-car: friction factor along the line (a column mu per point, or s_m, mu)")


@dataclass(frozen=True)
class TableCase:
    """A table car on a line: curvature κ [1/m], segment lengths d [m] (n closed, n - 1 open) and
    the friction factor per point (the track's surface grip times --friction-map)."""

    car: TableCar
    track: Track
    kappa: np.ndarray
    d: np.ndarray
    friction: np.ndarray
    closed: bool

    @property
    def label(self) -> str:
        return f"{self.track.name} / {self.car.name}"


# the seed car's flags (and their defaults) that a table car does not take
SEED_ONLY = (("car", None), ("tires", MAIN), ("spoiler", MAIN), ("accel_limited", False), ("power_kw", None),
             ("drag_coeff", None), ("combined_grip", False), ("vs", None), ("warm_start", False))


def select_table_case(args: argparse.Namespace) -> TableCase:
    """The --table-car case the flags name (the track as select_case takes it).
    :raises ApexError: a seed-car flag beside --table-car, or a track the table car cannot drive"""
    from .assets import table_car

    given = [f"--{k.replace('_', '-')}" for k, default in SEED_ONLY if getattr(args, k, default) != default]
    if given:
        raise ApexError(f"{', '.join(given)} describe the seed car; --table-car's file holds the whole car "
                        "(drag and machines included) and always drives MODEL.md §12's lap model")
    return table_case(table_car(args.table_car), args)


def table_case(car: TableCar, args: argparse.Namespace) -> TableCase:
    """`car` on the track the flags name (--resample, --closed, --friction-map as they say)."""
    from .tables.car import read_friction

    track = select_track(args, load_assets(args.assets))
    closed = True if getattr(args, "closed", False) else track.closed
    if getattr(args, "resample", None) is not None:
        track = resampled(track, args.resample, closed=closed)
    d, kappa = track_geometry(track, closed)
    friction = np.full(len(kappa), track.surface_grip)
    if args.friction_map is not None:
        s = np.concatenate([[0.0], np.cumsum(d)])[:len(kappa)]
        friction = friction * read_friction(args.friction_map, s, float(np.sum(d)))
    return TableCase(car, track, kappa, d, friction, closed)
