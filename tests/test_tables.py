"""Cars as tables (MODEL.md §12; apexdp_opt/tables): the table files refused row by row, the rows
against hand values, and the DP with §7's own car as a table converging to §7's DP lap at the
interpolation's own order."""
from __future__ import annotations

import math

import numpy as np
import pytest

from apexdp_opt import SpeedOptions, Track, build_problem, solve
from apexdp_opt.errors import AssetError, ModelError
from apexdp_opt.model import G_MPS2, resampled
from apexdp_opt.references import stadium_points
from apexdp_opt.tables.car import Table, TableCar, read_ggv, read_machines
from apexdp_opt.tables.dp import room, solve_tables
from conftest import car

CAR = car(mass=1500.0, grip=1.2, beta=13.0, alpha=8.0, downforce=1.0)


def _table(v, **columns) -> Table:
    return Table("test", np.asarray(v, float), {k: np.asarray(c, float) for k, c in columns.items()},
                 list(range(1, len(v) + 1)))


def _flat(ax: float = 10.0, ay: float = 12.0, v_max: float = 60.0, p: float = 2.0, machines: Table | None = None,
          drag: float = 0.0) -> TableCar:
    return TableCar("flat", 1000.0, drag, v_max, p, _table([0.0, v_max], ax_max_mps2=[ax, ax], ay_max_mps2=[ay, ay]),
                    machines)


def test_the_combined_limit_takes_its_exponent():
    """κ b / (μ ay) = 1/2, ax = 10: the diamond (p = 1) leaves 5, the ellipse (p = 2) 10 √(3/4)."""
    assert room(0.01, 1.0, 600.0, 1.0, 10.0, 12.0) == pytest.approx(5.0, rel=1e-15)
    assert room(0.01, 1.0, 600.0, 2.0, 10.0, 12.0) == pytest.approx(10.0 * math.sqrt(0.75), rel=1e-15)
    assert room(0.01, 1.0, 1200.0, 2.0, 10.0, 12.0) == 0.0  # on the lateral limit: no room


def _line(points: np.ndarray, closed: bool):
    p = build_problem(CAR, Track("t", points, closed=closed), SpeedOptions(accel_limited=True))
    return p.curvature_per_m, p.segment_length_m


def test_section_7s_car_as_its_own_table_converges_to_section_7s_lap_at_second_order():
    """§7's car (combined grip, drag 0.4, no power) as a table: ax = α s(v), braking β s(v),
    ay = μ g s(v), s = 1 + C v² / (m g), p = 2: the §12 rows are then §7's but for the table's
    linear interpolation of s, which overestimates it by at most w Δv² / 4 (w = C / (m g)); the lap
    is within that share of §7's DP lap, faster (the chords lie above s), the error falling 4-fold
    when Δv halves (Monza's spline at 20 000 points, measured: -1.18e-5, -3.02e-6 at 1 and 0.5 m/s)."""
    from conftest import SHARED

    from apexdp_opt.assets import load_tumftm

    options = SpeedOptions(accel_limited=True, combined_grip=True, drag_coeff_kg_per_m=0.4)
    track = load_tumftm(SHARED / "racetracks", "Monza")
    p = build_problem(CAR, resampled(track, 20_000), options)
    ref = solve(p, "dp", "time").lap_time_s
    m, mu, c = CAR.mass_kg, CAR.tire_grip_total * track.surface_grip, CAR.downforce_coeff_kg_per_m
    w, cap = c / (m * G_MPS2), options.speed_cap_mps
    errors = []
    for dv in (1.0, 0.5):
        v = np.arange(0.0, cap + dv, dv)
        s = 1 + w * v * v
        ggv = _table(v, ax_max_mps2=CAR.accel_mps2 * s, ay_max_mps2=mu * G_MPS2 * s,
                     ax_brake_max_mps2=CAR.braking_decel_mps2 * s)
        res = solve_tables(TableCar("§7", m, 0.4, cap, 2.0, ggv), p.curvature_per_m, p.segment_length_m, True)
        lap, excess = res.lap_time_s, res.row_excess
        assert excess <= 1e-14  # the DP's profile meets every row
        errors.append((lap - ref) / ref)
        assert -w * dv * dv / 4 <= errors[-1] < 0
    assert 3.5 < errors[0] / errors[1] < 4.5


