"""The project's own asset format (`assets/`, documented in assets/README.md): one TOML file per
car, one folder per track (track.toml and CSV point files); read and written."""
from __future__ import annotations

import json
import math
import re
import tomllib
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from ..errors import AssetError
from ..model import KMH_PER_MPS, MAIN, CarFamily, Track
from ..tables.car import (GGV_BRAKE_COLUMN, GGV_COLUMNS, GGV_GUARD_MPS2, MACHINE_COLUMNS, MACHINES_GUARD_MPS2, TableCar,
                          checked_table)
from .assetset import AssetSet
from .text import _checked, _read_text, read_points

CAR_FIELDS = ("width_m", "mass_kg", "tire_grip", "braking_decel_mps2", "accel_mps2", "downforce_coeff_kg_per_m")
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
    """The line of `key = ...` (TOML) or `"key": ...` (JSON) in text."""
    pattern = rf'\s*({re.escape(key)}\s*=|"{re.escape(key)}"\s*:)'
    return next((i for i, s in enumerate(text.splitlines(), 1) if re.match(pattern, s)), None)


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


TABLE_CAR_KEYS = ("name", "mass_kg", "drag_coeff_kg_per_m", "v_max_kmh", "ggv_exponent", "ggv", "ax_machines")


def _row_lines(text: str, key: str, count: int) -> list[int]:
    """The lines of the `count` rows of array `key` (a row a line, each opening with `[` and a
    number, as write_table_car writes them); the key's own line for every row otherwise."""
    start = _line_of(text, key) or 1
    lines = text.splitlines()
    found = [i for i in range(start, len(lines) + 1) if re.search(r"\[\s*[-+.0-9]", lines[i - 1].split("=", 1)[-1])]
    return found[:count] if len(found) >= count else [start] * count


def _rows(data: dict, text: str, path: Path, key: str, widths: tuple[int, ...]) -> tuple[np.ndarray, list[int]]:
    """Array-of-rows field `key`: every row a list of `widths` numbers (one width for all rows)."""
    rows = _field(data, text, path, key, list)
    lines = _row_lines(text, key, len(rows))
    width = len(rows[0]) if rows and isinstance(rows[0], list) else None
    for k, row in enumerate(rows):
        if not isinstance(row, list) or len(row) != width or width not in widths:
            raise AssetError(path, f"row {k + 1}: expected a list of {' or '.join(map(str, widths))} numbers (the "
                                   f"same for every row), got {row!r}", lines[k], key)
        for value in row:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise AssetError(path, f"row {k + 1}: expected numbers, got {value!r}", lines[k], key)
    return np.array(rows, dtype=float).reshape(len(rows), width or 0), lines


def load_table_car(path: Path | str) -> TableCar:
    """A car as tables (MODEL.md §12) in the project's own format, TOML or JSON (the same keys;
    assets/README.md): name, mass_kg, drag_coeff_kg_per_m (default 0), v_max_kmh, ggv_exponent
    (default 1), ggv (rows v_mps, ax_max_mps2, ay_max_mps2[, ax_brake_max_mps2]) and ax_machines
    (optional; rows v_mps, ax_max_machines_mps2): the columns of TUMFTM's files, a row a line.
    :raises AssetError: naming the file, line and field of the first bad value"""
    path = Path(path)
    if path.suffix not in (".toml", ".json"):
        raise AssetError(path, "a table car file is .toml or .json")
    if path.suffix == ".toml":
        data, text = _toml(path)
    else:
        text = _read_text(path)
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise AssetError(path, f"invalid JSON: {exc.msg}", exc.lineno) from None
        if not isinstance(data, dict):
            raise AssetError(path, "expected a JSON object of the table car's keys", 1)
    _check_keys(data, text, path, TABLE_CAR_KEYS)
    scalars = {k: _field(data, text, path, k, float, default) for k, default in
               (("mass_kg", ...), ("drag_coeff_kg_per_m", 0.0), ("v_max_kmh", ...), ("ggv_exponent", 1.0))}
    for key, ok, what in (("mass_kg", scalars["mass_kg"] > 0, "must be positive"),
                          ("drag_coeff_kg_per_m", scalars["drag_coeff_kg_per_m"] >= 0, "must be >= 0"),
                          ("v_max_kmh", scalars["v_max_kmh"] > 0, "must be positive"),
                          ("ggv_exponent", 1.0 <= scalars["ggv_exponent"] <= 2.0, "must lie in [1, 2]")):
        if not ok:
            raise AssetError(path, f"{what}, got {scalars[key]:g}", _line_of(text, key), key)
    arr, lines = _rows(data, text, path, "ggv", (3, 4))
    ggv = checked_table(str(path), arr, GGV_COLUMNS + ((GGV_BRAKE_COLUMN,) if arr.shape[1] == 4 else ()),
                        GGV_GUARD_MPS2, lines)
    machines = None
    if "ax_machines" in data:
        arr, lines = _rows(data, text, path, "ax_machines", (2,))
        machines = checked_table(str(path), arr, MACHINE_COLUMNS, MACHINES_GUARD_MPS2, lines)
    return TableCar(_name(data, text, path), scalars["mass_kg"], scalars["drag_coeff_kg_per_m"],
                    scalars["v_max_kmh"] / KMH_PER_MPS, scalars["ggv_exponent"], ggv, machines)


def write_table_car(path: Path, car: TableCar, comment: str = "") -> None:
    """`car` in the project's table-car TOML (load_table_car reads it back to the bit); `comment`:
    lines of text written as `#` comments under the header."""
    head = ["# apexdp-opt table car (MODEL.md §12); format: assets/README.md"]
    head += [f"# {line}".rstrip() for line in comment.splitlines()]
    data = {"name": car.name, "mass_kg": car.mass_kg, "drag_coeff_kg_per_m": car.drag_kg_per_m,
            "v_max_kmh": car.v_max_mps * KMH_PER_MPS, "ggv_exponent": car.exponent}
    lines = head + [f"{k} = {_toml_value(v)}" for k, v in data.items()]
    for key, table, columns in (("ggv", car.ggv, GGV_COLUMNS + (GGV_BRAKE_COLUMN,)),
                                ("ax_machines", car.machines, MACHINE_COLUMNS)):
        if table is None:
            continue
        names = [c for c in columns[1:] if c in table.columns]
        rows = np.column_stack([table.v_mps] + [table.columns[c] for c in names])
        lines += ["", f"# {', '.join(('v_mps', *names))}", f"{key} = ["]
        lines += [f"  {_toml_value(list(row))}," for row in rows] + ["]"]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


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
