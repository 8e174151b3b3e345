"""Reading and writing cars and tracks.

Three sources: the project's own format (`assets/`, documented in assets/README.md), the
original ApexDP seed layout (`Cars/<car>/spec.txt`, `Tracks/<k>/...`), and TUMFTM
racetrack-database CSVs (closed laps). Every error names the file, the line and the field.
"""
from __future__ import annotations

import json
import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from .errors import AssetError, ModelError
from .geometry import line_defect
from .model import MAIN, CarConfig, CarFamily, Track

BUILTIN_ASSETS = Path(__file__).resolve().parent.parent / "assets"
CAR_FIELDS = ("width_m", "mass_kg", "tire_grip", "braking_decel_mps2", "accel_mps2", "downforce_coeff_kg_per_m")
POSITIVE = {"width_m", "mass_kg", "tire_grip", "road_width_m", "surface_grip", "power_kw"}


# --- numbers and points --------------------------------------------------------------------
def _number(text: str, path: Path, line: int, field: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise AssetError(path, f"expected a number, got {text!r}", line, field) from None
    if not math.isfinite(value):
        raise AssetError(path, f"value must be finite, got {text!r}", line, field)
    return value


def _checked(value: float, path: Path, line: int | None, field: str) -> float:
    if field in POSITIVE and not value > 0:
        raise AssetError(path, f"must be positive, got {value}", line, field)
    if field not in POSITIVE and not value >= 0:
        raise AssetError(path, f"must be >= 0, got {value}", line, field)
    return value


def _check_points(xy: np.ndarray, lines: list[int], path: Path, closed: bool) -> np.ndarray:
    """The geometry module's rule (MODEL.md §2), with the point mapped back to its line."""
    defect = line_defect(xy, closed)
    if defect is not None:
        k, reason = defect
        raise AssetError(path, reason, lines[k] if 0 <= k < len(lines) else (lines[-1] if lines else None), "x y")
    return xy


def _fields(line: str) -> list[str]:
    """A row's fields: comma-separated when the row has a comma, else whitespace-separated."""
    return [p.strip() for p in line.split(",")] if "," in line else line.split()


def read_points(path: Path, columns: tuple[str, ...] = ("x_m", "y_m"), closed: bool = False,
                header: bool | None = None, positive: tuple[str, ...] = ()) -> np.ndarray:
    """Rows of numbers from a CSV (comma) or whitespace file, exactly len(columns) per row.

    Lines starting with '#' are comments and a UTF-8 BOM is stripped. The first row is a header
    when none of its fields is a number (`header=None`), always (`True`) or never (`False`).
    Every other field must be a finite number; points are checked by `geometry.line_defect` on
    the first two columns; `positive` columns must be > 0. Returns an array (rows, len(columns)).
    """
    text = _read_text(path)
    rows: list[int] = []
    numbers: list[list[float]] = []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        parts = _fields(line)
        if not rows and header is not False and (header or not any(map(_is_float, parts))):
            header = False
            continue
        header = False
        if len(parts) != len(columns):
            hint = " (decimal commas are not accepted: use '.')" if "," in line and len(parts) > len(columns) else ""
            raise AssetError(path, f"expected {len(columns)} values ({', '.join(columns)}), found {len(parts)}{hint}",
                             lineno, columns[min(len(parts), len(columns) - 1)])
        row = [_number(p, path, lineno, c) for p, c in zip(parts, columns, strict=True)]
        for value, c in zip(row, columns, strict=True):
            if c in positive and not value > 0:
                raise AssetError(path, f"must be positive, got {value}", lineno, c)
        numbers.append(row)
        rows.append(lineno)
    arr = np.array(numbers, dtype=float).reshape(-1, len(columns))
    _check_points(arr[:, :2], rows, path, closed)
    return arr


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _read_text(path: Path) -> str:
    try:
        return Path(path).read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise AssetError(path, "file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise AssetError(path, f"cannot read: {exc}") from None


# --- the asset set -------------------------------------------------------------------------
@dataclass(frozen=True)
class AssetSet:
    """Cars and tracks from one source, with lookups by name."""

    cars: tuple[CarFamily, ...]
    tracks: tuple[Track, ...]
    source: str

    def __post_init__(self) -> None:
        for what, items in (("car", [c.name for c in self.cars]), ("track", [t.name for t in self.tracks])):
            seen: dict[str, str] = {}
            for name in items:
                if name.lower() in seen:
                    raise AssetError(self.source, f"duplicate {what} name {name!r} (also {seen[name.lower()]!r}; "
                                                  f"names are matched case-insensitively)")
                seen[name.lower()] = name

    def car(self, name: str) -> CarFamily:
        """The car family named `name` (case-insensitive, an unambiguous prefix is enough)."""
        by_name = {c.name: c for c in self.cars}
        return by_name[match_name(name, list(by_name), "car")]

    def track(self, name: str) -> Track:
        """The track named `name` (case-insensitive, an unambiguous prefix is enough)."""
        by_name = {t.name: t for t in self.tracks}
        return by_name[match_name(name, list(by_name), "track")]

    def configurations(self) -> list[CarConfig]:
        """Every configuration of every car (24 for the seed cars), Main options first."""
        return [c for family in self.cars for c in family.configurations()]


def match_name(name: str, names: list[str], what: str) -> str:
    """The name matching case-insensitively, exactly or by an unambiguous prefix."""
    key = name.strip().lower()
    exact = [x for x in names if x.lower() == key]
    if exact:
        return exact[0]
    prefix = [x for x in names if x.lower().startswith(key)]
    if len(prefix) == 1:
        return prefix[0]
    raise ModelError(f"{'ambiguous' if prefix else 'unknown'} {what} {name!r}; valid: {', '.join(names)}")


def load_assets(directory: Path | str | None = None) -> AssetSet:
    """Cars and tracks from a project asset folder or a seed folder (detected by layout)."""
    directory = Path(directory) if directory is not None else BUILTIN_ASSETS
    for cars, tracks, loader in (("cars", "tracks", load_project), ("Cars", "Tracks", load_seed)):
        if (directory / cars).is_dir():
            if not (directory / tracks).is_dir():
                raise AssetError(directory, f"has {cars}/ but no {tracks}/ folder")
            return loader(directory)
    raise AssetError(directory, "not an asset folder: expected cars/ and tracks/ (project format) "
                                "or Cars/ and Tracks/ (seed format)")


# --- project format ------------------------------------------------------------------------
def _toml(path: Path) -> tuple[dict, str]:
    text = _read_text(path)
    try:
        return tomllib.loads(text), text
    except tomllib.TOMLDecodeError as exc:
        match = re.search(r"line (\d+)", str(exc))
        raise AssetError(path, f"invalid TOML: {exc}", int(match.group(1)) if match else None) from None


CAR_KEYS = ("name",) + CAR_FIELDS + ("tire_options", "spoiler_options", "drag_coeff_kg_per_m", "power_kw", "seed_gui")
TRACK_KEYS = ("name", "road_width_m", "surface_grip", "closed", "racing_line", "centerline", "centerline_has_widths",
              "seed_gui")


def _line_of(text: str, key: str) -> int | None:
    return next((i for i, s in enumerate(text.splitlines(), 1) if re.match(rf"\s*{re.escape(key)}\s*=", s)), None)


def _check_keys(data: dict, text: str, path: Path, valid: tuple[str, ...]) -> None:
    for key in data:
        if key not in valid:
            raise AssetError(path, f"unknown key; valid keys: {', '.join(valid)}", _line_of(text, key), key)


T = TypeVar("T")


def _field(data: dict, text: str, path: Path, key: str, kind: type[T], default: Any = ...) -> T:
    """A TOML value checked for its type (never coerced: `"false"` is not a bool, 1 is not one)."""
    line = _line_of(text, key)
    if key not in data:
        if default is not ...:
            return default
        raise AssetError(path, "missing field", line, key)
    value = data[key]
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise AssetError(path, f"expected a finite number, got {value!r}", line, key)
        return _checked(float(value), path, line, key)  # type: ignore[return-value]  # kind is float here
    if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
        raise AssetError(path, f"expected a {'boolean (true or false)' if kind is bool else kind.__name__}, "
                               f"got {value!r}", line, key)
    return value


def _name(data: dict, text: str, path: Path) -> str:
    """The `name` field: a string with something in it (an empty name cannot be selected)."""
    name = _field(data, text, path, "name", str)
    if not name.strip():
        raise AssetError(path, "must not be empty", _line_of(text, "name"), "name")
    return name


def load_car_toml(path: Path) -> CarFamily:
    data, text = _toml(path)
    _check_keys(data, text, path, CAR_KEYS)
    values = {k: _field(data, text, path, k, float) for k in CAR_FIELDS}
    options: dict[str, tuple[str, ...]] = {}
    for k in ("tire_options", "spoiler_options"):
        opts: tuple[str, ...] = tuple(_field(data, text, path, k, list, [MAIN]))
        if not opts or opts[0] != MAIN or not all(isinstance(o, str) and o.strip() for o in opts):
            raise AssetError(path, f"must be a list of names starting with {MAIN!r}", _line_of(text, k), k)
        lower = [o.lower() for o in opts]
        dup = next((o for n, o in enumerate(opts) if o.lower() in lower[:n]), None)
        if dup is not None:
            raise AssetError(path, f"duplicate option {dup!r}", _line_of(text, k), k)
        options[k] = opts
    drag = _field(data, text, path, "drag_coeff_kg_per_m", float, 0.0)
    power: float | None = _field(data, text, path, "power_kw", float, None)
    if power is not None and not power > 0:
        raise AssetError(path, f"must be positive, got {power}", _line_of(text, "power_kw"), "power_kw")
    # **values holds the float fields (CAR_FIELDS) and **options the two name lists; mypy checks each
    # against every parameter of CarFamily, so the unpacking needs the ignore
    return CarFamily(name=_name(data, text, path), **values, **options,  # type: ignore[arg-type]
                     drag_coeff_kg_per_m=drag, power_kw=power)


def load_track_dir(directory: Path) -> Track:
    path = directory / "track.toml"
    data, text = _toml(path)
    _check_keys(data, text, path, TRACK_KEYS)
    closed = bool(_field(data, text, path, "closed", bool, False))
    racing = read_points(directory / str(_field(data, text, path, "racing_line", str)), closed=closed)
    width = _field(data, text, path, "road_width_m", float)
    center, right, left = None, None, None
    if "centerline" in data:
        cpath = directory / str(_field(data, text, path, "centerline", str))
        has_widths = _field(data, text, path, "centerline_has_widths", bool, False)
        width_cols = ("w_right_m", "w_left_m") if has_widths else ()
        arr = read_points(cpath, ("x_m", "y_m") + width_cols, closed=closed, positive=width_cols)
        center = arr[:, :2]
        half = np.full(len(center), width / 2)
        right, left = (arr[:, 2], arr[:, 3]) if width_cols else (half, half)
    return Track(name=_name(data, text, path), racing_line_m=racing,
                 surface_grip=_field(data, text, path, "surface_grip", float),
                 road_width_m=width, centerline_m=center, width_right_m=right, width_left_m=left, closed=closed,
                 source=str(directory))


def load_project(directory: Path) -> AssetSet:
    cars = tuple(load_car_toml(p) for p in sorted((directory / "cars").glob("*.toml")))
    tracks = tuple(load_track_dir(p) for p in sorted((directory / "tracks").iterdir()) if (p / "track.toml").exists())
    if not cars or not tracks:
        raise AssetError(directory, "asset folder has no cars or no tracks")
    return AssetSet(cars, tracks, str(directory))


def _toml_value(value: object) -> str:
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    assert isinstance(value, (int, float)), f"_toml_value: {type(value).__name__}"
    return repr(float(value))


def _write_toml(path: Path, header: str, data: dict, tables: dict[str, dict]) -> None:
    lines = [f"# {header}"] + [f"{k} = {_toml_value(v)}" for k, v in data.items()]
    for name, table in tables.items():
        lines += ["", f"[{name}]"] + [f"{k} = {_toml_value(v)}" for k, v in table.items()]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def _write_csv(path: Path, header: str, rows: np.ndarray) -> None:
    # repr gives the shortest text that reads back to the same float
    body = "\n".join(",".join(repr(float(v)) for v in row) for row in rows)
    path.write_text(f"{header}\n{body}\n", encoding="utf-8")


def _slug(name: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", name.lower()).strip("-")


def write_project(assets: AssetSet, out: Path, seed_gui: dict[str, dict] | None = None) -> list[Path]:
    """Write cars and tracks in the project format; returns the files written."""
    seed_gui = seed_gui or {}
    (out / "cars").mkdir(parents=True, exist_ok=True)
    written = []
    for car in assets.cars:
        path = out / "cars" / f"{_slug(car.name)}.toml"
        data = {"name": car.name, **{k: getattr(car, k) for k in CAR_FIELDS},
                "tire_options": list(car.tire_options), "spoiler_options": list(car.spoiler_options)}
        tables = {"seed_gui": seed_gui[car.name]} if car.name in seed_gui else {}
        _write_toml(path, "apexdp-opt car family; format: assets/README.md", data, tables)
        written.append(path)
    for number, track in enumerate(assets.tracks, start=1):
        # the number keeps the seed's track order (Track 1 first) when folders are sorted
        folder = out / "tracks" / f"{number:02d}-{_slug(track.name)}"
        folder.mkdir(parents=True, exist_ok=True)
        data = {"name": track.name, "road_width_m": track.road_width_m, "surface_grip": track.surface_grip,
                "closed": track.closed, "racing_line": "racing_line.csv"}
        _write_csv(folder / "racing_line.csv", "x_m,y_m", track.racing_line_m)
        written.append(folder / "racing_line.csv")
        if track.centerline_m is not None:
            data["centerline"] = "centerline.csv"
            _write_csv(folder / "centerline.csv", "x_m,y_m", track.centerline_m)
            written.append(folder / "centerline.csv")
        tables = {"seed_gui": seed_gui[track.name]} if track.name in seed_gui else {}
        _write_toml(folder / "track.toml", "apexdp-opt track; format: assets/README.md", data, tables)
        written.append(folder / "track.toml")
    return written


# --- seed format ---------------------------------------------------------------------------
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


# --- TUMFTM racetrack-database ---------------------------------------------------------------
def tumftm_names(directory: Path) -> list[str]:
    """Circuit names with both a racing line and a centerline file."""
    race = directory / "racelines"
    if not race.is_dir():
        raise AssetError(directory, "not a TUMFTM racetrack folder: expected racelines/ and tracks/")
    return sorted(p.stem for p in race.glob("*.csv") if (directory / "tracks" / p.name).exists())


def match_tumftm(directory: Path, name: str) -> str:
    """The circuit `name` names (as match_name); a circuit with only one of its two files is
    named with the file it lacks."""
    names = tumftm_names(directory)
    try:
        return match_name(name, names, "circuit")
    except ModelError:
        partial = sorted({p.stem for sub in ("racelines", "tracks") for p in (directory / sub).glob("*.csv")}
                         - set(names))
        found = [x for x in partial if x.lower() == name.strip().lower()]
        if found:
            lacking = next(directory / sub / f"{found[0]}.csv" for sub in ("racelines", "tracks")
                           if not (directory / sub / f"{found[0]}.csv").exists())
            raise AssetError(lacking, f"file not found (circuit {found[0]!r} needs both racelines/ and tracks/)") from None
        raise


def load_tumftm(directory: Path, name: str, surface_grip: float = 1.0) -> Track:
    """A TUMFTM circuit as a closed lap (last point not repeated); grip 1.0 unless given.

    :param directory: the racetrack-database folder, holding racelines/<name>.csv and tracks/<name>.csv
    :param name: the circuit's file stem, e.g. "Monza" (exact; `match_tumftm` resolves prefixes)
    :param surface_grip: mu_surface [-], > 0
    :returns: a closed Track: racing line shape (n, 2) [m], centerline (c, 2) [m] with right and
        left widths (c,) [m]"""
    racing = read_points(directory / "racelines" / f"{name}.csv", closed=True)
    widths = ("w_tr_right_m", "w_tr_left_m")
    band = read_points(directory / "tracks" / f"{name}.csv", ("x_m", "y_m") + widths, closed=True, positive=widths)
    return Track(name=name, racing_line_m=racing, surface_grip=surface_grip,
                 road_width_m=float(np.mean(band[:, 2] + band[:, 3])), centerline_m=band[:, :2],
                 width_right_m=band[:, 2], width_left_m=band[:, 3], closed=True, source=str(directory))


def load_bare_line(path: Path, surface_grip: float = 1.0, closed: bool = False) -> Track:
    """A bare points file (x y per line, optional header) as a track without a band.

    :param path: one `x_m,y_m` (or whitespace-separated) row per point [m]
    :param surface_grip: mu_surface [-], > 0
    :param closed: a closed lap (the last point joins the first; it must not repeat it)
    :returns: a Track whose racing line has shape (n, 2) [m]"""
    racing = read_points(path, closed=closed)
    return Track(name=Path(path).stem, racing_line_m=racing, surface_grip=surface_grip, closed=closed,
                 source=str(path))
