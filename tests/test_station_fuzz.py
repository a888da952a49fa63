"""Station files generated and mutated (hypothesis): a Station or one StationError line.

Each example takes the default station (with a [sim] table), changes, deletes or adds
one key anywhere in it, writes it as TOML and loads it; the byte-level examples flip,
cut and insert bytes of the file. Whatever comes in, out comes a valid station (whose
[sim] table is valid or a SimError) or an error of the project's type, on one line,
naming a key path that exists in the file (or the byte offset / TOML problem).
"""

from __future__ import annotations

import copy
import re
import tomllib

import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fieldrig.sim import SimError, resolve_config
from fieldrig.station import Station, StationError, load_station

from .conftest import DEFAULT_STATION

BASE = tomllib.loads(DEFAULT_STATION.read_text())
BASE["sim"] = {"seed": 1, "asymmetry": 0.03, "clocks": {"left": {"offset_us": -1.25e6, "drift_ppm": 20.0}},
               "faults": {"missed_pulses": {"right": 0.05}}, "clock_source": "coded",
               "effects": {"wind_mps": [2.0, 0.0, 0.0], "occlusion": {"left": [0.0, 0.0, 40.0, 30.0]}},
               "gauges": {"record_ms": [-2.0, 30.0], "gauges": [{"name": "p4", "position_m": [4.0, 0.0, 1.5]}]}}
FUZZ = settings(max_examples=300, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])

EDGE_VALUES = [0, -1, 1, 70000, 99999999999999999999, -(2**63), 2**64, 1e309, -1e309, float("nan"),
               1e-300, 1e300, True, False, "", ".", "..", "a/b", "x\x00y", "é", "left", "master",
               "slave", [], {}, [0.0, 0.0], [[1, 0, 0], [0, 1, 0], [0, 0, 1]]]
scalars = st.one_of(st.sampled_from(EDGE_VALUES), st.booleans(), st.integers(),
                    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=12))
values = st.recursive(scalars, lambda inner: st.one_of(
    st.lists(inner, max_size=4), st.dictionaries(st.text("abxyz_", min_size=1, max_size=8), inner, max_size=3)),
    max_leaves=12)


def _paths(node, prefix=()):
    yield prefix
    if isinstance(node, dict):
        for key, item in node.items():
            yield from _paths(item, (*prefix, key))
    elif isinstance(node, list):
        for i, item in enumerate(node):
            yield from _paths(item, (*prefix, i))


PATHS = [p for p in _paths(BASE) if p]


def _mutated(path, operation, value):
    doc = copy.deepcopy(BASE)
    parent = doc
    for key in path[:-1]:
        parent = parent[key]
    last = path[-1]
    if operation == "replace":
        parent[last] = value
    elif operation == "delete":
        del parent[last]
    elif isinstance(parent, dict):  # add a key beside it
        parent[f"{last}_extra"] = value
    else:
        parent.append(value)
    return doc


KEY_PATH = re.compile(r"^([A-Za-z_][\w-]*|\[\d+\]|\.[\w-]+)+$")


def _key_path_exists(doc, where: str) -> bool:
    """The path names keys of the document (its last key may be the missing one)."""
    keys = [int(index) if index else name for index, name in re.findall(r"\[(\d+)\]|([^.\[\]]+)", where)]
    node = doc
    for depth, key in enumerate(keys):
        found = (isinstance(node, dict) and isinstance(key, str) and key in node) or \
            (isinstance(node, list) and isinstance(key, int) and key < len(node))
        if not found:
            return depth == len(keys) - 1  # a required key that is missing
        node = node[key]
    return True


def _check(path):
    """Load the file: a station (whose [sim] resolves or names its key) or one error line."""
    try:
        station = load_station(path)
    except StationError as error:
        message = str(error)
        assert "\n" not in message and message.startswith(f"{path}: "), message
        return message.removeprefix(f"{path}: ")
    assert isinstance(station, Station)
    try:
        resolve_config(station.sim, source=str(path))
    except SimError as error:
        message = str(error)
        assert "\n" not in message and message.startswith(f"{path}: sim."), message
        return message.removeprefix(f"{path}: ")
    return None


@FUZZ
@given(path=st.sampled_from(PATHS), operation=st.sampled_from(["replace", "delete", "add"]),
       value=values)
def test_a_mutated_station_loads_or_names_the_key(tmp_path, path, operation, value):
    doc = _mutated(path, operation, value)
    try:
        text = tomli_w.dumps(doc)
    except (TypeError, ValueError):  # not expressible in TOML (e.g. a list of mixed tables)
        return
    file = tmp_path / "station.toml"
    file.write_text(text)
    problem = _check(file)
    if problem is None:
        return
    where = problem.split(": ", 1)[0]
    assert where != "(top level)", problem
    assert KEY_PATH.match(where), problem
    assert _key_path_exists(doc, where), problem


@FUZZ
@given(data=st.data())
def test_damaged_station_bytes_give_one_line(tmp_path, data):
    text = bytearray(DEFAULT_STATION.read_bytes())
    for _ in range(data.draw(st.integers(1, 4))):
        at = data.draw(st.integers(0, len(text)))
        kind = data.draw(st.sampled_from(["flip", "cut", "insert", "truncate"]))
        if kind == "flip" and at < len(text):
            text[at] ^= 1 << data.draw(st.integers(0, 7))
        elif kind == "cut":
            del text[at:at + data.draw(st.integers(1, 64))]
        elif kind == "insert":
            text[at:at] = data.draw(st.sampled_from(
                [b"\xff", b"\x00", b"[", b"[[", b"=", b"nan", b"inf", b"\n[camera]\n", b'"', b"999999999999999999999"]))
        else:
            del text[at:]
    file = tmp_path / "station.toml"
    file.write_bytes(bytes(text))
    _check(file)


@pytest.mark.parametrize(("text", "fragment"), [
    ("a = " + "[" * 20_000 + "]" * 20_000 + "\n", "nested too deeply"),
    ("name = 'x'\n" + "# padding\n" * 200_000, "larger than"),
    ("name = '\xff'\n", "byte offset 8: not UTF-8"),
    ("seed = " + "9" * 5000 + "\n", "not valid TOML"),
])
def test_hostile_files_are_one_line(tmp_path, text, fragment):
    file = tmp_path / "station.toml"
    file.write_bytes(text.encode("latin-1"))
    with pytest.raises(StationError, match=fragment):
        load_station(file)
