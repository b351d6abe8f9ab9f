"""A Palpate log as a ROS 2 bag (MCAP storage) of standard messages, and such a bag back as frames.

Qt-free; ``rosbags`` (pure Python, no ROS installation) writes and reads the bag
and its CDR. Topics (docs/ros2.md):

- ``/palpate/frames`` sensor_msgs/msg/Image ``16SC2`` (``16SC1`` for a force-only
  sensor): each frame's raw counts, rows x cols x films, little-endian;
- ``/palpate/map`` sensor_msgs/msg/Image ``32FC1``: each pipeline window's modulus
  in kPa (NaN no reading, -inf / +inf softer / stiffer than measurable; a
  force-only sensor's taxel forces in N);
- ``/palpate/force`` geometry_msgs/msg/WrenchStamped: the grasp force (N) as
  ``force.z``, normal to the jaw face;
- ``/palpate/jaw`` sensor_msgs/msg/JointState: the jaw gap, a prismatic joint
  ``jaw_gap`` in metres, at the first frame that reports one and at each frame
  where it changes (it holds until the next; a device that reports none has none);
- ``/palpate/tool_pose`` geometry_msgs/msg/PoseStamped: each recorded tool pose
  (a log recorded with ``--pose``), in metres, ``frame_id`` the tracker's reference
  (``Reference`` of ``ToolToReference``; the whole name when it is not ``AToB``);
  ``/palpate/jaw_angle`` sensor_msgs/msg/JointState: its jaw angles, a revolute
  joint ``jaw_angle`` in radians;
- ``/palpate/events`` std_msgs/msg/String: one JSON object per alert edge
  (docs/lsl.md's events) and per event of the log (markers, source states ...);
- ``/palpate/device``, ``/palpate/calibration`` std_msgs/msg/String: the TOML files
  the log embeds, and ``/palpate/device_info`` the frames' own description (its
  JSON, ``devices.device_codec``: the device id picks its calibration's
  equilibration), once each, at the first frame.

Every header stamp (and the bag's own time of each message) is the frame's time
on the log's clock: the log's first frame's wall-clock time plus its ``t_s``.
"""

from __future__ import annotations

import json
import math
import shutil
import tempfile
from pathlib import Path

import numpy as np

from devices.errors import FileFormatError, InvalidValueError

FRAMES_TOPIC = "/palpate/frames"
MAP_TOPIC = "/palpate/map"
FORCE_TOPIC = "/palpate/force"
EVENTS_TOPIC = "/palpate/events"
JAW_TOPIC = "/palpate/jaw"
JAW_JOINT = "jaw_gap"
POSE_TOPIC = "/palpate/tool_pose"
JAW_ANGLE_TOPIC = "/palpate/jaw_angle"
JAW_ANGLE_JOINT = "jaw_angle"
DEVICE_TOPIC = "/palpate/device"
DEVICE_INFO_TOPIC = "/palpate/device_info"
CALIBRATION_TOPIC = "/palpate/calibration"
FRAME_ID = "palpate_jaw"
BAG_VERSION = 8  # rosbag2 metadata version 8 (the older of the two rosbags writes)


def _typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def _finite_or_none(x) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def _json_safe(value):
    """Log event data as strict JSON (non-finite numbers null)."""
    if isinstance(value, float):
        return _finite_or_none(value)
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    return value


