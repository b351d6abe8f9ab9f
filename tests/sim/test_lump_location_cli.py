"""A buried lump beyond the jaw's edge, placed by the alert's ``location`` field, through the command line.

``palpate simulate`` of a disc 3 mm below a 6 kPa sheet 17 mm thick, its centre 2.7 mm beyond the last
row's taxel centres (a phantom no shipped file has); ``palpate analyze --json``, the log's alert events and
``palpate export --ros2``'s events are read back and each raised buried lump's centre is compared with
the disc's. What would catch a wrong answer: a field that is missing or null, the marked taxels' centroid
standing in for the fit (rows 12-15: more than 2 mm inwards, checked on the same alert's taxels), along
and across swapped or in taxel units on another pitch, a lump beyond the last row not said to be beyond it,
or the log and the bag carrying something else than analyze.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from devices.log import open_recording

PALPATE = str(Path(sys.executable).with_name("palpate"))
LUMP_MM, JAW_MM, ROWS, COLS, PITCH_MM = (30.4, 15.2), (20.2, 16.1), 16, 8, 1.0
# the disc's centre on the face's axes: mm along and across from the first taxel's centre
TRUE_MM = (LUMP_MM[0] - JAW_MM[0] + (ROWS - 1) / 2 * PITCH_MM, LUMP_MM[1] - JAW_MM[1] + (COLS - 1) / 2 * PITCH_MM)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("edge")
    ph = tmp / "edge.toml"
    ph.write_text('name = "edge"\nthickness_mm = 17.0\nsize_mm = [60.0, 30.0]\nmodulus_kpa = 6.0\n'
                  '[[inclusions]]\nshape = "disc"\n'
                  f"center_mm = [{LUMP_MM[0]}, {LUMP_MM[1]}]\nradius_mm = 3.5\nmodulus_kpa = 45.0\n"
                  "depth_mm = 3.0\nheight_mm = 3.0\n")
    log = tmp / "edge.mcap"
    subprocess.run([PALPATE, "simulate", "--tissue", str(ph), "--position-mm", *map(str, JAW_MM),
                    "--duration", "4", "--seed", "3", "--out", str(log)], check=True, capture_output=True)
    doc = json.loads(subprocess.run([PALPATE, "analyze", str(log), "--json"], check=True,
                                    capture_output=True, text=True).stdout)
    return tmp, log, doc


def _raised(alerts):
    return [a for a in alerts if a["kind"] == "buried_lump" and a["state"] == "raised"]


def test_the_buried_lump_beyond_the_last_row_is_placed_by_its_location_field(run):
    _tmp, _log, doc = run
    raised = _raised(doc["alerts"])
    assert raised, [a["message"] for a in doc["alerts"]]
    for a in raised:
        where = a["location"]
        assert set(where) == {"row", "col", "along_mm", "across_mm", "sd_mm", "beyond_edge", "centroid_fallback"}
        error_mm = float(np.hypot(where["along_mm"] - TRUE_MM[0], where["across_mm"] - TRUE_MM[1]))
        assert error_mm <= 2.0, (where, TRUE_MM)
        assert where["beyond_edge"] == "row 15" and where["centroid_fallback"] is False, where
        assert where["row"] == pytest.approx(where["along_mm"] / PITCH_MM) and where["row"] > ROWS - 1 + 0.5
        assert 0.0 < where["sd_mm"] <= 2.0 and error_mm <= 3.0 * where["sd_mm"], where
        # the message says the same centre
        assert f"centred at row {where['row']:.1f}, col {where['col']:.1f}" in a["message"], a["message"]
        # the marked taxels' centroid, the old estimate, misses by more than 2 mm: the field is the fit
        rows, cols = np.array(a["taxels"]).T
        assert np.hypot(rows.mean() * PITCH_MM - TRUE_MM[0], cols.mean() * PITCH_MM - TRUE_MM[1]) > 2.0
    assert all(a["location"] is None for a in doc["alerts"] if a["state"] == "cleared")


def test_the_log_and_the_ros2_export_carry_the_same_location(run):
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    tmp, log, doc = run
    want = [a["location"] for a in _raised(doc["alerts"])]
    with open_recording(log) as rec:
        logged = [e.data["location"] for e in rec.events
                  if e.kind == "alert" and e.data["alert"] == "buried_lump" and e.data["state"] == "raised"]
    assert logged == want
    bag = tmp / "bag"
    subprocess.run([PALPATE, "export", str(log), "--ros2", str(bag)], check=True, capture_output=True)
    store = get_typestore(Stores.ROS2_HUMBLE)
    with Reader(bag) as reader:
        events = [json.loads(store.deserialize_cdr(raw, c.msgtype).data) for c, _t, raw in reader.messages()
                  if c.topic == "/palpate/events"]
    # the edges the export's pipeline made (``active``) and the log's own alert events (``state``)
    made = [e["location"] for e in events if e.get("alert") == "buried_lump" and e.get("active") is True]
    copied = [e["location"] for e in events if e.get("alert") == "buried_lump" and e.get("state") == "raised"]
    assert made == want and copied == want
