"""Running a study: every log through ``study_log``, here or on Dask, one log per task.

One worker runs in this process without Dask. More start a ``LocalCluster`` of
worker processes on 127.0.0.1 (one thread each, no dashboard unless asked);
``scheduler`` uses an existing cluster whose workers see the same paths. The
results come back in the order of the logs given, whatever order the tasks
finish in, and each is what ``study_log`` returned in its process: plain
numbers, so identical to the serial run to the last digit.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from typing import Any

from app.commands._common import stop_on_signal
from app.study.session import study_log
from devices.errors import DeviceError

CONNECT_TIMEOUT_S = 5.0
WORKERS_TIMEOUT_S = 60.0

Progress = Callable[[float], None]


def run_study(paths: Sequence[str], *, workers: int = 1, scheduler: str | None = None,
              calibration: tuple[str, bytes] | None = None, dashboard: str | None = None,
              progress: Progress | None = None) -> list[dict[str, Any]]:
    """Per-log results, in the order of ``paths``."""
    paths = [str(p) for p in paths]
    if scheduler is None and workers <= 1:
        return _serial(paths, calibration, progress)
    from distributed import Client, LocalCluster

    cluster = None
    try:
        if scheduler is not None:
            from app.study.scheduler import check_scheduler

            address = check_scheduler(scheduler)  # one line, within seconds, for anything else
            try:
                client = Client(address, timeout=f"{CONNECT_TIMEOUT_S}s")
            except (OSError, TimeoutError) as exc:
                raise DeviceError(f"--scheduler {scheduler}: cannot connect "
                                  f"({' '.join(str(exc).split())})") from None
        else:
            # a Ctrl-C or kill while the cluster starts waits for it to be up, then stops it
            with stop_on_signal() as interrupted:
                cluster = LocalCluster(
                    n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                    dashboard_address=dashboard, silence_logs=logging.ERROR,
                    # without a dashboard the scheduler still serves /health on HTTP: on any free
                    # loopback port, not on 8787 (which another cluster may hold)
                    scheduler_kwargs=None if dashboard else {"dashboard_address": "127.0.0.1:0"})
            if interrupted.is_set():
                raise KeyboardInterrupt
            client = Client(cluster)
        with client:
            return _on_dask(client, paths, calibration, progress, scheduler)
    finally:
        if cluster is not None:
            cluster.close()


def _serial(paths, calibration, progress) -> list[dict[str, Any]]:
    out = []
    n = len(paths)
    for k, path in enumerate(paths):
        inner = None if progress is None else (lambda f, k=k: progress((k + f) / n))
        out.append(study_log(path, calibration, inner))
        if progress is not None:
            progress((k + 1) / n)
    return out


def _on_dask(client, paths, calibration, progress, scheduler) -> list[dict[str, Any]]:
    from distributed import as_completed

    try:
        client.wait_for_workers(1, timeout=WORKERS_TIMEOUT_S)
    except (TimeoutError, OSError):
        raise DeviceError(f"--scheduler {scheduler}: no worker joined within "
                          f"{WORKERS_TIMEOUT_S:g} s") from None
    futures = client.map(study_log, paths, calibration=calibration, pure=False)
    index = {f.key: k for k, f in enumerate(futures)}
    results: list[dict[str, Any] | None] = [None] * len(paths)
    for done, fut in enumerate(as_completed(futures), start=1):
        k = index[fut.key]
        try:
            results[k] = fut.result()
        except Exception as exc:  # noqa: BLE001 - a worker lost or a task it could not run
            text = " ".join((str(exc) or type(exc).__name__).split())
            results[k] = {"path": paths[k], "ok": False,
                          "error": f"{type(exc).__name__} on the cluster: {text}"}
        if progress is not None:
            progress(done / len(paths))
    return results  # type: ignore[return-value]
