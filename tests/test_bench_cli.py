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
