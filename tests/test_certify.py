"""Certificates (MODEL.md §8): proven bounds that a checker without any solver re-verifies.

The references here are independent of the module under test: exact rational arithmetic (fractions)
for the dual bound, 60-digit decimals for the lap time of the feasible profile, IPOPT's optimum for
the interval, and hand-made tampering for the checker."""
from __future__ import annotations

import copy
import json
import math
import subprocess
import sys
from decimal import Decimal, localcontext
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from apexdp_opt import SpeedOptions, Track, build_problem, solve
from apexdp_opt import certify
from apexdp_opt.cli import main
from apexdp_opt.dp import greatest_profile_sq
from apexdp_opt.formulations.conic import build
from apexdp_opt.references import stadium_points as stadium
from conftest import REPO, car
from test_lap import lap_problems

LAP_FLAGS = ["--track", "Cherry", "--car", "Porsche", "--tires", "Slick", "--spoiler", "RS", "--accel-limited",
             "--combined-grip", "--drag-coeff", "0.4", "--power-kw", "300", "--closed"]


def porsche():
    from apexdp_opt import load_assets
    return load_assets().car("Porsche").configure("Slick", "RS")


# --- the checker against tampering -------------------------------------------------------------
@pytest.fixture(scope="module")
def lap_certificate(tmp_path_factory) -> tuple[Path, dict]:
    path = tmp_path_factory.mktemp("cert") / "cherry.cert.json"
    assert main(["certify", *LAP_FLAGS, "--out", str(path), "--json"]) == 0
    return path, json.loads(path.read_text())


def test_certify_writes_a_file_that_verify_accepts(lap_certificate, capsys):
    path, doc = lap_certificate
    assert main(["verify", str(path), "--json"]) == 0
    rec = json.loads(capsys.readouterr().out)
    assert rec["verified"] is True
    assert doc["lap_time_lower_s"] <= doc["lap_time_upper_s"] and doc["width_rel"] <= 1e-7
    assert doc["dp_gap_lower"] <= doc["dp_gap_upper"]
    # the DP's own lap time lies above the proven lower bound, and its gap interval says so
    assert doc["dp_lap_time_s"] >= doc["lap_time_lower_s"] and doc["dp_gap_upper"] >= 0
    for key in ("inputs", "dual", "box", "feasible_b", "package_version", "fingerprint", "speed_unit_mps"):
        assert key in doc


def _tampered(doc: dict, change) -> dict:
    bad = copy.deepcopy(doc)
    change(bad)
    return bad


def _largest(values: list, rows: slice) -> int:
    part = np.abs(np.array(values[rows.start:rows.stop], dtype=float))
    return rows.start + int(np.argmax(part))


def test_verify_rejects_every_tampering(lap_certificate):
    _, doc = lap_certificate
    assert certify.verify(doc).ok
    p = certify.problem_of(doc, "test")
    conic = build(p, doc["kind"], doc["speed_unit_mps"])
    width = doc["lap_time_upper_s"] - doc["lap_time_lower_s"]
    braking = _largest(doc["dual"], conic.blocks["braking"])
    ellipse = conic.blocks["brake_ellipse"]
    tail = max(range(ellipse.start + 1, ellipse.stop, 3), key=lambda k: abs(doc["dual"][k]))
    cases = {
        "a raised lower bound": (lambda d: d.update(lap_time_lower_s=d["lap_time_lower_s"] + 2 * width),
                                 "lap_time_lower_s"),
        "a lowered upper bound": (lambda d: d.update(lap_time_upper_s=d["lap_time_upper_s"] - 2 * width),
                                  "lap_time_upper_s"),
        "one moved input point": (lambda d: d["inputs"]["points_m"][40].__setitem__(0, d["inputs"]["points_m"][40][0]
                                                                                    + 0.01), "fingerprint"),
        "a nonnegative dual entry flipped": (lambda d: d["dual"].__setitem__(braking, -d["dual"][braking]), "K*"),
        "a cone's dual entry flipped": (lambda d: d["dual"].__setitem__(tail, -d["dual"][tail]), "lap_time_lower_s"),
        "a box narrowed": (lambda d: d["box"]["hi"].__setitem__(0, d["box"]["hi"][0] * 0.5), "box entry 0"),
        "a feasible speed raised": (lambda d: d["feasible_b"].__setitem__(7, d["feasible_b"][7] * 1.01),
                                    "feasible profile"),
    }
    for name, (change, says) in cases.items():
        verdict = certify.verify(_tampered(doc, change))
        assert not verdict.ok, name
        assert says in verdict.message, (name, verdict.message)


def test_verify_exit_codes(lap_certificate, tmp_path, capsys):
    path, doc = lap_certificate
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(_tampered(doc, lambda d: d.update(lap_time_lower_s=d["lap_time_upper_s"]))))
    assert main(["verify", str(bad)]) == 1
    out = capsys.readouterr().out.strip()
    assert out.count("\n") == 0 and "lap_time_lower_s" in out and "short by" in out
    garbage = tmp_path / "garbage.json"
    garbage.write_text("{not json")
    assert main(["verify", str(garbage)]) == 2
    assert main(["verify", str(tmp_path / "missing.json")]) == 2
    assert "cannot read" in capsys.readouterr().err


