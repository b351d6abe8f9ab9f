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


def test_film_forward_matches_the_device_file_and_saturates():
    from feedback.conditioning import FilmForward
    from feedback.device_config import load_device_config

    dev = load_device_config()
    fwd = FilmForward(dev)
    f = np.zeros((3, 16, 8, 2))
    f[:, 0, 0] = [0.5, 1.0]  # a step at the first sample: the amplifier passes it whole
    f[:, 1, 1] = [50.0, 50.0]  # far beyond full scale
    c = fwd.counts(f)
    a = 2.0 / (2.0 + 1e-3)
    assert c.dtype == np.int16
    assert c[0, 0, 0, 0] == round(a * 0.5 * 5.776e-3 / 1e-6)
    assert c[0, 0, 0, 1] == round(a * 1.0 * 66.0e-3 / 1e-5)
    assert c[0, 1, 1].tolist() == [32767, 32767]


def test_high_pass_with_a_time_constant_per_channel_is_each_channels_recursion_in_any_chopping():
    from scipy.signal import lfilter

    rng = np.random.default_rng(5)
    x = rng.standard_normal((2500, 3, 2)).cumsum(axis=0)
    tau = rng.uniform(0.011, 3.0, (3, 2))  # down to 11 samples: short chunks of the closed form
    hp = HighPass(tau, 1000.0, (3, 2))
    parts = []
    for a, b in ((0, 1), (1, 7), (7, 1300), (1300, 2500)):
        y = hp(x[a:b])
        parts.append(y.copy())
        y *= 1e6  # what a caller does with its output must not reach the filter's state
    got = np.concatenate(parts)
    for idx in np.ndindex(3, 2):
        a = tau[idx] / (tau[idx] + 1e-3)
        want = lfilter([a, -a], [1.0, -a], x[(slice(None), *idx)])
        np.testing.assert_allclose(got[(slice(None), *idx)], want, rtol=1e-9, atol=1e-9)
