"""The device file and calibration a pipeline reads with: the exact bytes, and where they came from.

Whatever makes maps (the window, ``record``, ``stream``, ``analyze``, a study)
builds its pipeline from a ``PipelineFiles``, and whatever writes a log embeds
the same bytes from it, so a log's events were made with the files it carries.
``load(device_file, calibration)`` reads the files given (the shipped ones for
None) once, as bytes, and parses those bytes; ``of_log(rec)`` takes the files a
log embeds (the shipped ones where it has none). ``origin`` says where each came
from: the path given, ``shipped <path>``, or ``embedded in <log>`` (with the
origin the log itself recorded, if it did); ``metadata()`` is the
``palpate.files`` record a log keeps of it (docs/recording.md).
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import tomllib
from dataclasses import dataclass
from pathlib import Path

from devices.errors import FileFormatError, InvalidValueError
from devices.log import CALIBRATION_ATTACHMENT, DEVICE_ATTACHMENT
from devices.types import DeviceInfo
from feedback.calibration import default_calibration_path, load_calibration
from feedback.device_config import DEFAULT_DEVICE, DeviceConfig, parse_device_config
from feedback.pipeline import Pipeline

TOML = "application/toml"


@dataclass(frozen=True)
class ReadingFile:
    """One file a pipeline reads with: its bytes and where they came from.

    ``path`` is the file given or shipped; for a file taken from a log, ``embedded_in``
    is the log and ``path`` where the log says the file came from ("" if it does not say).
    """

    data: bytes
    path: str
    shipped: bool = False
    embedded_in: str | None = None

    @property
    def origin(self) -> str:
        if self.embedded_in is not None:
            return f"embedded in {self.embedded_in}" + (f" (from {self.path})" if self.path else "")
        return f"shipped {self.path}" if self.shipped else self.path

    @property
    def name(self) -> str:
        if self.embedded_in is not None:
            return f"{Path(self.embedded_in).name} (embedded)"
        return Path(self.path).name

    @property
    def sha256(self) -> str:
        return hashlib.sha256(self.data).hexdigest()


@dataclass(frozen=True)
class PipelineFiles:
    """A device file and a calibration, parsed from their bytes (``device_config``, ``curve``)."""

    device: ReadingFile
    calibration: ReadingFile
    device_config: DeviceConfig
    curve: object  # feedback.calibrated_curve.CalibratedCurve (shared read-only by the pipelines made)
    device_source: str = "given"  # what analyze reports: "embedded", "default" or "given"
    calibration_source: str = "given"  # ... or the name of a calibration given for a log

    @classmethod
    def load(cls, device_file: str | os.PathLike[str] | None = None,
             calibration: str | os.PathLike[str] | None = None) -> PipelineFiles:
        """The files given (None: the shipped ones), read once; errors are one line naming the file."""
        device = _read(device_file, DEFAULT_DEVICE, "device file")
        cal = _read(calibration, default_calibration_path(), "calibration file")
        return cls(device, cal, device_from_bytes(device.data, _where(device_file, DEFAULT_DEVICE)),
                   calibration_from_bytes(cal.data, str(_where(calibration, default_calibration_path()))),
                   "default" if device_file is None else "given",
                   "default" if calibration is None else "given")

    @classmethod
    def of_log(cls, rec, calibration: tuple[str, bytes] | None = None) -> PipelineFiles:
        """The files ``rec`` (an open ``Recording``) embeds, the shipped ones where it has none.

        ``calibration`` ``(name, TOML bytes)`` replaces the log's own (a study re-run with a
        new calibration). Refuses a device file that does not describe the log's frames.
        """
        recorded = rec.files_meta
        shipped = cls.load()
        dev_att = rec.attachments.get(DEVICE_ATTACHMENT)
        if dev_att is not None:
            where = f"{rec.path} (embedded {DEVICE_ATTACHMENT})"
            device = ReadingFile(bytes(dev_att.data), recorded.get(DEVICE_ATTACHMENT, ""),
                                 embedded_in=str(rec.path))
            config, device_source = device_from_bytes(device.data, where), "embedded"
        else:
            device, config, device_source = shipped.device, shipped.device_config, "default"
        info = rec.info
        if (config.rows, config.cols, config.sample_rate_hz) != (info.rows, info.cols, info.sample_rate_hz):
            if dev_att is not None:
                raise FileFormatError(
                    f"{rec.path} (embedded {DEVICE_ATTACHMENT}): describes a {config.rows}x{config.cols} "
                    f"array at {config.sample_rate_hz:g} Hz but the frames are {info.rows}x{info.cols} "
                    f"at {info.sample_rate_hz:g} Hz")
            raise FileFormatError(
                f"{rec.path}: has no device file and the shipped default is {config.rows}x{config.cols} "
                f"at {config.sample_rate_hz:g} Hz, not {info.rows}x{info.cols} at {info.sample_rate_hz:g} Hz")
        cal_att = rec.attachments.get(CALIBRATION_ATTACHMENT)
        if calibration is not None:
            cal = ReadingFile(bytes(calibration[1]), calibration[0])
            curve, cal_source = calibration_from_bytes(cal.data, calibration[0]), calibration[0]
        elif cal_att is not None:
            cal = ReadingFile(bytes(cal_att.data), recorded.get(CALIBRATION_ATTACHMENT, ""),
                              embedded_in=str(rec.path))
            curve = calibration_from_bytes(cal.data, f"{rec.path} (embedded {CALIBRATION_ATTACHMENT})")
            cal_source = "embedded"
        else:
            cal, curve, cal_source = shipped.calibration, shipped.curve, "default"
        return cls(device, cal, config, curve, device_source, cal_source)

    def pipeline(self, info: DeviceInfo | None = None) -> Pipeline:
        """A fresh pipeline; with ``info``, refused (one line) unless the device file describes that array."""
        d = self.device_config.info
        if info is not None and (d.rows, d.cols, d.sample_rate_hz) != (info.rows, info.cols,
                                                                        info.sample_rate_hz):
            raise InvalidValueError(
                f"device {info.device_id or '?'} sends {info.rows}x{info.cols} at {info.sample_rate_hz:g} Hz "
                f"but the device file {self.device.origin} describes {d.rows}x{d.cols} at "
                f"{d.sample_rate_hz:g} Hz")
        return Pipeline(self.device_config, curve=self.curve)

    @property
    def sources(self) -> dict[str, str]:
        """Where the device file and the calibration came from, as ``analyze`` reports it."""
        return {"device_file": self.device_source, "calibration": self.calibration_source}

    @property
    def calibration_name(self) -> str:
        """The calibration's name (what the LSL map stream's desc says): ``default.toml``,
        ``trial.mcap (embedded)``."""
        return self.calibration.name

    def attachments(self) -> dict[str, tuple[str, bytes]]:
        """What a log embeds: both files, byte for byte."""
        return {DEVICE_ATTACHMENT: (TOML, self.device.data), CALIBRATION_ATTACHMENT: (TOML, self.calibration.data)}

    def metadata(self) -> dict[str, str]:
        """The ``palpate.files`` record: each attachment's origin and SHA-256."""
        return {DEVICE_ATTACHMENT: self.device.origin, f"{DEVICE_ATTACHMENT}_sha256": self.device.sha256,
                CALIBRATION_ATTACHMENT: self.calibration.origin,
                f"{CALIBRATION_ATTACHMENT}_sha256": self.calibration.sha256}


def _where(given, default) -> Path:
    return Path(given) if given is not None else Path(default)


def _read(given, default, what: str) -> ReadingFile:
    path = _where(given, default)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise FileFormatError(f"{what} {path}: cannot be read ({exc.strerror or exc})") from None
    return ReadingFile(data, str(path.absolute()) if given is not None else str(path), shipped=given is None)


def device_from_bytes(data: bytes, where) -> DeviceConfig:
    """A ``DeviceConfig`` from a device file's bytes; errors name ``where``."""
    try:
        return parse_device_config(tomllib.loads(data.decode("utf-8")), str(where))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise FileFormatError(f"{where}: not a TOML device file ({exc})") from None


def calibration_from_bytes(data: bytes, where: str):
    """A ``CalibratedCurve`` from a calibration file's bytes; errors name ``where``."""
    # load_calibration reads a path: hand it the bytes through a private temp file
    fd, tmp = tempfile.mkstemp(suffix=".toml", prefix="palpate-cal-")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        try:
            return load_calibration(tmp)
        except (ValueError, OSError) as exc:
            raise FileFormatError(str(exc).replace(tmp, where)) from None
    finally:
        Path(tmp).unlink(missing_ok=True)
