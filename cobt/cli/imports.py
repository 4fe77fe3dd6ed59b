"""``cobt import``: recordings other than CSV (ROS bags, the CoBT authors' pickles) written as
demonstration CSV; and the same options for ``cobt learn BAG``.

::

    cobt import bag run1.mcap -o demo.csv --ee tf:base:tool0 --gripper /joint_states:finger_joint \\
        --object cube=/optitrack/cube --object tray=/optitrack/tray --calibrate held
    cobt import cobt-memory demo.pkl -o demo.csv --calibrate held
    cobt learn run1.mcap --name cube_to_tray --ee tf:base:tool0 --gripper /gripper --object ...
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from ..errors import CobtError
from .common import subcommand, subcommands

PICKLE_SUFFIXES = (".pkl", ".pickle")


def is_recording(path: str) -> bool:
    """True for a path ``cobt learn`` imports first: a bag or a CoBT pickle."""
    if Path(path).suffix == ".csv" and not Path(path).is_dir():
        return False  # the bag reader (and the simulator's model with it) loads only for bags
    from ..importers.bag import is_bag

    return is_bag(path) or Path(path).suffix in PICKLE_SUFFIXES


def _object_arg(text: str) -> tuple[str, str]:
    name, sep, source = text.partition("=")
    if not sep or not name or not source:
        raise argparse.ArgumentTypeError(f"{text!r} is not NAME=TOPIC or NAME=tf:PARENT:CHILD")
    return name, source


def add_bag_options(sp, required: bool = True) -> None:
    """The options naming what to read from a bag (and how to calibrate the objects)."""
    g = sp.add_argument_group("bag sources" if required else "bag sources (when DEMO is a bag)")
    g.add_argument(
        "--ee",
        metavar="SOURCE",
        help="end-effector (TCP) pose in the base frame: tf:PARENT:CHILD (a TF chain through "
        "/tf and /tf_static) or a PoseStamped/TransformStamped topic",
    )
    g.add_argument(
        "--joints",
        metavar="TOPIC",
        help="instead of --ee: a sensor_msgs/JointState topic of the UR5e's joint angles "
        "(forward kinematics)",
    )
    g.add_argument(
        "--tcp-offset",
        type=float,
        default=None,
        metavar="M",
        help="with --joints: flange to TCP along the flange z axis, metres (default: the "
        "simulated gripper's 0.14)",
    )
    g.add_argument(
        "--gripper",
        metavar="TOPIC[:FIELD]",
        help="gripper signal: a JointState (position[0], or FIELD names a joint), a Float64, or "
        "FIELD a dotted path to a numeric field",
    )
    g.add_argument(
        "--object",
        dest="objects",
        action="append",
        type=_object_arg,
        default=[],
        metavar="NAME=SOURCE",
        help="a tracked object: a pose topic or tf:PARENT:CHILD (repeat)",
    )
    g.add_argument(
        "--gripper-interpolation",
        choices=("linear", "nearest"),
        default="linear",
        help="how the gripper signal is read between its samples (default linear)",
    )
    g.add_argument("--start", type=float, metavar="S", help="crop: seconds from the bag's start")
    g.add_argument("--end", type=float, metavar="S", help="crop: seconds from the bag's start")
    add_calibration_options(sp)


def add_calibration_options(sp) -> None:
    g = sp.add_mutually_exclusive_group()
    g.add_argument(
        "--tracker-to-base",
        metavar="POSE|FILE",
        help="the objects' (tracker) frame in the robot base frame: x,y,z,qw,qx,qy,qz or a "
        "JSON/YAML file",
    )
    g.add_argument(
        "--calibrate",
        choices=("held",),
        help="held: estimate the tracker-to-base transform from the carried object, which "
        "moves rigidly with the end effector while held (refused beyond 10 mm RMS)",
    )


def import_recording(args, path: str):
    """Read ``path`` (a bag or a CoBT pickle) as ``args`` say: (Demonstration, Calibration | None)."""
    from .. import calibration
    from ..importers.bag import read_bag
    from ..importers.cobt_memory import read_cobt_memory

    given = (
        calibration.parse_pose(args.tracker_to_base)
        if getattr(args, "tracker_to_base", None)
        else None
    )
    if Path(path).suffix in PICKLE_SUFFIXES:
        demo = read_cobt_memory(path, tracker_to_base=given)
    else:
        kwargs = {}
        if getattr(args, "tcp_offset", None) is not None:
            kwargs["tcp_offset"] = args.tcp_offset
        demo = read_bag(
            path,
            ee=args.ee,
            joints=args.joints,
            gripper=args.gripper,
            objects=_objects(args.objects),
            start=args.start,
            end=args.end,
            tracker_to_base=given,
            gripper_interpolation=getattr(args, "gripper_interpolation", "linear"),
            **kwargs,
        )
    if given is not None:
        return demo, calibration.given(given)
    if getattr(args, "calibrate", None) == "held":
        cal = calibration.calibrate_held(demo)
        return calibration.apply(demo, cal.tracker_to_base), cal
    return demo, None


def _objects(pairs) -> dict[str, str]:
    out: dict[str, str] = {}
    for name, source in pairs:
        if name in out:
            raise CobtError(
                f"object {name!r} is given twice (--object {name}={out[name]} and {name}={source})"
            )
        out[name] = source
    return out


def digest(path: str | Path) -> str:
    """SHA-256 of a file, or of a bag directory's files (names and contents, in name order)."""
    import hashlib  # not at the top: every ``cobt`` command registers this module's options

    p = Path(path)
    h = hashlib.sha256()
    files = sorted(x for x in p.rglob("*") if x.is_file()) if p.is_dir() else [p]
    for f in files:
        if p.is_dir():
            h.update(str(f.relative_to(p)).encode())
        with open(f, "rb") as fh:
            while block := fh.read(1 << 20):
                h.update(block)
    return h.hexdigest()


