"""Racing-line geometry (MODEL.md §2): segment lengths, curvature, resampling."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from .errors import ModelError

EPS = 1e-9


def segment_lengths_m(xy_m: np.ndarray, closed: bool) -> np.ndarray:
    """Lengths d_i = |p_{i+1} - p_i| [m]; n-1 values, or n for a closed lap (last closes it)."""
    seg = np.diff(xy_m, axis=0, append=xy_m[:1]) if closed else np.diff(xy_m, axis=0)
    return np.hypot(seg[:, 0], seg[:, 1])


def _frozen(a: np.ndarray) -> np.ndarray:
    """A read-only float copy (no copy when it already is one: problems share their geometry)."""
    if isinstance(a, np.ndarray) and a.dtype == float and not a.flags.writeable:
        return a
    a = np.array(a, dtype=float)
    a.flags.writeable = False
    return a


# A turning angle below this (radians) is a straight: the scale-free collinearity rule of MODEL.md §2.
COLLINEAR_SIN = 1e-12


def curvature_per_m(xy_m: np.ndarray, closed: bool) -> np.ndarray:
    """Unsigned circumscribed-circle curvature 4·Area/(a·b·c) = 2 sin(theta)/|AC| [1/m] at every point.

    theta is the turning angle between AB and BC; kappa = 0 where sin(theta) <= 1e-12 (collinear,
    decided scale-free: 2·Area <= 1e-12·|AB|·|BC|). Computed from unit vectors so that neither
    millimetre spacing nor 1e300 m coordinates lose the corner. Open paths get kappa = 0 at both
    ends; closed laps use wrapped neighbours. Lines must pass `line_defect` first.
    """
    # the same arithmetic as with rolled copies of the line (AB = B - A, BC = C - B, AC = C - A),
    # bit for bit, on one array of segments instead of six of points: 10^7 points peak 1.8 -> 1.3 GB
    n = len(xy_m)
    seg = np.empty((n, 2))
    np.subtract(xy_m[1:], xy_m[:-1], out=seg[:-1])  # seg[i] = p[i+1] - p[i]; the last wraps
    seg[-1] = xy_m[0] - xy_m[-1]
    with np.errstate(divide="ignore", invalid="ignore"):
        length = np.hypot(seg[:, 0], seg[:, 1])
        ux, uy = seg[:, 0] / length, seg[:, 1] / length  # unit of BC at point i; of AB at point i+1
        sin_turn = np.abs(np.roll(ux, 1) * uy - np.roll(uy, 1) * ux)
        del ux, uy, length
        span = _span_m(xy_m)
        kappa = np.where(sin_turn <= COLLINEAR_SIN, 0.0, 2.0 * sin_turn / span)
    kappa[~np.isfinite(kappa)] = 0.0  # only on lines line_defect rejects (repeated points)
    if not closed:
        kappa[0] = kappa[-1] = 0.0
    return kappa


def _span_m(xy_m: np.ndarray) -> np.ndarray:
    """|AC| = |p[i+1] - p[i-1]| [m] at every point, the neighbours wrapped round the ends."""
    n = len(xy_m)
    span = np.empty(n)
    span[1:-1] = np.hypot(xy_m[2:, 0] - xy_m[:-2, 0], xy_m[2:, 1] - xy_m[:-2, 1])
    span[0] = np.hypot(xy_m[1, 0] - xy_m[n - 1, 0], xy_m[1, 1] - xy_m[n - 1, 1])
    span[-1] = np.hypot(xy_m[0, 0] - xy_m[n - 2, 0], xy_m[0, 1] - xy_m[n - 2, 1])
    return span


def line_defect(xy_m: np.ndarray, closed: bool) -> tuple[int, str] | None:
    """The first point a line cannot have, as (index, reason), or None (MODEL.md §2).

    Rejected: non-finite coordinates; a segment whose length overflows; a point closer than EPS
    to the previous one (on a closed lap also the last to the first: a zero-length seam); an
    exact reversal, where the points before and after coincide (|AC| <= EPS)."""
    if len(xy_m) < 3:
        return len(xy_m) - 1, f"needs at least 3 points, found {len(xy_m)}"
    bad = np.flatnonzero(~np.all(np.isfinite(xy_m), axis=1))
    if len(bad):
        return int(bad[0]), "coordinate is not a finite number"
    with np.errstate(over="ignore", invalid="ignore"):
        d = segment_lengths_m(xy_m, closed)
        span = _span_m(xy_m)
    bad = np.flatnonzero(~np.isfinite(d))
    if len(bad):
        return int(bad[0]) + 1, "segment length overflows a float: coordinates too large"
    bad = np.flatnonzero(d <= EPS)
    if len(bad):
        k = int(bad[0])
        if k == len(xy_m) - 1:
            return k, "closed lap repeats its first point as the last (zero-length seam); drop the last point"
        return k + 1, f"point repeats the previous one (within {EPS:g} m)"
    inner = np.arange(len(xy_m)) if closed else np.arange(1, len(xy_m) - 1)
    bad = inner[~(span[inner] > EPS)]
    if len(bad):
        return int(bad[0]), "exact reversal: the points before and after coincide (the line doubles back)"
    return None


# A curvature jump between points (straights and arcs given as points): the three-point curvature
# changes over three consecutive increments by this many times more than over the three either side,
# and by at least JUMP_SIZE of the line's largest curvature. Measured: the stadium (R = 60 m) given
# every 2, 1, 0.5, 0.1, 0.01 m: all four junctions found, ratios 4e8 … 1.6e12; a smooth closed line at
# 1 308 … 10^6 points and the 20 database racing lines: none (their largest ratio 1.0 and 6).
JUMP_RATIO = 20.0
JUMP_SIZE = 1e-3


def curvature_jumps(kappa: np.ndarray, closed: bool) -> np.ndarray:
    """The points where a line's curvature jumps (JUMP_RATIO, JUMP_SIZE), from its points'
    three-point curvature [1/m] (`curvature_per_m`): one index per jump, the middle of its three
    increments. An interpolating spline cannot follow such a jump: its curvature overshoots it by
    13–14 % whatever the spacing (docs/limit.md)."""
    n = len(kappa)
    if n < 8:
        return np.empty(0, dtype=int)
    step = np.abs(np.diff(np.concatenate([kappa, kappa[:1]])))
    window = np.roll(step, 1) + step + np.roll(step, -1)  # increments i-1, i, i+1
    beside = np.maximum(np.roll(window, 3), np.roll(window, -3))
    peak = ((window >= np.roll(window, 1)) & (window > np.roll(window, -1))
            & (window >= np.roll(window, 2)) & (window > np.roll(window, -2)))
    hit = peak & (window > JUMP_RATIO * beside) & (window > JUMP_SIZE * np.max(kappa))
    if not closed:  # an open path's end curvatures are 0 by definition: no jump there
        hit[:4] = hit[-5:] = False
    return np.flatnonzero(hit)


# Corners with a radius under this [m] are where the local limit binds; the rounding share is
# judged there (a near-straight's curvature is tiny and its limit is the speed cap anyway)
ROUNDING_RADIUS_M = 1000.0
ROUNDING_WARN = 1e-6  # MODEL.md §2: warn where the coordinates' rounding over h² exceeds this share


def rounding_share(xy_m: np.ndarray, segment_length_m: np.ndarray, curvature_per_m: np.ndarray, closed: bool) -> float:
    """The median, over points with a radius under ROUNDING_RADIUS_M, of the share of their
    three-point curvature that the coordinates' rounding can move: 2 ulp(|p|) / h² over κ, h the
    shorter adjacent segment [-] (0 where no point turns that tightly). MODEL.md §2: at points
    0.7 mm apart near 10^3 m this is ~4e-5; a resampled line carries the spline's curvature instead.

    :param xy_m: the points, shape (n, 2) [m]
    :param segment_length_m: their segment lengths, (n,) closed or (n - 1,) open [m]
    :param curvature_per_m: their three-point curvature, (n,) [1/m]"""
    d = segment_length_m
    before = np.roll(d, 1) if closed else np.concatenate(([np.inf], d))
    after = d if closed else np.concatenate((d, [np.inf]))
    h = np.minimum(before, after)
    corner = curvature_per_m > 1.0 / ROUNDING_RADIUS_M
    if not np.any(corner):
        return 0.0
    ulp = np.spacing(np.max(np.abs(xy_m[corner]), axis=1))
    return float(np.median(2 * ulp / h[corner] ** 2 / curvature_per_m[corner]))


def path_distance_m(segment_length_m: np.ndarray, n_points: int) -> np.ndarray:
    """Distance along the path [m] at each of the n points (0 at the first point)."""
    return np.concatenate(([0.0], np.cumsum(segment_length_m[: n_points - 1])))


def line_spline(xy_m: np.ndarray, closed: bool, degree: int = 3) -> tuple:
    """The line's interpolating spline (no smoothing), as scipy's tck: parameter u in [0, 1] by
    chord length, periodic on a closed lap. The cubic (degree 3) is the one curve `resample`
    samples and apexdp_opt.continuous integrates along (both through `SplineLine`); the quintic
    through the same points measures how far the answer depends on the interpolation."""
    from scipy.interpolate import splprep  # 0.4 s to import: only when a spline is needed

    pts = np.vstack([xy_m, xy_m[:1]]) if closed else np.asarray(xy_m, dtype=float)
    if len(pts) <= degree:  # FITPACK needs more points than the degree (a closed lap counts its first twice)
        raise ModelError(f"a line of {len(xy_m)} points has no interpolating spline of degree {degree}: it needs at "
                         f"least {degree + 1 - (1 if closed else 0)} points{' on a closed lap' if closed else ''}")
    # chord-length parameter so that spacing follows arc length
    u = np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))))
    tck, _ = splprep(pts.T, u=u / u[-1], s=0.0, per=1 if closed else 0, k=degree)
    return tck


@dataclass(frozen=True)
class LineGeometry:
    """What a line carries from the curve it was sampled from (MODEL.md §2, a resampled line): the
    arc length between consecutive samples and the curve's curvature at each, instead of the
    three-point formula on the points.

    :param segment_length_m: shape (n,) on a closed lap (the last closes it), (n - 1,) open [m]
    :param curvature_per_m: shape (n,), unsigned [1/m]
    :param closed: the curve is periodic (its last segment returns to the first point)"""

    segment_length_m: np.ndarray
    curvature_per_m: np.ndarray
    closed: bool

    def __post_init__(self) -> None:
        for name in ("segment_length_m", "curvature_per_m"):
            object.__setattr__(self, name, _frozen(getattr(self, name)))

    def defect(self, n_points: int) -> tuple[str, int, str] | None:
        """The first entry a problem cannot use, as (field, index, reason), or None: sizes that do
        not fit n_points, a length not finite and > EPS, a curvature not finite and >= 0."""
        want = n_points if self.closed else n_points - 1
        if self.curvature_per_m.shape != (n_points,):
            return "curvature_per_m", 0, f"has shape {self.curvature_per_m.shape}, the line has {n_points} points"
        if self.segment_length_m.shape != (want,):
            return "segment_length_m", 0, (f"has shape {self.segment_length_m.shape}, a {'closed' if self.closed else 'open'} "
                                           f"line of {n_points} points has {want} segments")
        bad = np.flatnonzero(~(self.segment_length_m > EPS) | ~np.isfinite(self.segment_length_m))
        if len(bad):
            return "segment_length_m", int(bad[0]), f"must be a finite length > {EPS:g} m, got {self.segment_length_m[bad[0]]!r}"
        bad = np.flatnonzero(~(self.curvature_per_m >= 0) | ~np.isfinite(self.curvature_per_m))
        if len(bad):
            return "curvature_per_m", int(bad[0]), f"must be finite and >= 0, got {self.curvature_per_m[bad[0]]!r}"
        return None

    def for_path(self, closed: bool) -> tuple[np.ndarray, np.ndarray]:
        """(segment lengths, curvature) of the line driven open or as a closed lap: a closed curve
        driven open drops its closing segment; an open curve cannot close (ValueError)."""
        if closed and not self.closed:
            raise ValueError("the line was sampled from an open curve: it has no closing segment to drive as a lap "
                             "(resample it as a closed lap)")
        d = self.segment_length_m if closed or not self.closed else self.segment_length_m[:-1]
        return d, self.curvature_per_m


# Gauss-Legendre nodes per part for the arc length between samples: |r'(u)| is the root of a
# quartic on each cubic piece, smooth, and a part lies inside one piece, so 8 nodes are exact to
# rounding there (the tests check them against 20-node quadrature of whole pieces)
_ARC_X, _ARC_W = np.polynomial.legendre.leggauss(8)


@njit(cache=True, inline="always")
def _velocity(cx: np.ndarray, cy: np.ndarray, k: int, d: float) -> tuple[float, float]:
    """(x', y') of cubic piece k at d = u - breaks[k]."""
    return ((3 * cx[0, k] * d + 2 * cx[1, k]) * d + cx[2, k], (3 * cy[0, k] * d + 2 * cy[1, k]) * d + cy[2, k])


@njit(cache=True)
def _sample_into(breaks: np.ndarray, cx: np.ndarray, cy: np.ndarray, grid: np.ndarray, xy: np.ndarray,
                 kappa: np.ndarray, length: np.ndarray) -> None:
    """Positions, curvature |x'y'' - y'x''| / |r'|³ at each u of a sorted grid, and the arc length
    between consecutive ones: Gauss-Legendre on each piece a segment spans, summed per segment (no
    differences of a running total, so a 0.7 mm segment keeps its own digits). A u on a break
    belongs to the piece that starts there."""
    last = len(breaks) - 2
    k = 0
    for i in range(len(grid)):
        u = grid[i]
        while k < last and u >= breaks[k + 1]:
            k += 1
        d = u - breaks[k]
        x1, y1 = _velocity(cx, cy, k, d)
        x2, y2 = 6 * cx[0, k] * d + 2 * cx[1, k], 6 * cy[0, k] * d + 2 * cy[1, k]
        xy[i, 0] = ((cx[0, k] * d + cx[1, k]) * d + cx[2, k]) * d + cx[3, k]
        xy[i, 1] = ((cy[0, k] * d + cy[1, k]) * d + cy[2, k]) * d + cy[3, k]
        kappa[i] = abs(x1 * y2 - y1 * x2) / math.hypot(x1, y1) ** 3
    k = 0
    for i in range(len(grid) - 1):
        lo, end = grid[i], grid[i + 1]
        while k < last and lo >= breaks[k + 1]:
            k += 1
        total = 0.0
        while True:
            hi = end if k == last else min(end, breaks[k + 1])
            mid, half = 0.5 * (lo + hi) - breaks[k], 0.5 * (hi - lo)
            part = 0.0
            for j in range(len(_ARC_X)):
                x1, y1 = _velocity(cx, cy, k, mid + half * _ARC_X[j])
                part += _ARC_W[j] * math.sqrt(x1 * x1 + y1 * y1)  # |r'| ~ the lap length: no overflow
            total += half * part
            if hi >= end:
                break
            lo, k = hi, k + 1
        length[i] = total


@dataclass(frozen=True)
class SplineLine:
    """`line_spline` as polynomial pieces of its parameter u in [0, 1]: piece k spans [breaks[k],
    breaks[k+1]] with x(u) = Σ cx[j, k] (u - breaks[k])^(p-j) (highest power first, p the degree),
    y alike."""

    breaks: np.ndarray
    cx: np.ndarray
    cy: np.ndarray
    closed: bool

    @classmethod
    def of(cls, xy_m: np.ndarray, closed: bool, degree: int = 3) -> SplineLine:
        """The spline through a line's points, shape (n, 2) [m] (periodic on a closed lap)."""
        from scipy.interpolate import PPoly

        t, (cx, cy), deg = line_spline(np.asarray(xy_m, dtype=float), closed, degree)
        px, py = PPoly.from_spline((t, cx, deg)), PPoly.from_spline((t, cy, deg))
        keep = np.flatnonzero((px.x[:-1] >= -1e-15) & (px.x[1:] <= 1 + 1e-15) & (np.diff(px.x) > 0))
        breaks = np.concatenate([px.x[keep], [px.x[keep[-1] + 1]]])
        return cls(breaks, px.c[:, keep], py.c[:, keep], closed)

    @property
    def degree(self) -> int:
        """The pieces' polynomial degree (3: cubic)."""
        return self.cx.shape[0] - 1

    def piece_of(self, u: np.ndarray) -> np.ndarray:
        """The piece holding each u (the last one for u = 1)."""
        return np.clip(np.searchsorted(self.breaks, u, side="right") - 1, 0, len(self.breaks) - 2)

    def derivatives(self, k: np.ndarray | int, u: np.ndarray, order: int) -> list[tuple[np.ndarray, np.ndarray]]:
        """[(x, y), (x', y'), ...] up to d^order/du^order at u on piece(s) k [m per unit u^j], by
        Horner's rule on each derivative's coefficients."""
        d = np.asarray(u, dtype=float) - self.breaks[k]
        p = self.degree
        out = []
        for c in (self.cx, self.cy):
            coef = [c[j, k] for j in range(p + 1)]
            terms = []
            for o in range(order + 1):
                acc = coef[0] * math.perm(p, o) + 0.0 * d
                for j in range(1, p - o + 1):
                    acc = acc * d + coef[j] * math.perm(p - j, o)
                terms.append(acc)
            out.append(terms)
        return list(zip(*out, strict=True))

    def sample(self, n_points: int) -> tuple[np.ndarray, LineGeometry]:
        """n_points samples equally spaced in u (a closed lap without repeating the first): their
        positions, shape (n_points, 2) [m], and their geometry (the spline's curvature at each,
        the arc length between consecutive ones; `_sample_into`)."""
        if self.degree != 3:
            raise ValueError(f"sample takes the cubic spline, not degree {self.degree}")
        grid = np.linspace(0.0, 1.0, n_points + 1 if self.closed else n_points)
        xy, kappa, length = np.empty((len(grid), 2)), np.empty(len(grid)), np.empty(len(grid) - 1)
        _sample_into(self.breaks, np.ascontiguousarray(self.cx), np.ascontiguousarray(self.cy), grid, xy, kappa, length)
        kappa.flags.writeable = length.flags.writeable = False  # LineGeometry keeps them without a copy
        return xy[:n_points], LineGeometry(length, kappa[:n_points], self.closed)


