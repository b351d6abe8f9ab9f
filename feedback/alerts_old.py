"""Safety alerts with hysteresis: overforce, hard inclusion, sensor lost.

``AlertMonitor`` is updated once per pipeline hop (and on source state changes).
It keeps which alerts are active and reports edges: an ``Alert`` with
``active=True`` when one is raised and ``active=False`` when it clears. The
defaults and what they rest on are in docs/pipeline.md ("Alerts").
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from devices.errors import InvalidValueError
from feedback.types import Alert, AlertKind, Flag


@dataclass(frozen=True)
class AlertSettings:
    """Thresholds of the three alerts; every alert raises at one level and clears at a lower one.

    Overforce: total grasp force (N) over the jaw. Tissue damage in grasper
    studies starts at about 15 N of pinch force on small jaws (Heijnsdijk et al.
    2004, 15-37 N depending on jaw area); 12 N raises with a 20 % margin below
    the lowest of those, 10 N clears.
    Hard inclusion: a contacted taxel in the hardest softness class, or with a
    modulus above ``hard_factor_on`` times the median of its contacted
    neighbours within ``hard_radius_taxels``; it stays marked while above
    ``hard_factor_off``. The alert raises once a taxel has been marked in every
    hop for ``hard_on_s`` and clears after ``hard_off_s`` without a marked taxel.
    Both are durations, turned into whole hops of the pipeline (rounded up, at
    least one) by ``hops``, so the timing does not depend on the hop length.
    """

    overforce_on_n: float = 12.0
    overforce_off_n: float = 10.0
    hard_factor_on: float = 2.0
    hard_factor_off: float = 1.6
    hard_radius_taxels: int = 2
    hard_min_neighbours: int = 3
    hard_on_s: float = 0.1
    hard_off_s: float = 0.3

    def __post_init__(self) -> None:
        for name in ("overforce_on_n", "overforce_off_n", "hard_factor_on", "hard_factor_off",
                     "hard_on_s", "hard_off_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise InvalidValueError(f"alert setting {name} must be positive, got {v!r}")
        if self.overforce_off_n > self.overforce_on_n:
            raise InvalidValueError(
                f"alert setting overforce_off_n ({self.overforce_off_n:g} N) must not exceed "
                f"overforce_on_n ({self.overforce_on_n:g} N)"
            )
        if not 1.0 < self.hard_factor_off <= self.hard_factor_on:
            raise InvalidValueError(
                "alert settings need 1 < hard_factor_off <= hard_factor_on, got "
                f"{self.hard_factor_off:g} and {self.hard_factor_on:g}"
            )
        for name in ("hard_radius_taxels", "hard_min_neighbours"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
                raise InvalidValueError(f"alert setting {name} must be an integer >= 1, got {v!r}")

    def hops(self, hop_s: float) -> tuple[int, int]:
        """(raise, clear) hop counts of ``hard_on_s`` and ``hard_off_s`` at a hop of ``hop_s`` seconds.

        Rounded up (an alert never raises or clears sooner than its duration),
        with a relative tolerance so that 0.3 s at 0.05 s hops is 6 hops, not 7.
        """
        if not (isinstance(hop_s, int | float) and math.isfinite(hop_s) and hop_s > 0):
            raise InvalidValueError(f"alert hop_s must be a positive number of seconds, got {hop_s!r}")
        return tuple(max(1, math.ceil(d / hop_s - 1e-9)) for d in (self.hard_on_s, self.hard_off_s))


@dataclass(frozen=True)
class AlertUpdate:
    """What an update left active, and the raised/cleared edges it caused."""

    active: tuple[Alert, ...] = ()
    edges: tuple[Alert, ...] = ()


def neighbour_median_kpa(modulus_kpa: np.ndarray, usable: np.ndarray, radius: int) -> tuple[np.ndarray, np.ndarray]:
    """Median modulus of the usable taxels within ``radius`` (Chebyshev), excluding the taxel itself.

    Arrays are ``(..., rows, cols)`` (leading axes, e.g. hops, are independent).
    Returns ``(median_kpa, count)``; the median is NaN where no neighbour is usable.
    """
    values = np.where(usable, modulus_kpa, np.nan)
    lead = [(0, 0)] * (values.ndim - 2)
    padded = np.pad(values, lead + [(radius, radius), (radius, radius)], constant_values=np.nan)
    side = 2 * radius + 1
    windows = np.lib.stride_tricks.sliding_window_view(padded, (side, side), axis=(-2, -1))
    stack = np.ascontiguousarray(windows).reshape(*values.shape, side * side)  # (..., rows, cols, side**2)
    stack[..., radius * side + radius] = np.nan  # the taxel itself is no neighbour
    stack.sort(axis=-1)  # NaN sorts last
    count = np.count_nonzero(~np.isnan(stack), axis=-1)
    lo = np.take_along_axis(stack, np.maximum((count - 1) // 2, 0)[..., None], axis=-1)[..., 0]
    hi = np.take_along_axis(stack, (count // 2)[..., None], axis=-1)[..., 0]
    median = np.where(count > 0, 0.5 * (lo + hi), np.nan)
    return median, count


def _taxel_text(taxels: tuple[tuple[int, int], ...]) -> str:
    shown = ", ".join(f"({r}, {c})" for r, c in taxels[:3])
    more = f" and {len(taxels) - 3} more" if len(taxels) > 3 else ""
    return f"{shown}{more}"


@dataclass
class _State:
    raised_at: float | None = None
    value: float = float("nan")
    taxels: tuple[tuple[int, int], ...] = ()
    message: str = ""


class AlertMonitor:
    """Keeps the three alerts; ``hardest_class`` is the class index of the hardest softness class.

    ``hop_s`` is the time between updates (the pipeline's hop, in seconds); the
    hard-inclusion durations are counted in it. The pipeline sets it again when
    its device (sample rate) changes, through ``set_hop_s``.
    """

    def __init__(self, settings: AlertSettings | None = None, hardest_class: int | None = None,
                 *, hop_s: float) -> None:
        self.settings = settings or AlertSettings()
        self.hardest_class = hardest_class
        self.set_hop_s(hop_s)
        self.reset()

    def set_hop_s(self, hop_s: float) -> None:
        """The time between updates (s); the hard-inclusion hop counts follow from it."""
        self._on_hops, self._off_hops = self.settings.hops(hop_s)
        self.hop_s = float(hop_s)

    def reset(self) -> None:
        """Forget everything except a lost sensor (which only the source can clear)."""
        lost = getattr(self, "_states", {}).get(AlertKind.SENSOR_LOST)
        self._states: dict[AlertKind, _State] = {k: _State() for k in AlertKind}
        if lost is not None:
            self._states[AlertKind.SENSOR_LOST] = lost
        self._hard_marked: np.ndarray | None = None
        self._hard_run = 0
        self._hard_quiet = 0
        self._active: tuple[Alert, ...] | None = None
        self._hard_described: tuple[tuple, tuple, str] | None = None  # mask key, taxels, text

    @property
    def active(self) -> tuple[Alert, ...]:
        if self._active is None:
            out = []
            for kind, s in self._states.items():  # in AlertKind order
                if s.raised_at is not None:
                    out.append(Alert(kind, s.message, s.raised_at, True, s.taxels, s.value))
            self._active = tuple(out)
        return self._active

    @property
    def sensor_lost(self) -> bool:
        return self._states[AlertKind.SENSOR_LOST].raised_at is not None

    def _set(self, kind: AlertKind, on: bool, time_s: float, message: str, value: float,
             taxels: tuple[tuple[int, int], ...] = ()) -> Alert | None:
        s = self._states[kind]
        if on:
            if s.raised_at is None or (s.value, s.taxels, s.message) != (value, taxels, message):
                self._active = None
            s.value, s.taxels, s.message = value, taxels, message
            if s.raised_at is None:
                s.raised_at = time_s
                return Alert(kind, message, time_s, True, taxels, value)
            return None
        if s.raised_at is not None:
            s.raised_at = None
            self._active = None
            return Alert(kind, f"{kind.value.replace('_', ' ')} cleared: {message}", time_s, False,
                         s.taxels, value)
        return None

    def hard_taxels(self, modulus_kpa: np.ndarray, class_index: np.ndarray, flag: np.ndarray,
                    contact: np.ndarray, neighbours: tuple[np.ndarray, np.ndarray] | None = None,
                    ) -> np.ndarray:
        """Mask of contacted taxels that look like a hard inclusion now (with per-taxel hysteresis).

        ``neighbours`` is ``neighbour_median_kpa`` of these arrays if already computed.
        """
        if neighbours is not None:
            neighbours = (np.asarray(neighbours[0])[None], np.asarray(neighbours[1])[None])
        one = (np.asarray(a)[None] for a in (modulus_kpa, class_index, flag, contact))
        return self.hard_taxels_hops(*one, neighbours)[0]

    def hard_taxels_hops(self, modulus_kpa: np.ndarray, class_index: np.ndarray, flag: np.ndarray,
                         contact: np.ndarray, neighbours: tuple[np.ndarray, np.ndarray] | None = None,
                         ) -> np.ndarray:
        """``hard_taxels`` of k consecutive hops (arrays ``(k, rows, cols)``), each marked after the one before.

        Everything but the per-taxel hysteresis is evaluated for all hops at once;
        feed the masks to ``update_marked`` in order.
        """
        st = self.settings
        usable = contact & (flag == Flag.OK) & np.isfinite(modulus_kpa)
        if self.hardest_class is not None:
            hard = usable & (class_index == self.hardest_class)
        else:
            hard = np.zeros(usable.shape, dtype=bool)
        if neighbours is None:
            neighbours = neighbour_median_kpa(modulus_kpa, usable, st.hard_radius_taxels)
        median, count = neighbours
        enough = usable & (count >= st.hard_min_neighbours)
        with np.errstate(invalid="ignore"):
            above_on = enough & (modulus_kpa > st.hard_factor_on * median)
            above_off = enough & (modulus_kpa > st.hard_factor_off * median)
        marked = np.empty(usable.shape, dtype=bool)
        prev = self._hard_marked if self._hard_marked is not None else np.zeros(usable.shape[1:], dtype=bool)
        for i in range(usable.shape[0]):
            # a marked taxel stays marked above hard_factor_off; a new one needs hard_factor_on
            np.copyto(marked[i], above_on[i])
            np.copyto(marked[i], above_off[i], where=prev)
            marked[i] |= hard[i]
            prev = marked[i]
        self._hard_marked = prev
        return marked

    def update(self, time_s: float, grasp_force_n: float, modulus_kpa: np.ndarray,
               class_index: np.ndarray, flag: np.ndarray, contact: np.ndarray,
               neighbours: tuple[np.ndarray, np.ndarray] | None = None) -> AlertUpdate:
        """Evaluate overforce and hard inclusion for one hop."""
        marked = self.hard_taxels(modulus_kpa, class_index, flag, contact, neighbours)
        return self.update_marked(time_s, grasp_force_n, modulus_kpa, marked)

    def update_marked(self, time_s: float, grasp_force_n: float, modulus_kpa: np.ndarray,
                      marked: np.ndarray) -> AlertUpdate:
        """``update`` for one hop whose hard-inclusion mask ``hard_taxels(_hops)`` already gave."""
        st = self.settings
        edges = []
        s = self._states[AlertKind.OVERFORCE]
        over = grasp_force_n >= (st.overforce_off_n if s.raised_at is not None else st.overforce_on_n)
        if over or s.raised_at is not None:  # the message is only read while raised or clearing
            msg = (f"grasp force {grasp_force_n:.1f} N above {st.overforce_on_n:g} N" if over
                   else f"grasp force {grasp_force_n:.1f} N below {st.overforce_off_n:g} N")
            edges.append(self._set(AlertKind.OVERFORCE, bool(over), time_s, msg, float(grasp_force_n)))

        any_marked = bool(marked.any())
        h = self._states[AlertKind.HARD_INCLUSION]
        if any_marked:
            self._hard_run += 1
            self._hard_quiet = 0
        else:
            self._hard_quiet += 1
            self._hard_run = 0
        if h.raised_at is None:
            on = self._hard_run >= self._on_hops
        else:
            on = self._hard_quiet < self._off_hops
        if on or h.raised_at is not None:  # as above: nothing to say while off and staying off
            if any_marked:
                value = float(modulus_kpa[marked].max())
                d = self._hard_described
                key = (marked.shape, marked.tobytes())
                if d is None or d[0] != key:
                    taxels = tuple((int(r), int(c)) for r, c in np.argwhere(marked))
                    self._hard_described = d = (key, taxels, _taxel_text(taxels))
                _, taxels, where = d
                msg = f"hard inclusion at taxel {where}, up to {value:.0f} kPa"
            else:
                taxels, value = h.taxels, h.value
                msg = h.message or "no hard taxel"
            edges.append(self._set(AlertKind.HARD_INCLUSION, on, time_s, msg, value, taxels))
        edges = tuple(e for e in edges if e is not None)
        return AlertUpdate(self.active, edges)

    def clear_all(self, time_s: float, why: str) -> AlertUpdate:
        """Clear every active alert (the source was stopped on purpose)."""
        edges = [self._set(kind, False, time_s, why, self._states[kind].value) for kind in AlertKind]
        self._hard_run = 0
        self._hard_marked = None
        return AlertUpdate(self.active, tuple(e for e in edges if e is not None))

    def set_sensor_lost(self, lost: bool, time_s: float, reason: str = "") -> AlertUpdate:
        """Raise (``lost``) or clear the sensor-lost alert; the source decides when it is lost."""
        msg = f"sensor lost: {reason}" if reason else "sensor lost"
        if not lost:
            msg = "sensor back"
        edges = []
        if lost:
            # Without data the other alerts are unknown: clear them, saying why.
            for kind in (AlertKind.OVERFORCE, AlertKind.HARD_INCLUSION):
                s = self._states[kind]
                edges.append(self._set(kind, False, time_s, "unknown while the sensor is lost", s.value))
            self._hard_run = 0
            self._hard_marked = None
        edges.append(self._set(AlertKind.SENSOR_LOST, lost, time_s, msg, float("nan")))
        return AlertUpdate(self.active, tuple(e for e in edges if e is not None))


@dataclass
class AlertLog:
    """Bounded log of edges, newest last (for panels and recordings)."""

    limit: int = 500
    edges: list[Alert] = field(default_factory=list)

    def extend(self, edges: tuple[Alert, ...]) -> None:
        self.edges.extend(edges)
        if len(self.edges) > self.limit:
            del self.edges[: len(self.edges) - self.limit]
