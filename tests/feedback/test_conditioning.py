"""The charge-amplifier model: forward high-pass against its closed form, and its inverse."""

import math

import numpy as np

from feedback.conditioning import HighPass, InverseHighPass


def test_step_decays_with_tau():
    hp = HighPass(2.0, 1000.0, (1,))
    y = hp(np.ones((4000, 1)))[:, 0]
    t = np.arange(4000) / 1000.0
    assert np.allclose(y, np.exp(-t / 2.0), atol=2e-3)


def test_inverse_recovers_force_and_is_block_invariant():
    rng = np.random.default_rng(3)
    f = np.cumsum(rng.normal(size=(3000, 2, 3)), axis=0) * 0.01
    v = HighPass(0.5, 1000.0, (2, 3))(f)
    whole = InverseHighPass(0.5, 1000.0, (2, 3))(v)
    assert np.allclose(whole, f, atol=1e-9)
    inv = InverseHighPass(0.5, 1000.0, (2, 3))
    pieces = np.concatenate([inv(v[a:a + 7]) for a in range(0, 3000, 7)])
    assert np.allclose(pieces, whole, atol=1e-12)


def test_leak_relaxes_a_held_force():
    v = HighPass(2.0, 1000.0, (1,))(np.ones((10000, 1)))
    x = InverseHighPass(2.0, 1000.0, (1,), leak_s=20.0)(v)[:, 0]
    assert x[-1] < 1.0 and abs(x[-1] - math.exp(-10.0 / 20.0)) < 0.05
