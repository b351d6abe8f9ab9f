"""A repeating grasp's steady state, once: the frames ``palpate emulate`` streams for ever (``devices.frame_cycle``).

A grasp that repeats every ``period_s`` (a whole number of frames) on tissue
that does not pulse gives film voltages that repeat too, once the charge
amplifier and the tissue's relaxation have forgotten how the stream began.
``periodic_film_counts`` computes that one period exactly (the high-passes'
periodic states in closed form, ``feedback.conditioning.periodic_high_pass``),
in chunks, so that a 64x64 period of 2.8 s never exists in float64 at once.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

import numpy as np

from feedback.conditioning import HighPass, periodic_high_pass


def periodic_film_counts(jaw_force_n: np.ndarray, film_forces: Callable[[int, int, np.ndarray], np.ndarray],
                         relaxation: tuple[tuple[float, float, np.ndarray], ...], film_tau_s: np.ndarray,
                         rate_hz: float, counts_per_n: np.ndarray, chunk: int = 256) -> Iterator[np.ndarray]:
    """Noise-free counts (float32) of one period of a repeating grasp, ``chunk`` frames at a time.

    ``jaw_force_n`` is one period of the jaw force; ``film_forces(start, stop,
    force)`` the films' quasi-static forces (N) at frames ``start:stop`` of it;
    ``relaxation`` one ``(g, tau_s, extra)`` per Prony branch, ``extra`` the
    film forces per newton of the branch's high-passed jaw force; ``counts_per_n``
    each film's counts per newton (sensitivity over the ADC step).
    """
    frames = int(jaw_force_n.size)
    branches = [np.concatenate(list(periodic_high_pass(lambda tau=tau: HighPass(tau, rate_hz, ()),
                                                       lambda s, e: jaw_force_n[s:e], frames)))
                for _g, tau, _extra in relaxation]

    def forces(start: int, stop: int) -> np.ndarray:
        out = film_forces(start, stop, jaw_force_n[start:stop])
        for hp, (_g, _tau, extra) in zip(branches, relaxation, strict=True):
            out = out + hp[start:stop, None, None, None] * extra
        return out

    for y in periodic_high_pass(lambda: HighPass(film_tau_s, rate_hz, film_tau_s.shape), forces, frames, chunk):
        y *= counts_per_n
        yield y.astype(np.float32)
