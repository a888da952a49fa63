"""The firelight onset of one camera: where no clock link exists, the flash is the link.

The detonation's light reaches every camera within nanoseconds of the others (22 m
is 73 ns), and every pixel that sees the sky or the ground responds, so the
frame-wide event rate jumps by orders of magnitude within tens of microseconds.
The onset is the time the smoothed rate first reaches half its peak above the
baseline, interpolated between 1 us bins. Its uncertainty follows from how sharp the
rise is: cameras with other biases or optics respond at another point of the rise,
so a tenth of the 10-90 % rise time is taken as the systematic part, added in
quadrature to the statistical error of the crossing (Poisson counts over the
rate's slope) and to the timestamp quantum.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

COARSE_BIN_US = 10
FLASH_FACTOR = 50.0
"""A coarse bin this many times the median rate (and MIN_FLASH_EVENTS) is the flash."""
MIN_FLASH_EVENTS = 1000
SMOOTH_US = 5
"""Width of the moving average over 1 us bins before the crossings are read."""
SEARCH_BEFORE_US, SEARCH_AFTER_US = 100, 400
SHARPNESS_FRACTION = 0.1
"""Systematic uncertainty of the onset as a fraction of the 10-90 % rise time."""
QUANTUM_US = 1 / np.sqrt(12)
"""Standard deviation of integer-microsecond stamping."""


@dataclass(frozen=True)
class FlashOnset:
    """One camera's firelight onset (its own clock)."""

    t_us: float
    """Half-peak crossing of the frame-wide rate."""
    uncertainty_us: float
    rise_us: float
    """10-90 % rise time of the rate."""
    peak_events_per_us: float


def find_flash_onset(t: np.ndarray) -> FlashOnset | None:
    """The flash onset in sorted event times ``t`` (one camera, any clock), or None."""
    t = np.asarray(t, dtype=np.int64)
    if len(t) < MIN_FLASH_EVENTS:
        return None
    t0 = int(t[0])
    coarse = np.bincount((t - t0) // COARSE_BIN_US)
    baseline = max(float(np.median(coarse)), 1.0)
    above = np.flatnonzero((coarse > FLASH_FACTOR * baseline) & (coarse >= MIN_FLASH_EVENTS))
    if len(above) == 0:
        return None
    start = t0 + int(above[0]) * COARSE_BIN_US - SEARCH_BEFORE_US
    lo, hi = np.searchsorted(t, [start, start + SEARCH_BEFORE_US + SEARCH_AFTER_US])
    fine = np.bincount(t[lo:hi] - start, minlength=SEARCH_BEFORE_US + SEARCH_AFTER_US).astype(float)
    rate = np.convolve(fine, np.ones(SMOOTH_US) / SMOOTH_US, mode="same")
    rate -= baseline / COARSE_BIN_US
    peak_at = int(np.argmax(rate))
    peak = float(rate[peak_at])
    if peak <= 0:
        return None
    rising = rate[: peak_at + 1]
    t10, t50, t90 = (_crossing(rising, level * peak) for level in (0.1, 0.5, 0.9))
    rise = max(t90 - t10, 1.0)
    slope = 0.8 * peak / rise  # events per us per us, through the middle of the rise
    statistical = np.sqrt(0.5 * peak / SMOOTH_US) / slope
    uncertainty = float(np.sqrt(statistical**2 + (SHARPNESS_FRACTION * rise) ** 2 + QUANTUM_US**2))
    # Bin i holds [start + i, start + i + 1): its centre is start + i + 0.5.
    return FlashOnset(t_us=start + t50 + 0.5, uncertainty_us=uncertainty, rise_us=float(rise),
                      peak_events_per_us=peak)


def _crossing(rate: np.ndarray, level: float) -> float:
    """Last upward crossing of ``level`` before the peak, linearly interpolated (bins)."""
    below = np.flatnonzero(rate < level)
    if len(below) == 0:
        return 0.0
    i = int(below[-1])
    if i + 1 >= len(rate):
        return float(i)
    return i + (level - rate[i]) / (rate[i + 1] - rate[i])
