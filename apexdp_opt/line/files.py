"""A line written as the racetrack database's raceline CSV (`# x_m,y_m`) with two more columns,
the offset from the centerline and the certified profile's speed, and a JSON beside it (the same
name, .json) holding the certified interval and every solver's record. Each file whole or not at all."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from ..outfiles import write_text
from ..result import json_safe_dict
from .api import LineResult

HEADER = "# x_m,y_m,offset_m,speed_mps"


def sidecar(path: Path) -> Path:
    """The JSON written beside a line file."""
    return Path(path).with_suffix(".json")


def write_line(path: Path, result: LineResult, record: dict[str, Any]) -> None:
    """The proven points of `result` (shape (n, 2) [m]), their offsets [m] and speeds [m/s] to
    `path`; `record` (JSON-safe: NaN and inf as null) to `sidecar(path)`."""
    assert result.points_m is not None and result.offset_m is not None
    speed = result.lap.speed_mps if result.lap is not None and result.lap.speed_mps is not None else np.full(
        len(result.points_m), np.nan)
    rows = np.column_stack([result.points_m, result.offset_m, speed])
    write_text(path, HEADER + "\n" + "\n".join(",".join(f"{v:.6f}" for v in row) for row in rows) + "\n")
    write_text(sidecar(path), json.dumps(json_safe_dict(record), indent=1) + "\n")
