"""The certificate file (apexdp_opt/certify/file.py): every claim re-derived by verify, every field
accounted for (it enters the rows, it is a claim or a proof that is re-checked, it is checked for
consistency, or it is provenance that can change no claim), the binary .npz form read as data only,
and files written whole or not at all."""
from __future__ import annotations

import copy
import json
import os
import signal
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from apexdp_opt import certify
from apexdp_opt.certify.file import _CLAIMS, ARRAY_FIELDS, FIELDS, FORMAT, roles
from apexdp_opt.cli import main
from conftest import REPO

LAP_FLAGS = ["--track", "Cherry", "--car", "Porsche", "--tires", "Slick", "--spoiler", "RS", "--accel-limited",
             "--combined-grip", "--drag-coeff", "0.4", "--power-kw", "300", "--closed", "--resample", "400"]


@pytest.fixture(scope="module")
def lap_doc(tmp_path_factory) -> tuple[Path, dict]:
    path = tmp_path_factory.mktemp("certfile") / "cherry.cert.json"
    assert main(["certify", *LAP_FLAGS, "--out", str(path)]) == 0
    return path, json.loads(path.read_text())


def _get(doc: dict, key: str):
    for part in key.split("."):
        doc = doc[part]
    return doc


def _set(doc: dict, key: str, value) -> None:
    *parents, last = key.split(".")
    for part in parents:
        doc = doc[part]
    doc[last] = value


def _outcome(doc: dict) -> tuple[bool, str]:
    """(accepted, message) of verify, a CertificateError counting as a rejection."""
    try:
        verdict = certify.verify(doc, "test")
    except certify.CertificateError as exc:
        return False, str(exc)
    return verdict.ok, verdict.message


def _stronger_claims(doc: dict) -> dict[str, object]:
    """Each claim made stronger than what the file proves (the issue's hand edits among them)."""
    lo, hi, dp = _CLAIMS[doc["kind"]]
    width = doc[hi] - doc[lo]
    return {lo: doc[lo] + 2 * width, hi: doc[hi] - 2 * width, "width_rel": doc["width_rel"] * 1e-3,
            dp: doc[dp] - 0.05, "dp_gap_upper": doc["dp_gap_upper"] / 100, "dp_gap_lower": doc["dp_gap_lower"] * 1.01}


def _mutated(value, key: str):
    """A changed value of the same kind (arrays: one entry moved)."""
    if isinstance(value, list):
        out = copy.deepcopy(value)
        if key == "inputs.points_m":
            out[40][0] += 0.01
        elif key.startswith("inputs.geometry."):
            out[40] *= 1.001
        elif key == "box.lo":
            out[0] = 1.0
        else:
            k = int(np.argmax(np.abs(np.array([0.0 if v is None else v for v in out], dtype=float))))
            out[k] = -out[k] if key == "dual" else out[k] * (0.5 if key == "box.hi" else 1.01)
        return out
    if isinstance(value, bool):
        return not value
    if isinstance(value, str):
        return {"free": "at_most", "time": "max"}.get(value, value + "-tampered")
    if isinstance(value, (int, float)):
        return value * 1.5 + 0.25
    return 12.5  # a field that was None


def test_every_field_is_accounted_for(lap_doc):
    _, doc = lap_doc
    other = _CLAIMS["max"]
    leaves = set()

    def walk(node, prefix):
        if isinstance(node, dict) and prefix not in ("inputs.car", "inputs.options"):
            for k, v in node.items():
                walk(v, f"{prefix}.{k}" if prefix else k)
        elif isinstance(node, dict):
            leaves.update(f"{prefix}.{k}" for k in node)
        else:
            leaves.add(prefix)

    walk(doc, "")
    assert leaves == {k for k in FIELDS if k not in other}


@pytest.fixture(scope="module")
def given_line_doc(tmp_path_factory) -> dict:
    """A line taken as given (no resampling): its rows come from its points (three-point geometry)."""
    path = tmp_path_factory.mktemp("certfile") / "given.cert.json"
    assert main(["certify", *LAP_FLAGS[:-2], "--out", str(path)]) == 0
    return json.loads(path.read_text())


