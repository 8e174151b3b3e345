"""The apexdp command: JSON keys, exit codes, one-line errors."""
import json
import subprocess
import sys

import pytest

import numpy as np

from apexdp_opt.cli import main
from conftest import run, strict


def test_table_json_has_48_rows_with_the_documented_keys(capsys):
    code, out, _ = run(capsys, "table", "--json")
    rows = json.loads(out)
    assert code == 0 and len(rows) == 48
    assert set(rows[0]) >= {"car", "tires", "spoiler", "track", "dp0_mps", "dp0_kmh", "limiting_index"}
    assert all(r["dp0_kmh"] == pytest.approx(3.6 * r["dp0_mps"]) for r in rows)


def test_safe_speed_json_and_simulate_20_kmh_above_fails(capsys):
    sel = ["--track", "Highway Rise", "--car", "Porsche 911 GT3", "--tires", "Slick", "--spoiler", "RS"]
    code, out, _ = run(capsys, "safe-speed", *sel, "--json")
    rec = json.loads(out)
    assert code == 0 and set(rec) >= {"car", "tires", "spoiler", "track", "dp0_mps", "dp0_kmh", "limiting_index",
                                      "braking_distance_m"}
    code, out, _ = run(capsys, "simulate", *sel, "--speed-kmh", str(rec["dp0_kmh"] + 20), "--json")
    sim = json.loads(out)
    assert code == 0 and sim["success"] is False and isinstance(sim["failed_index"], int)
    assert set(sim) >= {"success", "failed_index", "total_time_s", "dp0_mps", "initial_speed_mps"}
    code, out, _ = run(capsys, "simulate", *sel, "--speed-kmh", str(rec["dp0_kmh"]), "--json")
    assert json.loads(out)["success"] is True and json.loads(out)["failed_index"] is None


@pytest.mark.parametrize("args, fragment", [
    (["safe-speed", "--track", "Nowhere", "--car", "BMW"], "unknown track 'Nowhere'; valid: Highway Rise, Cherry Blossom"),
    (["safe-speed", "--track", "Highway", "--car", "Zonda"], "unknown car 'Zonda'; valid: Aston Martin DB11"),
    (["safe-speed", "--track", "Highway", "--car", "BMW", "--tires", "Wet"], "valid: Main, Slick"),
    (["safe-speed", "--racing-line", "/no/such/file.txt", "--car", "BMW"], "/no/such/file.txt: file not found"),
    (["simulate", "--track", "Highway", "--car", "BMW", "--speed-kmh", "-5"],
     "argument --speed-kmh: must be a finite number >= 0, got '-5'"),
    (["safe-speed", "--track", "Highway"], "--car is required"),
    (["safe-speed", "--bogus"], "unrecognized arguments"),
])
def test_bad_input_exits_2_with_one_line(capsys, args, fragment):
    try:
        code = main(args)
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2 and fragment in err and err.count("\n") == 1 and "Traceback" not in err


