"""The road band (MODEL.md §11): the centerline's interpolating cubic spline (periodic on a closed
track), resampled at equal arc-length steps h, with its unit tangent, left normal, signed
curvature κ_c, its derivative κ_c' and the widths, and the admissible offsets of a car of a given
width with a safety margin."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.ndimage import minimum_filter1d

from ..errors import ModelError
from ..geometry import SplineLine, line_defect
from ..inputs import Track, _frozen

# The safety margin e [m] kept between the car's side and the road's edge unless the user gives one.
DEFAULT_MARGIN_M = 0.25
# Fine samples per grid step when the arc length is inverted to place the grid: the spline's speed
# |r'(u)| varies by a few per cent per piece, so linear interpolation of u in s on a grid 16x finer
# places every point within ~1e-7 h of its equal-step position (checked in the tests).
_FINE = 16


@dataclass(frozen=True)
class Band:
    """The centerline c(s) on an equal grid s_i = i h and what a line along it may use.

    Arrays have shape (N,) (or (N, 2)): N grid points; a closed band's last point joins the
    first over one more step h.

    :param name: the track's name (errors name it)
    :param closed: a closed lap
    :param step_m: h, the grid's arc-length step [m]
    :param xy_m: c(s_i) [m]
    :param normal: ν(s_i), the unit normal to the left
    :param curvature_per_m: κ_c(s_i), signed (left turns positive) [1/m]
    :param curvature_slope_per_m2: κ_c'(s_i) = dκ_c/ds [1/m²]
    :param width_left_m, width_right_m: road widths to each side [m]: at each grid point the narrowest
        within one step either side
    :param offset_lo_m, offset_hi_m: the admissible offsets n: −(w_r − w_car/2 − e) ≤ n ≤ w_l − w_car/2 − e [m]
    """

    name: str
    closed: bool
    step_m: float
    xy_m: np.ndarray
    normal: np.ndarray
    curvature_per_m: np.ndarray
    curvature_slope_per_m2: np.ndarray
    width_left_m: np.ndarray
    width_right_m: np.ndarray
    offset_lo_m: np.ndarray
    offset_hi_m: np.ndarray

    def __post_init__(self) -> None:
        for name in ("xy_m", "normal", "curvature_per_m", "curvature_slope_per_m2", "width_left_m",
                     "width_right_m", "offset_lo_m", "offset_hi_m"):
            object.__setattr__(self, name, _frozen(np.asarray(getattr(self, name), dtype=float)))

    @property
    def n(self) -> int:
        """Grid points N."""
        return len(self.curvature_per_m)

    @property
    def length_m(self) -> float:
        """The centerline's length [m] (a closed lap's includes the closing step)."""
        return self.step_m * (self.n if self.closed else self.n - 1)

    @property
    def tangent(self) -> np.ndarray:
        """τ(s_i), the unit tangent (ν turned right by 90°)."""
        return np.column_stack([self.normal[:, 1], -self.normal[:, 0]])

    def points_m(self, offset_m: np.ndarray) -> np.ndarray:
        """The line c_i + n_i ν_i [m], shape (N, 2), of offsets n shape (N,) [m]."""
        return self.xy_m + np.asarray(offset_m, dtype=float)[:, None] * self.normal


def _widths_at(track: Track, u_grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The widths (left, right) [m] at the centerline spline's parameters u_grid, linear in the
    parameter (the points' chord-length fraction) between the given points (periodic when closed)."""
    centre = np.asarray(track.centerline_m, dtype=float)
    ring = np.vstack([centre, centre[:1]]) if track.closed else centre
    chord = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(ring, axis=0).T))])
    out = []
    for w in (track.width_left_m, track.width_right_m):
        assert w is not None
        ww = np.concatenate([w, w[:1]]) if track.closed else np.asarray(w)
        out.append(np.interp(u_grid, chord / chord[-1], ww))
    return out[0], out[1]


def _check_widths(track: Track) -> None:
    for side, w in (("width_left_m", track.width_left_m), ("width_right_m", track.width_right_m)):
        assert w is not None
        bad = np.flatnonzero(~(np.asarray(w) > 0) | ~np.isfinite(w))
        if len(bad):
            raise ModelError(f"track {track.name!r} ({track.source or 'in memory'}): centerline point {int(bad[0])}: "
                             f"{side} must be a finite width > 0 m, got {w[bad[0]]!r}")