class _Messages:
    """The message classes of the typestore and the few constructors the export needs."""

    def __init__(self, store) -> None:
        t = store.types
        self.store = store
        self._time = t["builtin_interfaces/msg/Time"]
        self._header = t["std_msgs/msg/Header"]
        self._image = t["sensor_msgs/msg/Image"]
        self._wrench_stamped = t["geometry_msgs/msg/WrenchStamped"]
        self._wrench = t["geometry_msgs/msg/Wrench"]
        self._vector = t["geometry_msgs/msg/Vector3"]
        self._string = t["std_msgs/msg/String"]
        self._joint_state = t["sensor_msgs/msg/JointState"]
        self._pose_stamped = t["geometry_msgs/msg/PoseStamped"]
        self._pose = t["geometry_msgs/msg/Pose"]
        self._point = t["geometry_msgs/msg/Point"]
        self._quaternion = t["geometry_msgs/msg/Quaternion"]

    def header(self, stamp_ns: int, frame_id: str = FRAME_ID):
        return self._header(stamp=self._time(sec=int(stamp_ns // 1_000_000_000),
                                             nanosec=int(stamp_ns % 1_000_000_000)), frame_id=frame_id)

    def image(self, stamp_ns: int, values: np.ndarray, encoding: str):
        rows, cols = values.shape[:2]
        data = np.ascontiguousarray(values).view(np.uint8).reshape(-1)
        return self._image(header=self.header(stamp_ns), height=rows, width=cols, encoding=encoding,
                           is_bigendian=0, step=data.size // rows, data=data)

    def force(self, stamp_ns: int, grasp_force_n: float):
        zero = self._vector(x=0.0, y=0.0, z=0.0)
        return self._wrench_stamped(header=self.header(stamp_ns), wrench=self._wrench(
            force=self._vector(x=0.0, y=0.0, z=float(grasp_force_n)), torque=zero))

    def string(self, text: str):
        return self._string(data=text)

    def jaw(self, stamp_ns: int, gap_mm: float):
        empty = np.zeros(0, np.float64)
        return self._joint_state(header=self.header(stamp_ns), name=[JAW_JOINT],
                                 position=np.array([gap_mm / 1000.0]), velocity=empty, effort=empty)


    def pose(self, stamp_ns: int, name: str, matrix: np.ndarray):
        from devices.poses import quaternion_from_matrix

        head, to, reference = name.rpartition("To")
        header = self.header(stamp_ns, reference if head and to and reference else name)
        x, y, z = (float(v) / 1000.0 for v in matrix[:3, 3])
        qx, qy, qz, qw = quaternion_from_matrix(matrix)
        return self._pose_stamped(header=header, pose=self._pose(
            position=self._point(x=x, y=y, z=z), orientation=self._quaternion(x=qx, y=qy, z=qz, w=qw)))

    def jaw_angle(self, stamp_ns: int, angle_deg: float):
        empty = np.zeros(0, np.float64)
        return self._joint_state(header=self.header(stamp_ns), name=[JAW_ANGLE_JOINT],
                                 position=np.array([math.radians(angle_deg)]), velocity=empty, effort=empty)


def export_bag(rec, out: Path, progress=None) -> dict:
    """Write the log ``rec`` as a ROS 2 bag directory ``out`` (which must not exist); counts per topic.

    Written in a temporary directory beside ``out`` and moved into place at the
    end, so a failure or an interrupt leaves nothing half written.
    """
    from rosbags.rosbag2 import StoragePlugin, Writer

    from app.publishers import alert_event
    from devices import device_codec
    from devices.log import CALIBRATION_ATTACHMENT, DEVICE_ATTACHMENT
    from sim.analysis import pipeline_for_recording

    out = Path(out)
    pipeline, _ = pipeline_for_recording(rec)
    msgs = _Messages(_typestore())
    store = msgs.store
    info = rec.info
    frame_encoding = f"16SC{info.films}"
    first_ns = int(rec.first_ns)
    counts = {FRAMES_TOPIC: 0, MAP_TOPIC: 0, FORCE_TOPIC: 0, JAW_TOPIC: 0, EVENTS_TOPIC: 0, POSE_TOPIC: 0,
              JAW_ANGLE_TOPIC: 0}
    # (an older log's jaw events are in its frames' gaps, published on /palpate/jaw)
    log_events = sorted((e for e in rec.events if e.kind != "jaw"), key=lambda e: e.time_s)
    poses = rec.poses
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".part", dir=out.parent))
    try:
        with Writer(staging / out.name, version=BAG_VERSION, storage_plugin=StoragePlugin.MCAP) as w:
            conn = {topic: w.add_connection(topic, msgtype, typestore=store) for topic, msgtype in (
                (FRAMES_TOPIC, "sensor_msgs/msg/Image"), (MAP_TOPIC, "sensor_msgs/msg/Image"),
                (FORCE_TOPIC, "geometry_msgs/msg/WrenchStamped"), (JAW_TOPIC, "sensor_msgs/msg/JointState"),
                (EVENTS_TOPIC, "std_msgs/msg/String"),
                (DEVICE_TOPIC, "std_msgs/msg/String"), (CALIBRATION_TOPIC, "std_msgs/msg/String"),
                (DEVICE_INFO_TOPIC, "std_msgs/msg/String"),
                # a log recorded with a pose source: its poses and jaw angles (none: no such topics)
                *(((POSE_TOPIC, "geometry_msgs/msg/PoseStamped"), (JAW_ANGLE_TOPIC, "sensor_msgs/msg/JointState"))
                  if len(poses) else ()))}

            def put(topic: str, stamp_ns: int, msg, msgtype: str) -> None:
                w.write(conn[topic], stamp_ns, store.serialize_cdr(msg, msgtype))
                if topic in counts:
                    counts[topic] += 1

            put(DEVICE_INFO_TOPIC, first_ns, msgs.string(json.dumps(device_codec.to_json(info))),
                "std_msgs/msg/String")
            for topic, name in ((DEVICE_TOPIC, DEVICE_ATTACHMENT), (CALIBRATION_TOPIC, CALIBRATION_ATTACHMENT)):
                if name in rec.attachments:
                    text = bytes(rec.attachments[name].data).decode("utf-8")
                    put(topic, first_ns, msgs.string(text), "std_msgs/msg/String")

            def event(stamp_ns: int, payload: dict) -> None:
                text = json.dumps(_json_safe(payload), allow_nan=False, separators=(",", ":"))
                put(EVENTS_TOPIC, stamp_ns, msgs.string(text), "std_msgs/msg/String")

            def log_events_until(t_s: float) -> None:
                while log_events and log_events[0].time_s <= t_s:
                    e = log_events.pop(0)
                    event(first_ns + round(e.time_s * 1e9),
                          {**e.data, "kind": e.kind, "text": e.text, "log_time_s": e.time_s})

            duration = max(rec.duration_s, 1e-9)
            last_gap = math.nan
            for block, t_s in rec.blocks():
                stamps = first_ns + np.rint(np.asarray(t_s) * 1e9).astype(np.int64)
                frames = np.asarray(block.counts, dtype="<i2")
                gaps = block.jaw_gap_mm  # each frame's (older logs' jaw events reach the frames too)
                for k in range(len(block)):
                    log_events_until(float(t_s[k]))
                    put(FRAMES_TOPIC, int(stamps[k]), msgs.image(int(stamps[k]), frames[k], frame_encoding),
                        "sensor_msgs/msg/Image")
                    if gaps is not None and math.isfinite(gaps[k]) and gaps[k] != last_gap:
                        last_gap = float(gaps[k])
                        put(JAW_TOPIC, int(stamps[k]), msgs.jaw(int(stamps[k]), last_gap),
                            "sensor_msgs/msg/JointState")
                for m in pipeline.process(block):
                    stamp = first_ns + round(m.t_s * 1e9)
                    values = m.total_force_n if m.force_only else m.modulus_or_bound_kpa()
                    put(MAP_TOPIC, stamp, msgs.image(stamp, np.asarray(values, "<f4"), "32FC1"),
                        "sensor_msgs/msg/Image")
                    put(FORCE_TOPIC, stamp, msgs.force(stamp, m.grasp_force_n),
                        "geometry_msgs/msg/WrenchStamped")
                    for a in m.edges:
                        event(stamp, alert_event(a))
                if progress is not None:
                    progress(float(t_s[-1]) / duration)
            log_events_until(math.inf)
            for r in poses.records:  # the tool's poses, on the same clock
                stamp = first_ns + round(r.time_s * 1e9)
                if r.matrix is not None:
                    put(POSE_TOPIC, stamp, msgs.pose(stamp, r.name, r.matrix), "geometry_msgs/msg/PoseStamped")
                if math.isfinite(r.jaw_angle_deg):
                    put(JAW_ANGLE_TOPIC, stamp, msgs.jaw_angle(stamp, r.jaw_angle_deg), "sensor_msgs/msg/JointState")
        (staging / out.name).rename(out)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return counts


