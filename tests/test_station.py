import copy
import tomllib

import numpy as np
import pytest

from fieldrig.station import StationError, load_station, parse_station

from .conftest import DEFAULT_STATION


@pytest.fixture()
def data() -> dict:
    return tomllib.loads(DEFAULT_STATION.read_text())


def test_default_station_loads(station):
    assert [c.name for c in station.camera] == ["left", "middle", "right"]
    assert station.master.name == "middle"
    for cam in station.camera:
        u, v, z = cam.project(station.blast.center)
        assert cam.in_frame(u, v) and z > 0


def test_projection_matches_the_contract(station):
    cam = station.cameras["middle"]
    point = np.array([1.0, 2.0, 3.0])
    xc = cam.R @ (point - cam.position)
    u, v, _ = cam.project(point)
    assert u == pytest.approx(cam.focal_px * xc[0] / xc[2] + cam.principal_px[0])
    assert v == pytest.approx(cam.focal_px * xc[1] / xc[2] + cam.principal_px[1])
    # A ray through the projected pixel passes through the point.
    ray = cam.ray(u, v)
    direction = (point - cam.position) / np.linalg.norm(point - cam.position)
    assert np.allclose(ray, direction, atol=1e-12)



def reject(data, *fragments):
    with pytest.raises(StationError) as info:
        parse_station(data, "bad.toml")
    message = str(info.value)
    assert message.startswith("bad.toml: ")
    for fragment in fragments:
        assert fragment in message, message
    return message


def test_unknown_key_is_named(data):
    data["camera"][1]["focl_px"] = 850.0
    reject(data, "camera[1].focl_px: unknown key (camera 'middle')")


def test_missing_camera_field_is_named(data):
    del data["camera"][2]["focal_px"]
    reject(data, "camera[2].focal_px: required key is missing (camera 'right')")


def test_duplicate_names(data):
    data["camera"][2]["name"] = "left"
    reject(data, "camera[2].name: duplicate camera name 'left'")


def test_rotation_not_orthonormal(data):
    data["camera"][0]["rotation"][0][0] *= 1.05
    reject(data, "camera[0].rotation: not orthonormal")


def test_reflection_is_not_a_rotation(data):
    data["camera"][0]["rotation"][0] = [-v for v in data["camera"][0]["rotation"][0]]
    reject(data, "camera[0].rotation: is a reflection")


def test_charge_behind_camera(data):
    bad = copy.deepcopy(data)
    bad["blast"]["center_m"] = [0.0, -40.0, 1.5]
    reject(bad, "camera[0].position_m: the charge lies behind the camera")


def test_charge_outside_frame(data):
    data["blast"]["center_m"] = [30.0, 0.0, 1.5]
    reject(data, "camera[1].rotation: the charge projects to pixel", "outside the 1280x720 frame")


def test_exactly_one_master(data):
    data["camera"][0]["role"] = "master"
    reject(data, "camera: exactly one camera", "master")


def test_file_errors_name_the_file(tmp_path):
    with pytest.raises(StationError, match="cannot read station file"):
        load_station(tmp_path / "missing.toml")
    broken = tmp_path / "broken.toml"
    broken.write_text("[blast\n")
    with pytest.raises(StationError, match=r"broken.toml: not valid TOML"):
        load_station(broken)
