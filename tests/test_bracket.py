"""The proven bracket of a table car's lap (MODEL.md §12; tables.cuts, tables.relax, tables.bracket):
the interval kernels enclose what they claim (against dense float sampling), the bracket contains
the DP's lap and closes where the DP is exact or IPOPT's repaired profile reaches the relaxation, the
relaxation's bound lies below the DP's lap on random tables, and the checker rejects tampering."""
from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from apexdp_opt import Track
from apexdp_opt.problem import track_geometry
from apexdp_opt.references import stadium_points
from apexdp_opt.tables.bracket import prove_bracket
from apexdp_opt.tables.car import Table, TableCar
from apexdp_opt.tables.cuts import cut_sup, lateral_tops, profile_rows, room_at, room_interval, room_slope_interval
from apexdp_opt.tables.dp import lateral_limit, solve_tables
from apexdp_opt.tables.nlp import solve_tables_nlp
from apexdp_opt.tables.relax import Line, verify


def _table(v, **columns) -> Table:
    return Table("test", np.asarray(v, float), {k: np.asarray(c, float) for k, c in columns.items()},
                 list(range(1, len(v) + 1)))


def _stadium(straight: float = 200.0, radius: float = 60.0, spacing: float = 4.0) -> Line:
    d, kappa = track_geometry(Track("stadium", stadium_points(straight, radius, spacing), closed=True), True)
    return Line(np.abs(kappa), d, np.ones(len(kappa)), True)


FLAT = _table([0.0, 80.0], ax_max_mps2=[8.0, 8.0], ay_max_mps2=[12.0, 12.0])
FALLING = _table([0.0, 30.0, 50.0, 70.0], ax_max_mps2=[12.0, 11.0, 10.0, 9.0], ay_max_mps2=[14.0, 13.0, 11.0, 9.0])
GEARS = _table([0.0, 10.0, 20.0, 25.0, 35.0, 40.0, 55.0, 70.0],
               ax_max_machines_mps2=[9.0, 8.0, 5.0, 7.0, 4.5, 5.5, 3.5, 2.5])


def _arrays(car: TableCar):
    tv, ax, axb, ay, _, _ = car.arrays()
    return tv, ax, ay


@settings(max_examples=60, deadline=None)
@given(st.floats(0.0, 0.05), st.floats(1.0, 2.0), st.floats(0.0, 4900.0), st.floats(0.0, 400.0),
       st.sampled_from([FLAT, FALLING]))
@example(0.046875, 1.0, 1.0, 256.0, FLAT)  # the lateral limit inside the piece: slope 0 past it (found by hypothesis)
@example(0.0, 1.0, 4501.0, 400.0, FALLING)  # past the table's last speed: constant there (found by hypothesis)
def test_the_room_and_its_slope_are_enclosed_on_an_interval(kappa, p, b0, width, table):
    """Dense float samples of A(b) lie inside room_interval's enclosure (to float noise), and the
    finite differences of A inside room_slope_interval's."""
    car = TableCar("t", 1000.0, 0.0, 70.0, p, table)
    tv, ax, ay = _arrays(car)
    b1 = b0 + width
    lo, hi = room_interval(kappa, 1.0, p, b0, b1, tv, ax, ay)
    bs = np.linspace(b0, b1, 101)
    vals = np.array([room_at(kappa, 1.0, p, tv, ax, ay, b) for b in bs])
    assert np.all(vals <= hi * (1 + 1e-13) + 1e-300) and np.all(vals >= lo * (1 - 1e-13))
    s0, s1 = room_slope_interval(kappa, 1.0, p, b0, b1, tv, ax, ay)
    if math.isfinite(s0) and math.isfinite(s1) and width > 1e-3:
        diffs = np.diff(vals) / np.diff(bs)
        tol = 1e-7 * (1 + abs(s0) + abs(s1))
        assert np.all(diffs <= s1 + tol) and np.all(diffs >= s0 - tol)


@settings(max_examples=40, deadline=None)
@given(st.floats(0.001, 0.05), st.floats(1.0, 2.0), st.floats(-0.05, 0.05), st.sampled_from([FLAT, FALLING]))
def test_a_cut_intercept_is_above_every_sample_and_tight(kappa, p, slope, table):
    """cut_sup's bound lies above max(A(b) - σ b) over 20 001 samples of [0, L] and within the asked
    tolerance (plus the sampling's own error) of it; the checker's run (the bound as its level, no
    tolerance) accepts it."""
    car = TableCar("t", 1000.0, 0.0, 70.0, p, table)
    tv, ax, ay = _arrays(car)
    top = lateral_limit(kappa, 1.0, 70.0, tv, ay)
    bs = np.linspace(0.0, top, 20_001)
    sampled = max(room_at(kappa, 1.0, p, tv, ax, ay, b) - slope * b for b in bs)
    c = cut_sup(kappa, 1.0, p, tv, ax, ay, slope, top, -math.inf, 1e-9)
    assert c >= sampled
    assert c - sampled < 1e-3  # the samples' spacing leaves at most this below the true maximum here
    assert cut_sup(kappa, 1.0, p, tv, ax, ay, slope, top, c, 0.0) <= c


