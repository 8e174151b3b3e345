"""Run by test_viz.py::test_viewer_in_a_real_window on an X server (DISPLAY set): opens `apexdp view`'s
figure with the TkAgg backend, clicks play with a real pointer click (xdotool), lets the timer run, and
saves a screenshot of the screen. Prints one JSON line with what it saw."""
import json
import subprocess
import sys
import time

import matplotlib

matplotlib.use("TkAgg")
import matplotlib.pyplot as plt
from PIL import ImageGrab

from apexdp_opt.assets import load_assets
from apexdp_opt.viewer import DPI, FIGSIZE_IN, ViewerState, ViewerWindow


def pump(seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        plt.pause(0.05)


def settle(fig, widget, timeout_s: float = 60.0) -> None:
    """Pump events until the canvas is mapped, shows the whole figure (Tk scales the figure to
    the screen's dpi and reports the new widget size late) and has stopped moving."""
    end, last = time.monotonic() + timeout_s, None
    while time.monotonic() < end:
        pump(0.25)
        widget.update_idletasks()
        now = (widget.winfo_ismapped(), widget.winfo_rootx(), widget.winfo_rooty(), widget.winfo_width(),
               widget.winfo_height(), round(fig.bbox.width), round(fig.bbox.height))
        if now[0] and now[3:5] == now[5:7] and now == last:
            return
        last = now
    raise SystemExit(f"the viewer window did not settle in {timeout_s} s: {last}")


def main(screenshot: str) -> None:
    fig = plt.figure(figsize=FIGSIZE_IN, dpi=DPI)
    state = ViewerState(load_assets(None), car="Porsche", track="Cherry", speed_kmh=90.0)
    window = ViewerWindow(state, fig)
    plt.show(block=False)
    tk_window = fig.canvas.manager.window
    widget = fig.canvas.get_tk_widget()
    settle(fig, widget)
    x0, y0 = widget.winfo_rootx(), widget.winfo_rooty()
    height = widget.winfo_height()
    # the play button's centre in screen pixels (matplotlib's y runs up, X's down)
    bb = window.play_button.ax.get_window_extent()
    cx, cy = x0 + int((bb.x0 + bb.x1) / 2), y0 + height - int((bb.y0 + bb.y1) / 2)
    subprocess.run(["xdotool", "mousemove", str(cx), str(cy), "click", "1"], check=True)
    pump(1.0)
    playing_after_click, time_after_click = state.playing, state.time_s
    ImageGrab.grab(xdisplay=None).save(screenshot)
    renderer = fig.canvas.get_renderer()
    panels = {name: list(getattr(window, name).get_tightbbox(renderer).bounds)
              for name in ("ax_map", "ax_speed", "ax_diag")}
    print(json.dumps({"window_px": [tk_window.winfo_width(), tk_window.winfo_height()],
                      "window_origin_px": [tk_window.winfo_rootx(), tk_window.winfo_rooty()],
                      "canvas_origin_px": [x0, y0], "canvas_px": [widget.winfo_width(), height],
                      "figure_px": [fig.bbox.width, fig.bbox.height],
                      "playing": playing_after_click, "time_s": time_after_click, "panels": panels}))
    plt.close(fig)


if __name__ == "__main__":
    main(sys.argv[1])
