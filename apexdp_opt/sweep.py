"""Sweeps: one task per case, in this process (jobs = 1) or on Dask distributed (an embedded
LocalCluster for jobs > 1, or an existing scheduler), each finished case appended at once to
`cases.jsonl` so that a crash loses at most the cases in flight, and a run that stopped can be
resumed from that file.

A task is `fn(*args) -> dict` (JSON-safe after `json_safe`). The engine adds `case_key`, `error`
(None, or the exception's type and message: the case failed and the sweep went on) and `retried`
(True when the worker running it died and Dask ran it again elsewhere).
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import os
import signal
import threading
import time
import sys
import uuid
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tqdm import tqdm

from .errors import ApexError
from .budget import deadline
from .model import json_safe_dict
from .report import check_out_dir

CASES_FILE = "cases.jsonl"
RUN_FILE = "run.json"
CLUSTER_FILE = "cluster.json"


# flags that say how to run, not what: the only ones --resume takes (the rest come from run.json)
HOW_FLAGS = ("--resume", "--jobs", "--scheduler", "--quiet", "--case-timeout")
# A case's budget (--case-timeout): its solvers get what is left of it as their own time limits;
# a case still running this long past it (a stall in Python, a solver ignoring its limit) is stopped
# (in-process by SIGALRM, on Dask by restarting its worker) and recorded as a timeout.
DEFAULT_CASE_TIMEOUT_S = 600.0
# --jobs auto: an embedded cluster (one worker per core) once the planned work pays for its start,
# else this process. Work is counted in point-solves (points x solver runs, the DP not counted).
# Measured 2026-12-16 on this 2-core machine, compare.py on 601-point seed tracks, 3 solvers x 3
# problems: 4 cases 6.1 s in-process vs 8.1 s on 2 workers; 24 cases 12.2 vs 12.9 s; 48 cases
# 17.5 vs 14.9 s: break-even near 28 cases, 28 x 601 x 9 = 1.5e5 point-solves.
AUTO_MIN_WORK = 1.5e5
# The studies' cases (a circuit at thousands of points, several certified solves each) take
# seconds apiece: with more than one case, auto always starts the cluster.
STUDY_WORK = math.inf
GRACE_S = 2.0


def add_sweep_args(p: argparse.ArgumentParser) -> None:
    """--jobs, --scheduler, --resume and --quiet, the same for compare.py and the studies."""
    p.add_argument("--jobs", type=_jobs, default="auto",
                   help="N > 1: an embedded Dask LocalCluster of N worker processes; 1: this process; auto "
                        "(default): one worker per core when the planned work pays for the cluster's start")
    p.add_argument("--scheduler", metavar="ADDRESS", help="run the cases on this Dask scheduler (tcp://host:8786)")
    p.add_argument("--resume", type=Path, metavar="DIR",
                   help="finish the run in DIR: its arguments from DIR/run.json, only the cases not in DIR/cases.jsonl")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--case-timeout", type=float, default=DEFAULT_CASE_TIMEOUT_S, metavar="S",
                   help=f"budget per case [s] (default {DEFAULT_CASE_TIMEOUT_S:g}): solvers get its remainder as "
                        "their time limits; a case over it is recorded as status timeout and the sweep goes on")


def parse_sweep_args(p: argparse.ArgumentParser, argv: Sequence[str] | None,
                     how_flags: Sequence[str] = HOW_FLAGS) -> argparse.Namespace:
    """Parse `argv`; with --resume DIR, the run's own arguments from DIR/run.json and only the
    `how_flags` from the command line. Sets args.argv (what run.json keeps) and args.out = DIR."""
    given = list(sys.argv[1:] if argv is None else argv)
    args = p.parse_args(given)
    args.argv = given
    if args.resume is not None:
        extra = [a.split("=")[0] for a in given if a.startswith("--") and a.split("=")[0] not in how_flags]
        if extra:
            p.error(f"--resume takes the run's arguments from {args.resume / RUN_FILE}; drop {', '.join(extra)}")
        try:
            stored = json.loads((args.resume / RUN_FILE).read_text(encoding="utf-8"))["argv"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            p.error(f"--resume {args.resume}: no readable {RUN_FILE} ({exc})")
        how = args
        args = p.parse_args(stored)
        args.argv, args.out = stored, how.resume
        for flag in how_flags:
            name = flag.lstrip("-").replace("-", "_")
            setattr(args, name, getattr(how, name))
    if args.jobs != "auto" and args.jobs < 1:
        p.error("--jobs needs N >= 1 or auto")
    if not (args.case_timeout > 0 and math.isfinite(args.case_timeout)):
        p.error(f"--case-timeout needs a finite number of seconds > 0, got {args.case_timeout:g}")
    if args.scheduler is not None and args.jobs not in (1, "auto"):
        p.error("--jobs starts an embedded cluster; with --scheduler the cluster's own workers run the cases")
    return args


def _jobs(text: str) -> int | str:
    if text == "auto":
        return text
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of worker processes or auto, got {text!r}") from None


def resolve_jobs(jobs: int | str, planned_work: float, scheduler: str | None = None) -> int:
    """--jobs as a number: `auto` is one worker per core from AUTO_MIN_WORK point-solves up (or
    with a scheduler, whose own workers run the cases), else 1."""
    if jobs != "auto":
        return int(jobs)
    if scheduler is not None:
        return 1
    return max(1, os.cpu_count() or 1) if planned_work >= AUTO_MIN_WORK else 1


def open_run(out: Path, settings: dict[str, Any], resume: bool) -> None:
    """Check the report folder before computing; a fresh run writes run.json (what --resume reads)
    and refuses a folder that already holds cases."""
    check_out_dir(out)
    if not resume and (out / CASES_FILE).exists():
        raise ApexError(f"{out / CASES_FILE} exists: resume it (--resume {out}) or choose another --out")
    if not resume:
        out.mkdir(parents=True, exist_ok=True)
        (out / RUN_FILE).write_text(json.dumps(settings, indent=2), encoding="utf-8")


@dataclass(frozen=True)
class Case:
    """One task: a unique key (what resume matches on), the arguments of the task function and
    the fields that name the case in its record, also when it fails."""

    key: str
    args: tuple[Any, ...]
    fields: dict[str, Any] = field(default_factory=dict)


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


def read_cases(path: Path) -> tuple[list[dict[str, Any]], int | None]:
    """The records of a cases.jsonl and the line number of a torn last line (None if intact).

    Only the last line can be torn (an interrupted append); it is reported and left out so that
    its case runs again. A line elsewhere that does not parse is an error naming it."""
    if not path.exists():
        return [], None
    lines = path.read_text(encoding="utf-8").split("\n")
    complete, tail = lines[:-1], lines[-1]  # every finished record ends with "\n"
    records, torn = [], None
    for lineno, line in enumerate(complete, start=1):
        try:
            rec = json.loads(line)
            if not isinstance(rec, dict) or "case_key" not in rec:
                raise ValueError("not a case record (no case_key)")
        except ValueError as exc:
            if lineno == len(complete) and not tail:
                torn = lineno
                break
            raise ApexError(f"{path}:{lineno}: not a case record ({exc}); only a torn last line is rerun") from None
        records.append(rec)
    if tail:  # a last line without its newline: the append was cut
        torn = len(complete) + 1
    return records, torn


class CaseLog:
    """Append-only cases.jsonl: one JSON object per line, flushed and synced per record."""

    def __init__(self, path: Path, keep_lines: int | None = None) -> None:
        if keep_lines is not None:  # drop a torn tail so that the next record starts its own line
            kept = path.read_text(encoding="utf-8").split("\n")[:keep_lines]
            path.write_text("".join(line + "\n" for line in kept), encoding="utf-8")
        self.path = path
        self._fh = path.open("a", encoding="utf-8")

    def append(self, record: dict[str, Any]) -> None:
        self._fh.write(json.dumps(record, allow_nan=False) + "\n")
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def close(self) -> None:
        self._fh.close()


class CaseTimeout(Exception):
    """Raised in a case that runs GRACE_S past its budget (in-process runs, by SIGALRM)."""


def _raise_timeout(signum: int, frame: Any) -> None:
    raise CaseTimeout


def attempt(fn: Callable[..., dict[str, Any]], case: Case, timeout_s: float | None = None,
            threads: int | None = None) -> dict[str, Any]:
    """Run one case within `timeout_s` [s] (None: no budget) with numba on `threads` threads (None:
    as it is); an exception becomes a failed record, a case over its budget a timeout record (the
    sweep goes on)."""
    t0 = time.monotonic()
    use_threads(threads)
    alarm = timeout_s is not None and threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGALRM, _raise_timeout) if alarm else None
    if alarm:
        assert timeout_s is not None
        signal.setitimer(signal.ITIMER_REAL, timeout_s + GRACE_S)
    try:
        with deadline(timeout_s):
            result = json_safe_dict(fn(*case.args))
    except CaseTimeout:
        return timeout_record(case, timeout_s, time.monotonic() - t0)
    except Exception as exc:  # a failed case is a result, named in the report
        return failed_record(case, f"{type(exc).__name__}: {exc}")
    finally:
        if alarm:
            signal.setitimer(signal.ITIMER_REAL, 0.0)
            signal.signal(signal.SIGALRM, previous)
    elapsed = time.monotonic() - t0
    if timeout_s is not None and elapsed > timeout_s:
        return timeout_record(case, timeout_s, elapsed)
    return {"case_key": case.key, **case.fields, **result, "error": None, "status": "ok", "retried": False}


def failed_record(case: Case, error: str, status: str = "failed") -> dict[str, Any]:
    """The record of a case that produced nothing but its error (`status` failed or timeout)."""
    return json_safe_dict({"case_key": case.key, **case.fields, "error": error, "status": status, "retried": False})


def timeout_record(case: Case, timeout_s: float | None, elapsed_s: float) -> dict[str, Any]:
    """The record of a case stopped by its budget."""
    return failed_record(case, f"timeout: the case ran {elapsed_s:.1f} s, over its budget of {timeout_s:g} s "
                               "(--case-timeout)", status="timeout")


def _suspicious(dask_scheduler: Any, keys: list[str]) -> dict[str, int]:
    """On the scheduler: how many workers died while running each task."""
    return {k: dask_scheduler.tasks[k].suspicious for k in keys if k in dask_scheduler.tasks}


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
            _run_on_dask(fn, todo, Path(out), jobs, scheduler, finish, case_timeout_s)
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


# Thread pools a worker process would start on every core: numba's (the chunked DP passes),
# OpenMP's and OpenBLAS's (MUMPS inside IPOPT). Measured (2026-12-15, 2 cores): two processes
# each solving the §7 DP on Monza 10^5 in a loop, 23.0-23.6 ms per solve with numba's default
# 2 threads each, 6.98 ms with 1 each. numba's share is set in the task's thread
# (numba.set_num_threads), not by NUMBA_NUM_THREADS: a worker spawned from a script re-imports
# the script, and numba with it, before the Nanny sets the worker's environment, so the variable
# changed under an imported numba and its next compilation raised "Cannot set NUMBA_NUM_THREADS
# to a different value" (every case of `make compare` failed on a fresh clone's cold cache).
# OpenMP and OpenBLAS read theirs when their library loads: effective for casadi's, which loads
# at a worker's first IPOPT solve; numpy's may already be loaded by that re-import.
THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS")


def core_share(jobs: int) -> int:
    """Each of `jobs` worker processes' share of the cores (at least 1)."""
    return max(1, (os.cpu_count() or 1) // jobs)


def worker_env(jobs: int, environ: dict[str, str] | None = None) -> dict[str, str]:
    """The embedded cluster's worker environment: each of `jobs` processes gets its share of the
    cores for the OpenMP and OpenBLAS pools, unless the variable is already set."""
    environ = dict(os.environ) if environ is None else environ
    return {var: environ.get(var, str(core_share(jobs))) for var in THREAD_VARIABLES}


def use_threads(threads: int | None) -> None:
    """Run this thread's numba parallel loops on `threads` threads (None: leave as is), at most
    the pool numba started."""
    if threads is not None:
        import numba

        pool = numba.config.NUMBA_NUM_THREADS  # type: ignore[attr-defined]  # set at runtime from the environment
        numba.set_num_threads(max(1, min(threads, pool)))


def worker_threads(threads: int | None) -> dict[str, Any]:
    """What a case on this worker runs with: numba's thread count and the thread variables."""
    import numba

    use_threads(threads)
    return {"numba": numba.get_num_threads(), **{var: os.environ.get(var) for var in THREAD_VARIABLES}}


def _executing(dask_worker: Any) -> list[str]:
    """On a worker: the keys of the tasks it is running now."""
    return [str(ts.key) for ts in dask_worker.state.executing]


def _run_on_dask(fn: Callable[..., dict[str, Any]], todo: Sequence[Case], out: Path, jobs: int,
                 scheduler: str | None, finish: Callable[[dict[str, Any]], None],
                 case_timeout_s: float | None = None) -> None:
    from distributed import Client, LocalCluster

    cluster, threads = None, None
    if scheduler is None:  # processes with one thread each: the solvers hold the GIL
        # The workers leave Ctrl-C to this process: started with SIGINT ignored, which they inherit
        # (and which keeps Python and asyncio from installing their handlers), they do not print
        # a traceback each when a terminal sends SIGINT to the whole process group; this process
        # cancels their cases and closes them. Their logs below ERROR stay quiet (cancelled tasks
        # warn otherwise).
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
        try:
            cluster = LocalCluster(n_workers=jobs, threads_per_worker=1, processes=True, dashboard_address=":0",
                                   env=worker_env(jobs), silence_logs=logging.ERROR)
        finally:
            signal.signal(signal.SIGINT, previous)
        threads = core_share(jobs)
        client = Client(cluster)
    else:
        client = Client(scheduler)
    futures: dict[Any, Case] = {}
    run_id = uuid.uuid4().hex[:12]  # task keys unique on a shared scheduler
    try:
        pids = client.run(os.getpid)
        address = client.scheduler.address if client.scheduler is not None else str(scheduler)
        (out / CLUSTER_FILE).write_text(json.dumps({"scheduler": address,
                                                    "dashboard": client.dashboard_link, "worker_pids": pids,
                                                    "worker_threads": _threads_of_cases(client, threads)}))
        sys.stderr.write(f"dask: {len(pids)} workers at {address}; dashboard {client.dashboard_link}\n")
        futures.update({client.submit(attempt, fn, c, case_timeout_s, threads, key=f"apexdp-case-{k}-{run_id}", pure=False): c
                        for k, c in enumerate(todo)})
        pending, started = set(futures), dict[str, float]()
        with _ctrl_c_between_calls() as stop:
            _collect(client, futures, pending, started, case_timeout_s, finish, stop)
    except KeyboardInterrupt:
        client.cancel(list(futures))
        raise
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _threads_of_cases(client: Any, threads: int | None) -> dict[str, Any]:
    """Per worker: what its cases run with, asked in a task (numba's count is per thread)."""
    workers = list(client.scheduler_info()["workers"])
    futures = [client.submit(worker_threads, threads, workers=[w], allow_other_workers=False, pure=False)
               for w in workers]
    return dict(zip(workers, client.gather(futures), strict=True))


@contextmanager
def _ctrl_c_between_calls() -> Iterator[threading.Event]:
    """Ctrl-C sets the event instead of raising inside a Dask call (distributed's sync() then
    logs a traceback of its own); the loop raises KeyboardInterrupt between calls, within a
    second. A second Ctrl-C raises at once."""
    stop = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return

    def on_sigint(signum: int, frame: Any) -> None:
        if stop.is_set():
            raise KeyboardInterrupt
        stop.set()

    previous = signal.signal(signal.SIGINT, on_sigint)
    try:
        yield stop
    finally:
        signal.signal(signal.SIGINT, previous)


def _collect(client: Any, futures: dict[Any, Case], pending: set[Any], started: dict[str, float],
             case_timeout_s: float | None, finish: Callable[[dict[str, Any]], None], stop: threading.Event) -> None:
    """Record each case as it finishes; stop stuck ones; raise KeyboardInterrupt once `stop` is set."""
    from distributed import wait

    while pending:
        if stop.is_set():
            raise KeyboardInterrupt
        try:
            done, pending = wait(pending, timeout=1.0, return_when="FIRST_COMPLETED")
        except TimeoutError:  # nothing finished within the second: look for stuck cases
            done = set()
        for fut in done:
            case = futures[fut]
            deaths = client.run_on_scheduler(_suspicious, keys=[fut.key]).get(fut.key, 0)
            try:
                rec = fut.result()
            except Exception as exc:
                rec = failed_record(case, f"{type(exc).__name__}: {exc}")
            rec["retried"] = deaths > 0
            finish(rec)
        if case_timeout_s is not None and pending:
            pending -= _stop_stuck(client, futures, pending, started, case_timeout_s, finish)


def _stop_stuck(client: Any, futures: dict[Any, Case], pending: set[Any], started: dict[str, float],
                case_timeout_s: float, finish: Callable[[dict[str, Any]], None]) -> set[Any]:
    """The futures whose case has run GRACE_S past its budget on its worker (a worker thread
    cannot be interrupted): each is cancelled, its worker restarted and a timeout recorded."""
    now = time.monotonic()
    try:
        running = client.run(_executing)
    except Exception:  # a worker restarting or gone: look again next time
        return set()
    by_key = {f.key: f for f in pending}
    stuck: set[Any] = set()
    for worker, keys in running.items():
        for key in keys:
            started.setdefault(key, now)
            if key in by_key and now - started[key] > case_timeout_s + GRACE_S:
                fut = by_key[key]
                client.cancel([fut])
                client.restart_workers([worker], raise_for_error=False)
                finish(timeout_record(futures[fut], case_timeout_s, now - started[key]))
                stuck.add(fut)
    return stuck