def test_the_checker_runs_with_every_solver_blocked(lap_certificate):
    path, _ = lap_certificate
    code = ("import sys\n"
            "for name in ('clarabel', 'cvxpy', 'casadi'):\n"
            "    sys.modules[name] = None  # any import of them raises ImportError\n"
            "from apexdp_opt.cli import main\n"
            f"rc = main(['verify', {str(path)!r}])\n"
            "assert not any(m.split('.')[0] in ('clarabel', 'cvxpy', 'casadi') for m in sys.modules if sys.modules[m])\n"
            "raise SystemExit(rc)\n")
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "verified" in done.stdout


# --- the arithmetic against independent references ---------------------------------------------
def _exact_dual_bound(conic, y, lo, hi) -> Fraction | float:
    """-hᵀy + Σ_j min over the box of r_j x_j in exact rationals (r = q + Aᵀy)."""
    r = [Fraction(v) for v in conic.q]
    a = conic.a.tocoo()
    for i, j, v in zip(a.row, a.col, a.data, strict=True):
        if y[i] != 0:
            r[j] += Fraction(float(v)) * Fraction(float(y[i]))
    total = -sum((Fraction(float(h)) * Fraction(float(v)) for h, v in zip(conic.h, y, strict=True) if v != 0),
                 Fraction(0))
    for rj, low, up in zip(r, lo, hi, strict=True):
        if rj == 0:
            continue
        ends = [rj * Fraction(float(e)) if math.isfinite(e) else (-math.inf if (rj > 0) == (e < 0) else math.inf)
                for e in (low, up)]
        best = min(ends)
        if best == -math.inf:
            return -math.inf
        total += best
    return total


def _exact_lap_time(conic, b: np.ndarray, problem) -> Decimal:
    """Σ (h_k/2)² / (sqrt b_i + sqrt b_j) at 60 digits: the exact time of the certified problem."""
    rows = conic.blocks["time"]
    with localcontext() as ctx:
        ctx.prec = 60
        root = [Decimal(float(v)).sqrt() for v in b]
        total = Decimal(0)
        for k, (i, j) in enumerate(zip(problem.seg_from, problem.seg_to, strict=True)):
            half = Decimal(float(conic.h[rows.start + 3 * k + 1])) / 2
            total += half * half / (root[i] + root[j])
        return total


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(lap_problems(), st.sampled_from(["time", "max"]), st.integers(0, 2**31 - 1))
def test_bounds_are_safe_against_exact_arithmetic_for_any_dual(p, kind, seed):
    """Weak duality holds for every y in K*: the solver's dual, and the same dual with noise (so the
    box and the rounding carry real weight). Each bound lies on the safe side of its exact value,
    within the error term; the feasible side's lap time is above its 60-digit value."""
    res = solve(p, "clarabel-direct", kind)
    proof = res.extras.get("proof")
    if proof is None or not proof.verified:
        return  # a solve with no dual, or no feasible profile: nothing claimed
    conic = build(p, kind, proof.unit_mps)
    rng = np.random.default_rng(seed)
    noisy = certify.project_dual(conic, proof.dual * (1 + 0.3 * rng.standard_normal(proof.dual.size))
                                 + 1e-3 * rng.standard_normal(proof.dual.size))
    nlp = solve(p, "ipopt", kind)
    optimum = None if not nlp.success else (nlp.lap_time_s if kind == "time" else -nlp.initial_speed_mps ** 2
                                            / proof.unit_mps ** 2)
    for y in (proof.dual, noisy):
        mine = certify.dual_bound(conic, y, proof.box_lo, proof.box_hi)
        exact = _exact_dual_bound(conic, y, proof.box_lo, proof.box_hi)
        if exact == -math.inf:
            assert mine == -math.inf
            continue
        assert Fraction(mine) <= exact
        scale = sum(abs(float(v)) for v in y) + 1
        assert float(exact - Fraction(mine)) <= 1e-12 * scale
        if optimum is not None:
            # weak duality, for this y too: never above the optimum (IPOPT's, to its tolerance: its
            # bounds are relaxed by 1e-8, so it can stand 2e-8 above the 300 m/s cap in b)
            assert float(exact) <= optimum + 5e-8 * abs(optimum)
    if kind == "time":
        upper = certify.check_profile(p, conic, proof.feasible_b).objective
        assert Decimal(upper) >= _exact_lap_time(conic, proof.feasible_b, p)
        assert upper == proof.upper
    if nlp.success:
        # IPOPT's optimum inside the interval, up to its own feasibility tolerance
        value = nlp.lap_time_s if kind == "time" else nlp.initial_speed_mps
        assert proof.lower <= value * (1 + 5e-8) and value <= proof.upper * (1 + 5e-8)


def test_a_profile_one_ulp_over_a_tight_row_is_rejected():
    """The feasible side's rounding: a DP profile sits exactly on its braking rows; one ulp more
    on a braking point violates a row in exact arithmetic and must be rejected."""
    xy = np.column_stack([np.linspace(0, 300, 61), np.zeros(61)])
    xy[30:, 1] = 40 * (1 - np.cos(np.linspace(0, 1.2, 31)))
    p = build_problem(car(downforce=0.0), Track("bend", xy), SpeedOptions())
    conic = build(p, "max", 1.0)  # unit 1: the conic rows are the §5 rows unscaled
    b = greatest_profile_sq(p)
    assert certify.check_profile(p, conic, b).ok or certify.shrink_to_feasible(p, conic, b)[1].ok
    rows = conic.blocks["braking"]
    tight = [k for k in range(rows.stop - rows.start)
             if Fraction(b[k]) - Fraction(b[k + 1]) == Fraction(float(conic.h[rows.start + k]))]
    assert tight, "the DP's braking chain has rows that hold with equality"
    k = tight[0]
    bumped = b.copy()
    bumped[k] = np.nextafter(b[k], np.inf)
    assert bumped[k] <= conic.h[conic.blocks["bound"].start + k]  # still under its own bound row
    check = certify.check_profile(p, conic, bumped)
    assert not check.ok and "braking" in check.failure


