"""Sweeps: one task per case (apexdp_opt.tasks), in this process (jobs = 1) or on Dask distributed
(apexdp_opt.cluster: an embedded LocalCluster for jobs > 1, or an existing scheduler), each
finished case appended at once to the run folder's `cases.jsonl` (apexdp_opt.runstore) so that a
run that stopped can be resumed from that file.

A task is `fn(*args) -> dict` (JSON-safe after `json_safe`). The engine adds `case_key`, `error`
(None, or the exception's type and message: the case failed and the sweep went on) and `retried`
(True when the worker running it died and Dask ran it again elsewhere).
"""
from __future__ import annotations

import math
import os
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tqdm import tqdm

from .cluster import run_on_dask
from .errors import ApexError
from .runstore import CASES_FILE, CaseLog, read_cases
from .tasks import DEFAULT_CASE_TIMEOUT_S, Case, attempt

# --jobs auto: an embedded cluster (one worker per core) once the planned work pays for its start,
# else this process. Work is counted in point-solves (points x solver runs, the DP not counted).
# Measured 2026-12-16 on this 2-core machine, compare.py on 601-point seed tracks, 3 solvers x 3
# problems: 4 cases 6.1 s in-process vs 8.1 s on 2 workers; 24 cases 12.2 vs 12.9 s; 48 cases
# 17.5 vs 14.9 s: break-even near 28 cases, 28 x 601 x 9 = 1.5e5 point-solves.
AUTO_MIN_WORK = 1.5e5
# The studies' cases (a circuit at thousands of points, several certified solves each) take
# seconds apiece: with more than one case, auto always starts the cluster.
STUDY_WORK = math.inf


def resolve_jobs(jobs: int | str, planned_work: float, scheduler: str | None = None) -> int:
    """--jobs as a number: `auto` is one worker per core from AUTO_MIN_WORK point-solves up (or
    with a scheduler, whose own workers run the cases), else 1."""
    if jobs != "auto":
        return int(jobs)
    if scheduler is not None:
        return 1
    return max(1, os.cpu_count() or 1) if planned_work >= AUTO_MIN_WORK else 1


@dataclass
class SweepOutcome:
    """What a sweep produced: every record in case order (resumed ones included)."""

    records: list[dict[str, Any]]
    interrupted: bool = False
    resumed: int = 0
    torn_line: int | None = None  # line number of a torn last record (rerun now, or by the next --resume)
    retried: list[str] = field(default_factory=list)

    @property
    def failed(self) -> list[dict[str, Any]]:
        """The records of cases that raised."""
        return [r for r in self.records if r["error"] is not None]


def run_sweep(fn: Callable[..., dict[str, Any]], cases: Sequence[Case], out: Path, jobs: int = 1,
              scheduler: str | None = None, resume: bool = False, progress: bool = True,
              on_record: Callable[[dict[str, Any]], None] | None = None,
              case_timeout_s: float | None = DEFAULT_CASE_TIMEOUT_S) -> SweepOutcome:
    """Run every case not yet in out/cases.jsonl (all of them unless `resume`), appending each
    record as it finishes, each within `case_timeout_s` [s]. Ctrl-C stops the sweep: the finished
    records stay, `interrupted` is set."""
    path = Path(out) / CASES_FILE
    done, torn = read_cases(path) if resume else ([], None)
    if not resume and path.exists() and path.stat().st_size:
        raise ApexError(f"{path} exists: resume it (--resume {out}) or choose another --out")
    Path(out).mkdir(parents=True, exist_ok=True)
    planned = {c.key: k for k, c in enumerate(cases)}
    seen: dict[str, dict[str, Any]] = {}
    for rec in done:
        if rec["case_key"] not in planned:
            raise ApexError(f"{path}: case {rec['case_key']!r} is not one of this run's cases")
        if rec["case_key"] in seen:
            raise ApexError(f"{path}: case {rec['case_key']!r} appears twice")
        seen[rec["case_key"]] = rec
    todo = [c for c in cases if c.key not in seen]
    outcome = SweepOutcome(records=[], resumed=len(seen), torn_line=torn)
    log = CaseLog(path, keep_lines=None if torn is None else torn - 1)
    bar = tqdm(total=len(cases), initial=len(seen), unit="case", file=sys.stderr,
               disable=not progress or not sys.stderr.isatty())
    failed = sum(r["error"] is not None for r in seen.values())

    def finish(rec: dict[str, Any]) -> None:
        nonlocal failed
        log.append(rec)
        seen[rec["case_key"]] = rec
        failed += rec["error"] is not None
        if rec["retried"]:
            outcome.retried.append(rec["case_key"])
        bar.update()
        bar.set_postfix(failed=failed, retried=len(outcome.retried))
        if on_record is not None:
            on_record(rec)

    try:
        if jobs == 1 and scheduler is None:
            for case in todo:
                finish(attempt(fn, case, case_timeout_s))
        else:
            run_on_dask(fn, todo, Path(out), jobs, scheduler, finish, case_timeout_s)
    except KeyboardInterrupt:
        outcome.interrupted = True
    finally:
        bar.close()
        log.close()
    # The file is the record of the run (a Ctrl-C can land between an append and the bookkeeping).
    records, torn_now = read_cases(path)
    if torn_now is not None:
        outcome.torn_line = torn_now
    outcome.records = sorted(records, key=lambda r: planned[r["case_key"]])
    return outcome


