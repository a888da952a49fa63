"""Physics against the numbers checked in ../shared/reference/NOTES.md."""

import numpy as np
import pytest

from fieldrig import physics

# NOTES.md: Eq. 19 + Eq. 20 reproduce Table II's "Empirical formula" row.
TABLE_II_EMPIRICAL = [  # r, delta, P (kPa), Mach, v (m/s)
    (4.0, 4.74252, 44.4538, 1.17305, 398.8375),
    (6.0, 7.11379, 22.3567, 1.09047, 370.7595),
    (8.0, 9.48505, 14.7300, 1.06047, 360.5614),
]


@pytest.mark.parametrize(("r", "delta", "p_kpa", "mach", "v"), TABLE_II_EMPIRICAL)
def test_table_ii_empirical_row(r, delta, p_kpa, mach, v):
    assert physics.scaled_distance(r, 0.6) == pytest.approx(delta, abs=5e-6)
    assert physics.empirical_overpressure(r, 0.6) == pytest.approx(p_kpa, abs=5e-5)
    assert physics.mach_from_overpressure(p_kpa) == pytest.approx(mach, abs=5e-6)
    assert physics.empirical_velocity(r, 0.6) == pytest.approx(v, abs=0.005)


def test_p0_typo_is_not_used():
    # With the paper's printed 1.01325 kPa the velocity would be near 2100 m/s.
    assert physics.AMBIENT_KPA == 101.325
    assert physics.empirical_velocity(4.0, 0.6) < 500


def test_rankine_hugoniot_both_ways():
    v = np.array([340.0, 398.8375, 556.71, 1150.0])
    assert np.allclose(physics.velocity_from_overpressure(physics.overpressure_from_velocity(v)), v)
    assert physics.overpressure_from_velocity(340.0) == pytest.approx(0.0, abs=1e-12)


def test_table_iii_from_ours_average_row():
    # NOTES.md: Table III is the inversion of "Ours average value" to within 0.005 g.
    charges_g = 1000 * physics.charge_from_velocity([4.0, 6.0, 8.0], [402.03, 373.38, 360.87])
    assert charges_g == pytest.approx([657.46, 707.12, 620.48], abs=0.01)


def test_600g_round_trip_from_the_empirical_row():
    charges_g = 1000 * physics.charge_from_velocity([4.0, 6.0, 8.0], [398.84, 370.76, 360.56])
    assert charges_g == pytest.approx([600.045, 600.019, 599.909], abs=0.005)
    exact = 1000 * physics.charge_from_velocity([4.0, 6.0, 8.0],
                                                 physics.empirical_velocity([4.0, 6.0, 8.0], 0.6))
    assert exact == pytest.approx([600.0] * 3, abs=1e-6)


@pytest.mark.parametrize(("r", "g_per_mps"), [(4.0, 18), (6.0, 42), (8.0, 67)])
def test_velocity_error_amplification(r, g_per_mps):
    v = physics.empirical_velocity(r, 0.6)
    # NOTES.md says "about"; the derivative at the empirical velocity is 17.7, 39.6, 65.9.
    assert 1000 * physics.charge_sensitivity(r, float(v)) == pytest.approx(g_per_mps, rel=0.07)


def test_radius_time_curve_matches_notes():
    # NOTES.md, t = 0 at R = 1 m: R = 2, 4, 6, 8, 10, 12 m at these times (ms).
    radii = np.array([2.0, 4.0, 6.0, 8.0, 10.0, 12.0])
    expected_ms = np.array([1.3697, 5.8438, 11.0816, 16.5616, 22.1521, 27.8050])
    t_ms = 1000 * (physics.arrival_time(radii, 0.6) - physics.arrival_time(1.0, 0.6))
    assert t_ms == pytest.approx(expected_ms, abs=2e-4)
    t = physics.arrival_time(radii, 0.6)
    assert physics.radius_at(t, 0.6) == pytest.approx(radii, abs=1e-5)
    speeds = physics.empirical_velocity(radii, 0.6)
    assert speeds == pytest.approx([556.71, 398.84, 370.76, 360.56, 355.44, 352.39], abs=0.01)


def test_inversion_rejects_non_shock():
    with pytest.raises(ValueError, match="positive"):
        physics.charge_from_velocity(4.0, 330.0)
