"""Plain, obvious NumPy references for the measurement kernels, and a naive limb model.

Slow on purpose: each function says what its kernel in fieldrig.measure._kernels
computes, one event or one corner at a time where that is clearer.
"""

from __future__ import annotations

import itertools

import numpy as np

from fieldrig import physics
from fieldrig.events import EVENT_DTYPE
from fieldrig.station import Station


def pixel_counts(x, y, t, t_min, t_max, width, height):
    counts = np.zeros((height, width), np.int32)
    keep = (t >= t_min) & (t < t_max) & (x < width) & (y < height)
    np.add.at(counts, (y[keep].astype(int), x[keep].astype(int)), 1)
    return counts


def rate_histogram(t, t0, bin_us, n_bins):
    k = (t.astype(np.int64) - t0) // bin_us
    k = k[(k >= 0) & (k < n_bins)]
    return np.bincount(k, minlength=n_bins).astype(np.int64)


def sector_split(x, y, t, sector_of_pixel, t_min, t_max, n_sectors):
    height, width = sector_of_pixel.shape
    groups = [[] for _ in range(n_sectors)]
    for i in range(len(x)):
        if not (t_min <= t[i] < t_max) or x[i] >= width or y[i] >= height:
            continue
        s = sector_of_pixel[y[i], x[i]]
        if s >= 0:
            groups[s].append(i)
    offsets = np.cumsum([0] + [len(g) for g in groups])
    return offsets, np.array([i for g in groups for i in g], np.int64)


def first_events(x, y, width, height, first, first_k):
    """Indices from ``first`` on of each in-frame pixel's first ``first_k`` events."""
    seen: dict[tuple[int, int], int] = {}
    kept = []
    for i in range(first, len(x)):
        key = (int(x[i]), int(y[i]))
        if key[0] < width and key[1] < height and seen.get(key, 0) < first_k:
            seen[key] = seen.get(key, 0) + 1
            kept.append(i)
    return np.array(kept, np.int64)


def dt_histogram(d, t, d0, d_bin, n_d, t0, t_bin, n_t):
    hist = np.zeros((n_d, n_t), np.int32)
    kd = np.floor((d - d0) / d_bin).astype(int)
    kt = (t.astype(np.int64) - t0) // t_bin
    ok = (kd >= 0) & (kd < n_d) & (kt >= 0) & (kt < n_t)
    np.add.at(hist, (kd[ok], kt[ok]), 1)
    return hist


def box_density(d_index, t_index, hist, radius_d, radius_t):
    out = np.empty(len(d_index), np.int64)
    for k, (i, j) in enumerate(zip(d_index, t_index, strict=True)):
        out[k] = hist[max(i - radius_d, 0): i + radius_d + 1,
                      max(j - radius_t, 0): j + radius_t + 1].sum()
    return out


def slope_walk(d, t, start, stop, step, reference, benchmark, k_tau, rho, rebase):
    """Algorithm 1 line by line; returns the set of kept positions."""
    kept = set()
    ref_d, ref_t = reference
    bench_d, bench_t = benchmark
    for s in range(start, stop, step):
        if t[s] == ref_t:
            continue
        k_s = (d[s] - ref_d) / (t[s] - ref_t)
        if abs(k_s - k_tau) <= rho:
            if abs(d[s] - bench_d) > rebase and t[s] != bench_t:
                k_tau = (d[s] - bench_d) / (t[s] - bench_t)
                ref_d, ref_t = bench_d, bench_t
                bench_d, bench_t = d[s], t[s]
            kept.add(s)
    return kept


def limb_radius_vectors(xa, ya, xb, yb, xo, yo, f, zeta):
    """Eq. 12-14 written with 3D vectors from the optical centre (C at the origin)."""
    ca = np.array([xa - xo, ya - yo, f], float)
    cb = np.array([xb - xo, yb - yo, f], float)
    theta = np.arccos(ca @ cb / (np.linalg.norm(ca) * np.linalg.norm(cb)))
    return zeta * np.sin(theta)


def radius_bounds(xa, ya, xb, yb, xo, yo, f, zeta, err_f, err_o, err_a, err_pi, err_zeta):
    lo, hi = [], []
    for a_x, a_y in zip(xa, ya, strict=True):
        radii = []
        for sf, sxo, syo, sax, say, spx, spy, sz in itertools.product((-1, 1), repeat=8):
            radii.append(limb_radius_vectors(
                a_x + sax * err_a + spx * err_pi, a_y + say * err_a + spy * err_pi,
                xb + spx * err_pi, yb + spy * err_pi, xo + sxo * err_o, yo + syo * err_o,
                f + sf * err_f, zeta + sz * err_zeta))
        lo.append(min(radii))
        hi.append(max(radii))
    return np.array(lo), np.array(hi)


def robust_polyfit(x, y, mask, degree, outlier_sigma, iterations, quantile, quantile_iterations):
    """Rejection rounds then quantile reweighting, each fit a weighted lstsq."""
    def fit(use, weight):
        columns = np.vander(x[use], degree + 1, increasing=True)
        root = np.sqrt(weight[use])
        return np.linalg.lstsq(columns * root[:, None], y[use] * root, rcond=None)[0]

    inlier = mask.copy()
    spread = 1.0
    for _ in range(max(iterations, 1)):
        coefficients = fit(inlier, np.ones(x.size))
        residual = y - np.polynomial.polynomial.polyval(x, coefficients)
        centre = np.median(residual[inlier])
        spread = max(1.4826 * np.median(np.abs(residual[inlier] - centre)), 1e-9)
        updated = mask & (np.abs(residual - centre) <= outlier_sigma * spread)
        if np.array_equal(updated, inlier) or updated.sum() <= degree + 1:
            break
        inlier = updated  # as the kernel: the last round's rejection is not refitted
    for _ in range(quantile_iterations):
        side = np.where(residual >= 0, quantile, 1.0 - quantile)
        coefficients = fit(inlier, side / np.maximum(np.abs(residual), 1e-3 * spread))
        residual = y - np.polynomial.polynomial.polyval(x, coefficients)
    return coefficients, inlier


