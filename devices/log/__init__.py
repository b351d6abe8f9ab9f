"""Palpate logs: crash-safe MCAP recordings of raw frames and events (docs/recording.md).

- ``format``: topics, schemas, the frame message codec, device metadata, gaps;
- ``writer``: ``LogWriter``; ``recorder``: ``Recorder``, the writer on its own thread;
- ``reader``: ``Recording`` / ``open_recording``, read with the ``mcap`` library,
  from its ``index`` (the MCAP summary) or, for a torn or damaged file, the
  ``recovery`` scan; ``chunks``: one chunk's records and frames;
- ``integrity``: intact or not, and the frames lost, counted to the frame;
- ``repair``: rewrite a torn or damaged log as a complete MCAP file.
"""

from devices.log.format import (
    CALIBRATION_ATTACHMENT,
    DEVICE_ATTACHMENT,
    EVENTS_TOPIC,
    FILES_METADATA,
    FRAME_SCHEMA,
    FRAME_SCHEMA_V1,
    FRAME_SCHEMA_V2,
    FRAMES_TOPIC,
    Attachment,
    Gap,
    LogEvent,
    decode_frames,
    encode_frames,
    find_gaps,
)
from devices.log.integrity import Integrity, Loss
from devices.log.reader import Recording, open_recording
from devices.log.recorder import Recorder, RecordingResult, default_recording_path
from devices.log.writer import LogWriter
from devices.version import software_version

__all__ = [
    "CALIBRATION_ATTACHMENT", "DEVICE_ATTACHMENT", "EVENTS_TOPIC", "FILES_METADATA", "FRAMES_TOPIC", "FRAME_SCHEMA",
    "FRAME_SCHEMA_V1", "FRAME_SCHEMA_V2", "Attachment", "Gap", "Integrity", "LogEvent", "LogWriter", "Loss", "Recorder", "Recording",
    "RecordingResult", "decode_frames", "default_recording_path", "encode_frames", "find_gaps",
    "open_recording", "software_version",
]
