"""Constant-memory statistics for long-running services (latency, lateness)."""

from __future__ import annotations

import numpy as np


class Histogram:
    """Durations in 1 us bins up to ``limit_s``, plus an overflow count and the exact max:
    percentiles without keeping every sample, so a soak does not grow memory."""

    def __init__(self, limit_s: float = 0.05) -> None:
        self._bins = np.zeros(int(limit_s * 1e6) + 1, dtype=np.int64)
        self.count = 0
        self.max_s = 0.0
        self._sum = 0.0

    def add(self, seconds: float) -> None:
        us = int(seconds * 1e6)
        self._bins[us if 0 <= us < len(self._bins) else (0 if us < 0 else -1)] += 1
        self.count += 1
        self._sum += seconds
        if seconds > self.max_s:
            self.max_s = seconds

    def percentile(self, p: float) -> float:
        """The p-th percentile [s], to 1 us (the last bin collects everything beyond the limit)."""
        if self.count == 0:
            return float("nan")
        rank = int(np.ceil(p / 100.0 * self.count))
        k = int(np.searchsorted(np.cumsum(self._bins), max(rank, 1)))
        return min(k * 1e-6, self.max_s) if k < len(self._bins) - 1 else self.max_s

    def summary_us(self, percentiles: tuple[float, ...] = (50.0, 99.0, 99.9)) -> dict[str, float | int]:
        """count, mean and percentiles in microseconds."""
        out: dict[str, float | int] = {"count": self.count}
        if self.count:
            out["mean_us"] = round(self._sum / self.count * 1e6, 1)
            for p in percentiles:
                out[f"p{p:g}_us"] = round(self.percentile(p) * 1e6, 1)
            out["max_us"] = round(self.max_s * 1e6, 1)
        return out


class StepTiming:
    """How long a law's ``step`` took, against the cycle it must fit in: the distribution and
    how many steps overran the cycle (a plug-in's cost, counted as the host sees it). The
    first step is apart: it loads the compiled code (seconds, once per process)."""

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self.times = Histogram()
        self.first_s: float | None = None
        self.over_period = 0

    def add(self, seconds: float) -> None:
        if self.first_s is None:
            self.first_s = seconds
            return
        self.times.add(seconds)
        if seconds > self.period_s:
            self.over_period += 1

    def summary(self) -> dict[str, float | int | None]:
        first = None if self.first_s is None else round(self.first_s * 1e6, 1)
        return {**self.times.summary_us((50.0, 99.0)), "over_period": self.over_period, "first_us": first}
