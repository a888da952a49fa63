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
from functools import cached_property

import numpy as np

from fieldrig.measure import _fit_kernels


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

    @cached_property
    def coefficient_array(self) -> np.ndarray:
        """The coefficients as float64 (built once: every kernel call wants them)."""
        return np.asarray(self.coefficients, float)

    @cached_property
    def derivative_array(self) -> np.ndarray:
        """dPsi/dx's coefficients (x the scaled time), as float64."""
        return _derivative(self.coefficients)

    def radius(self, t_us: np.ndarray | float) -> np.ndarray:
        return self._at(self.coefficient_array, t_us, 1.0, 1.0)

    def velocity(self, t_us: np.ndarray | float) -> np.ndarray:
        """dPsi/dt in m/s."""
        return self._at(self.derivative_array, t_us, self.t_scale_us, 1e6)

    def _at(self, coefficients: np.ndarray, t_us: np.ndarray | float, divisor: float,
            factor: float) -> np.ndarray:
        t = np.asarray(t_us, float)
        values = _fit_kernels.scaled_polyval(coefficients, np.ascontiguousarray(t.ravel()),
                                             self.t_mid_us, self.t_scale_us, divisor, factor)
        return values.reshape(t.shape)[()]  # a scalar for a scalar time

    def time_at(self, radius_m: float) -> float | None:
        """The time in [t_lo, t_hi] at which Psi first reaches ``radius_m`` (None if it does not)."""
        t = _fit_kernels.polynomial_time_at(self.coefficient_array, self.derivative_array,
                                        self.t_mid_us,
                                        self.t_scale_us, self.t_lo_us, self.t_hi_us,
                                        float(radius_m))
        return None if np.isnan(t) else float(t)


def _derivative(coefficients: tuple[float, ...]) -> np.ndarray:
    """Coefficients of d/dx of the polynomial (low to high)."""
    return np.array([k * coefficients[k] for k in range(1, len(coefficients))] or [0.0])


def robust_polyfit(t_us: np.ndarray, r_m: np.ndarray, degree: int, outlier_sigma: float,
                   mask: np.ndarray | None = None, iterations: int = 5, quantile: float = 0.5,
                   quantile_iterations: int = 0,
                   max_points: int | None = None) -> tuple[Psi, np.ndarray]:
    """Least squares with iterated rejection of residuals beyond ``outlier_sigma``
    robust standard deviations (1.4826 MAD), then optionally moved to the
    ``quantile`` of the residuals by reweighting. Returns the fit and the inliers.

    With ``max_points`` the fit uses an even stride of the (time-ordered) points;
    the inlier mask then marks only the points used.
    """
    t = np.asarray(t_us, dtype=float)
    r = np.asarray(r_m, dtype=float)
    chosen = None if mask is None else np.flatnonzero(mask)
    size = t.size if chosen is None else chosen.size
    if max_points is not None and size > max_points:
        # np.linspace(0, size - 1, max_points)'s arithmetic, without its Python
        stride = (np.arange(max_points) * ((size - 1) / (max_points - 1))).astype(np.int64)
        stride[-1] = size - 1
        chosen = stride if chosen is None else chosen[stride]
    # The kernel sees only the chosen points: masks would still cost a pass each.
    t_fit = np.ascontiguousarray(t if chosen is None else t[chosen])
    r_fit = np.ascontiguousarray(r if chosen is None else r[chosen])
    coefficients, kept, t_mid, t_scale, t_lo, t_hi, rms, count = _fit_kernels.scaled_robust_polyfit(
        t_fit, r_fit, degree, outlier_sigma, iterations, quantile, quantile_iterations)
    if chosen is None:
        inlier = kept
    else:
        inlier = np.zeros(t.size, bool)
        inlier[chosen[kept]] = True
    psi = Psi(tuple(coefficients.tolist()), t_mid, t_scale, t_lo, t_hi, rms, count)
    return psi, inlier


def velocity_at(psi: Psi, t_us: np.ndarray, r_m: np.ndarray, radius_m: float, degree: int,
                half_width_m: float, outlier_sigma: float, iterations: int = 5,
                quantile: float = 0.5, quantile_iterations: int = 0,
                check_coverage: bool = True) -> tuple[float, float] | None:
    """(velocity m/s, time us) where the front reaches ``radius_m``, from a local Psi.

    The local fit takes every front event within ``half_width_m`` of ``radius_m``
    and rejects its own outliers (the global Psi, a single polynomial over the
    whole range, may reject good events at the ends where it cannot follow them).
    None when the events do not cover ``radius_m +- 3/4 half_width_m`` (1st and
    99th percentiles), so every velocity is interpolated, never extrapolated;
    ``check_coverage=False`` skips that (for the Eq. 21 bounds, whose radii are
    shifted by design).
    """
    v, t_at = _fit_kernels.local_velocity(
        psi.coefficient_array, psi.derivative_array, psi.t_mid_us, psi.t_scale_us, psi.t_lo_us,
        psi.t_hi_us, np.asarray(t_us, float), np.asarray(r_m, float), float(radius_m),
        float(half_width_m), int(degree), float(outlier_sigma), int(iterations),
        float(quantile), int(quantile_iterations), bool(check_coverage))
    return None if np.isnan(t_at) else (float(v), float(t_at))
