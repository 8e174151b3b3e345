"""The certificate file and the checker that re-verifies it from its inputs, importing no solver.

Two forms of one document: JSON (gzip when the name ends in .gz), and for large problems `.npz`, a
zip holding `document.json` (every field but the arrays, plain JSON) and one float64 `.npy` member
per array field (`FIELDS`' "array" entries). Both are read as data only: no pickle, every size
checked against what the rebuilt rows need before anything large is allocated."""
from __future__ import annotations

import gzip
import json
import math
import zipfile
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ApexError
from ..outfiles import write_text, write_with
from ..formulations.conic import build
from ..geometry import LineGeometry
from ..model import CarConfig, SpeedOptions, SpeedProblem, Track, build_problem, json_safe, json_safe_dict
from .proof import Certificate, dp_value, fingerprint, gap_interval, proven_bounds

FORMAT = "apexdp-certificate/3"
# format 2 is format 3 without inputs.geometry (every line's geometry from its points): still read
READABLE = (FORMAT, "apexdp-certificate/2")
GEOMETRY_FIELDS = ("inputs.geometry.segment_length_m", "inputs.geometry.curvature_per_m")

# What each field of a certificate is to the checker (docs/certificates.md lists them):
#   rows        enters the rows rebuilt from the inputs, so the fingerprint: any change is caught there
#   claim       a claim that verify re-derives from the proof and the inputs (one no stronger than proven)
#   proof       the proof itself (dual vector, box, feasible profile): checked row by row
#   checked     consistent with the fields that enter the rows, or rejected
#   provenance  enters no row and no claim: a name, or a note of where the file came from
CAR_FIELDS = ("car", "tires", "spoiler", "mass_kg", "tire_grip_total", "braking_decel_mps2", "accel_mps2",
              "downforce_coeff_kg_per_m")  # CarConfig's width, drag and power enter no row: not in the format
_CLAIMS = {"time": ("lap_time_lower_s", "lap_time_upper_s", "dp_lap_time_s"),
           "max": ("initial_speed_lower_mps", "initial_speed_upper_mps", "dp_initial_speed_mps")}
FIELDS: dict[str, str] = {
    "format": "checked", "package_version": "provenance", "kind": "rows", "speed_unit_mps": "rows",
    "fingerprint": "checked", "dual": "proof", "box.lo": "proof", "box.hi": "proof", "feasible_b": "proof",
    "feasible_source": "provenance", "solver_status": "provenance", "width_rel": "claim", "dp_gap_lower": "claim",
    "dp_gap_upper": "claim", **{name: "claim" for names in _CLAIMS.values() for name in names},
    "inputs.track_name": "provenance", "inputs.points_m": "rows", "inputs.surface_grip": "rows",
    **{name: "rows" for name in GEOMETRY_FIELDS},
    **{f"inputs.car.{k}": ("provenance" if k in ("car", "tires", "spoiler") else "rows") for k in CAR_FIELDS},
    **{f"inputs.options.{f.name}": "rows" for f in fields(SpeedOptions)},
    "inputs.resampling.points": "checked", "inputs.resampling.source": "provenance"}


def _has_geometry(doc: dict[str, Any]) -> bool:
    """The document's line carries its own geometry (inputs.geometry not null)."""
    return isinstance(doc.get("inputs"), dict) and doc["inputs"].get("geometry") is not None


def roles(doc: dict[str, Any]) -> dict[str, str]:
    """FIELDS for one document: where it carries a geometry (a resampled line: the spline's
    lengths and curvature), the points enter no row, only the check that they form a drivable line,
    so they are provenance there."""
    return {**FIELDS, "inputs.points_m": "provenance"} if _has_geometry(doc) else FIELDS


ARRAY_FIELDS = ("inputs.points_m", *GEOMETRY_FIELDS, "dual", "box.lo", "box.hi", "feasible_b")
# A DP claim is accepted within this of the checker's own DP (relative for the DP's value, absolute
# for its gap): the same compiled code on another processor may round differently (FMA contraction)
DP_REPRODUCED = 1e-12
MAX_POINTS = 20_000_000  # a points array beyond this is refused before it is read (320 MB)
MAX_JSON_BYTES = 2 ** 31  # a JSON certificate (or document.json) beyond this is refused unread


class CertificateError(ApexError):
    """A certificate file that cannot be read or does not describe a problem (one line, exit 2)."""


