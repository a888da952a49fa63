"""``fieldrig bench --only live``: the daemon's live path against the issue's targets.

- the simulated three-camera rig (default scene) paced in real time: how much of
  real time it keeps, recorder drops, live skips, arrival-to-estimate latency;
- the highest sustained rate through recorder (real SWMR file) and live extractor
  with zero recorder drops, from a synthetic source at fixed rates per camera;
- the arm round trip over HTTP while 10 clients read the live stream.

Numbers on a shared 2-core machine are depressed by whatever else runs.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from fieldrig.bench import BenchResult
from fieldrig.events import EVENT_DTYPE, Packet, empty_triggers
from fieldrig.live._kernels import local_to_master_inplace

NAME = "live"
PACKET_US = 1000


def _wait(predicate, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return False


# --- the simulated rig in real time ------------------------------------------------------
def _sim_realtime(quick: bool) -> list[BenchResult]:
    from fieldrig.commands.serve import compose_rig
    from fieldrig.live.process import settle
    from fieldrig.live.shot import ShotWindow
    from fieldrig.service.settings import ServiceSettings
    from fieldrig.sim import default_station_path
    from fieldrig.station import load_station

    station = load_station(default_station_path())
    with tempfile.TemporaryDirectory() as tmp:
        settings = ServiceSettings(station=default_station_path(), shots_dir=Path(tmp), speed=1.0)
        rig = compose_rig(station, settings)
        rig.start()
        settle()  # as the daemon does
        try:
            _wait(lambda: all(w.stats.clock_locked and w.stats.packets for w in rig.workers.values()), 60)
            session = rig.environment.shared["sim"]
            measure_s = 3.0 if quick else 8.0
            start_wall, start_t = time.monotonic(), {n: w.stats.last_t_master_us or 0
                                                      for n, w in rig.workers.items()}
            time.sleep(measure_s / 2)
            idle_wall = time.monotonic() - start_wall
            idle_kept = min(((w.stats.last_t_master_us or 0) - start_t[n]) / 1e6 / idle_wall
                            for n, w in rig.workers.items())
            shot_id = rig.arm(ShotWindow(label="bench", post_trigger_ms=60), "bench")
            time.sleep(0.1)
            worst_lag_us, sampling = [0], threading.Event()

            def sample_lag() -> None:  # how far the slowest camera trails the pace clock
                while not sampling.wait(0.005):
                    now = session.clock.now_us()
                    worst_lag_us[0] = max(worst_lag_us[0], *(now - (w.stats.last_t_master_us or now)
                                                             for w in rig.workers.values()))

            sampler = threading.Thread(target=sample_lag, daemon=True)
            sampler.start()
            rig.fire("bench")
            done = _wait(lambda: rig.shot_summary(shot_id) is not None, 300)
            sampling.set()
            sampler.join()
            time.sleep(max(0.0, measure_s - (time.monotonic() - start_wall)))
            wall = time.monotonic() - start_wall
            kept = min(((w.stats.last_t_master_us or 0) - start_t[n]) / 1e6 / wall
                       for n, w in rig.workers.items())
            lag_ms = max(session.clock.now_us() - (w.stats.last_t_master_us or 0)
                         for w in rig.workers.values()) / 1000
            summary = rig.shot_summary(shot_id) or {}
            live = summary.get("live") or {}
            recorder_drops = sum(c["recorder_dropped"] for c in summary.get("cameras", {}).values())
            compared = summary.get("live_vs_offline") or []
            shot_events = sum(c["events"] for c in summary.get("cameras", {}).values())
        finally:
            rig.stop()
    note = (f"shot of 80 ms held {shot_events / 1e6:.1f} M events; lag at end {lag_ms:.0f} ms"
            + ("" if done else "; shot did not finish"))
    p99 = live.get("latency_p99_s")
    return [
        # A paced source trails the clock by up to a packet, so real time reads 0.99-1.00.
        BenchResult(NAME, "sim 3-camera rig, idle: share of real time kept", idle_kept, "x real time",
                    target=0.99, note="before arming (background, hot pixels, LED)"),
        BenchResult(NAME, "sim 3-camera rig, with a shot: share of real time kept", kept,
                    "x real time", target=0.99, note=note),
        BenchResult(NAME, "sim rig shot: largest lag behind real time", worst_lag_us[0] / 1000, "ms",
                    lower_is_better=True,
                    note="slowest camera vs the pace clock, sampled every 5 ms from the fire "
                         "to the shot's summary (packets are 1 ms)"),
        BenchResult(NAME, "sim rig shot: recorder drops", float(recorder_drops), "events",
                    target=0.0, lower_is_better=True),
        BenchResult(NAME, "sim rig shot: live events skipped", float(live.get("skipped_events", 0)),
                    "events", lower_is_better=True,
                    note=f"of {shot_events / 1e6:.1f} M; read thinned (passed over) "
                         f"{live.get('thinned_events', 0) / 1e6:.1f} M, down to 1 in "
                         f"{live.get('keep_every_max', 1)}: the live extractor may skip and "
                         "thin; it says how much"),
        BenchResult(NAME, "sim rig shot: live vs offline velocity, largest difference",
                    _largest_difference(compared), "%", lower_is_better=True,
                    note="at " + ", ".join(
                        f"{row['distance_m']:g} m: " + ("none live" if row["difference_pct"] is None
                                                        else f"{row['difference_pct']:+.2f} %")
                        for row in compared) + " (skipping must not lose the live estimate)"),
        BenchResult(NAME, "sim rig shot: live latency p99", (p99 or float("nan")) * 1000, "ms",
                    target=50.0, lower_is_better=True,
                    note="per event: its camera read returned -> an estimate including it "
                         "is published (of it, waiting in the extractor's queue: p99 "
                         f"{(live.get('latency_queue_p99_s') or float('nan')) * 1000:.0f} ms); "
                         "events skipped (queue full) are counted above"),
    ]


def _radius_difference(live: dict, analysis: dict) -> tuple[float, float]:
    """|live - offline| radius (%) from 3 to 11 m, the live Psi at the offline curve's
    times, per sector both fitted: the largest over sectors, and the median sector's."""
    per_sector = []
    for camera, sectors in (live.get("psi") or {}).items():
        offline = {round(a["alpha_deg"], 6): a for a in analysis["cameras"][camera]["angles"]
                   if a["status"] == "ok"}
        for sector in sectors:
            angle = offline.get(round(sector["alpha_deg"], 6))
            if angle is None:
                continue
            t, r = np.asarray(angle["t_us"]), np.asarray(angle["r_m"])
            inside = (r >= 3.0) & (r <= 11.0) & (t >= sector["t_lo_us"]) & (t <= sector["t_hi_us"])
            if not inside.any():
                continue
            x = (t[inside] - sector["t_mid_us"]) / sector["t_scale_us"]
            live_r = np.polynomial.polynomial.polyval(x, sector["coefficients"])
            per_sector.append(float(np.max(np.abs(live_r / r[inside] - 1.0)) * 100))
    if not per_sector:
        return float("nan"), float("nan")
    return max(per_sector), float(np.median(per_sector))


