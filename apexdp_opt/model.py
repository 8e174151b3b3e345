"""The model in one namespace: its inputs (apexdp_opt.inputs), the one problem definition every
method consumes (apexdp_opt.problem) and the one result type (apexdp_opt.result). MODEL.md §1-2.
"""
from __future__ import annotations

from .inputs import (G_MPS2, KMH_PER_MPS, MAIN, SLICK_GRIP, SPEED_CAP_MPS, SPOILER_DOWNFORCE_KG_PER_M, CarConfig,
                     CarFamily, LapModel, SpeedOptions, StartCondition, Track, check_car, resampled)
from .problem import Expr, SpeedProblem, build_problem, build_problems, track_geometry
from .result import Kind, SpeedProfile, Status, json_safe, json_safe_dict

__all__ = ["G_MPS2", "KMH_PER_MPS", "MAIN", "SLICK_GRIP", "SPEED_CAP_MPS", "SPOILER_DOWNFORCE_KG_PER_M", "CarConfig",
           "CarFamily", "LapModel", "SpeedOptions", "StartCondition", "Track", "check_car", "resampled", "Expr",
           "SpeedProblem", "build_problem", "build_problems", "track_geometry", "Kind", "SpeedProfile", "Status", "json_safe",
           "json_safe_dict"]