def track_with_widths(track: Track) -> Track:
    """The track with per-point widths: its own, or half its road width to each side (the seed
    format's single road width). ModelError when it has no centerline or no width."""
    from dataclasses import replace

    if track.centerline_m is None:
        raise ModelError(f"track {track.name!r}: no centerline: the band of §11 needs one (with widths)")
    if track.width_left_m is not None and track.width_right_m is not None:
        return track
    if not (track.road_width_m > 0 and math.isfinite(track.road_width_m)):
        raise ModelError(f"track {track.name!r}: no widths and no road width: the band needs one")
    half = np.full(len(track.centerline_m), track.road_width_m / 2)
    return replace(track, width_left_m=half, width_right_m=half.copy())


def band_of(track: Track, spacing_m: float, car_width_m: float, margin_m: float = DEFAULT_MARGIN_M,
            allowance_m: float = 0.0) -> Band:
    """The band of `track`'s centerline at a grid step close to `spacing_m` (the lap divided into
    equal steps), for a car `car_width_m` wide keeping `margin_m` from each edge, and `allowance_m`
    more at the grid points where the band leaves room for it (an optimiser's reserve for the curve
    between them; where it does not, the offsets close on the band's middle).

    :raises ModelError: naming the track and the centerline or grid point where a width is not a
        finite number > 0, two centerline points repeat, the band is narrower than the car plus its
        margins, or the normals cross inside the admissible band (n κ_c ≥ 1: refused, not smoothed)"""
    track = track_with_widths(track)
    _check_widths(track)
    if not (spacing_m > 0 and math.isfinite(spacing_m)):
        raise ModelError(f"spacing must be a finite number > 0 m, got {spacing_m!r}")
    if not (margin_m >= 0 and math.isfinite(margin_m)):
        raise ModelError(f"margin must be a finite number >= 0 m, got {margin_m!r}")
    centre = np.asarray(track.centerline_m, dtype=float)
    where = f"track {track.name!r} ({track.source or 'in memory'})"
    defect = line_defect(centre, track.closed)
    if defect is not None:
        raise ModelError(f"{where}: centerline point {defect[0]}: {defect[1]}")
    if not track.closed and np.hypot(*(centre[-1] - centre[0])) <= 1e-9 * max(1.0, float(np.ptp(centre))):
        raise ModelError(f"{where}: centerline point {len(centre) - 1}: an open track's last point repeats its first "
                         f"(a lap: load it as closed)")
    grid = _grid(SplineLine.of(centre, track.closed), track.closed, spacing_m, max(_FINE * len(centre), 64))
    # each grid point takes the narrowest width within one step either side (on the fine samples):
    # the line between two grid points must fit where the road narrows between them. Measured
    # without it: Catalunya's iterated line 0.29 m outside on its resampled curve, where the
    # database's width drops by 0.3 m within a few metres between two grid points.
    fine_left, fine_right = _widths_at(track, grid.u_fine)
    fine_s = grid.s_fine
    if track.closed:  # u_fine repeats the first sample at its end
        fine_left, fine_right, fine_s = fine_left[:-1], fine_right[:-1], fine_s[:-1]
    return _band(track.name, where, grid, fine_s, fine_left, fine_right, car_width_m, margin_m, allowance_m)


@dataclass(frozen=True)
class _Grid:
    """A reference curve's equal-step grid (`_grid`): the step h, the grid's spline parameters u,
    positions, normals, curvature and its slope, and the fine samples (spline parameter u_fine, arc
    lengths s_fine)."""

    closed: bool
    step_m: float
    u: np.ndarray
    xy_m: np.ndarray
    normal: np.ndarray
    curvature_per_m: np.ndarray
    curvature_slope_per_m2: np.ndarray
    u_fine: np.ndarray
    s_fine: np.ndarray