def _live_vs_offline(quick: bool) -> list[BenchResult]:
    """The default simulated shot played in real time, several times: the live result
    against the offline one, and when the offline result reached the stream."""
    import json
    from datetime import datetime

    from fieldrig.commands.serve import compose_rig
    from fieldrig.live.process import settle
    from fieldrig.live.rig import ArmRefused
    from fieldrig.live.shot import ShotWindow, TransitionRefused
    from fieldrig.service.settings import ServiceSettings
    from fieldrig.sim import default_station_path
    from fieldrig.station import load_station

    runs = 2 if quick else 10
    station = load_station(default_station_path())
    velocity, radius, radius_median, latency, queue_wait, result_s, within = [], [], [], [], [], [], 0
    skipped, thinned, refusals = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        settings = ServiceSettings(station=default_station_path(), shots_dir=Path(tmp), speed=1.0)
        rig = compose_rig(station, settings)
        rig.start()
        settle()
        try:
            _wait(lambda: all(w.stats.clock_locked and w.stats.packets for w in rig.workers.values()), 60)
            for run in range(runs):
                _wait(lambda: rig.machine.state.value == "idle", 120)
                try:
                    shot_id = rig.arm(ShotWindow(label=f"bench{run}", post_trigger_ms=60), "bench")
                except ArmRefused as refused:  # a sync check that failed (a loaded machine)
                    refusals.append(str(refused))
                    continue
                time.sleep(0.1)
                try:
                    rig.fire("bench")
                except TransitionRefused as refused:  # the LED check while armed failed
                    refusals.append(str(refused))
                    rig.disarm("bench", "fire refused")
                    continue
                _wait(lambda shot=shot_id: (rig.latest_result or {}).get("shot_id") == shot
                      and not rig.latest_result.get("offline_pending")
                      and rig.shot_summary(shot) is not None, 300)
                summary = rig.shot_summary(shot_id) or {}
                live = summary.get("live") or {}
                rows = [r["difference_pct"] for r in summary.get("live_vs_offline") or []]
                if rows and all(v is not None and abs(v) <= 0.5 for v in rows):
                    within += 1
                velocity.append(max((abs(v) for v in rows if v is not None), default=float("nan"))
                                if rows and None not in rows else float("nan"))
                analysis = json.loads((Path(tmp) / f"{shot_id}.analysis.json").read_text())
                largest, typical = _radius_difference(live, analysis)
                radius.append(largest)
                radius_median.append(typical)
                skipped.append(live.get("skipped_events", 0) / 1e6)
                thinned.append(live.get("thinned_events", 0) / 1e6)
                latency.append((live.get("latency_p99_s") or float("nan")) * 1000)
                queue_wait.append((live.get("latency_queue_p99_s") or float("nan")) * 1000)
                closed = datetime.fromisoformat(summary["closed_at"])
                analysed = datetime.fromisoformat(summary["analysed_at"])
                result_s.append((analysed - closed).total_seconds())
        finally:
            rig.stop()
    spread = lambda xs, d: ", ".join(f"{x:.{d}f}" for x in xs)  # noqa: E731
    load = _load()
    return [
        BenchResult(NAME, "sim shot in real time: runs with live within 0.5 % of offline at 4/6/8 m",
                    float(within), f"of {runs - len(refusals)} fired ({len(refusals)} arms or fires refused "
                    "by a failed sync check)", target=float(runs),
                    note=f"largest |live - offline| velocity per run (%): {spread(velocity, 2)}; "
                         f"events skipped / thinned per run (M): {spread(skipped, 1)} / "
                         f"{spread(thinned, 1)} of about 21; {load}"),
        BenchResult(NAME, "sim shot in real time: live radius vs offline, 3-11 m, largest",
                    _worst(radius), "%",
                    target=1.0, lower_is_better=True,
                    note=f"per run: {spread(radius, 2)}; the median sector's: "
                         f"{spread(radius_median, 2)} (live Psi at the offline curve's times, "
                         f"every sector both fitted); {load}"),
        BenchResult(NAME, "sim shot in real time: live latency p99, worst run",
                    _worst(latency), "ms", target=50.0, lower_is_better=True,
                    note=f"per run: {spread(latency, 0)}; of it, waiting in the extractor's "
                         f"queue, p99 per run: {spread(queue_wait, 0)}; {load}"),
        BenchResult(NAME, "sim shot: offline result on the stream after the shot file closed, worst",
                    _worst(result_s), "s", target=5.0, lower_is_better=True,
                    note=f"per run: {spread(result_s, 1)} (summary closed_at -> analysed_at; "
                         f"the stream sends it within one tick, 0.1 s); {load}"),
    ]


