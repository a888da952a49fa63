"""Blast physics of the paper (Eq. 19, Eq. 20) and what follows from it.

Constants per ../shared/reference/NOTES.md: the paper's "P0 approx. 1.01325 kPa"
is a typo for 101.325 kPa. Overpressures are in kPa here (Eq. 20 is in MPa).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

SOUND_SPEED_MPS = 340.0
"""c0, the speed of sound in the ambient air."""
HEAT_RATIO = 1.4
"""eta, the specific heat ratio of air."""
AMBIENT_KPA = 101.325
"""P0, ambient pressure."""
EMPIRICAL_COEFFS_MPA = (0.108, 0.114, 1.772)
"""Eq. 20: P = a/delta + b/delta^2 + c/delta^3 in MPa, delta = r / W^(1/3)."""


def overpressure_from_mach(mach: np.ndarray | float) -> np.ndarray:
    """Eq. 19: the overpressure (kPa) behind a shock of Mach number ``mach``."""
    m = np.asarray(mach, dtype=float)
    return 2 * HEAT_RATIO / (HEAT_RATIO + 1) * (m**2 - 1) * AMBIENT_KPA


def mach_from_overpressure(overpressure_kpa: np.ndarray | float) -> np.ndarray:
    """Eq. 19 solved for the Mach number."""
    p = np.asarray(overpressure_kpa, dtype=float)
    return np.sqrt(1 + (HEAT_RATIO + 1) / (2 * HEAT_RATIO) * p / AMBIENT_KPA)


def velocity_from_overpressure(overpressure_kpa: np.ndarray | float) -> np.ndarray:
    """Front velocity (m/s) of a shock with this overpressure."""
    return SOUND_SPEED_MPS * mach_from_overpressure(overpressure_kpa)


def overpressure_from_velocity(velocity_mps: np.ndarray | float) -> np.ndarray:
    """Overpressure (kPa) behind a front moving at ``velocity_mps``."""
    return overpressure_from_mach(np.asarray(velocity_mps, dtype=float) / SOUND_SPEED_MPS)


def scaled_distance(radius_m: np.ndarray | float, charge_kg: np.ndarray | float) -> np.ndarray:
    """delta = r / W^(1/3), in m/kg^(1/3)."""
    return np.asarray(radius_m, dtype=float) / np.cbrt(np.asarray(charge_kg, dtype=float))


def empirical_overpressure(radius_m: np.ndarray | float, charge_kg: np.ndarray | float) -> np.ndarray:
    """Eq. 20: peak overpressure (kPa) at ``radius_m`` from ``charge_kg`` of TNT."""
    d = scaled_distance(radius_m, charge_kg)
    a, b, c = EMPIRICAL_COEFFS_MPA
    return 1000.0 * (a / d + b / d**2 + c / d**3)


def empirical_velocity(radius_m: np.ndarray | float, charge_kg: np.ndarray | float) -> np.ndarray:
    """Front velocity (m/s) at ``radius_m``: Eq. 20 then Eq. 19."""
    return velocity_from_overpressure(empirical_overpressure(radius_m, charge_kg))


def scaled_distance_from_overpressure(overpressure_kpa: np.ndarray | float) -> np.ndarray:
    """Invert Eq. 20: the delta at which the overpressure is ``overpressure_kpa``.

    P(delta) falls monotonically, so P delta^3 - a delta^2 - b delta - c = 0 has one
    positive root; Newton from a start above it converges monotonically.
    """
    p = np.asarray(overpressure_kpa, dtype=float) / 1000.0
    if np.any(p <= 0):
        raise ValueError("overpressure must be positive to invert Eq. 20")
    a, b, c = EMPIRICAL_COEFFS_MPA
    d = np.maximum.reduce([3 * a / p, np.sqrt(3 * b / p), np.cbrt(3 * c / p)])
    for _ in range(60):
        f = p * d**3 - a * d**2 - b * d - c
        df = 3 * p * d**2 - 2 * a * d - b
        step = f / df
        d = d - step
        if np.all(np.abs(step) < 1e-14 * d):
            break
    return d


def charge_from_velocity(radius_m: np.ndarray | float, velocity_mps: np.ndarray | float) -> np.ndarray:
    """Charge equivalent (kg TNT) whose front moves at ``velocity_mps`` at ``radius_m``."""
    p = overpressure_from_velocity(velocity_mps)
    delta = scaled_distance_from_overpressure(p)
    return (np.asarray(radius_m, dtype=float) / delta) ** 3


def charge_sensitivity(radius_m: float, velocity_mps: float) -> float:
    """dW/dv (kg per m/s) at one point: how velocity error becomes charge error."""
    h = 1e-3
    return float((charge_from_velocity(radius_m, velocity_mps + h)
                  - charge_from_velocity(radius_m, velocity_mps - h)) / (2 * h))


@lru_cache(maxsize=4)
def _scaled_arrival_table(delta_max: float = 40.0, n: int = 200_001) -> tuple[np.ndarray, np.ndarray]:
    """tau(delta) = integral_0^delta d(delta') / v(delta') for a 1 kg charge, seconds.

    Hopkinson scaling: a W kg charge reaches r at t = W^(1/3) * tau(r / W^(1/3)).
    The grid is quadratic in delta so it is dense near the origin, where 1/v -> 0.
    """
    s = np.linspace(0.0, 1.0, n)
    delta = delta_max * s**2
    inv_v = np.zeros_like(delta)
    inv_v[1:] = 1.0 / empirical_velocity(delta[1:], 1.0)
    # Cumulative trapezoid in s (smooth there): d(delta) = 2 delta_max s ds.
    integrand = inv_v * 2 * delta_max * s
    tau = np.concatenate([[0.0], np.cumsum((integrand[1:] + integrand[:-1]) * 0.5 * np.diff(s))])
    return delta, tau


def max_tabulated_radius(charge_kg: float) -> float:
    """Largest radius (m) :func:`arrival_time` and :func:`radius_at` cover for a charge."""
    delta, _ = _scaled_arrival_table()
    return float(delta[-1] * np.cbrt(charge_kg))


def arrival_time(radius_m: np.ndarray | float, charge_kg: float) -> np.ndarray:
    """Time (s) after detonation at which the front reaches ``radius_m``.

    Integrates dR/dt = v(R) of Eq. 19-20 from R = 0 at detonation. Eq. 20 is fitted
    far from the charge (NOTES.md: 1150 m/s at 1 m is outside its range), so the
    time origin is a model choice; differences between radii beyond ~2 m are the
    physics.
    """
    w3 = np.cbrt(charge_kg)
    delta, tau = _scaled_arrival_table()
    d = np.asarray(radius_m, dtype=float) / w3
    if np.any(d > delta[-1]):
        raise ValueError(f"radius beyond the tabulated range ({delta[-1] * w3:.1f} m)")
    return w3 * np.interp(d, delta, tau)


def radius_at(time_s: np.ndarray | float, charge_kg: float) -> np.ndarray:
    """Front radius (m) at ``time_s`` after detonation (inverse of :func:`arrival_time`)."""
    w3 = np.cbrt(charge_kg)
    delta, tau = _scaled_arrival_table()
    return w3 * np.interp(np.asarray(time_s, dtype=float) / w3, tau, delta)
