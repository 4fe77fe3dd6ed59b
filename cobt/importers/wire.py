"""Fast decoding of the few message types a demonstration bag is mostly made of, straight from
their serialized bytes: ROS 2 CDR (little endian) and ROS 1.

rosbags' generic deserializer builds a Python object per message (tens of µs each); a 20 s,
500 Hz recording has tens of thousands of messages, so the importer decodes these types itself:
``geometry_msgs`` PoseStamped and TransformStamped, ``tf2_msgs/TFMessage``,
``sensor_msgs/JointState`` and ``std_msgs/Float64``. Anything else, or bytes these decoders do not
expect (a big-endian CDR stream), returns None and the importer falls back to rosbags.

Poses come out as (stamp ns, (x, y, z), (w, x, y, z)); TF as a list of (parent, child, stamp ns,
position, quaternion); JointState as (stamp ns, names, positions).
"""

from __future__ import annotations

import struct

_U32 = struct.Struct("<I")
_CDR_HEAD = struct.Struct(
    "<iII"
)  # stamp sec, nanosec; frame id length (after the 4-byte encapsulation)
_ROS1_HEAD = struct.Struct("<IIII")  # seq, secs, nsecs, frame id length
_POSE = struct.Struct("<7d")
_F64 = struct.Struct("<d")

POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
TRANSFORM_STAMPED = "geometry_msgs/msg/TransformStamped"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
JOINT_STATE = "sensor_msgs/msg/JointState"
FLOAT64 = "std_msgs/msg/Float64"


# CDR aligns every primitive to its size, counted from the payload after the 4-byte encapsulation
# header: an offset ``o`` into the whole buffer is aligned to n when (o − 4) % n == 0.
def _align(o: int, n: int) -> int:
    return o + (-(o - 4) % n)


def _cdr_header(data, o: int) -> tuple[int, str, int]:
    """(stamp ns, frame id, offset after it) of a CDR std_msgs/Header at ``o`` (4-aligned)."""
    sec, nsec, n = _CDR_HEAD.unpack_from(data, o)
    o += 12
    return sec * 1_000_000_000 + nsec, bytes(data[o : o + n - 1]).decode(), o + n


def _ros1_header(data, o: int) -> tuple[int, str, int]:
    _, sec, nsec, n = _ROS1_HEAD.unpack_from(data, o)
    o += 16
    return sec * 1_000_000_000 + nsec, bytes(data[o : o + n]).decode(), o + n


def _string(data, o: int, ros1: bool) -> tuple[str, int]:
    if not ros1:
        o = _align(o, 4)
    (n,) = _U32.unpack_from(data, o)
    o += 4
    return bytes(data[o : o + (n if ros1 else n - 1)]).decode(), o + n


def _pose7(data, o: int, ros1: bool) -> tuple[tuple, tuple]:
    x, y, z, qx, qy, qz, qw = _POSE.unpack_from(data, o if ros1 else _align(o, 8))
    return (x, y, z), (qw, qx, qy, qz)


def _little_endian(data: bytes, ros1: bool) -> bool:
    return ros1 or (len(data) >= 4 and data[1] == 1)


def decode_pose(msgtype: str, data: bytes, ros1: bool):
    """(stamp ns, position, quaternion wxyz) of a PoseStamped or TransformStamped, else None."""
    if msgtype not in (POSE_STAMPED, TRANSFORM_STAMPED) or not _little_endian(data, ros1):
        return None
    stamp, _, o = _ros1_header(data, 0) if ros1 else _cdr_header(data, 4)
    if msgtype == TRANSFORM_STAMPED:
        _, o = _string(data, o, ros1)
    p, q = _pose7(data, o, ros1)
    return stamp, p, q


def decode_tf(msgtype: str, data: bytes, ros1: bool):
    """[(parent, child, stamp ns, position, quaternion wxyz), ...] of a TFMessage, else None."""
    if msgtype != TF_MESSAGE or not _little_endian(data, ros1):
        return None
    o = 0 if ros1 else 4
    (count,) = _U32.unpack_from(data, o)
    o += 4
    out = []
    for _ in range(count):
        if ros1:
            stamp, parent, o = _ros1_header(data, o)
        else:
            stamp, parent, o = _cdr_header(data, _align(o, 4))
        child, o = _string(data, o, ros1)
        if not ros1:
            o = _align(o, 8)
        p, q = _pose7(data, o, ros1)
        o += 56
        out.append((parent, child, stamp, p, q))
    return out


_last_names: list = [b"", ()]  # the names section of the last JointState decoded, and its names


def decode_joint_state(msgtype: str, data: bytes, ros1: bool):
    """(stamp ns, names, positions) of a JointState, else None."""
    if msgtype != JOINT_STATE or not _little_endian(data, ros1):
        return None
    stamp, _, o = _ros1_header(data, 0) if ros1 else _cdr_header(data, 4)
    if not ros1:
        o = _align(o, 4)
    section, names = _last_names
    if section and bytes(data[o : o + len(section)]) == section:
        o += len(section)  # the same joints as the last message: skip decoding their names
    else:
        first = o
        (count,) = _U32.unpack_from(data, o)
        o += 4
        decoded = []
        for _ in range(count):
            name, o = _string(data, o, ros1)
            decoded.append(name)
        names = tuple(decoded)
        _last_names[:] = [bytes(data[first:o]), names]
    if not ros1:
        o = _align(o, 4)
    (n,) = _U32.unpack_from(data, o)
    o += 4
    if not ros1 and n:
        o = _align(o, 8)
    return stamp, names, struct.unpack_from(f"<{n}d", data, o)


def decode_float64(msgtype: str, data: bytes, ros1: bool):
    """The value of a Float64, else None."""
    if msgtype != FLOAT64 or not _little_endian(data, ros1):
        return None
    return _F64.unpack_from(data, 0 if ros1 else 4)[0]
