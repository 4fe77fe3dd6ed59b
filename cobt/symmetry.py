"""Symmetric objects' frames: which of an object's equivalent frames a tree runs in (design §7).

A square bowl looks the same turned by 90° about its vertical axis, so each of its four frames
turned so is as much "the bowl's frame" as the one its tracker reports. The goals learned relative
to it (design §7, the relative object's frame ∘ T) then lie in four places around it, and their
motions run in four directions. Which one the tracker's frame gives is an accident of how the
bowl stands; when the arm would have to stretch for it (a pour on the far side of a bowl at the
far edge of the table, where the tipping wrist swings out beyond the arm's comfortable reach, the
TCP lags its command by centimetres and the hand pushes on the bowl: seed 56776, trial 56776003),
another of the equivalent frames keeps the same motions closer in.

The choice is made once, when a tree starts (:func:`choose_turns`): a frame that changed while the
tree runs would move every goal relative to the object at once. It keeps the tracked frame unless
its plan stretches the arm beyond COMFORT_REACH_M; then it takes the equivalent frame whose plan
stretches it least. The plan is each action relative to the object rolled out from the goal of the
action before it (the first from the current TCP pose), the others' goals as tracked; its stretch
is the largest distance of the tool flange from the shoulder joint along it.

Not yet considered: how far a turned frame turns the hand about the vertical. A goal turned 180°
turns the carried cup's hand by up to ~170°, and from some grasps wrist_3 reaches its limit
(seed 31337, trial 31337006, a `joint limit` the tracked frame does not have).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from .geometry import Pose, Symmetry
from .primitives import DMP_DT, PrimitiveRunner
from .skill import Skill

__all__ = ["COMFORT_REACH_M", "Symmetry", "choose_turns", "plan_stretch", "stretch"]

# m from the shoulder joint to the flange (the UR5e's upper arm and forearm are 0.425 + 0.392 m
# long). At seed 56776 the plans of the two pours that flung the cup (trials 56776003 and
# 56776011, elbow nearly straight) stretched the arm to 0.768 and 0.772 m in the tracked frame;
# those of the 18 that succeeded to at most 0.751 m, and 10 of them to 0.65 m or less.
COMFORT_REACH_M = 0.74


def stretch(poses: Sequence[Pose]) -> float:
    """m, the largest distance of the tool flange from the UR5e's shoulder joint at TCP
    ``poses``."""
    # The arm's kinematics load with the simulator's model (its DH table); only a scene with a
    # symmetric object gets here.
    from .kinematics import tcp_transform
    from .sim.model import UR5E_D

    shoulder = np.array([0.0, 0.0, UR5E_D[0]])  # m, on the base's axis
    back = tcp_transform().inverse()
    return max(float(np.linalg.norm(p.compose(back).position - shoulder)) for p in poses)


def plan_stretch(
    skills: Sequence[Skill], start: Pose, pose_of: Callable[[str], Pose], name: str
) -> float:
    """m, :func:`stretch` over the rolled-out actions relative to object ``name`` of ``skills``
    in order, each from the goal of the action before it (the first from ``start``), with the
    objects' frames ``pose_of(object)``; 0 when no action is relative to ``name``."""
    worst, here = 0.0, start
    for skill in skills:
        for action in skill.actions:
            p = action.primitive
            goal = pose_of(p.relative_object).upright().compose(p.goal_offset)
            if p.relative_object == name:
                runner = PrimitiveRunner(p, here, goal)
                path = [runner.step() for _ in range(int(np.ceil(p.duration / DMP_DT)) + 1)]
                worst = max(worst, stretch([*path[::5], goal]))
            here = goal
    return worst


def choose_turns(
    skills: Sequence[Skill],
    start: Pose,
    tracked: Callable[[str], Pose],
    symmetries: dict[str, Symmetry],
) -> dict[str, int]:
    """For each symmetric object (``symmetries``; ``tracked(object)`` the tracked frame of any
    object), the turn k of the equivalent frame a tree starting at TCP ``start`` runs in: 0 (the
    tracked frame) unless its plan stretches the arm beyond COMFORT_REACH_M, else the turn whose
    plan stretches it least (the lowest k of equals). Objects are chosen for in turn, each with
    the choices before it."""
    turns: dict[str, int] = {}

    def seen(obj: str, turned: str, k: int) -> Pose:
        """Object ``obj``'s frame with ``turned`` at turn k and the others as chosen so far."""
        j = k if obj == turned else turns.get(obj, 0)
        return symmetries[obj].turned(tracked(obj), j) if j else tracked(obj)

    for name, sym in symmetries.items():
        reach = [
            plan_stretch(skills, start, lambda o, n=name, k=k: seen(o, n, k), name)
            for k in range(sym.order)
        ]
        turns[name] = 0 if reach[0] <= COMFORT_REACH_M else int(np.argmin(reach))
    return turns
