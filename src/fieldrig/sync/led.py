"""The LED marker (paper III.A, Eq. 10-11) and its flicker edges.

Marker: count events per pixel over whole flicker periods (matrix D, per polarity
D+ and D-); the coarse position is the argmax of D; the fine position is the
centroid over the (2q+1)^2 window about it, weighted by D' = min(D+, D-), which
keeps pixels the flicker drives (as many ON as OFF events) and drops one-sided
ones (a hot pixel, an edge of something moving).

Flicker edges: the marker's ON events come in one burst per period (the LED
turning on), its OFF events in another. Each burst's median event time is one
edge; a straight line through the edges against their period number gives the
flicker period, and edges of two cameras with the same number are the same
physical transition of the LED.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DEFAULT_HALF_WINDOW = 3
"""q of Eq. 11: the centroid window is 7 x 7 pixels."""
MIN_BURST_EVENTS = 2
"""A burst with fewer events is noise, not an LED edge."""


@dataclass(frozen=True)
class LedMarker:
    x: float
    """Sub-pixel column of the marker (Eq. 11)."""
    y: float
    coarse: tuple[int, int]
    """Argmax of D (Eq. 10): the pixel with the most events."""
    events: int
    """Events in the centroid window over the counted periods."""
    weight: float
    """Sum of D' over the window: how strongly the flicker drives it."""


def count_matrices(events: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel event counts ``(D+, D-)`` as (height, width) arrays."""
    flat = events["y"].astype(np.int64) * width + events["x"].astype(np.int64)
    on = events["p"] == 1
    size = width * height
    d_on = np.bincount(flat[on], minlength=size)[:size].reshape(height, width)
    d_off = np.bincount(flat[~on], minlength=size)[:size].reshape(height, width)
    return d_on, d_off


def whole_periods(events: np.ndarray, period_us: float) -> np.ndarray:
    """The events of the longest span of whole flicker periods from the first event."""
    if len(events) == 0:
        return events
    t0 = events["t"][0]
    periods = np.floor((events["t"][-1] - t0) / period_us)
    if periods < 1:
        return events
    return events[events["t"] < t0 + periods * period_us]


def find_led_marker(events: np.ndarray, width: int, height: int, period_us: float,
                    q: int = DEFAULT_HALF_WINDOW,
                    search: tuple[float, float, float] | None = None) -> LedMarker | None:
    """Eq. 10-11 on ``events`` (time-sorted); None if nothing flickers.

    ``search = (u, v, radius)`` restricts the argmax to a disc about the expected
    position (the station knows where the LED is); the paper searches the frame.
    """
    events = whole_periods(events, period_us)
    if len(events) == 0:
        return None
    d_on, d_off = count_matrices(events, width, height)
    d = d_on + d_off
    if search is not None:
        u, v, radius = search
        rows, cols = np.ogrid[:height, :width]
        d = np.where((cols - u) ** 2 + (rows - v) ** 2 <= radius**2, d, 0)
    y0, x0 = np.unravel_index(int(np.argmax(d)), d.shape)
    if d[y0, x0] == 0:
        return None
    ys, xs = slice(max(y0 - q, 0), y0 + q + 1), slice(max(x0 - q, 0), x0 + q + 1)
    weight = np.minimum(d_on[ys, xs], d_off[ys, xs]).astype(float)
    total = float(weight.sum())
    if total == 0:
        return None
    rows, cols = np.mgrid[ys, xs]
    return LedMarker(x=float((cols * weight).sum() / total), y=float((rows * weight).sum() / total),
                     coarse=(int(x0), int(y0)), events=int(d_on[ys, xs].sum() + d_off[ys, xs].sum()),
                     weight=total)


def marker_events(events: np.ndarray, marker: LedMarker, q: int = DEFAULT_HALF_WINDOW) -> np.ndarray:
    """Events inside the marker's centroid window."""
    x0, y0 = marker.coarse
    inside = ((np.abs(events["x"].astype(np.int64) - x0) <= q)
              & (np.abs(events["y"].astype(np.int64) - y0) <= q))
    return events[inside]


@dataclass(frozen=True)
class FlickerEdges:
    """One polarity's edges: period number and median burst time (us, master timeline)."""

    polarity: int
    k: np.ndarray
    t: np.ndarray
    phase_us: float
    """Where in the period (from ``t_ref``) the bursts sit."""


def burst_phase(t: np.ndarray, t_ref: float, period_us: float) -> float:
    """Circular mean of the events' phase in the flicker period, in [0, period)."""
    angle = 2 * np.pi * ((t - t_ref) % period_us) / period_us
    mean = np.arctan2(np.sin(angle).mean(), np.cos(angle).mean())
    return float((mean % (2 * np.pi)) * period_us / (2 * np.pi))


def flicker_edges(events: np.ndarray, polarity: int, t_ref: float, period_us: float,
                  phase_us: float | None = None) -> FlickerEdges:
    """Edges of one polarity: one median time per burst, numbered from ``t_ref``.

    Events further than a quarter period from their burst's centre are not used.
    ``phase_us`` (where the bursts sit) is estimated when not given.
    """
    t = events["t"][events["p"] == polarity].astype(float)
    if len(t) == 0:
        return FlickerEdges(polarity, np.empty(0, np.int64), np.empty(0), float("nan"))
    phase = burst_phase(t, t_ref, period_us) if phase_us is None else phase_us
    position = (t - t_ref - phase) / period_us
    k = np.rint(position).astype(np.int64)
    near = np.abs(position - k) < 0.25
    t, k = t[near], k[near]
    order = np.argsort(k, kind="stable")  # within one k the times stay sorted (events are)
    t, k = t[order], k[order]
    starts = np.flatnonzero(np.concatenate([[True], np.diff(k) != 0]))
    counts = np.diff(np.concatenate([starts, [len(k)]]))
    lower = t[starts + (counts - 1) // 2]
    upper = t[starts + counts // 2]
    keep = counts >= MIN_BURST_EVENTS
    return FlickerEdges(polarity, k[starts][keep], ((lower + upper) / 2)[keep], phase)


def fit_period(edges: FlickerEdges) -> tuple[float, float] | None:
    """``(period_us, its standard error)`` from edge times against period number."""
    if len(edges.k) < 3:
        return None
    k = edges.k.astype(float)
    slope, intercept = np.polyfit(k, edges.t, 1)
    residuals = edges.t - (intercept + slope * k)
    dof = len(k) - 2
    sigma = np.sqrt((residuals**2).sum() / dof) if dof > 0 else 0.0
    spread = np.sqrt(((k - k.mean()) ** 2).sum())
    return float(slope), float(sigma / spread) if spread > 0 else float("inf")
