"""Matplotlib figures shared by `apexdp plot`, `apexdp animate`, the viewer and compare.py.

Functions draw on a given Axes (pure: no global state, no pyplot); callers own the figure.
"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from .model import G_MPS2, KMH_PER_MPS, SpeedProblem, Track
from .outfiles import FIGURE_FORMATS, check_format, write_with
from .simulate import SimulationResult

KMH = KMH_PER_MPS
# One colour per method in every panel of every figure (the speed panel and the difference panel
# below it, the lap-gap figure): names as the methods and the figures spell them.
METHOD_COLOURS = {"dp": "tab:blue", "DP": "tab:blue", "clarabel": "tab:orange", "clarabel-direct": "tab:green",
                  "ipopt": "tab:red", "structured": "tab:purple"}
# Figures draw at most this many segments or points per line: a PNG is ~2000 pixels across, so
# more cannot show, and at 10^6 points a LineCollection of one Path per segment took 48 s. What is
# dropped never hides an extreme: each bin keeps its smallest and largest value (lines) or is
# coloured by its smallest (the map: the slowest point of a stretch is the one that matters).
MAX_DRAWN = 4000
STATE_COLOURS = {"Braking": "tab:red", "Accelerating": "tab:green", "Coasting": "tab:gray",
                 "Finished": "tab:gray", "Failed": "black", "Stalled": "black"}


def band_edges_m(track: Track) -> tuple[np.ndarray, np.ndarray] | None:
    """Left and right road edges from the centerline and its widths, or None without a band."""
    c, right, left = track.centerline_m, track.width_right_m, track.width_left_m
    if c is None or right is None or left is None:
        return None
    tangent = np.gradient(c, axis=0)
    tangent /= np.maximum(np.hypot(*tangent.T), 1e-12)[:, None]
    normal = np.column_stack([-tangent[:, 1], tangent[:, 0]])
    return c + normal * left[:, None], c - normal * right[:, None]


def display_max_kmh(problem: SpeedProblem, speeds_mps: list[np.ndarray]) -> float:
    """Top of a speed axis: the fastest speed below the 300 m/s cap (points where only the cap
    binds, e.g. the zero-curvature end points of an open line, would flatten every other detail)."""
    v = np.concatenate(speeds_mps)
    below = v[v < 0.999 * problem.speed_cap_mps]
    return float(np.max(below if below.size else v)) * KMH


def method_colour(name: str, k: int) -> str:
    """The method's own colour, or the k-th of matplotlib's cycle for other names."""
    return METHOD_COLOURS.get(name, f"C{4 + k % 6}")


def envelope_indices(columns: list[np.ndarray], max_points: int = MAX_DRAWN) -> np.ndarray:
    """Indices (sorted) that keep, in each of about max_points/2 equal bins, the position of every
    column's smallest and largest value: a line drawn through them shows every extreme."""
    n = len(columns[0]) if columns else 0
    bins = max(1, max_points // (2 * max(1, len(columns))))
    if n <= max_points:
        return np.arange(n)
    edges = np.linspace(0, n, bins + 1).astype(int)
    keep = [np.array([0, n - 1])]
    for col in columns:
        starts = edges[:-1]
        keep.append(starts + np.array([np.argmin(col[a:b]) for a, b in zip(edges[:-1], edges[1:], strict=True)]))
        keep.append(starts + np.array([np.argmax(col[a:b]) for a, b in zip(edges[:-1], edges[1:], strict=True)]))
    return np.unique(np.concatenate(keep))


def coloured_line(ax: Axes, xy_m: np.ndarray, values: np.ndarray, cmap: str = "viridis", closed: bool = False,
                  vmin: float | None = None, vmax: float | None = None, width: float = 3.0) -> LineCollection:
    """A polyline whose segments are coloured by `values` (one per point). Above MAX_DRAWN
    segments, consecutive points are binned into one segment per bin (first to last point,
    coloured by the bin's smallest value)."""
    pts = np.vstack([xy_m, xy_m[:1]]) if closed else xy_m
    vals = np.append(values, values[:1]) if closed else values
    seg_vals = 0.5 * (vals[:-1] + vals[1:])
    if len(seg_vals) > MAX_DRAWN:
        edges = np.linspace(0, len(seg_vals), MAX_DRAWN + 1).astype(int)
        segs = np.stack([pts[edges[:-1]], pts[edges[1:]]], axis=1)
        seg_vals = np.minimum.reduceat(seg_vals, edges[:-1])
    else:
        segs = np.stack([pts[:-1], pts[1:]], axis=1)
    lc = LineCollection(list(segs), cmap=cmap, linewidths=width)
    lc.set_array(seg_vals)
    lc.set_clim(vmin if vmin is not None else float(np.min(vals)), vmax if vmax is not None else float(np.max(vals)))
    ax.add_collection(lc)
    return lc


AHEAD_POINTS = 60


def line_ahead(ax: Axes, problem: SpeedProblem, ratio: np.ndarray) -> LineCollection:
    """The line ahead of the car, coloured by planned speed over local limit (red = on or over)."""
    return coloured_line(ax, problem.xy_m[:2], ratio[:2], cmap="RdYlGn_r", vmin=0.5, vmax=1.05, width=5)


def move_line_ahead(lc: LineCollection, problem: SpeedProblem, ratio: np.ndarray, index: int) -> None:
    """Show the next AHEAD_POINTS points from `index` on a `line_ahead` collection."""
    idx = np.arange(index, min(index + AHEAD_POINTS, problem.n))
    if len(idx) >= 2:
        pts = problem.xy_m[idx]
        lc.set_segments(list(np.stack([pts[:-1], pts[1:]], axis=1)))
        lc.set_array(0.5 * (ratio[idx][:-1] + ratio[idx][1:]))


def plot_track_map(ax: Axes, problem: SpeedProblem, track: Track | None, speed_mps: np.ndarray,
                   limiting_index: int | None = None, failure_index: int | None = None) -> LineCollection:
    """Centerline band, racing line coloured by speed (km/h), start, limiting corner, failure.

    :param ax: the matplotlib Axes to draw on
    :param problem: the problem whose line (xy_m, shape (n, 2) [m]) is drawn
    :param track: its Track, for the centerline band (None: the line alone)
    :param speed_mps: the speeds that colour the line, shape (n,) [m/s]
    :param limiting_index: j*, marked with a star (None: not marked)
    :param failure_index: where a simulation failed, marked with a cross (None: not marked)
    :returns: the LineCollection (for a colorbar); at most MAX_DRAWN segments, extremes kept"""
    edges = band_edges_m(track) if track is not None else None
    if track is not None and track.centerline_m is not None and edges is not None:
        for edge in edges:
            e = np.vstack([edge, edge[:1]]) if problem.closed else edge
            ax.plot(*e.T, color="0.6", lw=0.8)
        ax.plot(*track.centerline_m.T, color="0.8", lw=0.6, ls="--")
    lc = coloured_line(ax, problem.xy_m, speed_mps * KMH, closed=problem.closed, vmin=float(np.min(speed_mps)) * KMH,
                       vmax=display_max_kmh(problem, [speed_mps]))
    xy = problem.xy_m
    ax.plot(*xy[0], marker="o", color="tab:blue", ms=8, ls="", label="start")
    if limiting_index is not None:
        ax.plot(*xy[limiting_index], marker="*", color="tab:orange", ms=14, ls="", label=f"limiting corner j*={limiting_index}")
    if failure_index is not None:
        ax.plot(*xy[failure_index], marker="X", color="tab:red", ms=12, ls="", label=f"failure at {failure_index}")
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(loc="best", fontsize=8)
    return lc


def plot_speeds(ax: Axes, problem: SpeedProblem, profiles: dict[str, np.ndarray], limit: bool = True,
                simulation: SimulationResult | None = None) -> None:
    """Speed [km/h] along distance: the local limit L, any named profiles, and a simulation
    shaded by its acceleration state.

    :param ax: the matplotlib Axes to draw on
    :param problem: the problem (distance_m, shape (n,) [m], is the x axis)
    :param profiles: label -> speeds, each shape (n,) [m/s] (each method in its METHOD_COLOURS)
    :param limit: also draw the local limit L
    :param simulation: a SimulationResult to draw, shaded by state (None: none)"""
    s = problem.distance_m
    limit_kmh = problem.local_limit_mps() * KMH
    keep = envelope_indices([limit_kmh] * limit + list(profiles.values()))
    if limit:
        ax.plot(s[keep], limit_kmh[keep], color="0.7", lw=1, label="local limit L")
    styles = ["-", "--", ":", "-."]
    for k, (name, v) in enumerate(profiles.items()):
        ax.plot(s[keep], v[keep] * KMH, ls=styles[k % len(styles)], lw=1.6, label=name, color=method_colour(name, k))
    if simulation is not None:
        frames = simulation.frames[: problem.n]
        idx = np.array([f.index for f in frames])
        v = np.array([f.speed_mps for f in frames]) * KMH
        drawn = envelope_indices([v])
        ax.plot(s[idx[drawn]], v[drawn], color="black", lw=1.2,
                label=f"simulated from {simulation.initial_speed_mps * KMH:.1f} km/h")
        # one span per run of frames in the same state (not one per frame)
        states = [f.state for f in frames]
        start = 0
        for k in range(1, len(frames) + 1):
            if k == len(frames) or states[k] != states[start]:
                last = min(int(idx[k - 1]) + 1, problem.n - 1)
                if last > idx[start]:
                    ax.axvspan(s[idx[start]], s[last], color=STATE_COLOURS[states[start]], alpha=0.12, lw=0)
                start = k
        if simulation.failed_index is not None:
            ax.axvline(s[simulation.failed_index], color="tab:red", ls="--", label="failure")
    shown = list(profiles.values()) + ([np.array([simulation.initial_speed_mps])] if simulation else [])
    ax.set_ylim(0, display_max_kmh(problem, shown) * 1.3 if shown else problem.speed_cap_mps * KMH)
    ax.set_xlabel("distance [m]")
    ax.set_ylabel("speed [km/h]")
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)


