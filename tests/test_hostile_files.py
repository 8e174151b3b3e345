"""Hostile input files: point files, project TOML, seed folders and racetrack folders. Every
error names the file, the line and the field; nothing is silently dropped."""
import re
import shutil

import numpy as np
import pytest

from apexdp_opt import AssetError, load_assets
from apexdp_opt.assets import load_bare_line, load_car_toml, load_seed_car, load_seed_track, read_points
from apexdp_opt.cli import main
from conftest import run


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


@pytest.mark.parametrize("first, rows", [
    ("0x0p0 0x0p0", 59),  # hexadecimal floats, as float.hex writes them: data, every row kept
    ("-0x1.8p1 0x0p0", 59),
    ("x_m y_m", 58),  # names: a header
    ("_x y", 58),
])
def test_a_first_row_python_reads_as_numbers_is_data(tmp_path, first, rows):
    path = tmp_path / "line.txt"
    body = "".join(f"{(k * 1.5).hex()} {float(k % 3).hex()}\n" for k in range(1, 59))
    path.write_text(f"{first}\n{body}")
    assert read_points(path).shape == (rows, 2)


@pytest.mark.parametrize("first", ["1.O 2.O", "1a 2b", "-x y"])
def test_a_first_row_neither_numbers_nor_names_is_an_error_not_a_header(tmp_path, first):
    path = tmp_path / "line.txt"
    path.write_text(f"{first}\n0 0\n1 0\n2 1\n")
    with pytest.raises(AssetError, match=f"{re.escape(str(path))}:1 .*neither data"):
        read_points(path)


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
    with pytest.raises(AssetError, match=re.escape(fragment)):
        load_assets(_project(tmp_path, toml))


def test_duplicate_names_differing_in_case_are_rejected(tmp_path):
    with pytest.raises(AssetError, match="duplicate car name 'ALPHA'"):
        load_assets(_project(tmp_path, "", extra_car="ALPHA"))


def test_an_empty_car_name_is_refused_naming_the_file_line_and_field(tmp_path):
    toml = tmp_path / "car.toml"
    toml.write_text('name = ""\nwidth_m = 2.0\nmass_kg = 1500.0\ntire_grip = 1.0\nbraking_decel_mps2 = 9.0\n'
                    'accel_mps2 = 5.0\ndownforce_coeff_kg_per_m = 0.5\n')
    with pytest.raises(AssetError, match=r"car.toml:1 \(name\): must not be empty"):
        load_car_toml(toml)


def test_a_seed_car_option_repeating_main_is_refused(tmp_path):
    """It would give a second, identical configuration."""
    spec = tmp_path / "spec.txt"
    spec.write_text("Main\n0 0\nNone\n-1 -1\n2.0\nCar\n1500\n1.0\n9.0\n5.0\n0.5\n")
    with pytest.raises(AssetError, match="repeats the base configuration"):
        load_seed_car(spec)


def test_closed_flag_on_a_line_repeating_its_first_point_is_rejected(tmp_path, capsys):
    path = tmp_path / "loop.txt"
    path.write_text("0 0\n10 0\n10 10\n0 0\n")
    with pytest.raises(AssetError, match="zero-length seam"):
        load_bare_line(path, closed=True)
    code, _, err = run(capsys, "safe-speed", "--racing-line", str(path), "--closed", "--car", "BMW")
    assert code == 2 and "zero-length seam" in err and err.count("\n") == 1


def test_seed_centerline_starting_in_the_unit_square_keeps_its_points(tmp_path, shared):
    """No anchors, and the first centerline points lie in [0,1]²: they are points, not anchors."""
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


def test_seed_track_left_with_too_few_points_after_its_anchors_is_refused(tmp_path):
    from apexdp_opt.errors import AssetError

    folder = tmp_path / "1"
    folder.mkdir()
    (folder / "TrackSpec.txt").write_text("Tiny\n10\n0.1 0.2\n0.3 0.4\n1.0\n5 5\n9 9\n")
    (folder / "RacingPoints.txt").write_text("0 0\n1 0\n2 1\n")
    with pytest.raises(AssetError, match=r"lines 3 and 4 were taken as the GUI's image anchors .* 2 centerline points"):
        load_seed_track(folder)


def test_racetrack_folders_name_a_missing_raceline_and_warn_of_another_circuits(tmp_path, capsys, shared):
    """A folder lacking racelines/Monza.csv names that file; another circuit's raceline on Monza's
    band is solved, with a warning on stderr (as check-track would say)."""
    rt = tmp_path / "rt"
    (rt / "racelines").mkdir(parents=True)
    shutil.copytree(shared / "racetracks" / "tracks", rt / "tracks")
    shutil.copy(shared / "racetracks" / "racelines" / "Spielberg.csv", rt / "racelines")
    assert main(["profile", "--racetracks", str(rt), "--track", "Monza", "--car", "BMW"]) == 2
    err = capsys.readouterr().err
    assert "racelines/Monza.csv" in err and "file not found" in err
    shutil.copy(shared / "racetracks" / "racelines" / "Spielberg.csv", rt / "racelines" / "Monza.csv")
    assert main(["safe-speed", "--racetracks", str(rt), "--track", "Monza", "--car", "BMW"]) == 0
    assert "outside the track's band" in capsys.readouterr().err
