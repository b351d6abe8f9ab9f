"""``bench_scale``'s stage line: the timed run is the pipeline's own code, put back as it was."""

from __future__ import annotations

from benchmarks.bench_scale import _stage_methods, measure_stages, stage_line


def test_the_stage_timing_times_every_stage_and_leaves_the_pipeline_as_it_was():
    methods = [(cls, name, vars(cls)[name]) for _label, cls, name in _stage_methods()]
    own, t_sum = measure_stages(4, 4, seconds=1.0)
    assert all(vars(cls)[name] is fn for cls, name, fn in methods)  # no wrapper left behind
    for stage in ("hop sums", "window", "regression", "reconstruction", "readings", "alerts", "maps",
                  "alerts.vessel", "alerts.stiff_spot"):
        assert own[stage] > 0, stage  # each one ran, inside the timed run
    assert own["the rest"] >= 0
    line = stage_line(4, 4, own, t_sum, 1.0)
    assert line.startswith("stages 4x4, ms per s of data (np.sum passes): hop sums ")
    assert "[overforce " in line and "vessel " in line
