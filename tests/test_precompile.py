"""numba compiles are reported, `fieldrig precompile` leaves nothing to compile, INSTALL.md runs."""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys

import numpy as np
import pytest
from numba import njit
from numba.core import event

from fieldrig.compiling import CompileReporter, use_field_pc_cache

from .conftest import REPO


def test_the_reporter_names_each_kernel_compiled_once_and_counts_them():
    @njit(cache=False)
    def helper(x):
        return x + 1

    @njit(cache=False)
    def kernel(x):
        return helper(x) * 2

    lines: list[str] = []
    reporter = CompileReporter(lines.append)
    with event.install_listener("numba:compile", reporter.listener()):
        kernel(1)
        kernel(2)  # compiled already: nothing to say
        kernel(1.5)  # new types: a new compile
    names = [line for line in lines if re.match(r"fieldrig: compiling kernel \d+: ", line)]
    assert len(names) == 2 and all(n.endswith("<locals>.kernel ...") for n in names), lines
    assert "helper" not in " ".join(names)  # compiled inside the kernel, not reported apart
    assert reporter.compiled == 2 and reporter.summary().startswith("fieldrig: compiled 2 kernels")


def test_the_field_pc_cache_is_used_only_when_writable_and_nothing_else_is_set(tmp_path):
    cache = tmp_path / "numba"
    cache.mkdir()
    env: dict[str, str] = {}
    assert use_field_pc_cache(env, str(cache)) == str(cache) and env["NUMBA_CACHE_DIR"] == str(cache)
    assert use_field_pc_cache({"NUMBA_CACHE_DIR": "/mine"}, str(cache)) == "/mine"
    assert use_field_pc_cache({}, str(tmp_path / "absent")) is None


def _fieldrig(*args: str, cache: str | None = None) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ)
    if cache is not None:
        env["NUMBA_CACHE_DIR"] = cache
    return subprocess.run([sys.executable, "-m", "fieldrig", *args], env=env,
                          capture_output=True, text=True, timeout=600)


def test_the_command_line_says_when_it_compiles_and_then_loads_from_the_cache(tmp_path):
    from fieldrig.events import EVENT_DTYPE
    from fieldrig.formats.encode import write_evt3

    events = np.zeros(100, EVENT_DTYPE)
    events["t"] = np.arange(100) * 10
    events["x"], events["y"] = np.arange(100) % 640, np.arange(100) % 480
    write_evt3(tmp_path / "tiny.raw", events, width=640, height=480)
    cold = _fieldrig("convert", str(tmp_path / "tiny.raw"), str(tmp_path / "a.h5"),
                     "--no-progress", cache=str(tmp_path / "cache"))
    assert cold.returncode == 0, cold.stderr
    assert re.search(r"fieldrig: compiling kernel 1: fieldrig\.formats\._kernels\.evt3_\w+ \.\.\.",
                     cold.stderr), cold.stderr
    assert re.search(r"fieldrig: compiled \d+ kernels in [\d.]+ s", cold.stderr)
    warm = _fieldrig("convert", str(tmp_path / "tiny.raw"), str(tmp_path / "b.h5"),
                     "--no-progress", cache=str(tmp_path / "cache"))
    assert warm.returncode == 0 and "compil" not in warm.stderr, warm.stderr


def test_after_precompile_an_analysis_compiles_nothing(simulated_shot, tmp_path):
    # numba's default cache (beside the sources), which the other tests share.
    done = _fieldrig("precompile")
    assert done.returncode == 0, done.stderr
    assert re.search(r"\d+ kernels compiled, the others loaded from the cache", done.stderr)
    analysis = _fieldrig("analyze", str(simulated_shot), "--json", str(tmp_path / "out.json"))
    assert analysis.returncode == 0, analysis.stderr
    assert "compiling kernel" not in analysis.stderr, analysis.stderr


def _install_md_commands() -> tuple[list[list[str]], list[str]]:
    """The ``fieldrig`` command lines of INSTALL.md's shell blocks, as argument lists, and
    any shell line that calls a bare ``fieldrig`` (the venv is not on PATH)."""
    text = (REPO / "deploy/INSTALL.md").read_text()
    found, bare = [], []
    for block in re.findall(r"```sh\n(.*?)```", text, re.DOTALL):
        for line in block.splitlines():
            for part in re.split(r"&&|\|", line):
                words = shlex.split(part)
                if "/opt/fieldrig/venv/bin/fieldrig" in words:
                    found.append(words[words.index("/opt/fieldrig/venv/bin/fieldrig") + 1:])
                if words and (words[0] == "fieldrig" or words[:2] == ["sudo", "fieldrig"]):
                    bare.append(line)
    return found, bare


def test_every_fieldrig_command_in_install_md_parses_with_its_full_path():
    from fieldrig.cli import build_parser

    commands, bare = _install_md_commands()
    assert bare == []
    assert {c[0] for c in commands} >= {"install", "token", "simulate", "analyze", "uninstall"}
    parser = build_parser()
    for argv in commands:
        try:
            parser.parse_args(argv)
        except SystemExit:
            pytest.fail(f"INSTALL.md: `fieldrig {' '.join(argv)}` does not parse")