def _worst(values: list[float]) -> float:
    """The largest of the runs' values that are numbers (NaN when none is)."""
    numbers = [v for v in values if not np.isnan(v)]
    return max(numbers) if numbers else float("nan")


def _largest_difference(compared: list[dict]) -> float:
    """Largest |live - offline| in % over the distances; NaN if a distance has no live value."""
    values = [row["difference_pct"] for row in compared]
    if not values or any(v is None for v in values):
        return float("nan")
    return max(abs(v) for v in values)


# --- sustained throughput ---------------------------------------------------------------
class _Synthetic:
    """Acquire logic and data source emitting ``rate`` events/s in 1 ms packets (wall paced)."""

    def __init__(self, camera, rate_ev_s: float, seed: int) -> None:
        self.camera = camera
        n = max(1, int(rate_ev_s * PACKET_US / 1e6))
        rng = np.random.default_rng(seed)
        self.template = np.zeros(n, EVENT_DTYPE)
        self.template["x"] = rng.integers(0, camera.width, n)
        self.template["y"] = rng.integers(0, camera.height, n)
        self.template["p"] = rng.integers(0, 2, n)
        self.template["t"] = np.sort(rng.integers(0, PACKET_US, n))
        # Opaque records: numpy copies them as one block (a struct copy goes field by field).
        self.template_raw = self.template.view(np.dtype((np.void, EVENT_DTYPE.itemsize)))
        local_to_master_inplace(self.template[:1].copy()["t"], 0.0, 0.0, 0.0)  # load it before the clock runs
        self.k = 0
        self.started_at = 0.0
        self.behind_max = 0
        self.behind_max_at = 0.0
        """When (``time.monotonic``) it was ``behind_max`` packets behind."""

    def open(self) -> None: ...
    def configure(self, settings) -> None: ...
    def start(self) -> None:
        self.started_at = time.monotonic()
    def stop(self) -> None: ...
    def close(self) -> None: ...

    def reset_behind(self) -> None:
        """Count how far behind it falls from now on."""
        self.behind_max, self.behind_max_at = 0, time.monotonic()

    def behind_packets(self) -> int:
        """How many packets it is behind its schedule now."""
        return int((time.monotonic() - self.started_at) * 1e6 / PACKET_US) - self.k

    def read(self, timeout_s: float) -> Packet | None:
        due = self.started_at + (self.k + 1) * PACKET_US / 1e6
        delay = due - time.monotonic()
        if delay > 0:
            time.sleep(min(delay, timeout_s))
            if time.monotonic() < due:
                return None
        behind = self.behind_packets()
        if behind > self.behind_max:
            self.behind_max, self.behind_max_at = behind, time.monotonic()
        events = self.template_raw.copy().view(EVENT_DTYPE)
        local_to_master_inplace(events["t"], float(self.k * PACKET_US), 0.0, 0.0)  # nogil
        t0 = self.k * PACKET_US
        self.k += 1
        return Packet(self.camera.name, events, empty_triggers(), t0, t0 + PACKET_US)


