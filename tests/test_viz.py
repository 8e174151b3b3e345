"""Figures, animation and the viewer, headless (Agg)."""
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
from apexdp_opt.viewer import ViewerState, ViewerWindow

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


def test_mp4_without_ffmpeg_is_a_clear_error(tmp_path, capsys, monkeypatch):
    from matplotlib import animation
    monkeypatch.setattr(animation.writers, "is_available", lambda name: False)
    assert main(["animate", *SEL, "--speed-kmh", "90", "--out", str(tmp_path / "run.mp4")]) == 2
    err = capsys.readouterr().err
    assert "MP4 needs ffmpeg" in err and err.count("\n") == 1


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


def test_widgets_drive_the_state_on_an_agg_canvas(assets, tmp_path):
    fig = Figure(figsize=(14, 8.5))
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