# import
def read_bag(path: Path, device_toml: bytes | None = None) -> dict:
    """What ``palpate import --format ros2`` needs of a bag: its device, calibration, frames and events.

    The frames are checked whole here (encoding, shape, increasing stamps), so a
    bad bag is one line before anything is written. ``device_toml``: a device
    file that overrides the bag's own (``/palpate/device``).
    """
    import tomllib

    from feedback.device_config import DEFAULT_DEVICE, parse_device_config

    path = Path(path)
    texts, frames, events, jaw = _read_topics(path)
    source = "the bag's /palpate/device"
    if device_toml is None:
        if DEVICE_TOPIC in texts:
            device_toml = texts[DEVICE_TOPIC].encode()
        else:
            device_toml, source = DEFAULT_DEVICE.read_bytes(), "the shipped device file"
    else:
        source = "--device-file"
    try:
        device = parse_device_config(tomllib.loads(device_toml.decode("utf-8")), f"{path}: {source}")
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise FileFormatError(f"{path}: {source} is not a device file: {exc}") from None
    info = device.info
    if DEVICE_INFO_TOPIC in texts:  # the frames' own description, where the bag carries it
        info = _frames_info(path, texts[DEVICE_INFO_TOPIC], info, source)
    if not frames:
        raise FileFormatError(f"ROS 2 bag {path}: no {FRAMES_TOPIC} messages (sensor_msgs/msg/Image of raw "
                              "counts): a Palpate log is made of frames, and maps alone cannot be analysed again")
    stamps = np.array([s for s, _ in frames], dtype=np.int64)
    bad = np.flatnonzero(np.diff(stamps) <= 0)
    if len(bad):
        raise FileFormatError(f"ROS 2 bag {path}: {FRAMES_TOPIC} message {int(bad[0]) + 1} is not later than "
                              "the one before (frames must be in time order)")
    want = f"16SC{info.films}"
    counts = np.empty((len(frames), *info.shape), dtype=np.int16)
    for i, (_, img) in enumerate(frames):
        if (img.encoding, img.height, img.width) != (want, info.rows, info.cols) \
                or len(img.data) != info.rows * info.cols * info.films * 2:
            raise FileFormatError(
                f"ROS 2 bag {path}: {FRAMES_TOPIC} message {i}: {img.encoding} {img.height} x {img.width} "
                f"({len(img.data)} bytes), but {source} describes {want} {info.rows} x {info.cols}")
        order = ">i2" if img.is_bigendian else "<i2"
        counts[i] = np.frombuffer(bytes(img.data), dtype=order).reshape(info.shape)
    t_s = (stamps - stamps[0]) / 1e9
    gaps = None
    if jaw:  # each frame's gap: the latest jaw state at or before it (NaN before the first)
        jaw.sort()
        at = np.array([s for s, _ in jaw], dtype=np.int64)
        value = np.array([g for _, g in jaw] + [np.nan])
        index = np.searchsorted(at, stamps, "right") - 1
        gaps = np.where(index >= 0, value[index], np.nan)
    # the log's own events (markers, jaw gaps, source states ...) carry log_time_s; the pipeline's
    # alert edges do not: the pipeline makes them again from the frames
    kept = [(float(e["log_time_s"]), e) for e in events
            if isinstance(e.get("kind"), str) and isinstance(e.get("log_time_s"), int | float)]
    return {"info": info, "toml": device_toml, "calibration_toml": texts.get(CALIBRATION_TOPIC, "").encode() or None,
            "counts": counts, "t_s": t_s, "jaw_gap_mm": gaps, "events": kept, "device_source": source}


