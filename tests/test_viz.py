"""Figures, animation and the viewer: headless (Agg), and in a real window on an X server when one
is available (`test_viewer_in_a_real_window`: Xvfb and xdotool from Debian)."""
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest
from matplotlib.backend_bases import MouseEvent
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from PIL import Image

from apexdp_opt import ApexError
from apexdp_opt.cli import main
from apexdp_opt.viewer import DPI, FIGSIZE_IN, ViewerState, ViewerWindow, signed

SEL = ["--track", "Cherry Blossom", "--car", "Porsche 911 GT3", "--tires", "Slick", "--spoiler", "RS"]


def _assert_picture(path, min_size=(300, 300), min_std=20.0):
    with Image.open(path) as im:
        assert im.size[0] >= min_size[0] and im.size[1] >= min_size[1]
        pixels = np.asarray(im.convert("L"), dtype=float)
    assert pixels.std() > min_std, f"{path} looks blank (pixel std {pixels.std():.1f})"


@pytest.mark.parametrize("kind", ["all", "map", "speed", "lateral"])
def test_every_figure_kind_renders(tmp_path, kind, capsys):
    out = tmp_path / f"{kind}.png"
    assert main(["plot", *SEL, "--speed-kmh", "120", "--kind", kind, "--out", str(out)]) == 0
    _assert_picture(out)


def test_vector_formats_by_extension(tmp_path, capsys):
    for ext, magic in (("svg", b"<?xml"), ("pdf", b"%PDF")):
        out = tmp_path / f"map.{ext}"
        assert main(["plot", *SEL, "--kind", "map", "--out", str(out)]) == 0
        assert out.read_bytes().startswith(magic)


def test_short_animation_is_a_valid_gif(tmp_path, capsys):
    out = tmp_path / "run.gif"
    assert main(["animate", *SEL, "--speed-kmh", "120", "--fps", "4", "--speedup", "2", "--out", str(out)]) == 0
    with Image.open(out) as im:
        assert im.n_frames >= 3 and im.size == (640, 560)
        im.seek(im.n_frames - 1)
        last = np.asarray(im.convert("L"), dtype=float)
    assert last.std() > 20


def test_mp4_without_system_ffmpeg_uses_the_bundled_binary(tmp_path, capsys, monkeypatch):
    import imageio_ffmpeg
    from matplotlib import animation
    monkeypatch.setattr(animation.writers, "is_available", lambda name: False)  # as on a fresh machine
    out = tmp_path / "run.mp4"
    assert main(["animate", *SEL, "--speed-kmh", "120", "--fps", "4", "--speedup", "2", "--out", str(out)]) == 0
    frames = int(capsys.readouterr().out.split(": ")[1].split(" frames")[0])
    decoded, seconds = imageio_ffmpeg.count_frames_and_secs(str(out))  # ffmpeg decodes the whole stream
    assert frames >= 3 and decoded == frames
    assert seconds == pytest.approx(frames / 4, abs=0.26)


def test_viewer_state_machine(assets):
    s = ViewerState(assets, car="Porsche", track="Cherry")
    assert s.speed_kmh == pytest.approx(s.dp0_kmh, abs=0.05)
    s.select_tires("Slick")
    s.select_spoiler("RS")
    dp0 = s.dp0_kmh
    s.set_speed_kmh(dp0 + 20)
    rep = s.report()
    assert not rep["success"] and rep["failed_index"] is not None and rep["margin_kmh"] == pytest.approx(20)
    s.toggle_play()
    assert s.playing
    for _ in range(1000):
        s.tick(0.05)
    assert s.finished and not s.playing and s.time_s == pytest.approx(rep["total_time_s"])
    assert s.diagnostics()["state"] == "Failed"
    s.scrub(-5)
    assert s.time_s == 0 and s.diagnostics()["index"] == 0
    s.scrub(1.0)
    d = s.diagnostics()
    assert set(d) >= {"speed_kmh", "limit_kmh", "target_kmh", "state", "curvature_per_m", "lateral_accel_mps2",
                      "downforce_n", "position_m"}
    # a family without a spoiler option falls back to Main
    s.select_car("Ferrari")
    assert s.spoiler == "Main" and s.tires == "Slick" and s.spoiler_options == ("Main",)
    s.select_track("Highway")
    assert s.problem.track_name == "Highway Rise"
    with pytest.raises(ApexError):
        s.set_speed_kmh(-1)