def _inputs(problem: SpeedProblem, surface_grip: float, resampling: dict[str, Any] | None) -> dict[str, Any]:
    options = asdict(problem.options)
    if problem.options.start == "free":
        options["initial_speed_mps"] = None  # no row uses it
    car = asdict(problem.car)
    geometry = ({"segment_length_m": problem.segment_length_m, "curvature_per_m": problem.curvature_per_m}
                if problem.curve_geometry else None)
    return {"track_name": problem.track_name, "points_m": problem.xy_m, "geometry": geometry,
            "surface_grip": surface_grip, "car": {k: car[k] for k in CAR_FIELDS}, "options": options,
            "resampling": resampling}


def document(problem: SpeedProblem, cert: Certificate, surface_grip: float, version: str,
             resampling: dict[str, Any] | None = None) -> dict[str, Any]:
    """The certificate as one self-contained document (arrays as numpy arrays; `write` renders
    them). `resampling`: None, or {"points": n, "source": where the line was resampled from}."""
    return {"format": FORMAT, "package_version": version, "kind": cert.kind,
            "inputs": _inputs(problem, surface_grip, resampling), "speed_unit_mps": cert.unit_mps,
            "fingerprint": cert.fingerprint, "dual": cert.dual, "box": {"lo": cert.box_lo, "hi": cert.box_hi},
            "feasible_b": cert.feasible_b, "feasible_source": cert.feasible_source,
            **{k: v for k, v in cert.claims().items() if k not in ("verified", "certified")}}


def _get(doc: dict[str, Any], key: str) -> Any:
    for part in key.split("."):
        doc = doc[part]
    return doc


def _set(doc: dict[str, Any], key: str, value: Any) -> None:
    *parents, last = key.split(".")
    for part in parents:
        doc = doc[part]
    doc[last] = value


def _array_fields(doc: dict[str, Any]) -> tuple[str, ...]:
    """The array fields a document has: ARRAY_FIELDS, the geometry's only when it carries one."""
    given = _has_geometry(doc)
    return tuple(k for k in ARRAY_FIELDS if given or k not in GEOMETRY_FIELDS)


def _without_arrays(doc: dict[str, Any]) -> dict[str, Any]:
    """document.json of an .npz: every field but the arrays (a given geometry is an empty object
    there, its arrays members of their own)."""
    rest = {k: v for k, v in doc.items() if k not in ("inputs", "box", "dual", "feasible_b")}
    inputs = {k: v for k, v in doc["inputs"].items() if k != "points_m"}
    if inputs.get("geometry") is not None:
        inputs["geometry"] = {}
    return json_safe_dict({**rest, "inputs": inputs})


def write(path: Path, doc: dict[str, Any]) -> None:
    """Write a certificate document: .npz (binary), .gz (gzip JSON) or JSON; whole or not at all."""
    path = Path(path)
    if path.suffix == ".npz":
        def npz(tmp: Path) -> None:
            with zipfile.ZipFile(tmp, "w", zipfile.ZIP_STORED, allowZip64=True) as zf:
                zf.writestr("document.json", json.dumps(_without_arrays(doc), allow_nan=False))
                for key in _array_fields(doc):
                    value = _get(doc, key)
                    if isinstance(value, list):  # a document read from JSON: null is an infinite box side
                        value = [(-math.inf if key == "box.lo" else math.inf) if v is None else v for v in value]
                    with zf.open(f"{key}.npy", "w", force_zip64=True) as fh:
                        np.lib.format.write_array(fh, np.ascontiguousarray(value, dtype="<f8"), allow_pickle=False)
        write_with(path, npz)
        return
    text = json.dumps(json_safe(doc), allow_nan=False)
    if path.suffix == ".gz":
        write_with(path, lambda tmp: tmp.write_bytes(gzip.compress(text.encode("utf-8"), compresslevel=6, mtime=0)))
    else:
        write_text(path, text)


