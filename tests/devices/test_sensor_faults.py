"""Sensor faults (``devices.sensor_faults``): the syntax, its errors, and what each kind does to the frames."""

import numpy as np
import pytest

from devices.errors import InvalidValueError
from devices.faults import Fault, parse_fault, split_faults
from devices.sensor_faults import RAIL_COUNT, FaultedGenerator, SensorFault
from devices.synthetic import default_info

RATE = 1000.0


class Ramp:
    """A known signal: taxel (r, c) film f reads 100 r + 10 c + f + 40 sin(2 pi 5 t), no noise."""

    def __init__(self, rows=4, cols=3) -> None:
        self.info = default_info(rows, cols, RATE)
        self.frame = 0

    def generate(self, n):
        t = (self.frame + np.arange(n)) / RATE
        self.frame += n
        r, c, f = np.indices(self.info.shape)
        base = 100 * r + 10 * c + f
        return np.rint(base + 40 * np.sin(2 * np.pi * 5 * t)[:, None, None, None]).astype(np.int16)

    def last_jaw_gaps_mm(self):
        return None


def frames(*specs, n=4000, seed=0, chunks=(1000,)):
    gen = FaultedGenerator(Ramp(), [SensorFault.parse(s) for s in specs], seed=seed)
    clean = Ramp().generate(n).astype(float)
    out, made = [], 0
    while made < n:
        step = chunks[len(out) % len(chunks)]
        out.append(gen.generate(min(step, n - made)))
        made += out[-1].shape[0]
    return np.concatenate(out).astype(float), clean


def test_the_syntax_names_a_taxel_a_film_an_onset_and_a_ramp():
    f = SensorFault.parse("gain=1.4:3,2,rigid+2~1.5")
    assert (f.kind, f.row, f.col, f.film, f.value, f.at_s, f.ramp_s) == ("gain", 3, 2, "rigid", 1.4, 2.0, 1.5)
    assert f.check(default_info(4, 3)).film == 0
    assert SensorFault.parse("dead=rail:0,0").value == RAIL_COUNT
    assert SensorFault.parse("intermittent=0.2:1,1,1@0.5").every_s == 0.5
    # one --fault option for both families, told apart by the kind
    assert isinstance(parse_fault("bitflip=3@0.5"), Fault)
    assert isinstance(parse_fault("stuck:1,1"), SensorFault)
    link, sensor = split_faults([parse_fault("stall=0.2"), parse_fault("noisy:0,1"), parse_fault("drop=2")])
    assert [f.kind for f in link] == ["stall", "drop"] and [f.kind for f in sensor] == ["noisy"]


@pytest.mark.parametrize(("spec", "words"), [
    ("gain:1", "ROW,COL"),
    ("gain=x:1,1", "numbers"),
    ("warp:1,1", "is not one of"),
    ("gain=-1:1,1", "value must be in"),
    ("dead=rail:1,1~3", "slow onset"),
    ("noisy:1,1@2", "period"),
    ("intermittent=2:1,1", "value must be in"),
])
def test_a_bad_fault_is_one_line_naming_it(spec, words):
    with pytest.raises(InvalidValueError, match=words):
        parse_fault(spec)


def test_a_fault_outside_the_array_or_of_a_film_it_lacks_is_refused():
    info = default_info(4, 3)
    with pytest.raises(InvalidValueError, match="outside the 4x3 array"):
        SensorFault.parse("dead:4,0").check(info)
    with pytest.raises(InvalidValueError, match="film 'force'"):
        SensorFault.parse("dead:0,0,force").check(info)


def test_dead_stuck_and_gain_do_what_they_say_from_their_onset():
    got, clean = frames("dead:1,1,total+1", "dead=rail:2,0", "stuck:3,2,rigid+0.5", "gain=0.5:0,1,rigid")
    before, after = slice(0, 1000), slice(1000, None)
    assert np.array_equal(got[before, 1, 1, 1], clean[before, 1, 1, 1]) and (got[after, 1, 1, 1] == 0).all()
    assert np.array_equal(got[:, 1, 1, 0], clean[:, 1, 1, 0])  # the other film is untouched
    assert (got[:, 2, 0] == RAIL_COUNT).all()
    assert (got[500:, 3, 2, 0] == clean[500, 3, 2, 0]).all()  # held at what it read at the onset
    assert np.abs(got[:, 0, 1, 0] - 0.5 * clean[:, 0, 1, 0]).max() <= 0.5
    untouched = np.ones(clean.shape[1:3], bool)
    untouched[[1, 2, 3, 0], [1, 0, 2, 1]] = False
    assert np.array_equal(got[:, untouched], clean[:, untouched])


def test_a_slow_onset_grows_the_fault_over_its_ramp():
    got, clean = frames("gain=2:1,2,total+1~2")
    ratio = got[:, 1, 2, 1] / clean[:, 1, 2, 1]
    t = np.arange(4000) / RATE
    expect = 1 + np.clip((t - 1) / 2, 0, 1)
    assert np.abs(ratio - expect).max() < 0.01


def test_noise_drift_and_crosstalk():
    got, clean = frames("noisy=8:0,0", "drift=3:1,0,rigid+1", "crosstalk=0.25:2,2,total", seed=4)
    extra = got[:, 0, 0] - clean[:, 0, 0]
    assert 7.0 < extra.std() < 9.0
    t = np.arange(4000) / RATE
    assert np.abs(got[:, 1, 0, 0] - clean[:, 1, 0, 0] - 3 * np.maximum(t - 1, 0)).max() <= 0.5
    # the last column takes its neighbour across the jaw from the column before it
    assert np.abs(got[:, 2, 2, 1] - clean[:, 2, 2, 1] - 0.25 * clean[:, 2, 1, 1]).max() <= 0.5


def test_intermittent_drops_out_for_its_fraction_once_a_period_and_is_seeded():
    got, clean = frames("intermittent=0.25:1,1,rigid@0.5", n=20000, seed=7, chunks=(333, 1000, 77))
    out = got[:, 1, 1, 0] == 0
    assert abs(out.mean() - 0.25) < 0.02
    starts = np.flatnonzero(np.diff(out.astype(int)) == 1)
    assert 35 <= len(starts) <= 41  # one dropout a period (two adjacent ones may merge)
    again, _ = frames("intermittent=0.25:1,1,rigid@0.5", n=20000, seed=7, chunks=(4000,))
    assert np.array_equal(got, again)  # the same seed, however the frames are asked for
    other, _ = frames("intermittent=0.25:1,1,rigid@0.5", n=20000, seed=8)
    assert not np.array_equal(got, other)
