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


def test_the_call_count_counts_every_stage_and_leaves_the_pipeline_as_it_was():
    import sys

    from benchmarks.bench_scale import calls_line, measure_calls

    methods = [(cls, name, vars(cls)[name]) for _label, cls, name in _stage_methods()]
    small, large = measure_calls(4, 4, seconds=1.0)
    assert all(vars(cls)[name] is fn for cls, name, fn in methods) and sys.getprofile() is None
    for stage in ("hop sums", "window", "regression", "readings", "alerts", "maps", "health", "contrast"):
        assert small[stage] > 0 and large[stage] > 0, stage
        assert small[stage] >= large[stage], stage  # one hop a call spreads nothing
    # the compiled health checks: a handful of calls a hop where the numpy statement made about 400
    assert small["health"] < 40
    line = calls_line(4, 4, [small, large], (25, 1000))
    assert line.startswith("calls 4x4 per hop in 25-frame blocks (1000-frame blocks), sys.setprofile: hop sums ")
    assert "[overforce " in line
