import numpy as np

from fieldrig.pulsebox.train import CODE_BITS, CODE_PERIOD, PulseTrain, code_bits


def test_code_is_maximal_length():
    bits = code_bits()
    assert len(bits) == CODE_PERIOD
    # A maximal sequence has 2^(n-1) ones and every nonzero n-bit window exactly once.
    assert int(bits.sum()) == 1 << (CODE_BITS - 1)
    padded = np.concatenate([bits, bits[: CODE_BITS - 1]]).astype(np.int64)
    values = np.zeros(CODE_PERIOD, np.int64)
    for k in range(CODE_BITS):
        values = (values << 1) | padded[k : k + CODE_PERIOD]
    assert len(np.unique(values)) == CODE_PERIOD and values.min() == 1


def test_identify_recovers_pulse_numbers_and_flags_glitches():
    train = PulseTrain(period_us=1000, width_us=100)
    first = 123_456
    widths = train.widths(first, 60).astype(float) + np.random.default_rng(1).normal(0, 3, 60)
    bits = train.bits_from_widths(widths)
    ids = train.identify(bits)
    assert list(ids[:41]) == list(range(first, first + 41))
    assert (ids[41:] == -1).all()
    bits[30] = -1  # a glitch spoils only the windows that hold it
    ids = train.identify(bits)
    assert (ids[11:31] == -1).all() and ids[10] == first + 10 and ids[31] == first + 31


def test_pulses_between():
    train = PulseTrain(period_us=1000, width_us=100)
    assert train.pulses_between(0, 5000) == (0, 5)
    assert train.pulses_between(1500, 4000) == (2, 2)
