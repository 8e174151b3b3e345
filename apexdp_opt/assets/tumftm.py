"""TUMFTM racetrack-database circuits (racelines/<name>.csv with tracks/<name>.csv: closed laps with
a centerline band) and bare points files."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import AssetError, ModelError
from ..model import Track
from .assetset import match_name
from .text import read_points

def tumftm_names(directory: Path) -> list[str]:
    """Circuit names with both a racing line and a centerline file.

    :param directory: a TUMFTM racetrack-database folder (racelines/ and tracks/ of CSV files)
    :returns: the circuits' file stems, sorted (e.g. "Monza"), each loadable by load_tumftm"""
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
