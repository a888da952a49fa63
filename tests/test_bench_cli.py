import json
import types

from fieldrig.bench import BenchResult
from fieldrig.commands import bench as bench_command


def test_bench_prints_ratios_and_targets(monkeypatch, tmp_path, capsys):
    section = types.SimpleNamespace(NAME="fake", run=lambda quick: [
        BenchResult("fake", "peer", 50.0),
        BenchResult("fake", "ours", 150.0, baseline="peer", target=100.0),
        BenchResult("fake", "latency p99", 80.0, unit="ms", target=50.0, lower_is_better=True),
    ])
    monkeypatch.setattr(bench_command, "_sections", lambda: {"fake": section})
    out = tmp_path / "bench.json"
    args = types.SimpleNamespace(only=None, quick=True, json=str(out), verbose=False)
    assert bench_command.run(args) == 0
    text = capsys.readouterr().out
    assert "x3.00 vs peer" in text
    assert "(target >= 100: met)" in text
    assert "(target <= 50: NOT met)" in text
    assert [r["name"] for r in json.loads(out.read_text())] == ["peer", "ours", "latency p99"]


def test_the_live_throughput_rows_give_the_worst_shot_and_count_those_meeting_every_target(
        monkeypatch):
    """Three shots at the target rate: each row's value is the worst shot's, its note lists
    every shot, and one row counts the shots that met all four targets."""
    import fieldrig.bench.live as live

    shots = iter([
        {"drops": 0, "behind_ms": 30.0, "p99": 0.012, "at_risk_ms": 400.0, "ns_recorder": 17.0},
        {"drops": 5_000_000, "behind_ms": 20.0, "p99": 0.010, "at_risk_ms": 1500.0,
         "ns_recorder": 19.0},
        {"drops": 0, "behind_ms": 140.0, "p99": 0.011, "at_risk_ms": 600.0, "ns_recorder": 16.0},
        {"drops": 700_000_000, "behind_ms": 60.0, "p99": 0.020, "at_risk_ms": 2000.0,
         "ns_recorder": 20.0},  # 3 x 30
    ])

    def sustained(rate, seconds, tmp):
        shot = next(shots)
        return {"events": 1_800_000_000, "behind_at_s": 1.0, "closed_s": 30.1, "summary_s": 30.3,
                "skipped": 0, "thinned": 0, "ns_camera_threads": 8.0, "ns_extractor": 3.0,
                "ended_by": "window complete", "probe_ns": 6.5, "steal_cores": 0.02, **shot}

    monkeypatch.setattr(live, "_sustained", sustained)
    monkeypatch.setattr(live, "_bus_cost_ns", lambda rate: 2.0)
    rows = {r.name: r for r in live._throughput(quick=False)}
    at_target = "3 x 20 M events/s for 30 s"
    assert rows[f"{at_target}: recorder drops"].value == 5_000_000
    assert rows[f"{at_target}: sources behind schedule, largest"].value == 140.0
    assert rows[f"{at_target}: data at risk, largest"].value == 1500.0
    assert "per shot: 400, 1500, 600 ms" in rows[f"{at_target}: data at risk, largest"].note
    assert "compression 6.5, 6.5, 6.5 ns per event" in rows[f"{at_target}: recorder drops"].note
    met = rows[f"{at_target}: shots that met every target"]
    assert (met.value, met.target, met.meets_target) == (1.0, 3.0, False)
    assert rows["3 x 30 M events/s for 30 s: recorder drops"].value == 700_000_000
    assert not any(name.startswith("3 x 30") and "every target" in name for name in rows)
    recorder = rows["CPU per event: recorder process in the 3 x 20 run"]
    assert recorder.value == 17.0 and "(17.0, 19.0, 16.0)" in recorder.note  # the median
    base = {"drops": 0, "behind_ms": 50.0, "p99": 0.050, "at_risk_ms": 1000.0}
    assert live._meets_every_target(base)
    for key, over in [("drops", 1), ("behind_ms", 50.5), ("p99", 0.0505), ("at_risk_ms", 1000.5)]:
        assert not live._meets_every_target({**base, key: over}), key
