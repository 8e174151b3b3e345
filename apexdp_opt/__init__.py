"""apexdp-opt: the maximum safe speed along a fixed racing line, by DP, convex and NLP methods."""
from .assets import AssetSet, load_assets
from .dp import safe_target_mps, solve_dp
from .errors import ApexError, AssetError, ModelError, SolverError
from .methods import METHODS, solve
from .model import CarConfig, CarFamily, SpeedOptions, SpeedProblem, SpeedProfile, Track, build_problem
from .simulate import SimulationResult, simulate

__all__ = ["AssetSet", "load_assets", "safe_target_mps", "solve_dp", "ApexError", "AssetError", "ModelError",
           "SolverError", "METHODS", "solve", "CarConfig", "CarFamily", "SpeedOptions", "SpeedProblem",
           "SpeedProfile", "Track", "build_problem", "SimulationResult", "simulate"]
