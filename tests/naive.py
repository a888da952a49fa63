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
        out[k] = hist[max(i - radius_d, 0): max(i + radius_d + 1, 0),
                      max(j - radius_t, 0): max(j + radius_t + 1, 0)].sum()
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



def extract_fronts(d, t, offsets, todo, d_start, d_end, config):
    """The ROI (Eq. 5-7) and Algorithm 1 of every sector, sector by sector in NumPy:
    the same (status, rois, seeds, front) as the kernel."""
    n_sectors = len(offsets) - 1
    status = np.full(n_sectors, -1)
    rois = np.full((n_sectors, 6), np.nan)
    seeds = np.full((n_sectors, 4), np.nan)
    front = np.zeros(len(d), bool)
    for s in range(n_sectors):
        if not todo[s]:
            continue
        part = slice(offsets[s], offsets[s + 1])
        code, roi, seed, positions = _extract_sector(d[part], t[part], d_start[s], d_end[s],
                                                     config)
        status[s] = code
        if roi is not None:
            rois[s] = roi
        if code == 0:
            seeds[s] = seed
            front[offsets[s] + positions] = True
    return status, rois, seeds, front


def _extract_sector(d, t, d_start, d_end, config):
    w = config.window_width_px
    p1 = _window_point(d, t, d_start, d_start + w, config)
    p2 = _window_point(d, t, d_end - w, d_end, config)
    mid = 0.5 * (d_start + d_end)
    pm = _window_point(d, t, mid - w / 2, mid + w / 2, config)
    if p1 is None or p2 is None or pm is None or not (p2[0] > pm[0] > p1[0]):
        return 1, None, None, None
    (t1, d1), (t2, d2) = p1, p2
    line_mid = d1 + (pm[0] - t1) * (d2 - d1) / (t2 - t1)
    epsilon = max(pm[1] - line_mid, 0.0) + config.roi_tolerance_px

    def gap_of(dd, tt, eps):  # below the band's upper edge, along d
        return d1 + (np.asarray(tt, float) - t1) * ((d2 - d1) / (t2 - t1)) + eps - dd

    in_span = (t >= t1) & (t <= t2) & (d >= d1) & (d <= d2)
    for _ in range(2):
        gap = gap_of(d, t, epsilon)
        band = _band_width(gap[in_span], config)
        front, seed = _slope_iterative(d, t, gap, in_span & (gap >= 0) & (gap <= band),
                                       (t1, d1, t2, d2, band), config)
        if front.size < config.min_front_events:
            return 2, (t1, d1, t2, d2, band, epsilon), None, None
        near, far = np.percentile(gap_of(d[front], t[front], epsilon), [2.0, 98.0])
        tol = config.roi_tolerance_px
        corrected = epsilon
        if near < tol and far + (tol - near) <= band - tol:
            corrected = epsilon + (tol - near)
        elif far > band - tol and near - (far - band + tol) >= tol:
            corrected = epsilon - (far - band + tol)
        if abs(corrected - epsilon) < 0.5:
            break
        epsilon = corrected
    return 0, (t1, d1, t2, d2, band, epsilon), seed, front


