"""Hostile racing lines and physics the discretisation cannot represent: fine spacing, extreme
scales, reversals, drag beyond m/d. Each fails loudly with a named reason or stays exact."""
import math

import numpy as np
import pytest

from apexdp_opt import ModelError, SpeedOptions, Track, build_problem, solve
from apexdp_opt.geometry import EPS, curvature_per_m, segment_lengths_m
from apexdp_opt.model import G_MPS2
from conftest import car, circle


@pytest.mark.parametrize("n", [100, 10_000, 1_000_000])
def test_a_circle_keeps_its_corner_at_any_spacing(n):
    """L = sqrt(mu g R) on a 100 m circle without downforce, at every resolution."""
    p = build_problem(car(grip=1.0, downforce=0.0), Track("c", circle(100.0, n), closed=True))
    np.testing.assert_allclose(p.curvature_per_m, 1 / 100, rtol=1e-3)
    assert solve(p, "dp", "max").initial_speed_mps == pytest.approx(math.sqrt(G_MPS2 * 100), rel=1e-3)


def test_scale_free_rule_matches_the_seed_rule_on_the_seed_tracks(assets):
    for t in assets.tracks:
        xy = t.racing_line_m
        a, b, c = xy[:-2], xy[1:-1], xy[2:]
        sa, sb, sc = (np.hypot(*(q - r).T) for q, r in ((c, b), (c, a), (b, a)))
        area = 0.5 * np.abs((b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0])
        seed = np.where(area <= EPS, 0.0, 4 * area / (sa * sb * sc))
        np.testing.assert_allclose(curvature_per_m(xy, False)[1:-1], seed, rtol=1e-9, atol=0)


def test_an_exact_reversal_is_rejected_not_straight():
    xy = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    with pytest.raises(ModelError, match="point 2: exact reversal"):
        build_problem(car(), Track("r", xy))


def test_a_huge_circle_is_exact_and_finite():
    p = build_problem(car(), Track("huge", circle(1e300, 200), closed=True), SpeedOptions(accel_limited=True))
    res = solve(p, "dp", "time")
    np.testing.assert_array_equal(res.speed_mps, 300.0)  # kappa ~ 1e-300: only the cap binds, everywhere
    assert math.isfinite(res.lap_time_s) and res.lap_time_s == pytest.approx(2 * np.pi * 1e300 / 300, rel=1e-3)


def test_coordinates_whose_segments_overflow_are_rejected():
    xy = np.array([[-1e308, 0.0], [1e308, 0.0], [1e308, 1e308]])
    with pytest.raises(ModelError, match="overflows a float"):
        build_problem(car(), Track("big", xy))


def test_drag_at_or_beyond_m_over_d_is_rejected_naming_the_bound(assets):
    config, track = assets.car("BMW").configure(), assets.track("Cherry")
    d_max = float(np.max(segment_lengths_m(track.racing_line_m, False)))
    with pytest.raises(ModelError, match=r"not below m / d_max = "):
        build_problem(config, track, SpeedOptions(accel_limited=True, drag_coeff_kg_per_m=config.mass_kg / d_max))
    with pytest.raises(ModelError, match="drag_coeff_kg_per_m must be a finite number"):
        SpeedOptions(drag_coeff_kg_per_m=math.inf)
