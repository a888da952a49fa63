"""Numba kernels of the event-camera model: counter-based randomness and event bursts.

Every random number is a hash of (key, counter), never a draw from a stream, so an
event's existence and time depend only on its pixel (and slot or edge), not on
which time window asked for it: windows concatenate exactly and a seed fixes all.
The plain NumPy references these kernels are checked against live in
tests/test_sim_kernels.py.
"""

from __future__ import annotations

import numba
import numpy as np

GOLDEN = np.uint64(0x9E3779B97F4A7C15)
COUNT_SALT = np.uint64(0xC2B2AE3D27D4EB4F)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_UNIT = 1.0 / 9007199254740992.0  # 2^-53
JITTER_CLIP = 4.0
"""Jitter is a normal clipped at this many sigmas, so every burst has hard time bounds."""


@numba.njit(cache=True, inline="always")
def mix(z: np.uint64) -> np.uint64:
    """SplitMix64 finaliser: a bijective, well-scrambled hash of one 64-bit word."""
    z = (z ^ (z >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    return z ^ (z >> np.uint64(31))


@numba.njit(cache=True, inline="always")
def unit(key: np.uint64, counter: np.uint64) -> float:
    """Uniform in (0, 1]: the counter-th number of the stream named by ``key``."""
    h = mix(key + counter * GOLDEN)
    return (float(h >> np.uint64(11)) + 1.0) * _UNIT


@numba.njit(cache=True, inline="always")
def clipped_normal(key: np.uint64, counter: np.uint64) -> float:
    """Standard normal (Box-Muller on two uniforms), clipped at +-JITTER_CLIP."""
    a = unit(key, counter)
    b = unit(key, counter + np.uint64(1))
    z = np.sqrt(-2.0 * np.log(a)) * np.cos(2.0 * np.pi * b)
    return min(max(z, -JITTER_CLIP), JITTER_CLIP)


@numba.njit(cache=True, inline="always")
def poisson_from(mean: float, p0: float, u: float) -> int:
    """Poisson draw by inversion of the uniform ``u``, given ``p0 = exp(-mean)``."""
    p = p0
    cdf = p
    k = 0
    while u > cdf and k < 1000:
        k += 1
        p *= mean / k
        cdf += p
    return k


@numba.njit(cache=True, inline="always")
def poisson(mean: float, key: np.uint64) -> int:
    """Poisson draw by inversion (means here are below ~50; exact up to rounding)."""
    if mean <= 0.0:
        return 0
    return poisson_from(mean, np.exp(-mean), unit(key, np.uint64(0)))


@numba.njit(cache=True, nogil=True)
def poisson_counts(means, keys):
    """One Poisson draw per key, key i with mean ``means[i % len(means)]``.

    The keys are salted so the draws are independent of the jitter the same keys drive.
    """
    out = np.empty(len(keys), np.int32)
    n = len(means)
    for i in range(len(keys)):
        out[i] = poisson(means[i % n], mix(keys[i] ^ COUNT_SALT))
    return out


@numba.njit(cache=True, nogil=True)
def stream_keys(base, rows, n_cols):
    """Independent stream keys for a grid (row r, column c) -> index r * n_cols + c.

    Rows are edge or slot numbers, columns pixels; one row 0 for per-pixel streams.
    """
    out = np.empty(len(rows) * n_cols, np.uint64)
    for r in range(len(rows)):
        row_key = mix(base ^ mix(np.uint64(rows[r])))
        for c in range(n_cols):
            out[r * n_cols + c] = mix(row_key ^ mix(np.uint64(c) + GOLDEN))
    return out


@numba.njit(cache=True, nogil=True)
def burst_events(x, y, on_start, on_width, n_on, off_start, off_width, n_off,
                 jitter_us, keys, t_min, t0, t1):
    """Events of per-pixel bursts whose (integer master) time falls in [t0, t1).

    Burst ``i`` at pixel ``(x[i], y[i])``: ``n_on[i]`` ON events uniform over
    ``[on_start, on_start + on_width)`` and ``n_off[i]`` OFF events over
    ``[off_start, off_start + off_width)``, each delayed by a normal jitter of
    ``jitter_us`` (clipped) but never before ``t_min`` (no event precedes its cause).
    Event ``j`` of burst ``i`` uses counters 3j..3j+2 of stream ``keys[i]``. Output
    order: burst by burst, ON events first.
    """
    margin = JITTER_CLIP * jitter_us + 1.0
    total = 0
    for i in range(len(x)):
        lo = min(on_start[i], off_start[i]) - margin
        hi = max(on_start[i] + on_width[i], off_start[i] + off_width[i]) + margin
        if hi >= t0 and lo < t1:
            total += n_on[i] + n_off[i]
    ox = np.empty(total, np.uint16)
    oy = np.empty(total, np.uint16)
    op = np.empty(total, np.int16)
    ot = np.empty(total, np.int64)
    m = 0
    for i in range(len(x)):
        lo = min(on_start[i], off_start[i]) - margin
        hi = max(on_start[i] + on_width[i], off_start[i] + off_width[i]) + margin
        if hi < t0 or lo >= t1:
            continue
        key = keys[i]
        for j in range(n_on[i] + n_off[i]):
            c = np.uint64(3 * j)
            u = unit(key, c)
            jitter = jitter_us * clipped_normal(key, c + np.uint64(1))
            if j < n_on[i]:
                t = on_start[i] + u * on_width[i] + jitter
                p = 1
            else:
                t = off_start[i] + u * off_width[i] + jitter
                p = 0
            ti = np.int64(np.floor(max(t, t_min)))
            if ti >= t0 and ti < t1:
                ox[m] = x[i]
                oy[m] = y[i]
                op[m] = p
                ot[m] = ti
                m += 1
    return ox[:m], oy[:m], op[:m], ot[:m]


@numba.njit(cache=True, nogil=True)
def full_slot_p0(rate_per_us, slot_us):
    """``exp(-rate * slot)`` per pixel: P(no event) in a whole slot, for poisson_events
    (the same float operations as its own, so the draws do not change)."""
    out = np.empty(len(rate_per_us), np.float64)
    for i in range(len(rate_per_us)):
        out[i] = np.exp(-(rate_per_us[i] * float(slot_us)))
    return out


@numba.njit(cache=True, inline="always")
def _slot_count(rate, start, p0_full, key, s, slot_us):
    """Events of one pixel in slot ``s``, and the part of the slot it is active in."""
    a = max(float(s * slot_us), start)
    b = float((s + 1) * slot_us)
    if b <= a:
        return 0, a, b
    mean = rate * (b - a)
    if a == float(s * slot_us):  # a whole slot: P(0) was computed once per pixel
        return poisson_from(mean, p0_full, unit(key, np.uint64(0))), a, b
    return poisson(mean, key), a, b


BACKGROUND_CELL_MEAN = 8.0
"""Background events are drawn per cell of pixels with about this mean per slot (the
inversion of :func:`poisson_from` is exact for small means)."""


@numba.njit(cache=True, nogil=True)
def background_events(key, n_pixels, width, rate_per_us, slot_us, t0, t1):
    """Uniform background: every pixel a Poisson process of ``rate_per_us``, in [t0, t1).

    Slot ``s`` of ``slot_us`` is cut into cells of consecutive pixels (index
    ``y * width + x``) of mean about BACKGROUND_CELL_MEAN; a cell's count, and each of
    its events' pixel, time and polarity, come from the stream ``mix(mix(key ^ mix(s))
    ^ mix(cell + GOLDEN))``, so any window sees the same events. Output order: slot by
    slot, cell by cell.
    """
    per_pixel = rate_per_us * slot_us
    if per_pixel <= 0.0 or n_pixels <= 0 or t1 <= t0:
        empty = np.zeros(0, np.uint16)
        return empty, empty, np.zeros(0, np.int16), np.zeros(0, np.int64)
    cell_px = max(1, min(n_pixels, int(BACKGROUND_CELL_MEAN / per_pixel)))
    n_cells = (n_pixels + cell_px - 1) // cell_px
    s_first = t0 // slot_us
    s_last = (t1 - 1) // slot_us
    n_slots = s_last - s_first + 1
    counts = np.empty(n_slots * n_cells, np.int64)
    keys = np.empty(n_slots * n_cells, np.uint64)
    total = 0
    for s in range(s_first, s_last + 1):
        slot_key = mix(key ^ mix(np.uint64(s)))
        for c in range(n_cells):
            size = min(cell_px, n_pixels - c * cell_px)
            mean = per_pixel * size
            k = mix(slot_key ^ mix(np.uint64(c) + GOLDEN))
            i = (s - s_first) * n_cells + c
            keys[i] = k
            counts[i] = poisson_from(mean, np.exp(-mean), unit(k, np.uint64(0)))
            total += counts[i]
    ox = np.empty(total, np.uint16)
    oy = np.empty(total, np.uint16)
    op = np.empty(total, np.int16)
    ot = np.empty(total, np.int64)
    m = 0
    for s in range(s_first, s_last + 1):
        for c in range(n_cells):
            i = (s - s_first) * n_cells + c
            size = min(cell_px, n_pixels - c * cell_px)
            for j in range(counts[i]):
                counter = np.uint64(3 * j + 1)
                pixel = c * cell_px + min(size - 1, np.int64(unit(keys[i], counter) * size))
                t = s * slot_us + min(slot_us - 1,
                                      np.int64(unit(keys[i], counter + np.uint64(1)) * slot_us))
                if t >= t0 and t < t1:
                    ox[m] = pixel % width
                    oy[m] = pixel // width
                    op[m] = 1 if unit(keys[i], counter + np.uint64(2)) <= 0.5 else 0
                    ot[m] = t
                    m += 1
    return ox[:m], oy[:m], op[:m], ot[:m]


@numba.njit(cache=True, nogil=True)
def led_events(px, py, means, base_key, epoch_us, half_period_us, latency_us, width_us,
               jitter_us, e0, e1, t0, t1):
    """Events of the LED blob at drive edges ``e0 .. e1 - 1`` in [t0, t1).

    Edge ``e`` (rising for even ``e``) is at ``epoch + e * half_period``; each blob pixel
    emits a Poisson number of events (mean ``means[pixel]``, stream ``stream_keys(
    base_key, e, pixel)``) over ``width_us`` from ``latency_us`` after it, ON at rising
    and OFF at falling edges: one burst per (edge, pixel), in that order.
    """
    n_pix = len(means)
    n = (e1 - e0) * n_pix
    edges = np.arange(e0, e1)
    keys = stream_keys(base_key, edges, n_pix)
    counts = poisson_counts(means, keys)
    x = np.empty(n, np.uint16)
    y = np.empty(n, np.uint16)
    start = np.empty(n)
    n_on = np.zeros(n, np.int32)
    n_off = np.zeros(n, np.int32)
    for r in range(e1 - e0):
        base = epoch_us + float(edges[r]) * half_period_us + latency_us
        for c in range(n_pix):
            i = r * n_pix + c
            x[i] = px[c]
            y[i] = py[c]
            start[i] = base
            if edges[r] % 2 == 0:
                n_on[i] = counts[i]
            else:
                n_off[i] = counts[i]
    width = np.full(n, width_us)
    return burst_events(x, y, start, width, n_on, start, width, n_off, jitter_us, keys, -np.inf,
                        t0, t1)


@numba.njit(cache=True, nogil=True)
def poisson_events(x, y, start, rate_per_us, p0_full, keys, slot_us, t0, t1):
    """Events of per-pixel Poisson processes, active from ``start[i]``, in [t0, t1).

    Time is cut into slots ``[s * slot_us, (s + 1) * slot_us)`` of the master clock;
    the count and times of pixel ``i`` in slot ``s`` come from the stream
    ``mix(keys[i] ^ mix(s))``, so any window sees the same events. Polarity is ON or
    OFF with equal odds. Output order: pixel by pixel, slot by slot. ``p0_full`` is
    ``full_slot_p0(rate_per_us, slot_us)`` (a window's cost is one hash per pixel and
    slot; most draw no event).
    """
    s_first = np.int64(np.floor(t0 / slot_us))
    s_last = np.int64(np.floor((t1 - 1) / slot_us))
    slot_keys = np.empty(max(0, s_last - s_first + 1), np.uint64)
    for s in range(s_first, s_last + 1):
        slot_keys[s - s_first] = mix(np.uint64(s))
    n_slots = len(slot_keys)
    # Counts saturate at 255 (then drawn again): the second pass skips the empty slots.
    counts = np.empty(len(x) * n_slots, np.uint8)
    total = 0
    for i in range(len(x)):
        for s in range(s_first, s_last + 1):
            key = mix(keys[i] ^ slot_keys[s - s_first])
            n = _slot_count(rate_per_us[i], start[i], p0_full[i], key, s, slot_us)[0]
            counts[i * n_slots + s - s_first] = min(n, 255)
            total += n
    ox = np.empty(total, np.uint16)
    oy = np.empty(total, np.uint16)
    op = np.empty(total, np.int16)
    ot = np.empty(total, np.int64)
    m = 0
    for i in range(len(x)):
        for s in range(s_first, s_last + 1):
            n = np.int64(counts[i * n_slots + s - s_first])
            if n == 0:
                continue
            key = mix(keys[i] ^ slot_keys[s - s_first])
            a = max(float(s * slot_us), start[i])
            b = float((s + 1) * slot_us)
            if n == 255:
                n = _slot_count(rate_per_us[i], start[i], p0_full[i], key, s, slot_us)[0]
            for j in range(n):
                c = np.uint64(2 * j + 1)
                ti = np.int64(np.floor(a + unit(key, c) * (b - a)))
                if ti >= t0 and ti < t1:
                    ox[m] = x[i]
                    oy[m] = y[i]
                    op[m] = 1 if unit(key, c + np.uint64(1)) <= 0.5 else 0
                    ot[m] = ti
                    m += 1
    return ox[:m], oy[:m], op[:m], ot[:m]


@numba.njit(cache=True, nogil=True)
def count_times(t, shift, t0, counts):
    """Add the events of one part (times ``t + shift``) to the histogram
    ``counts[t + shift - t0 + 1]`` of a window."""
    for i in range(len(t)):
        counts[t[i] + shift - t0 + 1] += 1


@numba.njit(cache=True, nogil=True)
def scatter_sorted(x, y, p, t, shift, t0, next_slot, out_x, out_y, out_p, out_t):
    """Counting sort, second half: place one part's events at ``next_slot[t + shift - t0]``.

    ``next_slot`` starts as the running sum of the window's histogram and advances as
    events land, so parts scattered in order give a stable sort of their
    concatenation, without building it. ``shift`` moves a part's times (a
    pre-rendered blast is stored relative to detonation). The outputs are the
    (strided) fields of one EVENT_DTYPE array, or plain arrays of any integer type.
    """
    for i in range(len(t)):
        ti = t[i] + shift
        k = ti - t0
        j = next_slot[k]
        next_slot[k] = j + 1
        out_x[j] = x[i]
        out_y[j] = y[i]
        out_p[j] = p[i]
        out_t[j] = ti


@numba.njit(cache=True, nogil=True)
def master_to_local(t, offset_us, drift_times_reference_us, one_plus_drift):
    """In place: ``rint((t - offset + k ref) / (1 + k))``, ClockModel.to_local's exact
    float operations in its order, so the stamps are those NumPy gives."""
    for i in range(len(t)):
        t[i] = np.int64(np.rint((float(t[i]) - offset_us + drift_times_reference_us)
                                / one_plus_drift))


@numba.njit(cache=True, nogil=True)
def local_stamps(t0, n, offset_us, drift_times_reference_us, one_plus_drift):
    """The stamps of master times ``t0 .. t0 + n - 1`` (see master_to_local): a window's
    lookup table, so that each event costs a load, not a division."""
    out = np.empty(n, np.int64)
    for i in range(n):
        out[i] = np.int64(np.rint((float(t0 + i) - offset_us + drift_times_reference_us)
                                  / one_plus_drift))
    return out


@numba.njit(cache=True, nogil=True)
def merge_sorted(ax, ay, ap, at, a_shift, bx, by, bp, bt, t0, stamps, ox, oy, op, ot):
    """Merge two time-sorted runs into the outputs, stably: ``a`` (times ``at + a_shift``)
    before ``b`` at equal times; each time ``t`` is written as ``stamps[t - t0]``."""
    na, nb = len(at), len(bt)
    i = 0
    k = 0
    for j in range(na + nb):
        if k >= nb or (i < na and at[i] + a_shift <= bt[k]):
            ox[j] = ax[i]
            oy[j] = ay[i]
            op[j] = ap[i]
            ot[j] = stamps[at[i] + a_shift - t0]
            i += 1
        else:
            ox[j] = bx[k]
            oy[j] = by[k]
            op[j] = bp[k]
            ot[j] = stamps[bt[k] - t0]
            k += 1
