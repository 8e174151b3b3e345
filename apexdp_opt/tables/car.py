"""A car as lap-time tools describe it (MODEL.md §12): a g-g-v table (TUMFTM's `ggv.csv`: `v_mps,
ax_max_mps2, ay_max_mps2`, optionally a braking column `ax_brake_max_mps2`), a machine table
(`ax_max_machines.csv`: `v_mps, ax_max_machines_mps2`), the combined limit's exponent p in [1, 2],
mass, drag and top speed. Tables are read as data: every bad row is one error naming the file,
line and field."""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..assets.text import first_row_width, read_rows
from ..errors import AssetError, ModelError

GGV_COLUMNS = ("v_mps", "ax_max_mps2", "ay_max_mps2")
GGV_BRAKE_COLUMN = "ax_brake_max_mps2"
MACHINE_COLUMNS = ("v_mps", "ax_max_machines_mps2")
GGV_GUARD_MPS2 = 50.0  # TUMFTM's importer refuses tyre accelerations above this
MACHINES_GUARD_MPS2 = 20.0  # ... and machine accelerations above this


@dataclass(frozen=True)
class Table:
    """Rows of a speed table: v [m/s] strictly increasing from 0, one column per limit [m/s²];
    `lines` each row's line in `path` (for errors)."""

    path: str
    v_mps: np.ndarray
    columns: dict[str, np.ndarray]
    lines: list[int]

    def covers(self, v_max_mps: float) -> None:
        """:raises AssetError: the table stops below v_max (naming its last row)."""
        if self.v_mps[-1] < v_max_mps:
            raise AssetError(self.path, f"the table ends at {self.v_mps[-1]:g} m/s, below v_max {v_max_mps:g} m/s",
                             self.lines[-1], "v_mps")


def read_table(path: Path | str, columns: tuple[str, ...], guard_mps2: float) -> Table:
    """A speed table (`#` comment lines, a header row of names optional): see checked_table.
    :raises AssetError: naming the file, line and field of the first bad value"""
    arr, lines = read_rows(Path(path), columns)
    return checked_table(str(path), arr, columns, guard_mps2, lines)


def checked_table(path: str, arr: np.ndarray, columns: tuple[str, ...], guard_mps2: float,
                  lines: list[int]) -> Table:
    """A table from rows `arr` (one column per name in `columns`, `lines` each row's line in `path`):
    at least 2 rows, v strictly increasing from exactly 0, every limit finite, >= 0 and <= guard_mps2.
    :raises AssetError: naming the file, line and field of the first bad value"""
    if len(arr) < 2:
        raise AssetError(path, f"a table needs at least 2 rows, found {len(arr)}", lines[-1] if lines else None)
    v = arr[:, 0]
    if v[0] != 0.0:
        raise AssetError(path, f"the table must start at v = 0 m/s, starts at {v[0]:g}", lines[0], "v_mps")
    for k in range(1, len(v)):
        if not v[k] > v[k - 1]:
            what = "repeats" if v[k] == v[k - 1] else "is below"
            raise AssetError(path, f"speed {v[k]:g} {what} the row before ({v[k - 1]:g}): speeds must increase",
                             lines[k], "v_mps")
    for c, name in enumerate(columns[1:], start=1):
        for k, value in enumerate(arr[:, c]):
            if not math.isfinite(value):
                raise AssetError(path, f"not a finite number: {value}", lines[k], name)
            if value < 0:
                raise AssetError(path, f"a limit cannot be negative, got {value:g}", lines[k], name)
            if value > guard_mps2:
                raise AssetError(path, f"{value:g} m/s² is above the physical guard {guard_mps2:g} m/s²", lines[k], name)
    return Table(path, v, {name: arr[:, c] for c, name in enumerate(columns[1:], start=1)}, lines)


def read_ggv(path: Path | str) -> Table:
    """A g-g-v table with 3 columns, or 4 with the braking limit `ax_brake_max_mps2` last."""
    columns = GGV_COLUMNS + ((GGV_BRAKE_COLUMN,) if first_row_width(Path(path)) == 4 else ())
    return read_table(path, columns, GGV_GUARD_MPS2)


def read_machines(path: Path | str) -> Table:
    return read_table(path, MACHINE_COLUMNS, MACHINES_GUARD_MPS2)


