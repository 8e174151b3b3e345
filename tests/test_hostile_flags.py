"""Hostile command lines: flags that do not apply, non-finite numbers, unwritable outputs, closed
pipes. One line on stderr, exit 2, never a traceback."""
import json
import subprocess
import sys

import pytest

from apexdp_opt import build_problem, solve
from apexdp_opt.cli import main
from apexdp_opt.errors import SolverError
from conftest import REPO, run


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


@pytest.mark.parametrize("flag, value", [("--speed-kmh", "nan"), ("--speed-kmh", "inf"), ("--speed-kmh", "-10")])
def test_simulate_float_flags_name_the_flag_and_value(capsys, flag, value):
    code, _, err = run(capsys, "simulate", "--track", "Highway", "--car", "BMW", flag, value)
    assert code == 2 and f"argument {flag}: must be a finite number" in err and repr(value) in err


@pytest.mark.parametrize("flag, value", [("--drag-coeff", "nan"), ("--drag-coeff", "-1"), ("--power-kw", "inf"),
                                          ("--power-kw", "0"), ("--initial-speed-kmh", "inf")])
def test_profile_float_flags_name_the_flag_and_value(capsys, flag, value):
    code, _, err = run(capsys, "profile", "--track", "Highway", "--car", "BMW", "--accel-limited", flag, value)
    assert code == 2 and f"argument {flag}:" in err and repr(value) in err and err.count("\n") == 1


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


def test_tracks_with_a_racing_line_lists_that_line(tmp_path, capsys):
    """`tracks --racing-line FILE` lists that line (it used to ignore the flag and list the rest)."""
    line = tmp_path / "line.csv"
    line.write_text("x_m,y_m\n0,0\n10,0\n20,5\n30,15\n")
    assert main(["tracks", "--racing-line", str(line), "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["points"] for r in rows] == [4]


@pytest.mark.parametrize("script", ["gap", "limit", "extensions"])
def test_a_study_refuses_an_unknown_circuit_before_running_a_case(script, shared, tmp_path, capsys):
    """gap.py used to run two cases that each failed on a missing file, then exit 1."""
    import importlib

    sys.path.insert(0, str(REPO / "experiments"))
    try:
        study = importlib.import_module(script)
    finally:
        sys.path.remove(str(REPO / "experiments"))
    code = study.main(["--racetracks", str(shared / "racetracks"), "--track", "Spa", "--out", str(tmp_path / "r"),
                       "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and f"{script}.py: error: unknown circuit 'Spa'; valid: Austin" in err
    assert not (tmp_path / "r" / "cases.jsonl").exists()


@pytest.mark.parametrize("command, out, supported", [
    (["plot", "--track", "Cherry", "--car", "Porsche"], "x.xyz", ".png, .svg, .pdf"),
    (["plot", "--track", "Cherry", "--car", "Porsche"], "noformat", ".png, .svg, .pdf"),
    (["animate", "--track", "Cherry", "--car", "Porsche", "--speed-kmh", "80"], "run.png", ".gif, .mp4"),
])
def test_an_unsupported_picture_or_video_format_is_one_line_before_any_work(capsys, tmp_path, command, out,
                                                                          supported):
    code, _, err = run(capsys, *command, "--out", str(tmp_path / out))
    assert code == 2 and err.count("\n") == 1 and "unsupported format" in err and supported in err
    assert not list(tmp_path.iterdir())


def test_running_out_of_memory_is_one_line_not_a_traceback(capsys, monkeypatch):
    import apexdp_opt.cli as cli

    def too_big(*args, **kwargs):
        raise MemoryError("Unable to allocate 2.68 GiB for an array with shape (40000000, 3, 3)")

    monkeypatch.setattr(cli, "solve", too_big)
    code, _, err = run(capsys, "profile", "--track", "Highway", "--car", "BMW", "--method", "structured")
    assert code == 1 and err.count("\n") == 1 and "out of memory" in err
