"""A per-case time budget (compare.py and the studies: --case-timeout): what the solvers read to
set their own limits (Clarabel `time_limit`, IPOPT `max_wall_time`), so that a case ends on time
with its solvers' own status instead of being cut off."""
from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar

_DEADLINE: ContextVar[float | None] = ContextVar("apexdp_deadline", default=None)
# A solver is given at least this much [s], even when the budget is nearly spent: the case is then
# recorded as a timeout anyway, and a solver limit of 0 is an error for some solvers.
MIN_SOLVER_S = 0.05


@contextmanager
def deadline(seconds: float | None) -> Iterator[None]:
    """Within the block, solvers stop by `seconds` [s] from now (None: no budget)."""
    token = _DEADLINE.set(None if seconds is None else time.monotonic() + seconds)
    try:
        yield
    finally:
        _DEADLINE.reset(token)


def remaining_s() -> float | None:
    """Seconds left in the current budget (at least MIN_SOLVER_S), or None without one."""
    end = _DEADLINE.get()
    return None if end is None else max(MIN_SOLVER_S, end - time.monotonic())
