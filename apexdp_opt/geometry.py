"""Racing-line geometry (MODEL.md §2): segment lengths, curvature, resampling."""
from __future__ import annotations

import numpy as np

EPS = 1e-9


def segment_lengths_m(xy_m: np.ndarray, closed: bool) -> np.ndarray:
    """Lengths d_i = |p_{i+1} - p_i| [m]; n-1 values, or n for a closed lap (last closes it)."""
    seg = np.diff(xy_m, axis=0, append=xy_m[:1]) if closed else np.diff(xy_m, axis=0)
    return np.hypot(seg[:, 0], seg[:, 1])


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


def path_distance_m(segment_length_m: np.ndarray, n_points: int) -> np.ndarray:
    """Distance along the path [m] at each of the n points (0 at the first point)."""
    return np.concatenate(([0.0], np.cumsum(segment_length_m[: n_points - 1])))


def line_spline(xy_m: np.ndarray, closed: bool) -> tuple:
    """The line's interpolating cubic spline (no smoothing), as scipy's tck: parameter u in [0, 1]
    by chord length, periodic on a closed lap. The one curve `resample` samples and
    apexdp_opt.continuous integrates along."""
    from scipy.interpolate import splprep  # 0.4 s to import: only when a spline is needed

    pts = np.vstack([xy_m, xy_m[:1]]) if closed else np.asarray(xy_m, dtype=float)
    # chord-length parameter so that spacing follows arc length
    u = np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))))
    tck, _ = splprep(pts.T, u=u / u[-1], s=0.0, per=1 if closed else 0, k=3)
    return tck


def resample(xy_m: np.ndarray, n_points: int, closed: bool) -> np.ndarray:
    """Resample a line to n_points equally spaced in spline parameter (`line_spline`).

    Closed laps use a periodic spline and return points without repeating the first.
    """
    from scipy.interpolate import splev

    grid = np.linspace(0.0, 1.0, n_points, endpoint=not closed)
    return np.column_stack(splev(grid, line_spline(xy_m, closed)))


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
