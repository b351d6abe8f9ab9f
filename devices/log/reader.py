"""``Recording``: an open log, read with the ``mcap`` library (``open_recording``).

A closed log is opened from its summary (``devices.log.index``); one without a
usable summary (a crash, damage) from the recovery scan (``devices.log.recovery``),
which then reads every chunk to count its frames. Chunks are read one at a
time (``chunk(i)``, four kept decoded) so a seek in an hour-long log costs one
chunk. ``integrity()`` says whether the log is intact and how many frames it
lost (``devices.log.integrity``): for a closed log one CRC pass over the data
section when the writer stored its CRC, chunk by chunk otherwise.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import mmap
import os
import zlib
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from devices.errors import FileFormatError
from devices.log.chunks import ChunkFrames, DamagedChunk, decode_chunk, decode_poses, read_records
from devices.log.format import (
    DEVICE_METADATA,
    EVENTS_TOPIC,
    FILES_METADATA,
    RECORDING_METADATA,
    REPAIR_METADATA,
    SUMMARY_METADATA,
    Attachment,
    Gap,
    GapCounter,
    LogEvent,
    device_from_metadata,
    stats_from_summary,
)
from devices.log.index import MAGIC, LogIndex, read_index
from devices.log.integrity import ChunkCheck, Integrity, Loss, account
from devices.log.poses import POSES_TOPIC, PoseTrack
from devices.log.recovery import scan
from devices.types import DeviceInfo, FrameBlock, SourceStats

_CRC_SLICE_BYTES = 4 << 20  # read, checked and released a slice at a time
_CACHED_CHUNKS = 4


class Recording:
    """An open log: its device, metadata, attachments, events, frames and integrity.

    ``complete`` is True when the writer closed the file (footer and summary
    check out); a log that is not complete was read in recovery mode.
    ``frames`` is the frames readable (the writer's count until ``integrity()``
    has run on a closed log; exact after it).
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        try:
            self._fh = open(self.path, "rb")  # noqa: SIM115
        except FileNotFoundError:
            raise FileFormatError(f"{self.path}: no such recording") from None
        except IsADirectoryError:
            raise FileFormatError(f"{self.path}: is a directory, not a recording") from None
        self._mm = None
        try:
            self.size = os.fstat(self._fh.fileno()).st_size
            if self.size == 0:
                raise FileFormatError(f"{self.path}: empty file (zero bytes), not a recording")
            self._mm = mmap.mmap(self._fh.fileno(), 0, access=mmap.ACCESS_READ)
            if self._mm[:8] != MAGIC:
                raise FileFormatError(f"{self.path}: not an MCAP recording (bad magic bytes)")
            self._open()
            self._release_map()
        except BaseException:
            self.close()
            raise

    def _open(self) -> None:
        index = read_index(self._mm)
        if index is None:
            index = scan(self._mm)
        elif not index.chunks and index.statistics is not None and index.statistics.message_count:
            index = scan(self._mm, LogIndex(closed=True, statistics=index.statistics,
                                            problems=index.problems))
        if not index.closed and self._mm[-len(MAGIC):] == MAGIC and len(self._mm) > 2 * len(MAGIC):
            index.problems.append("the summary section or footer is damaged: the log was indexed "
                                  "by a scan of its records")
        elif not index.closed and index.data_end is not None:
            index.problems.append("the file is cut short after its data section (summary or "
                                  "footer missing): the log was indexed by a scan of its records")
        self._index = index
        self.recording_meta = index.metadata.get(RECORDING_METADATA, {})
        self.summary_meta = index.metadata.get(SUMMARY_METADATA, {})
        self.complete = index.closed or bool(self.summary_meta)  # the writer wrote its summary
        self.repair_meta = index.metadata.get(REPAIR_METADATA, {})
        self.files_meta = index.metadata.get(FILES_METADATA, {})  # where the embedded files came from
        self.attachments: dict[str, Attachment] = index.attachments
        meta = index.metadata.get(DEVICE_METADATA)
        if meta is None:
            where = (f"no {DEVICE_METADATA} metadata: not a Palpate log" if index.closed else
                     f"truncated or damaged beyond recovery (no device description in its first "
                     f"{index.torn_at or self.size} bytes)")
            raise FileFormatError(f"{self.path}: {where}")
        try:
            self.info: DeviceInfo = device_from_metadata(meta)
        except FileFormatError as exc:
            raise FileFormatError(f"{self.path}: {exc}") from None
        self._chunks = index.chunks.in_time_order()
        self._cache: dict[int, ChunkFrames] = {}
        self._damaged: dict[int, str] = {}
        self._events: list[LogEvent] | None = None
        self._poses: PoseTrack | None = None
        self._jaw: tuple[np.ndarray, np.ndarray] | None = None
        self._chunk_start_s: np.ndarray | None = None
        self._checks: list[ChunkCheck] | None = None
        self._integrity: Integrity | None = None
        self.stats = SourceStats()
        self.written_frames: int | None = None
        summary_ok = False
        try:
            self._apply_summary(self.summary_meta)
            summary_ok = True
        except (KeyError, ValueError, TypeError):
            pass
        if not (summary_ok and index.closed):  # the frames and timeline come from the chunks
            self._read_all(keep_summary=summary_ok)

    # ---------------------------------------------------------------- opening

    def _apply_summary(self, m: dict[str, str]) -> None:
        """The writer's summary: frames, duration, timeline origin, gaps, the source's counters."""
        frames = int(m["frames"])
        self.duration_s = float(m["duration_s"])
        self.first_ns = int(m["first_frame_unix_ns"])
        self.gap_count = int(m["gap_count"])
        self.missing_frames = int(m["missing_frames"])
        self.gaps = [Gap(float(g["start_s"]), float(g["duration_s"]), int(g["missing_frames"]))
                     for g in json.loads(m["gaps"])]
        self.stats = stats_from_summary(frames, m)
        self.frames = self.written_frames = frames
        self.stats.frames = frames

    def _read_all(self, keep_summary: bool) -> None:
        """No index to trust: read every chunk for the frames and timeline (and, without the
        writer's summary, the gaps). ``keep_summary``: the writer's counts and gaps stay."""
        checks, parts = [], []
        for i, ref in enumerate(self._chunks):
            try:
                cf = decode_chunk(self._records(ref), self._index, self.info, 0)
            except DamagedChunk as exc:
                self._damaged[i] = str(exc)
                checks.append(ChunkCheck(ref.offset, ref.start_ns, ref.end_ns, str(exc)))
                continue
            first = int(cf.time_ns[0]) if len(cf.time_ns) else None
            last = int(cf.time_ns[-1]) if len(cf.time_ns) else None
            checks.append(ChunkCheck(ref.offset, ref.start_ns, ref.end_ns, "", cf.messages, first, last))
            if len(cf.time_ns):
                parts.append(cf.time_ns)
        for start, _end, ref in self._index.skipped:
            checks.append(ChunkCheck(start, ref.start_ns if ref else None, ref.end_ns if ref else None,
                                     f"damaged bytes at {start}..{_end} skipped"))
        torn = self._index.torn_chunk
        if torn is not None:
            checks.append(ChunkCheck(torn.offset, torn.start_ns, torn.end_ns,
                                     f"chunk at byte {torn.offset} cut by the end of the file"))
        self._checks = checks
        t = np.concatenate(parts) if parts else np.empty(0, np.int64)
        t.sort()
        if not keep_summary:
            meta_start = self.recording_meta.get("start_unix_ns", "")
            self.first_ns = int(t[0]) if len(t) else (int(meta_start) if meta_start.isdigit() else 0)
        rate = self.info.sample_rate_hz
        self.frames = len(t)
        if keep_summary:
            return
        gaps = GapCounter(rate)
        gaps.feed((t - self.first_ns) / 1e9)
        self.gaps, self.gap_count, self.missing_frames = gaps.gaps, gaps.count, gaps.missing_frames
        self.duration_s = (int(t[-1]) - self.first_ns) / 1e9 + 1.0 / rate if len(t) else 0.0
        self.stats = SourceStats(frames=self.frames)

    # ---------------------------------------------------------------- integrity

    def integrity(self) -> Integrity:
        """Is the log intact, and how many frames did it lose (cached; see devices.log.integrity)."""
        if self._integrity is None:
            self._integrity = self._check()
            self.frames = self._integrity.frames
        return self._integrity

    def _check(self) -> Integrity:
        idx = self._index
        problems = list(idx.problems)
        crc_ok = None
        if idx.data_crc and idx.data_end is not None:
            crc_ok = self._data_crc() == idx.data_crc
            if not crc_ok:
                problems.append("the data section's CRC does not match: bytes in it are damaged")
        if idx.closed and crc_ok and not problems and self._checks is None:
            return Integrity(True, True, self.frames, 0, True, self.written_frames, 0, 0, 0)
        if self._checks is None:
            self._checks = [self._check_chunk(i) for i in range(len(self._chunks))]
        checks = self._checks
        read = sum(c.frames for c in checks)
        tally = account(checks, self.written_frames, self.info.sample_rate_hz, self.first_ns)
        lost = sum(x.frames for x in tally.losses)
        damaged = [c for c in checks if c.damage]
        problems.extend(c.damage for c in damaged)
        lost_bytes = sum(e - s for s, e, _r in idx.skipped)
        unknown = ""
        if idx.torn_at is not None:
            lost_bytes += self.size - idx.torn_at
            unknown = (f"the file ends inside a record at byte {idx.torn_at}: what was written "
                       f"after that byte cannot be known")
        elif not self.complete:
            unknown = ("not closed (a crash, or still being written): frames the writer had not "
                       "flushed when it stopped never reached the file")
        lost_events = self._lost_events()
        intact = (idx.closed and not damaged and not problems and lost == 0 and lost_bytes == 0
                  and not lost_events)
        return Integrity(intact, self.complete, read, lost, tally.exact and idx.torn_at is None,
                         self.written_frames, len(damaged), lost_bytes, lost_events,
                         tuple(tally.losses), tuple(dict.fromkeys(problems)), unknown)

    def _data_crc(self) -> int:
        crc = 0
        for a in range(0, self._index.data_end, _CRC_SLICE_BYTES):
            crc = zlib.crc32(self._read_at(a, min(_CRC_SLICE_BYTES, self._index.data_end - a)), crc)
        return crc

    def _read_at(self, offset: int, length: int) -> bytes:
        """``length`` bytes of the file from ``offset`` (fewer at its end), read, not mapped.

        The chunks and the CRC pass read the file: pages read through the map stay in this
        process's resident set, and ``madvise`` after each chunk did not reliably drop them (most
        likely the page cache's large folios, mapped whole around a fault, beyond the range read):
        a study task held more of the log's pages the longer it read (56 MB 4 minutes into a
        3-hour log)."""
        pread = getattr(os, "pread", None)
        if pread is not None:
            return pread(self._fh.fileno(), length, offset)
        self._fh.seek(offset)
        return self._fh.read(length)

    def _release_map(self) -> None:
        """Drop the map's pages from this process's resident set (they stay in the page cache):
        the summary, or a recovery scan of the whole file, read through it."""
        advise = getattr(self._mm, "madvise", None)
        flag = getattr(mmap, "MADV_DONTNEED", None)
        if advise is not None and flag is not None:
            try:
                advise(flag)
            except (OSError, ValueError):  # advice only: a platform that refuses it keeps the pages
                pass

    def _records(self, ref):
        """``read_records`` of a chunk, read from the file (``_read_at``)."""
        try:
            data = self._read_at(ref.offset, ref.length)
        except OSError as exc:
            raise DamagedChunk(f"chunk at byte {ref.offset} could not be read "
                               f"({exc.strerror or type(exc).__name__})") from None
        return read_records(data, ref, at=0)

    def _check_chunk(self, i: int) -> ChunkCheck:
        ref = self._chunks[i]
        try:
            cf = decode_chunk(self._records(ref), self._index, self.info, self.first_ns)
        except DamagedChunk as exc:
            self._damaged[i] = str(exc)
            return ChunkCheck(ref.offset, ref.start_ns, ref.end_ns, str(exc))
        first = int(cf.time_ns[0]) if len(cf.time_ns) else None
        last = int(cf.time_ns[-1]) if len(cf.time_ns) else None
        return ChunkCheck(ref.offset, ref.start_ns, ref.end_ns, "", cf.messages, first, last)

    def _lost_events(self) -> int | None:
        st = self._index.statistics
        if st is None or not self._index.closed:
            return None
        ids = [cid for cid, ch in self._index.channels.items() if ch.topic == EVENTS_TOPIC]
        expected = sum(st.channel_message_counts.get(cid, 0) for cid in ids)
        return max(expected - len(self.events), 0)

    @property
    def losses(self) -> tuple[Loss, ...]:
        return self.integrity().losses

    # ---------------------------------------------------------------- chunks and frames

    @property
    def chunk_count(self) -> int:
        return len(self._chunks)

    @property
    def corrupt_chunks(self) -> int:
        """Damaged chunks found so far (all of them once ``integrity()`` has run)."""
        return len(self._damaged)

    @property
    def chunk_start_s(self) -> np.ndarray:
        """Time of each chunk's first message, s since the first frame (read-only, cached)."""
        if self._chunk_start_s is None:
            self._chunk_start_s = (self._chunks.start_ns() - self.first_ns) / 1e9
            self._chunk_start_s.flags.writeable = False
        return self._chunk_start_s

    def chunk(self, i: int) -> ChunkFrames:
        """Chunk ``i`` (in time order) decoded, cached; a damaged chunk reads as empty and is counted."""
        hit = self._cache.get(i)
        if hit is not None:
            return hit
        try:
            out = decode_chunk(self._records(self._chunks[i]), self._index, self.info,
                               self.first_ns)
        except DamagedChunk as exc:
            self._damaged[i] = str(exc)
            empty = np.empty(0, np.int64)
            out = ChunkFrames(None, empty.astype(np.float64), 0, (), (), empty)
        if len(self._cache) >= _CACHED_CHUNKS:
            self._cache.pop(next(iter(self._cache)))
        self._cache[i] = out
        return out

    def chunk_at(self, time_s: float) -> int:
        """Index of the chunk holding the first frame at or after ``time_s``.

        A chunk's start is its first message's, which may be an event written
        with the frames of the chunk before (a jaw gap, an alert): so step back
        while the chunk before still holds a frame at or after ``time_s``.
        """
        i = max(int(np.searchsorted(self.chunk_start_s, time_s, side="right")) - 1, 0)
        j = i - 1
        while j >= 0:
            before = self.chunk(j).time_s
            if len(before):  # (a chunk of events only holds no frame either way)
                if before[-1] < time_s:
                    break
                i = j
            j -= 1
        return i

    @property
    def events(self) -> list[LogEvent]:
        """Every event, in time order (decodes only the chunks that may hold events)."""
        if self._events is None:
            out: list[LogEvent] = []
            for i, ref in enumerate(self._chunks):
                if ref.has_events:
                    out.extend(self.chunk(i).events)
            self._events = sorted(out, key=lambda e: e.time_s)
        return self._events

    @property
    def poses(self) -> PoseTrack:
        """The tool poses (``/palpate/poses``, devices/log/poses.py) in time order; empty for a log
        without them (decodes only the chunks that may hold poses, not their frames)."""
        if self._poses is None:
            records = []
            if self.pose_channels or not self._index.closed:
                for ref in self._chunks:
                    if ref.has_poses:
                        try:
                            records.extend(decode_poses(self._records(ref), self._index, self.info))
                        except DamagedChunk:
                            pass  # counted where frames are (integrity)
            self._poses = PoseTrack(records)
        return self._poses

    @property
    def pose_channels(self) -> dict[str, int | None]:
        """Each poses channel's source (its metadata) and its message count (None if unknown): what
        ``info`` says without reading a pose."""
        st = self._index.statistics
        counts = st.channel_message_counts if st is not None and self._index.closed else None
        return {ch.metadata.get("source", ""): (counts.get(cid, 0) if counts is not None else None)
                for cid, ch in self._index.channels.items() if ch.topic == POSES_TOPIC}

    @property
    def started_at(self) -> _dt.datetime | None:
        """When the recording started (UTC, from its ``started_utc``); None where the log does not say."""
        try:
            d = _dt.datetime.fromisoformat(self.recording_meta.get("started_utc", ""))
        except ValueError:
            return None
        return d if d.tzinfo is not None else d.replace(tzinfo=_dt.UTC)

    @property
    def format_version(self) -> int:
        text = self.recording_meta.get("format_version", "")
        return int(text) if text.isdigit() else 0

    @property
    def gaps_in_frames(self) -> bool:
        """True for a log whose frame messages carry the jaw gap (format 3 on); older logs kept it
        as ``jaw`` events."""
        return self.format_version >= 3

    @property
    def jaw_track(self) -> tuple[np.ndarray, np.ndarray]:
        """The recorded jaw gap: (time_s, gap_mm) where it is known (empty if never): every frame's
        in a log of format 3 on (read chunk by chunk), every ``jaw`` event's in an older one."""
        if self._jaw is None and self.gaps_in_frames:
            times, gaps = [], []
            for i in range(len(self._chunks)):
                c = self.chunk(i)
                if c.block is not None and c.block.jaw_gap_mm is not None:
                    ok = np.isfinite(c.block.jaw_gap_mm) & (c.block.jaw_gap_mm > 0)
                    times.append(c.time_s[ok])
                    gaps.append(c.block.jaw_gap_mm[ok])
            self._jaw = (np.concatenate(times) if times else np.empty(0),
                         np.concatenate(gaps) if gaps else np.empty(0))
        if self._jaw is None:
            jaw = [(e.time_s, e.data.get("gap_um")) for e in self.events if e.kind == "jaw"]
            jaw = [(t, float(g) / 1000.0) for t, g in jaw if isinstance(g, int | float) and g > 0]
            self._jaw = (np.array([j[0] for j in jaw], dtype=float),
                         np.array([j[1] for j in jaw], dtype=float))
        return self._jaw

    def jaw_gap_at(self, time_s: np.ndarray) -> np.ndarray | None:
        """The jaw gap (mm) at each time: the last jaw event's at or before it (NaN before the first);
        None if the log has no jaw gap."""
        t, g = self.jaw_track
        if not t.size:
            return None
        i = np.searchsorted(t, np.asarray(time_s, dtype=float), side="right") - 1
        return np.where(i >= 0, g[np.maximum(i, 0)], np.nan)

    def with_jaw_gap(self, block: FrameBlock, time_s: np.ndarray) -> FrameBlock:
        """``block`` carrying the recorded jaw gap at its frames' times (unchanged if none, or if its
        frames carry it: format 3 on, where no event is read for it)."""
        if self.gaps_in_frames:
            return block
        gaps = self.jaw_gap_at(time_s)
        if gaps is None:
            return block
        return dataclasses.replace(block, jaw_gap_mm=gaps)

    def blocks(self, start_s: float = 0.0, stop_s: float | None = None
               ) -> Iterator[tuple[FrameBlock, np.ndarray]]:
        """Frames in ``[start_s, stop_s)`` chunk by chunk, with each frame's time since the first
        (and the recorded jaw gap, if any)."""
        i = self.chunk_at(start_s) if start_s > 0 else 0
        for j in range(i, len(self._chunks)):
            c = self.chunk(j)
            if c.block is None:
                continue
            a = int(np.searchsorted(c.time_s, start_s, side="left")) if start_s > 0 else 0
            b = len(c.time_s) if stop_s is None else int(np.searchsorted(c.time_s, stop_s, "left"))
            if a < b:
                yield (self.with_jaw_gap(c.block.slice(a, b), c.time_s[a:b]), c.time_s[a:b])
            if stop_s is not None and b < len(c.time_s):
                return

    def read(self, start_s: float = 0.0, stop_s: float | None = None) -> FrameBlock | None:
        """All frames in ``[start_s, stop_s)`` as one block (None when there are none)."""
        parts = [b for b, _t in self.blocks(start_s, stop_s)]
        if not parts:
            return None
        return FrameBlock.concatenate(parts) if len(parts) > 1 else parts[0]

    # ---------------------------------------------------------------- for repair

    @property
    def index(self) -> LogIndex:
        return self._index

    def chunk_records(self, i: int) -> list:
        """The raw MCAP records of chunk ``i`` (DamagedChunk if it cannot be read)."""
        return self._records(self._chunks[i])

    # ---------------------------------------------------------------- life

    def close(self) -> None:
        self._cache = {}
        mm, self._mm = getattr(self, "_mm", None), None
        if mm is not None:
            try:
                mm.close()
            except BufferError:
                # a view of it is still alive: an exception in flight (Ctrl-C while a record was
                # being read) holds the frame that made it. The map closes when that view goes;
                # raising here would replace the exception the caller is handling
                pass
        fh, self._fh = getattr(self, "_fh", None), None
        if fh is not None:
            fh.close()

    def __enter__(self) -> Recording:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_recording(path: str | os.PathLike[str]) -> Recording:
    """Open a log for reading; recovery mode when it was cut short. FileFormatError otherwise."""
    return Recording(path)
