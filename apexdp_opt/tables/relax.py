"""The proven bracket of a table car's lap (MODEL.md §12), solver-free: the outer convex relaxation
of §12's rows as a conic problem, its box, and the checker of a bracket certificate.

The relaxation (variables b̂ = b / U², r̂ = r / U with U = SPEED_UNIT_MPS, a power of two so that the
scaling is exact, and segment times t [s]; min Σ t):
  b̂_i <= B_i / U²                  B_i >= L_i, proven (tables.cuts.lateral_tops)
  a_k <= c + σ b_i                 a tyre cut at the entry i of segment k (driving column)
  -a_k <= c + σ b_j                a tyre cut at the exit j (braking column)
  a_k <= c + σ r_i                 a machine cut (the same for every segment)
  r_i² <= b_i,  t_k (r_i + r_j) >= 2 d_k      (the time cones of formulations/conic.py)
with a_k = (b_j - b_i)/(2 d_k) + k_d (b_i + b_j)/(2 m). A tyre cut is valid when A(b) <= c + σ b on
[0, B] (A the room at that point, tables.dp.room): then every profile meeting the exact rows meets
the cut, so the relaxation's optimum is a lower bound of the exact discrete lap (each cut is proven
by tables.cuts.cut_sup, re-run by the checker). A machine cut is valid when ax_mach(v) <= c + σ v
on [0, √max B] (in r: r_i <= √b_i at an optimum of the relaxation's exact points, and the cut only
loosens for r_i below √b_i where σ < 0). The float coefficients differ from the exact ones by a
bounded radius; each row's right side is raised by that radius times the box, so the float rows
hold at every exact feasible point. The weak-duality bound over the box then proves T_lower
(certify.bounds.dual_bound); a profile meeting the exact rows, checked in interval arithmetic
(tables.cuts.profile_rows), proves T_upper.
"""
from __future__ import annotations

import gzip
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..certify.bounds import dual_bound, dual_cone_violation
from ..certify.interval import down, up
from ..errors import ApexError, AssetError
from ..formulations.conic import ConicProblem, Rows
from .car import GGV_BRAKE_COLUMN, GGV_COLUMNS, GGV_GUARD_MPS2, MACHINE_COLUMNS, MACHINES_GUARD_MPS2, TableCar, \
    checked_table
from .cuts import ROW_NAMES, cut_sups, lateral_tops, machine_sup, profile_rows
from .dp import solve_tables

SPEED_UNIT_MPS = 64.0  # b̂ = b / 64², r̂ = r / 64: exact scalings
FORMAT = "apexdp-table-bracket/1"
MAX_BYTES = 2 ** 30  # a bracket file beyond this is refused unread
MAX_POINTS = 5_000_000
MAX_CUTS_PER_POINT = 64
MAX_TABLE_ROWS = 100_000
_RADIUS = 8 * 2.0 ** -53  # a coefficient built in <= 4 roundings is within this share of its terms' sum


class BracketError(ApexError):
    """A bracket certificate that cannot be read or does not prove what it claims."""


@dataclass(frozen=True)
class Line:
    """A line for the table rows: |κ| [1/m] and μ per point, segment lengths d [m] (n closed, n - 1
    open), an open line's start ("free" or "at_most" initial_speed_mps; "exactly" has no bracket:
    the DP's lowered profile cannot keep an exact start)."""

    curvature_per_m: np.ndarray
    segment_length_m: np.ndarray
    friction: np.ndarray
    closed: bool
    start: str = "free"
    initial_speed_mps: float | None = None

    @property
    def n(self) -> int:
        return len(self.curvature_per_m)

    def start_bound_sq(self, upward: bool) -> float:
        """The start's bound on b_0 [m²/s²] (inf when none), rounded up (the relaxation's row: looser)
        or down (the check of a profile: stricter)."""
        if self.closed or self.start == "free" or self.initial_speed_mps is None:
            return math.inf
        square = self.initial_speed_mps * self.initial_speed_mps
        return float(up(square) if upward else down(square))