def test_bad_points_file_through_the_console_script(tmp_path):
    bad = tmp_path / "line.txt"
    bad.write_text("0 0\n1 nan\n2 0\n")
    proc = subprocess.run([sys.executable, "-m", "apexdp_opt.cli", "safe-speed", "--racing-line", str(bad),
                           "--car", "BMW"], capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.strip() == f"apexdp: error: {bad}:2 (y_m): value must be finite, got 'nan'"


def test_check_track_reports_seed_lines_outside_the_band(capsys):
    code, out, _ = run(capsys, "check-track", "--json")
    rows = json.loads(out)
    assert code == 0 and len(rows) == 2
    for r in rows:  # both seed racing lines leave the half-width band somewhere
        assert r["max_offset_m"] > r["half_width_m"] and not r["within_band"] and r["points_outside"] > 0


def test_seed_folder_works_as_assets(capsys, shared):
    code, out, _ = run(capsys, "table", "--json", "--assets", str(shared / "seed-assets"))
    seed_rows = json.loads(out)
    code2, out2, _ = run(capsys, "table", "--json")
    assert code == code2 == 0 and seed_rows == json.loads(out2)


def test_cars_and_tracks_listings(capsys):
    code, out, _ = run(capsys, "cars", "--json")
    assert code == 0 and len(json.loads(out)) == 7
    code, out, _ = run(capsys, "tracks", "--json")
    assert code == 0 and [t["track"] for t in json.loads(out)] == ["Highway Rise", "Cherry Blossom"]


def test_racetracks_circuit_through_the_cli(capsys, shared):
    code, out, _ = run(capsys, "safe-speed", "--racetracks", str(shared / "racetracks"), "--track", "monza",
                       "--car", "Ferrari", "--json")
    rec = json.loads(out)
    assert code == 0 and rec["track"] == "Monza" and 0 < rec["dp0_mps"] <= 300


def test_resample_flag_on_profile_and_safe_speed(capsys):
    base = ["--track", "Cherry", "--car", "BMW", "--json", "--resample", "300"]
    assert main(["profile", *base]) == 0
    assert len(json.loads(capsys.readouterr().out)["speed_mps"]) == 300
    assert main(["safe-speed", *base]) == 0
    assert json.loads(capsys.readouterr().out)["status"] == "solved"
    with pytest.raises(SystemExit) as stop:
        main(["profile", "--track", "Cherry", "--car", "BMW", "--resample", "0"])
    assert stop.value.code == 2 and "--resample" in capsys.readouterr().err


def test_explain_names_the_binding_rows_and_their_match_with_the_dp(capsys):
    base = ["safe-speed", "--track", "Cherry", "--car", "BMW", "--method", "clarabel-direct", "--explain"]
    assert main([*base, "--json"]) == 0
    rec = json.loads(capsys.readouterr().out)
    cert = rec["certificate"]
    assert cert["matches_dp"] is True and cert["binding_lateral"] == [rec["limiting_index"]]
    assert cert["binding_braking"] == list(range(rec["limiting_index"]))
    assert main(base) == 0
    out = capsys.readouterr().out
    assert f"binding lateral/cap rows: [{rec['limiting_index']}]" in out
    assert f"binding braking rows: 0-{rec['limiting_index'] - 1}" in out
    assert "matches DP limiting corner and braking chain: True" in out


def test_tracks_length_of_a_closed_lap_includes_its_closing_segment(shared, capsys):
    code, out, _ = run(capsys, "tracks", "--racetracks", str(shared / "racetracks"), "--json")
    monza = next(r for r in strict(out) if r["track"] == "Monza")
    xy = np.loadtxt(shared / "racetracks" / "racelines" / "Monza.csv", delimiter=",", comments="#")
    assert monza["length_m"] == pytest.approx(np.sum(np.hypot(*(np.roll(xy, -1, axis=0) - xy).T)), rel=1e-12)


def test_a_given_line_dense_enough_for_rounding_to_matter_gets_a_warning(tmp_path, capsys):
    """MODEL.md §2: 10^5 points 0.6 mm apart on a 10 m circle centred 1 km out: 2 ulp / h² is 5e-6 of
    the curvature, over 1e-6; the same circle's 400 points, or the dense one resampled, are quiet."""
    for n, resample, warned in ((100_000, None, True), (400, None, False), (100_000, "400", False)):
        theta = np.linspace(0, 2 * np.pi, n, endpoint=False)
        path = tmp_path / f"circle{n}.txt"
        np.savetxt(path, 1000 + 10 * np.column_stack([np.cos(theta), np.sin(theta)]), fmt="%.17g")
        extra = [] if resample is None else ["--resample", resample]
        assert main(["safe-speed", "--racing-line", str(path), "--closed", "--car", "BMW", *extra]) == 0
        err = capsys.readouterr().err
        assert ("carry their coordinates' rounding" in err) == warned, (n, resample, err)
        if warned:
            assert "median 5." in err and "--resample N" in err
