"""fieldrig convert / export / info on the real sample recordings."""

from __future__ import annotations

import json

import numpy as np
import pytest

from fieldrig.cli import main
from fieldrig.formats import read_raw
from fieldrig.recording import ShotReader
from fieldrig.recording.convert import EPOCH_KEY

from .conftest import DEFAULT_STATION, shared_sample

SAMPLES = {"evt3_sample.raw": (1280, 720), "evt2_sample.raw": (640, 480)}


@pytest.fixture(scope="session")
def converted(tmp_path_factory):
    """Each sample converted once without a station: {name: (raw path, shot path)}."""
    out = {}
    for name in SAMPLES:
        raw = shared_sample(name)
        shot = tmp_path_factory.mktemp("cli") / f"{raw.stem}.h5"
        assert main(["convert", str(raw), str(shot), "--no-progress"]) == 0
        out[name] = (raw, shot)
    return out


@pytest.mark.parametrize("name", SAMPLES)
def test_convert_keeps_every_event(converted, name):
    raw, shot = converted[name]
    decoded = read_raw(raw)
    with ShotReader(shot) as reader:
        assert reader.cameras == ["camera"]
        camera = reader.station.cameras["camera"]
        assert (camera.width, camera.height) == SAMPLES[name]
        assert reader.shot_id == raw.stem
        np.testing.assert_array_equal(reader.events("camera"), decoded.events)
        assert reader.counters("camera")["written"] == len(decoded.events)


@pytest.mark.parametrize("name", SAMPLES)
def test_export_then_decode_gives_the_shot_back(converted, name, tmp_path, capsys):
    _, shot = converted[name]
    out = tmp_path / "export.raw"
    assert main(["export", str(shot), "--camera", "camera", str(out), "--no-progress"]) == 0
    decoded = read_raw(out)
    epoch = int(decoded.header.entries[EPOCH_KEY])
    assert f"relative to {epoch} us" in capsys.readouterr().out
    with ShotReader(shot) as reader:
        events = reader.events("camera")
    assert epoch == events["t"][0] // 1000 * 1000
    decoded.events["t"] += epoch
    np.testing.assert_array_equal(decoded.events, events)


def test_info_human_and_json(converted, capsys):
    raw, shot = converted["evt2_sample.raw"]
    assert main(["info", str(shot)]) == 0
    text = capsys.readouterr().out
    assert f"shot {raw.stem}" in text
    assert "539,481" in text and "complete" in text and "dropped 0" in text
    assert main(["info", str(shot), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["cameras"]["camera"]["events"] == 539_481
    assert info["cameras"]["camera"]["span_us"] == 50_000


def test_convert_with_a_station_camera(tmp_path, capsys):
    raw = shared_sample("evt3_sample.raw")
    shot = tmp_path / "middle.h5"
    assert main(["convert", str(raw), str(shot), "--station", str(DEFAULT_STATION),
                 "--camera", "left", "--shot-id", "42", "--no-progress"]) == 0
    with ShotReader(shot) as reader:
        assert reader.cameras == ["left"]
        assert reader.station.master.name == "left"
        assert reader.station.cameras["left"].focal_px == 856.54
        assert reader.shot_id == "42"
    capsys.readouterr()
    # The station has three cameras: which one must be said.
    assert main(["convert", str(raw), str(tmp_path / "x.h5"), "--station",
                 str(DEFAULT_STATION), "--no-progress"]) == 1
    assert "name the one this recording comes from with --camera" in capsys.readouterr().err


def test_convert_rejects_a_geometry_mismatch(tmp_path, capsys):
    raw = shared_sample("evt2_sample.raw")
    assert main(["convert", str(raw), str(tmp_path / "x.h5"), "--station", str(DEFAULT_STATION),
                 "--camera", "middle", "--no-progress"]) == 1
    assert "header says 640x480, camera 'middle' of the station is 1280x720" in \
        capsys.readouterr().err


def test_info_and_export_errors_name_the_problem(converted, tmp_path, capsys):
    raw, shot = converted["evt3_sample.raw"]
    assert main(["info", str(raw)]) == 1
    assert "not an HDF5 file" in capsys.readouterr().err
    assert main(["export", str(shot), "--camera", "nope", str(tmp_path / "x.raw"),
                 "--no-progress"]) == 1
    assert "no camera 'nope'" in capsys.readouterr().err
