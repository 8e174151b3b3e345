"""The feasible side of a certificate (MODEL.md §8): a profile checked against every exact row in
interval arithmetic, and the shrinking that makes a tight profile strictly feasible."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..formulations.conic import ConicProblem
from ..model import SpeedProblem
from .interval import Iv, fsum_up, matvec, outside_soc, slack, up

# The feasible side shrinks a candidate profile by these factors until every row holds with its
# rounding on the safe side: uniform scaling b -> (1 - eps) b keeps every §7 row (MODEL.md §8;
# the ellipse share, the drag and the power rows all scale at least as fast as b), and makes tight
# rows strictly slack. A DP profile on Monza at 10^5 points needs 1e-12 (braking rows whose rhs is
# 5000x below b); the lap time moves by eps/2. 1e-9 since the 2026-12-18 third stop: Monza §7 at
# 10^6 points (the structured method's repaired profile) failed 1e-12 and 1e-10 on the power rows,
# tight at full power (interval slack down to -9e-16), and passed at 1e-8, whose eps/2 was 5.0e-9
# of the certificate's 8.7e-9 width; it passed at 1e-9, the width then 4.2e-9. Since the mat-vec's
# rows are compensated sums (2026-12-22, interval._matvec_into) a slack is enclosed to an ulp of
# itself: that profile fails 1e-12 only (a power row over by 8e-19 in exact arithmetic) and holds
# at 1e-10, the width 7.3e-10 (measured).
SHRINK = (1e-12, 1e-10, 1e-9, 1e-8)
# Blocks that define r and t rather than constrain the exact problem (r = sqrt b, t = the exact time).
DEFINITIONAL = ("sqrt", "time")

@dataclass(frozen=True)
class Feasibility:
    """A profile's check: `ok` when every exact row holds; `objective` is the rigorous upper bound
    on its lap time [s] (P_time) or lower bound on b_0 in unit² (P_max); `failure` names the first
    row that does not hold, `block` its row block."""

    ok: bool
    objective: float
    failure: str = ""
    block: str = ""


def point_x(problem: SpeedProblem, conic: ConicProblem, b: np.ndarray) -> tuple[Iv, Iv | None] | str:
    """x as intervals for squared speeds b (unit²): r = sqrt b, t the exact segment times, the
    ellipse shares the least each braking / driving row needs (rounded up); and the time interval."""
    n, m = problem.n, len(problem.segment_length_m)
    col = conic.columns
    lo, hi = np.zeros(col["total"]), np.zeros(col["total"])
    lo[:n] = hi[:n] = b
    times = None
    if "r" in col:
        r = Iv.point(b).sqrt()
        i, j = problem.seg_from, problem.seg_to
        u = r[i] + r[j]
        if np.any(u.lo <= 0):
            k = int(np.argmax(u.lo <= 0))
            return f"the profile stands still on segment {k}"
        rows = conic.blocks["time"]
        half = Iv.point(conic.h[rows.start + 1: rows.stop: 3] / 2)  # h/2 is exact (a power of two)
        times = (half * half).divide_positive(u)
        sl = conic.column("r", n)
        lo[sl], hi[sl] = r.lo, r.hi
        sl = conic.column("t", m)
        lo[sl], hi[sl] = times.lo, times.hi
    x = Iv(lo, hi)  # the shares are 0 here
    shares = [(share, block) for share, block in (("p", "braking"), ("q", "accel")) if share in col]
    for share, block in shares:
        rows, sh = conic.blocks[block], conic.column(share, m)
        sub = conic.block_csr(block)
        coeff = -sub[:, sh].diagonal()  # > 0: the share's coefficient in its row
        need = (matvec(sub, x) - Iv.point(conic.h[rows])).divide_positive(Iv.point(coeff))  # x's shares are 0 here
        # at least a margin of 2^-50 of the row's other terms (their rounding is a few ulps of
        # them): a row that holds with equality in exact arithmetic (b_i = b_j, no drag: F = 0, no
        # share needed) has an interval slack of [-4.9e-324, ...], and scaling b keeps it at 0
        # (found: a repaired optimum with two equal speeds, rejected at every shrink). Only a
        # floor: added to every share, 2^-40 of them was 1.6e-8 of a tight ellipse's share at 10^6
        # points (2βd/unit² ~ 4e-5), more than the shrinks leave in it, and the DP's profile failed
        size = abs(sub) @ np.maximum(np.abs(x.lo), np.abs(x.hi))
        floor = up(up(size * 2.0 ** -50) / coeff)
        x.lo[sh] = x.hi[sh] = np.maximum(floor, up(up(need.hi) * (1 + 2.0 ** -48)))
    return x, times


def check_profile(problem: SpeedProblem, conic: ConicProblem, b: np.ndarray, first: str = "") -> Feasibility:
    """Whether squared speeds b (in conic.unit_mps², one per point) meet every exact row, rounding on
    the safe side, and their objective bound. `first`: a row block checked on its own before all
    rows (a rejection then costs that block's rows only: shrink_to_feasible's hint)."""
    b = np.asarray(b, dtype=float)
    if b.shape != (problem.n,) or not np.all(np.isfinite(b)) or np.any(b < 0):
        return Feasibility(False, math.nan, "the profile is not n finite squared speeds >= 0")
    built = point_x(problem, conic, b)
    if isinstance(built, str):
        return Feasibility(False, math.nan, built)
    x, times = built
    if first in conic.blocks and first not in DEFINITIONAL:
        rows = conic.blocks[first]
        failed = _block_failure(conic, first, slack(conic.csr, conic.h, x, rows))
        if failed is not None:
            return failed
    slack_all = slack(conic.csr, conic.h, x)
    for name, rows in conic.blocks.items():
        if name in DEFINITIONAL:
            continue
        failed = _block_failure(conic, name, slack_all[rows])
        if failed is not None:
            return failed
    if conic.kind == "time":
        assert times is not None
        return Feasibility(True, fsum_up(times.hi))
    return Feasibility(True, float(b[0]))


def _block_failure(conic: ConicProblem, name: str, s: Iv) -> Feasibility | None:
    """The failure of row block `name` given its slacks, or None when every row holds."""
    cone = conic.block_cones[name]
    if cone == "zero":
        bad = (s.lo != 0) | (s.hi != 0)
    elif cone == "nonneg":
        bad = s.lo < 0
    else:
        bad = np.repeat(outside_soc(s.lo.reshape(-1, 3), s.hi.reshape(-1, 3)), 3)
    if not np.any(bad):
        return None
    k = int(np.argmax(bad))
    if cone == "soc3":
        return Feasibility(False, math.nan, f"row {name} {k // 3} does not hold (cone slack "
                                            f"({s.lo[k]:.6g}, {s.lo[k + 1]:.6g}, {s.lo[k + 2]:.6g}))", name)
    return Feasibility(False, math.nan, f"row {name} {k} does not hold (slack in [{s.lo[k]:.3g}, {s.hi[k]:.3g}])",
                       name)


def shrink_to_feasible(problem: SpeedProblem, conic: ConicProblem, b: np.ndarray) -> tuple[np.ndarray, Feasibility]:
    """The first of b·(1 - eps), eps in SHRINK, that check_profile accepts (b_0 kept when the start
    speed is fixed), with its check; the last check when none is accepted. Each candidate's check
    takes the block the last one failed on first (Monza §7 at 10^6 points: a rejection on the power
    rows, 0.84 -> 0.45 s; two before the compensated mat-vec)."""
    check = Feasibility(False, math.nan, "no candidate")
    cand = b
    for eps in SHRINK:
        cand = b * (1 - eps)
        if problem.options.start == "exactly":
            cand[0] = b[0]
        check = check_profile(problem, conic, cand, check.block)
        if check.ok:
            return cand, check
    return cand, check
