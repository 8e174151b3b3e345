"""Problems with no ordinary answer: a car that cannot move, a lap no car can sustain, a start
above dp[0], a NaN speed. Each result says so in strict JSON instead of passing for a solution."""
import shutil

import pytest

from apexdp_opt import ModelError, SpeedOptions, Track, build_problem, simulate, solve
from apexdp_opt.formulations.common import classify
from conftest import REPO, car, circle, run, strict


def test_a_car_that_cannot_accelerate_from_rest_is_stalled_in_strict_json(tmp_path, capsys):
    assets_dir = tmp_path / "a"
    (assets_dir / "cars").mkdir(parents=True)
    (assets_dir / "cars" / "slug.toml").write_text(
        'name = "Slug"\nwidth_m = 2.0\nmass_kg = 1000.0\ntire_grip = 1.0\nbraking_decel_mps2 = 8.0\n'
        'accel_mps2 = 0.0\ndownforce_coeff_kg_per_m = 0.0\n')
    src = REPO / "assets" / "tracks"
    shutil.copytree(src, assets_dir / "tracks")
    sel = ["--assets", str(assets_dir), "--track", "Highway", "--car", "Slug"]
    code, out, _ = run(capsys, "profile", *sel, "--accel-limited", "--initial-speed-kmh", "0", "--json")
    rec = strict(out)
    assert code == 1 and rec["status"] == "stalled" and rec["lap_time_s"] is None and "stands still" in rec["message"]
    code, out, _ = run(capsys, "simulate", *sel, "--speed-kmh", "0", "--json")
    rec = strict(out)
    assert rec["success"] is False and rec["state"] == "stalled" and rec["total_time_s"] is None


def test_a_closed_lap_no_car_can_sustain_is_stalled_saying_why():
    """Zero acceleration with drag: no lap can be sustained (it used to fail after 200 laps);
    without drag a lap at constant speed is."""
    ring = Track("ring", circle(50.0, 40), closed=True)
    res = solve(build_problem(car(alpha=0.0), ring, SpeedOptions(accel_limited=True, drag_coeff_kg_per_m=0.4)), "dp", "time")
    assert res.status == "stalled" and "no lap can be sustained" in res.message
    assert solve(build_problem(car(alpha=0.0), ring, SpeedOptions(accel_limited=True)), "dp", "time").status == "solved"


def test_infeasible_is_reserved_for_a_fixed_start(assets):
    free = build_problem(assets.configurations()[0], assets.tracks[0])
    fixed = build_problem(assets.configurations()[0], assets.tracks[0], SpeedOptions(start="exactly", initial_speed_mps=1.0))
    assert classify(free, "infeasible") == "failed" and classify(fixed, "infeasible") == "infeasible"


def test_simulation_from_nan_is_an_error_not_a_run(assets):
    p = build_problem(assets.configurations()[0], assets.tracks[0])
    with pytest.raises(ModelError):
        simulate(p, float("nan"))
