"""Acceptance of the measurement chain on the simulator's shots, against its ground truth.

Flash, cloud (products), background noise and hot pixels are on in every shot
(SimConfig defaults). Shots: the recorded default shot (seed 1, the session
fixture), two more seeds, one with 3 % of asymmetry, and the default shot's
events written to EVT3 and analysed through `fieldrig analyze --raw`.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from fieldrig import physics
from fieldrig.commands.analyze import load_shot
from fieldrig.measure import analyze
from fieldrig.recording import ShotReader

DISTANCES = (4.0, 6.0, 8.0)
SHORT_MS = 30.0
"""Long enough for the front to pass 11.5 m (26.4 ms after detonation) plus pre-trigger."""


def truth_sector_velocities(truth, camera: str, alphas: list[float], distance: float) -> np.ndarray:
    """Per sector: d(limb radius)/dt where the truth's limb reaches ``distance``
    (NaN where that limb point is not in view)."""
    t = truth.detonation_time_us + np.arange(2_000.0, 29_000.0, 40.0)
    radius = truth.limb_radius(camera, np.asarray(alphas)[:, None], t[None, :])
    out = np.full(len(alphas), np.nan)
    for k, r in enumerate(radius):
        after = np.flatnonzero(r >= distance)
        if after.size and after[0] > 0 and np.all(np.isfinite(r[after[0] - 5: after[0] + 5])):
            i = after[0]
            out[k] = (r[i + 2] - r[i - 3]) / ((t[i + 2] - t[i - 3]) * 1e-6)
    return out


def _in_memory(station, seed: int, **sim):
    from fieldrig.sim import SimConfig, simulate_shot
    from fieldrig.sim.record import fit_shot_clocks

    shot = simulate_shot(station, SimConfig(seed=seed, **sim), duration_ms=SHORT_MS)
    clocks, failures = fit_shot_clocks(shot)
    assert not failures
    events = {}
    for name, ev in shot.events.items():
        ev = ev.copy()
        ev["t"] = clocks[name].to_master(ev["t"])
        events[name] = ev
    return shot, analyze(station, events, detonation_hint_us=shot.truth.detonation_time_us)


@pytest.fixture(scope="session")
def default_analysis(simulated_shot):
    from fieldrig.sim import ShotTruth

    station, events, fire = load_shot(simulated_shot)
    with ShotReader(simulated_shot) as reader:
        truth = ShotTruth.from_hdf5_dict(reader.truth)
    return truth, analyze(station, events, detonation_hint_us=fire)


@pytest.fixture(scope="session", params=[2])
def seed_analysis(request, station):
    shot, measurement = _in_memory(station, request.param)
    return shot.truth, measurement


@pytest.fixture(scope="session")
def asymmetric_analysis(station):
    shot, measurement = _in_memory(station, 4, asymmetry=0.03, asymmetry_order=2,
                                   asymmetry_axis=[1.0, 0.3, 0.2])
    return shot.truth, measurement


def _check_symmetric(truth, measurement):
    result = measurement.result
    for row in result.velocity_at:
        expected = float(physics.empirical_velocity(row.distance_m, truth.charge_kg))
        assert row.count >= 30, f"only {row.count} sectors reach {row.distance_m} m"
        assert row.velocity_mps == pytest.approx(expected, rel=0.01)
        for camera in result.cameras.values():
            for angle in camera.angles:
                for sv in angle.velocity_at:
                    if sv.distance_m == row.distance_m:
                        assert sv.velocity_mps == pytest.approx(expected, rel=0.03), angle.alpha_deg
    for charge in result.charge_equivalent:
        assert charge.charge_kg == pytest.approx(truth.charge_kg, rel=0.10), charge.distance_m
    assert result.charge_combined.charge_kg == pytest.approx(truth.charge_kg, rel=0.05)


def _check_radius(truth, measurement):
    checked = 0
    for name, camera in measurement.result.cameras.items():
        for angle in camera.angles:
            if angle.status != "ok":
                continue
            t = np.asarray(angle.t_us)
            expected = truth.limb_radius(name, angle.alpha_deg, t)
            inside = np.isfinite(expected) & (expected >= 3.0) & (expected <= 11.0)
            measured = np.asarray(angle.r_m)[inside]
            np.testing.assert_allclose(measured, expected[inside], rtol=0.01,
                                       err_msg=f"{name} alpha {angle.alpha_deg}")
            checked += int(inside.sum())
    assert checked > 1000


def test_default_shot_velocity_and_charge(default_analysis):
    _check_symmetric(*default_analysis)


def test_default_shot_radius_from_3_to_11_m(default_analysis):
    _check_radius(*default_analysis)


def test_default_shot_detonation_time_from_the_flash(default_analysis):
    truth, measurement = default_analysis
    assert measurement.result.detonation_source == "flash"
    assert measurement.result.detonation_us == pytest.approx(truth.detonation_time_us, abs=25)


def test_other_seeds(seed_analysis):
    _check_symmetric(*seed_analysis)
    _check_radius(*seed_analysis)


def test_asymmetric_shot_per_sector_and_median(asymmetric_analysis):
    truth, measurement = asymmetric_analysis
    _check_radius(truth, measurement)
    for row in measurement.result.velocity_at:
        measured, expected = [], []
        for name, camera in measurement.result.cameras.items():
            mine = [(a.alpha_deg, sv.velocity_mps) for a in camera.angles for sv in a.velocity_at
                    if sv.distance_m == row.distance_m]
            truth_v = truth_sector_velocities(truth, name, [m[0] for m in mine], row.distance_m)
            for (alpha, v), v_true in zip(mine, truth_v, strict=True):
                if np.isfinite(v_true):
                    assert v == pytest.approx(v_true, rel=0.03), (name, alpha)
                    measured.append(v)
                    expected.append(v_true)
        assert len(expected) >= 30
        assert np.median(measured) == pytest.approx(np.median(expected), rel=0.01)
        # the front is not a sphere: sectors differ by more than their noise
        assert np.std(expected) > 2.0


def test_raw_files_from_outside_the_simulator(tmp_path, simulated_rig_shot, station):
    """The default shot's local events and pulse edges written to EVT3 by formats'
    encoder, read back by `fieldrig analyze --raw`, clocks fitted from the edges."""
    from fieldrig.cli import main
    from fieldrig.formats import write_evt3

    from .conftest import DEFAULT_STATION

    shot = simulated_rig_shot
    raw_args = []
    for cam in station.camera:
        path = tmp_path / f"{cam.name}.raw"
        write_evt3(path, shot.events[cam.name], shot.triggers[cam.name],
                   width=cam.width, height=cam.height)
        raw_args += ["--raw", f"{cam.name}={path}"]
    out = tmp_path / "out.json"
    assert main(["analyze", "--station", str(DEFAULT_STATION), *raw_args,
                 "--json", str(out), "--no-motion-field"]) == 0
    result = json.loads(out.read_text())
    for row in result["velocity_at"]:
        expected = float(physics.empirical_velocity(row["distance_m"], shot.truth.charge_kg))
        assert row["velocity_mps"] == pytest.approx(expected, rel=0.01)
        assert set(row["per_camera"]) == {"left", "middle", "right"}
    for charge in result["charge_equivalent"]:
        assert charge["charge_kg"] == pytest.approx(shot.truth.charge_kg, rel=0.10)
    assert result["charge_combined"]["charge_kg"] == pytest.approx(shot.truth.charge_kg, rel=0.05)
    assert result["detonation_source"] == "flash"
    # The raw form has its own time origin per camera; the master's flash still
    # lands on the master timeline the clocks map everything onto.
    assert set(result["cameras"]) == {"left", "middle", "right"}


def test_asymmetric_shot_motion_field_by_direction(asymmetric_analysis):
    """The 3D surface follows the true radius in each measured direction (Eq. 15-18).

    The truth varies by about 4.5 % over the directions the views see, so a surface
    that missed the asymmetry (a sphere) or put points in wrong directions would be
    off by about 2 %; measured: within 0.15 %.
    """
    from fieldrig.measure.field3d import surface_radius

    truth, measurement = asymmetric_analysis
    field = measurement.result.motion_field
    assert field is not None and len(field.times) >= 6
    for moment in field.times:
        directions = np.asarray(moment.directions)
        expected = truth.radius_toward(directions, moment.t_us)
        np.testing.assert_allclose(moment.radii_m, expected, rtol=0.004, err_msg=f"{moment.t_us}")
        surface = surface_radius(np.asarray(moment.coefficients), directions)
        np.testing.assert_allclose(surface, expected, rtol=0.004, err_msg=f"{moment.t_us}")
        assert np.ptp(surface) == pytest.approx(np.ptp(expected), rel=0.15)


def test_report_writes_every_plot(default_analysis, tmp_path):
    from fieldrig.measure.report import write_report

    _, measurement = default_analysis
    paths = write_report(measurement, tmp_path)
    names = sorted(p.name for p in paths)
    assert names == ["dt_left.png", "dt_middle.png", "dt_right.png", "motion_field.png",
                     "radius_velocity.png", "tables.png", "velocity_distance.png"]
    for path in paths:
        head = path.read_bytes()[:8]
        assert head == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 10_000, path.name


def _check_intervals(truth, measurement):
    """The lean version of `fieldrig coverage` (20 scenes: 97.1 % of 140 intervals hold
    the truth, docs/measurement.md): on two shots every 95 % interval holds the truth,
    and its half-width is where a correct interval's is (velocity 0.08-0.13 %,
    combined charge ~1.5 %): one 10x too narrow or too wide fails here."""
    from fieldrig.sim.coverage import coverage_rows

    rows = coverage_rows(measurement.result, truth.charge_kg)
    assert len(rows) == 7
    for row in rows:
        assert row["inside"], row
        half = 0.5 * (row["high"] - row["low"]) / row["truth"]
        if row["quantity"].startswith("velocity"):
            assert 0.0003 < half < 0.004, row
        elif row["quantity"] == "charge combined":
            assert 0.004 < half < 0.05, row
        else:
            assert 0.004 < half < 0.15, row


def test_statistical_intervals_on_the_default_shot(default_analysis):
    _check_intervals(*default_analysis)


def test_statistical_intervals_on_another_seed(seed_analysis):
    _check_intervals(*seed_analysis)


def test_gauges_beside_the_optical_measurement(default_analysis, tmp_path):
    """Table II's first rows on the default shot: the simulated gauges (ringing, rise,
    noise) picked and converted by Rankine-Hugoniot agree with the truth within
    0.1 %, the optical velocity where the front passes each gauge within 0.5 %, and
    the optical arrival time within 20 us."""
    from fieldrig.measure.gauges import compare, read_gauges
    from fieldrig.sim import SimConfig
    from fieldrig.sim.gauges import gauge_truth, write_gauges

    truth, measurement = default_analysis
    settings = SimConfig().gauges
    paths = write_gauges(truth, settings, tmp_path)
    rows = compare(measurement, read_gauges([p for p in paths if p.suffix == ".csv"]))
    assert [r.name for r in rows] == ["p4", "p6", "p8"]
    for row, gauge in zip(rows, settings.gauges, strict=True):
        expected = gauge_truth(truth, gauge)
        assert row.distance_m == pytest.approx(expected.distance_m, abs=1e-3)
        assert row.gauge_velocity_mps == pytest.approx(expected.velocity_mps, rel=0.001)
        assert row.gauge_charge_kg == pytest.approx(truth.charge_kg, rel=0.02)
        assert row.optical_sectors >= 2
        assert row.optical_velocity_mps == pytest.approx(row.gauge_velocity_mps, rel=0.005)
        assert row.optical_arrival_s == pytest.approx(row.arrival_s, abs=20e-6)


def test_html_report_in_a_real_browser(default_analysis, tmp_path):
    """report.html beside its PNGs: every figure the paper has (event frames, 3D field,
    projections, gauges) is on the page, loads in Debian's chromium with the network
    blocked, and the page names no address outside its directory."""
    import re
    import shutil
    import subprocess

    from fieldrig.measure.gauges import compare, read_gauges
    from fieldrig.measure.page import write_page
    from fieldrig.sim import SimConfig
    from fieldrig.sim.gauges import write_gauges

    truth, measurement = default_analysis
    gauges = read_gauges([p for p in write_gauges(truth, SimConfig().gauges, tmp_path / "g")
                          if p.suffix == ".h5"])
    measurement.result.gauges = compare(measurement, gauges)
    page = write_page(measurement, tmp_path / "report", gauges)
    text = page.read_text()
    images = re.findall(r'<img src="([^"]+)"', text)
    for name in ("frames_left.png", "frames_middle.png", "frames_right.png", "field_surfaces.png",
                 "field_frames.png", "gauges.png", "motion_field.png"):
        assert name in images
    assert not re.search(r"(https?:)?//", text.replace("<!DOCTYPE html>", ""))
    assert all((page.parent / name).is_file() for name in images)
    assert "Pressure gauges" in text and "95 % interval" in text
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    if browser is None:
        pytest.skip("Debian's chromium is not installed (.ci/run installs it)")
    probe = page.parent / "probe.html"  # the page plus a counter of the images that loaded
    probe.write_text(text.replace("</body>", '<script>window.addEventListener("load", () => {'
                                  "const i = [...document.images]; document.body.dataset.images = "
                                  'i.filter(x => x.complete && x.naturalWidth > 0).length + "/" + '
                                  "i.length; });</script></body>"))
    dom = subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu",
                          "--host-resolver-rules=MAP * ~NOTFOUND", "--virtual-time-budget=10000",
                          "--dump-dom", probe.as_uri()], capture_output=True, text=True,
                         timeout=120, check=True).stdout
    assert f'data-images="{len(images)}/{len(images)}"' in dom


HARDER_SCENES = {
    "front thickness": {"front_thickness_px": 2.0},
    "refraction (schlieren)": {"refraction_shift_px": 1.5, "refraction_texture": 0.7},
    "pixel latency and refractory period": {"pixel_latency_us": 30.0, "refractory_us": 20.0},
    "contrast-threshold mismatch": {"threshold_mismatch": 0.15},
    "ground reflection": {"ground_reflection": 0.8},
    "products drifting with wind": {"wind_mps": [8.0, 0.0, 0.0]},
    "partly occluded view": {"occlusion": {"middle": [700, 100, 800, 450]}},
}
"""The harder scenes of docs/measurement.md ("Harder scenes"), each effect alone."""


@pytest.mark.parametrize("effects", HARDER_SCENES.values(), ids=HARDER_SCENES.keys())
def test_charge_within_5_percent_on_harder_scenes(station, effects):
    shot, measurement = _in_memory(station, 1, effects=effects)
    result = measurement.result
    for charge in result.charge_equivalent:
        assert charge.charge_kg == pytest.approx(shot.truth.charge_kg, rel=0.05), charge.distance_m
    assert result.charge_combined.charge_kg == pytest.approx(shot.truth.charge_kg, rel=0.05)


def test_charge_within_5_percent_on_the_default_scene(default_analysis):
    truth, measurement = default_analysis
    for charge in measurement.result.charge_equivalent:
        assert charge.charge_kg == pytest.approx(truth.charge_kg, rel=0.05), charge.distance_m