def plot_differences(ax: Axes, problem: SpeedProblem, reference: np.ndarray, others: dict[str, np.ndarray]) -> None:
    """|v - v_ref| [m/s] on a log scale along distance."""
    s = problem.distance_m
    diffs = {name: np.maximum(np.abs(v - reference), 1e-16) for name, v in others.items()}
    keep = envelope_indices(list(diffs.values())) if diffs else np.arange(len(s))
    for k, (name, d) in enumerate(diffs.items()):
        ax.semilogy(s[keep], d[keep], lw=1, label=f"|{name} - DP|", color=method_colour(name, k))
    ax.set_xlabel("distance [m]")
    ax.set_ylabel("|difference| [m/s]")
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3, which="both")


def plot_lateral(ax: Axes, problem: SpeedProblem, speed_mps: np.ndarray) -> None:
    """Lateral acceleration used (v² kappa) against the grip available with downforce,
    mu (g + C v² / m), both in m/s²."""
    n = len(speed_mps)  # a failed run covers only its first n points
    s = problem.distance_m[:n]
    used = speed_mps**2 * problem.curvature_per_m[:n]
    available = problem.grip * (G_MPS2 + problem.downforce_coeff_kg_per_m * speed_mps**2 / problem.mass_kg)
    ax.plot(s, used, label="used v²κ")
    ax.plot(s, available, label="available μ(g + C v²/m)")
    ax.fill_between(s, used, available, where=used <= available, alpha=0.15, color="tab:green")
    ax.set_xlabel("distance [m]")
    ax.set_ylabel("lateral acceleration [m/s²]")
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)