def test_projection_lands_in_the_dual_cone():
    rng = np.random.default_rng(3)
    p = build_problem(porsche(), Track("arcs", stadium(60.0, 40.0, 4.0), closed=True),
                      porsche().lap_options(combined_grip=True, power_w=200e3, drag_coeff_kg_per_m=0.4))
    conic = build(p, "time")
    z = rng.standard_normal(conic.a.shape[0])
    assert certify.dual_cone_violation(conic, z) is not None
    y = certify.project_dual(conic, z)
    assert certify.dual_cone_violation(conic, y) is None
    # the projection is the identity on vectors already in K* (up to the 2^-50 margin) and the
    # nearest point otherwise: (0, 1, 0) onto the second-order cone is (1/2, 1/2, 0)
    np.testing.assert_allclose(certify.project_dual(conic, y), y, rtol=1e-14, atol=0)
    cone = conic.blocks["time"]
    z = y.copy()
    z[cone.start:cone.start + 3] = [0.0, 1.0, 0.0]
    np.testing.assert_allclose(certify.project_dual(conic, z)[cone.start:cone.start + 3], [0.5, 0.5, 0.0], rtol=1e-14)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(lap_problems(), st.sampled_from(["time", "max"]))
def test_speed_envelope_bounds_every_feasible_profile(p, kind):
    """The box on b must hold at an optimum; it holds at every feasible profile: the DP's and IPOPT's
    (repaired to exact feasibility) lie under it."""
    from apexdp_opt.formulations.outcome import repaired_sq

    conic = build(p, kind)
    envelope = certify.speed_envelope(p, conic)
    sq = conic.unit_mps ** 2
    profiles = [greatest_profile_sq(p)]
    nlp = solve(p, "ipopt", kind)
    if nlp.success:
        profiles.append(repaired_sq(p, nlp.speed_mps ** 2))
    for b in profiles:
        b_unit, check = certify.shrink_to_feasible(p, conic, b / sq)
        if check.ok:
            assert np.all(b_unit <= envelope)


# --- degenerate geometry ---------------------------------------------------------------------
DEGENERATE = {
    "stadium (exact arcs)": (stadium(120.0, 50.0, 2.0), True, {}),
    "circle": (50.0 * np.column_stack([np.cos(np.linspace(0, 2 * np.pi, 315, endpoint=False)),
                                       np.sin(np.linspace(0, 2 * np.pi, 315, endpoint=False))]), True, {}),
    "straight only, standing start with drag and power": (
        np.column_stack([np.linspace(0, 1500, 751), np.zeros(751)]), False,
        {"start": "exactly", "initial_speed_mps": 5.0, "drag_coeff_kg_per_m": 0.4, "power_w": 300e3}),
}


@pytest.mark.parametrize("name", sorted(DEGENERATE))
@pytest.mark.parametrize("kind", ["time", "max"])
def test_degenerate_geometry_is_certified(name, kind):
    xy, closed, extra = DEGENERATE[name]
    config = porsche()
    p = build_problem(config, Track(name, xy, closed=closed), config.lap_options(combined_grip=True, **extra))
    res = solve(p, "clarabel-direct", kind)
    proof = res.extras["proof"]
    assert proof.verified and proof.width_rel <= 1e-7, (res.solver_status, res.message)
    assert res.certified and res.success
    dp = solve(p, "dp", kind)
    value = dp.lap_time_s if kind == "time" else dp.initial_speed_mps
    assert (value >= proof.lower) if kind == "time" else (value <= proof.upper)


def test_exact_arcs_certified_although_clarabel_ends_almost_solved():
    """The issue's stadium: constant-radius arcs make the lateral bound and the ellipse active
    together; Clarabel stops at AlmostSolved at every unit, yet its projected dual proves the
    optimum, so no retry is needed and the result is solved, with Clarabel's status kept."""
    config = porsche()
    p = build_problem(config, Track("stadium", stadium(200.0, 60.0, 1.0), closed=True),
                      config.lap_options(combined_grip=True, drag_coeff_kg_per_m=0.0, power_w=None))
    res = solve(p, "clarabel-direct", "time")
    assert res.solver_status == "AlmostSolved", res.solver_status
    assert res.success and res.certified and "attempts" not in res.extras
    assert res.extras["proof"].width_rel <= 1e-7
    nlp = solve(p, "ipopt", "time")
    assert nlp.success and res.extras["proof"].lower <= nlp.lap_time_s * (1 + 1e-8)