def summary(demo, cal, seconds: float) -> str:
    """What was read, for the terminal."""
    import numpy as np  # not at the top: ``cobt --help`` registers this module's options

    dt = np.diff(demo.t)
    rate = 1.0 / float(np.median(dt)) if len(dt) and np.median(dt) > 0 else float("nan")
    lines = [
        f"read {demo.source}: {demo.n_samples} samples, {demo.duration:.2f} s at {rate:.0f} Hz "
        f"(t {demo.t[0]:.3f}–{demo.t[-1]:.3f} s), objects "
        + ", ".join(f"{o.name} (travel {o.travel * 100:.1f} cm)" for o in demo.objects)
        + f"  ({seconds:.2f} s)"
    ]
    if cal is not None:
        x = cal.tracker_to_base
        pose = ",".join(f"{v:.5f}" for v in x.as_array())
        if cal.method == "held":
            lines.append(
                f"calibration held on {cal.target}: residual {cal.residual_mm:.2f} mm RMS, "
                f"max {cal.max_residual_mm:.2f} mm over {cal.n_samples}/{cal.n_held} held samples; "
                f"tracker to base {pose}"
            )
        else:
            lines.append(f"tracker to base (given) {pose}")
    return "\n".join(lines)


def command_import(args) -> int:
    t0 = time.perf_counter()
    demo, cal = import_recording(args, args.recording)
    out = Path(args.output)
    if out.parent and not out.parent.exists():
        out.parent.mkdir(parents=True)
    demo.write_csv(out)
    print(summary(demo, cal, time.perf_counter() - t0))
    print(f"-> {out}")
    return 0


def learn_recording(args, kb):
    """``cobt learn`` on a bag or pickle: import, learn, store; returns the stored skill."""
    from .. import pipeline

    timer = pipeline.Timer()
    t0 = time.perf_counter()
    with timer.stage("import"):
        demo, cal = import_recording(args, args.demo)
        sha = digest(args.demo)
    if not getattr(args, "json", False):  # --json prints one JSON object and nothing else
        print(summary(demo, cal, timer.timing["import"]))
    return pipeline.learn_and_store(
        demo,
        args.name,
        kb,
        sha,
        t0,
        timer,
        target=args.target,
        goal=args.goal,
        threshold=args.threshold,
        repair=getattr(args, "repair", False),
    )


def register(sub, add, kb_arg) -> None:
    """Add ``cobt import bag|cobt-memory`` and the bag options of ``cobt learn``."""
    sp = add("import", None, "convert a ROS bag or a CoBT pickle into a demonstration CSV")
    kinds = subcommands(sp, "import_kind", "KIND")
    bag = subcommand(
        kinds,
        "bag",
        command_import,
        "a ROS 1 bag or a ROS 2 bag (sqlite3 or MCAP)",
        "Read the end effector (TF chain, pose topic, or joint angles through UR5e forward "
        "kinematics), the gripper and the tracked objects from a bag, resample them onto the end "
        "effector's clock and write the demonstration CSV. A missing topic or frame is reported with "
        "the bag's topics (and types) and TF links.",
    )
    bag.add_argument(
        "recording", metavar="BAG", help="a .bag, .db3 or .mcap file, or a ROS 2 bag directory"
    )
    bag.add_argument("-o", "--output", required=True, metavar="CSV", help="where to write the CSV")
    add_bag_options(bag)
    mem = subcommand(
        kinds,
        "cobt-memory",
        command_import,
        "a pickled CoBT demonstration (Dataset, Target/Goal_Object_dataset)",
        "Read a CoBT demonstration pickle with a restricted unpickler (numpy arrays and "
        "plain containers only) and write the demonstration CSV; objects are named target and goal.",
    )
    mem.add_argument("recording", metavar="FILE.pkl")
    mem.add_argument("-o", "--output", required=True, metavar="CSV", help="where to write the CSV")
    add_calibration_options(mem)
    learn = sub.choices.get("learn")
    if learn is not None:
        add_bag_options(learn, required=False)
