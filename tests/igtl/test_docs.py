"""docs/igtl.md's worked IMAGE example is what the encoder writes (so the page stays true)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from devices.igtl.framing import image_body, pack_message, timestamp_field
from feedback.device_config import DEFAULT_DEVICE, load_device_config
from tests.igtl.igtl_client import parse_stream, read_image

DOC = Path(__file__).resolve().parents[2] / "docs" / "igtl.md"


def test_the_worked_image_header_is_the_encoders():
    text = DOC.read_text()
    block = re.search(r"<!-- igtl-image-example -->\n```\n(.*?)```", text, re.S).group(1)
    documented = bytes.fromhex("".join(line.split("#")[0] for line in block.splitlines()))
    info = load_device_config(DEFAULT_DEVICE).info
    assert (info.rows, info.cols, info.pitch_mm) == (16, 8, 1.0)  # the page's "shipped sensor"
    grid = np.full((16, 8), np.nan, dtype=np.float32)
    grid[2, 3] = 42.0
    message = pack_message("IMAGE", "PalpateMap", image_body(grid, info.pitch_mm),
                           timestamp=timestamp_field(1767225600.5))  # 2026-01-01 00:00:00.5 UTC
    assert len(documented) == 58 + 72
    assert documented.hex(" ") == message[:130].hex(" ")
    # and the bytes the text points at
    assert message[206:210].hex(" ") == "42 28 00 00" and "at byte\n206: `42 28 00 00`" in text
    assert message[130:134].hex(" ") == "7f c0 00 00"
    (parsed,), _ = parse_stream(message)
    assert parsed.timestamp_s == 1767225600.5
    np.testing.assert_array_equal(read_image(parsed.body).values[0], grid)