def test_a_friction_factor_scales_both_tyre_limits():
    """μ_i = 0.6 everywhere is the car whose ax and ay are 0.6 times as large (and no machine limit),
    to rounding amplified on the arcs: at b = L the room (1 - r²)^(1/2) of r = κ b / (μ ay) = 1 ± ulp
    is 0 or ~2e-8 of ax (measured 1.5e-9 of the lap between the two)."""
    kappa, d = _line(stadium_points(200.0, 60.0, 2.0), True)
    slow = solve_tables(_flat(), kappa, d, True, friction=np.full(len(kappa), 0.6)).lap_time_s
    scaled = solve_tables(_flat(ax=6.0, ay=7.2), kappa, d, True).lap_time_s
    full = solve_tables(_flat(), kappa, d, True).lap_time_s
    assert slow == pytest.approx(scaled, rel=1e-8) and slow > full * 1.1


def test_the_machine_limit_bounds_driving_only():
    """A powertrain of 1 m/s²: the lap is slower, and the braking into each arc still uses the
    tyres' 10 m/s² (every braking segment's deceleration, where the tyres bind, above 1)."""
    kappa, d = _line(stadium_points(300.0, 40.0, 1.0), True)
    weak = _table([0.0, 60.0], ax_max_machines_mps2=[1.0, 1.0])
    res = solve_tables(_flat(machines=weak), kappa, d, True)
    speed, lap, excess = res.speed_mps, res.lap_time_s, res.row_excess
    free = solve_tables(_flat(), kappa, d, True).lap_time_s
    assert lap > free and excess <= 1e-14
    b = speed ** 2
    acc = (np.roll(b, -1) - b) / (2 * d)
    assert acc.max() <= 1.0 + 1e-9 and acc.min() < -9.0


@pytest.mark.parametrize("text, line, field, what", [
    ("0, 10, 12\n", 1, None, "at least 2 rows"),
    ("0, 10, 12\n20, 10, 12\n10, 10, 12\n", 3, "v_mps", "is below the row before"),
    ("0, 10, 12\n20, 10, 12\n20, 10, 12\n", 3, "v_mps", "repeats the row before"),
    ("0, 10, 12\n20, -1, 12\n", 2, "ax_max_mps2", "cannot be negative"),
    ("0, 10, 12\n20, 10, 51\n", 2, "ay_max_mps2", "above the physical guard 50"),
    ("0, 10, 12\n20, nan, 12\n", 2, "ax_max_mps2", "finite"),
    ("5, 10, 12\n20, 10, 12\n", 1, "v_mps", "must start at v = 0"),
])
def test_a_bad_ggv_table_is_one_error_naming_file_line_and_field(tmp_path, text, line, field, what):
    path = tmp_path / "ggv.csv"
    path.write_text("# v_mps, ax_max_mps2, ay_max_mps2\n" + text)
    with pytest.raises(AssetError) as err:
        read_ggv(path)
    message = str(err.value)
    assert message.startswith(f"{path}:{line + 1}") and what in message and "\n" not in message
    if field is not None:
        assert f"({field})" in message


def test_tables_that_stop_below_v_max_or_machines_above_their_guard_are_refused(tmp_path):
    ggv, machines = tmp_path / "ggv.csv", tmp_path / "ax_max_machines.csv"
    ggv.write_text("# v_mps, ax_max_mps2, ay_max_mps2\n0, 10, 12\n50, 10, 12\n")
    machines.write_text("# v_mps, ax_max_machines_mps2\n0, 21\n80, 5\n")
    with pytest.raises(AssetError, match=r"ax_max_machines.csv:2 \(ax_max_machines_mps2\).*guard 20"):
        read_machines(machines)
    with pytest.raises(AssetError, match=r"ggv.csv:3 \(v_mps\).*below v_max 70"):
        TableCar.of_files(ggv, None, 1160.0, 0.854, 70.0, 1.0)
    with pytest.raises(ModelError, match="exponent"):
        TableCar.of_files(ggv, None, 1160.0, 0.854, 40.0, 2.5)


def test_the_cli_runs_a_table_car_and_refuses_a_bad_table_in_one_line(tmp_path, capsys):
    """`apexdp tables` on a built-in track: the lap of the table car, its rows met; a friction map
    of 0.8 along the line (s_m, mu) is slower, one per point the same; a table short of v_max, or a
    map that stops before the line's end: exit 2, one line naming file, line and field."""
    import json

    from apexdp_opt.cli import main

    ggv = tmp_path / "ggv.csv"
    ggv.write_text("# v_mps, ax_max_mps2, ay_max_mps2\n0, 12, 14\n40, 10, 13\n90, 8, 12\n")
    base = ["tables", "--track", "Cherry", "--ggv", str(ggv), "--mass-kg", "1200", "--drag-coeff", "0.4",
            "--v-max-kmh", "300", "--json"]
    assert main(base) == 0
    plain = json.loads(capsys.readouterr().out)
    assert plain["row_excess_rel"] <= 1e-14 and plain["lap_time_s"] > 0
    along = tmp_path / "mu_s.csv"
    along.write_text("# s_m, mu\n0, 0.8\n100000, 0.8\n")
    assert main(base + ["--friction-map", str(along)]) == 0
    slow = json.loads(capsys.readouterr().out)
    per_point = tmp_path / "mu.csv"
    per_point.write_text("# mu\n" + "0.8\n" * plain["points"])
    assert main(base + ["--friction-map", str(per_point)]) == 0
    same = json.loads(capsys.readouterr().out)
    assert slow["lap_time_s"] > plain["lap_time_s"] and same["lap_time_s"] == pytest.approx(slow["lap_time_s"], rel=1e-12)
    short = tmp_path / "short.csv"
    short.write_text("# s_m, mu\n0, 0.8\n10, 0.8\n")
    for args, where in ((base[:-3] + ["--v-max-kmh", "400"], f"{ggv}:4 (v_mps)"),
                        (base + ["--friction-map", str(short)], f"{short}:3 (s_m)")):
        assert main(args) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and where in err[0], err


