"""Bags written with the rosbags writer from a simulated recording, for the importer tests.

The end effector goes in as TF (base → flange dynamic on /tf, flange → tool0 static on /tf_static),
as a PoseStamped topic, or as joint angles only; the gripper as a JointState or a Float64; the
objects as PoseStamped topics and TF links in a tracker frame (``TRACKER``, not connected to base),
their rigid bodies Y up (``RIGID_BODY``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cobt.geometry import Pose, quat_multiply
from cobt.importers.bag import UR_JOINT_NAMES
from cobt.importers.streams import compose, invert
from cobt.sim.model import TCP_OFFSET

BAG_START_NS = 1_700_000_000_000_000_000
# The tracker's frame in the base frame: Y up (90° about base x), offset from the base.
TRACKER = Pose.of([0.8, -0.35, -0.12], [np.cos(np.pi / 4), np.sin(np.pi / 4), 0.0, 0.0])
FLANGE_TOOL0 = Pose.of([0.0, 0.0, TCP_OFFSET])


# Each object's rigid body as a Y-up tracker defines it: its axes those of the tracker when the
# object stood square on the table (body y up, 90° about the object's x from the simulator's).
RIGID_BODY = np.array([np.cos(np.pi / 4), np.sin(np.pi / 4), 0.0, 0.0])


def in_tracker(poses: np.ndarray, tracker: Pose = TRACKER, body=RIGID_BODY) -> np.ndarray:
    """Base-frame object poses (N, 7) as the tracker reports them: in the tracker frame, each
    object's frame turned by the rigid body's convention ``body`` (wxyz)."""
    n = len(poses)
    inv = invert((tracker.position[None], tracker.quaternion[None]))
    turned = quat_multiply(poses[:, 3:], body)
    p, q = compose((np.repeat(inv[0], n, 0), np.repeat(inv[1], n, 0)), (poses[:, :3], turned))
    return np.hstack([p, q])


def write_bag(path: Path, rec, kind: str, every: int = 1) -> Path:
    """Write ``rec`` (a cobt.sim.recorder.Recording) as a bag (``kind`` ros1 | sqlite3 | mcap) of its
    every ``every``-th sample: the end effector on /tf (+ /tf_static) and /tcp_pose, the joint
    angles and the gripper on /joint_states, the gripper on /gripper, the objects in the tracker
    frame on /tracker/NAME, and the first object (1 in 5 samples) as TF tracker -> marker."""
    from rosbags.typesys import Stores, get_typestore

    ros1 = kind == "ros1"
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    if "tf2_msgs/msg/TFMessage" not in ts.types:  # the noetic store lacks tf2_msgs
        from rosbags.typesys import get_types_from_msg

        ts.register(
            get_types_from_msg(
                "geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"
            )
        )
    T = ts.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    Vec, Quat, Point = (
        T["geometry_msgs/msg/Vector3"],
        T["geometry_msgs/msg/Quaternion"],
        T["geometry_msgs/msg/Point"],
    )
    Tr, TrS = T["geometry_msgs/msg/Transform"], T["geometry_msgs/msg/TransformStamped"]
    PoseM, PoseS = T["geometry_msgs/msg/Pose"], T["geometry_msgs/msg/PoseStamped"]
    TF, JS, F64 = (
        T["tf2_msgs/msg/TFMessage"],
        T["sensor_msgs/msg/JointState"],
        T["std_msgs/msg/Float64"],
    )

    def header(ns: int, frame: str):
        stamp = Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
        return (
            Header(seq=0, stamp=stamp, frame_id=frame)
            if ros1
            else Header(stamp=stamp, frame_id=frame)
        )

    def transform(ns, parent, child, a):
        return TrS(
            header=header(ns, parent),
            child_frame_id=child,
            transform=Tr(
                translation=Vec(x=a[0], y=a[1], z=a[2]),
                rotation=Quat(x=a[4], y=a[5], z=a[6], w=a[3]),
            ),
        )

    def pose(ns, frame, a):
        return PoseS(
            header=header(ns, frame),
            pose=PoseM(
                position=Point(x=a[0], y=a[1], z=a[2]),
                orientation=Quat(x=a[4], y=a[5], z=a[6], w=a[3]),
            ),
        )

    idx = np.arange(0, len(rec.t), every)
    n = len(idx)
    ee_pose = rec.ee[idx]
    tool0_inv = invert((FLANGE_TOOL0.position[None], FLANGE_TOOL0.quaternion[None]))
    fl = compose(
        (ee_pose[:, :3], ee_pose[:, 3:]),
        (np.repeat(tool0_inv[0], n, 0), np.repeat(tool0_inv[1], n, 0)),
    )
    flange = np.hstack(fl)
    objects = {name: in_tracker(arr[idx]) for name, arr in rec.objects.items()}
    stamps = BAG_START_NS + 5_000_000 + np.round(rec.t[idx] * 1e9).astype(np.int64)

    if ros1:
        from rosbags.rosbag1 import Writer

        writer = Writer(path)
        ser = ts.serialize_ros1
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
        writer = Writer(path, version=9, storage_plugin=plugin)
        ser = ts.serialize_cdr
    with writer:
        conns = {}

        def conn(topic, msgtype):
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=ts)
            return conns[topic]

        def put(topic, msg, ns):
            writer.write(conn(topic, msg.__msgtype__), int(ns), ser(msg, msg.__msgtype__))

        # A marker message at the bag's start, so that the bag clock starts at BAG_START_NS.
        put("/start", F64(data=0.0), BAG_START_NS)
        static = FLANGE_TOOL0.as_array()
        put(
            "/tf_static",
            TF(transforms=[transform(BAG_START_NS, "flange", "tool0", static)]),
            BAG_START_NS,
        )
        names = list(UR_JOINT_NAMES) + ["finger_joint"]
        order = np.argsort(names)
        for k in range(n):
            ns = int(stamps[k])
            recv = ns + 300_000  # 0.3 ms transport delay
            put("/tf", TF(transforms=[transform(ns, "base", "flange", flange[k])]), recv)
            put("/tcp_pose", pose(ns, "base", ee_pose[k]), recv)
            joints = rec.joints[idx[k]]
            g = float(rec.gripper[idx[k]])
            # Alphabetical, as the UR driver publishes them.
            put(
                "/joint_states",
                JS(
                    header=header(ns, ""),
                    name=[names[i] for i in order],
                    position=np.append(joints, g)[order],
                    velocity=np.zeros(0),
                    effort=np.zeros(0),
                ),
                recv,
            )
            put("/gripper", F64(data=g), recv)
            for name, arr in objects.items():
                put(f"/tracker/{name}", pose(ns, "tracker", arr[k]), recv + 100_000)
            if k % 5 == 0:
                tr = objects[next(iter(objects))][k]
                put("/tf", TF(transforms=[transform(ns, "tracker", "marker", tr)]), recv)
    return path