def static_figure(problem: SpeedProblem, track: Track | None, kind: str = "all",
                  simulation: SimulationResult | None = None) -> Figure:
    """`apexdp plot`: track map, speed along distance and lateral grip side by side (or one).

    :param problem: the problem (n points)
    :param track: its Track, for the centerline band (None: the line alone)
    :param kind: "all", "map", "speed" or "lateral"
    :param simulation: a forward simulation to draw as well (None: none)
    :returns: a matplotlib Figure (save with plots.save)"""
    from .dp import greatest_profile_sq, limiting_point, safe_target_mps

    target = safe_target_mps(problem)
    limiter = limiting_point(problem.limit_sq(), problem.braking_rhs_m2ps2, problem.closed)
    fb = np.sqrt(greatest_profile_sq(replace(problem, options=replace(problem.options, accel_limited=True,
                                                                            power_w=None))))
    kinds = ["map", "speed", "lateral"] if kind == "all" else [kind]
    fig = Figure(figsize=(7 * len(kinds), 6.5), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, len(kinds)))
    for ax, k in zip(axes, kinds, strict=True):
        if k == "map":
            lc = plot_track_map(ax, problem, track, target, limiter,
                                None if simulation is None else simulation.failed_index)
            fig.colorbar(lc, ax=ax, label="DP safe speed [km/h]", shrink=0.8)
        elif k == "speed":
            plot_speeds(ax, problem, {"DP safe target": target, "forward-backward (accel-limited)": fb},
                        simulation=simulation)
        else:
            # the simulated run where it exists, else the fastest accel-limited safe profile
            speed = fb.copy()
            if simulation is not None:
                idx = [f.index for f in simulation.frames[: problem.n]]
                speed[idx] = [f.speed_mps for f in simulation.frames[: problem.n]]
                speed = speed[: max(idx) + 1] if not simulation.success else speed
            plot_lateral(ax, problem, speed)
    fig.suptitle(problem.label + ("" if simulation is None else
                                  f": from {simulation.initial_speed_mps * KMH:g} km/h, {simulation.message}"))
    return fig