def _synthetic_rig(rate_ev_s: float, shots_dir: Path):
    """A LiveRig (recorder process, live extractor) over three synthetic sources."""
    from fieldrig.live.acquisition import SharedTimebase
    from fieldrig.live.adapters import CameraAdapter, StaticSync
    from fieldrig.live.controller import ControllerStatus
    from fieldrig.live.extractor import LiveExtractor
    from fieldrig.live.rig import LiveRig, RigSettings, clock_check
    from fieldrig.sim import default_station_path
    from fieldrig.station import load_station

    station = load_station(default_station_path())
    sources = {c.name: _Synthetic(c, rate_ev_s, i) for i, c in enumerate(station.camera)}
    adapters = {n: CameraAdapter(s.camera, s, StaticSync("master"), s) for n, s in sources.items()}

    class Controller:
        listener = None

        def arm(self): ...
        def disarm(self): ...
        def recover(self): ...
        def close(self): ...
        def fire(self):
            for source in sources.values():  # on schedule from the fire on (start-up pauses aside)
                source.reset_behind()
            self.listener(sources[station.master.name].k * PACKET_US)
        def set_fire_listener(self, listener): self.listener = listener
        def status(self): return ControllerStatus(connected=True, can_fire=True, detail="bench")

    rig = LiveRig(station, adapters, Controller(),
                  settings=RigSettings(shots_dir=shots_dir, min_free_bytes=0),
                  clock_factory=lambda camera, station: SharedTimebase(), sync_check=clock_check,
                  extractor_factory=LiveExtractor)
    return rig, sources


def _thread_cpu_s(thread: threading.Thread) -> float:
    return time.clock_gettime(time.pthread_getcpuclockid(thread.ident))


