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
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
from scipy.integrate import DOP853, OdeSolution
from scipy.optimize import brentq

from .errors import ModelError
from ._kernels import limit_sq_into
from .geometry import SplineLine
from .inputs import G_MPS2, CarConfig, SpeedOptions

Status = Literal["solved", "infeasible", "stalled", "inaccurate"]
_GL_X, _GL_W = np.polynomial.legendre.leggauss(20)
SAMPLES_PER_PIECE = 16  # where g (or the two one-sided conditions) is sampled for sign changes
# an arc stops once this far above L (relative): arcs leave a switching point tangent to L, so a
# margin well above the integration error keeps them from stopping at their start
STOP_ABOVE = 1e-6
FIRST_STEP = 1e-6  # an arc's first step, as a share of its first piece
NEAR_ROOT = 1e-9  # where a root's conditions are also read, as a share of its piece
QUADRATURE_RTOL = 1e-15
ROUNDING_FLOOR = 1e-13  # relative: the least lap_time_error_s claimed


def _root(fn: Callable[[float], float], a: float, b: float) -> float:
    """A sign change of fn in [a, b]: Brent's method, or bisection on the sign where fn jumps
    (a kink of L at the speed cap, a non-finite side)."""
    try:
        return float(brentq(fn, a, b, xtol=1e-15 * max(1.0, abs(a)), rtol=1e-15))
    except ValueError:
        fa = fn(a) > 0
        for _ in range(200):
            mid = 0.5 * (a + b)
            if mid in (a, b):
                break
            if (fn(mid) > 0) == fa:
                a = mid
            else:
                b = mid
        return 0.5 * (a + b)