def _as_table(config, options, surface_grip: float, dv: float) -> TableCar:
    """§7's car (combined grip, no power) as a table at Δv: ax = α s, braking β s, ay = μ g s."""
    m, mu, c = config.mass_kg, config.tire_grip_total * surface_grip, config.downforce_coeff_kg_per_m
    cap = options.speed_cap_mps
    v = np.arange(0.0, cap + dv, dv)
    s = 1 + c * v * v / (m * G_MPS2)
    ggv = _table(v, ax_max_mps2=config.accel_mps2 * s, ay_max_mps2=mu * G_MPS2 * s,
                 ax_brake_max_mps2=config.braking_decel_mps2 * s)
    return TableCar(config.label, m, options.drag_coeff_kg_per_m, cap, 2.0, ggv)


def test_section_7s_car_as_its_own_table_on_every_compare_case():
    """Every configuration on every built-in track (the cases of `make compare`), §7's lap model
    without power, free start: the table car's lap within w Δv² / 4 of §7's DP lap (w = C / (m g)
    of that car; Δv = 0.5 m/s), never slower, both up to rounding: the room at b = L is
    √((1 - r)(1 + r)) of r = 1 ± ulp, up to 2e-8 of ax (measured: 4.4e-12 of the lap on Highway Rise
    with the BMW, which has no downforce, so no interpolation error)."""
    from apexdp_opt import load_assets

    assets = load_assets()
    options = SpeedOptions(accel_limited=True, combined_grip=True, drag_coeff_kg_per_m=0.4)
    dv = 0.5
    cases = 0
    for track in assets.tracks:
        for config in assets.configurations():
            p = build_problem(config, track, options)
            ref = solve(p, "dp", "time").lap_time_s
            res = solve_tables(_as_table(config, options, track.surface_grip, dv), p.curvature_per_m,
                               p.segment_length_m, track.closed)
            bound = config.downforce_coeff_kg_per_m / (config.mass_kg * G_MPS2) * dv * dv / 4
            assert res.status == "solved" and res.row_excess <= 1e-14
            assert -bound - 1e-10 <= (res.lap_time_s - ref) / ref <= 1e-10, (track.name, config.label)
            cases += 1
    assert cases == len(assets.tracks) * len(assets.configurations())


def test_an_exact_start_the_table_car_cannot_brake_from_is_infeasible():
    """An open line (a straight into a 40 m arc): from exactly 10 m/s it is solved and starts there;
    from exactly 120 m/s (above what the braking can shed before the arc) infeasible, no lap."""
    kappa, d = _line(stadium_points(300.0, 40.0, 1.0)[:400], False)
    ok = solve_tables(_flat(v_max=150.0), kappa, d, False, start="exactly", initial_speed_mps=10.0)
    assert ok.status == "solved" and ok.speed_mps[0] == pytest.approx(10.0, rel=1e-12)
    bad = solve_tables(_flat(v_max=150.0), kappa, d, False, start="exactly", initial_speed_mps=120.0)
    assert bad.status == "infeasible" and bad.lap_time_s == math.inf and "above the maximum safe speed" in bad.message


