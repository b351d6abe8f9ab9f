"""What the docs say the program emits is what it emits: alert kinds, log event fields, LSL events.

The docs are parsed (each table row's backticked names outside parentheses are its fields) and
compared with a real session's log and LSL events: a simulated grasp over the liver's tumour
(stiff-spot alerts), an outage, a STATUS packet, a marker at a set time, a setting changed, a
recording started again, and a session's trial and operator. docs/lsl.md listed an alert kind
(``hard_inclusion``) that no longer existed; a doc row that names a field the program does not
write, or misses one it does, fails here.
"""

from __future__ import annotations

import re
import time
from pathlib import Path

import numpy as np
import pytest

from app.backend import Backend
from app.session import Session
from devices.log import open_recording
from devices.threaded_source import ThreadedSource
from devices.types import SourceState, StatusMessage
from feedback.alerts import alert_kinds
from feedback.types import AlertLocation
from sim.forward import TissueSimulator
from sim.phantoms import load_phantom
from sim.source import generated_block

DOCS = Path(__file__).resolve().parents[2] / "docs"
KINDS = [k.name for k in alert_kinds()]


def kind_lists(text: str) -> list[list[str]]:
    """Every run of backticked names that is a list of alert kinds (it names ``overforce``)."""
    runs = re.findall(r"((?:`[a-z_]+`(?:, )?){3,})", text)
    return [re.findall(r"`([a-z_]+)`", r) for r in runs if "`overforce`" in r]


@pytest.mark.parametrize("doc", ["lsl.md", "recording.md", "cli.md", "pipeline.md"])
def test_every_list_of_alert_kinds_is_the_registry(doc):
    lists = kind_lists((DOCS / doc).read_text())
    assert lists, f"{doc} lists no alert kinds any more: update this test"
    for names in lists:
        assert names == KINDS, (doc, names)


LOCATION_KEYS = set(AlertLocation(1.0, 2.0, 1.0, 2.0, 0.7, "row 15", False).as_dict())


@pytest.mark.parametrize("doc", ["recording.md", "cli.md", "pipeline.md"])
def test_the_documented_alert_location_fields_are_the_ones_written(doc):
    """A buried lump's raised edge carries ``location``; each doc that lists its fields lists these."""
    text = (DOCS / doc).read_text()
    listed = [m for m in re.findall(r'`\{("row"[^}]*)\}`', text) if "along_mm" in m]
    listed += re.findall(r"`row`, `col`.*?`centroid_fallback`", text, re.S)
    assert listed, f"{doc} no longer lists the alert location's fields: update this test"
    for names in listed:
        assert set(re.findall(r'[`"]([a-z_]+)[`"]', names)) == LOCATION_KEYS, (doc, names)


def table_fields(text: str, heading: str) -> dict[str, set[str]]:
    """kind -> the fields its row names (backticked, outside parentheses), in the table under
    ``heading``."""
    section = text.split(heading, 1)[1]
    out = {}
    for line in section.splitlines()[1:]:
        if line.startswith("#"):
            break
        m = re.match(r"\| `([a-z_]+)` \| (.*) \|\s*$", line)
        if not m:
            continue
        cell, depth, flat = m.group(2), 0, []
        for ch in cell:  # drop what is in parentheses: values and remarks, not fields
            depth += ch == "("
            if depth == 0:
                flat.append(ch)
            depth -= ch == ")" and depth > 0
        out[m.group(1)] = set(re.findall(r"`([a-z_]+)`", "".join(flat)))
    return out


class ScriptedSensor(ThreadedSource):
    """A simulated grasp over the tumour, paced, with a stall and a STATUS packet at set times."""

    def __init__(self) -> None:
        sim = TissueSimulator(load_phantom("liver-with-tumour"), seed=3, position_mm=(20.0, 12.0))
        super().__init__(max_queued_frames=100_000, info=sim.info)
        self.sim = sim

    def _run(self) -> None:
        self._set_state(SourceState.STREAMING, "streaming")
        t0 = time.monotonic()
        for k in range(400):  # 4 s of 10 ms blocks
            if self._stopping.is_set():
                return
            if k == 150:
                self._set_state(SourceState.STALLED, "no valid packet for 250 ms")
                self._stopping.wait(0.3)
                self._set_state(SourceState.STREAMING, "packets arriving")
            if k == 200:
                self._push_status(StatusMessage(1, "over-range", 2_000_000, time.monotonic()))
            counts = self.sim.generate(10)
            self._stopping.wait(max(t0 + (k + 1) * 0.01 - time.monotonic(), 0.0))
            self._push(generated_block(self.sim, counts, k * 10, time.monotonic()))


