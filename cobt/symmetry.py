"""Symmetric objects: a square bowl can be poured into from any of its four sides.

An object the cell declares symmetric (:class:`cobt.robot.Symmetry`, order n) has n equivalent
frames: its tracked frame turned about the symmetry axis by multiples of 2π/n. A motion learned
relative to it runs the same in each of them; the arm does not. The pour is demonstrated with the
hand tipping the cup towards one side of the bowl, and where the bowl lies decides whether the arm
can follow it there:

- at the reach's far edge (seed 78651, trial 78651504, the bowl 73 cm from the base's axis) the
  flange had to swing 10 cm further out, the elbow was already straight, the TCP fell 10 cm behind
  its command and the cup was tipped outside the bowl;
- next to the robot's base (seed 19839, trial 19839504, the bowl 36 cm from its axis) the folded
  arm ran wrist 1 to its limit, and the cup knocked the bowl.

So, where the robot can check a planned TCP path (``path_error``, see :mod:`cobt.robot`), the
tree sees such an object in the equivalent frame whose plan the arm can follow: the frame it saw
it in before (at first, the tracked one) while the arm strays no more than GOAL_TOLERANCE_M from
that plan's path, else the tracked one if it does not, else the one it strays least from. Straying,
not lagging: a quick turn of the hand at a carry's start leaves the arm behind on the path, and
measured as lag it ruled out the frames that work at a far corner (seed 40022, trial 40022001). The plan is
what the tree will run relative to the object: each run of consecutive actions relative to it,
rolled out from the goal of the action before (the end effector for the first action) with the
same :class:`~cobt.primitives.PrimitiveRunner` the tree uses. The choice holds until the object
has moved NEAR_THRESHOLD_M from where it was chosen, so tracking noise never turns it, and every
condition and goal of a tick sees the same frame.

A check costs about 0.1 s of CPU per plan (a pour and its set-down: some 1,200 poses), one when the
frame seen before still does, up to five when none does. It runs inside a tick, while the arm holds
its last command: at the start, and when someone has moved the object.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from .geometry import Pose, quat_from_yaw, quat_multiply, quat_to_matrix
from .grounding import NEAR_THRESHOLD_M
from .primitives import DMP_DT, PrimitiveRunner
from .robot import Robot, Symmetry
from .skill import Skill
from .tree import GOAL_TOLERANCE_M


class SymmetricFrames:
    """The frames a tree sees the symmetric objects of ``robot`` in, for ``skills`` (see the
    module). ``log`` lists each turn chosen, with how far the arm strays from each plan."""

    def __init__(self, robot: Robot, skills: Sequence[Skill]):
        self.robot, self.skills = robot, list(skills)
        declared = getattr(robot, "object_symmetry", None)
        self.check: Callable[[Sequence[Pose], float], float] | None = getattr(
            robot, "path_error", None
        )
        used = {a.primitive.relative_object for s in self.skills for a in s.actions}
        self.symmetries: dict[str, Symmetry] = {}
        if declared is not None and self.check is not None:
            for name in sorted(used & set(robot.object_names)):
                symmetry = declared(name)
                if symmetry is not None and symmetry.order > 1:
                    self.symmetries[name] = symmetry
        self._chosen: dict[str, tuple[int, np.ndarray]] = {}  # name -> (turn, where chosen)
        self._choosing: set[str] = set()  # a plan that asks for its own object sees it tracked
        self.log: list[str] = []

    def view(self, name: str, tracked: Pose, observe: Callable[[str], Pose]) -> Pose:
        """Object ``name`` as the tree sees it, tracked at ``tracked``; ``observe(other)`` the
        tree's view of another object (for the plan's start)."""
        symmetry = self.symmetries.get(name)
        if symmetry is None or name in self._choosing:
            return tracked
        chosen = self._chosen.get(name)
        if chosen is None or np.linalg.norm(tracked.position[:2] - chosen[1]) > NEAR_THRESHOLD_M:
            self._choosing.add(name)
            try:
                turn = self._choose(name, tracked, symmetry, observe, chosen[0] if chosen else 0)
            finally:
                self._choosing.discard(name)
            chosen = self._chosen[name] = (turn, tracked.position[:2].copy())
        return turned(tracked, symmetry, chosen[0])

    def _choose(
        self,
        name: str,
        tracked: Pose,
        symmetry: Symmetry,
        observe: Callable[[str], Pose],
        before: int,
    ) -> int:
        errors: dict[int, float] = {}

        def error(turn: int) -> float:
            if turn not in errors:
                errors[turn] = self._plan_error(name, turned(tracked, symmetry, turn), observe)
            return errors[turn]

        if error(before) <= GOAL_TOLERANCE_M:
            turn = before
        elif error(0) <= GOAL_TOLERANCE_M:
            turn = 0
        else:
            turn = min(range(symmetry.order), key=error)
        if turn != before or len(errors) > 1:
            degrees = ", ".join(
                f"{360 * k // symmetry.order}°: {e * 100:.1f} cm" for k, e in sorted(errors.items())
            )
            self.log.append(
                f"t={self.robot.time:.1f}s {name} seen turned by {360 * turn // symmetry.order}° "
                f"(how far the arm strays from each plan: {degrees})"
            )
        return turn

    def _plan_error(self, name: str, frame: Pose, observe: Callable[[str], Pose]) -> float:
        """How far the arm strays from the plan relative to ``name`` seen at ``frame``
        (``path_error``; 0 when no action is relative to it)."""
        assert self.check is not None
        worst = 0.0
        for skill in self.skills:
            path: list[Pose] = []
            for i, action in enumerate(skill.actions):
                p = action.primitive
                if p.relative_object != name:
                    if path:
                        worst = max(worst, self.check(path, DMP_DT))
                        path = []
                    continue
                if path:
                    start = path[-1]
                elif i == 0:
                    start = self.robot.ee_pose()
                else:
                    before = skill.actions[i - 1].primitive
                    seen = (
                        frame if before.relative_object == name else observe(before.relative_object)
                    )
                    start = seen.upright().compose(before.goal_offset)
                runner = PrimitiveRunner(p, start, frame.upright().compose(p.goal_offset))
                while not runner.finished:
                    path.append(runner.step())
            if path:
                worst = max(worst, self.check(path, DMP_DT))
        return worst


def turned(tracked: Pose, symmetry: Symmetry, turn: int) -> Pose:
    """The tracked frame turned by ``turn`` × 2π/order about the symmetry's vertical axis."""
    if turn % symmetry.order == 0:
        return tracked
    angle = 2.0 * np.pi * turn / symmetry.order
    rotation = quat_to_matrix(tracked.quaternion)
    centre = tracked.position + rotation @ np.asarray(symmetry.centre, float)
    c, s = np.cos(angle), np.sin(angle)
    offset = tracked.position - centre
    position = centre + np.array(
        [c * offset[0] - s * offset[1], s * offset[0] + c * offset[1], offset[2]]
    )
    return Pose(position, quat_multiply(quat_from_yaw(angle), tracked.quaternion))
