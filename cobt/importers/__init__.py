"""Recording sources other than the CSV interchange format (design §2): each module reads one kind
of file into a validated :class:`cobt.demonstration.Demonstration`.

- :mod:`cobt.importers.bag` — ROS 1 bags and ROS 2 bags (sqlite3, MCAP): TF, pose topics,
  JointState (gripper, or joint angles through UR5e forward kinematics);
- :mod:`cobt.importers.cobt_memory` — the CoBT authors' pickled demonstrations, read with a
  restricted unpickler.

Object poses recorded in a tracker's frame are mapped into the robot base frame by
:mod:`cobt.calibration`.
"""

from ..errors import DemonstrationError


class RecordingError(DemonstrationError):
    """A recording file cannot be imported: names the file, the missing or malformed topic, frame,
    field or key, and lists what the file has."""