def test_ipopt_on_the_same_rows_meets_the_dp_where_it_is_exact_and_beats_it_where_not():
    """The stadium (2 m), drag 0.4. p = 1 with constant tables: every braking step is nondecreasing
    in its known end (2 d κ ax / ay ≤ 1 + δ), so the DP is exact and IPOPT, started from it, ends on
    the same lap (measured 4e-9 apart). p = 2: the room √(1 - r²) falls steeply near L, a braking
    step need not be monotone, and IPOPT finds a faster profile on the same rows (measured 1.0e-4 of
    the lap); with speed-dependent tables and a machine curve as well. Every IPOPT profile meets the
    exact rows to its tolerance (row_excess, tables.dp)."""
    from apexdp_opt.tables.nlp import solve_tables_nlp

    kappa, d = _line(stadium_points(200.0, 60.0, 2.0), True)
    v = np.array([0.0, 20.0, 40.0, 60.0])
    dependent = TableCar("speed-dependent", 1000.0, 0.4, 60.0, 2.0,
                         _table(v, ax_max_mps2=[12, 11, 9, 7], ay_max_mps2=[14, 13.5, 12, 11]),
                         _table([0.0, 30.0, 60.0], ax_max_machines_mps2=[8, 6, 3]))
    for table_car, exact in ((_flat(p=1.0, drag=0.4), True), (_flat(p=2.0, drag=0.4), False), (dependent, False)):
        dp = solve_tables(table_car, kappa, d, True)
        nlp = solve_tables_nlp(table_car, kappa, d, True)
        assert nlp.status == "solved" and nlp.row_excess <= 1e-7, nlp.ipopt_status
        if exact:
            assert nlp.lap_time_s == pytest.approx(dp.lap_time_s, rel=1e-7)
        else:
            assert nlp.lap_time_s < dp.lap_time_s * (1 - 2e-5)


def test_the_dp_profile_meets_every_row_of_random_tables():
    """Property (hypothesis): whatever the tables (3-6 rows, limits 1-30 m/s², any shape in v), the
    exponent and the machine curve, the DP's profile on a closed stadium meets §12's exact rows to
    rounding (row_excess) and its lap is finite: a heuristic's answer, but always a feasible one; and
    the passes run in chunks on threads give the one sequential chain's profile to the bit."""
    from hypothesis import given, settings
    from hypothesis import strategies as st

    kappa, d = _line(stadium_points(150.0, 35.0, 3.0), True)
    limits = st.lists(st.floats(1.0, 30.0), min_size=3, max_size=6)

    @settings(max_examples=40, deadline=None)
    @given(limits, limits, limits, st.floats(1.0, 2.0), st.booleans(), st.floats(0.0, 1.0))
    def check(ax, ay, mach, p, with_machines, drag):
        rows = min(len(ax), len(ay))
        v = np.linspace(0.0, 70.0, rows)
        machines = _table(np.linspace(0.0, 70.0, len(mach)), ax_max_machines_mps2=np.minimum(mach, 20.0))
        table_car = TableCar("random", 1200.0, drag, 70.0, p, _table(v, ax_max_mps2=ax[:rows], ay_max_mps2=ay[:rows]),
                             machines if with_machines else None)
        res = solve_tables(table_car, kappa, d, True)
        assert res.status == "solved" and math.isfinite(res.lap_time_s)
        assert res.row_excess <= 1e-12
        # the passes in chunks on threads are the one chain to the bit, closed and open, capped
        for parts in (2, 3, 7):
            assert np.array_equal(solve_tables(table_car, kappa, d, True, parts=parts).speed_mps, res.speed_mps)
        caps = res.speed_mps ** 2 * (1 - 1e-3 * np.sin(np.arange(len(d))) ** 2)
        for closed, start in ((True, "free"), (False, "free"), (False, "at_most")):
            ends = d if closed else d[:-1]
            one = solve_tables(table_car, kappa, ends, closed, start=start, initial_speed_mps=5.0, caps=caps, parts=1)
            for parts in (2, 5):
                many = solve_tables(table_car, kappa, ends, closed, start=start, initial_speed_mps=5.0, caps=caps,
                                    parts=parts)
                assert np.array_equal(many.speed_mps, one.speed_mps)

    check()


@pytest.mark.parametrize("text, line, field, what", [
    ("# mu\n0.9\n0.9\n", 3, "mu", "one factor per point"),
    ("# s_m, mu\n0, 0.9\n50, 0.9\n40, 0.9\n200, 0.9\n", 4, "s_m", "does not increase"),
    ("# s_m, mu\n5, 0.9\n200, 0.9\n", 2, "s_m", "from s = 0"),
    ("# s_m, mu\n0, 0.9\n200, 0\n", 3, "mu", "must be positive"),
])
def test_a_bad_friction_map_is_one_error_naming_file_line_and_field(tmp_path, text, line, field, what):
    """A map for a line of 5 points and 100 m."""
    from apexdp_opt.tables.car import read_friction

    path = tmp_path / "mu.csv"
    path.write_text(text)
    with pytest.raises(AssetError) as err:
        read_friction(path, np.linspace(0.0, 80.0, 5), 100.0)
    message = str(err.value)
    assert message.startswith(f"{path}:{line} ({field})") and what in message, message
