"""The insert task (design §10): a 35 mm cube, the peg, goes into the 40 mm square hole of a heavy
slotted block, the slot.

Objects. ``peg``: a 35 mm cube of 45 g with the pick-and-place cube's friction and contacts as
stiff as the gripper pads' (PEG_SOLREF); its frame is its centre, where the hand grasps it.
``slot``: a 2 kg block, 90 × 90 mm, resting on the table, with a 40 × 40 mm hole SLOT_DEPTH deep;
its frame is the centre of the hole's floor, z up. A groove GROOVE_HALF_WIDTH × 2 wide runs across
the block along its y axis, as deep as the hole: a parallel gripper's fingers flank the peg, and
with 2.5 mm of clearance on each side of the peg no finger fits into the hole, so the fingers go
down the groove while the peg goes down the hole (a finger relief, as on real insertion fixtures).
The groove is narrower than the peg, so the peg is held by the hole's four walls alone.

Success, from the physics state only: the peg's centre lies inside the hole's outline (|x|, |y| ≤
20 mm in the slot's frame) and at least RIM_MARGIN below the rim; the slot stands upright (tilted
by less than 10°); the peg rests (below tasks.REST_SPEED and tasks.REST_ANGULAR_SPEED); the gripper
is open (closedness below tasks.OPEN_BELOW) and the TCP more than tasks.TCP_CLEARANCE from the peg's
centre.

Layout: peg at +y, slot at −y, about 40 cm apart, so the demonstration carries towards −y as in
pick-and-place. Reactive trials move the peg while the hand reaches for it, the slot while the peg
is carried to it, and the inserted peg back onto the table while the hand retreats (the tree then
inserts it again).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .. import model as mdl
from .. import tasks

if TYPE_CHECKING:
    from ..robot import SimRobot

PEG_HALF = 0.0175  # m, half the peg's edge
PEG_MASS = 0.045  # kg
HOLE_HALF = 0.02  # m, half the hole's side
SLOT_DEPTH = 0.03  # m, hole floor to rim
SLOT_HALF = 0.045  # m, half the block's side
SLOT_BASE = 0.01  # m, the block's floor under the hole
# m, half the finger groove's width (along the slot's x): closed fingertip pads are 22 mm wide, and
# the peg (35 mm) cannot enter a 30 mm groove.
GROOVE_HALF_WIDTH = 0.015
SLOT_MASS = 2.0  # kg: heavy, so that the peg or a brushing finger does not push it
# A contact takes the mean of its two geoms' solref: with the default 0.02 s on the peg, its
# contacts with the stiff pads (model.PAD_SOLREF) were soft enough that the held peg crept 4.4 mm
# along the pads on a 50 cm carry at 0.6 m/s; with the pads' own stiffness it creeps 1.2 mm.
PEG_SOLREF = mdl.PAD_SOLREF
RIM_MARGIN = 0.005  # m: the peg's centre at least this far below the rim counts as inserted


def _peg_xml(name: str) -> str:
    h = PEG_HALF
    return f"""
    <body name="{name}" pos="0.45 0.2 {mdl.TABLE_TOP_Z + h:.6g}">
      <freejoint name="{name}"/>
      <geom name="{name}" type="box" size="{h} {h} {h}" mass="{PEG_MASS}"
            material="red" friction="0.8 0.01 0.0001" solref="{mdl._f(PEG_SOLREF)}" {mdl._WORLD}/>
    </body>"""


def _slot_boxes() -> list[tuple[str, tuple[float, float, float], tuple[float, float, float]]]:
    """(name, half sizes, centre) of the block's boxes, in the slot frame: the floor, two full walls
    at ±x, and at ±y two pillars each, either side of the groove."""
    b, h, g, d, t = SLOT_HALF, HOLE_HALF, GROOVE_HALF_WIDTH, SLOT_DEPTH, SLOT_BASE
    boxes = [("floor", (b, b, t / 2), (0.0, 0.0, -t / 2))]
    for sx in (1, -1):
        boxes.append(
            (
                f"wall_{'p' if sx > 0 else 'n'}x",
                ((b - h) / 2, b, d / 2),
                (sx * (b + h) / 2, 0.0, d / 2),
            )
        )
    for sy in (1, -1):
        for sx in (1, -1):
            boxes.append(
                (
                    f"pillar_{'p' if sx > 0 else 'n'}x_{'p' if sy > 0 else 'n'}y",
                    ((h - g) / 2, (b - h) / 2, d / 2),
                    (sx * (h + g) / 2, sy * (b + h) / 2, d / 2),
                )
            )
    return boxes


def _slot_xml(name: str) -> str:
    boxes = _slot_boxes()
    volumes = np.array([np.prod(size) for _, size, _ in boxes])
    masses = SLOT_MASS * volumes / volumes.sum()
    geoms = "".join(
        f"""
      <geom name="{name}_{part}" type="box" size="{mdl._f(size)}" pos="{mdl._f(pos)}"
            mass="{mass:.6g}" material="wood" friction="1.0 0.01 0.0001" {mdl._WORLD}/>"""
        for (part, size, pos), mass in zip(boxes, masses, strict=True)
    )
    return f"""
    <body name="{name}" pos="0.45 -0.2 {mdl.TABLE_TOP_Z + SLOT_BASE:.6g}">
      <freejoint name="{name}"/>{geoms}
    </body>"""


mdl.register_kind("peg", _peg_xml, PEG_HALF)
mdl.register_kind("slot", _slot_xml, SLOT_BASE)


def _insert_success(robot: SimRobot) -> tuple[bool, str]:
    peg, slot = robot.object_pose("peg"), robot.object_pose("slot")
    in_slot = peg.relative_to(slot).position
    below_rim = SLOT_DEPTH - in_slot[2]
    problems = []
    # Shaped like pick_place's in-tray check, but against the hole and its rim.
    if abs(in_slot[0]) > HOLE_HALF or abs(in_slot[1]) > HOLE_HALF:
        problems.append(
            f"peg centre ({in_slot[0]:+.3f}, {in_slot[1]:+.3f}) m in the slot frame is outside "
            f"the hole ±{HOLE_HALF:.3f} m"
        )
    elif below_rim < RIM_MARGIN:
        problems.append(
            f"peg centre is {below_rim * 1000:+.1f} mm below the rim, not inserted "
            f"(at least {RIM_MARGIN * 1000:.0f} mm)"
        )
    return tasks.put_in_verdict(
        robot,
        "peg",
        "slot",
        problems,
        f"peg inserted, its centre {below_rim * 1000:.1f} mm below the rim at "
        f"({in_slot[0] * 1000:+.1f}, {in_slot[1] * 1000:+.1f}) mm from the hole's axis",
    )


tasks.register_task(
    tasks.carry_task(
        "insert",
        ("peg", "peg"),
        ("slot", "slot"),
        "insert the 35 mm cube (peg) into the 40 mm square hole of the slotted block",
        target_y=0.2,
        # A cell's peg no larger than 38 mm: 1 mm of play each side in the 40 mm hole.
        max_size=(("peg", (HOLE_HALF - 0.001) / PEG_HALF),),
        reactive_moves=(
            ("reach", "target", 0.4),
            ("transport", "goal", 0.3),
            ("retreat", "target", 0.5),
        ),
    ),
    _insert_success,
)
