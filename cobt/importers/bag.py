"""ROS bags (ROS 1 ``.bag``; ROS 2 sqlite3 ``.db3`` and MCAP ``.mcap``, or their directory with
``metadata.yaml``) read into a :class:`~cobt.demonstration.Demonstration`, with ``rosbags``.

What to read is named by *sources*:

- end effector (TCP) pose, robot base frame: ``tf:PARENT:CHILD`` — the TF chain from PARENT to
  CHILD through ``/tf`` and ``/tf_static`` (static transforms included), composed along the tree —
  or a topic of ``geometry_msgs`` PoseStamped / TransformStamped / PoseWithCovarianceStamped /
  Pose / Transform or ``nav_msgs/Odometry``; or, instead, ``joints``: a ``sensor_msgs/JointState``
  topic of the UR5e's joint angles, turned into TCP poses by :func:`cobt.kinematics.fk`;
- gripper: ``TOPIC[:FIELD]`` — JointState (``position[0]``, or FIELD names a joint), Float64
  (``data``), or FIELD a dotted path to any numeric field (``position.x``, ``position[1]``);
- objects: ``NAME=SOURCE`` — a pose topic or ``tf:PARENT:CHILD``, in the base frame, or in a
  tracker's frame mapped into it by ``tracker_to_base`` (see :mod:`cobt.calibration`).

Times are message header stamps (a stream whose stamps are zero or lie over a minute from the bag's
own clock uses the time it was recorded instead), in seconds from the bag's start. Every stream is
resampled onto the end effector's clock (its samples between ``start`` and ``end``): positions
linearly, quaternions by slerp, the gripper linearly (or by the nearest sample); outside a stream's
span its first or last sample is held.

The common message types are decoded straight from their bytes (:mod:`cobt.importers.wire`);
rosbags decodes the rest from the definitions the bag carries.

Long because one bag holds every stream kind (TF chains, pose topics, joint states, numeric fields) and each needs its own reader and its own error listing what the bag has.
"""

from __future__ import annotations

import re
import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..demonstration import Demonstration, from_arrays
from ..geometry import Pose
from ..kinematics import fk
from ..sim.model import JOINT_NAMES, TCP_OFFSET
from . import RecordingError, wire
from .streams import INTERPOLATIONS, PoseStream, compose, invert, resample_numbers

BAG_SUFFIXES = (".bag", ".db3", ".mcap")
TF_TOPICS = ("/tf", "/tf_static")
STAMP_CLOCK_TOLERANCE_S = (
    60.0  # header stamps further than this from the bag clock are another clock
)
UR_JOINT_NAMES = tuple(f"{n}_joint" for n in JOINT_NAMES)  # as the ROS UR driver names them

# Pose message types (without the ``/msg/`` part) and the attribute path to their pose.
POSE_TYPES = {
    "geometry_msgs/PoseStamped": ("pose", "position", "orientation"),
    "geometry_msgs/TransformStamped": ("transform", "translation", "rotation"),
    "geometry_msgs/PoseWithCovarianceStamped": ("pose.pose", "position", "orientation"),
    "nav_msgs/Odometry": ("pose.pose", "position", "orientation"),
    "geometry_msgs/Pose": ("", "position", "orientation"),
    "geometry_msgs/Transform": ("", "translation", "rotation"),
}
JOINT_STATE = "sensor_msgs/JointState"
_NUMERIC = (int, float, np.number, np.bool_, bool)
_OBJECT_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_-]{0,63}")


@dataclass(frozen=True)
class TopicInfo:
    """A topic of a bag: its message type (ROS 2 spelling, ``pkg/msg/Type``) and message count."""

    name: str
    msgtype: str
    count: int


@dataclass(frozen=True)
class TfLink:
    """One TF edge: ``parent`` → ``child``, ``static`` (from /tf_static) or with ``count`` stamps."""

    parent: str
    child: str
    static: bool
    count: int


