"""A shot file seen from outside its writer: SWMR reads while writing, kill -9, a full disk.

Each test runs the writer in a subprocess, as the daemon would, and reads the file
with plain h5py from this one.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap

import h5py
import hdf5plugin  # noqa: F401
import numpy as np

from fieldrig.bench.record import synthetic_events
from fieldrig.recording import ShotReader

from .conftest import DEFAULT_STATION

PACKET = 50_000
EVENTS = synthetic_events(400_000, "front", seed=5)

_WRITER_PRELUDE = """
import os, resource, signal, sys, time
from fieldrig.bench.record import synthetic_events
from fieldrig.recording import RecordingError, ShotWriter
from fieldrig.station import load_station
path, station_path = sys.argv[1:3]
events = synthetic_events(400_000, "front", seed=5)
PACKET = 50_000
writer = ShotWriter(path, load_station(station_path), "swmr", chunk_events=8192)
"""


def _writer(script: str, path) -> subprocess.Popen:
    code = _WRITER_PRELUDE + textwrap.dedent(script)
    return subprocess.Popen([sys.executable, "-c", code, str(path), str(DEFAULT_STATION)],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)


def _next_flush(writer: subprocess.Popen) -> int:
    """Let the writer go on to its next flush; the number of events flushed by then."""
    writer.stdin.write("\n")
    writer.stdin.flush()
    return int(writer.stdout.readline())


def test_plain_h5py_reads_while_writing_and_after_kill_9(tmp_path):
    path = tmp_path / "shot.h5"
    writer = _writer("""
        for k in range(4):
            writer.append("middle", events[k * PACKET:(k + 1) * PACKET])
            writer.flush()
            print((k + 1) * PACKET, flush=True)
            sys.stdin.readline()
        writer.append("middle", events[4 * PACKET:])  # never flushed
        print("unflushed", flush=True)
        time.sleep(60)
    """, path)
    try:
        flushed = int(writer.stdout.readline())
        # One open file per process: HDF5 shares a second open of it, and reads through
        # the second handle then see stale chunks. So plain h5py first, ShotReader after.
        with h5py.File(path, "r", swmr=True) as f:
            dataset = f["cameras/middle/events"]
            for _ in range(2):
                dataset.refresh()
                np.testing.assert_array_equal(dataset[()], EVENTS[:flushed])
                flushed = _next_flush(writer)
        with ShotReader(path) as reader:
            for _ in range(2):
                reader.refresh()
                assert reader.counters("middle")["written"] == flushed
                t1 = int(EVENTS["t"][flushed - 1])
                np.testing.assert_array_equal(reader.events("middle", None, t1),
                                              EVENTS[:flushed][EVENTS["t"][:flushed] < t1])
                if flushed < 4 * PACKET:
                    flushed = _next_flush(writer)
        writer.stdin.write("\n")
        writer.stdin.flush()
        assert writer.stdout.readline().strip() == "unflushed"
        writer.send_signal(signal.SIGKILL)
        writer.wait(timeout=30)
    finally:
        writer.kill()
        writer.wait()
    # The killed writer's file: plain h5py (swmr=True) opens it with all that was flushed.
    with h5py.File(path, "r", swmr=True) as f:
        events = f["cameras/middle/events"][()]
    assert len(events) >= flushed == 4 * PACKET
    np.testing.assert_array_equal(events[:flushed], EVENTS[:flushed])
    with ShotReader(path) as reader:
        assert not reader.complete
        assert reader.counters("middle")["written"] >= flushed
        t0 = int(EVENTS["t"][1000])
        np.testing.assert_array_equal(reader.events("middle", None, t0),
                                      EVENTS[EVENTS["t"] < t0])


def test_full_disk_gives_recording_error_and_keeps_what_was_flushed(tmp_path):
    """A real I/O error from the kernel: the file size limit (EFBIG) stands in for ENOSPC."""
    path = tmp_path / "full.h5"
    writer = _writer("""
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # get EFBIG instead of being killed
        writer.append("middle", events[:PACKET])
        writer.flush()
        flushed = PACKET
        limit = os.path.getsize(path) + 150_000
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
        try:
            for k in range(1, 8):
                writer.append("middle", events[k * PACKET:(k + 1) * PACKET])
                writer.flush()
                flushed = (k + 1) * PACKET
        except RecordingError as error:
            print("ERROR", error, flush=True)
        try:
            writer.close()
        except RecordingError as error:
            print("CLOSE", error, flush=True)
        print("FLUSHED", flushed, flush=True)
    """, path)
    out, _ = writer.communicate(timeout=120)
    assert writer.returncode == 0, out
    lines = dict(line.split(" ", 1) for line in out.splitlines())
    assert str(path) in lines["ERROR"] and "camera 'middle'" in lines["ERROR"]
    assert "File too large" in lines["ERROR"]
    flushed = int(lines["FLUSHED"])
    assert PACKET <= flushed < len(EVENTS)
    with h5py.File(path, "r", swmr=True) as f:
        events = f["cameras/middle/events"][()]
    assert len(events) >= flushed
    # A failed write shrinks the dataset back: no rows of fill values at the end.
    np.testing.assert_array_equal(events, EVENTS[:len(events)])
