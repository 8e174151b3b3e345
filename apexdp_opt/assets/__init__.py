"""Reading and writing cars and tracks.

Three sources, one module each: the project's own format (`project.py`; `assets/`, documented in
assets/README.md), the original ApexDP seed layout (`seed.py`) and TUMFTM racetrack-database CSVs
(`tumftm.py`, closed laps). Every error names the file, the line and the field (`text.py`).
"""
from __future__ import annotations

from pathlib import Path

from ..errors import AssetError
from ..tables.car import TableCar
from .assetset import AssetSet, match_name
from .project import load_car_toml, load_project, load_table_car, load_track_dir, write_project, write_table_car
from .seed import load_seed, load_seed_car, load_seed_track, load_seed_with_gui
from .text import read_points
from .tumftm import load_bare_line, load_tumftm, match_tumftm, tumftm_names

# The built-in cars and tracks: the repo's top-level assets/ (their one source), reached through
# the symlink apexdp_opt/assets/builtin so that a wheel carries them as package data
BUILTIN_ASSETS = Path(__file__).parent / "builtin"
BUILTIN_TABLE_CARS = BUILTIN_ASSETS / "table-cars"  # cars as tables (MODEL.md §12), one TOML each

__all__ = ["BUILTIN_ASSETS", "BUILTIN_TABLE_CARS", "AssetSet", "match_name", "load_assets", "load_car_toml",
           "load_project", "load_table_car", "table_car", "load_track_dir", "write_project", "write_table_car",
           "load_seed", "load_seed_car", "load_seed_track", "load_seed_with_gui",
           "read_points", "load_bare_line", "load_tumftm", "match_tumftm", "tumftm_names"]


def load_assets(directory: Path | str | None = None) -> AssetSet:
    """Cars and tracks from a project asset folder or a seed folder (detected by layout).

    :param directory: a folder with cars/ and tracks/ (project format) or Cars/ and Tracks/ (seed
        format); None: the built-in assets (7 cars, 24 configurations, 2 tracks)
    :returns: an AssetSet: car families (masses [kg], grip [-], limits [m/s²], downforce [kg/m])
        and tracks (racing lines shape (n, 2) [m])
    :raises AssetError: naming the file, line and field of the first thing it cannot read"""
    directory = Path(directory) if directory is not None else BUILTIN_ASSETS
    for cars, tracks, loader in (("cars", "tracks", load_project), ("Cars", "Tracks", load_seed)):
        if (directory / cars).is_dir():
            if not (directory / tracks).is_dir():
                raise AssetError(directory, f"has {cars}/ but no {tracks}/ folder")
            return loader(directory)
    raise AssetError(directory, "not an asset folder: expected cars/ and tracks/ (project format) "
                                "or Cars/ and Tracks/ (seed format)")


def table_car(spec: str | Path) -> TableCar:
    """A car as tables (MODEL.md §12): a table-car file (.toml or .json, assets/README.md) or the
    name of a built-in one (case-insensitive, an unambiguous prefix; BUILTIN_TABLE_CARS).
    :raises AssetError: a bad file (naming its line and field)
    :raises ModelError: no such built-in name"""
    path = Path(spec)
    if path.suffix in (".toml", ".json") or path.exists():
        return load_table_car(path)
    cars = {load_table_car(p).name: p for p in sorted(BUILTIN_TABLE_CARS.glob("*.toml"))}
    return load_table_car(cars[match_name(str(spec), list(cars), "table car")])