@dataclass(frozen=True)
class BagContents:
    """What a bag holds: its topics, the TF links found on /tf and /tf_static (if read), its start
    (ns, the bag clock) and duration (s)."""

    path: str
    topics: tuple[TopicInfo, ...]
    tf_links: tuple[TfLink, ...]
    start_ns: int
    duration: float

    def topic_list(self) -> str:
        return ", ".join(f"{t.name} ({t.msgtype}, {t.count})" for t in self.topics) or "none"

    def frame_list(self) -> str:
        if not self.tf_links:
            return "none (no TF messages)"
        return ", ".join(
            f"{x.parent} -> {x.child} ({'static' if x.static else f'{x.count} stamps'})"
            for x in self.tf_links
        )


def is_bag(path: str | Path) -> bool:
    """True for a path that names a bag: a ROS 2 bag directory (with ``metadata.yaml``) or a
    ``.bag``, ``.db3`` or ``.mcap`` file."""
    p = Path(path)
    return (p.is_dir() and (p / "metadata.yaml").exists()) or p.suffix in BAG_SUFFIXES


def read_bag(
    path: str | Path,
    ee: str | None = None,
    joints: str | None = None,
    gripper: str | None = None,
    objects: Mapping[str, str] | None = None,
    start: float | None = None,
    end: float | None = None,
    tcp_offset: float | Pose = TCP_OFFSET,
    tracker_to_base: Pose | None = None,
    joint_names: Sequence[str] = UR_JOINT_NAMES,
    gripper_interpolation: str = "linear",
) -> Demonstration:
    """Read a bag into a validated demonstration (module docstring: sources, clock, resampling).

    ``ee`` the TCP pose source in the base frame, or ``joints`` a JointState topic (UR5e FK with
    ``tcp_offset``: metres along the flange z axis, or a flange→TCP pose); ``gripper``
    ``TOPIC[:FIELD]``; ``objects`` name → source; ``start``/``end`` crop, seconds from the bag's
    start; ``tracker_to_base`` the pose of the objects' frame in the base frame (T_base_tracker);
    ``joint_names`` the six arm joints in DH order, matched by suffix (``ur_shoulder_pan_joint``
    matches ``shoulder_pan_joint`` and ``shoulder_pan``).

    Raises RecordingError naming the missing topic, frame or field and listing what the bag has.
    """
    if (ee is None) == (joints is None):
        raise RecordingError(
            f"{path}: give exactly one end-effector source: ee (tf:PARENT:CHILD or a pose topic) "
            "or joints (a sensor_msgs/JointState topic)"
        )
    if gripper is None:
        raise RecordingError(
            f"{path}: no gripper source; give TOPIC[:FIELD] (JointState, Float64, ...)"
        )
    if gripper_interpolation not in INTERPOLATIONS:
        raise RecordingError(
            f"gripper interpolation {gripper_interpolation!r} is not one of {', '.join(INTERPOLATIONS)}"
        )
    objects = dict(objects or {})
    if not objects:
        raise RecordingError(
            f"{path}: no objects; give at least one NAME=TOPIC or NAME=tf:PARENT:CHILD"
        )
    for name in objects:
        if not _OBJECT_NAME.fullmatch(name):
            raise RecordingError(
                f"object name {name!r} is not valid: a letter, then letters, digits, '_' or '-'"
            )
    if start is not None and end is not None and end <= start:
        raise RecordingError(f"{path}: crop end {end} s is not after its start {start} s")

    ee_source = ee if ee is not None else joints
    if ee_source is None:
        raise RecordingError(
            f"{path}: no end effector: give ee (tf:PARENT:CHILD or a pose topic) "
            "or joints (a JointState topic)"
        )
    with _Bag(path) as bag:
        sources = [ee_source, gripper.split(":")[0], *objects.values()]
        needed = {s for s in sources if not s.startswith("tf:")}
        if any(s.startswith("tf:") for s in sources):
            needed |= set(TF_TOPICS)
        bag.preload(needed)
        if joints is not None:
            ee_t, q = bag.joint_angles(joints, joint_names)
            pose = fk(q, tcp_offset)
            ee_stream = PoseStream.build(ee_t, pose[:, :3], pose[:, 3:])
            ee_label = f"joints {joints}"
        else:
            ee_stream = bag.pose_source(ee_source, "end effector")
            ee_label = ee_source
        if ee_stream.static:
            raise RecordingError(
                f"{path}: the end-effector source {ee_label} never changes (only static transforms)"
            )
        clock = ee_stream.t
        lo = -np.inf if start is None else start
        hi = np.inf if end is None else end
        clock = clock[(clock >= lo) & (clock <= hi)]
        if len(clock) < 2:
            raise RecordingError(
                f"{path}: the end effector ({ee_label}) has {len(clock)} sample(s) between "
                f"{start if start is not None else 'the start'} and {end if end is not None else 'the end'}"
                f" s; its samples span {ee_stream.t[0]:.3f}–{ee_stream.t[-1]:.3f} s from the bag's start"
            )
        ee_p, ee_q = ee_stream.at(clock)
        g_t, g_v = bag.number_source(gripper)
        grip = resample_numbers(g_t, g_v, clock, gripper_interpolation)
        tracks = {}
        for name, source in objects.items():
            stream = bag.pose_source(source, f"object {name!r}")
            p, q = stream.at(clock)
            if tracker_to_base is not None:
                n = len(clock)
                base = (
                    np.repeat(tracker_to_base.position[None], n, 0),
                    np.repeat(tracker_to_base.quaternion[None], n, 0),
                )
                p, q = compose(base, (p, q))
            tracks[name] = np.hstack([p, q])
    return from_arrays(clock, np.hstack([ee_p, ee_q]), grip, tracks, source=str(path))