def _grid(spline: SplineLine, closed: bool, spacing_m: float, fine_n: int) -> _Grid:
    """The spline at equal arc-length steps close to `spacing_m`: positions, left normals, signed
    curvature and dκ/ds, from its derivatives (arc length inverted on `fine_n` samples)."""
    _, fine = spline.sample(fine_n)
    s_fine = np.concatenate([[0.0], np.cumsum(fine.segment_length_m)])
    u_fine = np.linspace(0.0, 1.0, len(s_fine))
    total = float(s_fine[-1])
    steps = max(int(round(total / spacing_m)), 4)
    n = steps if closed else steps + 1
    h = total / steps
    u = np.interp(h * np.arange(n), s_fine, u_fine)
    k = spline.piece_of(u)
    (x, y), (x1, y1), (x2, y2), (x3, y3) = spline.derivatives(k, u, 3)
    speed = np.hypot(x1, y1)
    cross = x1 * y2 - y1 * x2
    kappa = cross / speed ** 3
    dkappa_du = ((x1 * y3 - y1 * x3) * speed ** 2 - 3 * cross * (x1 * x2 + y1 * y2)) / speed ** 5
    normal = np.column_stack([-y1, x1]) / speed[:, None]
    return _Grid(closed, h, u, np.column_stack([x, y]), normal, kappa, dkappa_du / speed, u_fine, s_fine)


def _band(name: str, where: str, grid: _Grid, fine_s: np.ndarray, fine_left: np.ndarray, fine_right: np.ndarray,
          car_width_m: float, margin_m: float, allowance_m: float) -> Band:
    """The band of `grid` whose widths at arc lengths `fine_s` are `fine_left`, `fine_right` [m]: at
    each grid point the narrowest within one step either side, the car's half width and the
    margin taken off, `allowance_m` more where the band leaves room; refused (ModelError naming
    `where` and the grid point) where it is narrower than the car or the normals cross in it."""
    h, n = grid.step_m, len(grid.curvature_per_m)
    window = 2 * int(math.ceil(h / float(np.min(np.diff(fine_s))))) + 1
    narrowest = [minimum_filter1d(w, window, mode="wrap" if grid.closed else "nearest") for w in (fine_left, fine_right)]
    at = np.minimum(np.searchsorted(fine_s, h * np.arange(n)), len(narrowest[0]) - 1)
    w_left, w_right = narrowest[0][at], narrowest[1][at]
    half = car_width_m / 2 + margin_m
    lo, hi = -(w_right - half), w_left - half
    narrow = np.flatnonzero(hi < lo)
    if len(narrow):
        i = int(narrow[0])
        raise ModelError(f"{where}: grid point {i} (s = {i * h:.1f} m): the band ({w_left[i] + w_right[i]:.3f} m) is "
                         f"narrower than the car ({car_width_m:g} m) plus its margins (2 x {margin_m:g} m)")
    if allowance_m > 0:
        mid = 0.5 * (lo + hi)
        lo, hi = np.minimum(lo + allowance_m, mid), np.maximum(hi - allowance_m, mid)
    kappa = grid.curvature_per_m
    reach = np.maximum(hi * kappa, lo * kappa)
    crossing = np.flatnonzero(reach >= 1.0)
    if len(crossing):
        i = int(crossing[0])
        raise ModelError(f"{where}: grid point {i} (s = {i * h:.1f} m): the normals cross inside the band: the "
                         f"reference's radius {1 / abs(kappa[i]):.3f} m is within the admissible offset "
                         f"[{lo[i]:.3f}, {hi[i]:.3f}] m (refused, not smoothed)")
    return Band(name, grid.closed, h, grid.xy_m, grid.normal, kappa, grid.curvature_slope_per_m2, w_left, w_right,
                lo, hi)


# A band about another reference line than the centerline (MODEL.md §11, route (b)'s line): the
# reference is smoothed by FITPACK's smoothing spline with residual budget N σ² (N its points),
# σ = REFERENCE_SMOOTHING_M. Measured on YasMarina at 2 m (the iterated minimum-curvature line as
# reference, route (b)): σ 0.02 m 122.34 s, 0.05 m 121.94 s, 0.2 m 130.45 s (the last cuts corners
# by 0.9 m and IPOPT stops at a poor line); the centerline's band 124.89 s.
REFERENCE_SMOOTHING_M = 0.05
# Offsets toward the reference's centre of curvature stop at this share of its radius: its normals
# meet at the centre (Norisring's and Sakhir's hairpins have road 17.5 and 15.4 m inward of references
# of radius 17.3 and 15.0 m; Austin's first corner, 22 m wide at a 12.6 m centerline radius, has road
# past the apex on a normal), and at half the radius the line's grid steps stay ≥ h/2 apart.
REACH_SHARE = 0.5
# The road's edges as points this far apart along the centerline (their distance to a point is
# then within ~1 mm of the edge curve's at a clearance of 1 m), and the step the admissible offsets
# are searched with along each normal (below the clearance, so an edge cannot be stepped over).
EDGE_STEP_M = 0.1
CLEARANCE_STEP_M = 0.25
_BISECTIONS = 12


