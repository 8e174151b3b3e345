"""Simulated time -> where the car is: shared by `apexdp animate` and the viewer."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .model import SpeedProblem
from .simulate import COAST_OUT_S, Frame, SimulationResult


@dataclass(frozen=True)
class Playback:
    """A simulation replayed in time. After a failure the car leaves the line along its last
    heading, slowing uniformly to rest over the 2 s coast-out."""

    problem: SpeedProblem
    simulation: SimulationResult

    @property
    def duration_s(self) -> float:
        return self.simulation.total_time_s

    @property
    def _times(self) -> np.ndarray:
        return np.array([f.elapsed_s for f in self.simulation.frames])

    def frame_at(self, t_s: float) -> Frame:
        """The last frame reached by time t (clamped to the run)."""
        k = int(np.searchsorted(self._times, t_s, side="right")) - 1
        return self.simulation.frames[max(0, min(k, len(self.simulation.frames) - 1))]

    def position_at(self, t_s: float) -> np.ndarray:
        """Car position [m] at time t, interpolated in time between frames."""
        frames, times = self.simulation.frames, self._times
        t_s = float(np.clip(t_s, 0.0, self.duration_s))
        last = frames[-1]
        if t_s >= times[-1]:
            base = np.array([last.x_m, last.y_m])
            if self.simulation.success:
                return base
            tau = min(t_s - times[-1], COAST_OUT_S)
            return base + self.heading(last.index) * last.speed_mps * (tau - tau**2 / (2 * COAST_OUT_S))
        k = int(np.searchsorted(times, t_s, side="right")) - 1
        a, b = frames[k], frames[k + 1]
        span = b.elapsed_s - a.elapsed_s
        w = 0.0 if span <= 0 else (t_s - a.elapsed_s) / span
        return (1 - w) * np.array([a.x_m, a.y_m]) + w * np.array([b.x_m, b.y_m])

    def heading(self, index: int) -> np.ndarray:
        """Unit direction of travel at a point (towards the next point, or from the previous)."""
        xy, n = self.problem.xy_m, self.problem.n
        nxt = (index + 1) % n if (self.problem.closed or index + 1 < n) else index
        prev = index if nxt != index else index - 1
        v = xy[nxt] - xy[prev]
        return v / max(float(np.hypot(*v)), 1e-12)

    def speed_ratio(self) -> np.ndarray:
        """Planned speed over local limit at every point (1 = on the limit; > 1 = will fail).
        Points past a failure keep the failing speed."""
        v = np.full(self.problem.n, self.simulation.frames[-1].speed_mps)
        for f in self.simulation.frames[: self.problem.n]:
            v[f.index] = f.speed_mps
        return v / self.problem.local_limit_mps()
