"""Damaged shot files never hang and never lie: truncated, corrupted chunks, bad metadata.

Every command runs in a subprocess with a timeout. The timeout is a hang detector (a
truncated file once kept ``fieldrig info`` busy for minutes), not a speed assertion:
it is generous while the answer comes in about a second.
"""

from __future__ import annotations

import struct
import subprocess
import sys

import h5py
import hdf5plugin  # noqa: F401
import numpy as np
import pytest

from fieldrig.bench.record import synthetic_events
from fieldrig.events import TRIGGER_DTYPE
from fieldrig.recording import RecordingError, ShotReader, ShotWriter
from fieldrig.recording.superblock import lookup3, read_superblock

HANG_S = 20.0
T_START = 1_000_000
CHUNK = 8192
FRACTIONS = [0.01, 0.10, 0.50, 0.90, 0.999]


def _command(name: str, path, tmp_path) -> list[str]:
    return {
        "info": ["info", str(path)],
        "verify": ["info", "--verify", "--no-progress", str(path)],
        "sync-check": ["sync-check", str(path)],
        # A window over the damaged chunk (by default it ends before the fire time).
        "sync-check-window": ["sync-check", str(path), "--t0-us", str(T_START + 2000),
                              "--window-ms", "2"],
        "analyze": ["analyze", str(path)],
        "export": ["export", str(path), str(tmp_path / "out.raw"), "--camera", "left",
                   "--no-progress"],
    }[name]


def _run(args: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "fieldrig", *args], capture_output=True,
                          text=True, timeout=HANG_S)


def _one_error_line(done: subprocess.CompletedProcess) -> str:
    assert done.returncode == 1, (done.stdout, done.stderr)
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    return lines[0]


@pytest.fixture(scope="module")
def events() -> np.ndarray:
    return synthetic_events(120_000, "front", seed=11, t_start=T_START)


@pytest.fixture(scope="module")
def shot(tmp_path_factory, station, events):
    """A closed three-camera shot with trigger edges, written in several flushes."""
    path = tmp_path_factory.mktemp("damage") / "shot.h5"
    edges = np.zeros(60, TRIGGER_DTYPE)
    edges["t"] = T_START + 1000 * np.arange(60)
    with ShotWriter(path, station, "damage", chunk_events=CHUNK) as writer:
        writer.set_fire_time(int(events["t"][60_000]))
        for k in range(4):
            part = events[k * 30_000:(k + 1) * 30_000]
            for camera in ("left", "middle", "right"):
                writer.append(camera, part, edges[k * 15:(k + 1) * 15])
            writer.flush()
    return path


def _chunk_span(path, camera: str, dataset: str, k: int) -> tuple[int, int]:
    with h5py.File(path, "r") as f:
        info = f[f"cameras/{camera}/{dataset}"].id.get_chunk_info(k)
        return info.byte_offset, info.size


def _set_write_flags(data: bytearray) -> None:
    """Mark the file as an SWMR writer left it when killed (flags 5, checksum redone)."""
    data[11] = 0x05
    struct.pack_into("<I", data, 44, lookup3(bytes(data[:44])))


@pytest.mark.parametrize("command", ["info", "sync-check", "analyze", "export"])
@pytest.mark.parametrize("fraction", FRACTIONS)
def test_truncated_file_is_one_line_naming_the_file_and_what_is_missing(shot, tmp_path,
                                                                       command, fraction):
    data = shot.read_bytes()
    path = tmp_path / "truncated.h5"
    path.write_bytes(data[:int(len(data) * fraction)])
    line = _one_error_line(_run(_command(command, path, tmp_path)))
    assert str(path) in line and "truncated" in line
    missing = len(data) - int(len(data) * fraction)
    assert f"the last {missing:,} bytes" in line
    assert not (tmp_path / "out.raw").exists()


