"""Softness classes: modulus thresholds (kPa) with hysteresis, vectorised over taxels.

Classes run soft -> hard (index 0 the softest). A taxel whose flag is not OK
(no reading, softer or stiffer than measurable) has no class (``NO_CLASS``).
Hysteresis: given the previous frame's classes, a taxel keeps its class until its
modulus leaves that class's range widened by ``hysteresis`` times each threshold,
so a taxel sitting on a boundary does not flicker between two classes.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from devices.errors import InvalidValueError
from devices.toml_schema import FileSchema, Number, Table, TableList, Text
from feedback.types import NO_CLASS, Flag
from resources import resource_path

_OK = int(Flag.OK)  # a plain int: numpy compares arrays with an IntEnum member several times slower

SOFTNESS_FORMAT = "palpate-softness-1"
CHUNK = 1 << 15  # taxels per block: keeps temporaries in cache


def default_classes_path() -> Path:
    return resource_path("softness.toml")


@dataclass(frozen=True)
class SoftnessClasses:
    """Class names soft -> hard, the kPa thresholds between them, and the hysteresis fraction."""

    names: tuple[str, ...]
    thresholds_kpa: np.ndarray  # len(names) - 1, strictly increasing
    hysteresis: float = 0.0
    basis: tuple[str, ...] = ()

    def __post_init__(self):
        t = np.asarray(self.thresholds_kpa, dtype=float)
        if len(self.names) < 2 or t.shape != (len(self.names) - 1,):
            raise InvalidValueError("thresholds_kpa needs exactly one threshold between each pair of classes")
        if not (np.all(np.isfinite(t)) and np.all(t > 0) and np.all(np.diff(t) > 0)):
            raise InvalidValueError("thresholds_kpa must be positive, finite and strictly increasing")
        if not (0.0 <= self.hysteresis < 1.0):
            raise InvalidValueError(f"hysteresis must be in [0, 1), got {self.hysteresis!r}")
        t = t.copy()
        t.setflags(write=False)
        object.__setattr__(self, "thresholds_kpa", t)
        # Range each class keeps when it was the previous class: [keep_lo, keep_hi).
        lo = np.concatenate(([-np.inf], t * (1.0 - self.hysteresis)))
        hi = np.concatenate((t * (1.0 + self.hysteresis), [np.inf]))
        # Index 0 of these tables stands for NO_CLASS (previous + 1): keep nothing.
        object.__setattr__(self, "_keep_lo", np.concatenate(([np.inf], lo)))
        object.__setattr__(self, "_keep_hi", np.concatenate(([-np.inf], hi)))

    @property
    def hardest(self) -> int:
        return len(self.names) - 1

    def name(self, class_index: int) -> str | None:
        """Name of a class index, None for NO_CLASS."""
        return None if class_index == NO_CLASS else self.names[class_index]

    def classify(self, modulus_kpa, flag, previous=None) -> np.ndarray:
        """Class index (int8, any shape) per taxel; NO_CLASS where flag != OK.

        ``previous`` (the last classes, same shape) applies hysteresis.
        """
        m = np.asarray(modulus_kpa, dtype=float)
        fl = np.asarray(flag)
        if fl.shape != m.shape:
            fl = np.broadcast_to(fl, m.shape)
        prev = None
        if previous is not None:
            prev = np.asarray(previous)
            if prev.shape != m.shape:
                raise InvalidValueError(f"previous has shape {prev.shape}, expected {m.shape}")
            if prev.size and (prev.min() < NO_CLASS or prev.max() > self.hardest):
                raise InvalidValueError(f"previous must hold class indices -1..{self.hardest}")
            prev = prev.astype(np.int8, copy=False).reshape(-1)
        m, fl = m.reshape(-1), fl.reshape(-1)
        out = np.empty(m.size, dtype=np.int8)
        size = min(CHUNK, max(m.size, 1))
        hit = np.empty(size, dtype=bool)
        slot = np.empty(size, dtype=np.intp)
        bound = np.empty(size)
        for start in range(0, m.size, size):
            stop = min(start + size, m.size)
            mm, o, b = m[start:stop], out[start:stop], hit[: stop - start]
            o[...] = 0
            for t in self.thresholds_kpa:
                np.greater_equal(mm, t, out=b)
                o += b.view(np.int8)
            if prev is not None:
                pp, sl, bd = prev[start:stop], slot[: stop - start], bound[: stop - start]
                np.add(pp, 1, out=sl)
                keep = b  # reuse: m >= keep_lo[prev] and m < keep_hi[prev]
                np.take(self._keep_lo, sl, out=bd, mode="clip")
                np.greater_equal(mm, bd, out=keep)
                np.take(self._keep_hi, sl, out=bd, mode="clip")
                np.copyto(o, pp, where=keep & (mm < bd))
            np.not_equal(fl[start:stop], _OK, out=b)
            np.copyto(o, np.int8(NO_CLASS), where=b)
        return out.reshape(np.shape(modulus_kpa))


    def classify_hops(self, modulus_kpa, flag, previous=None) -> np.ndarray:
        """``classify`` of consecutive frames ``(k, ...)``, each with the previous as hysteresis.

        Frame ``i`` is classified with ``previous`` = the classes of frame ``i - 1``
        (``previous`` for the first), exactly as k ``classify`` calls in a row
        would, but the inputs are checked once and the hysteresis-free classes
        of all frames come from one pass.
        """
        m = np.asarray(modulus_kpa, dtype=float)
        if m.ndim < 1:
            raise InvalidValueError(f"modulus_kpa needs a leading frame axis, got shape {m.shape}")
        fl = np.asarray(flag)
        if fl.shape != m.shape:
            fl = np.broadcast_to(fl, m.shape)
        frame = m.shape[1:]
        if previous is None:
            prev = np.full(frame, NO_CLASS, dtype=np.int8)
        else:
            prev = np.asarray(previous)
            if prev.shape != frame:
                raise InvalidValueError(f"previous has shape {prev.shape}, expected {frame}")
            if prev.size and (prev.min() < NO_CLASS or prev.max() > self.hardest):
                raise InvalidValueError(f"previous must hold class indices -1..{self.hardest}")
        k = m.shape[0]
        m = m.reshape(k, -1)
        ok = fl.reshape(k, -1) == _OK
        raw = np.zeros(m.shape, dtype=np.int8)
        for t in self.thresholds_kpa:
            raw += m >= t
        raw[~ok] = NO_CLASS
        prev = prev.astype(np.int8).reshape(-1)
        if k == 0:
            return raw.reshape(np.shape(modulus_kpa))
        # Hysteresis only matters where a taxel's class changes while its modulus is still inside
        # the previous class's widened range. Taking every frame's previous class to be its
        # hysteresis-free one: where that never happens the hysteresis-free classes are the answer
        # (frame by frame each keeps what it had only where it had the same); the taxels where it
        # does are taken frame by frame from their first such frame.
        before = np.concatenate([prev[None], raw[:-1]])
        slot = before.astype(np.intp) + 1
        conflict = (m >= self._keep_lo[slot]) & (m < self._keep_hi[slot]) & ok & (before != raw)
        out = raw
        cols = np.flatnonzero(conflict.any(axis=0))
        if cols.size:
            first = int(conflict[:, cols].any(axis=1).argmax())
            sub = self._hysteresis(m[first:, cols], ok[first:, cols], raw[first:, cols], before[first, cols])
            out[first:, cols] = sub
        return out.reshape(np.shape(modulus_kpa))

    def _hysteresis(self, m: np.ndarray, ok: np.ndarray, raw: np.ndarray, prev: np.ndarray) -> np.ndarray:
        """Frame by frame: keep the previous class while keep_lo[prev] <= m < keep_hi[prev] (and the flag is OK)."""
        k = m.shape[0]
        out = np.empty_like(raw)
        prev = prev.copy()
        slot = np.empty(prev.shape, dtype=np.intp)
        keep = np.empty(prev.shape, dtype=bool)
        below = np.empty(prev.shape, dtype=bool)
        for i in range(k):
            np.add(prev, 1, out=slot)
            np.greater_equal(m[i], self._keep_lo[slot], out=keep)
            np.less(m[i], self._keep_hi[slot], out=below)
            keep &= below
            keep &= ok[i]
            o = out[i]
            np.copyto(o, raw[i])
            np.copyto(o, prev, where=keep)
            prev = o
        return out


CLASSES_FILE = FileSchema("softness classes file", {
    "format": Text(choices=(SOFTNESS_FORMAT,)),
    "hysteresis": Number(0.0, 1.0, hi_open=True),
    "class": TableList(Table({
        "name": Text(nonempty=True),
        "upper_kpa": Number(0.0, lo_open=True, unit="kPa", default=None),
        "basis": Text(default=""),
    }), min_count=2),
})


def load_classes(path=None) -> SoftnessClasses:
    """Read and validate a softness classes file (None = resources/softness.toml)."""
    path = default_classes_path() if path is None else Path(path)
    doc = CLASSES_FILE.load(path)
    classes = doc["class"]
    names, thresholds = [], []
    for i, c in enumerate(classes):
        if c["name"] in names:
            c.out_of_range("name", "appears twice", c["name"])
        names.append(c["name"])
        upper = c["upper_kpa"]
        if i == len(classes) - 1:
            if upper is not None:
                c.out_of_range("upper_kpa", "must be absent on the hardest class", upper)
            continue
        if upper is None:
            c.malformed("upper_kpa", "is missing (every class but the hardest needs it)")
        if thresholds and upper <= thresholds[-1]:
            c.out_of_range("upper_kpa", f"must exceed the previous class's ({thresholds[-1]:g} kPa)", upper)
        thresholds.append(upper)
    return SoftnessClasses(tuple(names), np.array(thresholds), doc["hysteresis"],
                           tuple(c["basis"] for c in classes))
