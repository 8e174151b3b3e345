"""Racing-line geometry (MODEL.md §2): segment lengths, curvature, resampling."""
from __future__ import annotations

import numpy as np
from scipy.interpolate import splev, splprep

EPS = 1e-9


def segment_lengths_m(xy_m: np.ndarray, closed: bool) -> np.ndarray:
    """Lengths d_i = |p_{i+1} - p_i| [m]; n-1 values, or n for a closed lap (last closes it)."""
    nxt = np.roll(xy_m, -1, axis=0) if closed else xy_m[1:]
    cur = xy_m if closed else xy_m[:-1]
    return np.hypot(*(nxt - cur).T)


def curvature_per_m(xy_m: np.ndarray, closed: bool) -> np.ndarray:
    """Unsigned circumscribed-circle curvature 4·Area/(a·b·c) [1/m] at every point.

    Open paths get kappa = 0 at both ends; closed laps use wrapped neighbours.
    kappa = 0 where a side or the area is <= EPS.
    """
    a_pt, b_pt, c_pt = np.roll(xy_m, 1, axis=0), xy_m, np.roll(xy_m, -1, axis=0)
    side_a = np.hypot(*(c_pt - b_pt).T)
    side_b = np.hypot(*(c_pt - a_pt).T)
    side_c = np.hypot(*(b_pt - a_pt).T)
    ab, ac = b_pt - a_pt, c_pt - a_pt
    area = 0.5 * np.abs(ab[:, 0] * ac[:, 1] - ab[:, 1] * ac[:, 0])
    degenerate = (side_a <= EPS) | (side_b <= EPS) | (side_c <= EPS) | (area <= EPS)
    with np.errstate(divide="ignore", invalid="ignore"):
        kappa = np.where(degenerate, 0.0, 4.0 * area / (side_a * side_b * side_c))
    if not closed:
        kappa[0] = kappa[-1] = 0.0
    return kappa


def path_distance_m(segment_length_m: np.ndarray, n_points: int) -> np.ndarray:
    """Distance along the path [m] at each of the n points (0 at the first point)."""
    return np.concatenate(([0.0], np.cumsum(segment_length_m[: n_points - 1])))


def resample(xy_m: np.ndarray, n_points: int, closed: bool) -> np.ndarray:
    """Resample a line to n_points equally spaced in spline parameter (cubic smoothing-free spline).

    Closed laps use a periodic spline and return points without repeating the first.
    """
    pts = np.vstack([xy_m, xy_m[:1]]) if closed else xy_m
    # chord-length parameter so that spacing follows arc length
    u = np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))))
    tck, _ = splprep(pts.T, u=u / u[-1], s=0.0, per=1 if closed else 0, k=3)
    grid = np.linspace(0.0, 1.0, n_points, endpoint=not closed)
    return np.column_stack(splev(grid, tck))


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