def _frames_info(path: Path, text: str, device, source: str):
    """The bag's /palpate/device_info, checked against the device file's shape and rate."""
    from devices import device_codec

    try:
        info = device_codec.from_json(json.loads(text), f"{path}: {DEVICE_INFO_TOPIC} ")
    except json.JSONDecodeError as exc:
        raise FileFormatError(f"ROS 2 bag {path}: {DEVICE_INFO_TOPIC} is not JSON: {exc}") from None
    if (info.shape, info.sample_rate_hz) != (device.shape, device.sample_rate_hz):
        raise FileFormatError(f"ROS 2 bag {path}: its frames are {info.rows} x {info.cols} x {info.films} at "
                              f"{info.sample_rate_hz:g} Hz ({DEVICE_INFO_TOPIC}), but {source} describes "
                              f"{device.rows} x {device.cols} x {device.films} at {device.sample_rate_hz:g} Hz")
    return info


def _read_topics(path: Path):
    """The bag's device and calibration texts, its frames (stamp ns, Image) and its events (dicts)."""
    from rosbags.rosbag2 import Reader

    store = _typestore()
    texts: dict[str, str] = {}
    frames: list = []
    events: list[dict] = []
    jaw: list[tuple[int, float]] = []  # (stamp ns, gap mm)
    try:
        with Reader(path) as reader:
            wanted = [c for c in reader.connections if c.topic in
                      (FRAMES_TOPIC, JAW_TOPIC, EVENTS_TOPIC, DEVICE_TOPIC, CALIBRATION_TOPIC, DEVICE_INFO_TOPIC)]
            for c in wanted:
                expect = {FRAMES_TOPIC: "sensor_msgs/msg/Image",
                          JAW_TOPIC: "sensor_msgs/msg/JointState"}.get(c.topic, "std_msgs/msg/String")
                if c.msgtype != expect:
                    raise FileFormatError(f"ROS 2 bag {path}: {c.topic} is {c.msgtype}, expected {expect}")
            for c, _bag_time_ns, raw in reader.messages(connections=wanted):
                msg = store.deserialize_cdr(raw, c.msgtype)
                if c.topic == FRAMES_TOPIC:
                    s = msg.header.stamp
                    frames.append((int(s.sec) * 1_000_000_000 + int(s.nanosec), msg))
                elif c.topic == JAW_TOPIC:
                    names = list(msg.name)
                    if JAW_JOINT in names and len(msg.position) > names.index(JAW_JOINT):
                        s = msg.header.stamp
                        jaw.append((int(s.sec) * 1_000_000_000 + int(s.nanosec),
                                    float(msg.position[names.index(JAW_JOINT)]) * 1000.0))
                elif c.topic == EVENTS_TOPIC:
                    try:
                        e = json.loads(msg.data)
                    except json.JSONDecodeError:
                        continue  # another program's text event: nothing Palpate can give back
                    if isinstance(e, dict):
                        events.append(e)
                else:
                    texts.setdefault(c.topic, msg.data)
    except FileFormatError:
        raise
    except Exception as exc:  # noqa: BLE001 - rosbags raises its own kinds for a bad bag: one line
        raise FileFormatError(f"ROS 2 bag {path} cannot be read: {' '.join(str(exc).split())}") from None
    return texts, frames, events, jaw


def check_bag_path(out: str, option: str) -> Path:
    """``out`` for a new bag directory: its parent exists, it does not (a bag is never written over)."""
    p = Path(out)
    if p.exists() or p.is_symlink():
        raise InvalidValueError(f"{option} {out}: already exists (a ROS 2 bag is a new directory)")
    if not p.parent.is_dir():
        raise InvalidValueError(f"{option} {out}: directory {p.parent} does not exist")
    return p
