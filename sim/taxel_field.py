"""What the jaw touches at one position: taxel centres on the tissue, coverage and modulus."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from devices.types import DeviceInfo
from sim.phantoms import OUTSIDE, Phantom


def taxel_positions_mm(info: DeviceInfo, x_mm: float, y_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Tissue coordinates of every taxel centre, each ``(rows, cols)``, for a jaw centred at (x, y)."""
    r = np.arange(info.rows, dtype=float)[:, None]
    c = np.arange(info.cols, dtype=float)[None, :]
    x = x_mm + (r - (info.rows - 1) / 2.0) * info.pitch_mm
    y = y_mm + (c - (info.cols - 1) / 2.0) * info.pitch_mm
    return np.broadcast_to(x, (info.rows, info.cols)).copy(), np.broadcast_to(y, (info.rows, info.cols)).copy()


@dataclass(frozen=True)
class TaxelField:
    """What the jaw touches at one position: per-taxel coverage, static mean modulus, pulse terms."""

    coverage: np.ndarray  # (rows, cols) fraction of the footprint on tissue
    modulus_kpa: np.ndarray  # (rows, cols) mean over the on-tissue footprint, NaN where coverage is 0
    pulses: tuple[tuple[np.ndarray, float, float], ...]  # (weight (rows, cols), pulse_hz, pulse_kpa)


def taxel_field(phantom: Phantom, info: DeviceInfo, x_mm: float, y_mm: float, supersample: int) -> TaxelField:
    xc, yc = taxel_positions_mm(info, x_mm, y_mm)
    offsets = ((np.arange(supersample) + 0.5) / supersample - 0.5) * info.pitch_mm
    xs = xc[:, :, None, None] + offsets[:, None]
    ys = yc[:, :, None, None] + offsets[None, :]
    index = phantom.paint(xs, ys).reshape(info.rows, info.cols, -1)
    on = index != OUTSIDE
    n_on = on.sum(axis=2)
    coverage = n_on / index.shape[2]
    table = np.array([inc.modulus_kpa for inc in phantom.inclusions] + [0.0, phantom.modulus_kpa])
    values = table[index]  # BACKGROUND (-1) -> background modulus, OUTSIDE (-2) -> 0
    with np.errstate(invalid="ignore", divide="ignore"):
        modulus = np.where(n_on > 0, values.sum(axis=2) / n_on, np.nan)
        pulses = tuple(
            ((index == i).sum(axis=2) / np.maximum(n_on, 1), inc.pulse_hz, inc.pulse_kpa)
            for i, inc in enumerate(phantom.inclusions)
            if inc.pulsing and (index == i).any()
        )
    return TaxelField(coverage, modulus, pulses)