def _process_cpu_s(pid: int) -> float:
    """User + system CPU of a process (all its threads), from /proc."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _compression_probe_ns() -> float:
    """A hint of the machine's speed now: CPU ns per event of the writer compressing one
    chunk of random events (its transposition, LZ4 and checksum), median of 20, this
    thread alone. In two runs it moved 6.5-11.2 ns between shots without matching how the
    shots went: a hint, not a verdict."""
    from fieldrig.bench.record import synthetic_events
    from fieldrig.recording import _bshuf
    from fieldrig.recording.layout import DEFAULT_CHUNK_EVENTS

    chunk = synthetic_events(DEFAULT_CHUNK_EVENTS, "random", seed=3, t_start=1 << 30)
    out = _bshuf.out_buffer(len(chunk), EVENT_DTYPE.itemsize)
    _bshuf.compress_chunk(chunk, out)
    spent = []
    for _ in range(20):
        start = time.thread_time_ns()
        _bshuf.compress_chunk(chunk, out)
        spent.append(time.thread_time_ns() - start)
    return float(np.median(spent)) / len(chunk)


def _steal_s() -> float:
    """CPU seconds the hypervisor has taken from this machine since boot (/proc/stat)."""
    with open("/proc/stat") as f:
        fields = f.readline().split()
    return int(fields[8]) / os.sysconf("SC_CLK_TCK") if len(fields) > 8 else 0.0


def _sustained(rate_ev_s: float, seconds: float, tmp: Path) -> dict:
    """One shot of ``seconds`` at ``rate_ev_s`` per camera: drops, schedule, latency, the data
    at risk sampled every 50 ms, and the CPU each stage spent per event."""
    from fieldrig.live.process import settle
    from fieldrig.live.shot import ShotWindow

    # Before the rig starts: without the rig's own load (with the cameras streaming it
    # read 6.7-12.5 ns).
    probe_ns = _compression_probe_ns()
    rig, sources = _synthetic_rig(rate_ev_s, tmp)
    rig.start()
    settle()
    at_risk: dict[str, float] = {n: 0.0 for n in sources}
    try:
        _wait(lambda: all(w.stats.packets for w in rig.workers.values()), 30)
        # The start-up (settle's full collection among it) puts the sources some 50 ms
        # behind: the shot starts once they are back on schedule, its load alone measured.
        _wait(lambda: all(s.behind_packets() <= 2 for s in sources.values()), 30)
        shot_id = rig.arm(ShotWindow(label=f"rate{rate_ev_s / 1e6:g}", pre_trigger_ms=20,
                                     post_trigger_ms=seconds * 1000), "bench")
        cameras = [w._thread for w in rig.workers.values()]
        extractor = rig.extractor._thread
        cpu0 = ([_thread_cpu_s(t) for t in cameras], _thread_cpu_s(extractor),
                _process_cpu_s(rig.recorder.process.pid))
        published0 = rig.bus.published_events
        extracted0 = rig.extractor.subscription.stats().delivered_events
        rig.fire("bench")
        for source in sources.values():  # the shot's schedule, not the rig's start-up
            source.reset_behind()
        started, steal0 = time.monotonic(), _steal_s()
        deadline = started + seconds * 20 + 60
        closed = None
        while rig.shot_summary(shot_id) is None and time.monotonic() < deadline:
            if closed is None and rig.machine.state.value in ("finalizing", "idle"):
                closed = time.monotonic() - started
            for name, row in rig.recorder.status().cameras.items():
                if row.at_risk_ms is not None:
                    at_risk[name] = max(at_risk[name], row.at_risk_ms)
            time.sleep(0.05)
        wall = time.monotonic() - started
        steal_cores = (_steal_s() - steal0) / wall
        # The span is the fire to the summary: not the rig's stop below.
        slowest = max(sources.values(), key=lambda source: source.behind_max)
        behind_ms, behind_at_s = slowest.behind_max * PACKET_US / 1000, slowest.behind_max_at - started
        cpu1 = ([_thread_cpu_s(t) for t in cameras], _thread_cpu_s(extractor),
                _process_cpu_s(rig.recorder.process.pid))
        published = rig.bus.published_events - published0
        extracted = rig.extractor.subscription.stats().delivered_events - extracted0
        summary = rig.shot_summary(shot_id) or {"cameras": {}}
        live = rig.extractor.stats()
    finally:
        rig.stop()
    for path in tmp.glob("*"):
        path.unlink()
    events = sum(c["events"] for c in summary["cameras"].values())
    shot_live = summary.get("live") or {}
    return {"drops": sum(c["recorder_dropped"] for c in summary["cameras"].values()),
            "events": events, "wall": wall, "skipped": shot_live.get("skipped_events", 0),
            "thinned": shot_live.get("thinned_events", 0),
            "behind_ms": behind_ms, "behind_at_s": behind_at_s, "closed_s": closed,
            "summary_s": wall,
            "p99": live["latency_p99_s"], "at_risk_ms": max(at_risk.values()),
            "ns_camera_threads": (sum(cpu1[0]) - sum(cpu0[0])) / max(1, published) * 1e9,
            "ns_extractor": (cpu1[1] - cpu0[1]) / max(1, extracted) * 1e9,
            "ns_recorder": (cpu1[2] - cpu0[2]) / max(1, events) * 1e9,
            "ended_by": summary.get("ended_by"), "probe_ns": probe_ns,
            "steal_cores": steal_cores}


def _bus_cost_ns(rate_ev_s: float) -> float:
    """CPU ns per event of publishing one camera's 1 ms packets to the recorder's ring and
    the live extractor's queue (the bus stage), in this thread, nothing else running."""
    from fieldrig.live.bus import PacketBus
    from fieldrig.live.recorder import RingSink
    from fieldrig.sim import default_station_path
    from fieldrig.station import load_station

    camera = load_station(default_station_path()).camera[0]
    source = _Synthetic(camera, rate_ev_s, 0)
    packets = [source.read(1.0) for _ in range(50)]
    bus = PacketBus()
    sink = RingSink([camera.name], 50 * len(packets[0].events) * 4, wanted=lambda: True,
                    on_drop=lambda packet: None)
    bus.attach(sink)
    live = bus.subscribe("live", 4_000_000)
    ring = sink.rings[camera.name]
    try:
        spent, n = 0.0, 0
        for _ in range(20):
            start = time.thread_time()
            for packet in packets:
                bus.publish(packet)
            spent += time.thread_time() - start
            n += sum(len(p.events) for p in packets)
            ring.take(1 << 40)
            ring.release()
            live.drain()
    finally:
        sink.release()
    return spent / n * 1e9


def _decode_cost_ns() -> float:
    """CPU ns per event of decoding clustered EVT3 (the decode section's data), one thread."""
    from fieldrig.bench.decode import HEIGHT, WIDTH, clustered_events
    from fieldrig.formats import read_raw, write_evt3

    events = clustered_events(2_000_000)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "clustered.raw"
        write_evt3(path, events, width=WIDTH, height=HEIGHT)
        read_raw(path)
        start = time.thread_time()
        for _ in range(3):
            read_raw(path)
        return (time.thread_time() - start) / (3 * len(events)) * 1e9


