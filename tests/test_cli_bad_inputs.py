"""Every command against bad inputs: one line on stderr, exit code 1, no traceback.

One row per (command, input): a file that is missing, empty, of the wrong format or
truncated, a camera or a station that does not fit. Each row also names a fragment
the line must hold, so that the error says what is wrong and where.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from fieldrig.cli import build_parser, main

from .conftest import DEFAULT_STATION, shared_sample

BAD_STATION = "[blast]\ncenter_m = [0.0, 0.0, nan]\n"


@pytest.fixture(scope="module")
def files(tmp_path_factory, simulated_shot) -> dict[str, Path]:
    """The inputs the table refers to, by name."""
    root = tmp_path_factory.mktemp("bad")
    raw = shared_sample("evt3_sample.raw")
    made = {"shot": simulated_shot, "raw": raw, "station": DEFAULT_STATION,
            "missing": root / "missing.h5", "missing_raw": root / "missing.raw",
            "missing_toml": root / "missing.toml", "dir": root}
    for name, content in {
        "empty": b"", "text": b"hello, not a shot file\n", "empty_toml": b"",
        "bad_station": BAD_STATION.encode(), "not_toml": b"[blast\n",
        "binary_toml": b"name = '\xff\xfe'\n",
        "raw_header_cut": raw.read_bytes()[:60],
        "raw_bad_geometry": b"% format EVT3;height=99999999999999999999;width=1280\n% end\n\x00\x80",
        "raw_zero_geometry": b"% format EVT3;height=0;width=0\n% end\n\x00\x80",
        "raw_text": b"hello\n",
        "shot_cut": simulated_shot.read_bytes()[: simulated_shot.stat().st_size // 3],
        "tokens_bad": b"[[token]\n",
        "bad_sim": DEFAULT_STATION.read_bytes().replace(b"[sim]\nseed = 1", b"[sim]\nseed = true"),
        "config_bad": b"[measure]\nno_such_parameter = 1\n",
    }.items():
        made[name] = root / name
        made[name].write_bytes(content)
    return made


# (id, argv with {name} placeholders for the files, fragment the error line must hold)
CASES = [
    ("analyze-missing", ["analyze", "{missing}"], "missing.h5"),
    ("analyze-empty", ["analyze", "{empty}"], "empty"),
    ("analyze-wrong-format", ["analyze", "{text}"], "not an HDF5 file"),
    ("analyze-truncated", ["analyze", "{shot_cut}"], "shot_cut: truncated"),
    ("analyze-directory", ["analyze", "{dir}"], "bad"),
    ("analyze-raw-missing", ["analyze", "--station", "{station}", "--raw", "left={missing_raw}",
                             "--raw", "middle={raw}", "--raw", "right={raw}"], "missing.raw: cannot read"),
    ("analyze-raw-wrong-camera", ["analyze", "--station", "{station}", "--raw", "nope={raw}"],
     "no camera 'nope'"),
    ("analyze-raw-wrong-format", ["analyze", "--station", "{station}", "--raw", "left={raw_text}",
                                  "--raw", "middle={raw}", "--raw", "right={raw}"], "raw_text"),
    ("analyze-raw-truncated", ["analyze", "--station", "{station}", "--raw", "left={raw_header_cut}",
                               "--raw", "middle={raw}", "--raw", "right={raw}"], "raw_header_cut"),
    ("analyze-raw-bad-geometry", ["analyze", "--station", "{station}", "--raw", "left={raw_bad_geometry}",
                                  "--raw", "middle={raw}", "--raw", "right={raw}"], "header height"),
    ("analyze-wrong-station", ["analyze", "--station", "{bad_station}", "--raw", "middle={raw}"],
     "blast.center_m[2]"),
    ("analyze-station-missing", ["analyze", "--station", "{missing_toml}", "--raw", "middle={raw}"],
     "missing.toml: cannot read"),
    ("analyze-config-missing", ["analyze", "{shot}", "--config", "{missing_toml}"], "missing.toml"),
    ("analyze-config-wrong", ["analyze", "{shot}", "--config", "{config_bad}"], "no_such_parameter"),
    ("analyze-nothing", ["analyze"], "nothing to analyse"),
    ("bench-unknown-section", ["bench", "--only", "nope"], "unknown section"),
    ("calibrate-missing", ["calibrate", "{missing}", "--survey", "{missing_toml}",
                           "--out", "{dir}/c.toml"], "missing"),
    ("calibrate-wrong-format", ["calibrate", "{text}", "--survey", "{text}",
                                "--out", "{dir}/c.toml"], "text"),
    ("calibrate-wrong-station", ["calibrate", "--simulate", "{dir}/survey", "--station",
                                 "{bad_station}"], "blast.center_m[2]"),
    ("convert-missing", ["convert", "{missing_raw}", "{dir}/o.h5"], "missing.raw: cannot read"),
    ("convert-empty", ["convert", "{empty}", "{dir}/o.h5"], "header names no event format"),
    ("convert-wrong-format", ["convert", "{raw_text}", "{dir}/o.h5"], "names no event format"),
    ("convert-truncated", ["convert", "{raw_header_cut}", "{dir}/o.h5"], "file ends inside the header"),
    ("convert-huge-geometry", ["convert", "{raw_bad_geometry}", "{dir}/o.h5"], "byte offset 0: header height"),
    ("convert-zero-geometry", ["convert", "{raw_zero_geometry}", "{dir}/o.h5"], "header width 0 is outside 1..2048"),
    ("convert-wrong-camera", ["convert", "{raw}", "{dir}/o.h5", "--station", "{station}",
                              "--camera", "nope"], "nope"),
    ("convert-bad-camera-name", ["convert", "{raw}", "{dir}/o.h5", "--camera", "."], "camera[0].name"),
    ("convert-wrong-station", ["convert", "{raw}", "{dir}/o.h5", "--station", "{bad_station}"],
     "blast.center_m[2]"),
    ("convert-station-not-toml", ["convert", "{raw}", "{dir}/o.h5", "--station", "{not_toml}"],
     "not valid TOML"),
    ("convert-out-in-missing-dir", ["convert", "{raw}", "{dir}/no/such/dir/o.h5"], "o.h5"),
    ("coverage-station-missing", ["coverage", "--shots", "1", "--station", "{missing_toml}",
                                  "--out", "{dir}/cov"], "missing.toml: cannot read"),
    ("coverage-wrong-station", ["coverage", "--shots", "1", "--station", "{bad_station}",
                                "--out", "{dir}/cov"], "blast.center_m[2]"),
    ("demo-station-missing", ["demo", "--station", "{missing_toml}", "--out", "{dir}/demo"],
     "missing.toml: cannot read"),
    ("demo-wrong-station", ["demo", "--station", "{bad_station}", "--out", "{dir}/demo"],
     "blast.center_m[2]"),
    ("demo-out-is-a-file", ["demo", "--out", "{text}"], "text"),
    ("export-missing", ["export", "{missing}", "{dir}/o.raw", "--camera", "middle"], "missing.h5"),
    ("export-empty", ["export", "{empty}", "{dir}/o.raw", "--camera", "middle"], "empty"),
    ("export-wrong-format", ["export", "{text}", "{dir}/o.raw", "--camera", "middle"], "not an HDF5 file"),
    ("export-truncated", ["export", "{shot_cut}", "{dir}/o.raw", "--camera", "middle"],
     "shot_cut: truncated"),
    ("export-wrong-camera", ["export", "{shot}", "{dir}/o.raw", "--camera", "nope"], "no camera 'nope'"),
    ("info-missing", ["info", "{missing}"], "missing.h5"),
    ("info-empty", ["info", "{empty}"], "empty"),
    ("info-wrong-format", ["info", "{raw}"], "not an HDF5 file"),
    ("info-truncated", ["info", "{shot_cut}"], "shot_cut: truncated"),
    ("recover-missing", ["recover", "{missing}"], "missing.h5: no such file"),
    ("recover-empty", ["recover", "{empty}"], "empty: not an HDF5 file"),
    ("recover-wrong-format", ["recover", "{raw}"], "not an HDF5 file"),
    ("recover-truncated", ["recover", "{shot_cut}"], "shot_cut: truncated"),
    ("recover-directory", ["recover", "{dir}"], "bad"),
    ("serve-station-missing", ["serve", "--station", "{missing_toml}"], "missing.toml: cannot read"),
    ("serve-station-empty", ["serve", "--station", "{empty_toml}"], "blast: required key is missing"),
    ("serve-wrong-station", ["serve", "--station", "{bad_station}"], "blast.center_m[2]"),
    ("serve-station-not-utf8", ["serve", "--station", "{binary_toml}"], "not UTF-8"),
    ("serve-tokens-missing", ["serve", "--station", "{station}", "--tokens", "{missing_toml}"],
     "missing.toml: cannot read tokens file"),
    ("serve-tokens-wrong-format", ["serve", "--station", "{station}", "--tokens", "{tokens_bad}"],
     "not valid TOML"),
    ("serve-bad-speed", ["serve", "--station", "{station}", "--speed", "nan"], "speed"),
    ("serve-bad-port", ["serve", "--station", "{station}", "--port", "70000"], "port"),
    ("simulate-station-missing", ["simulate", "--station", "{missing_toml}", "--out", "{dir}/s.h5"],
     "missing.toml: cannot read"),
    ("simulate-wrong-station", ["simulate", "--station", "{bad_station}", "--out", "{dir}/s.h5"],
     "blast.center_m[2]"),
    ("simulate-bad-sim-table", ["simulate", "--station", "{bad_sim}", "--out", "{dir}/s.h5"],
     "[sim]: sim.seed: Input should be a valid integer (got True)"),
    ("simulate-bad-set", ["simulate", "--set", "charge_kg=inf", "--out", "{dir}/s.h5"], "sim.charge_kg"),
    ("simulate-unknown-set", ["simulate", "--set", "nope=1", "--out", "{dir}/s.h5"], "sim.nope: unknown key"),
    ("simulate-huge-seed", ["simulate", "--seed", "99999999999999999999", "--out", "{dir}/s.h5"], "sim.seed"),
    ("simulate-bad-duration", ["simulate", "--duration-ms", "nan", "--out", "{dir}/s.h5"], "duration"),
    ("simulate-bad-charge", ["simulate", "--charge-kg", "-1", "--out", "{dir}/s.h5"], "sim.charge_kg"),
    ("sync-check-missing", ["sync-check", "{missing}"], "missing.h5"),
    ("sync-check-empty", ["sync-check", "{empty}"], "empty"),
    ("sync-check-wrong-format", ["sync-check", "{raw}"], "not an HDF5 file"),
    ("sync-check-truncated", ["sync-check", "{shot_cut}"], "shot_cut: truncated"),
    ("token-wrong-format", ["token", "{tokens_bad}", "--name", "x", "--role", "viewer"], "not valid TOML"),
    ("token-bad-name", ["token", "{dir}/t.toml", "--name", 'a"\nrole = "operator', "--role", "viewer"],
     "--name"),
    ("token-empty-name", ["token", "{dir}/t.toml", "--name", "", "--role", "viewer"], "--name"),
    ("token-directory", ["token", "{dir}", "--name", "x", "--role", "viewer"], "bad"),
    ("install-not-a-release", ["install", "--source", "{dir}", "--root", "{dir}"],
     "no deploy/99-fieldrig.rules"),
    ("uninstall-not-a-system", ["uninstall", "--root", "{missing}"], "no etc/ folder"),
    ("precompile-cache-is-a-file", ["precompile", "--cache", "{empty}"], "not a folder"),
]


def _argv(template: list[str], files: dict[str, Path]) -> list[str]:
    return [part.format(**{k: str(v) for k, v in files.items()}) for part in template]


def test_every_command_has_bad_input_cases():
    commands = set(build_parser()._subparsers._group_actions[0].choices)
    assert commands == {argv[0] for _, argv, _ in CASES}


@pytest.mark.parametrize(("argv", "fragment"), [pytest.param(*c[1:], id=c[0]) for c in CASES])
def test_bad_input_is_one_line_and_exit_1(files, argv, fragment, capsys):
    code = main(_argv(argv, files))
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert code == 1, captured
    assert len(lines) == 1, captured.err
    assert lines[0].startswith(f"fieldrig {argv[0]}: error: "), lines[0]
    assert fragment in lines[0], lines[0]


@pytest.mark.parametrize("case", ["convert-huge-geometry", "serve-wrong-station", "demo-out-is-a-file"])
def test_the_installed_command_says_the_same(files, case):
    """The real entry point in a process of its own: logging set up, nothing captured."""
    _, argv, fragment = next(c for c in CASES if c[0] == case)
    fieldrig = shutil.which("fieldrig", path=str(Path(sys.executable).parent))
    assert fieldrig, "the fieldrig script is not installed beside the interpreter"
    run = subprocess.run([fieldrig, *_argv(argv, files)], capture_output=True, text=True, timeout=120)
    assert run.returncode == 1 and "Traceback" not in run.stderr, run.stderr
    assert len(run.stderr.strip().splitlines()) == 1 and fragment in run.stderr, run.stderr


def test_help_of_every_command_prints(capsys):
    parser = build_parser()
    for command in [None, *parser._subparsers._group_actions[0].choices]:
        with pytest.raises(SystemExit) as done:
            main(["--help"] if command is None else [command, "--help"])
        assert done.value.code == 0, command
    assert "calibrate" in capsys.readouterr().out
