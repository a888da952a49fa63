"""Prophesee and iniVation adapters: configuration mapping, packet conversion, no-device errors.

Everything that runs without a camera plugged in; neuromorphic-drivers is an
optional extra, so these tests skip without it.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from fieldrig.drivers import _nd
from fieldrig.drivers.inivation import configuration as inivation_configuration
from fieldrig.drivers.inivation import inivation_camera
from fieldrig.drivers.prophesee import configuration as prophesee_configuration
from fieldrig.drivers.prophesee import prophesee_camera
from fieldrig.live.adapters import AdapterEnvironment, CameraError, CameraSettings, DeviceNotFound

nd = pytest.importorskip("neuromorphic_drivers")


def camera_of(station, index=1, **update):
    return station.camera[index].model_copy(update=update)


def test_prophesee_biases_roi_and_rate_limiter(station):
    camera = camera_of(station, driver="prophesee")
    settings = CameraSettings(biases={"diff_on": 40, "diff_off": -20}, roi=(100, 50, 640, 360),
                              rate_limit_mev_s=20.0)
    config = prophesee_configuration(nd, camera, settings, "master")
    assert isinstance(config, nd.prophesee_evk4.Configuration)
    assert config.biases.diff_on == 40 and config.biases.diff_off == -20 and config.biases.fo == 0
    assert config.rate_limiter.reference_period_us == 1000
    assert config.rate_limiter.maximum_events_per_period == 20_000  # 20 M/s over 1 ms
    assert config.enable_external_trigger
    columns = np.unpackbits(np.array(config.x_mask, "<u8").view(np.uint8), bitorder="little")
    rows = np.unpackbits(np.array(config.y_mask, "<u8").view(np.uint8), bitorder="little")
    assert np.flatnonzero(columns[:1280] == 0).tolist() == list(range(100, 740))
    assert np.flatnonzero(rows[:720] == 0).tolist() == list(range(50, 410))
    assert not config.mask_intersection_only


def test_prophesee_sync_cable_drives_the_clock(station):
    slave = camera_of(station, 0, driver="prophesee", sync="cable")
    assert prophesee_configuration(nd, slave, CameraSettings(), "cable").clock == \
        nd.prophesee_evk4.Clock.EXTERNAL
    master = camera_of(station, 1, driver="prophesee", sync="cable")
    assert prophesee_configuration(nd, master, CameraSettings(), "master").clock == \
        nd.prophesee_evk4.Clock.INTERNAL_WITH_OUTPUT_ENABLED
    evk3 = prophesee_configuration(nd, camera_of(station, driver="prophesee"),
                                   CameraSettings(biases={"fo_p": 70}, device={"model": "evk3_hd"}),
                                   "master")
    assert isinstance(evk3, nd.prophesee_evk3_hd.Configuration) and evk3.biases.fo_p == 70


@pytest.mark.parametrize("settings,message", [
    (CameraSettings(biases={"diff_onn": 1}), r"unknown bias\(es\) \['diff_onn'\]"),
    (CameraSettings(roi=(1000, 0, 400, 10)), "does not fit the 1280x720"),
    (CameraSettings(device={"model": "evk9"}), "evk4 or evk3_hd"),
    (CameraSettings(device={"gain": 2}), "unknown device option"),
])
def test_prophesee_refuses_what_it_cannot_honour(station, settings, message):
    with pytest.raises(CameraError, match=message) as error:
        prophesee_configuration(nd, camera_of(station, driver="prophesee"), settings, "master")
    assert "'middle'" in str(error.value)


def test_inivation_mapping(station):
    camera = camera_of(station, driver="inivation", width=346, height=260)
    config = inivation_configuration(nd, camera, CameraSettings(biases={"onbn": 1600},
                                                                roi=(10, 20, 100, 50)), "master")
    assert config.biases.onbn == 1600 and config.region_of_interest.left == 10
    assert config.region_of_interest.height == 50
    with pytest.raises(CameraError, match="no event-rate controller"):
        inivation_configuration(nd, camera, CameraSettings(rate_limit_mev_s=5), "master")
    dvx = inivation_configuration(nd, camera, CameraSettings(device={"model": "dvxplorer"}), "pulse")
    assert isinstance(dvx, nd.inivation_dvxplorer.Configuration)


def test_packet_conversion_keeps_every_event_and_edge():
    polarity = np.zeros(4, [("t", "<u8"), ("x", "<u2"), ("y", "<u2"), ("on", "?")])
    polarity["t"] = [10, 11, 15, 20]
    polarity["x"], polarity["y"], polarity["on"] = [1, 2, 3, 4], [5, 6, 7, 8], [True, False, True, True]
    triggers = np.zeros(3, [("t", "<u8"), ("id", "u1"), ("rising", "?")])
    triggers["t"], triggers["rising"] = [12, 13, 19], [True, False, True]
    status = SimpleNamespace(ring=SimpleNamespace(backlog=7, dropped_packets=2, current_t=25))
    packet = _nd.to_packet("left", status, SimpleNamespace(polarity_events=polarity,
                                                           trigger_events=triggers), 41.5)
    assert packet.events.dtype.names == ("x", "y", "p", "t")
    assert packet.events["p"].tolist() == [1, 0, 1, 1] and packet.events["x"].tolist() == [1, 2, 3, 4]
    assert packet.triggers["p"].tolist() == [1, 0, 1] and packet.triggers["t"].tolist() == [12, 13, 19]
    assert (packet.t_start, packet.t_end) == (10, 25)
    assert packet.status.backlog == 7 and packet.status.dropped == 2
    assert packet.status.temperature_c == 41.5


def test_davis_pulse_markers_are_not_edges():
    triggers = np.zeros(3, [("t", "<u8"), ("polarity", "u1"), ("id", "u1")])
    triggers["t"], triggers["polarity"] = [1, 2, 3], [1, 2, 0]
    out = _nd.to_triggers(triggers)
    assert out["t"].tolist() == [1, 3] and out["p"].tolist() == [1, 0]


@pytest.mark.parametrize("factory,driver", [(prophesee_camera, "prophesee"),
                                             (inivation_camera, "inivation")])
def test_no_device_plugged_in_is_a_clear_error(station, monkeypatch, factory, driver):
    camera = camera_of(station, driver=driver, serial="00050123")
    monkeypatch.setattr(nd, "list_devices", lambda: [])
    adapter = factory(camera, AdapterEnvironment(station))
    with pytest.raises(DeviceNotFound) as error:
        adapter.acquire.open()
    text = str(error.value)
    assert f"camera 'middle' ({driver})" in text and "serial 00050123" in text and "plugged in" in text


def test_usb_listing_failure_names_the_camera(station, monkeypatch):
    def broken():
        raise RuntimeError("Other error")

    monkeypatch.setattr(nd, "list_devices", broken)
    adapter = prophesee_camera(camera_of(station, driver="prophesee"), AdapterEnvironment(station))
    with pytest.raises(DeviceNotFound, match="cannot list USB devices: Other error"):
        adapter.acquire.open()


def test_the_wrong_family_is_not_taken(station, monkeypatch):
    listed = [SimpleNamespace(name=nd.Name.INIVATION_DAVIS346, serial="X1", error=None)]
    monkeypatch.setattr(nd, "list_devices", lambda: listed)
    adapter = prophesee_camera(camera_of(station, driver="prophesee"), AdapterEnvironment(station))
    with pytest.raises(DeviceNotFound, match="devices seen: inivation_davis346 serial X1"):
        adapter.acquire.open()
    found = _nd.find_device(nd, camera_of(station, driver="inivation"), ("inivation_davis346",))
    assert found.serial == "X1"


def test_missing_library_is_a_clear_error(station, monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_nd(name, *args, **kwargs):
        if name == "neuromorphic_drivers":
            raise ImportError(name)
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_nd)
    with pytest.raises(DeviceNotFound, match=r"fieldrig\[cameras\]"):
        _nd.import_nd(camera_of(station, driver="prophesee"))


def test_the_deployment_example_maps_onto_the_evk4(station):
    from pathlib import Path

    from fieldrig.live.adapters import settings_of, sync_mode_of
    from fieldrig.station import load_station

    example = load_station(Path(__file__).resolve().parents[1] / "deploy" / "station.example.toml")
    assert {c.driver for c in example.camera} == {"prophesee"}
    for camera in example.camera:
        config = prophesee_configuration(nd, camera, settings_of(camera), sync_mode_of(camera))
        assert config.rate_limiter.maximum_events_per_period == 20_000
        assert config.biases.diff_on == 20
