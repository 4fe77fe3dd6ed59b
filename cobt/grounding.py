"""Grounding (design §4): the state variables g, o, e at every boundary.

g gripper ∈ {"open", "close", None}; o target object ∈ {"near", "on_goal", None};
e end effector ∈ {"near", "not_near"}. None is unknown (written ``_`` in tables).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .demonstration import Demonstration, GripperEvents
from .errors import GroundingError, SegmentationError
from .geometry import Pose, length, upright_yaw
from .segmentation import Segmentation, select_boundaries

VARIABLES = ("g", "o", "e")
VALUES = {"g": ("open", "close"), "o": ("near", "on_goal"), "e": ("near", "not_near")}


@dataclass(frozen=True)
class GroundedState:
    """The grounded state at one boundary (or sample): each variable's value, None = unknown."""

    g: str | None
    o: str | None
    e: str | None

    def value(self, variable: str) -> str | None:
        return getattr(self, variable)

    def as_dict(self) -> dict[str, str | None]:
        return {"g": self.g, "o": self.o, "e": self.e}

    def __str__(self) -> str:
        return "(" + ",".join(v if v is not None else "_" for v in (self.g, self.o, self.e)) + ")"


NEAR_THRESHOLD_M = 0.05


@dataclass(frozen=True)
class Roles:
    """The target (carried) and goal (where it ends up) objects of a demonstration, by name."""

    target: str
    goal: str


@dataclass(frozen=True)
class Grounder:
    """Everything needed to ground g, o, e in a demonstration, or live on a robot.

    ``goal_offset``: the target's final pose in the goal object's upright frame (metres, wxyz);
    ``threshold`` metres; ``gripper_threshold`` closedness above which the gripper counts as closed.
    """

    roles: Roles
    goal_offset: Pose
    threshold: float
    gripper_threshold: float

    def goal_position(self, goal_pose: Pose) -> np.ndarray:
        """The target's goal position (3,) m for the goal object at ``goal_pose``: what
        :meth:`goal_positions` gives for one pose, by the same arithmetic on scalars (the
        executor asks once or twice a tick; the stacked arrays cost ten times more)."""
        yaw = float(upright_yaw(goal_pose.quaternion))
        c, s = np.cos(yaw), np.sin(yaw)
        ox, oy, oz = self.goal_offset.position.tolist()
        px, py, pz = goal_pose.position.tolist()
        return np.array([px + (c * ox - s * oy), py + (s * ox + c * oy), pz + oz])

    def goal_positions(
        self, goal_positions: np.ndarray, goal_quaternions: np.ndarray
    ) -> np.ndarray:
        """The target's goal positions (N, 3) m for the goal object at (N, 3) positions and
        (N, 4) wxyz quaternions: the goal object's upright frame ∘ goal offset, for all at once
        (the upright frame, :meth:`Pose.upright`, makes this independent of the tracker's axes)."""
        yaw = upright_yaw(goal_quaternions)
        c, s = np.cos(yaw), np.sin(yaw)
        ox, oy, oz = self.goal_offset.position
        return goal_positions + np.stack(
            [c * ox - s * oy, s * ox + c * oy, np.full_like(c, oz)], -1
        )

    def target_goal_distance(
        self, target_positions: np.ndarray, goal_positions: np.ndarray, goal_quaternions: np.ndarray
    ) -> np.ndarray:
        """(N,) metres from the target at (N, 3) positions to its goal position: the one
        target–goal distance of grounding, explanations, the executor and the success checks."""
        return np.linalg.norm(
            target_positions - self.goal_positions(goal_positions, goal_quaternions), axis=-1
        )

    def ground(
        self,
        g: str | None,
        ee_position: np.ndarray,
        target_position: np.ndarray,
        goal_pose: Pose,
        start_distance: float,
    ) -> GroundedState:
        """One grounded state. ``start_distance``: the target's distance to its goal position at the
        start (design §4: ``near`` means at least the threshold closer than that)."""
        return self.ground_at(
            g, ee_position, target_position, self.goal_position(goal_pose), start_distance
        )

    def ground_at(
        self,
        g: str | None,
        ee_position: np.ndarray,
        target_position: np.ndarray,
        goal_position: np.ndarray,
        start_distance: float,
    ) -> GroundedState:
        """:meth:`ground` with the target's goal position (3,) m (:meth:`goal_position`) given."""
        # target_goal_distance for one pose: numpy's norm along an axis sums the squares left to
        # right, as these Python floats do
        dx, dy, dz = (target_position - goal_position).tolist()
        d = math.sqrt(dx * dx + dy * dy + dz * dz)
        if d <= self.threshold:
            o = "on_goal"
        elif d <= start_distance - self.threshold:
            o = "near"
        else:
            o = None
        e = "near" if length(ee_position - target_position) <= self.threshold else "not_near"
        return GroundedState(g, o, e)

    def gripper_value(self, closedness: float) -> str:
        return "close" if closedness > self.gripper_threshold else "open"


