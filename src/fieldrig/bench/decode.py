"""``fieldrig bench`` section "decode": .raw decoding to the CD dtype against the peer libraries.

Files are generated once per run in a temporary directory: an EVK4-like clustered
EVT3 file (runs of events on one row at one time, so mostly vector words, under one
byte per event), a random-x/y EVT3 file, and EVT2 files of the same events. Every
decoder reads the same file from the page cache into memory.
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from fieldrig.bench import BenchResult, best_of
from fieldrig.events import EVENT_DTYPE
from fieldrig.formats import format_header, iter_raw, read_raw, write_evt3

NAME = "decode"
EVT3_CLUSTERED_TARGET = 150.0  # M events/s on one core (the target)
WIDTH, HEIGHT = 1280, 720


def clustered_events(n: int, seed: int = 0) -> np.ndarray:
    """Front-like data: bursts of 40 events over ~96 pixels of one row at one timestamp."""
    rng = np.random.default_rng(seed)
    per_burst, span = 40, 96
    bursts = n // per_burst + 1
    t = np.cumsum(rng.integers(0, 2, bursts))
    y = rng.integers(0, HEIGHT, bursts)
    start = rng.integers(0, (WIDTH - 2 * span) // 32, bursts) * 32
    offsets = np.sort(rng.random((bursts, span)).argsort(axis=1)[:, :per_burst], axis=1)
    events = np.empty(bursts * per_burst, EVENT_DTYPE)
    events["t"] = np.repeat(t, per_burst)
    events["y"] = np.repeat(y, per_burst)
    events["p"] = np.repeat(rng.integers(0, 2, bursts), per_burst)
    events["x"] = (start[:, None] + offsets).ravel()
    return events[:n]


def random_events(n: int, seed: int = 1, events_per_us: int = 10) -> np.ndarray:
    rng = np.random.default_rng(seed)
    events = np.empty(n, EVENT_DTYPE)
    events["t"] = np.sort(rng.integers(0, n // events_per_us, n))
    events["x"] = rng.integers(0, WIDTH, n)
    events["y"] = rng.integers(0, HEIGHT, n)
    events["p"] = rng.integers(0, 2, n)
    return events


def write_evt2(path: Path, events: np.ndarray) -> None:
    """EVT2 words for time-sorted events: a TIME_HIGH whenever t >> 6 changes, one CD word each."""
    time_high = events["t"] >> 6
    starts = np.flatnonzero(np.r_[True, time_high[1:] != time_high[:-1]])
    cd = ((events["p"].astype(np.uint32) << 28) | ((events["t"] & 0x3F).astype(np.uint32) << 22)
          | (events["x"].astype(np.uint32) << 11) | events["y"].astype(np.uint32))
    words = np.empty(len(events) + len(starts), "<u4")
    high_positions = starts + np.arange(len(starts))
    is_high = np.zeros(len(words), bool)
    is_high[high_positions] = True
    words[is_high] = 0x8000_0000 | (time_high[starts] & 0xFFF_FFFF).astype(np.uint32)
    words[~is_high] = cd
    with open(path, "wb") as f:
        f.write(format_header("EVT2", WIDTH, HEIGHT))
        f.write(words.tobytes())


def _peers(encoding: str) -> dict[str, Callable[[str], int]]:
    """Peer decoders installed here, each returning the number of CD events decoded."""
    peers: dict[str, Callable[[str], int]] = {}
    if encoding == "evt3":
        try:
            import evt3
            peers["evt3"] = lambda path: len(evt3.decode_file(path).x)
        except ImportError:
            pass
    try:
        import faery
        peers["faery"] = lambda path: len(faery.events_stream_from_file(path).to_array())
    except ImportError:
        pass
    try:
        import expelliarmus
        peers["expelliarmus"] = lambda path: len(expelliarmus.Wizard(encoding=encoding).read(path))
    except ImportError:
        pass
    return peers


def _same_as_evt3(path: str, events: np.ndarray) -> bool:
    import evt3

    theirs = evt3.decode_file(path)
    return (len(theirs.x) == len(events) and np.array_equal(theirs.x, events["x"])
            and np.array_equal(theirs.y, events["y"])
            and np.array_equal(theirs.polarity, events["p"])
            and np.array_equal(theirs.timestamp.astype(np.int64), events["t"]))


def _section(label: str, path: Path, encoding: str, repeat: int,
             target: float | None) -> list[BenchResult]:
    decoded = read_raw(path).events
    n = len(decoded)
    bytes_per_event = path.stat().st_size / n
    rates = {}
    for peer, decode in _peers(encoding).items():
        rates[peer] = n / best_of(lambda decode=decode: decode(str(path)), repeat) / 1e6
    ours = n / best_of(lambda: read_raw(path), repeat) / 1e6
    streamed = n / best_of(lambda: sum(len(e) for e, _ in iter_raw(path)), repeat) / 1e6
    fastest = max(rates, key=rates.get) if rates else None
    note = f"{n / 1e6:.1f} M events, {bytes_per_event:.2f} B/event"
    if encoding == "evt3" and "evt3" in rates:
        note += ", identical to evt3" if _same_as_evt3(str(path), decoded) else ", DIFFERS from evt3"
    results = [BenchResult(NAME, f"{label} fieldrig", ours, baseline=f"{label} {fastest}" if fastest else None,
                           target=target, note=note),
               BenchResult(NAME, f"{label} fieldrig iter_raw 4 MiB", streamed,
                           baseline=f"{label} fieldrig")]
    for peer, rate in rates.items():
        peer_note = "wrong EVT3 timestamps (its issues 19, 20)" if (
            peer == "expelliarmus" and encoding == "evt3") else ""
        results.append(BenchResult(NAME, f"{label} {peer}", rate, note=peer_note))
    return results


def run(quick: bool) -> list[BenchResult]:
    n = 2_000_000 if quick else 20_000_000
    repeat = 3 if quick else 5
    results = []
    with tempfile.TemporaryDirectory(prefix="fieldrig-bench-decode-") as tmp:
        for kind, make in (("clustered", clustered_events), ("random", random_events)):
            events = make(n)
            evt3_path, evt2_path = Path(tmp, f"{kind}.evt3.raw"), Path(tmp, f"{kind}.evt2.raw")
            write_evt3(evt3_path, events, width=WIDTH, height=HEIGHT)
            write_evt2(evt2_path, events)
            del events
            target = EVT3_CLUSTERED_TARGET if kind == "clustered" else None
            results += _section(f"EVT3 {kind}", evt3_path, "evt3", repeat, target)
            results += _section(f"EVT2 {kind}", evt2_path, "evt2", repeat, None)
    return results
