"""A sensor's health over a stream of maps (feedback/health_log.py): each film's drift rate, read once settled."""

import numpy as np

from feedback.health_log import SETTLE_S, HealthLog


class _Map:
    def __init__(self, t_s, offsets):
        self.t_s = t_s
        self.offset_counts = offsets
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