@pytest.fixture(scope="module")
def day(tmp_path_factory):
    """Two logs of one session and the LSL events it published: everything a session writes."""
    from app.lsl_publish import LslPublisher

    tmp = tmp_path_factory.mktemp("docs")
    backend = Backend(record_dir=tmp, seed=1)
    s = Session(ScriptedSensor(), backend.make_pipeline, label="docs", files=backend.files)
    published: list[dict] = []
    publisher = LslPublisher(source_label=f"docs-{tmp.name}")
    real_event = publisher.event
    publisher.event = lambda payload, t=None: (published.append(payload), real_event(payload, t))[1]
    s.settings = {"overforce_threshold_n": 12.0}
    s.start_publishing(publisher)
    s.start()
    s.start_recording(backend.make_recorder(s, session_data={"trial": "T", "operator": "ann"}))
    logs = []
    end = time.monotonic() + 60
    while s.state is not SourceState.STOPPED and time.monotonic() < end:
        s.poll(0.02)
        if s.frames_read >= 500 and not published_marker(published):
            s.add_marker("probe on the tumour", t_s=0.5)
            s.select((9, 4))
        if s.frames_read >= 1000 and "overforce_threshold_n" in s.settings and s.settings["overforce_threshold_n"] == 12.0:
            s.pipeline.set_overforce_threshold(4.0)
            s.note_setting("overforce_threshold_n", 4.0, "overforce threshold set to 4 N")
        if s.frames_read >= 3000 and len(logs) == 0:
            logs.append(s.stop_recording().path)
            s.start_recording(backend.make_recorder(s))
        if s.frames_read >= 4000:
            break
    s.stop()
    logs.append(s.last_recording.path)
    events = []
    for path in logs:
        with open_recording(path) as rec:
            events.extend(rec.events)
    return events, published


def published_marker(published) -> bool:
    return any(p["kind"] == "marker" for p in published)


def test_the_log_event_fields_are_the_documented_ones(day):
    events, _ = day
    documented = table_fields((DOCS / "recording.md").read_text(), "### Event messages")
    written: dict[str, set[str]] = {}
    for e in events:
        written.setdefault(e.kind, set()).update(e.data)
    assert set(written) >= {"alert", "state", "status", "marker", "setting", "recording", "session"}, written
    for kind, keys in written.items():
        assert kind in documented, f"the log has {kind!r} events docs/recording.md does not list"
        assert keys <= documented[kind], (kind, keys - documented[kind])
    always = {"alert", "state", "status", "setting", "recording"}  # every field, every time
    for kind in always:
        assert documented[kind] - {"text"} == written[kind], (kind, documented[kind] ^ written[kind])
    alerts = {e.data["alert"] for e in events if e.kind == "alert"}
    assert alerts and alerts <= set(KINDS)
    assert {e.data["state"] for e in events if e.kind == "alert"} <= {"raised", "cleared"}


def test_the_lsl_event_fields_are_the_documented_ones(day):
    _, published = day
    documented = table_fields((DOCS / "lsl.md").read_text(), "**Events**")
    seen: dict[str, set[str]] = {}
    for p in published:
        seen.setdefault(p["kind"], set()).update(set(p) - {"kind"})
    assert set(seen) >= {"alert", "marker", "selection", "setting"}, seen
    for kind, keys in seen.items():
        assert kind in documented, f"an LSL {kind!r} event docs/lsl.md does not list"
        assert keys <= documented[kind], (kind, keys - documented[kind])
    assert documented["alert"] == seen["alert"], documented["alert"] ^ seen["alert"]
    assert {p["alert"] for p in published if p["kind"] == "alert"} <= set(KINDS)
    assert np.all([isinstance(p["active"], bool) for p in published if p["kind"] == "alert"])
