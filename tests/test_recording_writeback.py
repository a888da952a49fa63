"""Write-behind: flushed parts of a shot file go to disk and leave the page cache, the
newest part stays, and the data read back is what was written; errors the disk reports
fail the writer."""

from __future__ import annotations

import ctypes
import errno
import mmap
import os
from pathlib import Path

import numpy as np
import pytest

from fieldrig.bench.record import synthetic_events
from fieldrig.recording import RecordingError, ShotReader, ShotWriter, writeback
from fieldrig.recording.writeback import WriteBehind

T_START = 1_700_000_000
_LIBC = ctypes.CDLL(None, use_errno=True)
_LIBC.mmap.restype = ctypes.c_void_p
_LIBC.mmap.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int, ctypes.c_int, ctypes.c_int,
                       ctypes.c_long]
_LIBC.munmap.argtypes = [ctypes.c_void_p, ctypes.c_size_t]
_LIBC.mincore.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.POINTER(ctypes.c_ubyte)]


def _cached_bytes(path: Path) -> int:
    """Bytes of the file in the page cache now (mincore over a read-only mapping)."""
    size = path.stat().st_size
    pages = (size + mmap.PAGESIZE - 1) // mmap.PAGESIZE
    with path.open("rb") as f:
        address = _LIBC.mmap(None, size, mmap.PROT_READ, mmap.MAP_SHARED, f.fileno(), 0)
        assert address not in (None, ctypes.c_void_p(-1).value), os.strerror(ctypes.get_errno())
        try:
            resident = (ctypes.c_ubyte * pages)()
            assert _LIBC.mincore(address, size, resident) == 0, os.strerror(ctypes.get_errno())
        finally:
            _LIBC.munmap(address, size)
    return sum(page & 1 for page in resident) * mmap.PAGESIZE


def _file_system(path: Path) -> str:
    """The type of the file system holding ``path`` (its longest mount point)."""
    best, kind = "", ""
    for line in Path("/proc/mounts").read_text().splitlines():
        _, mount_point, fs_type = line.split()[:3]
        if str(path.resolve()).startswith(mount_point) and len(mount_point) > len(best):
            best, kind = mount_point, fs_type
    return kind


@pytest.fixture
def disk_dir(tmp_path: Path) -> Path:
    if writeback._SYNC_FILE_RANGE is None:
        pytest.skip("no sync_file_range here: write-behind is off")
    if _file_system(tmp_path) in ("tmpfs", "ramfs", "overlay", ""):
        pytest.skip(f"{tmp_path} is not on a disk file system: its pages cannot be let go")
    return tmp_path


def test_write_behind_keeps_only_the_newest_part_cached(disk_dir):
    step, keep = 4 << 20, 8 << 20
    data = np.random.default_rng(1).integers(0, 256, 12 * step, dtype=np.uint8).tobytes()
    plain, behind = disk_dir / "plain.bin", disk_dir / "behind.bin"
    with plain.open("wb") as f:
        f.write(data)
    with behind.open("wb") as f:
        write_behind = WriteBehind(f.fileno(), keep_cached_bytes=keep)
        for start in range(0, len(data), step):
            f.write(data[start:start + step])
            f.flush()
            write_behind.advance()
            assert write_behind.wait(timeout_s=60)
        assert write_behind.close() is None
        assert write_behind.enabled
        assert write_behind.dropped_through == len(data) - keep
    # Without it the whole file stays cached: the bound below is the write-behind's doing.
    assert _cached_bytes(plain) > len(data) // 2
    assert _cached_bytes(behind) <= keep + step
    assert behind.read_bytes() == data


