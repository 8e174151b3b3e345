"""The road band (MODEL.md §11): the centerline's interpolating cubic spline (periodic on a closed
track), resampled at equal arc-length steps h, with its unit tangent, left normal, signed
curvature κ_c, its derivative κ_c' and the widths, and the admissible offsets of a car of a given
width with a safety margin."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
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


def _widths_at(track: Track, u_points: np.ndarray, u_grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The widths (left, right) [m] at grid parameters u_grid, linear in the spline parameter
    between the given points (periodic on a closed track)."""
    closed = track.closed
    out = []
    for w in (track.width_left_m, track.width_right_m):
        assert w is not None
        ww = np.concatenate([w, w[:1]]) if closed else np.asarray(w)
        out.append(np.interp(u_grid, u_points, ww))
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
    spline = SplineLine.of(centre, track.closed)
    fine_n = max(_FINE * len(centre), 64)
    _, fine = spline.sample(fine_n)
    s_fine = np.concatenate([[0.0], np.cumsum(fine.segment_length_m)])
    u_fine = np.linspace(0.0, 1.0, len(s_fine))
    total = float(s_fine[-1])
    steps = max(int(round(total / spacing_m)), 4)
    n = steps if track.closed else steps + 1
    h = total / steps
    u = np.interp(h * np.arange(n), s_fine, u_fine)
    k = spline.piece_of(u)
    (x, y), (x1, y1), (x2, y2), (x3, y3) = spline.derivatives(k, u, 3)
    speed = np.hypot(x1, y1)
    cross = x1 * y2 - y1 * x2
    kappa = cross / speed ** 3
    dkappa_du = ((x1 * y3 - y1 * x3) * speed ** 2 - 3 * cross * (x1 * x2 + y1 * y2)) / speed ** 5
    normal = np.column_stack([-y1, x1]) / speed[:, None]
    chord = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(np.vstack([centre, centre[:1]]) if track.closed
                                                                else centre, axis=0).T))])
    # each grid point takes the narrowest width within one step either side (on the fine samples):
    # the line between two grid points must fit where the road narrows between them. Measured
    # without it: Catalunya's iterated line 0.29 m outside on its resampled curve, where the
    # database's width drops by 0.3 m within a few metres between two grid points.
    fine_left, fine_right = _widths_at(track, chord / chord[-1], u_fine)
    window = 2 * int(math.ceil(h / float(np.min(np.diff(s_fine))))) + 1
    mode = "wrap" if track.closed else "nearest"
    if track.closed:  # u_fine repeats the first sample at its end
        fine_left, fine_right = fine_left[:-1], fine_right[:-1]
    narrowest = [minimum_filter1d(w, window, mode=mode) for w in (fine_left, fine_right)]
    at = np.minimum(np.searchsorted(s_fine, h * np.arange(n)), len(narrowest[0]) - 1)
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
    reach = np.maximum(hi * kappa, lo * kappa)
    crossing = np.flatnonzero(reach >= 1.0)
    if len(crossing):
        i = int(crossing[0])
        raise ModelError(f"{where}: grid point {i} (s = {i * h:.1f} m): the normals cross inside the band: the "
                         f"centerline's radius {1 / abs(kappa[i]):.3f} m is within the admissible offset "
                         f"[{lo[i]:.3f}, {hi[i]:.3f}] m (refused, not smoothed)")
    return Band(track.name, track.closed, h, np.column_stack([x, y]), normal, kappa, dkappa_du / speed,
                w_left, w_right, lo, hi)


def project(band: Band, points_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(offsets [m], grid indices) of points on a (dense) band: each point's nearest grid point k and
    its offset along ν_k, left positive. Accurate to about (Δs)² κ / 2 for a grid step Δs."""
    from scipy.spatial import cKDTree

    k = cKDTree(band.xy_m).query(points_m)[1]
    return np.einsum("ij,ij->i", points_m - band.xy_m[k], band.normal[k]), k
