"""The continuous optimum of MODEL.md §10, computed: the greatest feasible squared-speed profile
b*(s) of the continuous §7 model along a smooth curve, from its switching points, and its lap time.

Model (per unit arc length s, b = v²): (m/2) b' = F - k_d b, the tyre force F within the load-scaled
ellipses ((g/β) max(0, -F))² + (m κ b / μ)² <= N², ((g/α) max(0, F))² + (m κ b / μ)² <= N² (N = m g
+ C b; without combined grip -m β <= F <= m α), power F √b <= P (with acceleration limits), and
b <= L(s) = min(μ g / (κ - μ C / m), V_cap²). The lap time is ∫ ds / √b.

Construction (MODEL.md §10): from a point p on the limit curve the maximum-driving arc integrated
forward and the maximum-braking arc integrated backward bound b* from above (comparison of scalar
ODEs), so b* = min(L, arcs from every point where b* touches L, arcs from the path's ends). b* can
touch L at s only where a driving arc can arrive and a braking arc can leave:
D(s) >= L'(s-) and L'(s+) >= B(s), D and B the largest and smallest slopes b' at b = L(s). With
combined grip the tyre has no longitudinal room on L, so D = B = -2 k_d L / m and the rule is MODEL.md's
sign change of g = L' + 2 k_d L / m from - to + (roots found by bracketing and Brent's method inside
each piece, one-sided values at the pieces' ends). The superset of points found this way costs
arcs, never correctness. Each arc is integrated by DOP853 piece by piece (the curve's curvature
derivative jumps at its breakpoints: a spline's knots, a curvature function's stated jumps) until it
rises above L; the envelope min(L, arcs) is split where its active member changes and integrated by
20-point Gauss–Legendre on each smooth part. The result is reported with the difference between two
tolerances (1e-10, 1e-12) as its error; an integration that fails makes it `inaccurate`.

All of it is compiled (apexdp_opt._continuous_kernels): a spline's pieces are evaluated from their
polynomial coefficients; any other curve (a curvature function, a Curve of the caller's) from
Chebyshev series fitted to its own functions on each piece to rounding (`_fitted`). Arcs from
different candidates, and the quadrature of different pieces, run on threads.
"""
from __future__ import annotations

import math
import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from contextlib import nullcontext
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from . import _continuous_kernels as ck
from .errors import ModelError
from .geometry import (ROUNDING_WARN, SplineLine, curvature_jumps, curvature_per_m, rounding_share,
                       segment_lengths_m)
from .inputs import G_MPS2, CarConfig, SpeedOptions

Status = Literal["solved", "infeasible", "stalled", "inaccurate"]
ROUNDING_FLOOR = 1e-13  # relative: the least lap_time_error_s claimed
MIN_RTOL = 1e-14  # below this DOP853's error estimate is rounding: steps shrink without end
CHEBYSHEV_POINTS = 32  # a fitted piece's series: degree 31, checked between its nodes
# the fit's largest error, relative to the function's largest value on the curve: the series' own
# rounding is ~1.5e-14 of it (a Gaussian corner's curvature, measured), so 1e-13 is rounding's order
FIT_RTOL = 1e-13
MAX_FIT_HALVINGS = 60
PARALLEL_PIECES = 4000  # below this many pieces one thread does it all
SAMPLES = 2  # profile samples per piece
ARC_ORDER_SEED = 20261224  # the arcs' order within a thread (add_arcs) (ContinuousResult.s_m, speed_mps)


