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

from .model import G_MPS2, KMH_PER_MPS, SpeedProblem, Track
from .simulate import SimulationResult

KMH = KMH_PER_MPS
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


def coloured_line(ax: Axes, xy_m: np.ndarray, values: np.ndarray, cmap: str = "viridis", closed: bool = False,
                  vmin: float | None = None, vmax: float | None = None, width: float = 3.0) -> LineCollection:
    """A polyline whose segments are coloured by `values` (one per point)."""
    pts = np.vstack([xy_m, xy_m[:1]]) if closed else xy_m
    vals = np.append(values, values[:1]) if closed else values
    segs = np.stack([pts[:-1], pts[1:]], axis=1)
    lc = LineCollection(list(segs), cmap=cmap, linewidths=width)
    lc.set_array(0.5 * (vals[:-1] + vals[1:]))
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
    """Centerline band, racing line coloured by speed (km/h), start, limiting corner, failure."""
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
    shaded by its acceleration state."""
    s = problem.distance_m
    if limit:
        ax.plot(s, problem.local_limit_mps() * KMH, color="0.7", lw=1, label="local limit L")
    styles = ["-", "--", ":", "-."]
    for k, (name, v) in enumerate(profiles.items()):
        ax.plot(s, v * KMH, ls=styles[k % len(styles)], lw=1.6, label=name)
    if simulation is not None:
        frames = simulation.frames[: problem.n]
        idx = np.array([f.index for f in frames])
        v = np.array([f.speed_mps for f in frames]) * KMH
        ax.plot(s[idx], v, color="black", lw=1.2, label=f"simulated from {simulation.initial_speed_mps * KMH:.1f} km/h")
        for f in frames[:-1]:
            if f.index + 1 < problem.n:
                ax.axvspan(s[f.index], s[f.index + 1], color=STATE_COLOURS[f.state], alpha=0.12, lw=0)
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
    for name, v in others.items():
        ax.semilogy(s, np.maximum(np.abs(v - reference), 1e-16), lw=1, label=f"|{name} - DP|")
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
    """`apexdp plot`: track map, speed along distance and lateral grip side by side (or one)."""
    from .dp import greatest_profile_sq, limiting_indices, safe_target_mps

    target = safe_target_mps(problem)
    limiter = int(limiting_indices(problem.limit_sq(), problem.braking_rhs_m2ps2, problem.closed)[0])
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
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    return path