@dataclass(frozen=True)
class Cuts:
    """Tyre cuts A_point(b) <= intercept + slope·b (the braking column where `brake`) and machine
    cuts ax_mach(v) <= machine_intercept + machine_slope·v; [m/s²], slopes per m²/s² and per m/s."""

    point: np.ndarray
    brake: np.ndarray
    slope: np.ndarray
    intercept: np.ndarray
    machine_slope: np.ndarray
    machine_intercept: np.ndarray

    def __len__(self) -> int:
        return len(self.point)


def tops(car: TableCar, line: Line) -> np.ndarray:
    """B_i >= L_i [m²/s²], proven (tables.cuts.lateral_tops)."""
    tv, _, _, ay, _, _ = car.arrays()
    return lateral_tops(line.curvature_per_m, line.friction, car.v_max_mps, tv, ay)


def machine_top(b_top: np.ndarray) -> float:
    """The largest r the box allows [m/s]: where machine cuts must hold."""
    return float(up(math.sqrt(float(np.max(b_top)))))


def invalid_cuts(car: TableCar, line: Line, cuts: Cuts, b_top: np.ndarray) -> str:
    """"" when every cut is proven valid on its range, else which one fails."""
    tv, ax, axb, ay, mv, ma = car.arrays()
    n = line.n
    if len(cuts) and (cuts.point.min() < 0 or cuts.point.max() >= n):
        return f"a cut names a point outside 0..{n - 1}"
    if not (np.all(np.isfinite(cuts.slope)) and np.all(np.isfinite(cuts.intercept))):
        return "a cut's slope or intercept is not finite"
    sups = cut_sups(cuts.point.astype(np.int64), cuts.brake.astype(np.bool_), cuts.slope, cuts.intercept,
                    np.zeros(len(cuts)), line.curvature_per_m, line.friction, b_top, car.exponent, tv, ax, axb, ay)
    bad = np.flatnonzero(~(sups <= cuts.intercept))
    if len(bad):
        k = int(bad[0])
        return (f"cut {k} (point {int(cuts.point[k])}, {'braking' if cuts.brake[k] else 'driving'}) is not proven: "
                f"the room minus the cut reaches {sups[k]:.17g} above its intercept {cuts.intercept[k]:.17g}")
    if len(cuts.machine_slope):
        if not len(mv):
            return "machine cuts without a machine table"
        v_top = machine_top(b_top)
        for k, (s, c) in enumerate(zip(cuts.machine_slope, cuts.machine_intercept, strict=True)):
            if not (math.isfinite(s) and math.isfinite(c) and machine_sup(mv, ma, float(s), v_top) <= c):
                return f"machine cut {k} is not proven on [0, {v_top:.6g}] m/s"
    return ""