@dataclass(frozen=True)
class Curve:
    """A path as smooth pieces of a parameter u: piece k spans [breaks[k], breaks[k+1]]; on it
    `evaluate(k, u)` gives (σ = ds/du [m per unit u], κ [1/m], dκ/du), smooth inside the piece.
    u is arc length for a curvature function, the spline parameter for a spline."""

    name: str
    breaks: np.ndarray
    closed: bool
    evaluate: Callable[[int, np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]
    # the compiled geometry (_continuous_kernels.geometry's `geo`) when the curve has one of its own
    # (a spline's coefficients); else fitted from `evaluate` (`_fitted`)
    geo: tuple | None = field(default=None, repr=False, compare=False)


def curvature_curve(kappa: Callable[[np.ndarray], np.ndarray], length_m: float, closed: bool = True,
                    breaks: list[float] | np.ndarray | None = None,
                    dkappa: Callable[[np.ndarray], np.ndarray] | None = None, name: str = "curvature") -> Curve:
    """A curve given by its unsigned curvature κ(s) [1/m] on [0, length_m], smooth between `breaks`
    (arc lengths where κ or κ' jumps; 0 and length_m are added); dκ/ds from `dkappa`, else 0 (a
    piecewise-constant κ). Vectorised callables: arrays of s in, arrays out. The switching points
    are searched on SAMPLES_PER_PIECE samples of each piece: a corner narrower than a piece's
    sixteenth needs breaks round it (a spline's pieces are its knot intervals)."""
    if not (length_m > 0 and math.isfinite(length_m)):
        raise ModelError(f"curvature curve {name!r}: length must be a finite number > 0, got {length_m}")
    cuts = np.unique(np.concatenate([[0.0, float(length_m)], np.asarray(breaks if breaks is not None else [], float)]))
    if cuts[0] < 0 or cuts[-1] > length_m:
        raise ModelError(f"curvature curve {name!r}: breaks must lie in [0, {length_m}]")

    def evaluate(k: int, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        u = np.asarray(u, dtype=float)
        # inside the piece: a jump at a break belongs to the side being integrated
        inner = np.clip(u, cuts[k] + 1e-12 * length_m, cuts[k + 1] - 1e-12 * length_m)
        kap = np.abs(np.broadcast_to(np.asarray(kappa(inner), dtype=float), u.shape))
        dk = np.zeros_like(u) if dkappa is None else np.broadcast_to(np.asarray(dkappa(inner), dtype=float), u.shape)
        return np.ones_like(u), kap, dk

    return Curve(name, cuts, closed, evaluate)


def spline_curve(xy_m: np.ndarray, closed: bool, name: str = "line", degree: int = 3) -> Curve:
    """geometry.SplineLine by pieces (the cubic: the curve that geometry.resample samples), its
    curvature analytic: κ = |x'y'' - y'x''| / σ³."""
    line = SplineLine.of(xy_m, closed, degree)

    def evaluate(k: int, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        _, (x1, y1), (x2, y2), (x3, y3) = line.derivatives(k, u, 3)
        sigma = np.hypot(x1, y1)
        cross = x1 * y2 - y1 * x2
        kap = cross / sigma ** 3
        # d/du (cross / σ³) = (x1 y3 - y1 x3) / σ³ - 3 cross (x1 x2 + y1 y2) / σ⁵
        dk = (x1 * y3 - y1 * x3) / sigma ** 3 - 3 * cross * (x1 * x2 + y1 * y2) / sigma ** 5
        return sigma, np.abs(kap), np.sign(kap) * dk

    geo = (0, line.breaks, np.ascontiguousarray(line.cx), np.ascontiguousarray(line.cy), np.zeros((1, 1)))
    return Curve(name, line.breaks, closed, evaluate, geo)



def _fitted(curve: Curve) -> tuple:
    """The compiled geometry of a curve given by its functions: on each piece Chebyshev series of σ,
    |κ| and d|κ|/du through CHEBYSHEV_POINTS first-kind nodes, each checked at the points between the
    nodes to FIT_RTOL of that function's largest value on the curve; a piece that misses is halved
    (its halves evaluated as the piece they came from) until it fits or is 64 ulp wide: a jump inside
    a piece (a curvature function's jump without its break; d|κ|/du where a signed curvature crosses
    0) then becomes a break, located to rounding.
    :raises ModelError: a piece still missing after MAX_FIT_HALVINGS halvings (non-finite geometry)"""
    n = CHEBYSHEV_POINTS
    nodes = np.cos(np.pi * (np.arange(n) + 0.5) / n)
    checks = np.cos(np.pi * np.arange(1, n) / n)
    basis = np.cos(np.outer(np.arange(n), np.pi * (np.arange(n) + 0.5) / n)) * (2.0 / n)
    basis[0] *= 0.5
    at_checks = np.polynomial.chebyshev.chebvander(checks, n - 1)
    todo = [(k, float(curve.breaks[k]), float(curve.breaks[k + 1]), 0) for k in range(len(curve.breaks) - 1)]
    values = [np.stack(curve.evaluate(k, a + (b - a) * (nodes + 1) / 2)) for k, a, b, _ in todo]
    scale = np.max(np.abs(np.concatenate(values, axis=1)), axis=1)
    scale = np.where(scale > 0, scale, 1.0)
    done: list[tuple[float, float, np.ndarray, bool]] = []
    while todo:
        k, a, b, depth = todo.pop()
        coeff = np.stack(curve.evaluate(k, a + (b - a) * (nodes + 1) / 2)) @ basis.T  # (3, n)
        truth = np.stack(curve.evaluate(k, a + (b - a) * (checks + 1) / 2))
        miss = np.max(np.abs(coeff @ at_checks.T - truth), axis=1)
        tiny = b - a <= 64 * np.spacing(max(abs(a), abs(b)))
        if np.all(miss <= FIT_RTOL * scale) or tiny:
            done.append((a, b, coeff, tiny))
        elif depth >= MAX_FIT_HALVINGS:
            raise ModelError(f"curve {curve.name!r}: its geometry on [{a:.9g}, {b:.9g}] is not smooth (give a break "
                             f"where its curvature or the curvature's derivative jumps)")
        else:
            mid = 0.5 * (a + b)
            todo += [(k, mid, b, depth + 1), (k, a, mid, depth + 1)]
    done.sort(key=lambda piece: piece[0])
    # a jump located to 64 ulp becomes a break: its piece is dropped, its neighbours meet in its middle
    # (an arc cannot step across a jump inside a piece: DOP853's steps shrink below 10 ulp and fail)
    pieces: list[list] = []
    start: float | None = None
    for i, (a, b, coeff, tiny) in enumerate(done):
        if tiny:
            if not pieces:
                start = a
            elif i == len(done) - 1:
                pieces[-1][1] = b
            else:
                pieces[-1][1] = start = 0.5 * (a + b)
            continue
        pieces.append([a if start is None else start, b, coeff])
        start = None
    breaks = np.array([a for a, _, _ in pieces] + [pieces[-1][1]])
    c = np.stack([coeff for _, _, coeff in pieces])  # (pieces, 3, n)
    return (1, breaks, np.ascontiguousarray(c[:, 0]), np.ascontiguousarray(c[:, 1]), np.ascontiguousarray(c[:, 2]))


@dataclass(frozen=True)
class ContinuousModel:
    """The continuous §7 car: mass m [kg], grip μ (tyre x surface), downforce C [kg/m], braking β and
    driving α [m/s²], drag k_d [kg/m], power P [W] (None: unlimited), the speed cap [m/s]."""

    mass_kg: float
    grip: float
    downforce_kg_per_m: float
    braking_mps2: float
    accel_mps2: float
    accel_limited: bool
    combined_grip: bool
    drag_kg_per_m: float
    power_w: float | None
    speed_cap_mps: float

    @classmethod
    def of(cls, car: CarConfig, options: SpeedOptions, surface_grip: float = 1.0) -> ContinuousModel:
        """The model of `car` under `options` (the same numbers SpeedProblem uses)."""
        return cls(car.mass_kg, car.tire_grip_total * surface_grip, car.downforce_coeff_kg_per_m,
                   car.braking_decel_mps2, car.accel_mps2, options.accel_limited, options.combined_grip,
                   options.drag_coeff_kg_per_m, options.power_w if options.accel_limited else None,
                   options.speed_cap_mps)

    @property
    def relief(self) -> float:
        """μ C / m [1/m]: how much downforce lowers the curvature the lateral limit sees."""
        return self.grip * self.downforce_kg_per_m / self.mass_kg

    def params(self) -> np.ndarray:
        """The kernels' model vector (_continuous_kernels.MODEL_FIELDS)."""
        values = {"mass_kg": self.mass_kg, "grip": self.grip, "downforce_kg_per_m": self.downforce_kg_per_m,
                  "braking_mps2": self.braking_mps2, "accel_mps2": self.accel_mps2,
                  "accel_limited": float(self.accel_limited), "combined_grip": float(self.combined_grip),
                  "drag_kg_per_m": self.drag_kg_per_m, "power_w": math.nan if self.power_w is None else self.power_w,
                  "speed_cap_sq": self.speed_cap_mps ** 2, "relief": self.relief, "grip_g": self.grip * G_MPS2}
        return np.array([float(values[name]) for name in ck.MODEL_FIELDS])


@dataclass(frozen=True)
class ContinuousResult:
    """The continuous optimum: status, lap time [s] with its error [s], the switching points where
    b* touches L (s [m], speed [m/s]), the profile sampled (s [m], speed [m/s]), and b* [m²/s²] at
    any curve parameters u (`squared_speed_at`; u is arc length on a curvature curve)."""

    status: Status
    lap_time_s: float
    lap_time_error_s: float
    switching_points: list[dict[str, float]]
    s_m: np.ndarray
    speed_mps: np.ndarray
    length_m: float
    message: str
    arcs: int
    squared_speed_at: Callable[[np.ndarray], np.ndarray] = field(repr=False, compare=False)
    # part of lap_time_error_s [s] owed to the interpolation of given points (line_optimum); 0 for a
    # curve taken as exact
    interpolation_error_s: float = 0.0
    # where the given points' curvature jumps (line_optimum: geometry.curvature_jumps): point index,
    # s [m] along the points, the curvature [1/m] before and after
    curvature_jumps: list[dict[str, float]] = field(default_factory=list)

    def record(self) -> dict[str, object]:
        """The JSON fields."""
        return {"status": self.status, "lap_time_s": self.lap_time_s, "lap_time_error_s": self.lap_time_error_s,
                "interpolation_error_s": self.interpolation_error_s,
                "length_m": self.length_m, "switching_points": self.switching_points, "arcs": self.arcs,
                "curvature_jumps": self.curvature_jumps, "message": self.message}


def _workers() -> int:
    """Threads for the arcs and the quadrature: the CPUs this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def _chunks(n: int, parts: int) -> list[tuple[int, int]]:
    edges = np.linspace(0, n, parts + 1).round().astype(int)
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True) if b > a]


@dataclass
class _Construction:
    """One construction of b* at one tolerance: the arcs' step records sorted by piece (records of
    piece k are rec[first[k]:first[k + 1]], ids their (arc, piece)), each arc's direction."""

    geo: tuple
    mp: np.ndarray
    closed: bool
    rtol: float
    threads: int = 1  # the pool's size, when one is given
    rec: np.ndarray = field(default_factory=lambda: np.empty((0, ck.RECORD)))
    ids: np.ndarray = field(default_factory=lambda: np.empty((0, 2), dtype=np.int64))
    first: np.ndarray = field(init=False)
    directions: list[int] = field(default_factory=list)
    failures: int = 0

    def __post_init__(self) -> None:
        self.first = np.zeros(len(self.breaks), dtype=np.int64)  # no records yet

    @property
    def breaks(self) -> np.ndarray:
        return self.geo[1]

    def limit_at(self, u: float) -> float:
        return float(ck.limit_at(self.geo, self.mp, ck.piece_of(self.breaks, u), u)[0])

    def _add(self, rec: np.ndarray, ids: np.ndarray) -> None:
        rec, ids = np.concatenate([self.rec, rec]), np.concatenate([self.ids, ids])
        order = np.argsort(ids[:, 1], kind="stable")
        self.rec, self.ids = np.ascontiguousarray(rec[order]), np.ascontiguousarray(ids[order])
        self.first = np.searchsorted(self.ids[:, 1], np.arange(len(self.breaks)), side="left").astype(np.int64)

    def add_arcs(self, starts: list[tuple[float, float, int]], pool: ThreadPoolExecutor | None) -> None:
        """Integrate the arcs from `starts` (u, b, direction), independent of each other: on threads."""
        if not starts:
            return
        u0, b0, dirs = (np.array(col) for col in zip(*starts, strict=True))
        ident = np.arange(len(self.directions), len(self.directions) + len(starts), dtype=np.int64)
        self.directions += [int(d) for d in dirs]
        # an arc stops where an earlier one of its direction in the same call passed below it
        # (_continuous_kernels.arc): each thread takes one direction's arcs, contiguous in u, in a
        # shuffled order (seeded: the same every run). Near an apex the spline's knots give a cluster
        # of candidates whose arcs run side by side; taken in order of u each could pass below the one
        # before (all of them whole: 1.68 M records at 130 750 points), shuffled about ln(cluster)
        # of them are (808 939 records there; 6.1 M without stopping them)
        workers = 1 if pool is None else self.threads
        groups = [np.flatnonzero(dirs > 0), np.flatnonzero(dirs < 0)]
        shuffle = np.random.default_rng(ARC_ORDER_SEED)
        tasks = [shuffle.permutation(g[a:b]) for g in groups for a, b in _chunks(len(g), max(1, workers // 2))]

        def run(take: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
            return ck.arcs(self.geo, self.mp, self.closed, u0[take].astype(float), b0[take].astype(float),
                           dirs[take].astype(np.int64), ident[take], self.rtol)

        done = list(map(run, tasks) if pool is None else pool.map(run, tasks))
        self.failures += sum(f for _, _, f in done)
        self._add(np.concatenate([r for r, _, _ in done]), np.concatenate([i for _, i, _ in done]))

    def lap_time(self, pool: ThreadPoolExecutor | None) -> tuple[float, float]:
        """(∫ σ / √b* du, least b*): pieces on threads, summed in order."""
        spans = _chunks(len(self.breaks) - 1, 1 if pool is None else 8 * self.threads)

        def run(span: tuple[int, int]) -> tuple[float, float]:
            return ck.lap_time(self.geo, self.mp, self.rec, self.ids, self.first, span[0], span[1])

        done = list(map(run, spans) if pool is None else pool.map(run, spans))
        return math.fsum(t for t, _ in done), min(low for _, low in done)

    def envelope_at(self, u: np.ndarray) -> np.ndarray:
        return ck.envelope_at(self.geo, self.mp, self.rec, self.ids, self.first, np.ascontiguousarray(u, dtype=float))

    def touching(self, cu: np.ndarray, cb: np.ndarray) -> np.ndarray:
        return ck.touching(self.geo, self.mp, self.rec, self.ids, self.first, cu, cb)

    def braking_bound_at_start(self) -> float:
        """The least braking arc's b at the open path's start (inf where none reaches it)."""
        u = float(self.breaks[0])
        rows = range(int(self.first[0]), int(self.first[1]))
        values = [ck.dense_value(self.rec[r], u) for r in rows if self.directions[self.ids[r, 0]] < 0
                  and min(self.rec[r, 0], self.rec[r, 0] + self.rec[r, 1]) <= u <= max(self.rec[r, 0], self.rec[r, 0]
                                                                                      + self.rec[r, 1])]
        return min(values + [math.inf])


def _candidates(geo: tuple, mp: np.ndarray, closed: bool) -> tuple[np.ndarray, np.ndarray]:
    """The switching-point candidates (u, L), sorted, each once (they do not depend on the tolerance)."""
    raw_u, raw_b = ck.candidates(geo, mp, closed)
    order = np.lexsort((raw_b, raw_u))
    cu, cb = raw_u[order], raw_b[order]
    keep = np.ones(len(cu), dtype=bool)
    keep[1:] = (cu[1:] != cu[:-1]) | (cb[1:] != cb[:-1])
    return np.ascontiguousarray(cu[keep]), np.ascontiguousarray(cb[keep])


_Outcome = tuple[Status, float, "_Construction", int, str]  # status, lap [s], construction, arcs, message


def _construct(geo: tuple, model: ContinuousModel, closed: bool, rtol: float, start: str, v0: float | None,
               cu: np.ndarray, cb: np.ndarray, pool: ThreadPoolExecutor | None, workers: int) -> _Outcome:
    """(status, lap time [s], the construction, arcs, message) at one tolerance from the candidates."""
    mp = model.params()
    run = _Construction(geo, mp, closed, rtol, workers)
    starts: list[tuple[float, float, int]] = []
    extra = 0  # an exact start without driving limits bounds b(0) alone: an arc with no extent
    u_start = float(geo[1][0])
    if not closed:
        b0 = run.limit_at(u_start)
        if start != "free" and v0 is not None:
            b0 = min(b0, v0 ** 2) if start == "at_most" else v0 ** 2
        if model.accel_limited:
            starts.append((u_start, b0, 1))
        elif start != "free":
            extra = 1
    for p, b in zip(cu.tolist(), cb.tolist(), strict=True):
        if not math.isfinite(b):
            continue
        if model.accel_limited:
            starts.append((p, b, 1))
        starts.append((p, b, -1))
    run.add_arcs(starts, pool)
    if closed and model.accel_limited and not np.any(run.touching(cu, cb)):
        # b* touches L nowhere (every candidate's own lap came back below it): its periodic orbit
        # (IMS at 300 kW: its candidates' arcs ran a lap and were still 3.5 % high)
        rec, ids, failed, found = ck.periodic_orbit(geo, mp, rtol, len(run.directions))
        if found:
            run.directions.append(1)
            run.failures += failed
            run._add(rec, ids)
    arcs = len(run.directions) + extra
    lap, lowest = run.lap_time(pool)
    if start == "exactly" and v0 is not None and not closed:
        braking_bound = run.braking_bound_at_start()
        if braking_bound < v0 ** 2 * (1 - 1e-9) or v0 ** 2 > run.limit_at(u_start) * (1 + 1e-12):
            return ("infeasible", math.inf, run, arcs,
                    f"no feasible profile starts at exactly {v0} m/s: at most "
                    f"{math.sqrt(max(min(braking_bound, run.limit_at(u_start)), 0.0)):.9g} m/s")
    if not (math.isfinite(lap) and lowest > 0):
        return "stalled", math.inf, run, arcs, "the car comes to rest on the line (no finite lap time)"
    if run.failures:
        return ("inaccurate", lap, run, arcs,
                f"{run.failures} arc integration(s) failed (DOP853: a step below 10 ulp of u): their bounds are missing")
    return "solved", lap, run, arcs, ""


def _constructions(curve: Curve, model: ContinuousModel, start: str, v0: float | None, tolerances: tuple[float, ...],
                   threads: int | None) -> tuple[tuple, np.ndarray, np.ndarray, list[_Outcome]]:
    """The curve's geometry, its candidates (u, L) and one construction per tolerance."""
    if not model.braking_mps2 > 0:
        raise ModelError("continuous optimum: the car needs a braking limit > 0")
    if not all(MIN_RTOL <= tol <= 1e-3 for tol in tolerances):
        raise ModelError(f"continuous optimum: tolerances must lie in [{MIN_RTOL:g}, 1e-3] (rounding sets the "
                         f"least), got {tolerances}")
    geo = curve.geo if curve.geo is not None else _fitted(curve)
    workers = threads if threads is not None else (_workers() if len(geo[1]) - 1 >= PARALLEL_PIECES else 1)
    cu, cb = _candidates(geo, model.params(), curve.closed)
    with ThreadPoolExecutor(workers) if workers > 1 else nullcontext() as pool:
        runs = [_construct(geo, model, curve.closed, tol, start, v0, cu, cb, pool, workers) for tol in tolerances]
    return geo, cu, cb, runs


def continuous_optimum(curve: Curve, model: ContinuousModel, start: str = "free", initial_speed_mps: float | None = None,
                       tolerances: tuple[float, float] = (1e-10, 1e-12), threads: int | None = None) -> ContinuousResult:
    """The continuous optimum of the §7 model on `curve` (MODEL.md §10).

    :param curve: spline_curve(...) of a racing line, or curvature_curve(...) of a curvature function
    :param model: ContinuousModel.of(car, options, surface_grip)
    :param start: "free", "at_most" or "exactly" (an open path's start; a closed lap ignores it)
    :param initial_speed_mps: the start speed [m/s] for "at_most"/"exactly"
    :param tolerances: the two DOP853 relative tolerances; the lap time is the finer one's, its error
        the difference
    :param threads: threads for the arcs and the quadrature (default: the CPUs this process may use;
        one below PARALLEL_PIECES pieces)
    :returns: a ContinuousResult (lap time [s], its error [s], switching points, the sampled profile)"""
    geo, cu, cb, (coarse, fine) = _constructions(curve, model, start, initial_speed_mps, tolerances, threads)
    status, lap, run, arcs, message = fine
    if status == "solved" and coarse[0] == "solved":
        # the two tolerances' difference, never below the rounding of the sum over the pieces
        error = max(abs(fine[1] - coarse[1]), ROUNDING_FLOOR * fine[1])
    else:
        error = math.inf
        if status == "solved":
            status, message = "inaccurate", f"the coarser tolerance ended {coarse[0]}: {coarse[4]}"
    starts = np.concatenate([[0.0], np.cumsum(ck.piece_lengths(geo))])
    breaks = geo[1]
    u = np.concatenate([(breaks[:-1, None] + np.diff(breaks)[:, None] * np.arange(SAMPLES) / SAMPLES).ravel(),
                        breaks[-1:]])
    b = run.envelope_at(u)
    touched = run.touching(cu, cb)
    s_touch = ck.arc_lengths(geo, starts, np.ascontiguousarray(cu[touched]))
    touching = [{"s_m": float(s), "speed_mps": math.sqrt(big_l)} for s, big_l in zip(s_touch, cb[touched], strict=True)]
    return ContinuousResult(status, lap, error, touching, ck.arc_lengths(geo, starts, u), np.sqrt(np.maximum(b, 0.0)),
                            float(starts[-1]), message or f"{len(touching)} switching points, {arcs} arcs", arcs,
                            run.envelope_at)


def jumps_of(kappa: np.ndarray, segment_m: np.ndarray, closed: bool) -> list[dict[str, float]]:
    """geometry.curvature_jumps of points with three-point curvature κ [1/m] and chords [m], as
    records: point index, s [m] along the points, κ two points before and three after (outside the
    jump's increments)."""
    at = curvature_jumps(kappa, closed)
    if not len(at):
        return []
    s = np.concatenate([[0.0], np.cumsum(segment_m)])
    n = len(kappa)
    return [{"point": int(i), "s_m": float(s[i]), "kappa_before_per_m": float(kappa[(i - 2) % n]),
             "kappa_after_per_m": float(kappa[(i + 3) % n])} for i in at]


# The interpolation bar is this multiple of |T(cubic) - T(quintic)|: on a smooth line the quintic's
# own error is far smaller (a smooth test line at 5 / 2 / 1 m: cubic 2.1e-5 / 1.4e-6 / 1.1e-6 of the
# lap, quintic 3.6e-7 / 4.0e-9 / 1.9e-10, measured), so the difference is the cubic's error; doubled
# so that a quintic error of the same sign cannot shrink it below that
INTERPOLATION_FACTOR = 2.0


def line_optimum(xy_m: np.ndarray, closed: bool, model: ContinuousModel, start: str = "free",
                 initial_speed_mps: float | None = None, name: str = "line", threads: int | None = None
                 ) -> ContinuousResult:
    """The continuous optimum of a line given as points: on its cubic spline (the curve every
    resampling samples; continuous_optimum), with lap_time_error_s widened by how far the answer
    depends on that interpolation: INTERPOLATION_FACTOR |T(cubic) - T(quintic)|, the quintic spline
    through the same points at the coarser tolerance (`interpolation_error_s`). A bar for the
    smooth curve the points were taken from, not only for the spline; on a noisy line it is wide,
    as the line's lap time is that uncertain.

    :param xy_m: the line's points, shape (n, 2) [m]
    :param closed: a closed lap (periodic splines)
    :param threads: as continuous_optimum's
    :returns: the cubic's ContinuousResult with the widened bar ("inaccurate", bar inf, when the
        quintic's construction does not end solved, the points' curvature jumps, or their rounding
        moves it by more than geometry.ROUNDING_WARN)"""
    cubic = continuous_optimum(spline_curve(xy_m, closed, name), model, start, initial_speed_mps, threads=threads)
    kappa, chords = curvature_per_m(xy_m, closed), segment_lengths_m(xy_m, closed)
    jumps = jumps_of(kappa, chords, closed)
    if jumps:
        # the quintic rings as the cubic does: their difference does not measure the overshoot
        first = jumps[0]
        return replace(cubic, status="inaccurate" if cubic.status == "solved" else cubic.status,
                       lap_time_error_s=math.inf, interpolation_error_s=math.inf, curvature_jumps=jumps,
                       message=f"the line's curvature jumps at {len(jumps)} point(s) (first: point {first['point']}, "
                               f"s = {first['s_m']:.3f} m, {first['kappa_before_per_m']:.6g} -> "
                               f"{first['kappa_after_per_m']:.6g} 1/m): a spline through points overshoots each "
                               f"jump by 13-14 % of it at any spacing, moving the lap by an amount no bar here "
                               f"measures (1-2 % on a stadium); {cubic.lap_time_s:.10g} s is the spline's own "
                               f"optimum (+- {cubic.lap_time_error_s:.1e} s); give the line as a curvature function "
                               f"with breaks there (apexdp_opt.curvature_curve)")
    if cubic.status != "solved":
        return cubic
    share = rounding_share(xy_m, chords, kappa, closed)
    if share > ROUNDING_WARN:
        # the spline's curvature carries the points' rounding over h² (the smooth line at 10^6 points,
        # share 4.5e-6: its lap 8.8e-6 s from the same line's at 130 750 points, outside its bar of 3.8e-6)
        return replace(cubic, status="inaccurate", lap_time_error_s=math.inf, interpolation_error_s=math.inf,
                       message=f"points this dense carry their coordinates' rounding into the spline's curvature "
                               f"(median {share:.1e} of it at the corners, over {ROUNDING_WARN:g}), which no bar here "
                               f"measures; {cubic.lap_time_s:.10g} s is that spline's own optimum (+- "
                               f"{cubic.lap_time_error_s:.1e} s); give the coarser source line")
    try:
        _, _, _, ((q_status, q_lap, _, _, q_message),) = _constructions(
            spline_curve(xy_m, closed, name, degree=5), model, start, initial_speed_mps, (1e-10,), threads)
    except ModelError as exc:  # too few points for a quintic: the interpolation is not measured
        return replace(cubic, status="inaccurate", lap_time_error_s=math.inf, interpolation_error_s=math.inf,
                       message=f"the interpolation error is not measured: {exc}")
    if q_status != "solved":
        return replace(cubic, status="inaccurate", lap_time_error_s=math.inf, interpolation_error_s=math.inf,
                       message=f"the quintic spline's construction ended {q_status}: {q_message}")
    spread = INTERPOLATION_FACTOR * abs(cubic.lap_time_s - q_lap)
    return replace(cubic, lap_time_error_s=cubic.lap_time_error_s + spread, interpolation_error_s=spread)