def _click(fig, ax):
    x, y = ax.transAxes.transform((0.5, 0.5))
    for name in ("button_press_event", "button_release_event"):
        fig.canvas.callbacks.process(name, MouseEvent(name, fig.canvas, x, y, button=1))


def _viewer_figure(assets, **selection):
    fig = Figure(figsize=FIGSIZE_IN, dpi=DPI)
    FigureCanvasAgg(fig)
    return fig, ViewerWindow(ViewerState(assets, **selection), fig)


def test_viewer_fits_a_1366x768_screen_and_clips_nothing(assets):
    fig, w = _viewer_figure(assets, car="Porsche", track="Cherry", speed_kmh=120.0)
    width, height = fig.canvas.get_width_height()
    assert width <= 1366 and height <= 768 - 100  # room for the title bar, toolbar and a task bar
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    for ax in fig.axes:  # every panel and widget with its labels, tick labels and texts
        x0, y0, x1, y1 = ax.get_tightbbox(renderer).extents
        assert x0 >= -0.5 and y0 >= -0.5 and x1 <= width + 0.5 and y1 <= height + 0.5, (ax, (x0, y0, x1, y1))
    for text in (w.diag_text, w.report_text, w.speed_box.text_disp):
        x0, y0, x1, y1 = text.get_window_extent(renderer).extents
        assert x0 >= 0 and y0 >= 0 and x1 <= width and y1 <= height, text.get_text()
    label = w.play_button.label.get_window_extent(renderer)  # the button's text inside the button
    assert w.play_button.ax.get_window_extent(renderer).padded(0.5).contains(label.x0, label.y0)
    assert w.play_button.ax.get_window_extent(renderer).padded(0.5).contains(label.x1, label.y1)
    panels = [ax.get_tightbbox(renderer) for ax in (w.ax_map, w.ax_speed, w.ax_diag)]
    assert not any(a.overlaps(b) for i, a in enumerate(panels) for b in panels[i + 1:])


def test_margin_is_never_minus_zero():
    assert signed(-0.001, 2) == "+0.00" and signed(-0.0, 2) == "+0.00"
    assert signed(-0.006, 2) == "-0.01" and signed(1.234, 2) == "+1.23"


def test_widgets_drive_the_state_on_an_agg_canvas(assets, tmp_path):
    fig = Figure(figsize=FIGSIZE_IN, dpi=DPI)
    FigureCanvasAgg(fig)
    state = ViewerState(assets)
    w = ViewerWindow(state, fig)
    w.car_radio.set_active([c.name for c in assets.cars].index("Porsche 911 GT3"))
    assert state.car_name == "Porsche 911 GT3"
    w.tires_radio.set_active(1)
    assert state.tires == "Slick"
    w.speed_slider.set_val(150.0)
    assert state.speed_kmh == 150.0 and not state.report()["success"]
    w.speed_box.set_val("90")  # TextBox.set_val fires its submit observers
    assert state.speed_kmh == 90.0 and state.report()["success"]
    _click(fig, w.play_button.ax)
    assert state.playing
    _click(fig, w.play_button.ax)
    assert not state.playing
    w.timeline.set_val(0.5)
    assert state.time_s == pytest.approx(0.5)
    w.track_radio.set_active(1)
    assert state.track_name == "Cherry Blossom"
    out = tmp_path / "viewer.png"
    fig.savefig(out)
    _assert_picture(out, (1000, 600))



