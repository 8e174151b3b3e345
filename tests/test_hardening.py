"""Hostile but fair input (issue 12): every class fails loudly with a named reason, never silently."""
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from apexdp_opt import AssetError, ModelError, SpeedOptions, Track, build_problem, load_assets, simulate, solve
from apexdp_opt.assets import load_bare_line, read_points
from apexdp_opt.cli import main
from apexdp_opt.errors import SolverError
from apexdp_opt.formulations.common import classify
from apexdp_opt.geometry import EPS, curvature_per_m, segment_lengths_m
from apexdp_opt.model import G_MPS2
from conftest import REPO, car


def circle(radius: float, n: int) -> np.ndarray:
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return radius * np.column_stack([np.cos(t), np.sin(t)])


def run(capsys, *args):
    try:
        code = main(list(args))
    except SystemExit as exc:
        code = exc.code
    out = capsys.readouterr()
    return code, out.out, out.err


def strict(text: str):
    return json.loads(text, parse_constant=lambda c: pytest.fail(f"non-strict JSON constant {c}"))


# --- 1. curvature at fine spacing -----------------------------------------------------------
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


# --- 2. extreme scales -----------------------------------------------------------------------
def test_a_huge_circle_is_exact_and_finite():
    p = build_problem(car(), Track("huge", circle(1e300, 200), closed=True), SpeedOptions(accel_limited=True))
    res = solve(p, "dp", "time")
    np.testing.assert_array_equal(res.speed_mps, 300.0)  # kappa ~ 1e-300: only the cap binds, everywhere
    assert math.isfinite(res.lap_time_s) and res.lap_time_s == pytest.approx(2 * np.pi * 1e300 / 300, rel=1e-3)


def test_coordinates_whose_segments_overflow_are_rejected():
    xy = np.array([[-1e308, 0.0], [1e308, 0.0], [1e308, 1e308]])
    with pytest.raises(ModelError, match="overflows a float"):
        build_problem(car(), Track("big", xy))


# --- 3. drag beyond the discretisation ---------------------------------------------------------
def test_drag_at_or_beyond_m_over_d_is_rejected_naming_the_bound(assets):
    config, track = assets.car("BMW").configure(), assets.track("Cherry")
    d_max = float(np.max(segment_lengths_m(track.racing_line_m, False)))
    with pytest.raises(ModelError, match=r"not below m / d_max = "):
        build_problem(config, track, SpeedOptions(accel_limited=True, drag_coeff_kg_per_m=config.mass_kg / d_max))
    with pytest.raises(ModelError, match="drag_coeff_kg_per_m must be a finite number"):
        SpeedOptions(drag_coeff_kg_per_m=math.inf)


# --- 4. strict JSON, stalled results -------------------------------------------------------------
def test_a_car_that_cannot_accelerate_from_rest_is_stalled_in_strict_json(tmp_path, capsys):
    assets_dir = tmp_path / "a"
    (assets_dir / "cars").mkdir(parents=True)
    (assets_dir / "cars" / "slug.toml").write_text(
        'name = "Slug"\nwidth_m = 2.0\nmass_kg = 1000.0\ntire_grip = 1.0\nbraking_decel_mps2 = 8.0\n'
        'accel_mps2 = 0.0\ndownforce_coeff_kg_per_m = 0.0\n')
    src = REPO / "assets" / "tracks"
    import shutil
    shutil.copytree(src, assets_dir / "tracks")
    sel = ["--assets", str(assets_dir), "--track", "Highway", "--car", "Slug"]
    code, out, _ = run(capsys, "profile", *sel, "--accel-limited", "--initial-speed-kmh", "0", "--json")
    rec = strict(out)
    assert code == 1 and rec["status"] == "stalled" and rec["lap_time_s"] is None and "stands still" in rec["message"]
    code, out, _ = run(capsys, "simulate", *sel, "--speed-kmh", "0", "--json")
    rec = strict(out)
    assert rec["success"] is False and rec["state"] == "stalled" and rec["total_time_s"] is None


# --- 5. a solver's 'infeasible' on an always-feasible problem is its failure --------------------
def test_infeasible_is_reserved_for_a_fixed_start(assets):
    free = build_problem(assets.configurations()[0], assets.tracks[0])
    fixed = build_problem(assets.configurations()[0], assets.tracks[0], SpeedOptions(start="exactly", initial_speed_mps=1.0))
    assert classify(free, "infeasible") == "failed" and classify(fixed, "infeasible") == "infeasible"