@pytest.mark.parametrize("command", ["verify", "analyze", "export", "sync-check-window"])
def test_damaged_chunk_is_one_line_naming_camera_and_time_range(shot, tmp_path, events,
                                                                command):
    k = 7  # events 57,344-65,535 of camera 'left'
    offset, size = _chunk_span(shot, "left", "events", k)
    data = bytearray(shot.read_bytes())
    data[offset + size // 2:offset + size // 2 + 512] = np.random.default_rng(3).integers(
        0, 256, 512, dtype=np.uint8).tobytes()
    path = tmp_path / "damaged.h5"
    path.write_bytes(data)
    done = _run(_command(command, path, tmp_path))
    if command == "verify":  # the summary, then one line per damaged part
        assert done.returncode == 1, done.stderr
        lines = [line for line in done.stdout.splitlines() if "are damaged" in line]
        assert len(lines) == 1, done.stdout
        line = lines[0]
    else:
        line = _one_error_line(done)
    first, last = k * CHUNK, (k + 1) * CHUNK - 1
    assert f"camera 'left': events {first:,}-{last:,} are damaged" in line
    lo, hi = (int(v.replace(",", "")) for v in
              line.split("master time ")[1].removesuffix(" us").split(" to "))
    chunk_t = events["t"][first:last + 1]
    assert lo <= chunk_t.min() and chunk_t.max() < hi and hi - lo <= 4000
    assert not (tmp_path / "out.raw").exists() and not (tmp_path / "out.raw.partial").exists()


def test_a_damaged_chunk_is_an_error_in_process_never_other_events(shot, tmp_path, events):
    offset, _ = _chunk_span(shot, "middle", "events", 3)
    data = bytearray(shot.read_bytes())
    data[offset + 100] ^= 0x01  # one bit: decompression may well succeed, the checksum not
    path = tmp_path / "bit.h5"
    path.write_bytes(data)
    with ShotReader(path) as reader:
        before = T_START + 1000  # the first index step: chunks 0-2 hold it
        assert np.searchsorted(events["t"], before) < 3 * CHUNK
        np.testing.assert_array_equal(reader.events("middle", None, before),
                                      events[events["t"] < before])
        with pytest.raises(RecordingError, match=r"camera 'middle': events 24,576-32,767 are "
                                                 r"damaged"):
            reader.events("middle")
        np.testing.assert_array_equal(reader.events("left"), events)  # others intact


def test_export_of_an_intact_camera_still_works(shot, tmp_path):
    offset, _ = _chunk_span(shot, "middle", "events", 2)
    data = bytearray(shot.read_bytes())
    data[offset + 20:offset + 60] = bytes(40)
    path = tmp_path / "middle-damaged.h5"
    path.write_bytes(data)
    done = _run(_command("export", path, tmp_path))
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "out.raw").stat().st_size > 0


@pytest.mark.parametrize("dataset, what", [("index", "time index"),
                                           ("triggers", "trigger edges")])
def test_verify_names_damaged_index_and_trigger_chunks(shot, tmp_path, dataset, what):
    offset, _ = _chunk_span(shot, "right", dataset, 0)
    data = bytearray(shot.read_bytes())
    data[offset + 8] ^= 0xFF
    path = tmp_path / f"{dataset}.h5"
    path.write_bytes(data)
    done = _run(_command("verify", path, tmp_path))
    assert done.returncode == 1
    assert f"camera 'right': {what} damaged" in done.stdout


def test_verify_passes_an_intact_file(shot, tmp_path):
    done = _run(_command("verify", shot, tmp_path))
    assert done.returncode == 0, done.stdout + done.stderr
    assert "every chunk" in done.stdout and "checksums checked" in done.stdout


@pytest.mark.parametrize("crashed", [False, True], ids=["closed", "writer-killed"])
@pytest.mark.parametrize("command", ["info", "analyze"])
def test_damaged_metadata_is_one_line_and_never_hangs(shot, tmp_path, crashed, command):
    """The root object header zeroed: a closed file fails at once; a file left by a killed
    writer is opened with SWMR, whose retries on a bad checksum once ran past 60 s."""
    data = bytearray(shot.read_bytes())
    root = read_superblock(shot)
    assert root.version == 3
    start = struct.unpack_from("<Q", data, 36)[0]  # root object header address
    data[start + 16:start + 200] = bytes(184)
    if crashed:
        _set_write_flags(data)
    path = tmp_path / "metadata.h5"
    path.write_bytes(data)
    line = _one_error_line(_run(_command(command, path, tmp_path)))
    assert str(path) in line and "damaged" in line


@pytest.mark.parametrize("command", ["info", "verify", "sync-check", "analyze", "export"])
def test_a_camera_s_damaged_dataset_header_names_the_camera(shot, tmp_path, command):
    with h5py.File(shot, "r") as f:
        address = h5py.h5o.get_info(f["cameras/left/events"].id).addr
    data = bytearray(shot.read_bytes())
    data[address + 8:address + 40] = bytes(32)
    path = tmp_path / "header.h5"
    path.write_bytes(data)
    line = _one_error_line(_run(_command(command, path, tmp_path)))
    assert str(path) in line and "camera 'left'" in line and "damaged" in line
