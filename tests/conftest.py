"""Shared fixtures. Tests that need ../shared skip locally when it is absent, but fail under CI."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import settings
from hypothesis import strategies as st

from apexdp_opt import SpeedOptions, build_problem, load_assets
from apexdp_opt.model import CarConfig, Track

# No per-example deadline: whichever test first calls a numba kernel in a process pays its cache
# load (~0.5 s), which made test_loop_and_vectorised_dp_agree fail when run first. Speed is
# measured by experiments/bench.py, not by the tests.
settings.register_profile("apexdp", deadline=None)
settings.load_profile("apexdp")

REPO = Path(__file__).resolve().parent.parent
SHARED = REPO.parent / "shared"


@pytest.fixture(scope="session")
def shared() -> Path:
    if not SHARED.is_dir():
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(f"{SHARED} is missing under CI: the shared data must be present")
        pytest.skip(f"{SHARED} not present")
    return SHARED


@pytest.fixture(scope="session")
def assets():
    return load_assets()


def all_cases(assets) -> list[tuple[CarConfig, Track]]:
    return [(c, t) for t in assets.tracks for c in assets.configurations()]


def car(mass=1500.0, grip=1.2, beta=12.0, alpha=8.0, downforce=1.0) -> CarConfig:
    return CarConfig("Test", "Main", "Main", mass, grip, beta, alpha, downforce)


@st.composite
def racing_lines(draw, min_points: int = 5, max_points: int = 60, closed: bool = False) -> np.ndarray:
    """Random lines made of straights (some long, so the 300 m/s cap binds) and arcs of
    various radii (gentle ones where downforce removes the lateral limit)."""
    n_pieces = draw(st.integers(2, 6))
    pts, heading, pos = [np.zeros(2)], 0.0, np.zeros(2)
    for _ in range(n_pieces):
        if draw(st.booleans()):
            length = draw(st.sampled_from([5.0, 40.0, 400.0, 3000.0]))
            for _ in range(draw(st.integers(1, 4))):
                pos = pos + length / 4 * np.array([np.cos(heading), np.sin(heading)])
                pts.append(pos)
        else:
            radius = draw(st.sampled_from([8.0, 30.0, 150.0, 2000.0]))
            turn = draw(st.floats(0.2, 2.5)) * draw(st.sampled_from([-1, 1]))
            for _ in range(draw(st.integers(2, 8))):
                step = turn / 6
                pos = pos + radius * abs(step) * np.array([np.cos(heading + step / 2), np.sin(heading + step / 2)])
                heading += step
                pts.append(pos)
    xy = np.array(pts)
    if closed:  # close with a wide loop back so the wrap is a real corner
        xy = np.vstack([xy, xy[-1] + [0.0, 60.0], xy[0] + [-30.0, 60.0]])
    return xy


@st.composite
def problems(draw, closed: bool = False, accel: bool | None = None):
    xy = draw(racing_lines(closed=closed))
    c = car(mass=draw(st.sampled_from([800.0, 1500.0])), grip=draw(st.sampled_from([0.8, 1.2, 2.0])),
            beta=draw(st.sampled_from([8.0, 13.0])), alpha=draw(st.sampled_from([4.0, 10.0])),
            downforce=draw(st.sampled_from([0.0, 1.0, 5.0])))
    track = Track("random", xy, surface_grip=draw(st.sampled_from([0.6, 1.0])), closed=closed)
    accel = draw(st.booleans()) if accel is None else accel
    return build_problem(c, track, SpeedOptions(accel_limited=accel))


def circle(radius: float, n: int) -> np.ndarray:
    """n points of a circle of `radius` [m] about the origin, shape (n, 2), not closing."""
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return radius * np.column_stack([np.cos(t), np.sin(t)])


def run(capsys, *args):
    """`apexdp args...` in this process: (exit status, stdout, stderr); argparse's exits included."""
    from apexdp_opt.cli import main

    try:
        code = main(list(args))
    except SystemExit as exc:
        code = exc.code
    out = capsys.readouterr()
    return code, out.out, out.err


def strict(text: str):
    """Parse JSON, failing the test on NaN or Infinity (which a strict parser refuses)."""
    import json

    return json.loads(text, parse_constant=lambda c: pytest.fail(f"non-strict JSON constant {c}"))