# --- 6. point files ------------------------------------------------------------------------------
@pytest.mark.parametrize("text, line, fragment", [
    ("0 0\n1,5 2,5\n3 0\n", 2, "found 3 (decimal commas are not accepted: use '.')"),
    ("0 0\n1;5 2\n3 0\n", 2, "(x_m): expected a number, got '1;5'"),
    ("0 0\n1 0 7\n3 0\n", 2, "expected 2 values (x_m, y_m), found 3"),
    ("1.O 2\n3 4\n5 7\n", 1, "expected a number, got '1.O'"),
])
def test_point_files_reject_what_they_cannot_read(tmp_path, text, line, fragment):
    path = tmp_path / "line.txt"
    path.write_text(text)
    with pytest.raises(AssetError) as err:
        read_points(path)
    assert f"{path}:{line}" in str(err.value) and fragment in str(err.value)


def test_bom_is_stripped_and_a_header_needs_no_numeric_field(tmp_path):
    path = tmp_path / "bom.csv"
    path.write_bytes("\ufeffx_m,y_m\n0,0\n1,0\n2,1\n".encode())
    assert read_points(path).shape == (3, 2)
    path.write_bytes("\ufeff0,0\n1,0\n2,1\n".encode())
    assert read_points(path).shape == (3, 2)


# --- 7. assets: typed TOML, unknown keys, duplicates ----------------------------------------------
def _project(tmp_path, track_toml: str, extra_car: str | None = None):
    root = tmp_path / "p"
    (root / "cars").mkdir(parents=True)
    car_text = ('name = "{name}"\nwidth_m = 2.0\nmass_kg = 1000.0\ntire_grip = 1.0\nbraking_decel_mps2 = 8.0\n'
                'accel_mps2 = 5.0\ndownforce_coeff_kg_per_m = 0.0\n')
    (root / "cars" / "a.toml").write_text(car_text.format(name="Alpha"))
    if extra_car:
        (root / "cars" / "b.toml").write_text(car_text.format(name=extra_car))
    t = root / "tracks" / "01-t"
    t.mkdir(parents=True)
    (t / "line.csv").write_text("x_m,y_m\n0,0\n10,0\n20,5\n")
    (t / "track.toml").write_text('name = "T"\nroad_width_m = 8.0\nsurface_grip = 1.0\nracing_line = "line.csv"\n'
                                  + track_toml)
    return root


@pytest.mark.parametrize("toml, fragment", [
    ('closed = "false"\n', "(closed): expected a boolean (true or false), got 'false'"),
    ("closed = 1\n", "(closed): expected a boolean"),
    ("closd = true\n", "(closd): unknown key; valid keys: name, road_width_m"),
])
def test_track_toml_values_are_type_checked_not_coerced(tmp_path, toml, fragment):
    with pytest.raises(AssetError, match=re_escape(fragment)):
        load_assets(_project(tmp_path, toml))


def re_escape(text: str) -> str:
    import re
    return re.escape(text)


def test_duplicate_names_differing_in_case_are_rejected(tmp_path):
    with pytest.raises(AssetError, match="duplicate car name 'ALPHA'"):
        load_assets(_project(tmp_path, "", extra_car="ALPHA"))


# --- 8. the same rule everywhere; flags that do not apply ---------------------------------------
def test_closed_flag_on_a_line_repeating_its_first_point_is_rejected(tmp_path, capsys):
    path = tmp_path / "loop.txt"
    path.write_text("0 0\n10 0\n10 10\n0 0\n")
    with pytest.raises(AssetError, match="zero-length seam"):
        load_bare_line(path, closed=True)
    code, _, err = run(capsys, "safe-speed", "--racing-line", str(path), "--closed", "--car", "BMW")
    assert code == 2 and "zero-length seam" in err and err.count("\n") == 1


@pytest.mark.parametrize("args, fragment", [
    (["safe-speed", "--track", "Highway", "--car", "BMW", "--surface-grip", "0.5"], "--surface-grip applies to"),
    (["safe-speed", "--track", "Highway", "--car", "BMW", "--warm-start"], "--warm-start applies to --method ipopt"),
    (["profile", "--track", "Highway", "--car", "BMW", "--power-kw", "100"], "--power-kw needs --accel-limited"),
    (["profile", "--track", "Highway", "--car", "BMW", "--method", "ipopt", "--vs", "clarabel"], "--vs compares"),
])
def test_a_flag_that_does_not_apply_is_an_error(capsys, args, fragment):
    code, _, err = run(capsys, *args)
    assert code == 2 and fragment in err and err.count("\n") == 1


def test_an_option_a_method_does_not_take_is_an_error(assets):
    p = build_problem(assets.configurations()[0], assets.tracks[0])
    with pytest.raises(SolverError, match="method dp does not take warm_start"):
        solve(p, "dp", "time", warm_start=True)