@pytest.fixture
def x_display():
    """An X server: the session's own (DISPLAY) or an Xvfb this fixture starts at 1366x768."""
    if os.environ.get("DISPLAY"):
        yield os.environ["DISPLAY"]
        return
    if shutil.which("Xvfb") is None:
        pytest.skip("no X server: install xvfb (Debian) to run the real-window test")
    read_fd, write_fd = os.pipe()
    server = subprocess.Popen(["Xvfb", "-displayfd", str(write_fd), "-screen", "0", "1366x768x24", "-nolisten", "tcp"],
                              pass_fds=(write_fd,), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(write_fd)
    with os.fdopen(read_fd) as f:
        number = f.readline().strip()  # Xvfb writes its display number once it accepts clients
    try:
        yield f":{number}"
    finally:
        server.terminate()
        server.wait(timeout=10)


def test_viewer_in_a_real_window(x_display, tmp_path):
    """TkAgg on a 1366x768 X screen: the window fits, a real pointer click on play starts the clock,
    and the screenshot shows the map, the speed panel and the controls."""
    if shutil.which("xdotool") is None:
        pytest.skip("xdotool (Debian) is needed to click in the real window")
    pytest.importorskip("tkinter")
    shot = tmp_path / "viewer_screen.png"
    env = {**os.environ, "DISPLAY": x_display, "MPLBACKEND": "TkAgg"}
    run = subprocess.run([sys.executable, str(Path(__file__).with_name("viewer_on_x.py")), str(shot)], env=env,
                         capture_output=True, text=True, timeout=180)
    assert run.returncode == 0, run.stderr
    seen = json.loads(run.stdout.strip().splitlines()[-1])
    (wx, wy), (ww, wh) = seen["window_origin_px"], seen["window_px"]
    assert wx >= 0 and wy >= 0 and wx + ww <= 1366 and wy + wh <= 768
    assert [round(v) for v in seen["figure_px"]] == seen["canvas_px"]  # the canvas shows the whole figure
    assert seen["playing"] and seen["time_s"] > 0  # the click went through Tk to the widget and the timer ran
    with Image.open(shot) as im:
        assert im.size == (1366, 768)
        screen = np.asarray(im.convert("L"), dtype=float)
    cx, cy = seen["canvas_origin_px"]
    canvas_h = seen["canvas_px"][1]
    for name, (x, y, w, h) in seen["panels"].items():  # matplotlib pixels: y up from the canvas bottom
        top = cy + canvas_h - (y + h)
        region = screen[int(top):int(top + h), int(cx + x):int(cx + x + w)]
        assert region.size and (region < 128).mean() > 0.002, f"{name} looks empty in the screenshot"


def test_figures_draw_a_bounded_number_of_segments_and_keep_every_extreme():
    """At 10^6 points a LineCollection of one path per segment took 48 s: figures draw at most
    MAX_DRAWN segments per line, and what they drop never hides a minimum or a maximum."""
    from matplotlib.figure import Figure

    from apexdp_opt.plots import MAX_DRAWN, coloured_line, envelope_indices

    rng = np.random.default_rng(5)
    n = 200_003
    a, b = rng.standard_normal(n), np.cumsum(rng.standard_normal(n))
    keep = envelope_indices([a, b])
    assert len(keep) <= MAX_DRAWN + 2 and np.all(np.diff(keep) > 0)
    for col in (a, b):
        assert np.argmin(col) in keep and np.argmax(col) in keep
    assert np.array_equal(envelope_indices([a[:100]]), np.arange(100))  # small lines are drawn whole
    xy = np.column_stack([np.linspace(0, 1, n), np.zeros(n)])
    ax = Figure().subplots()
    lc = coloured_line(ax, xy, a)
    assert len(lc.get_segments()) <= MAX_DRAWN
    assert lc.get_array().min() == (0.5 * (a[:-1] + a[1:])).min()  # the slowest stretch keeps its colour
