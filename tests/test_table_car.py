"""A car given as tables (MODEL.md §12) everywhere the seed car is: the project's table-car file
(TOML or JSON, assets/README.md), the built-in study car, `profile`, `safe-speed`, `simulate` and
`certify` with --table-car, and the forward simulation on §12's rows."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from apexdp_opt.assets import load_assets, load_table_car, table_car, write_table_car
from apexdp_opt.cli import main
from apexdp_opt.errors import AssetError
from apexdp_opt.model import track_geometry
from apexdp_opt.tables.car import Table, TableCar
from apexdp_opt.tables.dp import row_excess, solve_tables
from apexdp_opt.tables.simulate import simulate_tables

TOML = """name = "two rows"
mass_kg = 1000.0
drag_coeff_kg_per_m = 0.5
v_max_kmh = 180.0
ggv_exponent = 2.0
ggv = [
  [0.0, 10.0, 12.0],
  [50.0, 9.0, 11.0],
]
ax_machines = [
  [0.0, 6.0],
  [50.0, 3.0],
]
"""


def test_a_table_car_file_reads_back_to_the_bit_in_toml_and_json(tmp_path):
    """write_table_car then load_table_car: the same tables, mass, drag, top speed and exponent to the
    bit (the built-in study car); the same keys as JSON give the same car as TOML."""
    car = table_car("study")
    path = tmp_path / "car.toml"
    write_table_car(path, car)
    again = load_table_car(path)
    assert all(np.array_equal(a, b) for a, b in zip(car.arrays(), again.arrays(), strict=True))
    assert (again.name, again.mass_kg, again.drag_kg_per_m, again.v_max_mps, again.exponent) == \
        (car.name, car.mass_kg, car.drag_kg_per_m, car.v_max_mps, car.exponent)
    (tmp_path / "a.toml").write_text(TOML)
    import tomllib

    (tmp_path / "a.json").write_text(json.dumps(tomllib.loads(TOML), indent=1))
    a, b = load_table_car(tmp_path / "a.toml"), load_table_car(tmp_path / "a.json")
    assert all(np.array_equal(x, y) for x, y in zip(a.arrays(), b.arrays(), strict=True))
    assert a.v_max_mps == 50.0 and a.exponent == 2.0 and a.machines is not None


@pytest.mark.parametrize("edit, line, field, what", [
    (("[50.0, 9.0, 11.0],", "[50.0, 9.0],"), 8, "ggv", "expected a list of 3 or 4 numbers"),
    (("[50.0, 9.0, 11.0],", "[50.0, -9.0, 11.0],"), 8, "ax_max_mps2", "cannot be negative"),
    (("[50.0, 9.0, 11.0],", "[0.0, 9.0, 11.0],"), 8, "v_mps", "repeats the row before"),
    (("[50.0, 3.0],", "[50.0, 25.0],"), 12, "ax_max_machines_mps2", "physical guard 20"),
    (("v_max_kmh = 180.0", "v_max_kmh = 200.0"), 8, "v_mps", "below v_max"),
    (("ggv_exponent = 2.0", "ggv_exponent = 2.5"), 5, "ggv_exponent", "must lie in [1, 2]"),
    (("mass_kg = 1000.0", "mass_kg = \"heavy\""), 2, "mass_kg", "expected a finite number"),
    (("mass_kg = 1000.0", "mass = 1000.0"), 2, "mass", "unknown key"),
])
def test_a_bad_table_car_file_is_one_error_naming_file_line_and_field(tmp_path, capsys, edit, line, field, what):
    path = tmp_path / "car.toml"
    path.write_text(TOML.replace(*edit))
    with pytest.raises(AssetError) as err:
        load_table_car(path)
    message = str(err.value)
    assert message.startswith(f"{path}:{line} ({field})") and what in message, message
    assert main(["profile", "--table-car", str(path), "--track", "Cherry"]) == 2
    out = capsys.readouterr()
    assert out.out == "" and len(out.err.strip().splitlines()) == 1 and f"{path}:{line}" in out.err


def _case(name: str):
    track = load_assets().track(name)
    d, kappa = track_geometry(track, track.closed)
    return track, kappa, d, np.full(len(kappa), track.surface_grip)


def test_the_simulation_from_dp0_drives_the_dps_profile_and_a_faster_start_fails():
    """An independent route (the simulation's steps in Python with np.interp and a bisected braking
    row, against the compiled passes): from the table DP's dp[0] the simulated speeds are the DP's
    profile to 1e-11 and its time the DP's lap; every §12 row holds along the run; 1 km/h faster the
    car leaves a lateral limit. Cherry Blossom's surface grip 0.6 enters both as the friction factor."""
    car = table_car("study")
    for name in ("Highway", "Cherry"):
        track, kappa, d, mu = _case(name)
        dp = solve_tables(car, kappa, d, False, mu)
        run = simulate_tables(car, track.racing_line_m, kappa, d, False, float(dp.speed_mps[0]), mu)
        speed = np.array([f.speed_mps for f in run.frames])
        assert run.success and np.max(np.abs(speed - dp.speed_mps) / dp.speed_mps) < 1e-11
        assert run.total_time_s == pytest.approx(dp.lap_time_s, rel=1e-12)
        assert row_excess(speed ** 2, np.abs(kappa), d, mu, False, car.mass_kg, car.drag_kg_per_m, car.v_max_mps,
                          car.exponent, *car.arrays()) < 1e-10  # the run within 1e-11 of the DP: its rows to 1e-10
        faster = simulate_tables(car, track.racing_line_m, kappa, d, False, float(dp.speed_mps[0]) + 1 / 3.6, mu)
        assert faster.state == "failed" and "above the local limit" in faster.message
        braking = [f for f in faster.frames if f.state == "Braking"]
        assert braking and all(f.accel_mps2 < 0 for f in braking)