def relaxation(car: TableCar, line: Line, cuts: Cuts, b_top: np.ndarray) -> ConicProblem:
    """The outer convex relaxation with these cuts (the module's docstring), as conic rows."""
    n, d = line.n, line.segment_length_m
    m = len(d)
    u, sq = SPEED_UNIT_MPS, SPEED_UNIT_MPS ** 2
    seg = np.arange(m)
    col = {"b": 0, "r": n, "t": 2 * n, "total": 2 * n + m}
    b_hi, r_hi = b_top / sq, up(np.sqrt(b_top)) / u
    # a_k / U² = ci b̂_i + cj b̂_j, ci = -1/(2d) + k_d/(2m), cj = 1/(2d) + k_d/(2m)
    inv, drag = 1.0 / (2.0 * d), car.drag_kg_per_m / (2.0 * car.mass_kg)
    ci, cj = drag - inv, drag + inv
    rows = Rows()
    rows.add("bound", n, [(np.arange(n), np.arange(n), 1.0)], b_hi)
    start = line.start_bound_sq(upward=True)
    if math.isfinite(start):
        rows.add("start", 1, [(np.array([0]), np.array([0]), 1.0)], float(up(start / sq)))
    if len(cuts):
        drive = ~cuts.brake.astype(bool)
        for name, which in (("drive_cuts", drive), ("brake_cuts", ~drive)):
            pt, slope = cuts.point[which].astype(np.int64), cuts.slope[which]
            intercept = cuts.intercept[which]
            # the segment a cut bounds: leaving its point (driving), entering it (braking)
            k = pt if name == "drive_cuts" else (pt - 1) % n
            keep = k < m
            pt, slope, intercept, k = pt[keep], slope[keep], intercept[keep], k[keep]
            i, j = k, (k + 1) % n
            sign = 1.0 if name == "drive_cuts" else -1.0
            own = pt  # the cut's point: i driving, j braking
            c_own = np.where(own == i, sign * ci[k], sign * cj[k]) - slope
            c_other = np.where(own == i, sign * cj[k], sign * ci[k])
            other = np.where(own == i, j, i)
            radius = _RADIUS * (np.abs(inv[k]) + np.abs(drag) + np.abs(slope))
            rhs = up(intercept / sq + up(radius * (b_hi[own] + b_hi[other])))
            local = np.arange(len(pt))
            rows.add(name, len(pt), [(local, own, c_own), (local, other, c_other)], rhs)
    if len(cuts.machine_slope):
        f = len(cuts.machine_slope)
        local = np.arange(m * f)
        kk = np.tile(seg, f)
        ms = np.repeat(cuts.machine_slope, m)
        mc = np.repeat(cuts.machine_intercept, m)
        i, j = kk, (kk + 1) % n
        radius = _RADIUS * (np.abs(inv[kk]) + abs(drag) + np.abs(ms) / u)
        rhs = up(mc / sq + up(radius * (b_hi[i] + b_hi[j] + r_hi[i])))
        rows.add("machine_cuts", m * f, [(local, i, ci[kk]), (local, j, cj[kk]), (local, col["r"] + i, -ms / u)], rhs)
    pts, three = np.arange(n), 3 * np.arange(n)
    rows.add("sqrt", 3 * n, [(three, pts, -1.0), (three + 1, col["r"] + pts, -2.0), (three + 2, pts, -1.0)],
             np.tile([1.0, 0.0, -1.0], n), "soc3")
    # t_k (r̂_i + r̂_j) >= w_k = 2 d_k / U (exact): its 2 √w rounded down only loosens the row
    w = 2.0 * d / u
    root = np.nextafter(2.0 * np.nextafter(np.sqrt(w), 0.0), 0.0)
    i, j, three = seg, (seg + 1) % n, 3 * seg
    rows.add("time", 3 * m, [(three, col["t"] + seg, -1.0), (three, col["r"] + i, -1.0), (three, col["r"] + j, -1.0),
                             (three + 2, col["t"] + seg, -1.0), (three + 2, col["r"] + i, 1.0),
                             (three + 2, col["r"] + j, 1.0)],
             np.column_stack([np.zeros(m), root, np.zeros(m)]).ravel(), "soc3")
    q = np.zeros(col["total"])
    q[col["t"]:] = 1.0
    a, h = rows.matrix(col["total"])
    return ConicProblem("time", u, q, a, h, rows.cones, rows.where, rows.cone_of, col)


def box(conic: ConicProblem, b_top: np.ndarray, time_upper_s: float) -> tuple[np.ndarray, np.ndarray]:
    """0 <= b̂ <= B/U², 0 <= r̂ <= √B/U, 0 <= t_k <= T_upper: every exact optimum lies in it (its
    t_k sum to T* <= any feasible lap)."""
    n = len(b_top)
    lo, hi = np.zeros(conic.columns["total"]), np.full(conic.columns["total"], float(time_upper_s))
    hi[:n] = b_top / SPEED_UNIT_MPS ** 2
    hi[n:2 * n] = up(np.sqrt(b_top)) / SPEED_UNIT_MPS
    return lo, hi


def proven_upper(car: TableCar, line: Line, b: np.ndarray) -> tuple[float, str]:
    """(T_upper [s], "") when profile b [m²/s²] meets every exact row (interval arithmetic), else
    (inf, which row fails where)."""
    tv, ax, axb, ay, mv, ma = car.arrays()
    row, at, total = profile_rows(np.ascontiguousarray(b, dtype=float), line.curvature_per_m, line.segment_length_m,
                                  line.friction, line.closed, car.mass_kg, car.drag_kg_per_m, car.v_max_mps,
                                  car.exponent, tv, ax, axb, ay, mv, ma, line.start_bound_sq(upward=False))
    if row >= 0:
        return math.inf, f"the {ROW_NAMES[row]} row is not proven at {'point' if row in (0, 5) else 'segment'} {at}"
    return float(total), ""


