"""The measurement chain piece by piece, on the naive limb model of tests/naive.py."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from fieldrig import physics
from fieldrig.errors import FieldrigError
from fieldrig.measure import AnalysisError, MeasureConfig, PolarMap, analyze, find_flash
from fieldrig.station import Station

from . import naive

DETONATION_US = 5_000


@pytest.fixture(scope="module")
def middle_only(station: Station) -> Station:
    data = station.to_toml_dict()
    data["camera"] = [c for c in data["camera"] if c["name"] == "middle"]
    return Station.model_validate(data)


@pytest.fixture(scope="module")
def synthetic(middle_only):
    return naive.synthetic_shot(middle_only, seed=3, detonation_us=DETONATION_US)


@pytest.fixture(scope="module")
def measured(middle_only, synthetic):
    return analyze(middle_only, synthetic)


def test_sectors_must_not_overlap():
    with pytest.raises(ValidationError, match="overlap"):
        MeasureConfig(sector_count=36, sector_width_deg=12.0)
    with pytest.raises(ValidationError, match="increasing"):
        MeasureConfig(window_radius_m=(8.0, 3.0))
    assert MeasureConfig(sector_count=4, first_sector_deg=45).sector_centres_deg == [45, 135, 225, 315]


def test_polar_map_geometry(station):
    config = MeasureConfig()
    cam = station.cameras["left"]
    polar = PolarMap.build(station, cam, config)
    u, v, _ = cam.project(station.blast.center)
    assert polar.centre_px == pytest.approx((float(u), float(v)))
    assert polar.zeta_m == pytest.approx(np.linalg.norm(station.blast.center - cam.position))
    # Eq. 12-14 per pixel is the distance from the blast centre to the ray's tangent point
    rng = np.random.default_rng(1)
    xs, ys = rng.integers(0, cam.width, 200), rng.integers(0, cam.height, 200)
    rays = cam.ray(xs.astype(float), ys.astype(float))
    to_q = station.blast.center - cam.position
    tangent_radius = np.linalg.norm(np.cross(rays, to_q), axis=-1)
    np.testing.assert_allclose(polar.radius_m[ys, xs], tangent_radius, rtol=1e-9)
    # alpha: atan2 in pixel axes (y down), so straight up from B is 270 degrees
    xb, yb = (round(c) for c in polar.centre_px)
    assert polar.alpha_deg[yb - 100, xb] == pytest.approx(270.0, abs=0.5)
    assert polar.alpha_deg[yb, xb + 100] == pytest.approx(0.0, abs=0.5) or \
        polar.alpha_deg[yb, xb + 100] == pytest.approx(360.0, abs=0.5)
    # below the charge the limb's tangent point is underground: not visible
    assert not polar.visible[min(yb + 150, cam.height - 1), xb]
    assert polar.sector[yb - 100, xb] == 27  # the 270-degree sector
    x, y = polar.along(27, np.array([100.0]))
    assert (x[0], y[0]) == pytest.approx((polar.centre_px[0], polar.centre_px[1] - 100.0))


def test_flash_onset_and_hot_pixels(measured):
    fronts = measured.fronts["middle"]
    assert fronts.flash_onset_us == pytest.approx(DETONATION_US, abs=20)
    assert fronts.hot_pixels >= 30  # 40 injected, a few may fall outside every sector's use
    assert measured.result.detonation_source == "flash"


def test_no_flash_means_no_onset():
    rng = np.random.default_rng(2)
    t = np.sort(rng.integers(0, 30_000, 20_000))
    assert find_flash(t, MeasureConfig()) is None


def test_velocity_and_charge_on_the_naive_limb(measured):
    result = measured.result
    for row in result.velocity_at:
        truth = float(physics.empirical_velocity(row.distance_m, 0.6))
        assert row.count >= 15
        assert row.velocity_mps == pytest.approx(truth, rel=0.003)
        assert row.low_mps < row.velocity_mps < row.high_mps
        assert row.per_camera == {"middle": row.velocity_mps}
    for charge in result.charge_equivalent:
        assert charge.charge_kg == pytest.approx(0.6, rel=0.05)
        assert charge.low_kg < charge.charge_kg < charge.high_kg


def test_radius_curves_follow_the_front(measured):
    for angle in measured.result.cameras["middle"].angles:
        if angle.status != "ok":
            continue
        t = np.asarray(angle.t_us)
        truth = physics.radius_at((t - DETONATION_US) * 1e-6, 0.6)
        np.testing.assert_allclose(angle.r_m, truth, rtol=0.005)
        assert np.all(np.asarray(angle.r_low_m) < angle.r_m)
        assert np.all(np.asarray(angle.r_high_m) > angle.r_m)


def test_sectors_that_see_no_front_say_why(measured):
    statuses = {a.status for a in measured.result.cameras["middle"].angles}
    assert "ok" in statuses
    assert "sector too short in view" in statuses  # the sectors below the charge


def test_velocity_does_not_depend_on_the_time_origin(middle_only, synthetic, measured):
    shifted = {name: ev.copy() for name, ev in synthetic.items()}
    for ev in shifted.values():
        ev["t"] += 1_000_000
    again = analyze(middle_only, shifted, motion_field=False).result
    for a, b in zip(measured.result.velocity_at, again.velocity_at, strict=True):
        assert b.velocity_mps == pytest.approx(a.velocity_mps, rel=1e-9)
    assert again.detonation_us == pytest.approx(measured.result.detonation_us + 1_000_000)


def test_detonation_fitted_when_there_is_no_flash(middle_only):
    events = naive.synthetic_shot(middle_only, seed=5, detonation_us=DETONATION_US, flash=False)
    result = analyze(middle_only, events, motion_field=False).result
    assert result.detonation_source == "fit"
    assert result.detonation_us == pytest.approx(DETONATION_US, abs=150)


def test_motion_field_of_a_sphere(station):
    events = naive.synthetic_shot(station, seed=6, detonation_us=DETONATION_US, trailing=0.0,
                                  noise_hz=1.0, hot_pixels=5)
    field = analyze(station, events).result.motion_field
    assert field is not None and len(field.times) >= 6
    for moment in field.times:
        truth = float(physics.radius_at((moment.t_us - DETONATION_US) * 1e-6, 0.6))
        assert moment.mean_radius_m == pytest.approx(truth, rel=0.005)
        assert np.linalg.norm(moment.centre_offset_m) < 0.05
        assert set(moment.cameras) == {"left", "middle", "right"}
        for name, points in moment.projections.items():
            assert len(points) > 5, name


def test_unknown_camera_is_named(middle_only, synthetic):
    with pytest.raises(AnalysisError, match="'nope'"):
        analyze(middle_only, {"nope": synthetic["middle"]})


def test_paper_mode_uses_every_event(middle_only, synthetic):
    """first_events_per_pixel = 0 is the paper's choice: it runs, with more events per sector."""
    config = MeasureConfig(first_events_per_pixel=0)
    paper = analyze(middle_only, synthetic, config=config, motion_field=False)
    ours = analyze(middle_only, synthetic, motion_field=False)
    n_paper = sum(s.event_index.size for s in paper.fronts["middle"].sectors)
    n_ours = sum(s.event_index.size for s in ours.fronts["middle"].sectors)
    assert n_paper > 1.5 * n_ours
    assert paper.result.parameters["first_events_per_pixel"] == 0