@dataclass(frozen=True)
class TableCar:
    """A car by its tables: mass [kg], drag k_d [kg/m], top speed [m/s], the combined limit's
    exponent p in [1, 2] ((|a_x|/ax_max)^p + (|a_y|/ay_max)^p <= 1), the g-g-v table (ax_max,
    ay_max, and the braking limit: ax_max unless the table has its own column) and the machine
    table (None: no powertrain limit beyond the tyres)."""

    name: str
    mass_kg: float
    drag_kg_per_m: float
    v_max_mps: float
    exponent: float
    ggv: Table
    machines: Table | None = None

    def __post_init__(self) -> None:
        for label, value, ok in (("mass_kg", self.mass_kg, self.mass_kg > 0), ("v_max_mps", self.v_max_mps, self.v_max_mps > 0),
                                 ("drag_kg_per_m", self.drag_kg_per_m, self.drag_kg_per_m >= 0),
                                 ("exponent", self.exponent, 1.0 <= self.exponent <= 2.0)):
            if not (ok and math.isfinite(value)):
                raise ModelError(f"table car {self.name!r}: {label} {value} is out of range"
                                 + (" (the exponent lies in [1, 2])" if label == "exponent" else ""))
        self.ggv.covers(self.v_max_mps)
        if self.machines is not None:
            self.machines.covers(self.v_max_mps)

    @classmethod
    def of_files(cls, ggv: Path | str, machines: Path | str | None, mass_kg: float, drag_kg_per_m: float,
                 v_max_mps: float, exponent: float, name: str = "table car") -> TableCar:
        """A table car from TUMFTM's files (read_ggv, read_machines; `machines` None: no machine
        table), mass [kg], drag [kg/m], top speed [m/s] and the combined limit's exponent."""
        return cls(name, mass_kg, drag_kg_per_m, v_max_mps, exponent, read_ggv(ggv),
                   None if machines is None else read_machines(machines))

    def scaled(self, factor: float) -> TableCar:
        """The same car with every table limit (tyres and machine) times `factor` (< 1: a weaker car,
        whose DP profile meets this car's rows with room to spare: a bracket's feasible side)."""
        def times(table: Table | None) -> Table | None:
            return None if table is None else Table(table.path, table.v_mps,
                                                    {k: v * factor for k, v in table.columns.items()}, table.lines)
        ggv = times(self.ggv)
        assert ggv is not None
        return TableCar(self.name, self.mass_kg, self.drag_kg_per_m, self.v_max_mps, self.exponent, ggv,
                        times(self.machines))

    def arrays(self) -> tuple[np.ndarray, ...]:
        """(v, ax_drive, ax_brake, ay, machine v, machine ax) as contiguous arrays for the kernels;
        without a machine table the last two are empty."""
        cols = self.ggv.columns
        brake = cols.get(GGV_BRAKE_COLUMN, cols["ax_max_mps2"])
        if self.machines is None:
            mv, ma = np.empty(0), np.empty(0)
        else:
            mv, ma = self.machines.v_mps, self.machines.columns["ax_max_machines_mps2"]
        return tuple(np.ascontiguousarray(a, dtype=float) for a in (self.ggv.v_mps, cols["ax_max_mps2"], brake,
                                                                     cols["ay_max_mps2"], mv, ma))


def read_friction(path: Path | str, s_m: np.ndarray, length_m: float) -> np.ndarray:
    """A friction factor per point from a file of one column `mu` (one row per point of the line)
    or two, `s_m, mu` (along the line from 0 to at least its length, interpolated linearly at
    each point's s [m]); every factor finite and > 0.
    :raises AssetError: naming the file, line and field"""
    columns = ("s_m", "mu") if first_row_width(Path(path)) == 2 else ("mu",)
    arr, lines = read_rows(Path(path), columns, positive=("mu",))
    if columns == ("mu",):
        if len(arr) != len(s_m):
            raise AssetError(path, f"one factor per point: the line has {len(s_m)} points, the file {len(arr)} rows",
                             lines[-1] if lines else None, "mu")
        return arr[:, 0]
    s = arr[:, 0]
    if len(s) < 2 or s[0] != 0.0:
        raise AssetError(path, "a map along the line needs >= 2 rows from s = 0", lines[0] if lines else None, "s_m")
    for k in range(1, len(s)):
        if not s[k] > s[k - 1]:
            raise AssetError(path, f"s {s[k]:g} m does not increase on the row before ({s[k - 1]:g})", lines[k], "s_m")
    if s[-1] < length_m * (1 - 1e-9):
        raise AssetError(path, f"the map ends at s = {s[-1]:g} m, before the line's end ({length_m:g} m)", lines[-1], "s_m")
    return np.interp(s_m, s, arr[:, 1])