RUNS_AT_TARGET = 3
"""Shots at the target rate in a full run: on a shared 2-core machine one 30 s shot can
meet every target and the next miss one, so the rows give the worst run and every run."""


def _per_run(runs: list[dict], key: str, scale: float = 1.0, digits: int = 0) -> str:
    return ", ".join(f"{run[key] * scale:.{digits}f}" for run in runs)


def _meets_every_target(run: dict) -> bool:
    return (run["drops"] == 0 and run["behind_ms"] <= 50.0 and run["p99"] * 1000 <= 50.0
            and run["at_risk_ms"] <= 1000.0)


def _throughput(quick: bool) -> list[BenchResult]:
    # The target is 3 x 20 M events/s for 30 s; 3 x 30 is the aim.
    seconds = 3.0 if quick else 30.0
    rates = [(20e6, 1 if quick else RUNS_AT_TARGET)] + ([] if quick else [(30e6, 1)])
    load = _load()
    results, stages = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for rate, repeats in rates:
            runs = [_sustained(rate, seconds, Path(tmp)) for _ in range(repeats)]
            label = f"3 x {rate / 1e6:g} M events/s for {seconds:g} s"
            worst = f"worst of {repeats} shots; per shot: " if repeats > 1 else ""
            results += [
                BenchResult(NAME, f"{label}: recorder drops", float(max(r["drops"] for r in runs)),
                            "events", target=0.0, lower_is_better=True,
                            note=f"{worst}{_per_run(runs, 'drops', 1e-6, 1)} M dropped of "
                                 f"{_per_run(runs, 'events', 1e-6)} M written, ended by "
                                 f"{runs[-1]['ended_by']}; the machine before each shot: "
                                 f"compression {_per_run(runs, 'probe_ns', digits=1)} ns per "
                                 f"event alone; VM steal during each: "
                                 f"{_per_run(runs, 'steal_cores', digits=2)} cores; {load}"),
                BenchResult(NAME, f"{label}: sources behind schedule, largest",
                            max(r["behind_ms"] for r in runs), "ms", target=50.0,
                            lower_is_better=True,
                            note=f"{worst}{_per_run(runs, 'behind_ms')} ms, at "
                                 f"{_per_run(runs, 'behind_at_s', digits=2)} s after the fire; "
                                 f"from the fire to the shot's summary, in 1 ms packets (the "
                                 f"window closed at {_seconds(runs[-1]['closed_s'])} s, the "
                                 f"summary came at {runs[-1]['summary_s']:.2f} s)"),
                BenchResult(NAME, f"{label}: live latency p99", max(r["p99"] for r in runs) * 1000,
                            "ms", target=50.0, lower_is_better=True,
                            note=f"{worst}{_per_run(runs, 'p99', 1000, 1)} ms; live skipped "
                                 f"{runs[-1]['skipped'] / 1e6:.1f} M, thinned "
                                 f"{runs[-1]['thinned'] / 1e6:.1f} M (uniform random pixels, "
                                 "the same in every packet)"),
                BenchResult(NAME, f"{label}: data at risk, largest",
                            max(r["at_risk_ms"] for r in runs), "ms", target=1000.0,
                            lower_is_better=True,
                            note=f"{worst}{_per_run(runs, 'at_risk_ms')} ms; received by the "
                                 "daemon minus flushed to the file, per camera, sampled every "
                                 "50 ms"),
            ]
            if repeats > 1:
                results.append(BenchResult(
                    NAME, f"{label}: shots that met every target",
                    float(sum(_meets_every_target(r) for r in runs)), "shots",
                    target=float(repeats),
                    note="no drop, sources within 50 ms, live p99 within 50 ms, data at risk "
                         "within 1 s"))
            stages = stages or runs

    def stage(key: str) -> float:
        return float(np.median([run[key] for run in stages]))

    def spread(key: str) -> str:
        return f"median of {len(stages)} shots ({_per_run(stages, key, digits=1)})" \
            if len(stages) > 1 else "one shot"

    results += [
        BenchResult(NAME, "CPU per event: bus (recorder ring + live queue)", _bus_cost_ns(20e6),
                    "ns/event", lower_is_better=True, note="publish of 1 ms packets at 20 M "
                    "events/s, one thread alone"),
        BenchResult(NAME, "CPU per event: camera threads in the 3 x 20 run",
                    stage("ns_camera_threads"), "ns/event", lower_is_better=True,
                    note=f"synthetic source copy + clock conversion + bus publish; "
                         f"{spread('ns_camera_threads')}"),
        BenchResult(NAME, "CPU per event: recorder process in the 3 x 20 run",
                    stage("ns_recorder"), "ns/event", lower_is_better=True,
                    note=f"all its threads (compression pool included), per event written; "
                         f"{spread('ns_recorder')}"),
        BenchResult(NAME, "CPU per event: live extractor in the 3 x 20 run",
                    stage("ns_extractor"), "ns/event", lower_is_better=True,
                    note=f"its thread, per event it was handed (thinned ones included); "
                         f"{spread('ns_extractor')}"),
    ]
    return results