def save(fig: Figure, path: Path | str) -> Path:
    """Save by extension (png, svg, pdf)."""
    path = Path(path)
    fmt = check_format(path, FIGURE_FORMATS)
    write_with(path, lambda tmp: fig.savefig(tmp, dpi=110, bbox_inches="tight", format=fmt))
    return path


def line_figure(track: Track, lines: dict[str, tuple[np.ndarray, np.ndarray | None]], closed: bool,
                zoom_half_m: float = 90.0) -> Figure:
    """The road band and racing lines (MODEL.md §11): the whole circuit and a zoom on the first
    line's slowest corner. `lines`: name -> (points shape (n, 2) [m], speeds (n,) [m/s] or None);
    the first is drawn coloured by its speed [km/h], the others as thin lines."""
    fig = Figure(figsize=(13, 6), layout="constrained")
    full, zoom = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1.4, 1]})
    edges = band_edges_m(track)
    (main_name, (main_xy, main_v)), *others = lines.items()
    slowest = main_xy[int(np.argmin(main_v))] if main_v is not None else main_xy[0]
    lc = None
    for ax in (full, zoom):
        if edges is not None:
            for edge in edges:
                e = np.vstack([edge, edge[:1]]) if closed else edge
                ax.plot(e[:, 0], e[:, 1], color="0.35", lw=0.8)
        for k, (name, (xy, _)) in enumerate(others):
            p = np.vstack([xy, xy[:1]]) if closed else xy
            ax.plot(p[:, 0], p[:, 1], lw=0.9 if ax is full else 1.4, color=f"C{k}", label=name)
        if main_v is not None:
            lc = coloured_line(ax, main_xy, main_v * KMH, closed=closed, width=1.6 if ax is full else 3.0)
        else:
            ax.plot(main_xy[:, 0], main_xy[:, 1], color="k", lw=1.6, label=main_name)
        ax.set_aspect("equal")
    full.autoscale()
    full.add_patch(Rectangle(tuple(slowest - zoom_half_m), 2 * zoom_half_m, 2 * zoom_half_m, fill=False, ls="--",
                             color="k", lw=0.8))
    zoom.set_xlim(slowest[0] - zoom_half_m, slowest[0] + zoom_half_m)
    zoom.set_ylim(slowest[1] - zoom_half_m, slowest[1] + zoom_half_m)
    full.set_title(f"{track.name}: {main_name} line (colour: speed) in the band")
    zoom.set_title("its slowest corner")
    for ax in (full, zoom):
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    if others:
        zoom.legend(fontsize=8, loc="best")
    if lc is not None:
        fig.colorbar(lc, ax=zoom, label=f"{main_name} speed [km/h]")
    return fig