def proven_lower(conic: ConicProblem, y: np.ndarray, b_top: np.ndarray, time_upper_s: float) -> tuple[float, str]:
    """(T_lower [s], "") from a dual vector y in K* over the box, else (-inf, why not)."""
    bad = dual_cone_violation(conic, y)
    if bad is not None:
        return -math.inf, f"the dual vector is not in K*: {bad}"
    lo, hi = box(conic, b_top, time_upper_s)
    return dual_bound(conic, y, lo, hi), ""


# ---- the certificate file ---------------------------------------------------------------------

def document(car: TableCar, line: Line, cuts: Cuts, y: np.ndarray, feasible_b: np.ndarray, claims: dict[str, Any],
             provenance: dict[str, Any]) -> dict[str, Any]:
    """A bracket certificate as a JSON-ready document."""
    ggv = {"v_mps": car.ggv.v_mps.tolist(), **{k: v.tolist() for k, v in car.ggv.columns.items()}}
    machines = None if car.machines is None else {"v_mps": car.machines.v_mps.tolist(),
                                                  **{k: v.tolist() for k, v in car.machines.columns.items()}}
    return {"format": FORMAT, **provenance,
            "inputs": {"car": {"name": car.name, "mass_kg": car.mass_kg, "drag_kg_per_m": car.drag_kg_per_m,
                               "v_max_mps": car.v_max_mps, "exponent": car.exponent, "ggv": ggv, "machines": machines},
                       "line": {"curvature_per_m": line.curvature_per_m.tolist(),
                                "segment_length_m": line.segment_length_m.tolist(), "friction": line.friction.tolist(),
                                "closed": line.closed, "start": line.start, "initial_speed_mps": line.initial_speed_mps}},
            "cuts": {"point": cuts.point.tolist(), "brake": cuts.brake.astype(bool).tolist(),
                     "slope": cuts.slope.tolist(), "intercept": cuts.intercept.tolist(),
                     "machine_slope": cuts.machine_slope.tolist(), "machine_intercept": cuts.machine_intercept.tolist()},
            "dual": y.tolist(), "feasible_b": np.asarray(feasible_b).tolist(), **claims}


def write(path: Path, doc: dict[str, Any]) -> None:
    """JSON (gzip when the name ends in .gz), whole or not at all."""
    from ..outfiles import write_text, write_with
    text = json.dumps(doc, allow_nan=False)
    if Path(path).suffix == ".gz":
        write_with(Path(path), lambda tmp: tmp.write_bytes(gzip.compress(text.encode(), compresslevel=6, mtime=0)))
    else:
        write_text(Path(path), text)


def is_bracket(path: Path) -> bool:
    """The file's first bytes name this format (`document` writes "format" first); False when unreadable."""
    path = Path(path)
    try:
        if path.suffix == ".gz":
            with gzip.open(path, "rb") as fh:
                head = fh.read(256)
        else:
            with open(path, "rb") as fh:
                head = fh.read(256)
    except (OSError, EOFError, gzip.BadGzipFile):
        return False
    return f'"format": "{FORMAT}"'.encode() in head


def read(path: Path) -> dict[str, Any]:
    """A bracket document, read as data (size checked before reading; JSON only)."""
    path = Path(path)
    try:
        if path.suffix == ".gz":
            with gzip.open(path, "rb") as fh:
                data = fh.read(MAX_BYTES + 1)
        else:
            if path.stat().st_size > MAX_BYTES:
                raise BracketError(f"{path}: over {MAX_BYTES} bytes")
            data = path.read_bytes()
        if len(data) > MAX_BYTES:
            raise BracketError(f"{path}: over {MAX_BYTES} bytes uncompressed")
        doc = json.loads(data.decode("utf-8"))
    except (OSError, EOFError, gzip.BadGzipFile, UnicodeDecodeError, ValueError) as exc:
        raise BracketError(f"{path}: cannot read a bracket certificate: {exc}") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise BracketError(f"{path}: not an {FORMAT} document (field 'format' is "
                           f"{doc.get('format') if isinstance(doc, dict) else None!r})")
    return doc


def _field(doc: Any, key: str, where: str) -> Any:
    node = doc
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            raise BracketError(f"{where}: field {key!r} is missing")
        node = node[part]
    return node


