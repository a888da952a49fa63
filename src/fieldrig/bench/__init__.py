"""``fieldrig bench``: one module per section, each comparing fieldrig with its peers.

A section module defines ``NAME`` and ``run(quick: bool) -> list[BenchResult]``.
Each result is a rate in M events/s (or another unit) measured in this run, with the
peer it is compared against, so the ratio is always from the same machine and run.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass


@dataclass
class BenchResult:
    section: str
    name: str
    value: float
    unit: str = "M events/s"
    baseline: str | None = None
    """Name of the result (same section) this one is compared with."""
    target: float | None = None
    """The issue's target for this measurement, if it has one."""
    lower_is_better: bool = False
    """True for times and latencies: the target is a ceiling, not a floor."""
    note: str = ""

    @property
    def meets_target(self) -> bool | None:
        if self.target is None:
            return None
        return self.value <= self.target if self.lower_is_better else self.value >= self.target

    def to_dict(self) -> dict:
        return asdict(self)


def best_of(fn: Callable[[], object], repeat: int = 5) -> float:
    """Median wall time in seconds of ``repeat`` calls (after one warm-up call)."""
    fn()
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    times.sort()
    return times[len(times) // 2]
