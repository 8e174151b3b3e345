"""`apexdp animate`: the forward simulation as a GIF (Pillow) or MP4 (H.264 through ffmpeg: the system's
when on PATH, else the binary the imageio-ffmpeg wheel ships, so a fresh clone writes MP4)."""
from __future__ import annotations

from pathlib import Path

import imageio_ffmpeg
import matplotlib
import numpy as np
from matplotlib import animation
from matplotlib.figure import Figure

from .errors import ApexError
from .model import SpeedProblem, Track
from .outfiles import VIDEO_FORMATS, check_format, write_with
from .playback import Playback
from .plots import KMH, band_edges_m, line_ahead, move_line_ahead
from .simulate import SimulationResult

def readout(playback: Playback, t_s: float) -> str:
    """The diagnostics line shown at time t."""
    f = playback.frame_at(t_s)
    sim = playback.simulation
    state = "Failed - off the line" if (not sim.success and t_s >= sim.frames[-1].elapsed_s) else f.state
    return (f"t = {t_s:5.2f} s   v = {f.speed_mps * KMH:6.1f} km/h   limit = {f.local_limit_mps * KMH:6.1f} km/h   "
            f"target = {f.target_mps * KMH:6.1f} km/h   {state}\n"
            f"curvature = {f.curvature_per_m:.4f} 1/m   lateral = {f.lateral_accel_mps2:5.2f} m/s²   "
            f"downforce = {f.downforce_n:6.1f} N   point {f.index}")


def build_animation(problem: SpeedProblem, track: Track | None, simulation: SimulationResult, fps: int,
                    speedup: float) -> tuple[Figure, animation.FuncAnimation, int]:
    """Figure and FuncAnimation stepping simulated time by speedup / fps per frame."""
    playback = Playback(problem, simulation)
    fig = Figure(figsize=(8, 7))
    ax = fig.subplots()
    edges = band_edges_m(track) if track is not None else None
    if edges is not None:
        for e in edges:
            ax.plot(*e.T, color="0.6", lw=0.8)
    ax.plot(*problem.xy_m.T, color="0.85", lw=4, zorder=1)
    ratio = playback.speed_ratio()
    ahead = line_ahead(ax, problem, ratio)
    fig.colorbar(ahead, ax=ax, label="planned speed / local limit")
    car, = ax.plot([], [], "o", color="tab:blue", ms=10, zorder=5)
    text = fig.text(0.02, 0.01, "", va="bottom", family="monospace", fontsize=7.5)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    path = np.vstack([problem.xy_m, playback.position_at(playback.duration_s)])
    lo, hi = path.min(axis=0), path.max(axis=0)
    pad = 0.15 * max(hi - lo)
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_title(fontsize=9, label=f"{problem.label} from {simulation.initial_speed_mps * KMH:.1f} km/h "
                 f"(dp[0] = {simulation.dp0_mps * KMH:.1f} km/h)")
    n_frames = max(2, int(np.ceil(playback.duration_s * fps / speedup)) + 1)

    def update(k: int):
        t = min(k * speedup / fps, playback.duration_s)
        f = playback.frame_at(t)
        move_line_ahead(ahead, problem, ratio, f.index)
        car.set_data(*([v] for v in playback.position_at(t)))
        car.set_color("tab:red" if not simulation.success and t >= simulation.frames[-1].elapsed_s else "tab:blue")
        text.set_text(readout(playback, t))
        return ahead, car, text

    return fig, animation.FuncAnimation(fig, update, frames=n_frames, blit=False), n_frames


def save_animation(problem: SpeedProblem, track: Track | None, simulation: SimulationResult, out: Path,
                   fps: int = 20, speedup: float = 1.0) -> int:
    """Write a .gif (Pillow) or .mp4 (H.264, yuv420p); returns the number of frames."""
    out = Path(out)
    if fps <= 0 or speedup <= 0:
        raise ApexError("--fps and --speedup must be positive")
    suffix = check_format(out, VIDEO_FORMATS)
    writer: animation.AbstractMovieWriter
    if suffix == "gif":
        writer = animation.PillowWriter(fps=fps)
    else:
        writer = animation.FFMpegWriter(fps=fps, codec="libx264", extra_args=["-pix_fmt", "yuv420p"])
    fig, anim, n_frames = build_animation(problem, track, simulation, fps, speedup)
    bundled = suffix == "mp4" and not animation.writers.is_available("ffmpeg")
    with matplotlib.rc_context({"animation.ffmpeg_path": imageio_ffmpeg.get_ffmpeg_exe()} if bundled else {}):
        write_with(out, lambda tmp: anim.save(tmp, writer=writer, dpi=80))
    return n_frames
