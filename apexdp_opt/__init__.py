"""apexdp-opt: the maximum safe speed along a fixed racing line, by DP, convex and NLP methods.

The stable API is exactly `__all__` (README, "Python API"); submodules and every other name are
internal and may change between versions. The plotting names load matplotlib on first use, the
continuous optimum's scipy.integrate (0.3 s of every command that does not use it, measured).
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Any

from .assets import AssetSet, load_assets, load_bare_line, load_table_car, load_tumftm, table_car, tumftm_names
from .dp import safe_target_mps, solve_dp, solve_dp_batch
from .errors import ApexError, AssetError, ModelError, SolverError
from .methods import METHODS, solve
from .model import (KMH_PER_MPS, CarConfig, CarFamily, LapModel, SpeedOptions, SpeedProblem, SpeedProfile, Track, build_problem,
                    build_problems, resampled, track_geometry)
from .simulate import SimulationResult, simulate
from .tables.car import TableCar
from .tables.dp import TableResult, solve_tables
from .tables.simulate import simulate_tables

if TYPE_CHECKING:  # for type checkers; at run time on first use (__getattr__)
    from .continuous import (ContinuousModel, ContinuousResult, continuous_optimum, curvature_curve,  # noqa: F401
                             line_optimum, spline_curve)

_PLOTTING = ("static_figure", "plot_speeds", "plot_track_map")
_CONTINUOUS = ("continuous_optimum", "line_optimum", "spline_curve", "curvature_curve", "ContinuousModel",
               "ContinuousResult")

__all__ = [
    # data
    "AssetSet", "CarFamily", "CarConfig", "Track", "load_assets", "load_tumftm", "tumftm_names", "load_bare_line",
    "resampled",
    # the problem and its solutions
    "SpeedOptions", "LapModel", "SpeedProblem", "build_problem", "build_problems", "METHODS", "solve", "solve_dp",
    "solve_dp_batch", "safe_target_mps", "SpeedProfile", "simulate", "SimulationResult", "KMH_PER_MPS",
    # cars as tables (MODEL.md §12; the bracket: apexdp certify --table-car)
    "TableCar", "table_car", "load_table_car", "track_geometry", "solve_tables", "TableResult", "simulate_tables",
    # the continuous optimum (MODEL.md §10)
    *_CONTINUOUS,
    # errors
    "ApexError", "AssetError", "ModelError", "SolverError",
    # figures (matplotlib Figure / Axes)
    *_PLOTTING,
]


def __getattr__(name: str) -> Any:
    if name in _PLOTTING:
        from . import plots
        return getattr(plots, name)
    if name in _CONTINUOUS:
        from . import continuous
        return getattr(continuous, name)
    raise AttributeError(f"module 'apexdp_opt' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