# --- the rounding, operation by operation -------------------------------------------------------
floats = st.floats(-1e6, 1e6, allow_nan=False, allow_subnormal=True)


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 6), st.integers(1, 8), st.data())
def test_interval_mat_vec_encloses_the_exact_value(n_rows, n_cols, data):
    """h - A x and A x in exact rationals lie inside the compiled routine's intervals, for random
    coefficients (powers of two among them: the exact-product shortcut) and point or wide x."""
    import scipy.sparse as sp

    values = [[data.draw(st.one_of(floats, st.sampled_from([0.0, 1.0, -2.0, 0.5]))) for _ in range(n_cols)]
              for _ in range(n_rows)]
    a = sp.csr_matrix(np.array(values))
    lo = np.array([data.draw(floats) for _ in range(n_cols)])
    width = np.array([data.draw(st.sampled_from([0.0, 0.0, 1e-9, 3.0])) for _ in range(n_cols)])
    hi = lo + np.abs(lo) * width
    h = np.array([data.draw(floats) for _ in range(n_rows)])
    ax, s = certify.matvec(a, certify.Iv(lo, hi)), certify.slack(a, h, certify.Iv(lo, hi))
    dense = a.toarray()
    for r in range(n_rows):
        # the exact range of a row over the box: each term at the end that makes it smallest / largest
        low = sum((Fraction(float(v)) * Fraction(float(lo[c] if v >= 0 else hi[c])) for c, v in enumerate(dense[r])),
                  Fraction(0))
        high = sum((Fraction(float(v)) * Fraction(float(hi[c] if v >= 0 else lo[c])) for c, v in enumerate(dense[r])),
                   Fraction(0))
        assert Fraction(ax.lo[r]) <= low and high <= Fraction(ax.hi[r])
        assert Fraction(s.lo[r]) <= Fraction(float(h[r])) - high and Fraction(float(h[r])) - low <= Fraction(s.hi[r])


def test_a_row_whose_terms_cancel_is_enclosed_to_an_ulp_of_its_value():
    """0.1·3 - 0.1·3 + 1.0·1e-20 (point x): the exact value is 1e-20, and the enclosure is that
    narrow (TwoProduct's exact pairs, Sum2), where a γ_k Σ|terms| bound gave ~4e-16. A tight §7
    power row at 10^6 points is this case: terms ~1, their sum ~1e-15."""
    import scipy.sparse as sp

    a = sp.csr_matrix(np.array([[0.1, -0.1, 1.0]]))
    x = certify.Iv(np.array([3.0, 3.0, 1e-20]), np.array([3.0, 3.0, 1e-20]))
    ax, s = certify.matvec(a, x), certify.slack(a, np.array([0.0]), x)
    exact = Fraction(1e-20)
    assert Fraction(ax.lo[0]) <= exact <= Fraction(ax.hi[0]) and ax.hi[0] - ax.lo[0] <= 1e-30
    assert Fraction(s.lo[0]) <= -exact <= Fraction(s.hi[0]) and s.hi[0] - s.lo[0] <= 1e-30


def test_a_row_that_overflows_encloses_nothing():
    """1e300·1e10 + 1e300·1e10 is finite in exact arithmetic and overflows in floats: its enclosure
    is (-inf, inf) and the slack's too, never a lower end of +inf (an overflowed sum taken as it is)
    or a NaN, which the feasibility test `slack.lo < 0` would let by."""
    import scipy.sparse as sp

    a = sp.csr_matrix(np.array([[1e300, 1e300]]))
    x = certify.Iv(np.array([1e10, 1e10]), np.array([1e10, 1e10]))
    ax, s = certify.matvec(a, x), certify.slack(a, np.array([0.0]), x)
    assert (ax.lo[0], ax.hi[0]) == (-np.inf, np.inf) and (s.lo[0], s.hi[0]) == (-np.inf, np.inf)


def test_the_interval_mat_vec_on_threads_equals_it_on_one(monkeypatch):
    """Rows split into ranges on 3 threads give bitwise the one-range result (A x and h - A x)."""
    import scipy.sparse as sp

    from apexdp_opt.certify import interval

    rng = np.random.default_rng(11)
    a = sp.random(1001, 300, density=0.02, random_state=rng, format="csr")
    lo = rng.normal(size=300)
    x, h = certify.Iv(lo, lo + rng.uniform(0, 1e-6, 300)), rng.normal(size=1001)
    monkeypatch.setattr(interval, "PARALLEL_ROWS", 10 ** 9)
    one = certify.matvec(a, x), certify.slack(a, h, x)
    monkeypatch.setattr(interval, "PARALLEL_ROWS", 1)
    monkeypatch.setattr(interval.numba, "get_num_threads", lambda: 3)
    split = certify.matvec(a, x), certify.slack(a, h, x)
    for u, v in zip(one, split, strict=True):
        np.testing.assert_array_equal(u.lo, v.lo)
        np.testing.assert_array_equal(u.hi, v.hi)