def test_flushed_shot_file_leaves_the_cache_and_reads_back(disk_dir, station):
    path = disk_dir / "shot.h5"
    events = synthetic_events(2_000_000, "random", seed=5, t_start=T_START)
    with ShotWriter(path, station, "wb", chunk_events=8192, keep_cached_bytes=0) as writer:
        for start in range(0, len(events), 100_000):
            writer.append("middle", events[start:start + 100_000])
            writer.flush()
    # Cached still: what the close wrote, and what HDF5 rewrote before the end (metadata,
    # the index, the partial chunk).
    assert _cached_bytes(path) < path.stat().st_size // 4
    with ShotReader(path) as reader:
        np.testing.assert_array_equal(reader.events("middle"), events)
        window = reader.events("middle", T_START + 2_000, T_START + 3_000)
        np.testing.assert_array_equal(
            window, events[(events["t"] >= T_START + 2_000) & (events["t"] < T_START + 3_000)])


def test_disk_write_error_fails_the_writer_and_keeps_flushed_data(tmp_path, station,
                                                                 monkeypatch):
    path = tmp_path / "eio.h5"
    events = synthetic_events(100_000, "random", seed=6, t_start=T_START)
    writer = ShotWriter(path, station, "eio", chunk_events=8192)
    writer.append("middle", events[:50_000])
    writer.flush()

    def failed_write(self, start, stop, flags):
        raise OSError(errno.EIO, "writing to disk: Input/output error")

    monkeypatch.setattr(WriteBehind, "_sync", failed_write)
    monkeypatch.setattr(writer._write_behind, "enabled", True)
    writer.append("middle", events[50_000:])
    # The thread meets the error after this flush or the one before (it works behind the
    # writer): the next call of the writer's that looks says so.
    with pytest.raises(RecordingError, match=r"eio.h5: writing to disk failed: .*Input/output"):
        writer.flush()
        writer.close()
    writer.close()
    with ShotReader(path) as reader:
        assert not reader.complete
        np.testing.assert_array_equal(reader.events("middle"), events)


def test_a_disk_error_met_at_the_close_leaves_the_file_incomplete(tmp_path, station,
                                                                   monkeypatch):
    """The thread works behind the writer: on a loaded machine it meets the last flush's
    error only while the writer closes. The file must not say complete then."""
    import threading

    path = tmp_path / "late.h5"
    events = synthetic_events(50_000, "random", seed=7, t_start=T_START)
    writer = ShotWriter(path, station, "late", chunk_events=8192)
    closing = threading.Event()

    def write_failing_once_closing(self, start, stop, flags):
        closing.wait()  # held back until the close has begun
        raise OSError(errno.EIO, "writing to disk: Input/output error")

    close_write_behind = WriteBehind.close

    def close(self):
        closing.set()
        return close_write_behind(self)

    monkeypatch.setattr(WriteBehind, "_sync", write_failing_once_closing)
    monkeypatch.setattr(WriteBehind, "close", close)
    monkeypatch.setattr(writer._write_behind, "enabled", True)
    writer.append("middle", events)
    writer.flush()  # hands the thread the file's end; it waits in its write
    with pytest.raises(RecordingError, match=r"late.h5: writing to disk failed: .*Input/output"):
        writer.close()
    monkeypatch.undo()
    with ShotReader(path) as reader:
        assert not reader.complete
        np.testing.assert_array_equal(reader.events("middle"), events)


def test_unsupported_file_system_turns_write_behind_off(tmp_path, monkeypatch):
    calls = []

    def unsupported(fd, start, length, flags):
        calls.append(flags)
        ctypes.set_errno(errno.EINVAL)
        return -1

    monkeypatch.setattr(writeback, "_SYNC_FILE_RANGE", unsupported)
    with (tmp_path / "f.bin").open("wb") as f:
        f.write(b"x" * 10_000)
        f.flush()
        write_behind = WriteBehind(f.fileno(), keep_cached_bytes=0)
        write_behind.advance()
        assert write_behind.wait(timeout_s=60)
        write_behind.advance()
        assert write_behind.close() is None
    assert not write_behind.enabled
    assert len(calls) == 1