@pytest.mark.parametrize("which", ["resampled", "given"])
def test_each_field_tampered_is_rejected_naming_it_unless_it_is_provenance(lap_doc, given_line_doc, which):
    doc = lap_doc[1] if which == "resampled" else given_line_doc
    assert (doc["inputs"]["geometry"] is None) == (which == "given")
    assert roles(doc)["inputs.points_m"] == ("provenance" if which == "resampled" else "rows")
    assert _outcome(doc)[0]
    stronger = _stronger_claims(doc)
    for key, role in roles(doc).items():
        if which == "given" and key.startswith(("inputs.geometry.", "inputs.resampling.")):
            continue
        if key in _CLAIMS["max"]:
            continue
        bad = copy.deepcopy(doc)
        _set(bad, key, stronger[key] if role == "claim" else _mutated(_get(doc, key), key))
        ok, message = _outcome(bad)
        if role == "provenance":
            # a name or a note of origin: enters no row and no claim (docs/certificates.md)
            assert ok, (key, message)
            continue
        assert not ok, (key, message)
        names = [key.split(".")[-1]] + (["fingerprint"] if role == "rows" else [])
        names += ["'inputs'"] if key.startswith("inputs.") and role == "rows" else []  # a value the model rejects
        names += list(_CLAIMS["max"]) if key == "kind" else []  # the other kind's claims are missing
        names += ["lap_time_lower_s"] if key == "dual" else []  # a dual still in K* that proves less
        assert any(name in message for name in names), (key, message)


def test_the_issues_hand_edits_are_rejected(lap_doc, tmp_path, capsys):
    path, doc = lap_doc
    edits = {"dp_gap_upper": 1e-6, "dp_gap_lower": 6e-2, "dp_lap_time_s": 11.0, "width_rel": 1e-12}
    for key, value in edits.items():
        bad = tmp_path / f"{key}.json"
        bad.write_text(json.dumps({**doc, key: value}))
        assert main(["verify", str(bad)]) == 1, key
        out = capsys.readouterr().out
        assert key in out and out.count("\n") == 1, out
    # fields that entered no row are no longer part of the format: one line, exit 2, naming them
    for key, value in (("inputs.closed", False), ("inputs.car.drag_coeff_kg_per_m", 5.0)):
        bad_doc = copy.deepcopy(doc)
        _set(bad_doc, key, value)
        bad = tmp_path / "extra.json"
        bad.write_text(json.dumps(bad_doc))
        assert main(["verify", str(bad)]) == 2
        err = capsys.readouterr().err
        assert key in err and err.count("\n") == 1, err
    bad_doc = copy.deepcopy(doc)
    bad_doc["inputs"]["resampling"]["points"] = 100000
    bad.write_text(json.dumps(bad_doc))
    assert main(["verify", str(bad)]) == 1
    assert "resampling.points" in capsys.readouterr().out


def test_a_weaker_claim_is_still_proven(lap_doc):
    _, doc = lap_doc
    weaker = {**doc, "dp_gap_lower": doc["dp_gap_lower"] / 2, "dp_gap_upper": doc["dp_gap_upper"] * 2,
              "width_rel": doc["width_rel"] * 10}
    assert _outcome(weaker)[0]
    lower = doc["lap_time_lower_s"] - 1.0
    wider = {**doc, "lap_time_lower_s": lower, "width_rel": doc["lap_time_upper_s"] / lower - 1}
    assert _outcome(wider)[0]


@pytest.mark.parametrize("key,value", [("speed_unit_mps", -1), ("speed_unit_mps", "fast"), ("kind", "min"),
                                       ("format", "apexdp-certificate/1"), ("dual", "none")])
def test_a_field_out_of_its_domain_is_one_line_and_exit_2(lap_doc, tmp_path, capsys, key, value):
    _, doc = lap_doc
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({**doc, key: value}))
    assert main(["verify", str(bad)]) == 2  # a numpy warning here would raise (pytest: error::RuntimeWarning)
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and ("format" if key == "format" else key) in err, err


# --- the binary form -------------------------------------------------------------------------------------------
def _npz_with(src: Path, dst: Path, member: str, write) -> None:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for name in zin.namelist():
            if name == member:
                with zout.open(name, "w") as fh:
                    write(fh)
            else:
                zout.writestr(name, zin.read(name))