@dataclass(frozen=True)
class Measurements:
    """The measured quantities behind the grounded states, at each boundary k = 0..K (what
    ``cobt explain`` quotes).

    ``ee_target`` (K+1,) metres, end effector to target object; ``target_goal`` (K+1,) metres,
    target to its goal position (its final pose relative to the goal object, placed on the goal
    object's pose at k); ``target_goal_start`` metres, the same at the first sample (``o=near``
    means at least the threshold closer than that); ``gripper`` (K+1,) closedness 0..1;
    ``gripper_events`` every gripper event as (seconds, "open" or "close"), seconds counted like
    ``Skill.times``.
    """

    ee_target: tuple[float, ...]
    target_goal: tuple[float, ...]
    target_goal_start: float
    gripper: tuple[float, ...]
    gripper_events: tuple[tuple[float, str], ...]

    def as_dict(self) -> dict[str, Any]:
        return {
            "ee_target_m": list(self.ee_target),
            "target_goal_m": list(self.target_goal),
            "target_goal_start_m": self.target_goal_start,
            "gripper": list(self.gripper),
            "gripper_events": [[t, v] for t, v in self.gripper_events],
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Measurements:
        return cls(
            tuple(float(x) for x in d["ee_target_m"]),
            tuple(float(x) for x in d["target_goal_m"]),
            float(d["target_goal_start_m"]),
            tuple(float(x) for x in d["gripper"]),
            tuple((float(t), str(v)) for t, v in d["gripper_events"]),
        )


def assign_roles(
    demo: Demonstration, events: GripperEvents, target: str | None = None, goal: str | None = None
) -> Roles:
    """Design §2: the target is the object displaced most while the gripper is closed or the end
    effector is near it; the goal is the other object the target ends up nearest to."""
    names = demo.object_names
    for given, what in ((target, "target"), (goal, "goal")):
        if given is not None and given not in names:
            raise GroundingError(
                f"{demo.source}: {what} object {given!r} is not in the demonstration; "
                f"its objects are {', '.join(names)}"
            )
    if target is None:
        closed = closed_mask(demo, events)
        best, best_d = None, -1.0
        for o in demo.objects:
            near = np.linalg.norm(demo.ee_positions - o.positions, axis=1) <= NEAR_THRESHOLD_M
            mask = closed | near
            step = np.linalg.norm(np.diff(o.positions, axis=0), axis=1)
            d = float(step[mask[1:]].sum()) if mask.any() else 0.0
            # Tracker noise accumulates over a path; the net displacement under the mask decides ties.
            disp = o.travel if mask.any() else 0.0
            score = min(d, 3 * disp)
            if score > best_d:
                best, best_d = o.name, score
        if best is None:
            raise GroundingError(
                f"{demo.source}: no object to carry; the objects are {', '.join(names)}"
            )
        target = best
    if len(names) < 2 and goal is None:
        raise GroundingError(
            f"{demo.source}: only one object ({target}); no goal object to relate it to"
        )
    if goal is None:
        final = demo.object(target).positions[-1]
        others = [o for o in demo.objects if o.name != target]
        goal = min(others, key=lambda o: np.linalg.norm(o.positions[-1] - final)).name
    if goal == target:
        raise GroundingError(f"{demo.source}: the target and the goal are both {target!r}")
    return Roles(target, goal)


def make_grounder(
    demo: Demonstration, roles: Roles, events: GripperEvents, threshold: float = NEAR_THRESHOLD_M
) -> Grounder:
    tgt, goal = demo.object(roles.target), demo.object(roles.goal)
    final_target = Pose(tgt.positions[-1], tgt.quaternions[-1])
    final_goal = Pose(goal.positions[-1], goal.quaternions[-1])
    return Grounder(
        roles, final_target.relative_to(final_goal.upright()), threshold, events.threshold_
    )


def ground_samples(
    demo: Demonstration, grounder: Grounder, events: GripperEvents, indices
) -> list[GroundedState]:
    """Grounded states at the given sample indices of the demonstration (vectorised over samples)."""
    idx = np.asarray(indices, int)
    if idx.size == 0:
        return []
    tgt, goal = demo.object(grounder.roles.target), demo.object(grounder.roles.goal)
    start_d = _start_distance(demo, grounder)
    d = grounder.target_goal_distance(
        tgt.positions[idx], goal.positions[idx], goal.quaternions[idx]
    )
    ee_d = np.linalg.norm(demo.ee_positions[idx] - tgt.positions[idx], axis=1)
    th = grounder.threshold
    out = []
    for g, dk, ek in zip(events.states_at(idx), d.tolist(), ee_d.tolist(), strict=True):
        o = "on_goal" if dk <= th else ("near" if dk <= start_d - th else None)
        e = "near" if ek <= th else "not_near"
        out.append(GroundedState(g, o, e))
    return out


def _start_distance(demo: Demonstration, grounder: Grounder) -> float:
    """The target's distance to its goal position at the first sample (m)."""
    tgt, goal = demo.object(grounder.roles.target), demo.object(grounder.roles.goal)
    return float(
        grounder.target_goal_distance(tgt.positions[:1], goal.positions[:1], goal.quaternions[:1])[
            0
        ]
    )


def measure(
    demo: Demonstration, grounder: Grounder, events: GripperEvents, boundaries
) -> Measurements:
    """The distances and gripper levels behind the grounded states at ``boundaries`` (sample
    indices of ``demo``), as :meth:`Grounder.ground` measures them."""
    target, goal = demo.object(grounder.roles.target), demo.object(grounder.roles.goal)
    idx = np.asarray(boundaries, int)
    ee_target = np.linalg.norm(demo.ee_positions[idx] - target.positions[idx], axis=1)
    target_goal = grounder.target_goal_distance(
        target.positions[idx], goal.positions[idx], goal.quaternions[idx]
    )
    t0 = float(demo.t[0])
    return Measurements(
        ee_target=tuple(_rounded(d) for d in ee_target),
        target_goal=tuple(_rounded(d) for d in target_goal),
        target_goal_start=_rounded(_start_distance(demo, grounder)),
        gripper=tuple(_rounded(float(demo.gripper[i])) for i in idx),
        gripper_events=tuple(
            (_rounded(float(demo.t[i]) - t0), v)
            for i, v in zip(events.indices, events.values, strict=True)
        ),
    )


def _rounded(x: float) -> float:
    """0.1 mm (or 1e-4 s, 1e-4 closedness): finer than any sensor, readable in skill.json."""
    return round(float(x), 4)


STATE_STRIDE_S = 0.02  # interior states are grounded every 20 ms (flip detection, candidates)


@dataclass(frozen=True)
class Grounding:
    """What grounding found in a segmented demonstration (design §3–§4), everything later stages
    need, computed once.

    ``grounder`` the roles (target and goal), thresholds and goal offset; ``events`` the
    gripper's events; ``boundaries`` (K+1,) the kept sample indices, ``times`` their seconds
    from the demonstration's start, ``states`` the grounded state at each; ``inside`` the states
    grounded every STATE_STRIDE_S inside each of the K segments (flip detection);
    ``measurements`` the distances behind the states; ``closed`` (N,) bool, the gripper closed at
    each sample.
    """

    grounder: Grounder
    events: GripperEvents
    boundaries: tuple[int, ...]
    times: tuple[float, ...]
    states: tuple[GroundedState, ...]
    inside: tuple[tuple[GroundedState, ...], ...]
    measurements: Measurements
    closed: np.ndarray

    def kept(self, demo: Demonstration, positions: Sequence[int]) -> Grounding:
        """This grounding with only the boundaries at ``positions`` (a repair's merges): the
        measurements taken again at them; ``inside`` is left as it was (the repair merged it)."""
        boundaries = tuple(self.boundaries[k] for k in positions)
        return dataclasses.replace(
            self,
            boundaries=boundaries,
            times=tuple(self.times[k] for k in positions),
            states=tuple(self.states[k] for k in positions),
            measurements=measure(demo, self.grounder, self.events, boundaries),
        )


def ground(
    demo: Demonstration,
    segmentation: Segmentation,
    target: str | None = None,
    goal: str | None = None,
    threshold: float = NEAR_THRESHOLD_M,
) -> Grounding:
    """Ground the segmented demonstration: the roles, the state at every candidate boundary, the
    boundaries kept (those across which a state changes, design §3), the states inside each
    segment, the measurements behind the kept states and the closed-gripper mask.

    Raises:
        GroundingError: the roles cannot be determined.
        SegmentationError: no state changes across a motion.
    """
    events = segmentation.gripper_events
    roles = assign_roles(demo, events, target, goal)
    grounder = make_grounder(demo, roles, events, threshold)
    candidates = segmentation.candidates
    cand_states = ground_samples(demo, grounder, events, [c.index for c in candidates])
    kept = select_boundaries(candidates, cand_states)
    boundaries = tuple(candidates[k].index for k in kept)
    states = tuple(cand_states[k] for k in kept)
    if len(boundaries) < 2:
        raise SegmentationError(
            f"{demo.source}: no action found: the state never changes across a motion"
        )
    dt = max(float(np.median(np.diff(demo.t))), 1e-4)
    stride = max(1, int(round(STATE_STRIDE_S / dt)))
    inside = tuple(
        tuple(ground_samples(demo, grounder, events, np.arange(a, b, stride)[1:]))
        for a, b in zip(boundaries[:-1], boundaries[1:], strict=True)
    )
    times = tuple(float(demo.t[b] - demo.t[0]) for b in boundaries)
    return Grounding(
        grounder,
        events,
        boundaries,
        times,
        states,
        inside,
        measure(demo, grounder, events, boundaries),
        closed_mask(demo, events),
    )


def closed_mask(demo: Demonstration, events: GripperEvents) -> np.ndarray:
    """(N,) bool: the gripper closed (its last event "close") at each sample."""
    closed = np.zeros(demo.n_samples, bool)
    for k, (i, v) in enumerate(zip(events.indices, events.values, strict=True)):
        end = events.indices[k + 1] if k + 1 < len(events.indices) else demo.n_samples
        closed[i:end] = v == "close"
    return closed