@dataclass(frozen=True)
class Curve:
    """A path as smooth pieces of a parameter u: piece k spans [breaks[k], breaks[k+1]]; on it
    `evaluate(k, u)` gives (σ = ds/du [m per unit u], κ [1/m], dκ/du), smooth inside the piece.
    u is arc length for a curvature function, the spline parameter for a spline."""

    name: str
    breaks: np.ndarray
    closed: bool
    evaluate: Callable[[int, np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]

    def piece_of(self, u: float) -> int:
        """The piece holding u (the last one for its end)."""
        at = int(np.searchsorted(self.breaks, u, side="right")) - 1
        return min(max(at, 0), len(self.breaks) - 2)

    def piece_length_m(self, k: int, lo: float | None = None, hi: float | None = None) -> float:
        """Arc length [m] of piece k (or of its part [lo, hi])."""
        a = self.breaks[k] if lo is None else lo
        b = self.breaks[k + 1] if hi is None else hi
        u = 0.5 * (b - a) * _GL_X + 0.5 * (a + b)
        sigma, _, _ = self.evaluate(k, u)
        return float(0.5 * (b - a) * (_GL_W @ sigma))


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

    return Curve(name, line.breaks, closed, evaluate)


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

    def lateral(self, kappa: np.ndarray) -> np.ndarray:
        """μ g / (κ - μ C/m) where that is a cornering point, else inf: SpeedProblem.limit_sq's own
        kernel (one rule for what counts as a corner), uncapped."""
        out = np.empty(np.shape(kappa))
        limit_sq_into(np.ascontiguousarray(kappa, dtype=float), self.relief, self.grip * G_MPS2, np.inf, out)
        return out

    def limit(self, kappa: np.ndarray, dkappa_ds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(L [m²/s²], dL/ds [m/s²]) at curvature κ with dκ/ds."""
        lat = self.lateral(kappa)
        cap = self.speed_cap_mps ** 2
        on_lat = lat < cap
        big_l = np.where(on_lat, lat, cap)
        dl = np.where(on_lat, -np.where(on_lat, lat, 0.0) ** 2 / (self.grip * G_MPS2) * dkappa_ds, 0.0)
        return big_l, dl

    def _room(self, kappa: np.ndarray, b: np.ndarray) -> np.ndarray:
        """sqrt(N² - (m κ b / μ)²) / (m g) [-] (0 at and above the lateral limit), factored as
        (N - Y)(N + Y) with N - Y = (m/μ)(κ - μC/m)(L_lat - b) so that no cancellation occurs near L."""
        m, mu = self.mass_kg, self.grip
        n = m * G_MPS2 + self.downforce_kg_per_m * b
        y = m * kappa * b / mu
        coeff = kappa - self.relief
        lat = self.lateral(kappa)
        minus = np.where(np.isfinite(lat), (m / mu) * coeff * (np.where(np.isfinite(lat), lat, 0.0) - b), n - y)
        return np.sqrt(np.maximum(minus, 0.0) * (n + y)) / (m * G_MPS2)

    def _share(self, kappa: np.ndarray, b: np.ndarray) -> np.ndarray:
        """The longitudinal share of the grip at b: the ellipse's room with combined grip, else 1."""
        return self._room(kappa, b) if self.combined_grip else np.ones_like(b)

    def power_margin(self, kappa: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Grip's driving force minus power's, P / √b [N]: > 0 where power binds."""
        assert self.power_w is not None
        return self.mass_kg * self.accel_mps2 * self._share(kappa, b) - self.power_w / np.sqrt(np.maximum(b, 1e-300))

    def slopes(self, kappa: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(D, B): the largest and smallest db/ds at squared speed b [m/s² · 1]: (2/m)(F - k_d b)
        for the largest driving and the largest braking force."""
        m = self.mass_kg
        b = np.maximum(b, 0.0)
        share = self._share(kappa, b)
        drive, brake = m * self.accel_mps2 * share, m * self.braking_mps2 * share
        if not self.accel_limited:
            drive = np.full_like(b, np.inf)
        elif self.power_w is not None:
            drive = np.minimum(drive, self.power_w / np.sqrt(np.maximum(b, 1e-300)))
        drag = self.drag_kg_per_m * b
        return 2.0 / m * (drive - drag), 2.0 / m * (-brake - drag)


@dataclass
class _Arc:
    """One maximum-driving (direction +1) or maximum-braking (direction -1, integrated backward)
    arc: per piece it visited, each visit's (u_lo, u_hi, dense output); `end` its last (u, b)."""

    start_u: float
    start_b: float
    direction: int
    pieces: dict[int, list[tuple[float, float, OdeSolution]]] = field(default_factory=dict)
    end: tuple[float, float] = (math.nan, math.nan)

    def add(self, k: int, ts: list[float], interpolants: list[object]) -> None:
        if not interpolants:
            return
        order = ts if self.direction > 0 else ts[::-1]
        parts = interpolants if self.direction > 0 else interpolants[::-1]
        self.pieces.setdefault(k, []).append((order[0], order[-1], OdeSolution(order, parts)))

    def covers(self, k: int) -> tuple[float, float] | None:
        visits = self.pieces.get(k)
        if not visits:
            return None
        return min(v[0] for v in visits), max(v[1] for v in visits)

    def value(self, k: int, u: np.ndarray) -> np.ndarray:
        """b at u (inside its coverage of piece k; inf outside)."""
        out = np.full(np.shape(u), np.inf)
        for lo, hi, sol in self.pieces.get(k, []):
            inside = (u >= lo) & (u <= hi)
            if np.any(inside):
                out[inside] = np.minimum(out[inside], np.asarray(sol(u[inside])).reshape(-1))
        return out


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

    def record(self) -> dict[str, object]:
        """The JSON fields."""
        return {"status": self.status, "lap_time_s": self.lap_time_s, "lap_time_error_s": self.lap_time_error_s,
                "interpolation_error_s": self.interpolation_error_s,
                "length_m": self.length_m, "switching_points": self.switching_points, "arcs": self.arcs,
                "message": self.message}


class _Solver:
    """One construction of b* at one tolerance."""

    def __init__(self, curve: Curve, model: ContinuousModel, rtol: float, start: str, v0: float | None) -> None:
        self.curve, self.model, self.rtol = curve, model, rtol
        self.start, self.v0 = start, v0
        self.n_pieces = len(curve.breaks) - 1
        self.span = curve.breaks[-1] - curve.breaks[0]
        self.failures = 0  # arcs whose integration failed (DOP853's status)

    # --- the limit curve in the parameter u ------------------------------------------------
    def limit_u(self, k: int, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(L, dL/ds, D at L, B at L) on piece k."""
        sigma, kap, dk = self.curve.evaluate(k, u)
        big_l, dl = self.model.limit(kap, dk / sigma)
        # with combined grip the room is exactly 0 on the lateral limit (ContinuousModel._room's
        # factored form), so D = B = -2 k_d L / m there, the forced slope, with no rounding
        d, b = self.model.slopes(kap, big_l)
        return big_l, dl, d, b

    def _conditions(self, k: int, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        big_l, dl, d, b = self.limit_u(k, u)
        scale = np.abs(dl) + np.abs(d) + np.abs(b) + 1e-12 * big_l
        return (d - dl) / scale, (dl - b) / scale, big_l

    def candidates(self) -> list[tuple[float, float]]:
        """(u, b) where b* may touch L (a superset, see the module docstring); at a breakpoint b is
        the lower of L's one-sided values (a jump of L: a driving arc arrives at, or a braking arc
        leaves, the lower side freely)."""
        out: list[tuple[float, float]] = []
        tol = 1e-9
        one = np.array([0.0])
        for k in range(self.n_pieces):
            lo, hi = self.curve.breaks[k], self.curve.breaks[k + 1]
            u = np.linspace(lo, hi, SAMPLES_PER_PIECE + 1)
            arrive, leave, big_l = self._conditions(k, u)
            prev = k - 1 if k > 0 else (self.n_pieces - 1 if self.curve.closed else None)
            if prev is None:
                if leave[0] >= -tol:
                    out.append((float(lo), float(big_l[0])))
            else:
                one[0] = self.curve.breaks[prev + 1]
                arrive_left, _, left_l = self._conditions(prev, one)
                b_here = min(float(left_l[0]), float(big_l[0]))
                ok_in = left_l[0] > b_here * (1 + 1e-12) or arrive_left[0] >= -tol
                ok_out = big_l[0] > b_here * (1 + 1e-12) or leave[0] >= -tol
                if ok_in and ok_out and math.isfinite(b_here):
                    out.append((float(lo), b_here))
            for f, vals in ((0, arrive), (1, leave)):
                for i in np.flatnonzero(np.sign(vals[:-1]) != np.sign(vals[1:])):
                    def fn(x: float, f: int = f, k: int = k) -> float:
                        return float(self._conditions(k, np.array([x]))[f][0])
                    root = _root(fn, u[i], u[i + 1])
                    # both conditions hold at the root, or arbitrarily close to it: without drag D =
                    # B = 0 and both are ±L'/|L'|, so at a smooth minimum of L one of them is -1 at
                    # any root short of L' = 0 exactly (such minima were missed: a smooth line 9 %
                    # fast without drag, measured); each is checked just left and right as well
                    near = np.array([max(lo, root - NEAR_ROOT * (hi - lo)), root, min(hi, root + NEAR_ROOT * (hi - lo))])
                    a, c, b_root = self._conditions(k, near)
                    if a.max() >= -1e-6 and c.max() >= -1e-6 and math.isfinite(b_root[1]):
                        out.append((float(root), float(b_root[1])))
        if not self.curve.closed:
            end = np.array([self.curve.breaks[-1]])
            big_l = self._conditions(self.n_pieces - 1, end)[2]
            out.append((float(end[0]), float(big_l[0])))
        return sorted(set(out))

    # --- arcs --------------------------------------------------------------------------------
    def _rhs(self, k: int, direction: int) -> Callable[[float, np.ndarray], np.ndarray]:
        model = self.model

        def f(u: float, y: np.ndarray) -> np.ndarray:
            sigma, kap, _ = self.curve.evaluate(k, np.array([u]))
            d, b = model.slopes(kap, np.array([y[0]]))
            return (d if direction > 0 else b) * sigma

        return f

    def arc(self, u0: float, b0: float, direction: int, stop_above: bool = True) -> _Arc:
        """Integrate from (u0, b0) in `direction` until the arc rises above L by STOP_ABOVE (unless
        `stop_above` is False), reaches the open path's end, or (closed) has gone once round."""
        arc = _Arc(u0, b0, direction)
        breaks, closed = self.curve.breaks, self.curve.closed
        k = self.curve.piece_of(u0)
        if direction < 0 and u0 == breaks[k]:  # backward from a piece's start: into the piece before
            if k == 0 and not closed:
                return arc
            k, u0 = (k - 1, u0) if k > 0 else (self.n_pieces - 1, breaks[-1])
        if direction > 0 and u0 == breaks[k + 1]:  # forward from the path's end
            if not closed:
                return arc
            k, u0 = 0, breaks[0]
        u, b = u0, b0
        travelled = 0.0
        while True:
            end = breaks[k + 1] if direction > 0 else breaks[k]
            if u != end:
                ts, parts, u_end, b, reason = self._piece(k, direction, u, b, end, travelled == 0, stop_above)
                arc.add(k, ts, parts)
                travelled += abs(u_end - u)
                u = u_end
                arc.end = (u, b)
                if reason:
                    self.failures += reason == "failed"
                    return arc
            if travelled >= self.span * (1 - 1e-12):
                return arc
            if direction > 0:
                if k + 1 < self.n_pieces:
                    k += 1
                elif closed:
                    k, u = 0, breaks[0]
                else:
                    return arc
            else:
                if k > 0:
                    k -= 1
                elif closed:
                    k, u = self.n_pieces - 1, breaks[-1]
                else:
                    return arc

    def _piece(self, k: int, direction: int, u: float, b: float, end: float, first: bool, stop_above: bool = True
               ) -> tuple[list[float], list[object], float, float, str]:
        """Integrate one arc across piece k from (u, b) towards `end`: (step ends, interpolants,
        where it stopped, b there, why: "" at `end`, "limit" above L, "rest" at b <= 0, "failed").
        Where the power row starts or stops binding the driving force has a kink in b: the step is
        cut there (root of the margin on the dense output) and the integration restarted, else
        DOP853 carries an error of 5e-7 past it at rtol 1e-10 (Monza, measured)."""
        ts: list[float] = [u]
        parts: list[object] = []
        one = np.array([0.0])

        def margin(x: float, y: float) -> float:
            one[0] = x
            sigma, kap, _ = self.curve.evaluate(k, one)
            return float(self.model.power_margin(kap, np.array([y]))[0])

        watch = direction > 0 and self.model.power_w is not None and self.model.accel_limited
        side = restarted = False
        while True:
            # off a switching point the room grows like sqrt(L - b) while f(u0) = 0: the default
            # first step (from f and its first difference) is far too long there
            solver = DOP853(self._rhs(k, direction), u, np.array([b]), end, rtol=self.rtol,
                            atol=self.rtol * max(b, 1.0), first_step=FIRST_STEP * abs(end - u) if first else None)
            first = False
            side = (not side if restarted else margin(u, b) > 0) if watch else False
            restarted = False
            while solver.status == "running":
                t_old, y_old = solver.t, solver.y.copy()
                solver.step()
                if solver.status == "failed":
                    return ts, parts, solver.t, float(solver.y[0]), "failed"
                dense = solver.dense_output()
                t_new, b_new = solver.t, float(solver.y[0])
                if watch and (margin(t_new, b_new) > 0) != side and not t_old == u == t_new:
                    def cross(x: float, dense: object = dense) -> float:
                        return margin(x, float(dense(x)[0]))  # type: ignore[operator]

                    t_cut = _root(cross, min(t_old, t_new), max(t_old, t_new))
                    # the step's stages straddled the kink: integrate again from its start to the cut
                    sub = DOP853(self._rhs(k, direction), t_old, y_old, t_cut, rtol=self.rtol,
                                 atol=self.rtol * max(float(y_old[0]), 1.0))
                    while sub.status == "running":
                        sub.step()
                        if sub.status == "running" or sub.status == "finished":
                            ts.append(sub.t)
                            parts.append(sub.dense_output())
                    if sub.status == "failed":
                        return ts, parts, sub.t, float(sub.y[0]), "failed"
                    u, b = sub.t, float(sub.y[0])
                    restarted = True
                    break
                ts.append(t_new)
                parts.append(dense)
                big_l = self.limit_u(k, np.array([t_new]))[0][0]
                if stop_above and b_new > big_l * (1 + STOP_ABOVE):
                    return ts, parts, t_new, b_new, "limit"
                if b_new <= 0:
                    return ts, parts, t_new, b_new, "rest"
            if not restarted:
                return ts, parts, solver.t, float(solver.y[0]), ""
            if u == end:
                return ts, parts, u, b, ""

    def periodic_orbit(self) -> _Arc | None:
        """Where b* touches L nowhere on a closed lap (a circle with drag; IMS at 300 kW, whose
        candidates all lie above the car's top speed: their arcs ran a lap and were still 3.5 % high)
        b* is a periodic maximum-driving arc: b(u0) a fixed point of the one-lap return map P
        (increasing), u0 the breakpoint where L is least, by Brent's method on P(b) - b, the arcs not
        stopped above L. None when P(L(u0)) >= L(u0). Taken only when no candidate is touched: with
        touches, arcs from them bound b* tightly, and one root of P(b) - b need not be the greatest
        (on Monza the orbit moved the lap by 4.3e-9 s, six times the bar)."""
        starts = self.curve.breaks[:-1]
        values = [self.limit_at(float(u)) for u in starts]
        at = int(np.argmin(values))
        u0, top = float(starts[at]), float(values[at])
        if not math.isfinite(top):
            return None

        def excess(b0: float) -> float:
            return self.arc(u0, b0, +1, stop_above=False).end[1] - b0

        if excess(top) >= 0:
            return None
        b0 = brentq(excess, 1e-9 * top, top, xtol=1e-15 * top, rtol=1e-15)
        return self.arc(u0, b0, +1, stop_above=False)

    def touching(self, arcs: list[_Arc], points: list[tuple[float, float]]) -> list[tuple[float, float]]:
        """The candidates (u, L) where the envelope of `arcs` reaches L (to 1e-9 relative)."""
        out = []
        for p, big_l in points:
            k = self.curve.piece_of(p)
            at = np.array([p])
            b_star = min([self.envelope(arcs, k, at)[0][0]] + [a.value(k - 1, at)[0] for a in arcs if k > 0])
            if math.isfinite(big_l) and b_star >= big_l * (1 - 1e-9):
                out.append((p, big_l))
        return out

    def limit_at(self, u: float) -> float:
        k = self.curve.piece_of(u)
        return float(self.limit_u(k, np.array([u]))[0][0])

    # --- the envelope --------------------------------------------------------------------------
    def envelope(self, arcs: list[_Arc], k: int, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(b*, which: -1 for L, else the arc's index) on piece k."""
        big_l = self.limit_u(k, u)[0]
        best, which = big_l.copy(), np.full(len(u), -1)
        for i, a in enumerate(arcs):
            if a.covers(k) is None:
                continue
            v = a.value(k, u)
            better = v < best
            best[better], which[better] = v[better], i
        return best, which

    def _gauss(self, arcs: list[_Arc], k: int, p0: float, p1: float, root: tuple[float, float] | None
               ) -> tuple[float, float]:
        """20-point Gauss–Legendre of σ / √b* over [p0, p1]; with `root` = (u0, Δ) the interval is in
        τ and u = u0 + Δ τ² (du = 2 Δ τ dτ): a part that starts at rest, where 1/√b* ~ 1/√(u - u0)."""
        x = 0.5 * (p1 - p0) * _GL_X + 0.5 * (p0 + p1)
        jac = np.ones_like(x)
        if root is not None:
            jac = 2 * root[1] * x
            x = root[0] + root[1] * x * x
        b_star, _ = self.envelope(arcs, k, x)
        sigma = self.curve.evaluate(k, x)[0]
        with np.errstate(divide="ignore", invalid="ignore"):  # at rest the lap is inf: "stalled"
            value = 0.5 * (p1 - p0) * float(_GL_W @ (jac * sigma / np.sqrt(np.maximum(b_star, 0.0))))
        return value, float(np.min(b_star))

    def _quadrature(self, arcs: list[_Arc], k: int, p0: float, p1: float, whole: float | None = None,
                    depth: int = 0, root: tuple[float, float] | None = None) -> tuple[float, float]:
        """∫ σ / √b* du over [p0, p1] (b* smooth there) by 20-point Gauss–Legendre, halved until the
        halves agree with the whole to QUADRATURE_RTOL (one rule over a 300 m straight of the
        stadium was 2.8e-9 s off: 1/√b varies fivefold along it); (value, smallest b* seen). A part
        starting at rest (b* = 0 at p0: an exact start at 0) is integrated in τ, u = p0 + (p1 - p0) τ²
        (without: 5.3e-10 s off a closed form, 90 bars)."""
        if depth == 0 and root is None:
            b_start = self.envelope(arcs, k, np.array([p0]))[0][0]
            if b_start <= 1e-12 * max(1.0, float(self.envelope(arcs, k, np.array([p1]))[0][0])):
                return self._quadrature(arcs, k, 0.0, 1.0, None, 0, (p0, p1 - p0))
        if whole is None:
            whole, _ = self._gauss(arcs, k, p0, p1, root)
        mid = 0.5 * (p0 + p1)
        left, low_l = self._gauss(arcs, k, p0, mid, root)
        right, low_r = self._gauss(arcs, k, mid, p1, root)
        if abs(left + right - whole) <= QUADRATURE_RTOL * abs(left + right) or depth >= 40 or not math.isfinite(whole):
            return left + right, min(low_l, low_r)
        a, la = self._quadrature(arcs, k, p0, mid, left, depth + 1, root)
        b, lb = self._quadrature(arcs, k, mid, p1, right, depth + 1, root)
        return a + b, min(la, lb)

    def lap_time(self, arcs: list[_Arc]) -> tuple[float, float, list[tuple[float, float]]]:
        """(∫ σ / √b* du, min b*, samples (u, b*)) over every piece."""
        total = 0.0
        lowest = math.inf
        samples: list[tuple[float, float]] = []
        for k in range(self.n_pieces):
            lo, hi = self.curve.breaks[k], self.curve.breaks[k + 1]
            cuts = [lo, hi]
            for a in arcs:
                cov = a.covers(k)
                if cov is not None:
                    cuts += [c for c in cov if lo < c < hi]
                    cuts += [s[0] for s in a.pieces[k] if lo < s[0] < hi]  # steps end where DOP853 chose
            cuts = sorted(set(cuts))
            for a0, a1 in zip(cuts[:-1], cuts[1:], strict=True):
                grid = np.linspace(a0, a1, 9)
                vals, which = self.envelope(arcs, k, grid)
                parts = [a0]
                for i in np.flatnonzero(which[:-1] != which[1:]):
                    w0, w1 = which[i], which[i + 1]

                    def diff(x: float, w0: int = w0, w1: int = w1, k: int = k) -> float:
                        xs = np.array([x])
                        f0 = self.limit_u(k, xs)[0][0] if w0 < 0 else arcs[w0].value(k, xs)[0]
                        f1 = self.limit_u(k, xs)[0][0] if w1 < 0 else arcs[w1].value(k, xs)[0]
                        return float(f0 - f1) if math.isfinite(f0 - f1) else (1.0 if f0 > f1 else -1.0)

                    parts.append(_root(diff, grid[i], grid[i + 1]))
                parts.append(a1)
                for p0, p1 in zip(parts[:-1], parts[1:], strict=True):
                    if p1 > p0:
                        value, low = self._quadrature(arcs, k, p0, p1)
                        total += value
                        lowest = min(lowest, low)
                samples += list(zip(grid[:-1].tolist(), vals[:-1].tolist(), strict=True))
        samples.append((float(self.curve.breaks[-1]), float(self.envelope(arcs, self.n_pieces - 1,
                                                                           np.array([self.curve.breaks[-1]]))[0][0])))
        return total, lowest, samples

    def solve(self) -> tuple[Status, float, list[_Arc], list[tuple[float, float]], list[tuple[float, float]], str]:
        model = self.model
        if not model.braking_mps2 > 0:
            raise ModelError("continuous optimum: the car needs a braking limit > 0")
        points = self.candidates()
        arcs: list[_Arc] = []
        u_start = float(self.curve.breaks[0])
        if not self.curve.closed:
            b0 = self.limit_at(u_start)
            if self.start != "free" and self.v0 is not None:
                b0 = min(b0, self.v0 ** 2) if self.start == "at_most" else self.v0 ** 2
            if model.accel_limited:
                arcs.append(self.arc(u_start, b0, +1))
            elif self.start != "free":
                arcs.append(_Arc(u_start, b0, +1))  # no driving limit: the start bounds only b(0)
        for p, b in points:
            if not math.isfinite(b):
                continue
            if model.accel_limited:
                arcs.append(self.arc(p, b, +1))
            arcs.append(self.arc(p, b, -1))
        if self.curve.closed and model.accel_limited and not self.touching(arcs, points):
            # b* touches L nowhere (every candidate's own lap came back below it): its periodic orbit
            orbit = self.periodic_orbit()
            if orbit is not None:
                arcs.append(orbit)
        lap, lowest, samples = self.lap_time(arcs)
        if self.start == "exactly" and self.v0 is not None and not self.curve.closed:
            braking_bound = min([a.value(0, np.array([u_start]))[0] for a in arcs if a.direction < 0] + [math.inf])
            if braking_bound < self.v0 ** 2 * (1 - 1e-9) or self.v0 ** 2 > self.limit_at(u_start) * (1 + 1e-12):
                return ("infeasible", math.inf, arcs, points, samples,
                        f"no feasible profile starts at exactly {self.v0} m/s: at most "
                        f"{math.sqrt(max(min(braking_bound, self.limit_at(u_start)), 0.0)):.9g} m/s")
        if not (math.isfinite(lap) and lowest > 0):
            return ("stalled", math.inf, arcs, points, samples,
                    "the car comes to rest on the line (no finite lap time)")
        if self.failures:
            return ("inaccurate", lap, arcs, points, samples,
                    f"{self.failures} arc integration(s) failed (DOP853): their bounds are missing")
        return "solved", lap, arcs, points, samples, ""


def continuous_optimum(curve: Curve, model: ContinuousModel, start: str = "free", initial_speed_mps: float | None = None,
                       tolerances: tuple[float, float] = (1e-10, 1e-12)) -> ContinuousResult:
    """The continuous optimum of the §7 model on `curve` (MODEL.md §10).

    :param curve: spline_curve(...) of a racing line, or curvature_curve(...) of a curvature function
    :param model: ContinuousModel.of(car, options, surface_grip)
    :param start: "free", "at_most" or "exactly" (an open path's start; a closed lap ignores it)
    :param initial_speed_mps: the start speed [m/s] for "at_most"/"exactly"
    :param tolerances: the two DOP853 relative tolerances; the lap time is the finer one's, its error
        the difference
    :returns: a ContinuousResult (lap time [s], its error [s], switching points, the sampled profile)"""
    solvers = [_Solver(curve, model, tol, start, initial_speed_mps) for tol in tolerances]
    coarse, fine = (one.solve() for one in solvers)
    solver = solvers[1]
    status, lap, arcs, points, samples, message = fine
    if status == "solved" and coarse[0] == "solved":
        # the two tolerances' difference, never below the rounding of the sum over the pieces
        error = max(abs(fine[1] - coarse[1]), ROUNDING_FLOOR * fine[1])
    else:
        error = math.inf
        if status == "solved":
            status, message = "inaccurate", f"the coarser tolerance ended {coarse[0]}: {coarse[5]}"
    u = np.array([s for s, _ in samples])
    b = np.array([v for _, v in samples])
    lengths = np.array([curve.piece_length_m(k) for k in range(solver.n_pieces)])
    starts = np.concatenate([[0.0], np.cumsum(lengths)])

    def arc_length(x: float) -> float:
        k = curve.piece_of(x)
        return float(starts[k] + curve.piece_length_m(k, curve.breaks[k], x))

    touching = [{"s_m": arc_length(p), "speed_mps": math.sqrt(big_l)} for p, big_l in solver.touching(arcs, points)]
    s_m = np.array([arc_length(x) for x in u])

    def squared_speed_at(where: np.ndarray) -> np.ndarray:
        where = np.atleast_1d(np.asarray(where, dtype=float))
        out = np.empty(len(where))
        for i, x in enumerate(where):
            out[i] = solver.envelope(arcs, curve.piece_of(x), np.array([x]))[0][0]
        return out

    return ContinuousResult(status, lap, error, touching, s_m, np.sqrt(np.maximum(b, 0.0)), float(starts[-1]),
                            message or f"{len(touching)} switching points, {len(arcs)} arcs", len(arcs),
                            squared_speed_at)


# The interpolation bar is this multiple of |T(cubic) - T(quintic)|: on a smooth line the quintic's
# own error is far smaller (a smooth test line at 5 / 2 / 1 m: cubic 2.1e-5 / 1.4e-6 / 1.1e-6 of the
# lap, quintic 3.6e-7 / 4.0e-9 / 1.9e-10, measured), so the difference is the cubic's error; doubled
# so that a quintic error of the same sign cannot shrink it below that
INTERPOLATION_FACTOR = 2.0


def line_optimum(xy_m: np.ndarray, closed: bool, model: ContinuousModel, start: str = "free",
                 initial_speed_mps: float | None = None, name: str = "line") -> ContinuousResult:
    """The continuous optimum of a line given as points: on its cubic spline (the curve every
    resampling samples; continuous_optimum), with lap_time_error_s widened by how far the answer
    depends on that interpolation: INTERPOLATION_FACTOR |T(cubic) - T(quintic)|, the quintic spline
    through the same points at the coarser tolerance (`interpolation_error_s`). A bar for the
    smooth curve the points were taken from, not only for the spline; on a noisy line it is wide,
    as the line's lap time is that uncertain.

    :param xy_m: the line's points, shape (n, 2) [m]
    :param closed: a closed lap (periodic splines)
    :returns: the cubic's ContinuousResult with the widened bar ("inaccurate", bar inf, when the
        quintic's construction does not end solved)"""
    cubic = continuous_optimum(spline_curve(xy_m, closed, name), model, start, initial_speed_mps)
    if cubic.status != "solved":
        return cubic
    try:
        quintic = continuous_optimum(spline_curve(xy_m, closed, name, degree=5), model, start, initial_speed_mps,
                                     tolerances=(1e-10, 1e-10))
    except ModelError as exc:  # too few points for a quintic: the interpolation is not measured
        return replace(cubic, status="inaccurate", lap_time_error_s=math.inf, interpolation_error_s=math.inf,
                       message=f"the interpolation error is not measured: {exc}")
    if quintic.status != "solved":
        return replace(cubic, status="inaccurate", lap_time_error_s=math.inf, interpolation_error_s=math.inf,
                       message=f"the quintic spline's construction ended {quintic.status}: {quintic.message}")
    spread = INTERPOLATION_FACTOR * abs(cubic.lap_time_s - quintic.lap_time_s)
    return replace(cubic, lap_time_error_s=cubic.lap_time_error_s + spread, interpolation_error_s=spread)
