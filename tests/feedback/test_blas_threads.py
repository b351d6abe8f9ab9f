"""The pipeline's BLAS on one thread (feedback/blas_threads.py): set inside, restored after, the same answers."""

from __future__ import annotations

import numpy as np
from threadpoolctl import ThreadpoolController, threadpool_limits

from feedback.blas_threads import OneBlasThread
from feedback.pipeline import Pipeline
from tests.feedback.test_signal_stage import DEV, _counts


def _blas_threads() -> list[int]:
    return [lib["num_threads"] for lib in ThreadpoolController().info() if lib["user_api"] == "blas"]


def test_one_thread_inside_and_the_counts_restored_after():
    with threadpool_limits(limits=2, user_api="blas"):
        before = _blas_threads()
        with OneBlasThread():
            assert set(_blas_threads()) == {1}
        assert _blas_threads() == before


def test_the_pipeline_runs_its_blocks_on_one_blas_thread(monkeypatch):
    seen = []
    pipe = Pipeline(DEV)
    original = pipe._process

    def spy(block):
        seen.append(_blas_threads())
        return original(block)

    monkeypatch.setattr(pipe, "_process", spy)
    with threadpool_limits(limits=2, user_api="blas"):
        before = _blas_threads()
        pipe.process(_counts()[:200])
        assert _blas_threads() == before
    assert seen and all(set(s) == {1} for s in seen)


def test_the_vessel_test_s_products_are_the_same_on_one_thread_as_on_two():
    """What would make one thread a change of answers, not of speed: BLAS splitting its sums by thread.
    (On a one-core machine both runs take one thread and this proves nothing.)"""
    rng = np.random.default_rng(5)
    bases, y = rng.normal(size=(48, 80)), rng.normal(size=(80, 4096))
    trend = np.linalg.qr(rng.normal(size=(80, 3)))[0]
    with threadpool_limits(limits=2, user_api="blas"):
        two = (bases @ y, trend @ (trend.T @ y))
    with OneBlasThread():
        one = (bases @ y, trend @ (trend.T @ y))
    for a, b in zip(one, two, strict=True):
        np.testing.assert_array_equal(a, b)
