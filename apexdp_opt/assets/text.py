"""Numbers and points as every asset format reads them: each value checked (finite, the right
sign), each points file checked for the defects the model rejects, every error naming the file,
the line and the field."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..errors import AssetError
from ..geometry import line_defect

POSITIVE = {"width_m", "mass_kg", "tire_grip", "road_width_m", "surface_grip", "power_kw"}


def parse_float(text: str) -> float:
    """A number as Python writes one: a decimal literal (`float`) or a hexadecimal one
    (`float.fromhex`, only with its 0x prefix: "1a" is not 26). ValueError otherwise."""
    try:
        return float(text)
    except ValueError:
        if text.strip().lstrip("+-")[:2].lower() == "0x":
            return float.fromhex(text)
        raise


def _number(text: str, path: Path, line: int, field: str) -> float:
    try:
        value = parse_float(text)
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


def first_row_width(path: Path) -> int:
    """How many fields the file's first row that is not a comment has (0 for none): for formats
    whose last column is optional."""
    first = next((line.strip() for line in _read_text(path).splitlines() if line.strip() and not line.strip().startswith("#")),
                 "")
    return len(_fields(first)) if first else 0


def read_points(path: Path, columns: tuple[str, ...] = ("x_m", "y_m"), closed: bool = False,
                header: bool | None = None, positive: tuple[str, ...] = ()) -> np.ndarray:
    """Rows of numbers (`read_rows`) whose first two columns are a line's points, checked by
    `geometry.line_defect` (its error names the point's line in the file)."""
    arr, rows = read_rows(path, columns, header, positive)
    _check_points(arr[:, :2], rows, path, closed)
    return arr


def read_rows(path: Path, columns: tuple[str, ...], header: bool | None = None, positive: tuple[str, ...] = ()
              ) -> tuple[np.ndarray, list[int]]:
    """Rows of numbers from a CSV (comma) or whitespace file, exactly len(columns) per row.

    Lines starting with '#' are comments and a UTF-8 BOM is stripped. A number is what Python
    reads as one (`parse_float`: decimal or 0x-hexadecimal). The first row (`header=None`) is a
    header when it is names: no field reads as a number and every field starts with a letter or
    '_' (`x_m`, `y`); a first row with a number in it is data; a first row that is neither (`1.O
    2.O`) is an error naming its line, never a silently dropped row. `header=True`: the first row is
    always a header; `False`: never. Every other field must be a finite number;
    `positive` columns must be > 0. Returns an array (rows, len(columns)) and each row's line number.
    """
    text = _read_text(path)
    rows: list[int] = []
    numbers: list[list[float]] = []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        parts = _fields(line)
        if not rows and header is not False:
            if header or _is_header(parts, path, lineno, columns):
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
    return np.array(numbers, dtype=float).reshape(-1, len(columns)), rows


def _is_float(text: str) -> bool:
    try:
        parse_float(text)
    except ValueError:
        return False
    return True


def _is_header(parts: list[str], path: Path, line: int, columns: tuple[str, ...]) -> bool:
    """Whether a first row is a header (see read_points); AssetError when it is neither numbers
    nor names."""
    if any(map(_is_float, parts)):
        return False
    for k, part in enumerate(parts):
        if not (part[:1].isalpha() or part[:1] == "_"):
            raise AssetError(path, f"first row is neither data (no field reads as a number) nor a header of names "
                                   f"(field {part!r} does not start with a letter)", line,
                             columns[min(k, len(columns) - 1)])
    return True


def _read_text(path: Path) -> str:
    try:
        return Path(path).read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise AssetError(path, "file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise AssetError(path, f"cannot read: {exc}") from None
