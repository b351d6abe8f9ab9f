"""Devices of any array shape for the benchmarks: the shipped device file's films on rows x cols."""

from __future__ import annotations

import re
from dataclasses import replace
from pathlib import Path


def device_of_shape(rows: int, cols: int):
    """The shipped device file's films, amplifier and sensor on a rows x cols array (a DeviceConfig)."""
    from feedback.device_config import load_device_config

    dev = load_device_config()
    info = replace(dev.info, rows=rows, cols=cols, device_id=f"bench-{rows}x{cols}")
    return replace(dev, info=info, rigid_mv_per_n=float(dev.rigid_mv_per_n.mean()),
                   total_mv_per_n=float(dev.total_mv_per_n.mean()))


def write_device_file(path: Path, rows: int, cols: int, sample_rate_hz: float | None = None) -> Path:
    """The shipped device file with rows and cols (and the rate) replaced, written to ``path`` (what a user would write)."""
    from feedback.device_config import DEFAULT_DEVICE, load_device_config

    text = DEFAULT_DEVICE.read_text(encoding="utf-8")
    changes = [("rows", rows), ("cols", cols)]
    if sample_rate_hz is not None:
        changes.append(("sample_rate_hz", float(sample_rate_hz)))
    for key, value in changes:
        text, n = re.subn(rf"(?m)^{key}\s*=\s*[\d.]+", f"{key} = {value}", text)
        assert n == 1, f"the shipped device file has no single '{key} =' line"
    text = re.sub(r'(?m)^id\s*=\s*"[^"]*"', f'id = "bench-{rows}x{cols}"', text)
    path.write_text(text, encoding="utf-8")
    dev = load_device_config(path)  # it must read back as that shape
    assert (dev.rows, dev.cols) == (rows, cols)
    return path
