"""experiments/compare.py: report files, exit statuses, named disagreements."""
import csv
import json
import sys

import pytest

from conftest import REPO

sys.path.insert(0, str(REPO / "experiments"))
import compare

SUBSET = ["--car", "Porsche", "--tires", "Slick", "--quiet"]


def test_subset_writes_every_report_file_with_the_documented_structure(tmp_path, capsys):
    out = tmp_path / "report"
    assert compare.main(SUBSET + ["--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "worst relative disagreement" in printed and "exit status 0" in printed
    summary = json.loads((out / "summary.json").read_text())
    assert summary["n_cases"] == 4 and summary["exit_status"] == 0 and summary["failures"] == []
    assert set(summary) >= {"schema_version", "tolerances", "versions", "platform", "worst", "within_tolerance",
                            "dp0_per_track", "total_time_s", "cases", "figures", "methods", "problems"}
    case = summary["cases"][0]
    assert set(case["results"]) == {f"{p}/{m}" for p in compare.DEFAULT_PROBLEMS for m in compare.DEFAULT_METHODS}
    row = case["results"]["max/clarabel"]
    assert row["status"] == "solved" and row["rel_diff"] <= 1e-6 and row["within_tol"]
    rows = list(csv.DictReader((out / "cases.csv").open()))
    assert len(rows) == 4 * len(compare.DEFAULT_PROBLEMS) * len(compare.DEFAULT_METHODS)
    report = (out / "report.md").read_text()
    for fig in summary["figures"]:
        assert (out / fig).stat().st_size > 10_000 and f"]({fig})" in report
    assert {"speed_highway-rise.png", "map_cherry-blossom.png", "dp0_vs_solver.png"} <= set(summary["figures"])


def test_impossible_tolerance_exits_1_and_names_the_case(tmp_path, capsys):
    code = compare.main(SUBSET + ["--spoiler", "RS", "--track", "Highway", "--methods", "ipopt", "--tol-ipopt", "0",
                                  "--problems", "max", "--out", str(tmp_path)])
    assert code == 1
    printed = capsys.readouterr().out
    assert "DISAGREES: Porsche 911 GT3 Slick/RS on Highway Rise [max/ipopt]: v0 differs by" in printed
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["failures"][0]["case"] == "Porsche 911 GT3 Slick/RS on Highway Rise"


@pytest.mark.parametrize("args, fragment", [
    (["--methods", "gurobi"], "unknown ['gurobi']"),
    (["--track", "Nowhere"], "no track matches ['Nowhere']"),
    (["--resample", "2"], "--resample needs N >= 3"),
    (["--car", "Zonda"], "no configuration matches"),
])
def test_bad_arguments_exit_2_with_one_line(args, fragment, capsys, tmp_path):
    try:
        code = compare.main(args + ["--out", str(tmp_path), "--quiet"])
    except SystemExit as exc:
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2 and fragment in err and err.count("\n") == 1


def test_closed_real_circuit_resampled(shared, tmp_path, capsys):
    code = compare.main(["--racetracks", str(shared / "racetracks"), "--track", "Spielberg", "--car", "BMW",
                         "--tires", "Main", "--spoiler", "Main", "--resample", "400", "--json", "--quiet",
                         "--out", str(tmp_path)])
    summary = json.loads(capsys.readouterr().out)
    assert code == 0 and summary["n_cases"] == 1 and summary["cases"][0]["closed"] is True
    assert summary["cases"][0]["n_points"] == 400


def test_a_lap_run_reports_the_lap_problem_not_p_max(shared, tmp_path, capsys):
    code = compare.main(["--racetracks", str(shared / "racetracks"), "--problems", "lap", "--track", "Spielberg",
                         "--car", "Porsche", "--tires", "Slick", "--spoiler", "RS", "--resample", "500", "--quiet",
                         "--out", str(tmp_path)])
    printed = capsys.readouterr().out
    assert code == 0
    assert "dp[0]" not in printed and "v0 km/h" not in printed  # no P_max table or free-start speed line
    summary = json.loads((tmp_path / "summary.json").read_text())
    row = summary["cases"][0]["results"]
    ref = row["lap/clarabel-direct"]
    assert ref["reference"] and ref["certified"]
    lo, hi = ref["lap_time_lower_s"], ref["lap_time_upper_s"]
    # the table's interval, the DP's lap and gap, and each other method against the interval
    assert f"[{lo:.9f}, {hi:.9f}]" in printed and f"{row['lap/dp']['lap_time_s']:.6f}" in printed
    assert f"{row['lap/dp']['dp_gap_lower']:.3e}" in printed
    assert "lap / clarabel-direct" not in printed  # the certified reference is not compared with itself
    for m in ("clarabel", "ipopt"):
        t, d = row[f"lap/{m}"]["lap_time_s"], row[f"lap/{m}"]["to_interval_rel"]
        expected = 0.0 if lo <= t <= hi else (t - hi) / hi if t > hi else (t - lo) / lo
        assert d == pytest.approx(expected, abs=1e-15) and abs(d) < 1e-7
        assert f"lap / {m}" in printed
    report = (tmp_path / "report.md").read_text()
    assert "P_max" not in report and "Lap problem" in report and "proves it" in report


def test_interval_distance_by_hand():
    from types import SimpleNamespace

    from apexdp_opt.crossval import interval_distance

    proof = SimpleNamespace(lower=10.0, upper=11.0)
    assert interval_distance(12.0, proof) == pytest.approx(1.0 / 11.0)  # slower than any optimum can be
    assert interval_distance(9.0, proof) == pytest.approx(-0.1)  # faster: not feasible
    assert interval_distance(10.5, proof) == 0.0 and interval_distance(None, proof) is None


def test_a_table_car_is_among_the_cases_with_its_proven_bracket(tmp_path, capsys):
    """The built-in table car (MODEL.md §12) on Cherry Blossom alone (`--car study`): its DP, IPOPT
    and bracket rows; the bracket verified without a solver, the DP's lap above its lower end; IPOPT inside
    or above it; its section in the report. Every seed case leaves it out when --tires filters."""
    out = tmp_path / "tables"
    assert compare.main(["--car", "study", "--track", "Cherry", "--quiet", "--out", str(out)]) == 0
    assert "table car" in capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    assert summary["n_cases"] == 1 and "tables" in summary["problems"] and summary["failures"] == []
    res = summary["cases"][0]["results"]
    assert set(res) == {"tables/dp", "tables/ipopt", "tables/bracket"}
    b, dp, nlp = res["tables/bracket"], res["tables/dp"], res["tables/ipopt"]
    # the upper side: the best proven-feasible profile (the DP's or IPOPT's, repaired: b (1 - ε), ε >= 1e-9)
    assert b["status"] == "verified" and b["lap_time_lower_s"] <= b["lap_time_upper_s"] <= dp["lap_time_s"] * (1 + 1e-8)
    assert nlp["within_tol"] and nlp["lap_time_s"] >= b["lap_time_lower_s"] * (1 - 1e-5)
    assert dp["dp_gap_lower"] <= dp["dp_gap_upper"] and b["width_rel"] < 1e-4
    assert "## Cars as tables (§12): proven brackets" in (out / "report.md").read_text()
    assert compare.table_cars_of(compare.parse_args(SUBSET)) == []