def bag_contents(path: str | Path) -> BagContents:
    """The topics and TF links of a bag (for listing what it has)."""
    with _Bag(path) as bag:
        bag.tf()
        return bag.contents()


def parse_tf_source(source: str) -> tuple[str, str] | None:
    """``tf:PARENT:CHILD`` → (PARENT, CHILD) without leading slashes; None for a topic."""
    if not source.startswith("tf:"):
        return None
    parts = source[3:].split(":")
    if len(parts) != 2 or not all(p.strip("/") for p in parts):
        raise RecordingError(
            f"TF source {source!r} is not of the form tf:PARENT:CHILD (e.g. tf:base:tool0)"
        )
    return parts[0].strip("/"), parts[1].strip("/")


def _short(msgtype: str) -> str:
    return msgtype.replace("/msg/", "/")


class _Bag:
    """An open bag: message reading by topic, on the bag-start clock (seconds)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._tf: dict[tuple[str, str], PoseStream] | None = None
        self._tf_links: list[TfLink] = []
        self._raw: dict[str, list] = {}

    def __enter__(self) -> _Bag:
        from rosbags.highlevel import AnyReader, AnyReaderError
        from rosbags.typesys import Stores, get_typestore

        if not self.path.exists():
            raise RecordingError(f"{self.path}: no such bag (file or ROS 2 bag directory)")
        if self.path.is_dir() and not (self.path / "metadata.yaml").exists():
            raise RecordingError(
                f"{self.path}: a directory without metadata.yaml is not a ROS 2 bag; give the "
                "bag directory, or a .bag, .db3 or .mcap file"
            )
        if not self.path.is_dir() and self.path.suffix not in BAG_SUFFIXES:
            raise RecordingError(
                f"{self.path}: not a bag; give a ROS 2 bag directory or a file ending in "
                f"{', '.join(BAG_SUFFIXES)}"
            )
        store = Stores.ROS1_NOETIC if self.path.suffix == ".bag" else Stores.LATEST
        try:
            self.reader = AnyReader([self.path], default_typestore=get_typestore(store))
            self.reader.open()
        except (AnyReaderError, OSError, ValueError, KeyError) as exc:
            raise RecordingError(f"{self.path}: cannot open the bag ({exc})") from None
        self.start_ns = int(self.reader.start_time)
        self.topics = {
            name: TopicInfo(name, info.msgtype or "mixed types", int(info.msgcount))
            for name, info in sorted(self.reader.topics.items())
        }
        return self

    def __exit__(self, *exc) -> None:
        self.reader.close()

    def contents(self) -> BagContents:
        duration = max(0, int(self.reader.end_time) - self.start_ns) / 1e9
        return BagContents(
            str(self.path),
            tuple(self.topics.values()),
            tuple(self._tf_links),
            self.start_ns,
            duration,
        )

    # --- messages -----------------------------------------------------------------------------

    def _topic(self, topic: str, what: str) -> TopicInfo:
        if topic not in self.topics:
            raise RecordingError(
                f"{self.path}: no topic {topic!r} ({what}); the bag's topics are: "
                f"{self.contents().topic_list()}"
            )
        return self.topics[topic]

    def preload(self, topics) -> None:
        """Read the raw messages of ``topics`` (those the bag has) in one pass over the file."""
        from rosbags.highlevel import AnyReaderError

        wanted = {t for t in topics if t in self.topics and t not in self._raw}
        conns = [c for c in self.reader.connections if c.topic in wanted]
        if not conns:
            return
        raw: dict[str, list] = {t: [] for t in wanted}
        try:
            for conn, t_ns, data in self.reader.messages(connections=conns):
                raw[conn.topic].append((conn.msgtype, t_ns, data))
        except (AnyReaderError, KeyError, OSError) as exc:
            raise RecordingError(f"{self.path}: cannot read messages ({exc})") from None
        self._raw.update(raw)

    def _messages(self, topic: str):
        """(receive time ns, message) of every message on ``topic``."""
        from rosbags.highlevel import AnyReaderError

        self.preload([topic])
        try:
            for msgtype, t_ns, data in self._raw.get(topic, ()):
                yield t_ns, self.reader.deserialize(data, msgtype)
        except (AnyReaderError, KeyError) as exc:
            raise RecordingError(
                f"{self.path}: cannot decode messages on {topic} ({exc})"
            ) from None

    def _fast(self, topic: str, decoder):
        """(receive time ns, decoded) of every message on ``topic`` by a :mod:`wire` decoder, or
        None when it cannot decode one of them (rosbags then decodes the topic)."""
        self.preload([topic])
        ros1 = self.path.suffix == ".bag"
        out = []
        try:
            for msgtype, t_ns, data in self._raw.get(topic, ()):
                value = decoder(msgtype, data, ros1)
                if value is None:
                    return None
                out.append((t_ns, value))
        except (struct.error, UnicodeDecodeError, IndexError, ValueError):
            return None
        return out

    def _times(self, received: list[int], stamps: list[int | None]) -> np.ndarray:
        """Seconds from the bag's start: header stamps when they are on the bag's clock, else the
        times the messages were recorded."""
        rec = np.asarray(received, np.int64)
        if all(s for s in stamps):
            st = np.asarray(stamps, np.int64)
            if np.median(np.abs(st - rec)) / 1e9 <= STAMP_CLOCK_TOLERANCE_S:
                return (st - self.start_ns) / 1e9
        return (rec - self.start_ns) / 1e9

    @staticmethod
    def _stamp(msg) -> int | None:
        header = getattr(msg, "header", None)
        if header is None:
            return None
        return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)

    # --- poses --------------------------------------------------------------------------------

    def pose_source(self, source: str, what: str) -> PoseStream:
        tf = parse_tf_source(source)
        if tf is not None:
            return self.tf_chain(*tf, what)
        info = self._topic(source, what)
        kind = _short(info.msgtype)
        if kind not in POSE_TYPES:
            raise RecordingError(
                f"{self.path}: topic {source} ({what}) has type {info.msgtype}; a pose topic must be "
                f"one of {', '.join(POSE_TYPES)} (or give tf:PARENT:CHILD)"
            )
        fast = self._fast(source, wire.decode_pose)
        if fast is not None:
            if not fast:
                raise RecordingError(f"{self.path}: topic {source} ({what}) has no messages")
            received = [t for t, _ in fast]
            stamps, pos, quat = (list(x) for x in zip(*(v for _, v in fast), strict=True))
            return self._pose_stream(received, stamps, pos, quat, f"topic {source}")
        outer, pos_name, rot_name = POSE_TYPES[kind]
        received, stamps, pos, quat = [], [], [], []
        for t_ns, msg in self._messages(source):
            pose = msg
            for part in filter(None, outer.split(".")):
                pose = getattr(pose, part)
            p, r = getattr(pose, pos_name), getattr(pose, rot_name)
            received.append(t_ns)
            stamps.append(self._stamp(msg))
            pos.append((p.x, p.y, p.z))
            quat.append((r.w, r.x, r.y, r.z))
        if not received:
            raise RecordingError(f"{self.path}: topic {source} ({what}) has no messages")
        return self._pose_stream(received, stamps, pos, quat, f"topic {source}")

    def _pose_stream(self, received, stamps, pos, quat, label) -> PoseStream:
        q = np.asarray(quat, float)
        norm = np.linalg.norm(q, axis=1)
        if (norm < 1e-9).any() or not np.isfinite(q).all() or not np.isfinite(pos).all():
            i = int(np.argmax((norm < 1e-9) | ~np.isfinite(q).all(1) | ~np.isfinite(pos).all(1)))
            raise RecordingError(
                f"{self.path}: {label}, message {i}: pose {pos[i]} {quat[i]} is not finite with a "
                "non-zero quaternion"
            )
        return PoseStream.build(self._times(received, stamps), pos, q)

    def tf(self) -> dict[tuple[str, str], PoseStream]:
        """Every TF link (parent, child) → its stream; static links are constants."""
        if self._tf is not None:
            return self._tf
        dynamic: dict[tuple[str, str], list] = {}
        static: dict[tuple[str, str], tuple] = {}
        for topic in TF_TOPICS:
            if topic not in self.topics:
                continue
            for key, sample in self._tf_samples(topic):
                if topic == "/tf_static":
                    static[key] = sample  # the latest one holds
                else:
                    dynamic.setdefault(key, []).append(sample)
        links: dict[tuple[str, str], PoseStream] = {}
        for key, (_, _, p, q) in static.items():
            if key not in dynamic:
                links[key] = PoseStream.build([0.0], [p], [q])
        for key, samples in dynamic.items():
            rec, st, p, q = zip(*samples, strict=True)
            links[key] = self._pose_stream(
                list(rec), list(st), list(p), list(q), f"TF {key[0]} -> {key[1]}"
            )
        self._tf = links
        self._tf_links = [TfLink(a, b, s.static, len(s.t)) for (a, b), s in sorted(links.items())]
        return links

    def _tf_samples(self, topic: str):
        """((parent, child), (receive ns, stamp ns, position, quaternion)) of every transform."""
        fast = self._fast(topic, wire.decode_tf)
        if fast is not None:
            for t_ns, transforms in fast:
                for parent, child, stamp, p, q in transforms:
                    yield (parent.strip("/"), child.strip("/")), (t_ns, stamp, p, q)
            return
        for t_ns, msg in self._messages(topic):
            for tr in getattr(msg, "transforms", ()):
                p, r = tr.transform.translation, tr.transform.rotation
                yield (
                    (tr.header.frame_id.strip("/"), tr.child_frame_id.strip("/")),
                    (t_ns, self._stamp(tr), (p.x, p.y, p.z), (r.w, r.x, r.y, r.z)),
                )

    def tf_chain(self, parent: str, child: str, what: str) -> PoseStream:
        """The pose of ``child`` in ``parent`` through the TF tree, on the clock of the chain's
        most frequently stamped link."""
        links = self.tf()
        up = {c: (p, c) for (p, c) in links}  # child → its link to the parent
        frames = {f for key in links for f in key}
        for frame in (parent, child):
            if frame not in frames:
                raise RecordingError(
                    f"{self.path}: no TF frame {frame!r} ({what}, tf:{parent}:{child}); the bag's TF "
                    f"links are: {self.contents().frame_list()}"
                )

        def to_root(frame: str) -> list[str]:
            path = [frame]
            while path[-1] in up and up[path[-1]][0] not in path:
                path.append(up[path[-1]][0])
            return path

        up_parent, up_child = to_root(parent), to_root(child)
        common = next((f for f in up_child if f in up_parent), None)
        if common is None:
            raise RecordingError(
                f"{self.path}: TF frames {parent!r} and {child!r} ({what}) are not connected (roots "
                f"{up_parent[-1]!r} and {up_child[-1]!r}); the bag's TF links are: "
                f"{self.contents().frame_list()}"
            )
        down_child = [up[f] for f in up_child[: up_child.index(common)]][::-1]
        down_parent = [up[f] for f in up_parent[: up_parent.index(common)]][::-1]
        used = [links[k] for k in down_child + down_parent]
        if parent == child:
            return PoseStream.constant(Pose.identity())
        moving = [s for s in used if not s.static]
        clock = max(moving, key=lambda s: len(s.t)).t if moving else np.zeros(1)

        def chain(keys) -> tuple[np.ndarray, np.ndarray]:
            acc = (np.zeros((len(clock), 3)), np.tile([1.0, 0.0, 0.0, 0.0], (len(clock), 1)))
            for k in keys:
                acc = compose(acc, links[k].at(clock))
            return acc

        p, q = compose(invert(chain(down_parent)), chain(down_child))
        return PoseStream.build(clock, p, q)

    # --- numbers ------------------------------------------------------------------------------

    def number_source(self, source: str) -> tuple[np.ndarray, np.ndarray]:
        """``TOPIC[:FIELD]`` → times (N,) s and values (N,)."""
        topic, _, field = source.rpartition(":") if ":" in source else (source, "", "")
        if not topic:
            topic, field = source, ""
        info = self._topic(topic, "gripper")
        kind = _short(info.msgtype)
        received: list[int] = []
        stamps: list[int | None] = []
        values: list[float] = []
        fast = None
        if kind == "std_msgs/Float64" and field in ("", "data"):
            fast = self._fast(topic, wire.decode_float64)
            if fast is not None:
                received, values = [t for t, _ in fast], [v for _, v in fast]
                stamps = [None] * len(fast)
        elif kind == JOINT_STATE:
            fast = self._fast(topic, wire.decode_joint_state)
            if fast is not None and (
                not fast or (not field and fast[0][1][2]) or field in fast[0][1][1]
            ):
                for k, (t_ns, (stamp, names, positions)) in enumerate(fast):
                    i = names.index(field) if field in names else (-1 if field else 0)
                    if not 0 <= i < len(positions):
                        raise RecordingError(
                            f"{self.path}: {topic}, message {k}: no position of joint "
                            f"{field or '0'}; this message has joints {', '.join(names) or 'none'} "
                            f"and {len(positions)} positions"
                        )
                    received.append(t_ns)
                    stamps.append(stamp)
                    values.append(positions[i])
            else:
                fast = None
        getter = None
        for t_ns, msg in self._messages(topic) if fast is None else ():
            if getter is None:
                getter = self._number_getter(msg, kind, topic, field)
            received.append(t_ns)
            stamps.append(self._stamp(msg))
            values.append(getter(msg))
        if not received:
            raise RecordingError(f"{self.path}: topic {topic} (gripper) has no messages")
        v = np.asarray(values, float)
        if not np.isfinite(v).all():
            i = int(np.argmax(~np.isfinite(v)))
            raise RecordingError(
                f"{self.path}: {source}, message {i}: gripper value {v[i]} is not finite"
            )
        return self._times(received, stamps), v

    def _number_getter(self, msg, kind: str, topic: str, field: str):
        if kind == JOINT_STATE and (not field or field in list(msg.name)):
            if not field:
                if len(msg.position) == 0:
                    raise RecordingError(f"{self.path}: {topic}: the JointState has no positions")
                return lambda m: float(m.position[0])
            names = list(msg.name)
            i = names.index(field)
            return lambda m: float(
                m.position[list(m.name).index(field)] if list(m.name) != names else m.position[i]
            )
        if not field:
            if kind == "std_msgs/Float64" or kind == "std_msgs/Float32" or hasattr(msg, "data"):
                field = "data"
            else:
                raise RecordingError(
                    f"{self.path}: {topic} ({kind}): say which field is the gripper, as "
                    f"{topic}:FIELD; its numeric fields are: {', '.join(numeric_fields(msg))}"
                )
        steps = _parse_path(field)
        try:
            value = _follow(msg, steps)
        except (AttributeError, IndexError, TypeError):
            value = None
        if not isinstance(value, _NUMERIC):
            extra = f"; its joints are {', '.join(msg.name)}" if kind == JOINT_STATE else ""
            raise RecordingError(
                f"{self.path}: {topic} ({kind}) has no numeric field {field!r}; its numeric fields "
                f"are: {', '.join(numeric_fields(msg))}{extra}"
            )
        return lambda m: float(_follow(m, steps))

    def joint_angles(self, topic: str, joint_names: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
        """Times (N,) s and the arm's joint angles (N, 6) rad, in DH order, from a JointState topic."""
        info = self._topic(topic, "joint angles")
        if _short(info.msgtype) != JOINT_STATE:
            raise RecordingError(
                f"{self.path}: topic {topic} has type {info.msgtype}; joint angles must be a "
                "sensor_msgs/msg/JointState"
            )
        received: list[int] = []
        stamps: list[int | None] = []
        rows: list[np.ndarray] = []
        index: np.ndarray | None = None
        names: list[str] = []
        fast = self._fast(topic, wire.decode_joint_state)
        if fast is not None:
            decoded = ((t_ns, stamp, list(n), p) for t_ns, (stamp, n, p) in fast)
        else:
            decoded = (
                (t_ns, self._stamp(m), list(m.name), m.position)
                for t_ns, m in self._messages(topic)
            )
        for t_ns, stamp, msg_names, position in decoded:
            if msg_names != names:
                names = msg_names
                index = _match_joints(names, joint_names, self.path, topic)
            pos = np.asarray(position, float)
            if index is None:
                raise RecordingError(f"{self.path}: {topic}: a JointState message names no joints")
            if len(pos) <= index.max():
                raise RecordingError(
                    f"{self.path}: {topic}, message {len(rows)}: {len(pos)} positions for joints "
                    f"{', '.join(names) or '(unnamed)'}; the arm needs {len(joint_names)}"
                )
            received.append(t_ns)
            stamps.append(stamp)
            rows.append(pos[index])
        if not rows:
            raise RecordingError(f"{self.path}: topic {topic} (joint angles) has no messages")
        q = np.asarray(rows)
        if not np.isfinite(q).all():
            i = int(np.argmax(~np.isfinite(q).all(1)))
            raise RecordingError(
                f"{self.path}: {topic}, message {i}: joint angles {q[i]} are not finite"
            )
        return self._times(received, stamps), q


