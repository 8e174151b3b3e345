"""When the DP's passes run in parallel chunks: below a size, never; above it, as measured on this
machine now (apexdp_opt.dp calls `chunked` for every pass; the chunked passes are exact, so the
choice changes only the time)."""
from __future__ import annotations

import statistics
import time
from collections import deque
from collections.abc import Callable
from typing import TypeVar

import numba


class ChunkChooser:
    """Parallel chunks or one sequential pass, by the measured cost of recent calls: the median
    seconds per point of each mode over its last WINDOW calls, the other mode tried every EXPLORE
    calls. Chunks wait for every thread, and beside busy processes the OS deschedules some.
    Measured side by side (`make bench ARGS="--groups load --sizes 10000,100000"`, 2026-12-16, 2
    cores, the §7 lap on Monza, median / 99th percentile of 200 calls): idle at 10^5, chosen 2.68 /
    4.91 ms, always chunks 2.62 / 2.85, always sequential 5.45 / 6.66; beside one busy process per
    core, chosen 9.32 / 23.4, chunks 24.0 / 28.0, sequential 9.16 / 14.9; at 10^4 beside busy,
    chosen 0.52 / 16.0, chunks 0.29 / 23.2, sequential 0.51 / 4.6. Results are bitwise the same
    either way (the chunked passes are exact)."""

    WINDOW = 5
    EXPLORE = 32

    def __init__(self) -> None:
        self.samples: dict[bool, deque[float]] = {True: deque(maxlen=self.WINDOW), False: deque(maxlen=self.WINDOW)}
        self.calls = 0

    def parallel(self) -> bool:
        """Whether the next call runs in chunks."""
        self.calls += 1
        chunks, sequential = self.samples[True], self.samples[False]
        if len(chunks) < self.WINDOW or len(sequential) < self.WINDOW:
            return len(chunks) <= len(sequential)
        best = statistics.median(chunks) <= statistics.median(sequential)
        return (not best) if self.calls % self.EXPLORE == 0 else best

    def record(self, parallel: bool, seconds_per_point: float) -> None:
        self.samples[parallel].append(seconds_per_point)


# one per pass kind: their costs per point differ (the §7 driving pass solves a cubic per point;
# "tables": both passes of MODEL.md §12's DP, apexdp_opt.tables.dp)
CHOICES = {kind: ChunkChooser() for kind in ("linear backward", "linear forward", "brake", "drive", "tables")}
T = TypeVar("T")


def chunked(choice: ChunkChooser, n: int, parts: int | None, min_points: int, run: Callable[[int], T]) -> T:
    """run(parts): with `parts` given as asked; below `min_points` sequentially; else in chunks
    (one per numba thread) or sequentially as `choice` has measured faster."""
    if parts is not None or n < min_points:
        return run(1 if parts is None else parts)
    chunks = choice.parallel()
    t0 = time.perf_counter()
    out = run(numba.get_num_threads() if chunks else 1)
    choice.record(chunks, (time.perf_counter() - t0) / n)
    return out