@pytest.fixture(scope="module")
def lap_npz(lap_doc, tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("npz") / "cherry.cert.npz"
    assert main(["certify", *LAP_FLAGS, "--out", str(path)]) == 0
    return path


def test_the_npz_form_holds_the_same_document(lap_doc, lap_npz, tmp_path):
    _, doc = lap_doc
    assert certify.verify(certify.read(lap_npz), "npz").ok  # written by apexdp certify --out x.npz
    same = tmp_path / "same.npz"
    certify.write(same, doc)
    assert certify.verify(certify.read(same), "npz").ok
    with zipfile.ZipFile(same) as zf:
        inner = json.loads(zf.read("document.json"))  # the claims, readable without numpy
        assert set(zf.namelist()) == {"document.json", *(f"{k}.npy" for k in ARRAY_FIELDS)}
    assert inner["format"] == FORMAT
    for key in ("lap_time_lower_s", "lap_time_upper_s", "dp_gap_lower", "dp_gap_upper", "fingerprint"):
        assert inner[key] == doc[key]
    arrays = np.load(same, allow_pickle=False)
    np.testing.assert_array_equal(arrays["dual.npy"], np.array(doc["dual"]))
    np.testing.assert_array_equal(arrays["inputs.points_m.npy"], np.array(doc["inputs"]["points_m"]))


def test_an_npz_array_of_the_wrong_size_is_refused_before_it_is_read(lap_npz, tmp_path, capsys):
    bad = tmp_path / "short.npz"
    _npz_with(lap_npz, bad, "dual.npy", lambda fh: np.lib.format.write_array(fh, np.zeros(7)))
    assert main(["verify", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "'dual'" in err and "rebuilt rows need" in err
    # a header promising the right shape over fewer bytes: the member's size gives it away
    rows_needed = np.load(lap_npz)["dual.npy"].shape

    def lying(fh):
        np.lib.format.write_array_header_1_0(fh, {"descr": "<f8", "fortran_order": False, "shape": rows_needed})
        fh.write(b"\0" * 8)

    _npz_with(lap_npz, bad, "dual.npy", lying)
    assert main(["verify", str(bad)]) == 2
    assert "bytes" in capsys.readouterr().err


class _Payload:
    def __reduce__(self):
        return (os.system, (f"touch {MARKER}",))


MARKER = Path("/tmp/apexdp-unpickled-marker")


def test_an_npz_never_unpickles(lap_npz, tmp_path, capsys):
    MARKER.unlink(missing_ok=True)
    bad = tmp_path / "pickle.npz"
    _npz_with(lap_npz, bad, "feasible_b.npy",
              lambda fh: np.lib.format.write_array(fh, np.array([_Payload()], dtype=object), allow_pickle=True))
    assert main(["verify", str(bad)]) == 2
    assert "feasible_b" in capsys.readouterr().err
    assert not MARKER.exists()


# --- written whole or not at all -------------------------------------------------------------------------------
KILLER = """
import os, signal, sys
from pathlib import Path
real = Path.write_text
def half_then_die(self, text, *args, **kwargs):
    with open(self, "w") as fh:
        fh.write(text[: len(text) // 2])
        fh.flush()
    os.kill(os.getpid(), signal.SIGKILL)
Path.write_text = half_then_die
from apexdp_opt.outfiles import write_text
write_text(Path(sys.argv[1]), "new " * 1000)
"""


def test_a_writer_killed_mid_file_leaves_the_old_file_intact(tmp_path):
    target = tmp_path / "summary.json"
    target.write_text("old and whole")
    done = subprocess.run([sys.executable, "-c", KILLER, str(target)], cwd=REPO, capture_output=True, timeout=120)
    assert done.returncode == -signal.SIGKILL
    assert target.read_text() == "old and whole"
    from apexdp_opt.outfiles import write_text
    write_text(target, "new " * 1000)
    assert target.read_text() == "new " * 1000


def test_a_certificate_overwritten_by_a_killed_writer_survives(lap_doc, tmp_path):
    path, doc = lap_doc
    target = tmp_path / "kept.cert.json"
    target.write_text(path.read_text())
    code = KILLER.replace('write_text(Path(sys.argv[1]), "new " * 1000)',
                          "import json\nfrom apexdp_opt import certify\n"
                          "certify.write(Path(sys.argv[1]), json.loads(Path(sys.argv[2]).read_bytes()))")
    done = subprocess.run([sys.executable, "-c", code, str(target), str(path)], cwd=REPO, capture_output=True,
                          timeout=120)
    assert done.returncode == -signal.SIGKILL, done.stderr
    assert certify.verify(certify.read(target)).ok


def test_certify_writes_no_file_when_nothing_is_proven(tmp_path, monkeypatch, capsys):
    """A proof that fails (here: its dual replaced by NaN) is reported with its reason, exit 1, and
    no file is written (an unverified certificate could not be re-checked: verify would refuse it)."""
    import dataclasses

    import apexdp_opt.cli as cli

    real = cli.solve

    def broken(problem, method, kind):
        res = real(problem, method, kind)
        proof = res.extras["proof"]
        bad = certify.prove(problem, __import__("apexdp_opt.formulations.conic", fromlist=["build"]).build(
            problem, kind, proof.unit_mps), np.full_like(proof.dual, np.nan), {"dp": proof.feasible_b * proof.unit_mps ** 2},
            proof.dp_value, proof.solver_status)
        return dataclasses.replace(res, extras={**res.extras, "proof": bad})

    monkeypatch.setattr(cli, "solve", broken)
    out = tmp_path / "none.cert.json"
    assert main(["certify", *LAP_FLAGS[:-2], "--out", str(out)]) == 1
    printed = capsys.readouterr().out
    assert "no certificate written" in printed and not out.exists()


@pytest.mark.parametrize("dtype", ["<i8", ">f8"])
def test_an_npz_array_of_another_type_is_refused(lap_npz, tmp_path, capsys, dtype):
    """The right shape and byte count, but not little-endian float64: refused, never reinterpreted."""
    shape = np.load(lap_npz)["feasible_b.npy"].shape
    bad = tmp_path / "typed.npz"
    _npz_with(lap_npz, bad, "feasible_b.npy", lambda fh: np.lib.format.write_array(fh, np.ones(shape, dtype=dtype)))
    assert main(["verify", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "'feasible_b'" in err and "dtype" in err


def test_an_npz_with_another_member_or_an_oversized_line_is_refused_unread(lap_npz, tmp_path, capsys):
    extra = tmp_path / "extra.npz"
    with zipfile.ZipFile(lap_npz) as zin, zipfile.ZipFile(extra, "w") as zout:
        for name in zin.namelist():
            zout.writestr(name, zin.read(name))
        zout.writestr("payload.pkl", b"not read")
    assert main(["verify", str(extra)]) == 2
    assert "payload.pkl" in capsys.readouterr().err

    def huge(fh):  # a header promising 3·10^7 points over a few bytes: refused by its shape first
        np.lib.format.write_array_header_1_0(fh, {"descr": "<f8", "fortran_order": False, "shape": (30_000_000, 2)})
        fh.write(b"\0" * 16)

    big = tmp_path / "big.npz"
    _npz_with(lap_npz, big, "inputs.points_m.npy", huge)
    assert main(["verify", str(big)]) == 2
    assert "n <= 20000000" in capsys.readouterr().err


def test_a_format_2_file_is_read_as_a_line_without_its_own_geometry(given_line_doc, lap_doc):
    """Format 2 is format 3 without inputs.geometry (every line's geometry from its points): still
    verified; a format 2 file carrying a geometry is not of its format."""
    old = copy.deepcopy(given_line_doc)
    old["format"] = "apexdp-certificate/2"
    del old["inputs"]["geometry"]
    assert _outcome(old)[0]
    resampled_old = copy.deepcopy(lap_doc[1])
    resampled_old["format"] = "apexdp-certificate/2"
    ok, message = _outcome(resampled_old)
    assert not ok and "inputs.geometry" in message and "not part of" in message
    missing = copy.deepcopy(given_line_doc)
    del missing["inputs"]["geometry"]
    ok, message = _outcome(missing)
    assert not ok and "'inputs.geometry' is missing" in message


@pytest.mark.parametrize("key, value, fragment", [
    ("inputs.geometry.curvature_per_m", -0.01, "geometry field 'curvature_per_m' entry 7: must be finite and >= 0"),
    ("inputs.geometry.segment_length_m", None, "geometry field 'segment_length_m' entry 7: must be a finite length"),
    ("inputs.geometry.segment_length_m", "short", "has 399 entries")])
def test_a_geometry_out_of_its_domain_is_refused_naming_the_entry(lap_doc, key, value, fragment):
    bad = copy.deepcopy(lap_doc[1])
    arr = _get(bad, key)
    if value == "short":
        del arr[-1]
    else:
        arr[7] = value
    with pytest.raises(certify.CertificateError, match=fragment.replace("(", r"\(").replace(")", r"\)")):
        certify.verify(bad, "test")


def test_certify_reports_a_file_whose_recheck_fails(tmp_path, monkeypatch, capsys):
    """The certify command's verdict is the re-check of the file it wrote, not the solve's own proof:
    a re-check that fails (verify replaced by one that rejects) gives exit 1 and verified and
    certified false in the record, though the solve's certificate was certified."""
    monkeypatch.setattr(certify, "verify", lambda doc, where: certify.Verdict(False, "rejected for the test"))
    assert main(["certify", *LAP_FLAGS, "--out", str(tmp_path / "c.cert.json"), "--json"]) == 1
    rec = json.loads(capsys.readouterr().out)
    assert rec["verified"] is False and rec["certified"] is False and rec["message"] == "rejected for the test"