def _vector(doc: dict[str, Any], key: str, size: int | None, where: str, limit: int = MAX_POINTS) -> np.ndarray:
    value = _field(doc, key, where)
    if not isinstance(value, list) or (size is not None and len(value) != size) or len(value) > limit:
        got = len(value) if isinstance(value, list) else type(value).__name__
        raise BracketError(f"{where}: field {key!r} holds {got} entries, "
                           + (f"the rows need {size}" if size is not None else f"at most {limit}"))
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise BracketError(f"{where}: field {key!r} is not a list of numbers") from None
    if arr.ndim != 1 or not np.all(np.isfinite(arr)):
        raise BracketError(f"{where}: field {key!r} must be finite numbers")
    return arr


def _number(doc: dict[str, Any], key: str, where: str) -> float:
    value = _field(doc, key, where)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise BracketError(f"{where}: field {key!r} must be a finite number, got {value!r}")
    return float(value)


def _table(doc: dict[str, Any], key: str, columns: tuple[str, ...], guard: float, where: str) -> Any:
    cols = [_vector(doc, f"{key}.{c}", None, where, MAX_TABLE_ROWS) for c in columns]
    if len({len(c) for c in cols}) != 1:
        raise BracketError(f"{where}: the columns of {key!r} differ in length")
    try:
        return checked_table(f"{where}: field {key!r}", np.column_stack(cols), columns, guard,
                             list(range(1, len(cols[0]) + 1)))
    except AssetError as exc:
        raise BracketError(str(exc)) from None


def inputs_of(doc: dict[str, Any], where: str) -> tuple[TableCar, Line]:
    """The car and line a document's rows are built from, each field checked (sizes first)."""
    ggv_keys = _field(doc, "inputs.car.ggv", where)
    columns = GGV_COLUMNS + ((GGV_BRAKE_COLUMN,) if isinstance(ggv_keys, dict) and GGV_BRAKE_COLUMN in ggv_keys else ())
    ggv = _table(doc, "inputs.car.ggv", columns, GGV_GUARD_MPS2, where)
    machines = None if _field(doc, "inputs.car.machines", where) is None else _table(
        doc, "inputs.car.machines", MACHINE_COLUMNS, MACHINES_GUARD_MPS2, where)
    try:
        car = TableCar(str(_field(doc, "inputs.car.name", where)), _number(doc, "inputs.car.mass_kg", where),
                       _number(doc, "inputs.car.drag_kg_per_m", where), _number(doc, "inputs.car.v_max_mps", where),
                       _number(doc, "inputs.car.exponent", where), ggv, machines)
    except ApexError as exc:
        raise BracketError(f"{where}: {exc}") from None
    closed = _field(doc, "inputs.line.closed", where)
    if not isinstance(closed, bool):
        raise BracketError(f"{where}: field 'inputs.line.closed' must be true or false")
    kappa = np.abs(_vector(doc, "inputs.line.curvature_per_m", None, where))
    n = len(kappa)
    if n < 2:
        raise BracketError(f"{where}: a line needs at least 2 points")
    d = _vector(doc, "inputs.line.segment_length_m", n if closed else n - 1, where)
    mu = _vector(doc, "inputs.line.friction", n, where)
    if np.any(d <= 0) or np.any(mu <= 0):
        raise BracketError(f"{where}: segment lengths and friction factors must be > 0")
    start = _field(doc, "inputs.line.start", where)
    speed = _field(doc, "inputs.line.initial_speed_mps", where)
    if start not in ("free", "at_most") or (start == "at_most" and not closed and
                                            not (isinstance(speed, (int, float)) and speed >= 0)):
        raise BracketError(f"{where}: field 'inputs.line.start' must be free or at_most (with an initial speed)")
    return car, Line(kappa, d, mu, closed, start, None if speed is None else float(speed))


