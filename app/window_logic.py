"""The window's Logic: what is open, what the person chose, and what follows (Qt-free).

3D Slicer's split: this does the work without a widget; the window and the
mode widgets only bind to it. It owns the backend, the ``Parameters`` and the
``Session`` of the open source, and applies the settings that reach the
pipeline (overforce) at once. Whoever needs to know that a source was opened
or closed (a mode's widget redrawing its context) registers with
``on_attach``.
"""

from __future__ import annotations

from collections.abc import Callable

from app.backend import Opened, TrainingControl
from app.parameters import Parameters
from app.publishers import Publishers
from app.session import PipelineLike, Session
from app.sources.log import ReplayControl
from devices.errors import InvalidValueError
from devices.types import DeviceInfo


class WindowLogic:
    """One open source at a time (or none), its session, and the settings that reach it."""

    def __init__(self, backend, parameters: Parameters) -> None:
        self.backend = backend
        self.parameters = parameters
        self.session: Session | None = None
        self.opened: Opened | None = None
        self._attach_listeners: list[Callable[[Opened | None], None]] = []
        parameters.observe("overforce_threshold_n", self._set_overforce_threshold)
        parameters.observe("publish_lsl", self._set_publishing, now=False)
        parameters.observe("serve_igtl", self._set_serving, now=False)
        parameters.observe("pose_source", lambda _v: self._set_pose(), now=False)
        parameters.observe("jaw_gap_from_pose", lambda _v: self._set_pose(), now=False)
        # the settings a person changes in the window are part of the record: what the alerts
        # meant (overforce), what the surgeon saw and heard (colour, sound)
        self._recorded = [p.key for p in parameters.declared.values() if p.group]
        for key in self._recorded:
            parameters.observe(key, lambda value, key=key: self._note_setting(key, value), now=False)

    def on_attach(self, fn: Callable[[Opened | None], None]) -> None:
        """Call ``fn(opened)`` whenever a source is attached, ``fn(None)`` when it is detached."""
        self._attach_listeners.append(fn)

    # sources
    def open(self, spec: str) -> Opened:
        """Open ``sim:NAME``, ``serial:PATH`` or ``log:FILE`` and start streaming it."""
        opened = self.backend.open(spec)
        self.attach(opened)
        return opened

    def attach(self, opened: Opened) -> None:
        self.detach()
        self.opened = opened
        self.session = Session(opened.source, self._make_pipeline, label=opened.label, files=opened.files)
        self.session.settings = {key: self.parameters[key] for key in self._recorded}
        self.session.start()
        self._set_publishing(self.parameters["publish_lsl"])
        self._set_serving(self.parameters["serve_igtl"])
        try:
            self._set_pose()
        except (OSError, ValueError) as exc:  # the source stays open; the setting is said wrong
            self.session.error = f"tool pose: {' '.join(str(exc).split())}"
        for fn in self._attach_listeners:
            fn(opened)

    def detach(self) -> None:
        if self.session is not None:
            self.session.stop()
        was_open = self.opened is not None
        self.session = None
        self.opened = None
        if was_open:
            for fn in self._attach_listeners:
                fn(None)

    def _make_pipeline(self, info: DeviceInfo) -> PipelineLike:
        own = self.opened.make_pipeline if self.opened is not None else None
        pipeline = (own or self.backend.make_pipeline)(info)  # a log reads with the files it embeds
        pipeline.set_overforce_threshold(self.parameters["overforce_threshold_n"])
        return pipeline

    def _set_overforce_threshold(self, threshold_n: float) -> None:
        s = self.session
        if s is not None and s.pipeline is not None:
            s.pipeline.set_overforce_threshold(threshold_n)

    def _note_setting(self, key: str, value) -> None:
        """A changed setting: an event in the session's log and on LSL (unchanged values are not)."""
        s = self.session
        if s is not None and s.settings.get(key) != value:
            label = self.parameters.declared[key].label.rstrip(":") or key
            s.note_setting(key, value, f"{label} set to {value}")

    def _set_publishing(self, on: bool) -> None:
        """Publish the open source's maps, force and events on LSL (docs/lsl.md), or stop."""
        self._set_output("lsl", on, lambda _label: self.backend.make_publisher(self.session))

    def _set_serving(self, on: bool) -> None:
        """Serve them over OpenIGTLink on loopback (docs/igtl.md), or stop."""
        self._set_output("igtl", on, lambda label: self.backend.make_igtl_server(label))

    def _set_pose(self) -> None:
        """Take the tool's pose from the ``pose_source`` setting (and the jaw gap from its jaw angle when
        ``jaw_gap_from_pose`` is on), or from nothing; a bad spec raises (one line in the status bar)."""
        s = self.session
        if s is None:
            return
        spec = self.parameters["pose_source"].strip()
        if not spec:
            s.set_pose_feed(None)
            return
        from app.pose_feed import PoseFeed
        from devices.poses import open_pose_source

        hinge = s.files.device_config.hinge_mm if s.files is not None else None
        s.set_pose_feed(PoseFeed(open_pose_source(spec), hinge_mm=hinge,
                                 jaw_gap_from_pose=self.parameters["jaw_gap_from_pose"]))

    def _set_output(self, name: str, on: bool, make) -> None:
        """Add or remove one of the session's publications (``app.publishers.Publishers``)."""
        s = self.session
        if s is None:
            return
        outputs = s.publisher
        if on == (outputs is not None and name in outputs):
            return
        if on:
            made = make(s.label)  # may fail (a port in use): one line in the status bar
            if outputs is None:
                outputs = Publishers()
                s.start_publishing(outputs)
            outputs.add(name, made)
        elif outputs is not None:
            outputs.remove(name)
            if not len(outputs):
                s.stop_publishing()

    def publishing_text(self) -> str:
        """What the status bar says the session publishes ("" nothing)."""
        outputs = self.session.publisher if self.session is not None else None
        parts = []
        if outputs is not None and "lsl" in outputs:
            parts.append("publishing on LSL (no authentication)")
        if outputs is not None and "igtl" in outputs:
            parts.append(f"serving OpenIGTLink on {outputs.members['igtl'].address} (no authentication)")
        if self.session is not None and self.session.pose_feed is not None:
            parts.append(self.session.pose_feed.status())
        return "  |  ".join(parts)

    @property
    def training(self) -> TrainingControl | None:
        return self.opened.training if self.opened is not None else None

    @property
    def replay(self) -> ReplayControl | None:
        return self.opened.replay if self.opened is not None else None

    def need_session(self, what: str) -> Session:
        if self.session is None:
            raise InvalidValueError(f"no source open: {what}")
        return self.session

    def select_taxel(self, taxel: tuple[int, int] | None) -> None:
        self.need_session("open one before selecting a taxel").select(taxel)
