"""Loaders: the project format, the seed format, TUMFTM CSVs, and their error messages."""
import filecmp
from pathlib import Path

import numpy as np
import pytest

from apexdp_opt import AssetError, load_assets
from apexdp_opt.assets import load_bare_line, load_seed, load_seed_car, load_tumftm, tumftm_names, write_project
from apexdp_opt.errors import ModelError

SEED_CAR = """Slick
0.45 0.75
HKS
0.2 0.45
2.06
Test Car
1800
1
10
8
0.8"""


def _write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_builtin_assets_give_7_families_24_configurations_2_tracks(assets):
    assert len(assets.cars) == 7 and len(assets.configurations()) == 24
    assert [t.name for t in assets.tracks] == ["Highway Rise", "Cherry Blossom"]


def test_option_effects_follow_the_model(assets):
    gt3 = assets.car("porsche")
    assert gt3.configure("Slick", "RS").tire_grip_total == 2.0
    assert gt3.configure("Slick", "RS").downforce_coeff_kg_per_m == gt3.downforce_coeff_kg_per_m + 1.0
    assert gt3.configure().tire_grip_total == gt3.tire_grip
    with pytest.raises(ModelError, match="valid: Main, RS"):
        gt3.configure(spoiler="wing")


def test_project_assets_equal_the_seed_they_were_imported_from(assets, shared):
    seed = load_seed(shared / "seed-assets")
    assert seed.cars == assets.cars
    for a, b in zip(assets.tracks, seed.tracks, strict=True):
        assert a.name == b.name and a.road_width_m == b.road_width_m and a.surface_grip == b.surface_grip
        np.testing.assert_array_equal(a.racing_line_m, b.racing_line_m)
        np.testing.assert_array_equal(a.centerline_m, b.centerline_m)


def test_import_seed_reproduces_the_committed_assets(shared, tmp_path):
    from apexdp_opt.assets import load_seed_with_gui
    assets, gui = load_seed_with_gui(shared / "seed-assets")
    written = write_project(assets, tmp_path, gui)
    repo_assets = Path(__file__).resolve().parent.parent / "assets"
    for path in written:
        assert filecmp.cmp(path, repo_assets / path.relative_to(tmp_path), shallow=False), path


def test_lookup_is_case_insensitive_with_unambiguous_prefix(assets):
    assert assets.car("bmw m5").name == "BMW M5 CS"
    assert assets.track("cherry").name == "Cherry Blossom"
    with pytest.raises(ModelError, match="unknown track 'Monaco'; valid: Highway Rise, Cherry Blossom"):
        assets.track("Monaco")


def test_tumftm_circuits_load_as_closed_laps(shared):
    names = tumftm_names(shared / "racetracks")
    assert len(names) == 20 and "Monza" in names
    monza = load_tumftm(shared / "racetracks", "Monza")
    assert monza.closed and monza.surface_grip == 1.0
    raw = np.loadtxt(shared / "racetracks" / "racelines" / "Monza.csv", delimiter=",", comments="#")
    np.testing.assert_array_equal(monza.racing_line_m, raw)


@pytest.mark.parametrize("text, line, field, fragment", [
    ("x_m,y_m\n0,0\n1,abc\n2,0\n", 3, "y_m", "expected a number"),
    ("x_m,y_m\n0,0\n1,inf\n2,0\n", 3, "y_m", "finite"),
    ("x_m,y_m\n0,0\n1,0\n", 3, "x y", "at least 3 points"),
    ("x_m,y_m\n0,0\n1,0\n1,0\n2,1\n", 4, "x y", "repeats the previous"),
    ("x_m,y_m\n0,0\n1\n2,0\n", 3, "y_m", "expected 2 values"),
])
def test_bad_points_name_file_line_and_field(tmp_path, text, line, field, fragment):
    path = _write(tmp_path, "line.csv", text)
    with pytest.raises(AssetError) as err:
        load_bare_line(path)
    msg = str(err.value)
    assert str(path) in msg and f":{line} " in msg and f"({field})" in msg and fragment in msg


