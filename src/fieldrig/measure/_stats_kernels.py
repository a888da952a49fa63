"""Order statistics and searches of the measurement chain (numba): selection,
medians and percentiles in place, the first index at or after a value in sorted data.

Shared by the extraction (extract.py) and the fits (fit.py); each kernel has a plain
NumPy reference in tests/naive.py that the tests check it against.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def _select(values: np.ndarray, k: int) -> float:
    """Hoare's selection: reorders ``values`` so that values[:k] <= values[k] <=
    values[k + 1:], and returns values[k] (the k-th smallest)."""
    lo = 0
    hi = values.size - 1
    while hi > lo:
        pivot = values[(lo + hi) // 2]
        i = lo
        j = hi
        while i <= j:
            while values[i] < pivot:
                i += 1
            while values[j] > pivot:
                j -= 1
            if i <= j:
                values[i], values[j] = values[j], values[i]
                i += 1
                j -= 1
        if k <= j:
            hi = j
        elif k >= i:
            lo = i
        else:
            break
    return values[k]


@numba.njit(cache=True)
def kth_smallest_inplace(values: np.ndarray, k: int) -> float:
    """The k-th smallest of ``values`` (0-based) by selection; ``values`` is reordered."""
    return _select(values, k)


@numba.njit(cache=True)
def _select_near(values: np.ndarray, k: int, guess: float) -> float:
    """:func:`_select` (the same k-th value, the same partition around it), first
    splitting ``values`` at ``guess``, a value expected near the answer: the selection
    then works on the small side that holds it."""
    i = 0
    j = values.size - 1
    while True:  # values < guess to the front (bounds checked: guess need not occur)
        while i <= j and values[i] < guess:
            i += 1
        while i <= j and not values[j] < guess:
            j -= 1
        if i >= j:
            break
        values[i], values[j] = values[j], values[i]
        i += 1
        j -= 1
    if k < i:
        return _select(values[:i], k)
    return _select(values[i:], k - i)


@numba.njit(cache=True)
def median_inplace(values: np.ndarray, guess: float = np.nan) -> float:
    """np.median of ``values`` (NaN if empty) by selection, no sort and no copy:
    ``values`` is reordered. A ``guess`` near the median (the last round's, say) only
    makes it faster."""
    n = values.size
    if n == 0:
        return np.nan
    k = n // 2
    upper = _select(values, k) if np.isnan(guess) else _select_near(values, k, guess)
    if n % 2:
        return upper
    lower = values[0]
    for j in range(1, k):
        lower = max(lower, values[j])
    return 0.5 * (lower + upper)


@numba.njit(cache=True)
def percentile_inplace(values: np.ndarray, q: float) -> float:
    """np.percentile(values, q) (its default 'linear' method, same rounding) of a
    non-empty ``values`` by selection: ``values`` is reordered."""
    n = values.size
    virtual = (n - 1) * (q / 100)
    below = np.floor(virtual)
    if virtual >= n - 1:
        return values.max()
    k = int(below)
    previous = _select(values, k)
    following = values[k + 1]
    for j in range(k + 2, n):
        following = min(following, values[j])
    gamma = virtual - below
    diff = following - previous
    if gamma >= 0.5:
        return following - diff * (1 - gamma)
    return previous + diff * gamma


@numba.njit(cache=True)
def percentile_of(values: np.ndarray, q: float, scratch: np.ndarray) -> float:
    """:func:`percentile_inplace` (np.percentile's default method) of a non-empty
    ``values`` by :func:`select_counting`, which gives the two order statistics it
    interpolates between: ``values`` is not changed, ``scratch`` is."""
    n = values.size
    virtual = (n - 1) * (q / 100)
    below = np.floor(virtual)
    if virtual >= n - 1:
        return values.max()
    k = int(below)
    following, previous = select_counting(values, k + 1, scratch)
    gamma = virtual - below
    diff = following - previous
    if gamma >= 0.5:
        return following - diff * (1 - gamma)
    return previous + diff * gamma


@numba.njit(cache=True)
def _narrow(values: np.ndarray, k: int, lo: float, hi: float, below: int, upto: int,
            scratch: np.ndarray) -> tuple[float, float]:
    """(k-th smallest, (k-1)-th smallest or -inf) of ``values`` given a bracket [lo, hi)
    that holds rank k: ``below`` values lie under lo, ``upto`` under hi (below <= k <
    upto). Each pass places two pivots where the values in the bracket, taken as
    evenly spread, would put ranks k -+ 24 and counts the values under each
    (branch-free: vectorises), keeping the part that holds rank k; once it holds few
    values (or after 24 passes) those are copied out and selected from. The branches
    a partition mispredicts on every other value are what this avoids."""
    n = values.size
    for _ in range(24):
        inside = upto - below
        if inside <= 64:
            break
        span = hi - lo
        p1 = lo + span * (max(k - below - 24, 0) / inside)
        p2 = lo + span * (min(k - below + 25, inside) / inside)
        if not (lo < p1 or p2 < hi) or not p1 <= p2:
            break
        c1 = 0
        c2 = 0
        for i in range(n):
            v = values[i]
            c1 += v < p1
            c2 += v < p2
        if k < c1:
            hi = p1
            upto = c1
        elif k < c2:
            lo = p1
            hi = p2
            below = c1
            upto = c2
        else:
            lo = p2
            below = c2
    lower = -np.inf
    j = 0
    for i in range(n):  # branch-free: half the values are below lo, at random
        v = values[i]
        scratch[j] = v
        j += (v >= lo) & (v < hi)
        lower = max(lower, v if v < lo else -np.inf)
    upper = _select(scratch[:j], k - below)
    for q in range(k - below):
        lower = max(lower, scratch[q])
    return upper, lower


@numba.njit(cache=True)
def select_counting(values: np.ndarray, k: int, scratch: np.ndarray) -> tuple[float, float]:
    """(k-th smallest, (k-1)-th smallest; -inf for k = 0) of ``values``, which are
    left as they are; ``scratch`` (at least values.size) is overwritten. The exact
    order statistics of a full selection, by counting passes (:func:`_narrow`) from
    the bracket [min, max]."""
    lo = values.min()
    hi = values.max()
    if not lo < hi:  # all equal (or NaN): a selection of everything
        scratch[:values.size] = values
        upper = _select(scratch[:values.size], k)
        lower = -np.inf
        for j in range(k):
            lower = max(lower, scratch[j])
        return upper, lower
    return _narrow(values, k, lo, np.nextafter(hi, np.inf), 0, values.size, scratch)


@numba.njit(cache=True)
def median_of(values: np.ndarray, scratch: np.ndarray, guess: float = np.nan,
              width: float = 0.0) -> float:
    """np.median of ``values`` (NaN if empty) by :func:`select_counting`: ``values``
    is not changed, ``scratch`` (at least as long) is. With a ``guess`` within
    ``width`` of the median (the last round's, say) the counting starts from the
    bracket guess +- width when it holds the median: the same answer, sooner."""
    n = values.size
    if n == 0:
        return np.nan
    k = n // 2
    if not np.isnan(guess) and width > 0:
        lo = guess - width
        hi = guess + width
        below = 0
        upto = 0
        for i in range(n):  # branch-free: vectorises
            v = values[i]
            below += v < lo
            upto += v < hi
        if below <= k < upto:
            upper, lower = _narrow(values, k, lo, hi, below, upto, scratch)
            return upper if n % 2 else 0.5 * (lower + upper)
    upper, lower = select_counting(values, k, scratch)
    return upper if n % 2 else 0.5 * (lower + upper)


@numba.njit(cache=True)
def first_at_or_after(t: np.ndarray, value: int) -> int:
    """np.searchsorted(t, value, "left") on a sorted, possibly strided, array (numpy
    copies a strided array first: a whole camera's times for one index)."""
    lo = 0
    hi = t.size
    while lo < hi:
        mid = (lo + hi) // 2
        if t[mid] < value:
            lo = mid + 1
        else:
            hi = mid
    return lo