def test_cli_errors_name_the_problem(tmp_path):
    from fieldrig.cli import main

    bad = tmp_path / "params.toml"
    bad.write_text("[measure]\nsector_count = 0\n")
    from fieldrig.commands.analyze import load_config, load_raw

    with pytest.raises(FieldrigError, match="sector_count"):
        load_config(str(bad))
    from .conftest import DEFAULT_STATION

    with pytest.raises(FieldrigError, match=r"NAME=FILE\.raw"):
        load_raw(str(DEFAULT_STATION), ["middle"])
    with pytest.raises(FieldrigError, match="no camera 'top'"):
        load_raw(str(DEFAULT_STATION), ["top=x.raw"])
    assert main(["analyze"]) == 1


def test_raw_form_names_what_is_wrong(tmp_path, capsys):
    from fieldrig.cli import main

    from .conftest import DEFAULT_STATION

    station, out = str(DEFAULT_STATION), str(tmp_path / "out.json")
    cases = [
        (["--raw", "middle"], "expected NAME=FILE.raw"),
        (["--raw", "nosuch=a.raw"], "no camera 'nosuch'"),
        (["--raw", "middle=a.raw", "--raw", "middle=b.raw"], "camera 'middle' given twice"),
        (["--raw", "middle=a.raw"], "no file for camera(s) left, right"),
    ]
    for raw, message in cases:
        assert main(["analyze", "--station", station, *raw, "--json", out]) == 1
        assert message in capsys.readouterr().err
