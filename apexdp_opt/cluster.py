"""Sweeps on Dask distributed: an embedded LocalCluster (one single-threaded worker process per
share of the cores) or a running scheduler; finished cases are handed back as they come, stuck ones
stopped by restarting their worker, and a Ctrl-C is the client's alone (apexdp_opt.sweep decides
when to come here)."""
from __future__ import annotations

import json
import logging
import os
import signal
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from .errors import ApexError
from .runstore import CLUSTER_FILE
from .tasks import GRACE_S, Case, attempt, failed_record, timeout_record, use_threads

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


def worker_threads(threads: int | None) -> dict[str, Any]:
    """What a case on this worker runs with: numba's thread count and the thread variables."""
    import numba

    use_threads(threads)
    return {"numba": numba.get_num_threads(), **{var: os.environ.get(var) for var in THREAD_VARIABLES}}


def _executing(dask_worker: Any) -> list[str]:
    """On a worker: the keys of the tasks it is running now."""
    return [str(ts.key) for ts in dask_worker.state.executing]


def run_on_dask(fn: Callable[..., dict[str, Any]], todo: Sequence[Case], out: Path, jobs: int,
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
        # (signal handlers can only be set from the main thread; a sweep started from another
        # thread leaves SIGINT as it is)
        main = threading.current_thread() is threading.main_thread()
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
        try:
            cluster = LocalCluster(n_workers=jobs, threads_per_worker=1, processes=True, dashboard_address=":0",
                                   env=worker_env(jobs), silence_logs=logging.ERROR)
        finally:
            if main:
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
        _check_loadable(client, fn)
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


def _loadable(blob: bytes) -> str | None:
    """On a worker: None when the pickled task function loads here, else why not."""
    import pickle

    try:
        pickle.loads(blob)
    except Exception as exc:  # the reason is the answer
        return f"{type(exc).__name__}: {exc}"
    return None


def _check_loadable(client: Any, fn: Callable[..., Any]) -> None:
    """Raise ApexError unless every worker can load the task function: a worker that cannot (a
    function from a module only this process imports) loses its link to the scheduler while it is
    sent the task, and the case then hangs with no worker executing it (seen: a study run
    in-process from a test, whose module the spawned workers could not import). The cases'
    arguments are the package's own types (and can be large: a 10^7-point track), so only the
    function is sent."""
    import cloudpickle

    failures = {worker: why for worker, why in client.run(_loadable, cloudpickle.dumps(fn)).items() if why is not None}
    if failures:
        worker, why = next(iter(failures.items()))
        raise ApexError(f"the Dask workers cannot load the case function {fn.__module__}.{fn.__qualname__} "
                        f"({len(failures)} of them; {worker}: {why}): define it in a module they can import")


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


def _suspicious(dask_scheduler: Any, keys: list[str]) -> dict[str, int]:
    """On the scheduler: how many workers died while running each task."""
    return {k: dask_scheduler.tasks[k].suspicious for k in keys if k in dask_scheduler.tasks}
