"""`apexdp view`: the interactive viewer. `ViewerState` holds everything (selection, profile,
simulation, play/pause, time) and is driven by tests without a display; `ViewerWindow` is a
thin matplotlib-widgets layer over it."""
from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure
from matplotlib.widgets import Button, RadioButtons, Slider, TextBox

from .assets import AssetSet
from .dp import safe_target_mps, solve_dp
from .errors import ApexError, SolverError
from .model import MAIN, SpeedProblem, build_problem
from .playback import Playback
from .plots import KMH, line_ahead, move_line_ahead, plot_speeds, plot_track_map
from .simulate import simulate

MAX_SPEED_KMH = 300.0
# The window: 1300x660 px at 100 dpi, inside a 1366x768 screen with its title bar and task bar.
FIGSIZE_IN = (13.0, 6.6)
DPI = 100


def signed(value: float, digits: int) -> str:
    """`value` with its sign, rounded to `digits` decimals; a value that rounds to zero is "+0.00",
    never "-0.00" (adding 0.0 turns the rounded -0.0 into +0.0)."""
    return f"{round(value, digits) + 0.0:+.{digits}f}"


class ViewerState:
    """Selection -> problem, dp[0], simulation; play/pause and a clock in simulated seconds."""

    def __init__(self, assets: AssetSet, car: str | None = None, track: str | None = None,
                 speed_kmh: float | None = None) -> None:
        self.assets = assets
        self.car_name = assets.car(car).name if car else assets.cars[0].name
        self.track_name = assets.track(track).name if track else assets.tracks[0].name
        self.tires, self.spoiler = MAIN, MAIN
        self.speed_kmh = 0.0 if speed_kmh is None else float(speed_kmh)
        self._speed_from_dp = speed_kmh is None  # start at dp[0] (rounded) when no speed is given
        self.playing = False
        self.time_s = 0.0
        self._rebuild()

    # --- selection -------------------------------------------------------------------------
    @property
    def tire_options(self) -> tuple[str, ...]:
        return self.assets.car(self.car_name).tire_options

    @property
    def spoiler_options(self) -> tuple[str, ...]:
        return self.assets.car(self.car_name).spoiler_options

    def select_car(self, name: str) -> None:
        self.car_name = self.assets.car(name).name
        if self.tires not in self.tire_options:
            self.tires = MAIN
        if self.spoiler not in self.spoiler_options:
            self.spoiler = MAIN
        self._rebuild()

    def select_tires(self, name: str) -> None:
        self.tires = self.assets.car(self.car_name).configure(name, self.spoiler).tires
        self._rebuild()

    def select_spoiler(self, name: str) -> None:
        self.spoiler = self.assets.car(self.car_name).configure(self.tires, name).spoiler
        self._rebuild()

    def select_track(self, name: str) -> None:
        self.track_name = self.assets.track(name).name
        self._rebuild()

    def set_speed_kmh(self, speed_kmh: float) -> None:
        if not 0 <= speed_kmh <= MAX_SPEED_KMH:
            raise ApexError(f"initial speed must be within 0..{MAX_SPEED_KMH:g} km/h, got {speed_kmh}")
        self.speed_kmh = float(speed_kmh)
        self._resimulate()

    def _rebuild(self) -> None:
        config = self.assets.car(self.car_name).configure(self.tires, self.spoiler)
        self.track = self.assets.track(self.track_name)
        self.problem: SpeedProblem = build_problem(config, self.track)
        dp = solve_dp(self.problem, "max")
        if dp.initial_speed_mps is None:
            raise SolverError(f"{self.problem.label}: dp {dp.status}: {dp.message}")
        self.dp0_kmh = dp.initial_speed_mps * KMH
        self.limiting_index = dp.extras["limiting_index"]
        self.target_mps = safe_target_mps(self.problem)
        if self._speed_from_dp:
            self.speed_kmh, self._speed_from_dp = round(self.dp0_kmh, 1), False
        self._resimulate()

    def _resimulate(self) -> None:
        self.simulation = simulate(self.problem, self.speed_kmh / KMH)
        self.playback = Playback(self.problem, self.simulation)
        self.playing, self.time_s = False, 0.0

    # --- clock -----------------------------------------------------------------------------
    @property
    def duration_s(self) -> float:
        return self.playback.duration_s

    @property
    def finished(self) -> bool:
        return self.time_s >= self.duration_s

    def toggle_play(self) -> None:
        if self.finished:
            self.time_s = 0.0
        self.playing = not self.playing

    def tick(self, dt_s: float) -> None:
        """Advance the clock while playing; stops at the end of the run."""
        if self.playing:
            self.time_s = min(self.time_s + dt_s, self.duration_s)
            self.playing = not self.finished

    def scrub(self, t_s: float) -> None:
        self.time_s = float(np.clip(t_s, 0.0, self.duration_s))

    # --- what the panels show ---------------------------------------------------------------
    def diagnostics(self) -> dict:
        f = self.playback.frame_at(self.time_s)
        off = not self.simulation.success and self.time_s >= self.simulation.frames[-1].elapsed_s
        return {"time_s": self.time_s, "index": f.index, "speed_kmh": f.speed_mps * KMH,
                "limit_kmh": f.local_limit_mps * KMH, "target_kmh": f.target_mps * KMH,
                "state": "Failed" if off else f.state, "curvature_per_m": f.curvature_per_m,
                "lateral_accel_mps2": f.lateral_accel_mps2, "downforce_n": f.downforce_n,
                "position_m": self.playback.position_at(self.time_s).tolist()}

    def report(self) -> dict:
        s = self.simulation
        return {"success": s.success, "failed_index": s.failed_index, "total_time_s": s.total_time_s,
                "dp0_kmh": self.dp0_kmh, "margin_kmh": self.speed_kmh - self.dp0_kmh, "message": s.message}


