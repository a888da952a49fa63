"""Psi: robust polynomial fits of radius against time, and velocity = dPsi/dt (III.D.1).

A sector's whole r(t) gets one polynomial of degree ``psi_degree`` (the curves of
the report and the JSON). The velocity at a distance R comes from a local
polynomial of degree ``local_degree`` refitted on the same inliers within
``local_half_width_m`` of R: a global quartic over 3-11 m misrepresents the true
R(t) by 0.1-0.2 % in velocity, a local cubic over +-1 m by under 0.01 %
(docs/adr/0003).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

P = np.polynomial.polynomial


@dataclass(frozen=True)
class Psi:
    """r(t) = sum c_k ((t - t_mid) / t_scale)^k, valid on [t_lo, t_hi] (microseconds)."""

    coefficients: tuple[float, ...]
    t_mid_us: float
    t_scale_us: float
    t_lo_us: float
    t_hi_us: float
    residual_rms_m: float
    inliers: int

    def radius(self, t_us: np.ndarray) -> np.ndarray:
        return P.polyval((np.asarray(t_us, float) - self.t_mid_us) / self.t_scale_us,
                         self.coefficients)

    def velocity(self, t_us: np.ndarray) -> np.ndarray:
        """dPsi/dt in m/s."""
        c = P.polyder(self.coefficients)
        return P.polyval((np.asarray(t_us, float) - self.t_mid_us) / self.t_scale_us, c) \
            / self.t_scale_us * 1e6

    def time_at(self, radius_m: float) -> float | None:
        """The time in [t_lo, t_hi] at which Psi reaches ``radius_m`` (None if it does not)."""
        grid = np.linspace(self.t_lo_us, self.t_hi_us, 513)
        r = self.radius(grid) - radius_m
        crossing = np.flatnonzero(np.sign(r[:-1]) != np.sign(r[1:]))
        if crossing.size == 0:
            return None
        lo, hi = grid[crossing[0]], grid[crossing[0] + 1]
        for _ in range(60):  # bisection: Psi is monotonic there
            mid = 0.5 * (lo + hi)
            if (self.radius(mid) - radius_m) * (self.radius(lo) - radius_m) <= 0:
                hi = mid
            else:
                lo = mid
        return 0.5 * (lo + hi)


def robust_polyfit(t_us: np.ndarray, r_m: np.ndarray, degree: int, outlier_sigma: float,
                   mask: np.ndarray | None = None, iterations: int = 8) -> tuple[Psi, np.ndarray]:
    """Least squares with iterated rejection of residuals beyond ``outlier_sigma``
    robust standard deviations (1.4826 MAD). Returns the fit and the inlier mask."""
    t = np.asarray(t_us, float)
    r = np.asarray(r_m, float)
    inlier = np.ones(t.size, bool) if mask is None else mask.copy()
    t_lo, t_hi = float(t[inlier].min()), float(t[inlier].max())
    t_mid = 0.5 * (t_lo + t_hi)
    t_scale = max(0.5 * (t_hi - t_lo), 1.0)
    x = (t - t_mid) / t_scale
    coefficients = np.zeros(degree + 1)
    for _ in range(iterations):
        coefficients = P.polyfit(x[inlier], r[inlier], degree)
        residual = r - P.polyval(x, coefficients)
        spread = 1.4826 * np.median(np.abs(residual[inlier] - np.median(residual[inlier])))
        spread = max(spread, 1e-6)
        updated = np.abs(residual) <= outlier_sigma * spread
        if mask is not None:
            updated &= mask
        if np.array_equal(updated, inlier) or updated.sum() <= degree + 1:
            break
        inlier = updated
    residual = r[inlier] - P.polyval(x[inlier], coefficients)
    psi = Psi(tuple(float(c) for c in coefficients), t_mid, t_scale,
              float(t[inlier].min()), float(t[inlier].max()),
              float(np.sqrt(np.mean(residual**2))), int(inlier.sum()))
    return psi, inlier


def velocity_at(psi: Psi, t_us: np.ndarray, r_m: np.ndarray, inlier: np.ndarray, radius_m: float,
                degree: int, half_width_m: float, outlier_sigma: float) -> tuple[float, float] | None:
    """(velocity m/s, time us) where the front reaches ``radius_m``, from a local Psi.

    None when the sector's inliers do not cover ``radius_m +- half_width_m`` on both
    sides (with 3/4 of the half-width at least), so every velocity is interpolated.
    """
    t_guess = psi.time_at(radius_m)
    if t_guess is None:
        return None
    r_in = r_m[inlier]
    if r_in.min() > radius_m - 0.75 * half_width_m or r_in.max() < radius_m + 0.75 * half_width_m:
        return None
    near = inlier & (np.abs(r_m - radius_m) <= half_width_m)
    if near.sum() < 4 * (degree + 1):
        return None
    local, _ = robust_polyfit(t_us, r_m, degree, outlier_sigma, mask=near)
    t_at = local.time_at(radius_m)
    if t_at is None:
        return None
    return float(local.velocity(t_at)), t_at