def _seconds(value: float | None) -> str:
    return "?" if value is None else f"{value:.2f}"


def _load() -> str:
    one, five, _ = os.getloadavg()
    return f"load average {one:.1f} / {five:.1f} (1 / 5 min)"


# --- crash drill: kill -9 of the daemon mid-shot ----------------------------------------
def drill_daemon(shots_dir: str, rate_ev_s: float) -> None:
    """(Run in a subprocess by the drill) a rig at ``rate_ev_s`` per camera that fires a
    long shot at once and prints its file and its rings' names, then runs until killed."""
    import logging

    from fieldrig.live.process import live_process, settle
    from fieldrig.live.shot import ShotWindow
    from fieldrig.service.settings import ServiceSettings

    logging.basicConfig(level=logging.WARNING)
    with live_process(ServiceSettings().gil_switch_interval_s):
        rig, sources = _synthetic_rig(rate_ev_s, Path(shots_dir))
        rig.start()
        settle()
        _wait(lambda: all(w.stats.packets for w in rig.workers.values()), 30)
        # As in the sustained shots: the shot starts once the sources are back on schedule
        # after the daemon's start-up (a daemon streams for minutes before an arm).
        _wait(lambda: all(s.behind_packets() <= 2 for s in sources.values()), 30)
        shot_id = rig.arm(ShotWindow(label="drill", pre_trigger_ms=20, post_trigger_ms=60_000),
                          "drill")
        rings = {name: ring.spec.name for name, ring in rig.recorder.sink.rings.items()}
        rig.fire("drill")
        window_start = rig.machine.fire_time_us - 20_000
        print(json.dumps({"file": str(Path(shots_dir) / f"{shot_id}.h5"), "rings": rings,
                          "window_start_us": window_start}), flush=True)
        while True:
            time.sleep(1.0)


def _drill_once(rate_ev_s: float, shots_dir: Path, after_s: float) -> dict[str, float]:
    """Start a daemon, kill -9 it (and its recorder process) ``after_s`` after the fire; per
    camera, ms of master time it had received beyond what its file holds."""
    import subprocess
    import sys

    import h5py
    import hdf5plugin  # noqa: F401  (the file's filter, for plain h5py)

    from fieldrig.live.shm_ring import OFFERED_T_END, remove_stale_segments

    code = f"from fieldrig.bench.live import drill_daemon; drill_daemon({str(shots_dir)!r}, {rate_ev_s!r})"
    daemon = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE,
                              start_new_session=True, text=True)
    try:
        line = daemon.stdout.readline()
        if not line:
            raise RuntimeError("crash drill: the daemon did not start its shot")
        started = json.loads(line)
        time.sleep(after_s)
    finally:
        os.killpg(daemon.pid, signal.SIGKILL)  # the daemon, its recorder, its resource tracker
        daemon.wait(30)
    # The header of each ring, as the daemon left it (read as a file: attaching would
    # register the segment with this process's resource tracker).
    received = {camera: int(np.fromfile(f"/dev/shm/{name}", np.int64, OFFERED_T_END + 1)[-1])
                for camera, name in started["rings"].items()}
    remove_stale_segments()  # the dead daemon's rings and progress
    at_risk = {}
    if not Path(started["file"]).exists():  # killed before the recorder made it
        return {camera: (t - started["window_start_us"]) / 1000 for camera, t in received.items()}
    with h5py.File(started["file"], "r", swmr=True) as f:
        for camera, t in received.items():
            events = f[f"cameras/{camera}/events"]
            n = events.shape[0]
            # Nothing flushed yet: everything received of the window is at risk.
            held = int(events[n - 1]["t"]) if n else started["window_start_us"]
            at_risk[camera] = (t - held) / 1000
    for path in shots_dir.glob("*"):
        path.unlink()
    return at_risk