# --- 9. every float flag ---------------------------------------------------------------------------
@pytest.mark.parametrize("flag, value", [("--speed-kmh", "nan"), ("--speed-kmh", "inf"), ("--speed-kmh", "-10")])
def test_simulate_float_flags_name_the_flag_and_value(capsys, flag, value):
    code, _, err = run(capsys, "simulate", "--track", "Highway", "--car", "BMW", flag, value)
    assert code == 2 and f"argument {flag}: must be a finite number" in err and repr(value) in err


@pytest.mark.parametrize("flag, value", [("--drag-coeff", "nan"), ("--drag-coeff", "-1"), ("--power-kw", "inf"),
                                          ("--power-kw", "0"), ("--initial-speed-kmh", "inf")])
def test_profile_float_flags_name_the_flag_and_value(capsys, flag, value):
    code, _, err = run(capsys, "profile", "--track", "Highway", "--car", "BMW", "--accel-limited", flag, value)
    assert code == 2 and f"argument {flag}:" in err and repr(value) in err and err.count("\n") == 1


# --- 10. one line, exit 2, never a traceback ---------------------------------------------------------
def test_missing_folders_and_unwritable_outputs_are_one_line(tmp_path, capsys):
    (tmp_path / "cars").mkdir()
    assert run(capsys, "cars", "--assets", str(tmp_path))[0] == 2
    code, _, err = run(capsys, "import-seed", str(tmp_path / "nowhere"), "--out", str(tmp_path / "o"))
    assert code == 2 and "not a seed folder" in err
    blocker = tmp_path / "file"
    blocker.write_text("x")
    code, _, err = run(capsys, "import-seed", str(tmp_path), "--out", str(blocker))
    assert code == 2 and "exists and is not a folder" in err
    code, _, err = run(capsys, "plot", "--track", "Highway", "--car", "BMW", "--out", str(blocker / "x.png"))
    assert code == 2 and "not a folder" in err and "Traceback" not in err