class ViewerWindow:
    """Widgets on a figure, each forwarding to the state, then redrawing."""

    def __init__(self, state: ViewerState, fig: Figure, speedup: float = 1.0) -> None:
        self.state, self.fig, self.speedup = state, fig, speedup
        self._syncing = False
        # Constrained layout on a grid: every panel, label and widget stays inside the figure at
        # any window size (FIGSIZE_IN fits a 1366x768 screen; the window is resizable).
        fig.set_layout_engine("constrained")
        outer = fig.add_gridspec(2, 2, width_ratios=[1.0, 1.15], height_ratios=[2.7, 1.0])
        right = outer[0, 1].subgridspec(2, 1, height_ratios=[2.2, 1.0])
        self.ax_map = fig.add_subplot(outer[0, 0])
        self.ax_speed = fig.add_subplot(right[0])
        self.ax_diag = fig.add_subplot(right[1])
        self.ax_diag.axis("off")
        self.diag_text = self.ax_diag.text(0, 1, "", va="top", family="monospace", fontsize=8,
                                           transform=self.ax_diag.transAxes)
        pick = outer[1, 0].subgridspec(2, 3, width_ratios=[1.6, 0.8, 1.0])
        controls = outer[1, 1].subgridspec(3, 4, width_ratios=[1.4, 1.6, 1.6, 0.7])
        a = state.assets
        self.car_radio = RadioButtons(fig.add_subplot(pick[:, 0]), [c.name for c in a.cars],
                                      active=[c.name for c in a.cars].index(state.car_name))
        self.car_radio.on_clicked(lambda name: self._apply(state.select_car, name, full=True))
        self.ax_tires = fig.add_subplot(pick[0, 1])
        self.ax_spoiler = fig.add_subplot(pick[1, 1])
        self._option_radios()
        self.track_radio = RadioButtons(fig.add_subplot(pick[:, 2]), [t.name for t in a.tracks],
                                        active=[t.name for t in a.tracks].index(state.track_name))
        self.track_radio.on_clicked(lambda name: self._apply(state.select_track, name))
        self.speed_slider = Slider(fig.add_subplot(controls[0, 1:3]), "v0 km/h", 0.0, MAX_SPEED_KMH,
                                   valinit=state.speed_kmh)
        self.speed_slider.on_changed(lambda v: self._apply(state.set_speed_kmh, float(v)))
        self.speed_box = TextBox(fig.add_subplot(controls[0, 3]), "", initial=f"{state.speed_kmh:.1f}")
        self.speed_box.on_submit(self._typed_speed)
        self.play_button = Button(fig.add_subplot(controls[1, 0]), "play/pause")
        self.play_button.on_clicked(lambda _: self._toggle())
        self.timeline = Slider(fig.add_subplot(controls[1, 1:]), "t s", 0.0, max(state.duration_s, 1e-3), valinit=0.0)
        self.timeline.on_changed(self._scrubbed)
        ax_report = fig.add_subplot(controls[2, :])
        ax_report.axis("off")
        self.report_text = ax_report.text(0, 0.5, "", fontsize=8, family="monospace", va="center",
                                          transform=ax_report.transAxes)
        self.timer = fig.canvas.new_timer(interval=50)
        self.timer.add_callback(self._on_timer)
        self.redraw()

    def _option_radios(self) -> None:
        s = self.state
        for ax in (self.ax_tires, self.ax_spoiler):
            ax.clear()
        self.tires_radio = RadioButtons(self.ax_tires, list(s.tire_options), active=s.tire_options.index(s.tires))
        self.tires_radio.on_clicked(lambda name: self._apply(s.select_tires, name))
        self.spoiler_radio = RadioButtons(self.ax_spoiler, list(s.spoiler_options),
                                          active=s.spoiler_options.index(s.spoiler))
        self.spoiler_radio.on_clicked(lambda name: self._apply(s.select_spoiler, name))

    def _apply(self, action, value, full: bool = False) -> None:
        if self._syncing:
            return
        try:
            action(value)
        except ApexError as exc:
            self.report_text.set_text(f"error: {exc}")
            self.fig.canvas.draw_idle()
            return
        if full:
            self._option_radios()
        self.redraw()

    def _typed_speed(self, text: str) -> None:
        try:
            value = float(text)
        except ValueError:
            self.report_text.set_text(f"error: not a speed: {text!r}")
            return
        self._apply(self.state.set_speed_kmh, value)

    def _toggle(self) -> None:
        self.state.toggle_play()
        (self.timer.start if self.state.playing else self.timer.stop)()

    def _on_timer(self) -> None:
        self.state.tick(0.05 * self.speedup)
        if not self.state.playing:
            self.timer.stop()
        self.update_time()

    def _scrubbed(self, t: float) -> None:
        if not self._syncing:
            self.state.scrub(float(t))
            self.update_time()

    def redraw(self) -> None:
        """Full redraw after a selection or speed change."""
        s = self.state
        self._syncing = True
        self.speed_slider.set_val(s.speed_kmh)
        self.speed_box.set_val(f"{s.speed_kmh:.1f}")
        self.timeline.valmax = max(s.duration_s, 1e-3)
        self.timeline.ax.set_xlim(0, self.timeline.valmax)
        self._syncing = False
        self.ax_map.clear()
        plot_track_map(self.ax_map, s.problem, s.track, s.target_mps, s.limiting_index, s.simulation.failed_index)
        self.ratio = s.playback.speed_ratio()
        self.ahead = line_ahead(self.ax_map, s.problem, self.ratio)
        self.car_marker, = self.ax_map.plot([], [], "o", color="tab:blue", ms=10, zorder=6)
        self.ax_speed.clear()
        plot_speeds(self.ax_speed, s.problem, {"DP target": s.target_mps}, simulation=s.simulation)
        self.cursor = self.ax_speed.axvline(0.0, color="tab:blue", lw=1)
        r = s.report()
        self.report_text.set_text(
            f"{'SUCCESS' if r['success'] else 'FAILED at point ' + str(r['failed_index'])}  time {r['total_time_s']:.2f} s"
            f"  dp[0] {r['dp0_kmh']:.2f} km/h  margin {signed(r['margin_kmh'], 2)} km/h")
        self.update_time()

    def update_time(self) -> None:
        """Move the car, the cursor and the diagnostics to the state's clock."""
        s = self.state
        d = s.diagnostics()
        self.car_marker.set_data([d["position_m"][0]], [d["position_m"][1]])
        move_line_ahead(self.ahead, s.problem, self.ratio, d["index"])
        self.car_marker.set_color("tab:red" if d["state"] == "Failed" else "tab:blue")
        self.cursor.set_xdata([s.problem.distance_m[d["index"]]] * 2)
        self.diag_text.set_text(
            f"time       {d['time_s']:7.2f} s   point {d['index']}\n"
            f"speed      {d['speed_kmh']:7.2f} km/h\nlimit      {d['limit_kmh']:7.2f} km/h\n"
            f"DP target  {d['target_kmh']:7.2f} km/h\nstate      {d['state']}\n"
            f"curvature  {d['curvature_per_m']:7.4f} 1/m\nlateral    {d['lateral_accel_mps2']:7.2f} m/s²\n"
            f"downforce  {d['downforce_n']:7.1f} N")
        self._syncing = True
        self.timeline.set_val(s.time_s)
        self._syncing = False
        self.fig.canvas.draw_idle()


def run_viewer(assets: AssetSet, car: str | None = None, track: str | None = None,
               speed_kmh: float | None = None, speedup: float = 1.0) -> None:
    """Open the interactive window (needs a display and an interactive matplotlib backend)."""
    import matplotlib.pyplot as plt

    if plt.get_backend().lower() in {"agg", "pdf", "svg", "ps", "cairo", "template"}:
        raise ApexError("apexdp view needs a display (no interactive matplotlib backend here); "
                        "use 'apexdp animate' or 'apexdp plot' instead")
    fig = plt.figure(figsize=FIGSIZE_IN, dpi=DPI)
    window = ViewerWindow(ViewerState(assets, car, track, speed_kmh), fig, speedup)
    plt.show()
    del window  # the widgets lived as long as the window
