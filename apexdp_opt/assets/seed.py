"""The original ApexDP seed layout (`Cars/<car>/spec.txt`, `Tracks/<k>/...`), read with the
original loader's rules (and what the GUI kept beside the physics)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import AssetError
from ..model import MAIN, CarFamily, Track
from .assetset import AssetSet
from .text import _check_points, _checked, _number, _read_text, read_points

def _nonempty(path: Path) -> list[tuple[int, str]]:
    return [(i, s.strip()) for i, s in enumerate(_read_text(path).splitlines(), 1) if s.strip()]


SEED_CAR_LINES = ("tire option", "tire button x y", "spoiler option", "spoiler button x y", "width_m",
                  "name", "mass_kg", "tire_grip", "braking_decel_mps2", "accel_mps2", "downforce_coeff_kg_per_m")


def _pair(text: str, path: Path, line: int, field: str) -> list[float]:
    parts = text.split()
    if len(parts) != 2:
        raise AssetError(path, f"expected two numbers 'x y', got {text!r}", line, field)
    return [_number(p, path, line, field) for p in parts]


def load_seed_car(path: Path) -> tuple[CarFamily, dict]:
    """One seed spec.txt; returns the family and its GUI-only fields."""
    lines = _nonempty(path)
    if len(lines) < len(SEED_CAR_LINES):
        last = lines[-1][0] if lines else 0
        raise AssetError(path, f"truncated: {len(lines)} of {len(SEED_CAR_LINES)} lines", last + 1,
                         SEED_CAR_LINES[len(lines)])
    if len(lines) > len(SEED_CAR_LINES):
        raise AssetError(path, f"unexpected extra line {lines[len(SEED_CAR_LINES)][1]!r}",
                         lines[len(SEED_CAR_LINES)][0])
    (l1, tire), (l2, tbtn), (l3, spoiler), (l4, sbtn) = lines[:4]
    for line, option, field in ((l1, tire, SEED_CAR_LINES[0]), (l3, spoiler, SEED_CAR_LINES[2])):
        if option.lower() == MAIN.lower():  # the base configuration is always there: it would repeat
            raise AssetError(path, f"option {option!r} repeats the base configuration {MAIN!r}", line, field)
    gui = {"tire_button_xy": _pair(tbtn, path, l2, SEED_CAR_LINES[1]),
           "spoiler_button_xy": _pair(sbtn, path, l4, SEED_CAR_LINES[3])}
    nums = {f: _checked(_number(t, path, ln, f), path, ln, f)
            for (ln, t), f in zip(lines[4:], SEED_CAR_LINES[4:], strict=True) if f != "name"}
    family = CarFamily(name=lines[5][1], tire_options=(MAIN,) + (() if tire == "None" else (tire,)),
                       spoiler_options=(MAIN,) + (() if spoiler == "None" else (spoiler,)), **nums)
    return family, gui


def load_seed_track(folder: Path) -> tuple[Track, dict]:
    """One seed track folder (TrackSpec.txt + RacingPoints.txt); returns the track and its
    GUI-only image anchors."""
    path = folder / "TrackSpec.txt"
    lines = _nonempty(path)
    if len(lines) < 3:
        raise AssetError(path, "truncated: needs name, road width, surface grip", (lines[-1][0] + 1) if lines else 1,
                         ("name", "road_width_m", "surface_grip")[len(lines)])
    name, (lw, width_text) = lines[0][1], lines[1]
    rest = lines[2:]
    # the original loader also accepts the two anchors before the grip
    anchors_first = len(rest[0][1].split()) == 2
    if anchors_first:
        anchors, (lg, grip_text), points = rest[:2], rest[2], rest[3:]
    else:
        (lg, grip_text), rest = rest[0], rest[1:]
        anchors, points = (rest[:2], rest[2:]) if _are_anchors(rest) else ([], rest)
    width = _checked(_number(width_text, path, lw, "road_width_m"), path, lw, "road_width_m")
    grip = _checked(_number(grip_text, path, lg, "surface_grip"), path, lg, "surface_grip")
    gui = {"image_anchors": [_pair(t, path, ln, "image anchor x y") for ln, t in anchors]}
    if anchors and len(points) < 3:
        raise AssetError(path, f"lines {anchors[0][0]} and {anchors[1][0]} were taken as the GUI's image anchors "
                               f"(x y in [0,1]); {len(points)} centerline points remain, at least 3 are needed",
                         points[-1][0] if points else anchors[-1][0], "centerline x y")
    center = np.array([_pair(t, path, ln, "centerline x y") for ln, t in points]).reshape(-1, 2)
    _check_points(center, [ln for ln, _ in points], path, closed=False)
    racing = read_points(folder / "RacingPoints.txt", header=False)
    half = np.full(len(center), width / 2)
    return Track(name=name, racing_line_m=racing, surface_grip=grip, road_width_m=width, centerline_m=center,
                 width_right_m=half, width_left_m=half, source=str(folder)), gui


def _are_anchors(rows: list[tuple[int, str]]) -> bool:
    """Whether the two lines after the grip are the optional image anchors (x y in [0,1]) or the
    first centerline points. One rule: they are anchors when both lie in [0,1]² and, read as
    points, they would not continue the centerline: a segment longer than 3x the line's median
    spacing or a turn of more than 90° where they meet it. (Both seed tracks' anchors fail the
    continuation test by far: jumps of 9x and 5.2x the median spacing.)"""
    if len(rows) < 5 or not all(_in_unit_square(t) for _, t in rows[:2]):
        return False
    try:
        pts = np.array([[float(v) for v in t.split()] for _, t in rows[:64]])
    except ValueError:
        return True  # the centerline parser names the bad line
    if pts.ndim != 2 or pts.shape[1] != 2:
        return True
    seg = np.diff(pts, axis=0)
    length = np.hypot(seg[:, 0], seg[:, 1])
    spacing = float(np.median(length[2:]))
    turns_back = [float(np.dot(seg[k], seg[k + 1])) <= 0 for k in (0, 1)]
    return bool(np.any(length[:2] > 3 * spacing) or any(turns_back))


def _in_unit_square(text: str) -> bool:
    try:
        x, y = (float(p) for p in text.split())
    except ValueError:
        return False
    return 0 <= x <= 1 and 0 <= y <= 1


def load_seed_with_gui(directory: Path) -> tuple[AssetSet, dict[str, dict]]:
    """Seed folder: cars sorted by folder name, tracks by folder number."""
    cars_dir, tracks_dir = directory / "Cars", directory / "Tracks"
    for folder in (cars_dir, tracks_dir):
        if not folder.is_dir():
            raise AssetError(directory, f"not a seed folder: {folder.name}/ is missing (expected Cars/ and Tracks/)")
    car_files = sorted(p / "spec.txt" for p in cars_dir.iterdir() if p.is_dir())
    track_dirs = sorted((p for p in tracks_dir.iterdir() if p.is_dir()),
                        key=lambda p: (not p.name.isdigit(), int(p.name) if p.name.isdigit() else 0, p.name))
    if not car_files or not track_dirs:
        raise AssetError(directory, "seed folder has no cars or no tracks")
    gui: dict[str, dict] = {}
    cars, tracks = [], []
    for f in car_files:
        car, g = load_seed_car(f)
        cars.append(car)
        gui[car.name] = g
    for d in track_dirs:
        track, g = load_seed_track(d)
        tracks.append(track)
        gui[track.name] = g
    return AssetSet(tuple(cars), tuple(tracks), str(directory)), gui


def load_seed(directory: Path) -> AssetSet:
    return load_seed_with_gui(directory)[0]