def test_a_table_car_that_cannot_pull_away_stalls():
    flat = Table("t", np.array([0.0, 60.0]), {"ax_max_mps2": np.array([0.0, 5.0]), "ay_max_mps2": np.array([9.0, 9.0])},
                 [1, 2])
    track, kappa, d, mu = _case("Highway")
    run = simulate_tables(TableCar("no launch", 1000.0, 0.0, 60.0, 1.0, flat), track.racing_line_m, kappa, d, False,
                          0.0, mu)
    assert run.state == "stalled" and math.isinf(run.total_time_s) and "0 m/s is 0 m/s²" in run.message


def test_profile_safe_speed_simulate_and_certify_take_the_table_car(tmp_path, capsys):
    """--table-car on the commands of the seed car: profile (dp and ipopt) is the table DP's lap
    with the track's surface grip; safe-speed its dp[0]; simulate from it completes; certify writes
    the bracket that `apexdp verify` re-checks. A seed-car flag beside it is one line, exit 2."""
    car = table_car("study")
    track, kappa, d, mu = _case("Cherry")
    dp = solve_tables(car, kappa, d, False, mu)
    base = ["--table-car", "study", "--track", "Cherry", "--json"]
    assert main(["profile", *base]) == 0
    rec = json.loads(capsys.readouterr().out)
    assert rec["lap_time_s"] == dp.lap_time_s and rec["surface_grip"] == 0.6
    assert rec["lap_time_s"] > solve_tables(car, kappa, d, False).lap_time_s  # grip 0.6 is slower than 1
    assert main(["profile", *base, "--method", "ipopt"]) == 0
    nlp = json.loads(capsys.readouterr().out)
    assert nlp["status"] == "solved" and nlp["lap_time_s"] == pytest.approx(dp.lap_time_s, rel=1e-5)
    assert main(["safe-speed", *base]) == 0
    assert json.loads(capsys.readouterr().out)["dp0_mps"] == dp.speed_mps[0]
    assert main(["simulate", *base, "--speed-kmh", str(dp.speed_mps[0] * 3.6 * (1 - 1e-9))]) == 0
    assert json.loads(capsys.readouterr().out)["state"] == "completed"
    out = tmp_path / "bracket.json"
    assert main(["certify", *base, "--out", str(out)]) == 0
    b = json.loads(capsys.readouterr().out)["bracket"]
    assert b["verified"] and b["lap_time_lower_s"] <= dp.lap_time_s <= b["lap_time_upper_s"] * (1 + 1e-12)
    assert main(["verify", str(out)]) == 0
    capsys.readouterr()
    for flag in (["--car", "Porsche"], ["--power-kw", "300", "--accel-limited"], ["--drag-coeff", "0.3"]):
        assert main(["profile", *base, *flag]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "describe the seed car" in err[0]
    assert main(["certify", *base, "--kind", "max", "--out", str(tmp_path / "x.json")]) == 2
    assert "P_max is not built" in capsys.readouterr().err and not (tmp_path / "x.json").exists()


def test_the_built_in_study_car_is_the_car_its_header_states():
    """assets/table-cars/study-car.toml against its header's formulas, recomputed here: rows 1 m/s
    apart to 90 m/s, ay 15 - v/20, ax 12.5 - v/30, machines min(8, 350 kW / (1160 max(v, 1))) with four
    15 % dips 1.5 m/s wide at 22, 35, 48, 61 m/s; 1160 kg, 0.854 kg/m, p = 1.5."""
    car = table_car("study")
    v = np.arange(0.0, 91.0)
    dips = 1 - 0.15 * sum(np.maximum(0.0, 1 - np.abs(v - c) / 1.5) for c in (22.0, 35.0, 48.0, 61.0))
    tv, ax, axb, ay, mv, ma = car.arrays()
    assert np.array_equal(tv, v) and np.array_equal(mv, v) and np.array_equal(ax, axb)
    assert np.allclose(ax, 12.5 - v / 30, rtol=1e-15, atol=0) and np.allclose(ay, 15 - v / 20, rtol=1e-15, atol=0)
    assert np.allclose(ma, np.minimum(8.0, 350e3 / (1160 * np.maximum(v, 1.0))) * dips, rtol=1e-14, atol=0)
    assert (car.mass_kg, car.drag_kg_per_m, car.v_max_mps, car.exponent) == (1160.0, 0.854, 90.0, 1.5)


def test_the_braking_only_pass_is_the_greatest_profile_braking_alone_allows():
    """braking_speeds (the simulation's target): every braking row holds, and at every point either
    the lateral limit or its braking row is tight (nothing above it could brake in time); above the
    lap's profile wherever the car is still accelerating."""
    from apexdp_opt.tables.dp import braking_speeds, limits, room, tyre_acceleration

    car = table_car("study")
    track, kappa, d, mu = _case("Cherry")
    k = np.abs(kappa)
    tv, _, axb, ay = car.arrays()[:4]
    b = braking_speeds(car, kappa, d, False, mu) ** 2
    big_l = limits(k, mu, car.v_max_mps, tv, ay)
    for i in range(len(d)):
        j = i + 1
        a = tyre_acceleration(b[i], b[j], d[i], car.mass_kg, car.drag_kg_per_m)
        brake = room(k[j], mu[j], b[j], car.exponent, np.interp(np.sqrt(b[j]), tv, axb), np.interp(np.sqrt(b[j]), tv, ay))
        scale = (b[i] + b[j]) / (2 * d[i])
        assert -a <= brake + 1e-12 * scale
        assert b[i] == big_l[i] or abs(a + brake) <= 1e-9 * scale, i
    lap = solve_tables(car, kappa, d, False, mu).speed_mps ** 2
    assert np.all(b >= lap) and np.any(b > lap * (1 + 1e-6))


def test_a_table_case_that_ipopt_undercuts_or_the_checker_rejects_is_named(monkeypatch):
    """compare.py's table case: an IPOPT lap below the proven lower bound (beyond tol_ipopt) and a
    bracket the checker rejects are each not within tolerance, with the reason."""
    from apexdp_opt.tables import crossval
    from apexdp_opt.tables.nlp import solve_tables_nlp

    track = load_assets().track("Cherry")
    real = solve_tables_nlp

    def too_fast(*args, **kwargs):
        got = real(*args, **kwargs)
        return type(got)(got.status, got.ipopt_status, got.speed_mps * 1.01, got.lap_time_s / 1.01, got.row_excess,
                         got.iterations)

    monkeypatch.setattr(crossval, "solve_tables_nlp", too_fast)
    res = crossval.run_table_case(crossval.TableCaseSpec(table_car("study"), track))["results"]
    assert not res["tables/ipopt"]["within_tol"] and "below the proven lower bound" in res["tables/ipopt"]["reason"]
    assert res["tables/bracket"]["within_tol"]
    monkeypatch.setattr(crossval, "solve_tables_nlp", real)
    monkeypatch.setattr(crossval.relax, "verify", lambda doc, where: crossval.relax.BracketVerdict(False, "tampered"))
    res = crossval.run_table_case(crossval.TableCaseSpec(table_car("study"), track))["results"]
    assert not res["tables/bracket"]["within_tol"] and res["tables/bracket"]["reason"] == "tampered"
    assert not res["tables/dp"]["within_tol"]
