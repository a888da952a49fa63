"""Calibration from LED markers at surveyed points (fieldrig.calibrate, Table I)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from fieldrig.calibrate import CalibrationError, SurveyError, read_survey, solve_camera
from fieldrig.calibrate.solve import project


def _points(camera, count, rng):
    """World points spread in front of the camera, 20-40 m away."""
    rays = camera.ray(rng.uniform(40, camera.width - 40, count), rng.uniform(40, camera.height - 40, count))
    return camera.position + rays * rng.uniform(20, 40, count)[:, None]


@pytest.mark.parametrize("name", ["left", "middle", "right"])
def test_exact_correspondences_give_the_camera_back(station, name):
    camera = station.cameras[name]
    world = _points(camera, 12, np.random.default_rng(1))
    u, v, _ = camera.project(world)
    solution = solve_camera(world, np.c_[u, v], name)
    assert solution.focal_px == pytest.approx(camera.focal_px, abs=1e-6)
    np.testing.assert_allclose(solution.principal_px, camera.principal_px, atol=1e-6)
    np.testing.assert_allclose(solution.position_m, camera.position, atol=1e-8)
    np.testing.assert_allclose(solution.rotation, camera.R, atol=1e-9)
    assert solution.reprojection_px.max() < 1e-6


def test_noisy_survey_reprojection_and_parameter_errors(station):
    """2 cm (3D RMS) of RTK noise and 0.1 px of marker noise on 24 points 20-40 m away:
    the fit's standard errors describe how far the parameters really are."""
    camera = station.cameras["middle"]
    rng = np.random.default_rng(2)
    focal_errors, stderrs, reprojection = [], [], []
    for _ in range(30):
        world = _points(camera, 24, rng)
        u, v, _ = camera.project(world)
        noisy = world + rng.normal(0, 0.0115, world.shape)
        solution = solve_camera(noisy, np.c_[u, v] + rng.normal(0, 0.1, (24, 2)))
        focal_errors.append(solution.focal_px - camera.focal_px)
        stderrs.append(solution.stderr["focal_px"])
        reprojection.append(solution.reprojection_px.mean())
    assert np.median(reprojection) < 0.5
    assert np.std(focal_errors) == pytest.approx(np.median(stderrs), rel=0.4)


def test_too_few_or_coplanar_markers_are_refused(station):
    camera = station.cameras["middle"]
    world = _points(camera, 5, np.random.default_rng(3))
    u, v, _ = camera.project(world)
    with pytest.raises(CalibrationError, match="5 markers found"):
        solve_camera(world, np.c_[u, v], "middle")
    flat = _points(camera, 10, np.random.default_rng(4))
    flat[:, 2] = 1.0
    u, v, _ = camera.project(flat)
    with pytest.raises(CalibrationError, match="one plane"):
        solve_camera(flat, np.c_[u, v], "middle")


def test_project_matches_the_station_model(station):
    camera = station.cameras["left"]
    world = _points(camera, 5, np.random.default_rng(5))
    u, v, _ = camera.project(world)
    np.testing.assert_allclose(project(camera.focal_px, *camera.principal_px, camera.R,
                                       camera.position, world), np.c_[u, v], atol=1e-9)


@pytest.mark.parametrize("text, message", [
    ("name,x_m,y_m,z_m,start_s\nm1,0,0,0,1\n", "line 1: missing column"),
    ("name,x_m,y_m,z_m,start_s,end_s\nm1,0,zero,0,1,2\n", "line 2: column y_m: 'zero' is not a number"),
    ("name,x_m,y_m,z_m,start_s,end_s\nm1,0,0,0,1,2\nm1,0,0,0,3,4\n", "line 3: column name: 'm1' given twice"),
    ("name,x_m,y_m,z_m,start_s,end_s\nm1,0,0,0,2,1\n", "line 2: end_s 1.0 is not after"),
    ("name,x_m,y_m,z_m,start_s,end_s\n", "no survey points"),
])
def test_bad_survey_files_name_the_line_and_column(tmp_path, text, message):
    path = tmp_path / "survey.csv"
    path.write_text(text)
    with pytest.raises(SurveyError, match=message) as error:
        read_survey(path)
    assert str(path) in str(error.value)


def test_simulated_survey_through_the_command(tmp_path, station):
    """Markers lit in turn in the simulator, recorded, extracted (Eq. 10-11) and solved
    by `fieldrig calibrate`: the station file it writes is the true camera within its
    noise, with reprojection errors under 0.5 px."""
    from fieldrig.cli import main
    from fieldrig.sim import SimConfig
    from fieldrig.sim.survey import record_survey, simulate_survey, survey_layout
    from fieldrig.station import load_station

    survey = simulate_survey(station, survey_layout(station, 16, seed=3), SimConfig(seed=3),
                             dwell_ms=6.0, cameras=["middle"])
    recording = record_survey(survey, tmp_path / "survey.h5")
    from fieldrig.calibrate import write_survey

    csv = write_survey(tmp_path / "survey.csv", survey.points)
    out, report = tmp_path / "calibrated.toml", tmp_path / "calibration.json"
    assert main(["calibrate", str(recording), "--survey", str(csv), "--out", str(out),
                 "--json", str(report)]) == 0
    calibrated = load_station(out).cameras["middle"]
    truth = station.cameras["middle"]
    assert calibrated.focal_px == pytest.approx(truth.focal_px, abs=8.0)
    np.testing.assert_allclose(calibrated.principal_px, truth.principal_px, atol=12.0)
    np.testing.assert_allclose(calibrated.position_m, truth.position_m, atol=0.1)
    # the other cameras had no events: they keep their parameters
    assert load_station(out).cameras["left"] == station.cameras["left"]
    data = json.loads(report.read_text())["middle"]
    assert len(data["points"]) == 16
    assert data["reprojection_mean_px"] < 0.5
