"""Faults the emulator injects (``palpate emulate --fault``): what each does, its limits, its syntax.

- ``bitflip`` N: flip N random bits of the next bytes written;
- ``drop`` N: delete N random bytes of the next write;
- ``garbage`` N: write a burst of N random bytes (zeros included);
- ``stall`` S: send nothing for S seconds (device time runs on, seq does not skip);
- ``disconnect`` S: close the pty and remove the link, then after S seconds open
  a new pty at the same link and start again with HELLO and seq 0 (a USB replug);
- ``status`` CODE: send a STATUS packet with that code.

Sensor faults (dead, stuck, noisy, gain, drift, intermittent, crosstalk taxels) share the
``--fault`` option and its syntax, with a taxel: ``devices.sensor_faults``; ``parse_fault``
reads either.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from devices.errors import InvalidValueError

FAULT_KINDS = ("bitflip", "drop", "garbage", "stall", "disconnect", "status")
_FAULT_DEFAULTS = {"bitflip": 1, "drop": 1, "garbage": 64, "stall": 0.5, "disconnect": 1.0, "status": 1}
_COUNT_FAULTS = ("bitflip", "drop", "garbage", "status")
# Largest value per kind: a fault is a test of the receiver, not of the host's memory
# (garbage/drop bytes, flipped bits per injection), a u16 STATUS code, stalls and
# outages of at most an hour.
_FAULT_MAX = {"bitflip": 65536, "drop": 1 << 20, "garbage": 1 << 20, "stall": 3600.0,
              "disconnect": 3600.0, "status": 65535}


@dataclass(frozen=True)
class Fault:
    """One fault: ``kind`` with its ``value`` (count of bits/bytes, seconds, or status code).

    ``every_s`` repeats it that often (None: once); ``at_s`` is the first time
    after start (default: ``every_s``, or at once for a one-shot); ``text`` a STATUS
    fault's message (the truth of an emulated sensor fault, announced at its onset).
    """

    kind: str
    value: float | None = None
    every_s: float | None = None
    at_s: float | None = None
    text: str | None = None  # a STATUS fault's text (default: the code's own)

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise InvalidValueError(f"fault kind {self.kind!r} is not one of {', '.join(FAULT_KINDS)}")
        value = _FAULT_DEFAULTS[self.kind] if self.value is None else self.value
        if not (math.isfinite(value) and value >= 0):
            raise InvalidValueError(f"fault {self.kind}: value must be a non-negative number, got {value!r}")
        if self.kind in _COUNT_FAULTS and value != int(value):
            raise InvalidValueError(f"fault {self.kind}: value must be a whole number, got {value!r}")
        if value > _FAULT_MAX[self.kind]:
            top = _FAULT_MAX[self.kind]
            raise InvalidValueError(f"fault {self.kind}: value must be at most "
                                    f"{top if self.kind not in _COUNT_FAULTS else int(top)}, got {value:g}")
        object.__setattr__(self, "value", value)
        if self.every_s is not None and not (math.isfinite(self.every_s) and self.every_s > 0):
            raise InvalidValueError(f"fault {self.kind}: period must be positive seconds, got {self.every_s!r}")
        if self.at_s is not None and not (math.isfinite(self.at_s) and self.at_s >= 0):
            raise InvalidValueError(f"fault {self.kind}: start time must be >= 0 s, got {self.at_s!r}")

    @classmethod
    def parse(cls, text: str) -> Fault:
        """``KIND[=VALUE][@EVERY_S][+AT_S]``, e.g. ``bitflip=3@0.5``, ``disconnect=1@5``, ``stall=0.4+2``."""
        spec = text.strip()
        at_s = every_s = value = None
        try:
            if "+" in spec:
                spec, at = spec.split("+", 1)
                at_s = float(at)
            if "@" in spec:
                spec, every = spec.split("@", 1)
                every_s = float(every)
            if "=" in spec:
                spec, v = spec.split("=", 1)
                value = float(v)
        except ValueError:
            raise InvalidValueError(
                f"--fault {text!r}: expected KIND[=VALUE][@EVERY_S][+AT_S] with numbers, e.g. bitflip=3@0.5"
            ) from None
        return cls(spec.strip(), value, every_s, at_s)


def parse_fault(text: str):
    """A ``--fault`` of either family: a link fault (``Fault``) or a sensor fault (``SensorFault``, by its kind)."""
    from devices.sensor_faults import SENSOR_FAULT_KINDS, SensorFault

    kind = text.strip()
    for sep in "=:@+~":
        kind = kind.split(sep, 1)[0]
    if kind in SENSOR_FAULT_KINDS:
        return SensorFault.parse(text)
    if kind not in FAULT_KINDS:
        raise InvalidValueError(f"--fault {text!r}: kind {kind!r} is not one of {', '.join(FAULT_KINDS)} (the link) "
                                f"or {', '.join(SENSOR_FAULT_KINDS)} (a taxel's film)")
    return Fault.parse(text)


def split_faults(faults) -> tuple[list[Fault], list]:
    """(the link faults, the sensor faults) of a ``--fault`` list, each in its given order."""
    link = [f for f in faults if isinstance(f, Fault)]
    return link, [f for f in faults if not isinstance(f, Fault)]
