"""docs/pulsebox.md specifies the pulse code; the code and the document must agree."""

from __future__ import annotations

import re

import numpy as np

from fieldrig.pulsebox.train import CODE_PERIOD, PulseTrain, code_bits

from .conftest import REPO

DOC = REPO / "docs" / "pulsebox.md"


def _register_form(n: int) -> np.ndarray:
    """The document's register form, as a firmware author would write it."""
    r, out = 0x00001, np.empty(n, np.uint8)
    for i in range(n):
        out[i] = r & 1
        feedback = (r ^ (r >> 17)) & 1
        r = (r >> 1) | (feedback << 19)
    return out


def _documented_bits() -> dict[int, int]:
    bits = {}
    for first, last, row in re.findall(r"^\| (\d+)-(\d+) \| ([01 ]+) \|$", DOC.read_text(), re.M):
        values = [int(b) for b in row.split()]
        assert len(values) == int(last) - int(first) + 1, f"row {first}-{last}"
        bits.update({int(first) + k: v for k, v in enumerate(values)})
    return bits


def test_the_table_of_the_first_64_bits_is_the_code():
    documented = _documented_bits()
    assert sorted(documented) == list(range(64))
    np.testing.assert_array_equal([documented[n] for n in range(64)], code_bits()[:64])


def test_the_register_form_gives_the_code():
    n = 5000
    np.testing.assert_array_equal(_register_form(n), code_bits()[:n])


def test_twenty_pulses_read_msb_first_name_their_first_pulse():
    bits = code_bits()
    for n in (0, 1, 12345, CODE_PERIOD - 20):
        value = int("".join(map(str, bits[n:n + 20])), 2)
        assert PulseTrain.identify(bits[n:n + 20])[0] == n
        if n == 0:
            assert value == 0x80000  # the document's example


def test_widths_on_the_wire():
    train = PulseTrain(1000, 100)
    widths = train.widths(0, 21)
    assert widths[0] == 200 and (widths[1:20] == 100).all() and widths[20] == 200