def test_the_compiled_exact_sum_equals_math_fsum():
    """The checker's sums (_fsum, compiled Shewchuk) give math.fsum's correctly rounded result bit for
    bit: random magnitudes over the whole exponent range, cancellation, powers of two, ties between
    partials (the half-even correction), subnormals; non-finite summands and overflow as math.fsum."""
    from apexdp_opt.certify.interval import _fsum

    rng = np.random.default_rng(0)
    for t in range(1200):
        n, kind = int(rng.integers(0, 120)), t % 6
        if kind == 0:
            x = rng.normal(size=n)
        elif kind == 1:
            x = rng.normal(size=n) * 10.0 ** rng.integers(-300, 300, size=n)
        elif kind == 2:
            x = np.concatenate([rng.normal(size=n), -rng.normal(size=n)])
            x = np.concatenate([x, -x[:n // 2]])
        elif kind == 3:
            x = 2.0 ** rng.integers(-1074, 1000, size=n).astype(float) * rng.choice([-1, 1], size=n)
        elif kind == 4:
            x = np.array([1.0, 2.0 ** -53, 2.0 ** -106, -2.0 ** -160] * (n // 4 + 1)) * rng.choice([-1, 1])
        else:
            x = rng.choice([1e308, -1e308, 1.0, 1e-308, 5e-324, -5e-324], size=n)
        try:
            expected = math.fsum(x.tolist())
        except OverflowError:
            with pytest.raises(OverflowError):
                _fsum(x)
            continue
        assert np.array_equal(np.array([_fsum(x)]), np.array([expected])), (kind, x)
        assert math.copysign(1.0, _fsum(x)) == math.copysign(1.0, expected)
    assert _fsum(np.array([1.0, 2.0 ** -53, 2.0 ** -105])) == 1.0 + 2.0 ** -52  # a tie broken by a lower partial
    assert _fsum(np.array([np.inf, 1.0])) == np.inf and math.isnan(_fsum(np.array([np.nan, 1.0])))
    with pytest.raises(ValueError):
        _fsum(np.array([np.inf, -np.inf]))


def test_the_compiled_interval_operations_equal_their_numpy_statement():
    """Iv's sum, difference, product and quotient (compiled, elementwise) against the same operations
    written in numpy (the four products' or quotients' range, TwoSum's rounding side, the exact-
    product shortcut, the floor at 0 of nonnegative factors), bit for bit, NaN for NaN: random
    magnitudes, powers of two, wide and point intervals, cancellation, and every pair of special
    values (±0, ±inf, NaN, subnormals, ±1e308)."""
    from apexdp_opt.certify.interval import _exact_term, down, up

    exact_term = np.vectorize(_exact_term.py_func, otypes=[bool])

    def two_sum(a, b):
        s = a + b
        bb = s - a
        err = np.where(np.isfinite(s), (a - (s - bb)) + (b - bb), 0.0)
        return np.where(err < 0, down(s), s), np.where(err > 0, up(s), s)

    def product(x, y):
        c = np.stack([x.lo * y.lo, x.lo * y.hi, x.hi * y.lo, x.hi * y.hi])
        lo, hi = c.min(axis=0), c.max(axis=0)
        exact = (x.lo == x.hi) & (y.lo == y.hi) & (exact_term(x.lo, y.lo) | exact_term(y.lo, x.lo))
        floor = np.where((x.lo >= 0) & (y.lo >= 0), 0.0, -np.inf)
        return np.maximum(np.where(exact, lo, down(lo)), floor), np.where(exact, hi, up(hi))

    def quotient(x, y):
        c = np.stack([x.lo / y.lo, x.lo / y.hi, x.hi / y.lo, x.hi / y.hi])
        return down(c.min(axis=0)), up(c.max(axis=0))

    def same(u, v):
        return np.array_equal(u, v, equal_nan=True)

    rng = np.random.default_rng(9)
    specials = np.array([0.0, -0.0, np.inf, -np.inf, np.nan, 5e-324, -5e-324, 1e308, -1e308, 1.0, 0.5, -2.0, 3.0])
    with np.errstate(all="ignore"):
        for t in range(16):
            n = 4000
            a = rng.normal(size=n) * 10.0 ** rng.integers(-200, 200, size=n)
            b = rng.normal(size=n) * 10.0 ** rng.integers(-200, 200, size=n)
            if t % 4 == 1:
                a = 2.0 ** rng.integers(-1074, 1000, size=n).astype(float) * rng.choice([-1, 1], size=n)
            if t % 4 == 2:
                b = -a * (1 + rng.choice([0.0, 1e-16, 2e-16], size=n))
            wa = rng.choice([0.0, 0.0, 1e-9, 1.0], size=n) * np.abs(a)
            wb = rng.choice([0.0, 0.0, 1e-9, 1.0], size=n) * np.abs(b)
            if t % 4 == 3:
                k = len(specials) ** 2
                a[:k], b[:k] = np.repeat(specials, len(specials)), np.tile(specials, len(specials))
                wa[:k] = wb[:k] = 0.0
            x, y = certify.Iv(a, a + wa), certify.Iv(b, b + wb)
            positive = certify.Iv(np.abs(b) + 1e-300, np.abs(b) + 1e-300 + wb)
            s, d, p, q = x + y, x - y, x * y, x.divide_positive(positive)
            assert same(s.lo, two_sum(x.lo, y.lo)[0]) and same(s.hi, two_sum(x.hi, y.hi)[1])
            assert same(d.lo, two_sum(x.lo, -y.hi)[0]) and same(d.hi, two_sum(x.hi, -y.lo)[1])
            assert same(p.lo, product(x, y)[0]) and same(p.hi, product(x, y)[1])
            assert same(q.lo, quotient(x, positive)[0]) and same(q.hi, quotient(x, positive)[1])


def _outside_soc_in_intervals(lo3, hi3):
    """The cone check written in the Iv operations (its statement): head = [max(lo0, 0), hi0], tail_c
    the range of |x_c|, outside when lo0 < 0 or (head²).lo < (tail_1² + tail_2²).hi."""
    head = certify.Iv(np.maximum(lo3[:, 0], 0.0), hi3[:, 0])
    tail = [certify.Iv(np.where(lo3[:, c] * hi3[:, c] > 0, np.minimum(np.abs(lo3[:, c]), np.abs(hi3[:, c])), 0.0),
                       np.maximum(np.abs(lo3[:, c]), np.abs(hi3[:, c]))) for c in (1, 2)]
    need = tail[0] * tail[0] + tail[1] * tail[1]
    return (lo3[:, 0] < 0) | ((head * head).lo < need.hi)


def test_the_compiled_cone_check_equals_its_interval_statement_on_finite_boxes():
    """outside_soc against the same check in Iv operations, on boxes of every scale, on the cone's
    boundary to an ulp, of powers of two (the exact-product shortcut) and subnormals."""
    from apexdp_opt.certify.interval import outside_soc

    rng = np.random.default_rng(7)
    for kind in range(4):
        n = 20000
        base = rng.normal(size=(n, 3)) * 10.0 ** rng.integers(-150, 150, size=(n, 1))
        if kind == 1:
            base[:, 0] = np.hypot(base[:, 1], base[:, 2]) * (1 + rng.choice([-2.2e-16, 0.0, 1.1e-16, 2.2e-16], size=n))
        if kind == 2:
            base = 2.0 ** rng.integers(-1074, 500, size=(n, 3)).astype(float) * rng.choice([-1, 1], size=(n, 3))
        if kind == 3:
            base = rng.normal(size=(n, 3))
            base[:, 0] = np.abs(base[:, 0]) * 3
        hi = base + rng.choice([0.0, 0.0, 1e-12, 1.0], size=(n, 3)) * np.abs(base)
        with np.errstate(all="ignore"):
            np.testing.assert_array_equal(outside_soc(base, hi), _outside_soc_in_intervals(base, hi))


def test_a_box_reaching_infinity_or_nan_is_outside_the_cone():
    """[0, inf]³ is not inside the cone (in Iv operations 0·inf made head² NaN and the check pass),
    nor is a box with a NaN end."""
    from apexdp_opt.certify.interval import outside_soc

    lo = np.array([[0.0, 0.0, 0.0], [np.nan, 0.0, 0.0], [2.0, np.nan, 0.0]])
    hi = np.array([[np.inf, np.inf, np.inf], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]])
    assert outside_soc(lo, hi).tolist() == [True, True, True]


@settings(max_examples=300, deadline=None)
@given(st.floats(1e-150, 1e150), st.floats(1e-150, 1e150), st.floats(-1e150, 1e150))
def test_interval_operations_enclose_the_exact_value(a, b, c):
    x, y, z = certify.Iv.point(np.array([a])), certify.Iv.point(np.array([b])), certify.Iv.point(np.array([c]))
    fa, fb, fc = Fraction(a), Fraction(b), Fraction(c)
    for got, exact in (((x + z), fa + fc), ((x - z), fa - fc), ((x * z), fa * fc), (x.divide_positive(y), fa / fb)):
        assert Fraction(got.lo[0]) <= exact <= Fraction(got.hi[0])
    root = x.sqrt()
    assert Fraction(root.lo[0]) ** 2 <= fa <= Fraction(root.hi[0]) ** 2


def test_weak_duality_holds_for_scaled_duals_on_a_few_segments():
    """y·(1 ± 1/2) stays in K*, and its bound must stay below the optimum; on a lap of five segments
    the time box matters (the scaled dual leaves r_t = ∓q_t/2): a box t_k <= T/10 would not hold
    at the optimum and would lift the bound above it."""
    config = porsche()
    xy = 40.0 * np.array([[0, 0], [3, 0], [4, 1.5], [2, 3], [-0.5, 1.5]])
    p = build_problem(config, Track("pentagon", xy, closed=True), config.lap_options(combined_grip=True, power_w=200e3,
                                                                                      drag_coeff_kg_per_m=0.4))
    res = solve(p, "clarabel-direct", "time")
    proof = res.extras["proof"]
    assert proof.certified
    conic = build(p, "time", proof.unit_mps)
    for factor in (0.5, 1.5):
        bound = certify.dual_bound(conic, proof.dual * factor, proof.box_lo, proof.box_hi)
        assert bound <= proof.upper and bound <= res.lap_time_s * (1 + 1e-7)
        assert bound < proof.lower  # and it is weaker than the solver's own dual


def test_second_order_cone_checks_on_both_sides():
    """The dual side: a cone whose head is made negative is not in K*. The feasible side: with
    combined grip a braking point raised above the DP's profile needs more share than its ellipse
    gives (its braking row is met by the share chosen for it), so the ellipse row is what fails."""
    config = porsche()
    from apexdp_opt import load_assets

    p = build_problem(config, load_assets().track("Cherry"), config.lap_options(combined_grip=True))
    conic = build(p, "time")
    res = solve(p, "clarabel-direct", "time")
    y = res.extras["proof"].dual.copy()
    rows = conic.blocks["brake_ellipse"]
    k = max(range(rows.start, rows.stop, 3), key=lambda r: abs(y[r + 1]) + abs(y[r + 2]))
    y[k] = -y[k]
    assert "second-order cone" in certify.dual_cone_violation(conic, y)
    b, check = certify.shrink_to_feasible(p, conic, greatest_profile_sq(p) / conic.unit_mps ** 2)
    assert check.ok
    failures = []
    for i in range(p.n):
        raised = b.copy()
        raised[i] *= 1 + 1e-6
        failures.append(certify.check_profile(p, conic, raised).failure)
    assert any("brake_ellipse" in f for f in failures), set(f.split(" ")[1] for f in failures if f)


def test_a_fixed_start_speed_is_checked_exactly():
    """The zero-cone row b_0 = v0²: a feasible profile must meet it to the last bit."""
    from apexdp_opt import load_assets

    config = porsche()
    p = build_problem(config, load_assets().track("Cherry"), SpeedOptions(start="exactly", initial_speed_mps=10.0))
    conic = build(p, "max")
    b, check = certify.shrink_to_feasible(p, conic, greatest_profile_sq(p) / conic.unit_mps ** 2)
    assert check.ok and b[0] == conic.h[conic.blocks["start"]][0]
    off = b.copy()
    off[0] = np.nextafter(b[0], 0.0)
    assert "row start" in certify.check_profile(p, conic, off).failure


@settings(max_examples=20, deadline=None)
@given(st.data())
def test_speed_envelope_is_the_greatest_profile_on_the_linear_model(data):
    """Without the §7 extensions the braking and driving passes of the envelope are the DP's own
    passes (MODEL.md §5: the forward-backward profile bounds every feasible one), rounded up: the
    envelope sits on the DP's profile to rounding, neither pass left out."""
    from conftest import problems

    p = data.draw(problems(closed=data.draw(st.booleans()), accel=True))
    conic = build(p, "max", 1.0)
    envelope, greatest = certify.speed_envelope(p, conic), greatest_profile_sq(p)
    assert np.all(envelope >= greatest * (1 - 1e-15))
    np.testing.assert_allclose(envelope, greatest, rtol=1e-12, atol=1e-9)


# A line hypothesis found (tests/test_ipm.py): its optimum has speeds equal to the last ulp on
# consecutive points, so braking rows hold with equality
EQUAL_SPEEDS_LINE = [[0.0, 0.0], [20.362760641979822, 1.3874862161298374], [40.34910448701127, 5.5242964209478576],
                     [59.589573009056075, 12.333959409284036], [77.72849559644271, 21.690594826532475],
                     [94.43056431816487, 33.42124013603626], [132.6958954790416, 79.7744736292816],
                     [149.84869064616083, 137.38210716934066], [143.17135826775228, 197.11711412873711],
                     [113.72181700273575, 249.51541890485535], [66.16588509038783, 286.27533136502063],
                     [8.038054579520498, 301.57281953238873], [-51.4522308456157, 292.98423617034854],
                     [-102.87966787389246, 261.8703077003929], [-103.79899423515013, 261.0233489992175],
                     [-104.7183205964078, 260.17639029804207], [-115.26183748294926, 253.86175863851372],
                     [-127.44804909737496, 252.26909802785667], [-139.26027591797555, 255.6619756960001],
                     [-148.74372865595416, 263.4789089500856], [-154.32900366587103, 274.4262841786918],
                     [-155.09180141215265, 286.6924352021616], [-140.86785302891852, 385.6756625307909],
                     [-126.64390464568437, 484.6588898594201], [-112.41995626245023, 583.6421171880494]]


def test_a_profile_whose_rows_hold_with_equality_is_feasible():
    """Equal speeds on a segment without drag: its braking row holds with equality (F = 0, no share
    needed) and rounding widened that 0 to [-4.9e-324, ...]; scaling b keeps it at 0. The share's
    margin keeps it provable. Before it, the structured IPM's repaired optimum here was rejected at
    every shrink and the DP's slower profile gave the upper side: a 5.3e-3 wide interval instead
    of 2.2e-11 (and Clarabel's profile passed by the luck of its last digits)."""
    p = build_problem(car(mass=900.0, grip=0.9, beta=13.0, alpha=4.0, downforce=3.0),
                      Track("random", np.array(EQUAL_SPEEDS_LINE)), SpeedOptions(accel_limited=True, combined_grip=True))
    for method in ("structured", "clarabel-direct"):
        res = solve(p, method, "time")
        assert res.certified and res.extras["proof"].feasible_source == "solver (repaired)", res.message


def _every_float_class(rng: np.random.Generator) -> np.ndarray:
    """Zeros of both signs, the smallest and largest subnormals and normals, powers of two,
    infinities, NaN, and random bit patterns (every exponent, both signs)."""
    tiny, sub = np.finfo(float).tiny, 5e-324
    special = [0.0, -0.0, sub, -sub, 2 * sub, tiny - sub, tiny, -tiny, 1.0, -1.0, 0.5, 2.0 ** -1022, 2.0 ** 1023,
               np.finfo(float).max, -np.finfo(float).max, np.inf, -np.inf, np.nan, 1.5, 2.0 ** -1074 * 3]
    bits = rng.integers(np.iinfo(np.int64).min, np.iinfo(np.int64).max, size=20000, dtype=np.int64)
    return np.concatenate([np.array(special), bits.view(np.float64)])


def test_the_checkers_ulp_steps_and_power_of_two_test_equal_numpys():
    """interval.up / down (and next_up / next_down inside the compiled kernels, read off the bits)
    against np.nextafter, and the power-of-two test against frexp, on every class of float."""
    from apexdp_opt.certify import interval

    x = _every_float_class(np.random.default_rng(0))
    with np.errstate(all="ignore"):  # numpy's own step past the largest float says overflow
        refs = np.nextafter(x, np.inf), np.nextafter(x, -np.inf)
    for ours, ref in ((interval.up(x), refs[0]), (interval.down(x), refs[1])):
        same = (ours.view(np.int64) == ref.view(np.int64)) | (np.isnan(ours) & np.isnan(ref))
        assert np.all(same), x[~same][:5]
    with np.errstate(all="ignore"):
        frexp_says = np.isin(np.frexp(x)[0], (0.5, -0.5))
    kernel_says = np.array([interval._power_of_two(v) for v in x])
    assert np.array_equal(kernel_says, frexp_says), x[kernel_says != frexp_says][:5]


def test_the_interval_operations_broadcast_as_numpy_does():
    """Iv's operations and up / down on a scalar, a length-1 array, (k, 1) against (k, 3) and a (3,)
    row against (k, 3): each in numpy's broadcast shape and equal, bit for bit, to the same operation
    on each element's scalars (the inputs broadcast beforehand); a scalar in, a scalar out."""
    from apexdp_opt.certify import interval

    def ops(a, b):
        return [a + b, a - b, a * b, a.divide_positive(b)]

    rng = np.random.default_rng(3)
    k = 4
    shapes = [(), (1,), (k, 1), (3,), (k, 3)]
    for sa in shapes:
        for sb in shapes:
            alo, blo = rng.normal(size=sa) * 3, np.abs(rng.normal(size=sb)) + 0.5
            shape = np.broadcast_shapes(sa, sb)
            ours = ops(certify.Iv(alo, alo + 0.25), certify.Iv(blo, blo * 2))
            wide = [np.array(v) for v in np.broadcast_arrays(alo, alo + 0.25, blo, blo * 2)]
            for at in np.ndindex(shape):
                one = ops(certify.Iv(wide[0][at], wide[1][at]), certify.Iv(wide[2][at], wide[3][at]))
                for mine, ref in zip(ours, one, strict=True):
                    assert np.shape(mine.lo) == np.shape(mine.hi) == shape
                    assert mine.lo[at] == ref.lo and mine.hi[at] == ref.hi
    x = np.array([[1.0], [2.0]])
    assert interval.down(x).shape == (2, 1) and np.array_equal(interval.down(x), np.nextafter(x, -np.inf))
    assert isinstance(interval.up(1.0), float) and interval.up(1.0) == np.nextafter(1.0, np.inf)


def _straight_at_full_power(points: int):
    """A straight of `points` points 2 mm apart driven at full power (the power rows tight, their terms
    cancelling to 1e-9 of b): the problem, its P_time rows and the DP's squared speeds in their unit."""
    c = car(mass=1400.0, grip=1.2, beta=10.0, alpha=8.0, downforce=1.0)
    xy = np.column_stack([np.arange(points) * 0.002, np.zeros(points)])
    p = build_problem(c, Track("straight", xy, closed=False),
                      SpeedOptions(accel_limited=True, combined_grip=True, drag_coeff_kg_per_m=0.4, power_w=300e3,
                                   start="at_most", initial_speed_mps=40.0))
    conic = build(p, "time")
    return p, conic, greatest_profile_sq(p) / conic.unit_mps ** 2


def test_the_shrink_ladder_stops_at_the_first_step_that_holds_the_power_rows():
    """A straight at full power, 2 mm spacing (the power rows tight, their terms cancelling to 1e-9 of
    b): the DP's profile is over a power row by 7.5e-17 in exact arithmetic at 1e-12 (the mat-vec's
    compensated rows enclose that slack to an ulp of it: it failed at 1e-10 too while rows were
    bounded by γ Σ|terms|), holds at 1e-10, and the ladder returns that one, not 1e-9 or 1e-8."""
    p, conic, b = _straight_at_full_power(3000)
    check = certify.check_profile(p, conic, b * (1 - 1e-12))
    assert not check.ok and check.block == "power"
    shrunk, check = certify.shrink_to_feasible(p, conic, b)
    assert check.ok and np.array_equal(shrunk, b * (1 - 1e-10))


def test_a_block_checked_first_gives_the_same_verdict():
    """check_profile with a block first (shrink_to_feasible's hint) says what the full check says, at
    every step of the ladder and for every block first, failing or holding; a row range's slack is
    those rows of the full slack, bit for bit."""
    p, conic, b = _straight_at_full_power(600)
    verdicts = set()
    for eps in (0.0, *certify.SHRINK):
        full = certify.check_profile(p, conic, b * (1 - eps))
        verdicts.add(full.ok)
        for name in conic.blocks:
            hinted = certify.check_profile(p, conic, b * (1 - eps), name)
            assert hinted.ok == full.ok and (hinted.ok or hinted.block)
            assert hinted.objective == full.objective or (math.isnan(hinted.objective) and math.isnan(full.objective))
    assert verdicts == {True, False}
    x, _ = certify.feasible.point_x(p, conic, b)
    whole = certify.slack(conic.csr, conic.h, x)
    for name, rows in conic.blocks.items():
        part = certify.slack(conic.csr, conic.h, x, rows)
        assert np.array_equal(part.lo, whole.lo[rows]) and np.array_equal(part.hi, whole.hi[rows]), name