def polynomial_time_at(coefficients, t_mid, t_scale, t_lo, t_hi, radius):
    """First crossing of ``radius`` on a fine grid, refined by bisection (None: never)."""
    def gap(t):
        return np.polynomial.polynomial.polyval((t - t_mid) / t_scale, coefficients) - radius

    grid = np.linspace(t_lo, t_hi, 257)
    values = gap(grid)
    crossing = np.flatnonzero(np.sign(values[:-1]) != np.sign(values[1:]))
    if crossing.size == 0:
        return None
    lo, hi = grid[crossing[0]], grid[crossing[0] + 1]
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if np.sign(gap(mid)) == np.sign(gap(lo)):
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


# --- a naive limb model: the synthetic shot the chain is developed against ------------

def synthetic_shot(station: Station, seed: int, *, charge_kg: float = 0.6,
                   detonation_us: int = 5_000, duration_us: int = 34_000,
                   asymmetry: float = 0.0, noise_hz: float = 5.0, hot_pixels: int = 40,
                   flash: bool = True, products: bool = True, jitter_us: float = 20.0,
                   trailing: float = 1.0) -> dict[str, np.ndarray]:
    """Events per camera of a spherical front R(t) = physics.radius_at (master timeline).

    Each pixel whose ray touches the front above ground fires 1-3 events when the
    limb reaches it (exponential latency ``jitter_us``), then on average
    ``trailing`` more over the next ms (refraction behind the front). With
    ``asymmetry`` the front's radius in world direction n is R (1 + asymmetry n_x).
    Flash: most pixels fire once in the 150 us after detonation. Products: a
    fireball of about 1.8 m flickers for the whole shot. Noise and hot pixels as named.
    """
    rng = np.random.default_rng(seed)
    q = station.blast.center
    out = {}
    for cam in station.camera:
        ys, xs = np.mgrid[0:cam.height, 0:cam.width]
        rays = cam.ray(xs.astype(float), ys.astype(float))
        along = rays @ (q - cam.position)
        tangent = cam.position + rays * along[..., None]
        offset = tangent - q
        r_pixel = np.linalg.norm(offset, axis=-1)
        n_x = offset[..., 0] / np.maximum(r_pixel, 1e-9)
        radius_needed = r_pixel / (1.0 + asymmetry * n_x)
        visible = (tangent[..., 2] > station.blast.ground_z_m) & (along > 0)
        chunks = []
        front = visible & (radius_needed > 1.2) & (radius_needed < 14.0)
        t_arrive = detonation_us + 1e6 * physics.arrival_time(radius_needed[front], charge_kg)
        fy, fx = np.nonzero(front)
        base = rng.integers(1, 4, fy.size)
        n_fire = base + rng.poisson(trailing, fy.size)
        rep = np.repeat(np.arange(fy.size), n_fire)
        first = np.concatenate([[0], np.cumsum(n_fire)[:-1]])
        order_in_pixel = np.arange(rep.size) - np.repeat(first, n_fire)
        is_trailing = order_in_pixel >= np.repeat(base, n_fire)
        delay = np.where(is_trailing, rng.exponential(800.0, rep.size),
                         rng.exponential(jitter_us, rep.size))
        t_event = t_arrive[rep] + delay
        chunks.append((fx[rep], fy[rep], t_event, order_in_pixel % 2))
        if flash:
            lit = rng.random(cam.height * cam.width) < 0.8
            n = int(lit.sum())
            chunks.append((xs.ravel()[lit], ys.ravel()[lit],
                           detonation_us + rng.uniform(0, 150, n), np.ones(n, int)))
        if products:
            fire = visible & (r_pixel < 1.8)
            py, px = np.nonzero(fire)
            n_each = rng.poisson(6, py.size)
            rep = np.repeat(np.arange(py.size), n_each)
            chunks.append((px[rep], py[rep],
                           detonation_us + rng.uniform(100, duration_us - detonation_us, rep.size),
                           rng.integers(0, 2, rep.size)))
        n_noise = rng.poisson(noise_hz * cam.width * cam.height * duration_us * 1e-6)
        chunks.append((rng.integers(0, cam.width, n_noise), rng.integers(0, cam.height, n_noise),
                       rng.uniform(0, duration_us, n_noise), rng.integers(0, 2, n_noise)))
        for _ in range(hot_pixels):
            n = rng.poisson(20_000 * duration_us * 1e-6)
            chunks.append((np.full(n, rng.integers(0, cam.width)),
                           np.full(n, rng.integers(0, cam.height)),
                           rng.uniform(0, duration_us, n), rng.integers(0, 2, n)))
        x = np.concatenate([c[0] for c in chunks])
        y = np.concatenate([c[1] for c in chunks])
        t = np.concatenate([c[2] for c in chunks])
        p = np.concatenate([c[3] for c in chunks])
        keep = (t >= 0) & (t < duration_us)
        events = np.empty(int(keep.sum()), EVENT_DTYPE)
        events["x"], events["y"] = x[keep], y[keep]
        events["t"], events["p"] = np.floor(t[keep]), p[keep]
        out[cam.name] = events[np.argsort(events["t"], kind="stable")]
    return out


def median(values):
    """What ``median_inplace`` returns (it reorders its argument; this does not)."""
    return float(np.median(values)) if len(values) else float("nan")