def _match_joints(names: list[str], wanted: Sequence[str], path, topic) -> np.ndarray:
    """Indices into ``names`` of the ``wanted`` joints (matched by suffix, with or without
    ``_joint``); with no names at all, the first six positions."""
    if not names:
        return np.arange(len(wanted))
    index = []
    for w in wanted:
        stem = w.removesuffix("_joint")
        hits = [i for i, n in enumerate(names) if n.removesuffix("_joint").endswith(stem)]
        if len(hits) != 1:
            raise RecordingError(
                f"{path}: {topic}: {'no' if not hits else 'more than one'} joint named like {w!r}; "
                f"the JointState has {', '.join(names)}; the arm's joints are "
                f"{', '.join(wanted)} (in DH order)"
            )
        index.append(hits[0])
    return np.asarray(index)


_STEP = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)$")


def _parse_path(field: str) -> list[str | int]:
    steps: list[str | int] = []
    for part in field.split("."):
        m = _STEP.match(part)
        if not m:
            raise RecordingError(
                f"field {field!r} is not a dotted path like data, position.x or position[1]"
            )
        steps.append(m.group(1))
        steps += [int(i) for i in re.findall(r"\[(\d+)\]", m.group(2))]
    return steps


def _follow(msg, steps):
    value = msg
    for s in steps:
        value = value[s] if isinstance(s, int) else getattr(value, s)
    if isinstance(value, np.ndarray) and value.ndim == 0:
        value = value.item()
    return value


def numeric_fields(msg, prefix: str = "") -> list[str]:
    """Dotted paths of the numeric fields of a decoded message (arrays as ``name[0..n-1]``)."""
    out: list[str] = []
    fields = getattr(msg, "__dataclass_fields__", None)
    if fields is None:
        return out
    for name in fields:
        if name.startswith("__"):
            continue
        value = getattr(msg, name)
        path = f"{prefix}{name}"
        if isinstance(value, _NUMERIC):
            out.append(path)
        elif isinstance(value, np.ndarray) and value.dtype.kind in "biuf":
            if value.size:
                out.append(f"{path}[0..{value.size - 1}]")
        elif isinstance(value, list | tuple) and value and isinstance(value[0], _NUMERIC):
            out.append(f"{path}[0..{len(value) - 1}]")
        else:
            out += numeric_fields(value, path + ".")
    return out
