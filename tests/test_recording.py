"""ShotWriter / ShotReader: round trip, time index, windowed reads, errors, faults."""

from __future__ import annotations

import errno
import json

import h5py
import hdf5plugin  # noqa: F401
import numpy as np
import pytest

from fieldrig.bench.record import synthetic_events
from fieldrig.clock import ClockModel
from fieldrig.events import EVENT_DTYPE, TRIGGER_DTYPE
from fieldrig.recording import (
    FORMAT_NAME,
    FORMAT_VERSION,
    RecordingError,
    ShotReader,
    ShotWriter,
    _bshuf,
    _kernels,
    read_tree,
    write_tree,
)

T_START = 1_700_000_000  # master times far from zero, as a camera clock since boot gives


def _triggers(times: np.ndarray) -> np.ndarray:
    edges = np.zeros(len(times), TRIGGER_DTYPE)
    edges["t"] = times
    edges["p"] = np.arange(len(times)) % 2 == 0
    return edges


def _append_in_packets(writer: ShotWriter, camera: str, events: np.ndarray,
                       rng: np.random.Generator, flush_every: int = 0) -> None:
    """Appends of random sizes (0 to 3 chunks), with a flush every few appends."""
    start = 0
    count = 0
    while start < len(events):
        size = int(rng.integers(0, 200_000))
        writer.append(camera, events[start:start + size])
        start += size
        count += 1
        if flush_every and count % flush_every == 0:
            writer.flush()


TRUTH = {
    "fire_time_us": T_START + 5000,
    "charge_kg": 0.6,
    "kind": "simulated",
    "ok": True,
    "radius": {"t_us": np.arange(10, dtype=np.int64), "r_m": np.linspace(1, 2, 10)},
    "per_camera": {"left": {"offset_us": 12.5, "drift_ppm": -3.0}},
    "angles_deg": [0.0, 45.0, 90.0],
    "missing": None,
}


@pytest.fixture(scope="session")
def front_events() -> np.ndarray:
    return synthetic_events(600_000, "front", seed=3, t_start=T_START)


@pytest.fixture(scope="session")
def shot(tmp_path_factory, station, front_events):
    """A three-camera shot written in packets of random sizes with flushes between."""
    path = tmp_path_factory.mktemp("shot") / "shot_0001.h5"
    rng = np.random.default_rng(7)
    left = synthetic_events(150_000, "random", seed=4, t_start=T_START + 123)
    edges = _triggers(T_START + 1000 * np.arange(30))
    clock = ClockModel(offset_us=12.5, drift_ppm=-3.0, reference_us=1e6, method="pulse",
                       residual_rms_us=0.8, edges_used=30)
    with ShotWriter(path, station, "0001", label="dry run", truth=TRUTH,
                    chunk_events=16384) as writer:
        _append_in_packets(writer, "middle", front_events, rng, flush_every=3)
        writer.append("left", left[:1000], edges[:10])
        writer.append("left", left[1000:], edges[10:])
        writer.set_clock("left", clock)
        writer.set_fire_time(T_START + 5000)
        writer.count_dropped("left", 42)
        writer.count_dropped("left", 8)
    return {"path": path, "middle": front_events, "left": left, "edges": edges, "clock": clock}


# -- kernels against plain NumPy ----------------------------------------------------------
def test_first_out_of_order_matches_numpy():
    rng = np.random.default_rng(0)
    for _ in range(200):
        t = np.cumsum(rng.integers(-1, 5, int(rng.integers(0, 50))))
        previous = int(rng.integers(-3, 3))
        steps = np.diff(np.concatenate([[previous], t]))
        expected = int(np.flatnonzero(steps < 0)[0]) if (steps < 0).any() else -1
        assert _kernels.first_out_of_order(t, previous) == expected