def road_edges(track: Track) -> tuple[np.ndarray, np.ndarray]:
    """(left, right) edges of the road [m], shapes (m, 2): the centerline's spline c(u) ± its widths
    along its normals (the road `band_of` describes), sampled every EDGE_STEP_M along it."""
    track = track_with_widths(track)
    _check_widths(track)
    centre = np.asarray(track.centerline_m, dtype=float)
    spline = SplineLine.of(centre, track.closed)
    grid = _grid(spline, track.closed, EDGE_STEP_M, max(_FINE * len(centre), 64))
    left, right = _widths_at(track, grid.u)
    return grid.xy_m + left[:, None] * grid.normal, grid.xy_m - right[:, None] * grid.normal


def on_road(left: np.ndarray, right: np.ndarray, closed: bool, points_m: np.ndarray) -> np.ndarray:
    """Whether each point lies on the road between the edges `left` and `right` (`road_edges`): a
    closed road is the ring between its two edge loops (inside exactly one of them), an open one the
    polygon of the left edge and the right edge reversed, each run on 1 m past its ends."""
    from matplotlib.path import Path

    if closed:
        return Path(left).contains_points(points_m) != Path(right).contains_points(points_m)
    # an open road's polygon runs on 1 m past its start and finish lines, on which a line's ends lie
    ends = [np.vstack([e[0] - (e[1] - e[0]) / np.hypot(*(e[1] - e[0])), e, e[-1] + (e[-1] - e[-2]) / np.hypot(*(e[-1] - e[-2]))])
            for e in (left, right)]
    return Path(np.vstack([ends[0], ends[1][::-1]])).contains_points(points_m)


def smoothed_line(points_m: np.ndarray, closed: bool, sigma_m: float = REFERENCE_SMOOTHING_M,
                  step_m: float = 0.5) -> np.ndarray:
    """The points' smoothing spline (FITPACK splprep, residual budget N σ², periodic when closed;
    an open line's ends weighted 1000× so they stay on its ends), sampled about `step_m` apart [m]."""
    from scipy.interpolate import splev, splprep

    p = np.asarray(points_m, dtype=float)
    ring = np.vstack([p, p[:1]]) if closed else p
    weights = np.ones(len(ring))
    if not closed:
        weights[[0, -1]] = 1e3
    tck, _ = splprep([ring[:, 0], ring[:, 1]], w=weights, s=len(p) * sigma_m ** 2, per=1 if closed else 0, k=3)
    length = float(np.sum(np.hypot(*np.diff(ring, axis=0).T)))
    m = max(int(length / step_m), 8)
    u = np.linspace(0.0, 1.0, m + 1)[:-1] if closed else np.linspace(0.0, 1.0, m)
    return np.column_stack(splev(u, tck))


