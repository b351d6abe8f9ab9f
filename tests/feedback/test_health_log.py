"""A sensor's health over a stream of maps (feedback/health_log.py): each film's drift rate, read once settled."""

import numpy as np

from feedback.health_log import SETTLE_S, HealthLog


class _Map:
    def __init__(self, t_s, offsets, applied=None):
        self.t_s = t_s
        self.offset_counts = offsets
        self.drift_offset_counts = np.zeros_like(offsets) if applied is None else applied
        self.sensor_fault = np.zeros(offsets.shape[1:], np.int8)
        self.sensor_fault_films = np.zeros(offsets.shape[1:], np.int8)


def test_each_films_drift_is_its_offsets_trend_once_settled_per_taxel():
    log = HealthLog(3, 2, 2)
    for t in np.arange(0.0, 60.0, 0.5):
        off = np.zeros((2, 3, 2))
        off[1, 2, 1] = 3.0 * t  # a total film drifting 3 counts/s from the start
        off[0, 0, 0] = 500.0 if t < SETTLE_S else 40.0  # a settling release tail: a step, no trend
        off[0, 1, 1] = np.nan if t < 45 else 1.0  # tracked only from 45 s: too short to say
        log.add(_Map(float(t), off))
    rate = log.drift_counts_per_s()
    assert np.isclose(rate[1, 2, 1], 3.0) and rate[0, 0, 0] == 0.0 and np.isnan(rate[0, 1, 1])
    by_film = log.drift_by_film()
    assert by_film["total"] == {"max_counts_per_min": 180.0, "taxel": "r2c1", "median_counts_per_min": 0.0,
                                "taxels": 6}
    assert by_film["rigid"]["taxels"] == 5 and by_film["rigid"]["max_counts_per_min"] == 0.0
    assert log.summary()["max_drift_counts_per_s"] == 3.0


def test_the_drift_offsets_applied_are_kept_per_taxel_and_film():
    log = HealthLog(3, 2, 2)
    for t, applied in ((0.0, 0.0), (1.0, 40.0), (2.0, -130.0), (3.0, -90.0)):
        a = np.zeros((2, 3, 2))
        a[1, 2, 1] = applied
        log.add(_Map(t, np.zeros((2, 3, 2)), a))
    got = log.taxel(2, 1)["drift_offset_counts"]
    assert got["total"] == {"largest_counts": -130.0, "last_counts": -90.0, "first_s": 1.0}
    assert got["rigid"] == {"largest_counts": 0.0, "last_counts": 0.0, "first_s": None}
    assert log.taxel(0, 0)["drift_offset_counts"]["total"]["first_s"] is None
    s = log.summary()["drift_compensated"]
    assert [t["name"] for t in s] == ["r2c1"] and s[0]["films"] == got