def cuts_of(doc: dict[str, Any], n: int, where: str) -> Cuts:
    point = _vector(doc, "cuts.point", None, where, MAX_CUTS_PER_POINT * n)
    size = len(point)
    brake = _field(doc, "cuts.brake", where)
    if not isinstance(brake, list) or len(brake) != size or not all(isinstance(x, bool) for x in brake):
        raise BracketError(f"{where}: field 'cuts.brake' must hold {size} true/false entries")
    if np.any(point != np.round(point)):
        raise BracketError(f"{where}: field 'cuts.point' must hold point indices")
    ms = _vector(doc, "cuts.machine_slope", None, where, MAX_TABLE_ROWS)
    return Cuts(point.astype(np.int64), np.array(brake, dtype=bool), _vector(doc, "cuts.slope", size, where),
                _vector(doc, "cuts.intercept", size, where), ms,
                _vector(doc, "cuts.machine_intercept", len(ms), where))


@dataclass(frozen=True)
class BracketVerdict:
    """The checker's answer: ok when the document proves its claimed bracket; the proven bounds [s]."""

    ok: bool
    message: str
    lower: float = math.nan
    upper: float = math.nan


def verify(doc: dict[str, Any], where: str = "bracket") -> BracketVerdict:
    """Re-derive a bracket from its inputs without a solver: the lateral tops, every cut's proof, the
    relaxation's rows, the box, the dual bound (lower side), the profile's exact rows (upper side),
    the DP's lap (re-run) and the gap claimed for it."""
    try:
        car, line = inputs_of(doc, where)
        cuts = cuts_of(doc, line.n, where)
        claimed = {k: _number(doc, k, where) for k in ("lap_time_lower_s", "lap_time_upper_s", "dp_lap_time_s",
                                                         "dp_gap_lower", "dp_gap_upper", "width_rel")}
        b_top = tops(car, line)
        bad = invalid_cuts(car, line, cuts, b_top)
        if bad:
            return BracketVerdict(False, f"{where}: {bad}")
        feasible = _vector(doc, "feasible_b", line.n, where)
        upper, why = proven_upper(car, line, feasible)
        if why:
            return BracketVerdict(False, f"{where}: the feasible profile fails: {why}")
        conic = relaxation(car, line, cuts, b_top)
        y = _vector(doc, "dual", conic.a.shape[0], where)
        lower, why = proven_lower(conic, y, b_top, upper)
        if why:
            return BracketVerdict(False, f"{where}: {why}", upper=upper)
    except BracketError as exc:
        return BracketVerdict(False, str(exc))
    dp = solve_tables(car, line.curvature_per_m, line.segment_length_m, line.closed, line.friction, line.start,
                      line.initial_speed_mps, check=False).lap_time_s
    problems = []
    if lower < claimed["lap_time_lower_s"]:
        problems.append(f"the lower bound {claimed['lap_time_lower_s']:.17g} s is not proven (the dual gives "
                        f"{lower:.17g} s)")
    if upper > claimed["lap_time_upper_s"]:
        problems.append(f"the upper bound {claimed['lap_time_upper_s']:.17g} s is not proven (the profile gives "
                        f"{upper:.17g} s)")
    if dp != claimed["dp_lap_time_s"]:
        problems.append(f"the DP's lap is {dp:.17g} s, not {claimed['dp_lap_time_s']:.17g} s")
    gap = float(up((dp - lower) / lower)) if lower > 0 else math.inf
    if gap > claimed["dp_gap_upper"]:
        problems.append(f"the DP's gap {claimed['dp_gap_upper']:.3g} is not proven (at most {gap:.3g})")
    gap_lo = float(down((dp - upper) / upper))
    if claimed["dp_gap_lower"] > gap_lo:
        problems.append(f"the DP's gap of at least {claimed['dp_gap_lower']:.3g} is not proven (at least {gap_lo:.3g})")
    width = float(up((claimed["lap_time_upper_s"] - claimed["lap_time_lower_s"]) / claimed["lap_time_lower_s"]))
    if claimed["width_rel"] < width * (1 - 1e-12):
        problems.append(f"the width {claimed['width_rel']:.3g} is below the claimed bounds' {width:.3g}")
    if problems:
        return BracketVerdict(False, f"{where}: " + "; ".join(problems), lower, upper)
    return BracketVerdict(True, f"{where}: proven {lower:.12g} s <= T* <= {upper:.12g} s (width "
                                f"{(upper - lower) / lower:.3g}); the DP's lap {dp:.12g} s is within {gap:.3g} of the "
                                "optimum", lower, upper)