@pytest.mark.parametrize("replace, line, field, fragment", [
    (("1800", "-5"), 7, "mass_kg", "must be positive"),
    (("1800", "0"), 7, "mass_kg", "must be positive"),
    (("\n10\n", "\n-1\n"), 9, "braking_decel_mps2", ">= 0"),
    (("0.8", "-0.8"), 11, "downforce_coeff_kg_per_m", ">= 0"),
    (("2.06", "0"), 5, "width_m", "must be positive"),
    (("\n1\n", "\nfast\n"), 8, "tire_grip", "expected a number"),
    (("\n0.8", ""), 11, "downforce_coeff_kg_per_m", "truncated"),
    (("0.2 0.45", "0.2"), 4, "spoiler button x y", "two numbers"),
])
def test_bad_seed_car_names_file_line_and_field(tmp_path, replace, line, field, fragment):
    path = _write(tmp_path, "spec.txt", SEED_CAR.replace(*replace, 1))
    with pytest.raises(AssetError) as err:
        load_seed_car(path)
    msg = str(err.value)
    assert str(path) in msg and f":{line} " in msg and f"({field})" in msg and fragment in msg


def test_seed_car_without_final_newline_and_none_options(tmp_path):
    car, gui = load_seed_car(_write(tmp_path, "spec.txt", SEED_CAR.replace("HKS", "None")))
    assert car.spoiler_options == ("Main",) and car.tire_options == ("Main", "Slick") and car.mass_kg == 1800
    assert gui["tire_button_xy"] == [0.45, 0.75]


def test_missing_file_and_missing_toml_field(tmp_path):
    with pytest.raises(AssetError, match="file not found"):
        load_bare_line(tmp_path / "nope.txt")
    (tmp_path / "cars").mkdir()
    (tmp_path / "tracks").mkdir()
    _write(tmp_path / "cars", "c.toml", 'name = "X"\nwidth_m = 2.0\nmass_kg = 1000.0\n')
    with pytest.raises(AssetError) as err:
        load_assets(tmp_path)
    assert "c.toml" in str(err.value) and "(tire_grip)" in str(err.value) and "missing field" in str(err.value)
    _write(tmp_path / "cars", "c.toml", 'name = "X"\nwidth_m = 2.0\nmass_kg = -1000.0\n')
    with pytest.raises(AssetError, match=r"c.toml:3 \(mass_kg\): must be positive"):
        load_assets(tmp_path)


def test_seed_track_with_anchors_before_the_grip(tmp_path, shared):
    src = shared / "seed-assets" / "Tracks" / "1"
    lines = (src / "TrackSpec.txt").read_text().splitlines()
    folder = tmp_path / "1"
    folder.mkdir()
    # name, width, anchor, anchor, grip, points...
    (folder / "TrackSpec.txt").write_text("\n".join(lines[:2] + lines[3:5] + [lines[2]] + lines[5:]))
    (folder / "RacingPoints.txt").write_text((src / "RacingPoints.txt").read_text())
    from apexdp_opt.assets import load_seed_track
    a, gui_a = load_seed_track(folder)
    b, gui_b = load_seed_track(src)
    assert a.surface_grip == b.surface_grip and gui_a == gui_b
    np.testing.assert_array_equal(a.centerline_m, b.centerline_m)


def test_tumftm_bad_width_names_file_line_and_field(tmp_path):
    (tmp_path / "racelines").mkdir()
    (tmp_path / "tracks").mkdir()
    (tmp_path / "racelines" / "T.csv").write_text("# x_m,y_m\n0,0\n10,0\n10,10\n0,10\n")
    (tmp_path / "tracks" / "T.csv").write_text("# x_m,y_m,w_tr_right_m,w_tr_left_m\n0,0,5,5\n10,0,5,-1\n10,10,5,5\n")
    with pytest.raises(AssetError, match=r"T.csv:3 \(w_tr_left_m\): must be positive"):
        load_tumftm(tmp_path, "T")
    (tmp_path / "racelines" / "T.csv").write_text("# x_m,y_m\n0,0\n10,0\n10,10\n0,0\n")
    with pytest.raises(AssetError, match=r"T.csv:5 \(x y\): closed lap repeats its first point"):
        load_tumftm(tmp_path, "T")