@dataclass(frozen=True)
class _Member:
    """An array of a .npz certificate, read only once its size is known to be what the rows need."""

    path: Path
    name: str

    def load(self, shape: tuple[int, ...] | None, where: str, key: str) -> np.ndarray:
        """The float64 array; CertificateError naming `key` unless it has `shape` (None: any (n, 2)
        with n <= MAX_POINTS) and the member's size is exactly that array's."""
        with zipfile.ZipFile(self.path) as zf, zf.open(self.name) as fh:
            size = zf.getinfo(self.name).file_size
            try:
                version = np.lib.format.read_magic(fh)
                reader = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
                got, fortran, dtype = reader(fh)
            except ValueError as exc:
                raise CertificateError(f"{where}: field {key!r}: not a .npy array ({exc})") from None
            header = fh.tell()
            if dtype != np.dtype("<f8") or fortran:
                raise CertificateError(f"{where}: field {key!r}: dtype {dtype} (order {'F' if fortran else 'C'}), "
                                       "expected little-endian float64 in C order")
            if shape is None:
                if len(got) != 2 or got[1] != 2 or not 0 < got[0] <= MAX_POINTS:
                    raise CertificateError(f"{where}: field {key!r}: shape {got}, expected (n, 2) with n <= {MAX_POINTS}")
            elif got != shape:
                raise CertificateError(f"{where}: field {key!r} has shape {got}, the rebuilt rows need {shape}")
            count = int(np.prod(got))
            if size != header + 8 * count:
                raise CertificateError(f"{where}: field {key!r}: member holds {size} bytes, its header says "
                                       f"{header + 8 * count}")
            return np.frombuffer(fh.read(8 * count), dtype="<f8").reshape(got).copy()


def _read_json(data: bytes, where: str) -> Any:
    try:
        return json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:
        raise CertificateError(f"{where}: not a JSON document: {exc}") from None


def read(path: Path) -> dict[str, Any]:
    """A certificate document (arrays of a .npz still unread: verify reads them once the rows give
    their sizes); CertificateError naming the file when it cannot be read."""
    path = Path(path)
    try:
        if path.suffix == ".npz":
            with zipfile.ZipFile(path) as zf:
                names = set(zf.namelist())
                if "document.json" not in names:
                    raise CertificateError(f"{path}: a .npz certificate holds a document.json; got "
                                           f"{', '.join(sorted(names))}")
                if zf.getinfo("document.json").file_size > MAX_JSON_BYTES:
                    raise CertificateError(f"{path}: document.json is over {MAX_JSON_BYTES} bytes")
                doc = _read_json(zf.read("document.json"), str(path))
                inputs = doc.get("inputs") if isinstance(doc, dict) else None
                if isinstance(inputs, dict) and inputs.get("geometry") not in (None, {}):
                    raise CertificateError(f"{path}: field 'inputs.geometry' of document.json must be null or {{}} "
                                           "(its arrays are members of their own)")
                arrays = _array_fields(doc) if isinstance(doc, dict) else ARRAY_FIELDS
                want = {"document.json", *(f"{k}.npy" for k in arrays)}
                if names != want:
                    raise CertificateError(f"{path}: a .npz certificate holds exactly {', '.join(sorted(want))}; "
                                           f"got {', '.join(sorted(names))}")
            if isinstance(doc, dict) and isinstance(doc.get("inputs"), dict) and isinstance(doc.get("box", {}), dict):
                doc.setdefault("box", {})
                for key in arrays:
                    _set(doc, key, _Member(path, f"{key}.npy"))
        elif path.suffix == ".gz":
            with gzip.open(path, "rb") as fh:
                data = fh.read(MAX_JSON_BYTES + 1)
            if len(data) > MAX_JSON_BYTES:
                raise CertificateError(f"{path}: over {MAX_JSON_BYTES} bytes uncompressed")
            doc = _read_json(data, str(path))
        else:
            if path.stat().st_size > MAX_JSON_BYTES:
                raise CertificateError(f"{path}: over {MAX_JSON_BYTES} bytes")
            doc = _read_json(path.read_bytes(), str(path))
    except (OSError, EOFError, zipfile.BadZipFile, gzip.BadGzipFile) as exc:
        raise CertificateError(f"{path}: cannot read a certificate: {exc}") from None
    if not isinstance(doc, dict) or doc.get("format") not in READABLE:
        got = doc.get("format") if isinstance(doc, dict) else None
        raise CertificateError(f"{path}: not an {FORMAT} document (field 'format' is {got!r}"
                               + ("; format 1 files are no longer accepted: certify again" if got == "apexdp-certificate/1"
                                  else "") + ")")
    return doc


@dataclass(frozen=True)
class Verdict:
    """The checker's answer: `ok` when the file proves its claimed bounds; `message` says which
    bound fails and by how much, or what was proven."""

    ok: bool
    message: str
    lower: float = math.nan
    upper: float = math.nan


