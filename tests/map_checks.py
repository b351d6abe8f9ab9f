"""One check shared by the tests of every output that carries the map (OpenIGTLink, ROS 2 bags)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest


def assert_medians_are_analyze(grids: np.ndarray, analysis: dict) -> None:
    """Each taxel's median over ``grids`` (maps, rows, cols: kPa, -inf / +inf out of range, NaN none)
    is what ``palpate analyze --json`` reports for it, and most taxels have a reading."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a taxel that never had a reading
        median = np.nanmedian(grids, axis=0)
    for t in analysis["taxels"]:
        value = median[t["row"], t["col"]]
        if t["modulus_kpa"] is not None:
            assert value == pytest.approx(t["modulus_kpa"], rel=1e-5), t
        elif t["flag"] == "softer than measurable":
            assert value == -np.inf, t
        elif t["flag"] == "stiffer than measurable":
            assert value == np.inf, t
        else:
            assert np.isnan(value), t
    assert sum(t["modulus_kpa"] is not None for t in analysis["taxels"]) > len(analysis["taxels"]) // 2
