"""Regression: the pipeline's maps do not depend on how the stream is cut (blocks shorter than a hop)."""

import numpy as np
import pytest

from devices.emulator import SyntheticGenerator, default_info
from devices.types import FrameBlock
from feedback.pipeline import Pipeline


@pytest.fixture(scope="module")
def stream():
    info = default_info()
    n = 1500
    counts = SyntheticGenerator(info, seed=2).generate(n)
    seq = np.arange(n, dtype=np.uint32)
    return FrameBlock(info, counts, seq, seq.astype(np.uint64) * 1000, seq / 1000.0)


def _maps(block, cuts):
    p = Pipeline()
    out = []
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        out += p.process(block.slice(a, b))
    return out


@pytest.mark.parametrize("kind", ["single frames", "7 frames", "random"])
def test_small_blocks_give_the_same_maps_as_one_block(stream, kind):
    n = len(stream)
    if kind == "single frames":
        cuts = list(range(n + 1))
    elif kind == "7 frames":
        cuts = [*range(0, n, 7), n]
    else:
        cuts = sorted({0, n, *np.random.default_rng(5).integers(1, n, 80).tolist()})
    ref = _maps(stream, [0, n])
    got = _maps(stream, cuts)
    assert len(got) == len(ref) > 0
    for g, r in zip(got, ref, strict=True):
        assert g.t_s == r.t_s and g.device_time_s == r.device_time_s
        assert np.array_equal(g.flag, r.flag)
        assert np.array_equal(g.modulus_kpa, r.modulus_kpa, equal_nan=True)