def _window_point(d, t, d_lo, d_hi, config):
    inside = (d >= d_lo) & (d <= d_hi)
    if inside.sum() < 5:
        return None
    tw, dw = t[inside], d[inside]
    t0 = int(tw.min())
    n_bins = int((int(tw.max()) - t0) // config.t_bin_us + 1)
    hist = rate_histogram(tw, t0, config.t_bin_us, n_bins)
    span = max(1, config.window_time_us // config.t_bin_us)
    moving = np.convolve(hist, np.ones(span, np.int64), mode="full")
    end = int(np.argmax(moving))
    lo = t0 + (end - span + 1) * config.t_bin_us
    hi = t0 + (end + 1) * config.t_bin_us
    chosen = (tw >= lo) & (tw < hi)
    if chosen.sum() < 5:
        return None
    return float(np.median(tw[chosen])), float(np.median(dw[chosen]))


def _band_width(gap, config):
    lo, hi = config.roi_band_px
    gaps = np.sort(gap[gap >= 0])
    steps = np.arange(lo, hi + 1e-9, 2.0)
    inside = np.searchsorted(gaps, steps, side="right")
    for k in range(1, steps.size):
        if inside[k] - inside[k - 1] < config.roi_growth * max(inside[k - 1], 1):
            return float(steps[k - 1])
    return float(steps[-1])


def _slope_iterative(d, t, gap, contained, roi, config):
    t1, d1, t2, d2, band = roi
    candidates = np.flatnonzero(contained)
    if candidates.size < 2:
        return candidates[:0], None
    dc, tc = d[candidates], t[candidates]
    d0 = d1 - band
    n_d = int(np.ceil((d2 - d0) / config.d_bin_px)) + 1
    t0 = int(t1)
    n_t = int((int(t2) - t0) // config.t_bin_us) + 1
    hist = dt_histogram(dc, tc, d0, config.d_bin_px, n_d, t0, config.t_bin_us, n_t)
    d_index = np.floor((dc - d0) / config.d_bin_px).astype(np.int64)
    t_index = (tc - t0) // config.t_bin_us
    density = box_density(d_index, t_index, hist, config.density_radius_px,
                          config.density_radius_bins)
    first = int(np.argmax(density))
    apart = np.abs(tc - tc[first]) >= config.seed_separation * (t2 - t1)
    if not apart.any():
        return candidates[:0], None
    second = int(np.flatnonzero(apart)[np.argmax(density[apart])])
    a, b = sorted((first, second), key=lambda k: tc[k])
    ta, da, tb, db = float(tc[a]), float(dc[a]), float(tc[b]), float(dc[b])
    k_tau = (db - da) / (tb - ta)
    if k_tau <= 0:
        return candidates[:0], None
    rho = config.slope_tolerance * k_tau
    keep = np.zeros(candidates.size, bool)
    middle = np.flatnonzero((tc >= ta) & (tc <= tb))
    near_a = (tc[middle] - ta) >= (tb - tc[middle])
    ref_d = np.where(near_a, da, db)
    ref_t = np.where(near_a, ta, tb)
    with np.errstate(divide="ignore", invalid="ignore"):
        k = (dc[middle] - ref_d) / (tc[middle] - ref_t)
    keep[middle[np.abs(k - k_tau) <= rho]] = True
    keep[[a, b]] = True
    tcf = tc.astype(float)
    walk = [(int(np.searchsorted(tc, ta, "left")) - 1, -1, -1, (db, tb), (da, ta)),
            (int(np.searchsorted(tc, tb, "right")), tc.size, 1, (da, ta), (db, tb))]
    for start, stop, step, reference, benchmark in walk:  # S1 back from t', S3 on from t''
        kept = slope_walk(dc, tcf, start, stop, step, reference, benchmark, k_tau, rho,
                          config.rebase_px)
        keep[list(kept)] = True
    return candidates[keep], (ta, da, tb, db)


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


def kth_smallest(values, k):
    """What ``select_counting`` returns: the k-th and (k-1)-th smallest values."""
    ordered = np.sort(values)
    return float(ordered[k]), (float(ordered[k - 1]) if k > 0 else -np.inf)


def weighted_polyfit(x, y, weight, degree):
    """Weighted least squares polynomial (low to high) by lstsq on sqrt(w)-scaled rows."""
    use = weight > 0
    columns = np.vander(x[use], degree + 1, increasing=True)
    root = np.sqrt(weight[use])
    return np.linalg.lstsq(columns * root[:, None], y[use] * root, rcond=None)[0]


def quantile_step(x, y, coefficients, inlier, quantile, floor):
    """One quantile-reweighting step of ``robust_polyfit``: weights from the
    residuals of ``coefficients``, then the weighted least squares."""
    residual = y - np.polynomial.polynomial.polyval(x, coefficients)
    weight = np.where(residual >= 0, quantile, 1.0 - quantile) / np.maximum(np.abs(residual), floor)
    return weighted_polyfit(x, y, np.where(inlier, weight, 0.0), len(coefficients) - 1)


def percentile(values, q):
    """What ``percentile_inplace`` returns."""
    return float(np.percentile(values, q))


def interp_rows(x, rows, xp, fp):
    """np.interp of each point on its own row of ``xp``."""
    return np.array([np.interp(v, xp[k], fp) for v, k in zip(x, rows, strict=True)])


def local_velocity(psi, t, r, radius, half_width, degree, outlier_sigma, iterations, quantile,
                   quantile_iterations, check_coverage=True):
    """velocity_at in NumPy: (velocity m/s, time us) of a local robust fit, None if none."""
    P = np.polynomial.polynomial
    if polynomial_time_at(psi.coefficients, psi.t_mid_us, psi.t_scale_us, psi.t_lo_us,
                          psi.t_hi_us, radius) is None:
        return None
    near = np.abs(r - radius) <= half_width
    t_near, r_near = t[near], r[near]
    if r_near.size < 4 * (degree + 1):
        return None
    if check_coverage and (np.percentile(r_near, 1.0) > radius - 0.75 * half_width
                           or np.percentile(r_near, 99.0) < radius + 0.75 * half_width):
        return None
    mid = 0.5 * (t_near.min() + t_near.max())
    scale = max(0.5 * (t_near.max() - t_near.min()), 1.0)
    coefficients, kept = robust_polyfit((t_near - mid) / scale, r_near, np.ones(r_near.size, bool),
                                        degree, outlier_sigma, iterations, quantile,
                                        quantile_iterations)
    t_at = polynomial_time_at(coefficients, mid, scale, t_near[kept].min(), t_near[kept].max(),
                              radius)
    if t_at is None:
        return None
    return float(P.polyval((t_at - mid) / scale, P.polyder(coefficients))) / scale * 1e6, t_at


def front_points(pixel, front, t, radius):
    """Time (float) and table radius of the events ``front`` (pixel = y width + x)."""
    return t[front].astype(float), radius.ravel()[pixel[front]]


def sector_table(alpha_deg, distance, visible, first_sector_deg, n_sectors, width_deg):
    """Each pixel's sector: the nearest centre within half a width, -1 if none, if not
    visible or within 1 px of B (the kernel's float arithmetic, element-wise)."""
    spacing = 360.0 / n_sectors
    rel = (alpha_deg - first_sector_deg) / spacing
    k = np.floor(rel + 0.5)
    off = np.abs(rel - k) * spacing
    k -= n_sectors * np.floor(k / n_sectors)
    sector = np.where(off <= width_deg / 2, k, -1).astype(np.int16)
    sector[~visible | (distance < 1.0)] = -1
    return sector


def bound_velocity(bound, bound_slope, table_r, distance, psi, velocity, t_us):
    """uncertainty.velocity_bound in NumPy: g'(r*) v(r*), r* = g^-1(distance)."""
    r_star = np.interp(distance, bound, table_r)
    t_star = polynomial_time_at(psi.coefficients, psi.t_mid_us, psi.t_scale_us, psi.t_lo_us,
                                psi.t_hi_us, r_star)
    v_star = velocity if t_star is None else velocity * psi.velocity(t_star) / psi.velocity(t_us)
    return float(np.interp(r_star, table_r, bound_slope) * v_star)


def gradient(f, x):
    """What ``gradient`` returns."""
    return np.gradient(f, x)


def local_velocity_stderr(t_us: np.ndarray, r_m: np.ndarray, radius_m: float, degree: int,
                          half_width_m: float, t_at_us: float, outlier_sigma: float,
                          rounds: int = 3) -> float | None:
    """fieldrig.measure._interval_kernels.local_velocity_stderr (None for NaN)."""
    t_all, r_all = np.asarray(t_us, float), np.asarray(r_m, float)
    near = np.abs(r_all - radius_m) <= half_width_m
    t, r = t_all[near], r_all[near]
    if t.size < 4 * (degree + 1):
        return None
    mid = 0.5 * (t.min() + t.max())
    scale = max(0.5 * (t.max() - t.min()), 1.0)
    design = np.vander((t - mid) / scale, degree + 1, increasing=True)
    kept = np.ones(t.size, bool)
    sigma = 0.0
    for _ in range(rounds):
        used = design[kept]
        normal = used.T @ used
        coefficients = np.linalg.solve(normal, used.T @ r[kept])
        residual = r - design @ coefficients
        inner = residual[kept]
        sigma = 1.4826 * float(np.median(np.abs(inner - np.median(inner))))
        if sigma <= 0:
            return 0.0
        kept = np.abs(residual) <= outlier_sigma * sigma
        if np.count_nonzero(kept) < 2 * (degree + 1):
            return None
    used = design[kept]
    x_at = (t_at_us - mid) / scale
    # d/dc of dr/dt = sum_k k c_k x^(k-1) / scale (us -> s: 1e6)
    gradient = np.array([k * x_at ** (k - 1) if k else 0.0 for k in range(degree + 1)]) / scale * 1e6
    variance = sigma**2 * gradient @ np.linalg.solve(used.T @ used, gradient)
    return float(np.sqrt(max(variance, 0.0)))
