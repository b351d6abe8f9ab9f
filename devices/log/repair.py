"""Repair: rewrite a torn or damaged log as a complete MCAP file, saying what was lost.

The new file holds every record that can still be read, in log-time order:
the header, the same schemas and channels, every metadata record and intact
attachment, every message of every readable chunk (same log and publish times,
same sequence numbers), and for each loss a ``repair`` event at the place of
the lost frames saying how many and why. It is closed like any log (summary,
chunk indexes, statistics, a data-section CRC, a ``palpate.summary`` counting
the frames it holds) and carries ``palpate.repair`` metadata: where it came
from and what was lost. Any MCAP reader reads it whole. The log repaired is
only read, never written.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from devices.log.chunks import DamagedChunk, message_topic
from devices.log.format import (
    EVENT_SCHEMA,
    EVENT_SCHEMA_NAME,
    EVENTS_TOPIC,
    FRAME_SCHEMA_NAME,
    FRAMES_TOPIC,
    REPAIR_METADATA,
    SUMMARY_METADATA,
    GapCounter,
    event_bytes,
    frame_schema_of,
    stats_from_summary,
)
from devices.log.reader import Recording
from devices.log.writer import summary_metadata, utc_iso
from devices.version import software_version

REPAIR_EVENT = "repair"


@dataclass(frozen=True)
class RepairResult:
    path: Path
    frames: int  # frames in the repaired log
    lost_frames: int
    lost_frames_exact: bool
    damaged_chunks: int
    events: int


def repair_log(rec: Recording, out: str | Path) -> RepairResult:
    """Write the readable content of ``rec`` to ``out`` as a complete log (``out`` is written over:
    the caller names a new or temporary file, see ``devices.outpath.atomic_output``)."""
    from mcap.records import Message
    from mcap.writer import CompressionType, Writer

    check = rec.integrity()
    index = rec.index
    version = software_version()
    with open(out, "wb") as f:
        w = Writer(f, chunk_size=256 * 1024, compression=CompressionType.ZSTD, enable_data_crcs=True)
        header = index.header
        w.start(profile=header.profile if header else "",
                library=header.library if header and header.library else f"palpate {version}")
        schema_ids = {sid: w.register_schema(s.name, s.encoding, s.data)
                      for sid, s in sorted(index.schemas.items())}
        channel_ids = {cid: w.register_channel(ch.topic, ch.message_encoding,
                                               schema_ids.get(ch.schema_id, 0), dict(ch.metadata))
                       for cid, ch in sorted(index.channels.items())}
        by_topic = {index.channels[cid].topic: new for cid, new in channel_ids.items()}
        if EVENTS_TOPIC not in by_topic:  # its channel record was lost with a damaged chunk
            by_topic[EVENTS_TOPIC] = w.register_channel(
                EVENTS_TOPIC, "json", w.register_schema(EVENT_SCHEMA_NAME, "jsonschema", EVENT_SCHEMA.encode()))
        for name, meta in index.metadata.items():
            if name not in (SUMMARY_METADATA, REPAIR_METADATA):
                w.add_metadata(name, dict(meta))
        for att in index.attachments.values():
            w.add_attachment(att.create_time, att.log_time, att.name, att.media_type, att.data)

        pending = sorted(check.losses, key=lambda x: x.time_s)
        gaps = GapCounter(rec.info.sample_rate_hz)
        frames = events = 0
        last_ns = rec.first_ns

        def loss_events(until_ns: float) -> None:
            nonlocal events
            while pending and rec.first_ns + pending[0].time_s * 1e9 <= until_ns:
                x = pending.pop(0)
                log_ns = int(rec.first_ns + x.time_s * 1e9)
                text = f"{x.frames}{'' if x.exact else ' or more'} frames lost: {x.why}"
                w.add_message(by_topic[EVENTS_TOPIC], log_ns, event_bytes(
                    REPAIR_EVENT, text, x.time_s, {"lost_frames": x.frames, "exact": x.exact,
                                                   "why": x.why}), log_ns)
                events += 1

        for i in range(rec.chunk_count):
            try:
                records = rec.chunk_records(i)
            except DamagedChunk:
                continue
            cf = rec.chunk(i)
            if len(cf.time_ns):
                loss_events(int(cf.time_ns[0]))
                gaps.feed(cf.time_s)
                frames += len(cf.time_ns)
                last_ns = max(last_ns, int(cf.time_ns[-1]))
            for r in records:
                if isinstance(r, Message):
                    topic = message_topic(index, r, rec.info)
                    if topic == FRAMES_TOPIC and topic not in by_topic:
                        # its channel record was lost: the schema of the format its bytes are in
                        by_topic[topic] = w.register_channel(topic, "ros1", w.register_schema(
                            FRAME_SCHEMA_NAME, "ros1msg", frame_schema_of(r.data).encode()))
                    new = by_topic.get(topic) if topic else None
                    if new is None:
                        new = channel_ids.get(r.channel_id)
                    if new is not None:
                        w.add_message(new, r.log_time, r.data, r.publish_time, r.sequence)
                        events += topic == EVENTS_TOPIC
        if pending:  # losses after the last frame read: the end of the log
            last_ns = max(last_ns, int(rec.first_ns + pending[-1].time_s * 1e9))
        loss_events(float("inf"))
        lost = check.lost_frames
        end_s = (last_ns - rec.first_ns) / 1e9
        summary = f"repaired by palpate {version}: {frames} frames kept, {lost}" \
                  f"{'' if check.lost_frames_exact else ' or more'} lost"
        if check.unknown:
            summary += f"; {check.unknown}"
        w.add_message(by_topic[EVENTS_TOPIC], last_ns, event_bytes(
            REPAIR_EVENT, summary, end_s, {"lost_frames": lost, "exact": check.lost_frames_exact,
                                           "damaged_chunks": check.damaged_chunks}), last_ns)
        events += 1
        old = rec.summary_meta
        stats = stats_from_summary(frames, {k: _int(v) for k, v in old.items()})
        w.add_metadata(SUMMARY_METADATA, summary_metadata(
            frames=frames, duration_s=end_s + 1.0 / rec.info.sample_rate_hz if frames else 0.0,
            first_frame_unix_ns=rec.first_ns, gaps=gaps, stats=stats,
            stop_reason=old.get("stop_reason") or "not closed (repaired)"))
        w.add_metadata(REPAIR_METADATA, {
            "repaired_from": str(rec.path.absolute()), "repaired_utc": utc_iso(time.time_ns()),
            "software": f"palpate {version}", "lost_frames": str(lost),
            "lost_frames_exact": "true" if check.lost_frames_exact else "false",
            "damaged_chunks": str(check.damaged_chunks), "lost_bytes": str(check.lost_bytes),
            "original_complete": "true" if rec.complete else "false", "unknown": check.unknown,
        })
        w.finish()
    return RepairResult(Path(out), frames, lost, check.lost_frames_exact, check.damaged_chunks, events)


def _int(text: str | None) -> int:
    try:
        return int(text) if text is not None else 0
    except ValueError:
        return 0