def test_compare_checks_its_out_folder_before_computing(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    proc = subprocess.run([sys.executable, str(REPO / "experiments" / "compare.py"), "--out", str(blocker),
                           "--quiet"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "exists and is not a folder" in proc.stderr and "Traceback" not in proc.stderr


def test_compare_json_into_a_closed_pipe_is_quiet(tmp_path):
    cmd = (f"{sys.executable} {REPO / 'experiments' / 'compare.py'} --json --quiet --car Porsche --tires Slick "
           f"--spoiler RS --track Highway --methods dp --problems max --out {tmp_path / 'r'} | head -c 10")
    proc = subprocess.run(["bash", "-c", cmd], capture_output=True, text=True, timeout=120)
    assert "Traceback" not in proc.stderr and "BrokenPipe" not in proc.stderr


# --- 12, 14. architecture and thin edges --------------------------------------------------------------
def test_formulations_ship_inside_the_package_and_depend_one_way():
    import apexdp_opt.formulations as f
    assert f.__name__ == "apexdp_opt.formulations"
    for path in (REPO / "formulations").glob("*.py"):
        assert "methods" not in path.read_text(), path  # the core never sees who calls it


def test_tracks_length_of_a_closed_lap_includes_its_closing_segment(shared, capsys):
    code, out, _ = run(capsys, "tracks", "--racetracks", str(shared / "racetracks"), "--json")
    monza = next(r for r in strict(out) if r["track"] == "Monza")
    xy = np.loadtxt(shared / "racetracks" / "racelines" / "Monza.csv", delimiter=",", comments="#")
    assert monza["length_m"] == pytest.approx(np.sum(np.hypot(*(np.roll(xy, -1, axis=0) - xy).T)), rel=1e-12)


def test_simulation_from_nan_is_an_error_not_a_run(assets):
    p = build_problem(assets.configurations()[0], assets.tracks[0])
    with pytest.raises(ModelError):
        simulate(p, float("nan"))


def test_seed_centerline_starting_in_the_unit_square_keeps_its_points(tmp_path, shared):
    """No anchors, and the first centerline points lie in [0,1]²: they are points, not anchors."""
    from apexdp_opt.assets import load_seed_track
    src = shared / "seed-assets" / "Tracks" / "1"
    folder = tmp_path / "9"
    folder.mkdir()
    xs = np.arange(0.1, 12.0, 0.4)
    center = [f"{x:.6f} {0.2 + 0.01 * x * x:.6f}" for x in xs]
    (folder / "TrackSpec.txt").write_text("\n".join(["Unit Start", "6", "1.0", *center]) + "\n")
    (folder / "RacingPoints.txt").write_text((src / "RacingPoints.txt").read_text())
    track, gui = load_seed_track(folder)
    assert len(track.centerline_m) == len(xs) and gui["image_anchors"] == []
    np.testing.assert_allclose(track.centerline_m[:2, 0], xs[:2], atol=1e-6)
    # the same file with two image anchors before the centerline: read as anchors
    (folder / "TrackSpec.txt").write_text("\n".join(["Unit Start", "6", "1.0", "0.2 0.9", "0.7 0.1", *center]) + "\n")
    track, gui = load_seed_track(folder)
    assert len(track.centerline_m) == len(xs) and gui["image_anchors"] == [[0.2, 0.9], [0.7, 0.1]]
    for seed in ("1", "2"):  # the seed tracks keep their anchors
        assert len(load_seed_track(shared / "seed-assets" / "Tracks" / seed)[1]["image_anchors"]) == 2


def test_loose_ends_of_the_hostile_input_run(tmp_path, capsys, shared):
    """Each of issue 20's remaining hostile inputs gets a clear answer instead of silence."""
    import shutil

    from apexdp_opt import SpeedOptions, Track, build_problem, solve
    from apexdp_opt.assets import load_car_toml, load_seed_car
    from apexdp_opt.cli import main
    from apexdp_opt.errors import AssetError
    from conftest import car

    # tracks --racing-line FILE lists that line (it used to ignore the flag)
    line = tmp_path / "line.csv"
    line.write_text("x_m,y_m\n0,0\n10,0\n20,5\n30,15\n")
    assert main(["tracks", "--racing-line", str(line), "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["points"] for r in rows] == [4]
    # an empty name is refused, naming the file, line and field
    toml = tmp_path / "car.toml"
    toml.write_text('name = ""\nwidth_m = 2.0\nmass_kg = 1500.0\ntire_grip = 1.0\nbraking_decel_mps2 = 9.0\n'
                    'accel_mps2 = 5.0\ndownforce_coeff_kg_per_m = 0.5\n')
    with pytest.raises(AssetError, match=r"car.toml:1 \(name\): must not be empty"):
        load_car_toml(toml)
    # a seed car whose option repeats Main would give a duplicate configuration
    spec = tmp_path / "spec.txt"
    spec.write_text("Main\n0 0\nNone\n-1 -1\n2.0\nCar\n1500\n1.0\n9.0\n5.0\n0.5\n")
    with pytest.raises(AssetError, match="repeats the base configuration"):
        load_seed_car(spec)
    # a closed lap that cannot be sustained is stalled, saying why (it used to fail after 200 laps)
    xy = 50.0 * np.column_stack([np.cos(np.linspace(0, 2 * np.pi, 40, endpoint=False)),
                                 np.sin(np.linspace(0, 2 * np.pi, 40, endpoint=False))])
    p = build_problem(car(alpha=0.0), Track("ring", xy, closed=True),
                      SpeedOptions(accel_limited=True, drag_coeff_kg_per_m=0.4))
    res = solve(p, "dp", "time")
    assert res.status == "stalled" and "no lap can be sustained" in res.message
    coasting = build_problem(car(alpha=0.0), Track("ring", xy, closed=True), SpeedOptions(accel_limited=True))
    assert solve(coasting, "dp", "time").status == "solved"  # without drag a lap at constant speed is sustained
    # a racetrack folder missing one circuit's raceline names that file
    rt = tmp_path / "rt"
    (rt / "racelines").mkdir(parents=True)
    shutil.copytree(shared / "racetracks" / "tracks", rt / "tracks")
    shutil.copy(shared / "racetracks" / "racelines" / "Spielberg.csv", rt / "racelines")
    assert main(["profile", "--racetracks", str(rt), "--track", "Monza", "--car", "BMW"]) == 2
    err = capsys.readouterr().err
    assert "racelines/Monza.csv" in err and "file not found" in err
    # another circuit's raceline on this circuit's band: solved, with a warning on stderr
    shutil.copy(shared / "racetracks" / "racelines" / "Spielberg.csv", rt / "racelines" / "Monza.csv")
    assert main(["safe-speed", "--racetracks", str(rt), "--track", "Monza", "--car", "BMW"]) == 0
    assert "outside the track's band" in capsys.readouterr().err


def test_seed_track_left_with_too_few_points_after_its_anchors_is_refused(tmp_path):
    from apexdp_opt.assets import load_seed_track
    from apexdp_opt.errors import AssetError

    folder = tmp_path / "1"
    folder.mkdir()
    (folder / "TrackSpec.txt").write_text("Tiny\n10\n0.1 0.2\n0.3 0.4\n1.0\n5 5\n9 9\n")
    (folder / "RacingPoints.txt").write_text("0 0\n1 0\n2 1\n")
    with pytest.raises(AssetError, match=r"lines 3 and 4 were taken as the GUI's image anchors .* 2 centerline points"):
        load_seed_track(folder)