def _crash_drill(quick: bool) -> list[BenchResult]:
    kills = 5 if quick else 8
    rate = 20e6
    rng = np.random.default_rng()
    moments = rng.uniform(0.5, 2.5 if quick else 6.0, kills)
    per_camera: dict[str, list[float]] = {}
    load = _load()
    with tempfile.TemporaryDirectory() as tmp:
        for after in moments:
            for camera, ms in _drill_once(rate, Path(tmp), float(after)).items():
                per_camera.setdefault(camera, []).append(ms)
    results = []
    for camera, values in per_camera.items():
        results.append(BenchResult(
            NAME, f"crash drill, {camera}: data at risk, largest of {kills} kills",
            max(values), "ms", target=1000.0, lower_is_better=True,
            note=f"median {np.median(values):.0f} ms; every kill: "
                 + ", ".join(f"{v:.0f}" for v in values)
                 + f" ms; kill -9 at {', '.join(f'{m:.1f}' for m in moments)} s after the fire, "
                   f"3 x {rate / 1e6:g} M events/s; received by the daemon minus the file's last "
                   f"event, read back after the kill; {load}"))
    return results


# --- arm round trip under 10 live clients -------------------------------------------------
def _arm_latency(quick: bool) -> list[BenchResult]:
    import httpx
    import uvicorn

    from fieldrig.commands.serve import compose_rig
    from fieldrig.service.app import create_app
    from fieldrig.service.auth import hash_token
    from fieldrig.service.settings import ServiceSettings
    from fieldrig.sim import default_station_path
    from fieldrig.station import load_station

    token = "bench-operator"
    with tempfile.TemporaryDirectory() as tmp:
        tokens = Path(tmp) / "tokens.toml"
        tokens.write_text(f'[[token]]\nname = "bench"\nrole = "operator"\nsha256 = "{hash_token(token)}"\n')
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        settings = ServiceSettings(station=default_station_path(), port=port, tokens_file=tokens,
                                   shots_dir=Path(tmp) / "shots")
        station = load_station(default_station_path())
        app = create_app(lambda s: compose_rig(station, s), settings)
        server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
        thread = threading.Thread(target=server.run, daemon=True)
        thread.start()
        headers = {"Authorization": f"Bearer {token}"}
        base = f"http://127.0.0.1:{port}"
        stop = threading.Event()
        received = [0] * 10

        def reader(i: int) -> None:
            with httpx.Client(base_url=base, timeout=30) as c, \
                    c.stream("GET", "/api/v1/live", headers=headers) as reply:
                for line in reply.iter_lines():
                    received[i] += line.startswith("data: ")
                    if stop.is_set():
                        return

        try:
            _wait(lambda: server.started, 120)
            with httpx.Client(base_url=base, timeout=30) as client:
                _wait(lambda: client.get("/healthz").status_code == 200, 120)
                rig = app.state.rig
                _wait(lambda: all(w.stats.clock_locked for w in rig.workers.values()), 60)
                check = client.post("/api/v1/sync-check", headers=headers).json()
                readers = [threading.Thread(target=reader, args=(i,), daemon=True) for i in range(10)]
                for r in readers:
                    r.start()
                _wait(lambda: all(received), 30)
                times = []
                for _ in range(20 if quick else 50):
                    started = time.perf_counter()
                    reply = client.post("/api/v1/arm", json={"label": "bench"}, headers=headers)
                    times.append(time.perf_counter() - started)
                    if reply.status_code != 200:
                        raise RuntimeError(f"arm refused: {reply.text}")
                    client.post("/api/v1/disarm", headers=headers)
                stop.set()
        finally:
            server.should_exit = True
            thread.join(30)
    p99 = float(np.percentile(times, 99)) * 1000
    return [BenchResult(NAME, "arm round trip p99, 10 live clients", p99, "ms", target=50.0,
                        lower_is_better=True,
                        note=f"median {np.median(times) * 1000:.1f} ms; sync check "
                             f"{'passed' if check['ok'] else 'failed'} before (arming reuses a recent "
                             "pass); default scene simulated meanwhile")]


def run(quick: bool) -> list[BenchResult]:
    from fieldrig.live.process import live_process
    from fieldrig.service.settings import ServiceSettings

    # Decode of a whole file, as a command runs it: the daemon's settings below turn numpy's
    # huge-page advice off, and fresh arrays then take 2.5 times as long to fill (6 -> 16 ns
    # per event here). Real cameras decode in their driver, into arrays that are not numpy's.
    decode = BenchResult(NAME, "CPU per event: decode (EVT3 clustered, 1 thread)",
                         _decode_cost_ns(), "ns/event", lower_is_better=True,
                         note="not in the synthetic run's path; outside the daemon's process "
                              "settings (huge pages advised)")
    # As the daemon runs (its lifespan applies the same settings to the HTTP rows too).
    with live_process(ServiceSettings().gil_switch_interval_s):
        return [decode, *_throughput(quick), *_crash_drill(quick), *_arm_latency(quick),
                *_sim_realtime(quick), *_live_vs_offline(quick)]