def band_about(track: Track, reference_m: np.ndarray, spacing_m: float, car_width_m: float,
               margin_m: float = DEFAULT_MARGIN_M, allowance_m: float = 0.0) -> Band:
    """The band of `track`'s road about another reference line `reference_m` (shape (m, 2) [m],
    inside the road, e.g. `smoothed_line` of a line of this toolkit): its spline's equal-step grid,
    and along each normal the offsets where the car's centre keeps half its width plus `margin_m`
    from both of the road's edges (`road_edges`; Euclidean distance, so at least as strict as the
    widths along the centerline's normals): on the road's stretch of the normal through the
    reference (up to where it meets an edge, and toward its centre of curvature at most REACH_SHARE
    of its radius), the admissible interval at or nearest the reference. The band's widths are then
    those offsets plus the car's half width and the margin.

    :raises ModelError: naming the reference's grid point where its normal finds no admissible
        offset, and as `band_of` (narrower than the car, crossing normals)"""
    from scipy.spatial import cKDTree

    where = f"track {track.name!r} ({track.source or 'in memory'}), reference line"
    left, right = road_edges(track)
    edges = cKDTree(np.vstack([left, right]))
    half = car_width_m / 2 + margin_m
    ref = np.asarray(reference_m, dtype=float)
    spline = SplineLine.of(ref, track.closed)
    grid = _grid(spline, track.closed, spacing_m, max(_FINE * len(ref), 64))
    fine = _grid(spline, track.closed, grid.step_m / _FINE_WIDTHS, max(_FINE * len(ref), 64))
    off = np.flatnonzero(~on_road(left, right, track.closed, grid.xy_m))
    if len(off):
        raise ModelError(f"{where}: grid point {int(off[0])}: the reference leaves the road")
    reach = float(np.max(np.hypot(*(left - right).T))) + CLEARANCE_STEP_M
    steps = CLEARANCE_STEP_M * np.arange(-math.ceil(reach / CLEARANCE_STEP_M), math.ceil(reach / CLEARANCE_STEP_M) + 1)
    xy, normal = fine.xy_m, fine.normal
    # toward the reference's centre of curvature at most REACH_SHARE of its radius (its normals meet there)
    kappa = fine.curvature_per_m
    radius_share = REACH_SHARE / np.maximum(np.abs(kappa), 1e-300)
    limits = (np.where(kappa < 0, -radius_share, -np.inf), np.where(kappa > 0, radius_share, np.inf))
    dist = edges.query((xy[:, None, :] + steps[None, :, None] * normal[:, None, :]).reshape(-1, 2),
                       workers=-1)[0].reshape(len(xy), len(steps))
    dist[(steps[None, :] < limits[0][:, None]) | (steps[None, :] > limits[1][:, None])] = 0.0  # as an edge
    lo_i, hi_i = _admissible_runs(dist, half, 0.5 * (CLEARANCE_STEP_M + EDGE_STEP_M))
    missing = np.flatnonzero(lo_i < 0)
    if len(missing):
        i = int(missing[0])
        raise ModelError(f"{where}: grid point {i // _FINE_WIDTHS}: no offset along the reference's normal keeps "
                         f"{half:.3f} m (half the car's width plus the margin) from the road's edges within "
                         f"{reach:.1f} m")
    bounds = []
    for inside, outside in ((steps[lo_i], steps[lo_i - 1]), (steps[hi_i], steps[hi_i + 1])):
        for _ in range(_BISECTIONS):  # the last admissible offset found to CLEARANCE_STEP_M / 2**_BISECTIONS, inward
            mid = 0.5 * (inside + outside)
            ok = edges.query(xy + mid[:, None] * normal, workers=-1)[0] >= half
            inside, outside = np.where(ok, mid, inside), np.where(ok, outside, mid)
        bounds.append(inside)
    lo, hi = np.maximum(bounds[0], limits[0]), np.minimum(bounds[1], limits[1])
    fine_s = fine.step_m * np.arange(len(xy))
    return _band(track.name, where, grid, fine_s, hi + half, half - lo, car_width_m, margin_m, allowance_m)


_FINE_WIDTHS = 8  # the reference's width samples per grid step (the narrowest-width rule's samples)


@njit(cache=True)
def _admissible_runs(dist: np.ndarray, clearance: float, edge: float) -> tuple[np.ndarray, np.ndarray]:
    """Per row of `dist` (distances to the edges at equal steps along a normal, the reference at the
    middle column): the road's stretch is the run of columns about the middle where dist > `edge`
    (a step this close to an edge crosses it); in it, the run of dist ≥ `clearance` holding the
    middle, or else the one nearest it. Its first and last columns (−1, −1 where there is none, or
    where it reaches the array's ends)."""
    rows, cols = dist.shape
    mid = cols // 2
    lo, hi = np.full(rows, -1), np.full(rows, -1)
    for r in range(rows):
        a, b = mid, mid
        while a > 0 and dist[r, a - 1] > edge:
            a -= 1
        while b < cols - 1 and dist[r, b + 1] > edge:
            b += 1
        anchor, best = -1, cols
        for c in range(a, b + 1):
            if dist[r, c] >= clearance and abs(c - mid) < best:
                anchor, best = c, abs(c - mid)
        if anchor < 0:
            continue
        first, last = anchor, anchor
        while first > a and dist[r, first - 1] >= clearance:
            first -= 1
        while last < b and dist[r, last + 1] >= clearance:
            last += 1
        if first > 0 and last < cols - 1:
            lo[r], hi[r] = first, last
    return lo, hi


def project(band: Band, points_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(offsets [m], grid indices) of points on a (dense) band: each point's nearest grid point k and
    its offset along ν_k, left positive. Accurate to about (Δs)² κ / 2 for a grid step Δs."""
    from scipy.spatial import cKDTree

    k = cKDTree(band.xy_m).query(points_m)[1]
    return np.einsum("ij,ij->i", points_m - band.xy_m[k], band.normal[k]), k