def resample(xy_m: np.ndarray, n_points: int, closed: bool) -> tuple[np.ndarray, LineGeometry]:
    """A line resampled to n_points equally spaced in the parameter of its spline (`line_spline`),
    with the spline's own curvature and arc lengths (MODEL.md §2: free of the coordinates'
    rounding over h², which dominates the three-point curvature at millimetre spacing).

    :param xy_m: the line's points, shape (m, 2) [m]
    :param n_points: points of the resampled line (>= 3)
    :param closed: periodic spline; the points then do not repeat the first
    :returns: points shape (n_points, 2) [m] and their LineGeometry"""
    return SplineLine.of(xy_m, closed).sample(n_points)


def lateral_offset_m(points_xy_m: np.ndarray, centerline_xy_m: np.ndarray, closed: bool) -> tuple[np.ndarray, np.ndarray]:
    """Signed offset of each point from a centerline polyline [m] (left positive) and the
    index of the nearest centerline segment (for per-point widths)."""
    a = centerline_xy_m
    b = np.roll(a, -1, axis=0) if closed else a[1:]
    a = a if closed else a[:-1]
    seg = b - a
    seg_len2 = np.maximum(np.einsum("ij,ij->i", seg, seg), EPS)
    offsets = np.empty(len(points_xy_m))
    nearest = np.empty(len(points_xy_m), dtype=int)
    # chunked to keep memory at O(chunk * segments)
    for start in range(0, len(points_xy_m), 512):
        p = points_xy_m[start : start + 512, None, :]
        t = np.clip(np.einsum("pij,ij->pi", p - a, seg) / seg_len2, 0.0, 1.0)
        proj = a + t[..., None] * seg
        dist = np.hypot(*(p - proj).transpose(2, 0, 1))
        k = np.argmin(dist, axis=1)
        rows = np.arange(len(k))
        rel = p[rows, 0, :] - a[k]
        cross = seg[k, 0] * rel[:, 1] - seg[k, 1] * rel[:, 0]
        offsets[start : start + 512] = np.sign(cross) * dist[rows, k]
        nearest[start : start + 512] = k
    return offsets, nearest


def band_check(track) -> dict:
    """How far a track's racing line strays from its centerline band [m]: max offset, the worst
    point's excess over its half-width (negative: inside), points outside. Without a centerline:
    a message only."""
    if track.centerline_m is None:
        return {"message": "no centerline: band not checked"}
    offset, k = lateral_offset_m(track.racing_line_m, track.centerline_m, track.closed)
    allowed = np.where(offset >= 0, track.width_left_m[k], track.width_right_m[k])
    excess = np.abs(offset) - allowed
    worst = int(np.argmax(excess))
    return {"max_offset_m": float(np.max(np.abs(offset))), "half_width_m": float(allowed[worst]),
            "max_excess_m": float(excess[worst]), "worst_index": worst,
            "points_outside": int(np.sum(excess > 0)), "within_band": bool(np.all(excess <= 0))}