def test_check_and_index_matches_numpy():
    """The fused kernel: the order check of first_out_of_order, and for sorted times
    the index offsets of searchsorted."""
    rng = np.random.default_rng(1)
    for _ in range(300):
        t = np.cumsum(rng.integers(-1 if rng.random() < 0.3 else 0, 40, int(rng.integers(1, 300))))
        previous = int(t[0]) - int(rng.integers(-2, 3))
        step = int(rng.integers(1, 400))
        first_bin = int(t[0]) // step * step
        rows = max(0, (int(t[-1]) - first_bin) // step + 1)
        out = np.empty(rows, np.int64)
        bad = _kernels.check_and_index(t, previous, 17, first_bin, step, out)
        assert bad == _kernels.first_out_of_order(t, previous)
        if bad < 0:
            bins = first_bin + step * np.arange(rows)
            np.testing.assert_array_equal(out, 17 + np.searchsorted(t, bins, "left"))


# -- round trip ------------------------------------------------------------------------
@pytest.mark.parametrize("fill", ["random", "zeros", "ones"])
def test_fletcher32_is_hdf5_s_checksum(tmp_path, fill):
    """The kernel gives the 4 bytes HDF5's Fletcher32 filter appends, odd sizes, the
    360-word fold boundary and sums that fold to 0xffff included."""
    rng = np.random.default_rng(0)
    with h5py.File(tmp_path / "f.h5", "w") as f:
        for n in (1, 2, 3, 719, 720, 721, 1441, 100_001):
            data = {"random": rng.integers(0, 256, n), "zeros": np.zeros(n),
                    "ones": np.full(n, 255)}[fill].astype(np.uint8)
            dataset = f.create_dataset(f"d{n}", data=data, chunks=(n,), fletcher32=True)
            stored = dataset.id.read_direct_chunk((0,))[1]
            assert int.from_bytes(stored[-4:], "little") == _kernels.fletcher32(data), n


def test_every_chunked_dataset_carries_checksums(shot):
    with h5py.File(shot["path"], "r") as f:
        for camera in f["cameras"].values():
            assert all(camera[name].fletcher32 for name in ("events", "triggers", "index"))
    with ShotReader(shot["path"]) as reader:
        assert reader.checksums and reader.info()["checksums"]
        assert reader.verify() == []


def test_round_trip_events_triggers_metadata(shot, station):
    with ShotReader(shot["path"]) as reader:
        assert reader.shot_id == "0001"
        assert reader.label == "dry run"
        assert reader.station == station
        assert reader.cameras == ["left", "middle", "right"]
        assert reader.complete
        assert reader.fire_time_us == T_START + 5000
        np.testing.assert_array_equal(reader.events("middle"), shot["middle"])
        np.testing.assert_array_equal(reader.events("left"), shot["left"])
        assert reader.events("right").dtype == EVENT_DTYPE
        assert len(reader.events("right")) == 0
        np.testing.assert_array_equal(reader.triggers("left"), shot["edges"])
        assert reader.clock("left") == shot["clock"]
        assert reader.clock("middle") == ClockModel()
        assert reader.counters("left") == {"received": 150_000, "written": 150_000,
                                           "dropped": 50}
        assert reader.counters("middle")["written"] == len(shot["middle"])


def test_plain_h5py_sees_the_documented_attributes(shot, station):
    with h5py.File(shot["path"], "r") as f:
        assert f.attrs["format"] == FORMAT_NAME
        assert f.attrs["format_version"] == FORMAT_VERSION
        assert f.attrs["shot_id"] == "0001"
        assert f.attrs["fire_time_us"] == T_START + 5000
        assert json.loads(f.attrs["station"]) == station.to_toml_dict()
        left = f["cameras/left"]
        assert ClockModel.model_validate_json(left.attrs["clock"]) == shot["clock"]
        assert json.loads(left.attrs["camera"])["name"] == "left"
        assert left["state"][0]["dropped"] == 50
        assert left["events"].dtype == EVENT_DTYPE
        assert left["triggers"].dtype == TRIGGER_DTYPE


def test_truth_round_trip(shot):
    with ShotReader(shot["path"]) as reader:
        truth = reader.truth
    assert truth.keys() == TRUTH.keys()
    for key in ("fire_time_us", "charge_kg", "kind", "ok", "per_camera", "angles_deg",
                "missing"):
        assert truth[key] == TRUTH[key]
    np.testing.assert_array_equal(truth["radius"]["t_us"], TRUTH["radius"]["t_us"])
    np.testing.assert_array_equal(truth["radius"]["r_m"], TRUTH["radius"]["r_m"])


def test_tree_rejects_keys_hdf5_cannot_name(tmp_path):
    with h5py.File(tmp_path / "t.h5", "w") as f:
        write_tree(f.create_group("ok"), {"a": {"b": 1}})
        assert read_tree(f["ok"]) == {"a": {"b": 1}}
        with pytest.raises(RecordingError, match="a/b"):
            write_tree(f.create_group("bad"), {"x": {"a/b": 1}})


def test_shot_without_truth_has_none(tmp_path, station):
    with ShotWriter(tmp_path / "s.h5", station, "2"):
        pass
    with ShotReader(tmp_path / "s.h5") as reader:
        assert reader.truth is None
        assert reader.fire_time_us is None
        assert reader.info()["truth"] is False


# -- time index and windowed reads --------------------------------------------------------
def test_index_agrees_with_searchsorted(shot):
    t = shot["middle"]["t"]
    with ShotReader(shot["path"]) as reader:
        index = reader.index("middle")
    step = 1000
    assert index["t"][0] == t[0] // step * step
    np.testing.assert_array_equal(np.diff(index["t"]), step)
    assert index["t"][-1] <= t[-1] < index["t"][-1] + step
    np.testing.assert_array_equal(index["offset"], np.searchsorted(t, index["t"], "left"))


def test_windowed_reads_equal_slicing_the_full_array(shot):
    rng = np.random.default_rng(11)
    t = shot["middle"]["t"]
    lo, hi = int(t[0]) - 3000, int(t[-1]) + 3000
    with ShotReader(shot["path"]) as reader:
        for _ in range(300):
            t0, t1 = sorted(int(v) for v in rng.integers(lo, hi, 2))
            if rng.random() < 0.1:
                t0 = None
            if rng.random() < 0.1:
                t1 = None
            keep = np.ones(len(t), bool)
            if t0 is not None:
                keep &= t >= t0
            if t1 is not None:
                keep &= t < t1
            np.testing.assert_array_equal(reader.events("middle", t0, t1),
                                          shot["middle"][keep])
            # The index alone brackets the window to within one step on each side.
            start, stop = reader.window_offsets("middle", t0, t1)
            exact_start = 0 if t0 is None else np.searchsorted(t, t0)
            exact_stop = len(t) if t1 is None else np.searchsorted(t, t1)
            if exact_stop > exact_start:
                assert start <= exact_start and stop >= exact_stop
                assert start >= (0 if t0 is None else np.searchsorted(t, t0 - 1000))
                assert stop <= (len(t) if t1 is None else np.searchsorted(t, t1 + 1000))


def test_iter_events_replays_everything_in_order(shot):
    with ShotReader(shot["path"]) as reader:
        pieces = list(reader.iter_events("middle", 100_000))
    assert max(len(p) for p in pieces) == 100_000
    np.testing.assert_array_equal(np.concatenate(pieces), shot["middle"])


def test_info_summarises_the_shot(shot):
    with ShotReader(shot["path"]) as reader:
        info = reader.info()
    middle = info["cameras"]["middle"]
    t = shot["middle"]["t"]
    assert info["shot_id"] == "0001" and info["complete"] and info["truth"]
    assert middle["events"] == len(t)
    assert middle["span_us"] == t[-1] - t[0]
    assert middle["rate_mev_s"] == pytest.approx(len(t) / (t[-1] - t[0]))
    assert info["cameras"]["left"]["counters"]["dropped"] == 50
    assert info["cameras"]["left"]["clock"]["offset_us"] == 12.5
    assert info["file_bytes"] == shot["path"].stat().st_size


# -- errors ----------------------------------------------------------------------------
def test_out_of_order_append_names_camera_and_times(tmp_path, station):
    events = synthetic_events(1000, "random", seed=1, t_start=T_START)
    with ShotWriter(tmp_path / "s.h5", station, "3") as writer:
        writer.append("left", events[:500])
        with pytest.raises(RecordingError, match=rf"'left'.*t={events['t'][0]} us after "
                                                 rf"t={events['t'][499]} us"):
            writer.append("left", events[:10])
        shuffled = events[500:].copy()
        shuffled["t"][100] = shuffled["t"][99] - 1
        with pytest.raises(RecordingError, match=r"event 100 of this append"):
            writer.append("left", shuffled)
        writer.append("left", events[500:])  # the rejected appends left nothing behind
        with pytest.raises(RecordingError, match="trigger edges out of time order"):
            writer.append("left", events[:0], _triggers(np.array([5, 3])))
    with ShotReader(tmp_path / "s.h5") as reader:
        np.testing.assert_array_equal(reader.events("left"), events)


def test_unknown_camera(tmp_path, station, shot):
    with ShotWriter(tmp_path / "s.h5", station, "4") as writer, \
            pytest.raises(RecordingError, match=r"unknown camera 'nope'.*left, middle, right"):
        writer.append("nope", synthetic_events(10, "random"))
    with ShotReader(shot["path"]) as reader, \
            pytest.raises(RecordingError, match=r"shot_0001.h5: no camera 'nope'"):
        reader.events("nope")


def test_unknown_compression(tmp_path, station):
    with pytest.raises(RecordingError, match="unknown compression 'lzma'"):
        ShotWriter(tmp_path / "s.h5", station, "5", compression="lzma")


def test_not_a_shot(tmp_path):
    text = tmp_path / "notes.txt"
    text.write_text("hello")
    with pytest.raises(RecordingError, match=r"notes.txt: not an HDF5 file"):
        ShotReader(text)
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f["data"] = np.arange(3)
    with pytest.raises(RecordingError, match=r"other.h5: not a fieldrig shot: root attribute "
                                             r"'format' is missing"):
        ShotReader(other)
    with pytest.raises(RecordingError, match=r"absent.h5: no such file"):
        ShotReader(tmp_path / "absent.h5")


def test_damaged_shot_names_what_is_missing(tmp_path, station):
    path = tmp_path / "s.h5"
    with ShotWriter(path, station, "6"):
        pass
    with h5py.File(path, "r+") as f:
        del f["cameras/left/index"]
    with pytest.raises(RecordingError, match=r"camera 'left': dataset 'index' is missing"):
        ShotReader(path)


@pytest.mark.parametrize("compression", ["bitshuffle-lz4", "lz4"])
def test_write_failure_gives_recording_error_and_keeps_flushed_data(tmp_path, station,
                                                                     monkeypatch, compression):
    """HDF5 writes fail from the second append on: the writer's own chunks (bitshuffle)
    and HDF5's filter path (lz4) both give the error and keep what was flushed."""
    path = tmp_path / "full.h5"
    events = synthetic_events(300_000, "random", seed=2, t_start=T_START)
    writer = ShotWriter(path, station, "7", chunk_events=8192, compression=compression)
    writer.append("middle", events[:100_000])
    writer.flush()

    def disk_full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(h5py.Dataset, "write_direct", disk_full)
    with pytest.raises(RecordingError, match=r"full.h5: camera 'middle': writing events "
                                             r"failed: .*No space left"):
        writer.append("middle", events[100_000:])
    with pytest.raises(RecordingError, match="stopped after an earlier failure"):
        writer.append("middle", events[:0])
    writer.close()
    monkeypatch.undo()
    with ShotReader(path) as reader:
        assert not reader.complete
        assert reader.counters("middle")["written"] == 100_000
        # At least what was flushed; chunks stored before the failing index write may follow.
        stored = reader.events("middle")
        assert len(stored) >= 100_000
        np.testing.assert_array_equal(stored, events[:len(stored)])


# -- the writer's own Bitshuffle chunks against HDF5's filter ------------------------------
def _write_with(path, station, events, sizes, flush_every, direct, monkeypatch):
    monkeypatch.setattr(_bshuf, "AVAILABLE", direct)
    with ShotWriter(path, station, "direct", chunk_events=8192) as writer:
        start = 0
        for k, size in enumerate(sizes):
            writer.append("middle", events[start:start + size])
            start += size
            if flush_every and k % flush_every == flush_every - 1:
                writer.flush()
    monkeypatch.undo()


def _chunks(path) -> list[bytes]:
    with h5py.File(path, "r") as f:
        events = f["cameras/middle/events"]
        chunk = events.chunks[0]
        return [events.id.read_direct_chunk((k * chunk,))[1]
                for k in range((len(events) + chunk - 1) // chunk)]


@pytest.mark.parametrize("flush_every", [0, 1, 3])
def test_direct_chunks_are_the_filter_s_chunks(tmp_path, station, monkeypatch, flush_every):
    """Compressed by the writer or by HDF5's filter 32008, the stored chunks are the same
    bytes: whole chunks, the partial last one, and partial chunks rewritten on a flush."""
    assert _bshuf.AVAILABLE
    events = synthetic_events(70_001, "front", seed=8, t_start=T_START)
    sizes = [1, 5000, 8191, 20_000, 3, 16_384, 20_422]
    assert sum(sizes) == len(events)
    _write_with(tmp_path / "direct.h5", station, events, sizes, flush_every, True, monkeypatch)
    _write_with(tmp_path / "filter.h5", station, events, sizes, flush_every, False, monkeypatch)
    direct, by_filter = _chunks(tmp_path / "direct.h5"), _chunks(tmp_path / "filter.h5")
    assert len(direct) == 9
    assert direct == by_filter
    with h5py.File(tmp_path / "direct.h5", "r") as f:  # plain h5py + hdf5plugin
        np.testing.assert_array_equal(f["cameras/middle/events"][()], events)


class _LazyPool:
    """A compression pool that runs a job only once its result is asked for: whatever the
    writer has not waited for when an append returns is still to run."""

    def __init__(self, caller_events: np.ndarray) -> None:
        self.caller_events = caller_events
        self.borrowed = 0
        """Jobs given a chunk of the caller's memory rather than a copy."""

    def submit(self, fn, chunk, *args):
        self.borrowed += np.shares_memory(chunk, self.caller_events)
        class Job:
            value = None

            def done(self) -> bool:
                return self.value is not None

            def result(self):
                if self.value is None:
                    self.value = fn(chunk, *args)
                return self.value

        return Job()


def test_whole_chunks_are_compressed_from_the_callers_memory_before_append_returns(
        tmp_path, station, monkeypatch):
    """An append's whole chunks are compressed where they lie (the recorder's shared ring),
    not copied first; the append returns only once they are, so the caller may reuse
    its memory at once (the ring gives it to a camera)."""
    events = synthetic_events(5 * 8192 + 3000, "random", seed=3, t_start=T_START)
    appended = events.copy()
    head = 3000  # fills the slot's first part: the whole chunks after it are borrowed
    pool = _LazyPool(events)
    monkeypatch.setattr(_bshuf, "pool", lambda: pool)
    with ShotWriter(tmp_path / "reuse.h5", station, "reuse", chunk_events=8192) as writer:
        writer.append("middle", events[:head].copy())
        writer.append("middle", events[head:])
        events[:] = np.zeros(1, EVENT_DTYPE)  # the caller's memory, reused
    assert pool.borrowed == 4  # 8192 - 3000 copied to fill the slot; four whole chunks; the rest copied
    with ShotReader(tmp_path / "reuse.h5") as reader:
        np.testing.assert_array_equal(reader.events("middle"), appended)


def test_direct_flush_makes_the_partial_chunk_visible_and_rewrites_it(tmp_path, station):
    """After each flush the file holds exactly what was appended, the partial last chunk
    included; appends after it fill that chunk and it is stored again."""
    path = tmp_path / "flush.h5"
    events = synthetic_events(30_000, "random", seed=9, t_start=T_START)
    with ShotWriter(path, station, "flush", chunk_events=8192) as writer:
        start = 0
        for end in (100, 8192, 8200, 20_000, 30_000):
            writer.append("middle", events[start:end])
            writer.flush()
            start = end
            with h5py.File(path, "r", swmr=True) as f:
                np.testing.assert_array_equal(f["cameras/middle/events"][()], events[:end])
                assert f["cameras/middle/state"][0]["written"] == end
    with ShotReader(path) as reader:
        np.testing.assert_array_equal(reader.events("middle"), events)


def test_direct_compression_failure_names_file_and_camera(tmp_path, station, monkeypatch):
    path = tmp_path / "bad.h5"
    events = synthetic_events(40_000, "random", seed=2, t_start=T_START)
    writer = ShotWriter(path, station, "8", chunk_events=8192)
    writer.append("middle", events[:10_000])
    writer.flush()

    def broken(chunk, out, checksum):
        raise RuntimeError("bitshuffle compression failed (code -1)")

    monkeypatch.setattr(_bshuf, "compress_chunk", broken)
    with pytest.raises(RecordingError, match=r"bad.h5: camera 'middle': .*failed: bitshuffle "
                                             r"compression failed"):
        writer.append("middle", events[10_000:])
        writer.flush()
    writer.close()
    monkeypatch.undo()
    with ShotReader(path) as reader:
        assert not reader.complete
        np.testing.assert_array_equal(reader.events("middle")[:10_000], events[:10_000])
