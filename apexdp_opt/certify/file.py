"""The certificate file (one self-contained JSON document) and the checker that re-verifies it from
its inputs, importing no solver."""
from __future__ import annotations

import gzip
import hashlib
import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ApexError
from ..outfiles import write_text, write_with
from ..formulations.conic import ConicProblem, build
from ..model import CarConfig, SpeedOptions, SpeedProblem, Track, build_problem, json_safe
from .proof import Certificate, proven_bounds

FORMAT = "apexdp-certificate/1"

class CertificateError(ApexError):
    """A certificate file that cannot be read or does not describe a problem."""


def fingerprint(conic: ConicProblem) -> str:
    """SHA-256 of the exact arrays (q, A, h, cones): the rows a certificate was made for."""
    a = conic.a.tocsc()
    a.sort_indices()
    digest = hashlib.sha256()
    for arr in (conic.q, a.indptr.astype(np.int64), a.indices.astype(np.int64), a.data, conic.h):
        digest.update(np.ascontiguousarray(arr).tobytes())
    digest.update(json.dumps([conic.kind, conic.unit_mps, conic.cones]).encode())
    return digest.hexdigest()


def _inputs(problem: SpeedProblem, surface_grip: float, resampling: dict[str, Any] | None) -> dict[str, Any]:
    return {"track_name": problem.track_name, "points_m": problem.xy_m.tolist(), "closed": problem.closed,
            "surface_grip": surface_grip, "car": asdict(problem.car), "options": asdict(problem.options),
            "resampling": resampling}


def document(problem: SpeedProblem, cert: Certificate, surface_grip: float, version: str,
             resampling: dict[str, Any] | None = None) -> dict[str, Any]:
    """The certificate as one self-contained JSON document (arrays as lists)."""
    conic = build(problem, cert.kind, cert.unit_mps)
    return {"format": FORMAT, "package_version": version, "kind": cert.kind,
            "inputs": _inputs(problem, surface_grip, resampling), "speed_unit_mps": cert.unit_mps,
            "fingerprint": fingerprint(conic), "dual": cert.dual.tolist(),
            "box": {"lo": json_safe(cert.box_lo), "hi": [None if math.isinf(v) else v for v in cert.box_hi.tolist()]},
            "feasible_b": cert.feasible_b.tolist(), "feasible_source": cert.feasible_source,
            **{k: v for k, v in cert.claims().items() if k not in ("verified", "certified")}}


def write(path: Path, doc: dict[str, Any]) -> None:
    """Write a certificate document (gzip when the name ends in .gz)."""
    text = json.dumps(json_safe(doc), allow_nan=False)
    if path.suffix == ".gz":
        write_with(path, lambda tmp: tmp.write_bytes(gzip.compress(text.encode("utf-8"), mtime=0)))
    else:
        write_text(path, text)


def read(path: Path) -> dict[str, Any]:
    """A certificate document; CertificateError naming the file when it cannot be read."""
    try:
        if path.suffix == ".gz":
            with gzip.open(path, "rt", encoding="utf-8") as fh:
                doc = json.load(fh)
        else:
            doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError, EOFError) as exc:
        raise CertificateError(f"{path}: cannot read a certificate: {exc}") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise CertificateError(f"{path}: not an {FORMAT} document (field 'format')")
    return doc


@dataclass(frozen=True)
class Verdict:
    """The checker's answer: `ok` when the file proves its claimed bounds; `message` says which
    bound fails and by how much, or what was proven."""

    ok: bool
    message: str
    lower: float = math.nan
    upper: float = math.nan


def problem_of(doc: dict[str, Any], where: str) -> SpeedProblem:
    try:
        inp = doc["inputs"]
        track = Track(inp["track_name"], np.array(inp["points_m"], dtype=float), surface_grip=float(inp["surface_grip"]),
                      closed=bool(inp["closed"]))
        return build_problem(CarConfig(**inp["car"]), track, SpeedOptions(**inp["options"]))
    except (KeyError, TypeError, ValueError) as exc:
        raise CertificateError(f"{where}: field 'inputs': {exc}") from None


def _array(doc: dict[str, Any], key: str, size: int, where: str, none_as: float = math.nan) -> np.ndarray:
    try:
        value = doc[key] if "." not in key else doc[key.split(".")[0]][key.split(".")[1]]
        out = np.array([none_as if v is None else v for v in value], dtype=float)
    except (KeyError, TypeError, ValueError) as exc:
        raise CertificateError(f"{where}: field {key!r}: {exc}") from None
    if out.shape != (size,):
        raise CertificateError(f"{where}: field {key!r} has {out.size} entries, the rebuilt rows need {size}")
    return out


def verify(doc: dict[str, Any], where: str = "certificate") -> Verdict:
    """Re-check a certificate document from its inputs: rebuild the rows, check the fingerprint, the
    feasible profile, the box and the dual's cone membership, recompute both sides, and compare
    them with the claims. Raises CertificateError when the document does not describe a problem."""
    kind = doc.get("kind")
    if kind not in ("time", "max"):
        raise CertificateError(f"{where}: field 'kind' must be 'time' or 'max', got {kind!r}")
    problem = problem_of(doc, where)
    try:
        unit = float(doc["speed_unit_mps"])
    except (KeyError, TypeError, ValueError) as exc:
        raise CertificateError(f"{where}: field 'speed_unit_mps': {exc}") from None
    conic = build(problem, kind, unit)
    if doc.get("fingerprint") != fingerprint(conic):
        return Verdict(False, "the rows rebuilt from the inputs differ from those the certificate was made for "
                              "(fingerprint mismatch)")
    total, rows = conic.columns["total"], conic.a.shape[0]
    y = _array(doc, "dual", rows, where)
    b = _array(doc, "feasible_b", problem.n, where)
    lo = _array(doc, "box.lo", total, where, -math.inf)
    hi = _array(doc, "box.hi", total, where, math.inf)
    lower, upper, failure, _, _ = proven_bounds(problem, conic, y, b, (lo, hi))
    if failure:
        return Verdict(False, failure)
    names = ("lap_time_lower_s", "lap_time_upper_s", "s") if kind == "time" else (
        "initial_speed_lower_mps", "initial_speed_upper_mps", "m/s")
    try:
        claim_lo, claim_hi = float(doc[names[0]]), float(doc[names[1]])
    except (KeyError, TypeError, ValueError) as exc:
        raise CertificateError(f"{where}: claims {names[0]}, {names[1]}: {exc}") from None
    if claim_lo > lower:
        return Verdict(False, f"{names[0]} = {claim_lo!r} {names[2]} is not proven: the dual proves only {lower!r} "
                              f"(short by {claim_lo - lower:.3g} {names[2]})", lower, upper)
    if claim_hi < upper:
        return Verdict(False, f"{names[1]} = {claim_hi!r} {names[2]} is not proven: the feasible profile proves only "
                              f"{upper!r} (over by {upper - claim_hi:.3g} {names[2]})", lower, upper)
    return Verdict(True, f"proven: {claim_lo!r} <= optimum <= {claim_hi!r} {names[2]} (width {claim_hi / claim_lo - 1:.3g})",
                   lower, upper)