def _check_keys(doc: dict[str, Any], kind: str, where: str) -> None:
    """Every field of FIELDS for this kind present, and no other (CertificateError naming one)."""
    other = _CLAIMS["max" if kind == "time" else "time"]
    want = {k for k in FIELDS if k not in other}
    inputs: dict[str, Any] = doc["inputs"] if isinstance(doc.get("inputs"), dict) else {}
    if inputs.get("resampling") is None:
        want -= {"inputs.resampling.points", "inputs.resampling.source"}
        want.add("inputs.resampling")
    if not _has_geometry(doc) or doc.get("format") != FORMAT:  # format 2 has no such field
        want -= set(GEOMETRY_FIELDS)
        if doc.get("format") == FORMAT:
            want.add("inputs.geometry")

    def leaves(node: Any, prefix: str) -> set[str]:
        if isinstance(node, dict) and prefix not in ("inputs.car", "inputs.options") and node:
            return set().union(*(leaves(v, f"{prefix}.{k}" if prefix else k) for k, v in node.items()))
        if isinstance(node, dict) and prefix in ("inputs.car", "inputs.options"):
            return {f"{prefix}.{k}" for k in node}
        return {prefix}

    got = leaves(doc, "")
    missing, extra = sorted(want - got), sorted(got - want)
    if missing:
        raise CertificateError(f"{where}: field {missing[0]!r} is missing")
    if extra:
        raise CertificateError(f"{where}: field {extra[0]!r} is not part of the {FORMAT} format")


def problem_of(doc: dict[str, Any], where: str) -> SpeedProblem:
    """The problem a certificate document describes (CertificateError naming the field it cannot use)."""
    try:
        inp = doc["inputs"]
        points = inp["points_m"]
        xy = points.load(None, where, "inputs.points_m") if isinstance(points, _Member) else np.array(points, dtype=float)
        if xy.ndim != 2 or xy.shape[1] != 2 or not 0 < len(xy) <= MAX_POINTS:
            raise ValueError(f"points_m must be n <= {MAX_POINTS} rows of (x, y), got shape {xy.shape}")
        options = SpeedOptions(**inp["options"])
        geometry = None
        if inp.get("geometry") is not None:
            closed = bool(options.closed)
            shapes = {"segment_length_m": (len(xy) if closed else len(xy) - 1,), "curvature_per_m": (len(xy),)}
            try:
                arrays = {name: _array(doc, f"inputs.geometry.{name}", shape[0], where) for name, shape in shapes.items()}
            except CertificateError as exc:  # the sizes follow from the points and inputs.options.closed
                raise CertificateError(f"{exc} ({len(xy)} points, inputs.options.closed = {closed})") from None
            geometry = LineGeometry(arrays["segment_length_m"], arrays["curvature_per_m"], closed)
        track = Track(str(inp["track_name"]), xy, surface_grip=float(inp["surface_grip"]), geometry=geometry)
        return build_problem(CarConfig(**inp["car"]), track, options)
    except (KeyError, TypeError, ValueError, ApexError) as exc:
        if isinstance(exc, CertificateError):
            raise
        raise CertificateError(f"{where}: field 'inputs': {exc}") from None


def _array(doc: dict[str, Any], key: str, size: int, where: str, none_as: float = math.nan) -> np.ndarray:
    value = _get(doc, key)
    if isinstance(value, _Member):
        return value.load((size,), where, key)
    try:
        if len(value) != size:
            raise CertificateError(f"{where}: field {key!r} has {len(value)} entries, the rebuilt rows need {size}")
        return np.array([none_as if v is None else v for v in value], dtype=float)
    except (TypeError, ValueError) as exc:
        raise CertificateError(f"{where}: field {key!r}: {exc}") from None


def _number(doc: dict[str, Any], key: str, where: str, positive: bool = False) -> float:
    value = _get(doc, key)
    if value is None and not positive:
        return math.inf  # json_safe wrote an infinite bound as null
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise CertificateError(f"{where}: field {key!r} must be a number, got {value!r}") from None
    if positive and not (math.isfinite(out) and out > 0):
        raise CertificateError(f"{where}: field {key!r} must be a finite number > 0, got {value!r}")
    return out


def _consistency(doc: dict[str, Any], problem: SpeedProblem) -> str:
    """'' or the first input field that contradicts the fields entering the rows."""
    options = doc["inputs"]["options"]
    if options.get("start") == "free" and options.get("initial_speed_mps") is not None:
        return "inputs.options.initial_speed_mps is given with start 'free', where no row uses it"
    resampling = doc["inputs"]["resampling"]
    if resampling is not None and resampling.get("points") != problem.n:
        return (f"inputs.resampling.points = {resampling.get('points')!r}, but inputs.points_m holds {problem.n} "
                "points")
    return ""