def test_the_lateral_tops_lie_above_the_dps_limits_and_below_a_hair_more():
    line = _stadium()
    car = TableCar("t", 1000.0, 0.0, 70.0, 2.0, FALLING)
    tv, _, ay = _arrays(car)
    tops = lateral_tops(line.curvature_per_m, line.friction, 70.0, tv, ay)
    limits = np.array([lateral_limit(k, 1.0, 70.0, tv, ay) for k in line.curvature_per_m])
    assert np.all(tops >= limits) and np.all(tops <= limits * (1 + 1e-11) + 1e-9)
    assert np.any(limits < 70.0 ** 2)  # the arcs are lateral-limited: the proven branch was taken


def test_a_profile_is_proven_on_the_exact_rows_only_when_it_meets_them():
    """The DP's profile of the car shrunk by 1e-9 is proven; raised by 1e-6 at one point it fails the
    row that point breaks: the lateral row on an arc, the braking row inside a braking zone, the
    driving (or machine) row of the segment before it where the car accelerates."""
    line = _stadium()
    car = TableCar("t", 1160.0, 0.854, 70.0, 1.5, FALLING, GEARS)
    tv, ax, axb, ay, mv, ma = car.arrays()
    b = solve_tables(car.scaled(1 - 1e-9), line.curvature_per_m, line.segment_length_m, True).speed_mps ** 2
    args = (line.curvature_per_m, line.segment_length_m, line.friction, True, car.mass_kg, car.drag_kg_per_m, 70.0,
            1.5, tv, ax, axb, ay, mv, ma, math.inf)
    row, at, total = profile_rows(b, *args)
    assert row == -1 and total >= float(np.sum(2 * line.segment_length_m / (np.sqrt(b) + np.sqrt(np.roll(b, -1)))))
    arc = int(np.argmax(line.curvature_per_m))
    limit = lateral_limit(line.curvature_per_m[arc], 1.0, 70.0, tv, ay)
    raised = b.copy()
    raised[arc] = limit * (1 + 1e-6)
    assert profile_rows(raised, *args)[:2] == (0, arc)
    # inside a braking zone (b falls over both segments): raising b there breaks that braking row alone
    falls = np.flatnonzero((np.diff(b, append=b[0]) < 0) & (np.diff(b, prepend=b[-1]) < 0))
    inside = int(falls[len(falls) // 2])
    raised = b.copy()
    raised[inside] *= 1 + 1e-6
    assert profile_rows(raised, *args)[:2] == (1, inside)
    # on the straight's accelerating part: the driving or the machine row of the segment before
    rises = np.flatnonzero((np.diff(b, append=b[0]) > 0) & (np.diff(b, prepend=b[-1]) > 0))
    inside = int(rises[len(rises) // 2])
    raised = b.copy()
    raised[inside] *= 1 + 1e-6
    row, at, _ = profile_rows(raised, *args)
    assert row in (2, 3) and at == inside - 1


def test_the_bracket_closes_where_the_dp_is_exact():
    """p = 1, constant g-g-v and a machine table falling linearly (concave, so its hull is itself):
    every step is nondecreasing in its known end, the DP is optimal, and the relaxation with its
    cuts reaches it: the proven bracket is 1e-8 wide around the DP's lap (two methods that share
    no code but the rows' statement). Dropping the machine cuts leaves it percent-wide."""
    line = _stadium()
    machines = _table([0.0, 70.0], ax_max_machines_mps2=[7.0, 3.0])
    car = TableCar("t", 1160.0, 0.854, 70.0, 1.0, FLAT, machines)
    br = prove_bracket(car, line)
    assert br.lower_s <= br.dp_lap_s <= br.upper_s
    assert br.width_rel < 1e-8
    assert verify(br.document).ok


def test_the_bracket_closes_on_a_concave_room_with_ipopts_repaired_profile():
    """p = 2, constant tables: the room is concave in b, so the relaxation is exact once cut finely;
    the DP is not optimal (its driving step falls in b_i near the lateral limit) and lies 7e-5 above
    the relaxation's bound; IPOPT's profile, repaired under the DP's passes, closes the bracket to
    1e-8: the DP's proven gap is then its measured gap."""
    line = _stadium(spacing=2.0)
    car = TableCar("t", 1500.0, 0.4, 80.0, 2.0, FLAT)
    nlp = solve_tables_nlp(car, line.curvature_per_m, line.segment_length_m, True)
    br = prove_bracket(car, line, others={"ipopt": nlp.speed_mps})
    assert br.upper_source == "ipopt (repaired)"
    assert br.width_rel < 1e-8
    assert 1e-5 < br.dp_gap[0] <= br.dp_gap[1] < 1e-4
    assert verify(br.document).ok


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.floats(4.0, 14.0), st.floats(6.0, 16.0)), min_size=2, max_size=5),
       st.lists(st.floats(2.0, 10.0), min_size=2, max_size=5), st.floats(1.0, 2.0), st.floats(0.0, 1.0),
       st.floats(30.0, 120.0), st.floats(20.0, 80.0))
def test_the_relaxations_bound_lies_below_the_dps_lap_on_random_tables(ggv, machine, p, drag, straight, radius):
    """Random g-g-v and machine tables, exponent and drag, on a random stadium: the proven lower
    bound is below the DP's lap, the proven upper bound above the relaxation's, and the file verifies."""
    v = np.linspace(0.0, 70.0, len(ggv))
    table = _table(v, ax_max_mps2=[g[0] for g in ggv], ay_max_mps2=[g[1] for g in ggv])
    mach = _table(np.linspace(0.0, 70.0, len(machine)), ax_max_machines_mps2=machine)
    car = TableCar("random", 1200.0, drag, 70.0, p, table, mach)
    br = prove_bracket(car, _stadium(straight, radius, 8.0), max_rounds=4)
    assert br.lower_s <= br.dp_lap_s * (1 + 1e-12)
    assert br.lower_s <= br.upper_s <= br.dp_lap_s * (1 + 1e-6)
    assert verify(br.document).ok


@pytest.fixture(scope="module")
def proven():
    car = TableCar("t", 1160.0, 0.854, 70.0, 1.5, FALLING, GEARS)
    br = prove_bracket(car, _stadium(spacing=8.0), max_rounds=3)
    assert verify(br.document).ok
    return br.document


def _tamper(doc, key, change):
    bad = copy.deepcopy(doc)
    node = bad
    *parents, last = key.split(".")
    for part in parents:
        node = node[part]
    node[last] = change(node[last])
    return verify(bad)


@pytest.mark.parametrize("key, change, says", [
    ("inputs.car.ggv.ay_max_mps2", lambda ay: [a * 1.01 for a in ay], "is not proven"),
    ("inputs.car.ggv.ax_max_mps2", lambda ax: [a * 0.99 for a in ax], "profile fails"),
    ("inputs.car.machines.ax_max_machines_mps2", lambda m: [a * 1.01 for a in m], "machine cut"),
    ("cuts.intercept", lambda c: [c[0] - 1e-3, *c[1:]], "cut 0"),
    ("lap_time_lower_s", lambda t: t * (1 + 1e-6), "lower bound"),
    ("lap_time_upper_s", lambda t: t * (1 - 1e-6), "upper bound"),
    ("dp_gap_upper", lambda g: g * 0.5, "gap"),
    ("dp_gap_lower", lambda g: abs(g) * 2 + 1e-6, "at least"),
    ("width_rel", lambda w: w * 0.5, "width"),
    ("dual", lambda y: y[:-1], "entries"),
    ("feasible_b", lambda b: [b[0] * 1.001, *b[1:]], "profile fails"),
    ("inputs.car.ggv.v_mps", lambda v: [v[0], v[0], *v[2:]], "repeats"),
    ("inputs.line.friction", lambda mu: [1.01, *mu[1:]], "not proven"),
])
def test_the_checker_rejects_a_tampered_certificate(proven, key, change, says):
    verdict = _tamper(proven, key, change)
    assert not verdict.ok and says in verdict.message, verdict.message


def test_a_negative_dual_entry_on_a_nonnegative_row_is_rejected(proven):
    bad = copy.deepcopy(proven)
    bad["dual"][0] = -1.0
    verdict = verify(bad)
    assert not verdict.ok and "not in K*" in verdict.message


def test_the_cli_writes_a_bracket_that_verify_rechecks_and_a_tampered_one_it_rejects(tmp_path, capsys):
    """`apexdp tables --bracket FILE` on a built-in track: the DP's lap inside the proven bracket, the
    file re-checked by `apexdp verify` (exit 0); its lower bound raised: REJECTED, exit 1; a bracket
    with an exact start: exit 2, one line."""
    import json

    from apexdp_opt.cli import main

    ggv = tmp_path / "ggv.csv"
    ggv.write_text("# v_mps, ax_max_mps2, ay_max_mps2\n0, 12, 14\n40, 10, 13\n90, 8, 10\n")
    machines = tmp_path / "machines.csv"
    machines.write_text("# v_mps, ax_max_machines_mps2\n0, 9\n20, 6\n25, 7\n90, 3\n")
    out = tmp_path / "bracket.json"
    base = ["tables", "--track", "Cherry", "--ggv", str(ggv), "--ax-machines", str(machines), "--mass-kg", "1200",
            "--drag-coeff", "0.4", "--v-max-kmh", "300", "--ggv-exponent", "2"]
    assert main(base + ["--bracket", str(out), "--json"]) == 0
    rec = json.loads(capsys.readouterr().out)["bracket"]
    assert rec["verified"] and rec["lap_time_lower_s"] <= rec["dp_lap_time_s"] <= rec["lap_time_upper_s"] * (1 + 1e-8)
    assert main(["verify", str(out)]) == 0
    assert "verified" in capsys.readouterr().out
    doc = json.loads(out.read_text())
    doc["lap_time_lower_s"] *= 1 + 1e-6
    out.write_text(json.dumps(doc))
    assert main(["verify", str(out)]) == 1
    assert "REJECTED" in capsys.readouterr().out
    assert main(base + ["--bracket", str(tmp_path / "b2.json"), "--initial-speed-kmh", "50"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--bracket" in err[0] and not (tmp_path / "b2.json").exists()


def test_ipopt_on_b_spline_tables_gives_a_candidate_the_repair_makes_feasible():
    """IPOPT with the tables as C² B-splines through the same rows (a different problem between the
    rows: its profile exceeds the exact rows somewhat) converges on a kinked machine table; repaired,
    its profile is proven on the exact rows and the bracket verifies with it as a candidate."""
    line = _stadium(spacing=8.0)
    car = TableCar("t", 1160.0, 0.854, 70.0, 1.5, FALLING, GEARS)
    nlp = solve_tables_nlp(car, line.curvature_per_m, line.segment_length_m, True, interpolation="bspline")
    assert nlp.status == "solved" and nlp.row_excess > 0
    br = prove_bracket(car, line, others={"ipopt": nlp.speed_mps}, max_rounds=3)
    assert br.lower_s <= br.upper_s <= br.dp_lap_s * (1 + 1e-6)
    assert verify(br.document).ok


def test_the_brackets_study_writes_its_tables_and_one_verified_record_and_resumes(tmp_path, shared):
    """experiments/brackets.py on one circuit at 25 m: the record verified, the bracket below the
    DP's lap; its tables written in TUMFTM's format read back as the study's car; resume recomputes
    nothing."""
    import json
    import sys

    from conftest import REPO

    sys.path.insert(0, str(REPO / "experiments"))
    import brackets

    from apexdp_opt.tables.car import read_ggv, read_machines

    out = tmp_path / "run"
    argv = ["--racetracks", str(shared / "racetracks"), "--track", "Norisring", "--spacing-m", "25", "--out", str(out),
            "--jobs", "1", "--quiet"]
    assert brackets.main(argv) == 0
    doc = json.loads((out / "brackets.json").read_text())
    (row,) = doc["rows"]
    # at 25 m the DP is far from optimal (its explicit steps over long segments): IPOPT's repaired
    # profile gave the upper side 3.4 % below the DP's lap (measured)
    assert doc["verified"] == 1 and row["lower_s"] <= row["upper_s"] <= row["dp_s"] * (1 + 1e-6)
    car = brackets.study_car()
    assert np.array_equal(read_ggv(out / "ggv.csv").columns["ay_max_mps2"], car.ggv.columns["ay_max_mps2"])
    assert car.machines is not None
    assert np.array_equal(read_machines(out / "ax_max_machines.csv").columns["ax_max_machines_mps2"],
                          car.machines.columns["ax_max_machines_mps2"])
    before = (out / "cases.jsonl").read_text()
    assert brackets.main(["--resume", str(out), "--quiet"]) == 0
    assert (out / "cases.jsonl").read_text() == before


def test_section_7s_car_as_its_own_table_gets_a_bracket_of_1e_7():
    """§7's diagram is homothetic in a concave scale (ax = α s, braking β s, ay = μ g s, s = 1 + C v²/(m g);
    here tabulated every 0.5 m/s, p = 2, drag 0.4): the relaxation is nearly exact (the table's
    linear interpolation in v of s is all that is not concave), and with IPOPT's repaired profile
    the bracket is 1.4e-7 wide (measured), proving the DP 1.07e-4 slow on this stadium."""
    from apexdp_opt.model import G_MPS2

    m, mu, c, alpha, beta = 1500.0, 1.2, 1.0, 8.0, 12.0
    v = np.arange(0.0, 90.5, 0.5)
    s = 1 + c * v * v / (m * G_MPS2)
    car = TableCar("§7 as a table", m, 0.4, 90.0, 2.0,
                   _table(v, ax_max_mps2=alpha * s, ay_max_mps2=mu * G_MPS2 * s, ax_brake_max_mps2=beta * s))
    line = _stadium(spacing=2.0)
    nlp = solve_tables_nlp(car, line.curvature_per_m, line.segment_length_m, True)
    br = prove_bracket(car, line, others={"ipopt": nlp.speed_mps})
    assert br.width_rel < 1e-6 and 1e-4 < br.dp_gap[0] <= br.dp_gap[1] < 1.1e-4
    assert verify(br.document).ok


def test_an_open_line_with_a_start_bound_gets_a_bracket_that_keeps_the_start():
    """An open line (half the stadium) from at most 20 m/s: the bracket holds the start in both
    sides (the feasible profile starts at or below 20 m/s; without the start row the lower bound
    would be the free start's, lower), and the checker verifies it."""
    pts = stadium_points(200.0, 60.0, 4.0)
    half = pts[: len(pts) // 2]
    d, kappa = track_geometry(Track("half", half, closed=False), False)
    car = TableCar("t", 1160.0, 0.854, 70.0, 1.5, FALLING, GEARS)
    free = prove_bracket(car, Line(np.abs(kappa), d, np.ones(len(kappa)), False), max_rounds=4)
    held = prove_bracket(car, Line(np.abs(kappa), d, np.ones(len(kappa)), False, "at_most", 20.0), max_rounds=4)
    assert held.document["feasible_b"][0] <= 400.0 * (1 + 1e-15)
    assert held.lower_s > free.upper_s  # a slow start costs more than the free bracket's width
    assert verify(held.document).ok and verify(free.document).ok


def test_a_table_too_short_for_a_b_spline_stays_linear_in_the_nlp():
    """CasADi's cubic B-spline needs 8 rows: a 2-row table stays linear (and IPOPT solves; on the
    stadium with p = 1 and constant tables the DP is exact, so both laps agree)."""
    line = _stadium(spacing=8.0)
    car = TableCar("t", 1160.0, 0.854, 70.0, 1.0, FLAT)
    nlp = solve_tables_nlp(car, line.curvature_per_m, line.segment_length_m, True, interpolation="bspline")
    dp = solve_tables(car, line.curvature_per_m, line.segment_length_m, True)
    assert nlp.status == "solved" and nlp.lap_time_s == pytest.approx(dp.lap_time_s, rel=1e-7)


def test_the_gap_study_takes_a_table_car(shared, tmp_path):
    """experiments/gap.py --table-car: each case the bracket of the built-in table car, verified, the
    DP's lap (recomputed here) inside [lower, the DP's proven gap's upper end]."""
    import json
    import sys

    from conftest import REPO

    from apexdp_opt.assets import load_tumftm, table_car
    from apexdp_opt.model import track_geometry
    from apexdp_opt.tables.dp import solve_tables

    sys.path.insert(0, str(REPO / "experiments"))
    import gap

    assert gap.main(["--racetracks", str(shared / "racetracks"), "--track", "Norisring", "--factors", "1",
                     "--table-car", "study", "--quiet", "--out", str(tmp_path)]) == 0
    (row,) = json.loads((tmp_path / "gap.json").read_text())["rows"]
    d, kappa = track_geometry(load_tumftm(shared / "racetracks", "Norisring"), True)
    lap = solve_tables(table_car("study"), kappa, d, True).lap_time_s
    assert row["certified"] and row["method"] == "bracket" and row["dp_s"] == lap
    # the upper side: the DP's profile repaired (b (1 - ε), ε >= 1e-9: about 5e-10 slower) or better
    assert row["lap_time_lower_s"] <= row["lap_time_upper_s"] <= lap * (1 + 1e-8)
    assert row["dp_gap_lower"] <= row["dp_gap_upper"] == pytest.approx((lap - row["lap_time_lower_s"])
                                                                       / row["lap_time_lower_s"], rel=1e-6)
