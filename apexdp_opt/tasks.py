"""One case as a task: what identifies it, and running it within its budget, where an exception
or an overrun becomes the case's record instead of stopping the sweep (apexdp_opt.sweep runs the
tasks, here or on Dask)."""
from __future__ import annotations

import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from .budget import deadline
from .model import json_safe_dict

# A case's budget (--case-timeout): its solvers get what is left of it as their own time limits;
# a case still running this long past it (a stall in Python, a solver ignoring its limit) is stopped
# (in-process by SIGALRM, on Dask by restarting its worker) and recorded as a timeout.
DEFAULT_CASE_TIMEOUT_S = 600.0
GRACE_S = 2.0


@dataclass(frozen=True)
class Case:
    """One task: a unique key (what resume matches on), the arguments of the task function and
    the fields that name the case in its record, also when it fails."""

    key: str
    args: tuple[Any, ...]
    fields: dict[str, Any] = field(default_factory=dict)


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


def use_threads(threads: int | None) -> None:
    """Run this thread's numba parallel loops on `threads` threads (None: leave as is), at most
    the pool numba started."""
    if threads is not None:
        import numba

        pool = numba.config.NUMBA_NUM_THREADS  # type: ignore[attr-defined]  # set at runtime from the environment
        numba.set_num_threads(max(1, min(threads, pool)))
