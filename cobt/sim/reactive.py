"""Reactive trials (design §10): the harness moves objects while the tree runs, once per
scheduled move, and the tree must re-achieve what was undone.

A move is (position, label, role, fraction): when skill number ``position`` (1-based, execution
order; 1 for a single skill) has run its action ``label`` for ``fraction`` of the action's
duration, the object ``role`` ("target" or "goal" of that skill; for a composite also an object's
name) jumps MOVE_MIN_M–MOVE_MAX_M (further when no spot that near is free). A single skill's
object lands anywhere in its task region clear of the other objects; a composite's at a spot the
task's sampler could have chosen, with the task's layout rule holding for the new layout. When no
spot keeps the rule with what lies in the object left behind (a kit tray's first piece), the object
is moved with its contents. A tracked inner body (a drawer) is moved by moving the object it
belongs to.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import py_trees

from ..geometry import quat_to_matrix
from ..skill import Skill
from . import tasks
from .robot import SimRobot

# A single skill's default moves: (label of the running action, object role, when in the action as
# a fraction of its duration), used when the task has none of its own (TaskSpec.reactive_moves).
REACTIVE_MOVES = (("reach", "target", 0.4), ("transport", "goal", 0.3), ("retreat", "target", 0.5))
MOVE_MIN_M, MOVE_MAX_M = 0.08, 0.15
SAMPLED_ATTEMPTS = 2000  # draws of the task's sampler for a composite's object
CARRY_ATTEMPTS = 1000  # the same for an object moved with its contents

Move = tuple[int, str, str, float]
LayoutRule = Callable[[dict, str], bool]


class ReactiveHarness:
    """Moves objects while the tree of ``skills`` runs in ``task``'s scene (see the module).

    ``moves``: (position, label, role, fraction) for a composite; for a single skill (label, role,
    fraction) triples are accepted too, and None means the task's own moves. ``composite``: the
    skills are the goal-adapted parts of a composite tree; ``layout_ok(layout, moved)`` the rule a
    composite's new layout must keep. ``log`` lists the moves made (and those that found no spot).
    """

    def __init__(
        self,
        skills: Skill | Sequence[Skill],
        task: str,
        seed: int,
        moves: Sequence | None = None,
        layout_ok: LayoutRule | None = None,
        composite: bool = False,
    ):
        self.skills = [skills] if isinstance(skills, Skill) else list(skills)
        self.task, self.composite = task, composite
        if moves is None:
            moves = tasks.get_task(task).reactive_moves or REACTIVE_MOVES
        self.pending: list[Move] = [m if len(m) == 4 else (1, *m) for m in moves]
        self.layout_ok = layout_ok or (lambda layout, moved: True)
        self.rng = np.random.default_rng(seed + 7919)
        self.started: dict[tuple[int, str], float] = {}
        self.log: list[str] = []
        self.subtrees = {
            f"{i}. {s.name}: {s.target} -> {s.goal}": i for i, s in enumerate(self.skills, start=1)
        }

    def missed(self) -> list[str]:
        """The planned moves that did not happen: never due (their action ended or was never
        run) or due with nowhere to move to. A reactive trial with any of them fails."""
        out = [
            f"{role} during {label}"
            + (f" of part {where}" if self.composite else "")
            + f" at {frac:.0%} (never due)"
            for where, label, role, frac in self.pending
        ]
        return out + [line for line in self.log if "no free spot" in line or "cannot move" in line]

    def _running(self, tip: py_trees.behaviour.Behaviour) -> int | None:
        """The position of the skill whose action ``tip`` is."""
        if not self.composite:
            return 1
        node: py_trees.behaviour.Behaviour | None = tip
        while node is not None:
            if node.name in self.subtrees:
                return self.subtrees[node.name]
            node = node.parent
        return None

    def __call__(
        self, robot: SimRobot, root: py_trees.behaviour.Behaviour | None, ticks: int
    ) -> None:
        if root is None or not self.pending:
            return
        tip = root.tip()
        if tip is None or not tip.name.startswith("Action "):
            return
        position = self._running(tip)
        if position is None:
            return
        skill = self.skills[position - 1]
        action = skill.actions[int(tip.name.split()[1]) - 1]
        key = (position, tip.name)
        self.started.setdefault(key, robot.time)
        for move in list(self.pending):
            where, label, role, frac = move
            if where != position or action.label != label:
                continue
            if robot.time - self.started[key] < frac * action.primitive.duration:
                continue
            self.pending.remove(move)
            if not self.composite:
                self._jump_in_region(robot, skill.target if role == "target" else skill.goal)
                continue
            name = {"target": skill.target, "goal": skill.goal}.get(role, role)
            self._jump_sampled(robot, self._free_owner(robot, name))

    def _free_owner(self, robot: SimRobot, name: str) -> str:
        if name in robot.free_objects:
            return name
        for s in self.skills:
            if s.target == name and s.goal in robot.free_objects:
                return s.goal
        return name

    def _jump_in_region(self, robot: SimRobot, name: str) -> None:
        """Anywhere in the task's region of ``name``, the task's separation from the others."""
        (x0, x1), (y0, y1) = robot.task.region(name)
        here = robot.object_pose(name).position
        # Tracked inner bodies (a drawer) move with their object: only the free ones are in the way.
        others = [robot.object_pose(o).position for o in robot.free_objects if o != name]
        for attempt in range(400):
            # Widen the jump when no spot that near is free (a cube resting inside its tray).
            far = MOVE_MAX_M * (1 + attempt // 100)
            ang = self.rng.uniform(-np.pi, np.pi)
            dist = self.rng.uniform(MOVE_MIN_M, far)
            x, y = here[0] + dist * np.cos(ang), here[1] + dist * np.sin(ang)
            if not (x0 <= x <= x1 and y0 <= y <= y1):
                continue
            if all(np.hypot(x - o[0], y - o[1]) >= robot.task.separation for o in others):
                robot.move_object(name, float(x), float(y))
                self.log.append(f"t={robot.time:.1f}s moved {name} {dist * 100:.0f} cm")
                return
        self.log.append(f"t={robot.time:.1f}s found no free spot to move {name} to")

    def _jump_sampled(self, robot: SimRobot, name: str) -> None:
        """To a spot the task's sampler could have chosen, keeping the layout rule."""
        if name not in robot.free_objects:
            self.log.append(f"t={robot.time:.1f}s cannot move {name}: not a free object")
            return
        layout = {}
        for o in robot.free_objects:
            pose = robot.object_pose(o)
            x_axis = quat_to_matrix(pose.quaternion)[:, 0]
            layout[o] = (
                float(pose.position[0]),
                float(pose.position[1]),
                float(np.arctan2(x_axis[1], x_axis[0])),
            )
        here = np.array(layout[name][:2])
        spot = self._spot(name, layout, here, SAMPLED_ATTEMPTS)
        if spot is not None:
            robot.move_object(name, spot[0], spot[1])
            self.log.append(f"t={robot.time:.1f}s moved {name} {spot[2] * 100:.0f} cm")
            return
        # No spot clears what lies in it (a kit tray leaving its first piece behind needs room for
        # three pieces): move it with its contents, as a person sliding it would.
        carried = robot.resting_on(name)
        if carried:
            rest = {o: p for o, p in layout.items() if o not in carried}
            spot = self._spot(name, rest, here, CARRY_ATTEMPTS)
            if spot is not None:
                robot.move_object(name, spot[0], spot[1], carry=carried)
                self.log.append(
                    f"t={robot.time:.1f}s moved {name} {spot[2] * 100:.0f} cm "
                    f"with the {', the '.join(carried)} in it"
                )
                return
        self.log.append(f"t={robot.time:.1f}s found no free spot to move {name} to")

    def _spot(
        self, name: str, layout: dict, here: np.ndarray, attempts: int
    ) -> tuple[float, float, float] | None:
        """(x, y, distance moved) of a spot for ``name`` drawn from the task's sampler, MOVE_MIN_M
        to a reach that widens every 200 draws, with the layout rule holding; None after
        ``attempts`` draws."""
        for attempt in range(attempts):
            far = MOVE_MAX_M * (1 + attempt // 200)
            x, y, _ = tasks.sample_placements(self.task, self.rng)[name]
            dist = float(np.hypot(x - here[0], y - here[1]))
            if MOVE_MIN_M <= dist <= far and self.layout_ok(
                {**layout, name: (x, y, layout[name][2])}, name
            ):
                return float(x), float(y), dist
        return None
