"""Forward simulation (MODEL.md §4)."""
import numpy as np
import pytest

from apexdp_opt.errors import ModelError
from hypothesis import given, settings
from hypothesis import strategies as st

from apexdp_opt import build_problem, simulate, solve_dp
from apexdp_opt.simulate import COAST_OUT_S
from conftest import all_cases, problems


def test_simulation_at_dp0_never_fails_on_seed_cases(assets):
    for config, track in all_cases(assets):
        p = build_problem(config, track)
        res = simulate(p, solve_dp(p, "max").initial_speed_mps)
        assert res.success, (config.label, track.name, res.message)


@settings(max_examples=60)
@given(p=problems(accel=False), excess_kmh=st.floats(0.5, 40.0))
def test_above_dp0_fails_whenever_a_braking_constraint_binds(p, excess_kmh):
    dp = solve_dp(p, "max")
    v0 = dp.initial_speed_mps
    assert simulate(p, v0).success
    if v0 >= p.speed_cap_mps:  # nothing binds below the cap
        return
    res = simulate(p, v0 + excess_kmh / 3.6)
    assert not res.success
    # the car fails no later than the limiting corner
    assert res.failed_index <= dp.extras["limiting_index"]
    assert res.total_time_s == pytest.approx(res.frames[-1].elapsed_s + COAST_OUT_S)


def test_frames_carry_every_field_and_the_physics(assets):
    p = build_problem(assets.car("Porsche").configure("Slick", "RS"), assets.track("Highway"))
    res = simulate(p, 20.0)
    f = res.frames[5]
    assert set(f.__dict__) == {"index", "x_m", "y_m", "speed_mps", "local_limit_mps", "target_mps", "curvature_per_m",
                               "accel_mps2", "state", "elapsed_s", "lateral_accel_mps2", "downforce_n"}
    assert f.lateral_accel_mps2 == pytest.approx(f.speed_mps**2 * f.curvature_per_m)
    assert f.downforce_n == pytest.approx(p.downforce_coeff_kg_per_m * f.speed_mps**2)
    assert {fr.state for fr in res.frames} >= {"Accelerating"}
    accel = [fr.accel_mps2 for fr in res.frames]
    assert max(accel) <= p.accel_mps2 and min(accel) >= -p.braking_decel_mps2
    # time by hand over the recorded speeds (every segment at uniform acceleration)
    v = np.array([fr.speed_mps for fr in res.frames])
    d = p.segment_length_m
    v_next = np.sqrt(np.maximum(0, v[:-1] ** 2 + 2 * np.array(accel[:-1]) * d))
    assert res.total_time_s == pytest.approx(np.sum(2 * d / (v[:-1] + v_next)), rel=1e-12)


def test_negative_speed_is_rejected(assets):
    p = build_problem(assets.configurations()[0], assets.tracks[0])
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ModelError, match="initial speed must be a finite number >= 0"):
            simulate(p, bad)