def verify(doc: dict[str, Any], where: str = "certificate") -> Verdict:
    """Re-check a certificate document from its inputs: rebuild the rows, check the fingerprint, the
    feasible profile, the box and the dual's cone membership, recompute both sides, then re-derive
    every claim (the interval, its width, the DP's value and gap) and reject any that is stronger
    than proven, naming the field. Raises CertificateError when the document does not describe a
    problem (a field missing, unknown or out of its domain)."""
    if doc.get("format") not in READABLE:
        raise CertificateError(f"{where}: field 'format' must be {FORMAT!r}, got {doc.get('format')!r}")
    kind = doc.get("kind")
    if kind not in ("time", "max"):
        raise CertificateError(f"{where}: field 'kind' must be 'time' or 'max', got {kind!r}")
    _check_keys(doc, kind, where)
    unit = _number(doc, "speed_unit_mps", where, positive=True)
    problem = problem_of(doc, where)
    inconsistent = _consistency(doc, problem)
    if inconsistent:
        return Verdict(False, inconsistent)
    conic = build(problem, kind, unit)
    if doc["fingerprint"] != fingerprint(conic):
        return Verdict(False, "field 'fingerprint': the rows rebuilt from the inputs (kind, speed_unit_mps, "
                              "inputs.points_m, inputs.geometry, inputs.surface_grip, inputs.car, inputs.options) differ "
                              "from those the certificate was made for")
    total, rows = conic.columns["total"], conic.a.shape[0]
    y = _array(doc, "dual", rows, where)
    b = _array(doc, "feasible_b", problem.n, where)
    lo = _array(doc, "box.lo", total, where, -math.inf)
    hi = _array(doc, "box.hi", total, where, math.inf)
    lower, upper, failure, _, _ = proven_bounds(problem, conic, y, b, (lo, hi))
    if failure:
        field = next(f for start, f in (("the feasible", "feasible_b"), ("box", "box.lo/box.hi"), ("the dual", "dual"))
                     if failure.startswith(start))
        return Verdict(False, f"field {field!r}: {failure}")
    lo_name, hi_name, dp_name = _CLAIMS[kind]
    unit_name = "s" if kind == "time" else "m/s"
    claim_lo, claim_hi = _number(doc, lo_name, where), _number(doc, hi_name, where)
    if claim_lo > lower:
        return Verdict(False, f"{lo_name} = {claim_lo!r} {unit_name} is not proven: the dual proves only {lower!r} "
                              f"(short by {claim_lo - lower:.3g} {unit_name})", lower, upper)
    if claim_hi < upper:
        return Verdict(False, f"{hi_name} = {claim_hi!r} {unit_name} is not proven: the feasible profile proves only "
                              f"{upper!r} (over by {upper - claim_hi:.3g} {unit_name})", lower, upper)
    width = claim_hi / claim_lo - 1 if claim_lo > 0 and math.isfinite(claim_hi) else math.inf
    claimed_width = _number(doc, "width_rel", where)
    if claimed_width < width - 4 * np.finfo(float).eps:
        return Verdict(False, f"width_rel = {claimed_width!r} is narrower than the claimed interval's {width!r}",
                       lower, upper)
    dp = dp_value(problem, kind)
    claimed_dp = _number(doc, dp_name, where)
    if not abs(claimed_dp - dp) <= DP_REPRODUCED * abs(dp):
        return Verdict(False, f"{dp_name} = {claimed_dp!r} {unit_name}: the DP of these inputs gives {dp!r}",
                       lower, upper)
    gap_lo, gap_hi = gap_interval(kind, dp, lower, upper)  # what the proof implies (the claims may be weaker)
    for name, claimed, proven, stronger in (("dp_gap_lower", _number(doc, "dp_gap_lower", where), gap_lo, 1.0),
                                            ("dp_gap_upper", _number(doc, "dp_gap_upper", where), gap_hi, -1.0)):
        if stronger * (claimed - proven) > DP_REPRODUCED:
            return Verdict(False, f"{name} = {claimed!r} is not proven: the proven interval and the DP give {proven!r}",
                           lower, upper)
    return Verdict(True, f"proven: {claim_lo!r} <= optimum <= {claim_hi!r} {unit_name} (width {width:.3g}); "
                         f"DP {dp!r} {unit_name}, gap in [{gap_lo:.4g}, {gap_hi:.4g}]", lower, upper)
