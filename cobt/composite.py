"""The composite behaviour tree (design §9): goal-adapted skills sequenced for one arm.

::

    Sequence( for each skill S, in the composition's order:
              Fallback( Parallel[SuccessOnAll]( o=on_goal? (S's task goal), "S completed?" ),
                        Sequence( "start S", <chained tree of S>, "S completed" ) ) )

Each skill's subtree is its own chained tree (:func:`cobt.tree.build_tree`), unchanged. It is
guarded by the skill's task goal and its completion only, not by the effects of its last action:
placing piece 2 next to piece 1 brings the end effector near piece 1 (piece 1's ``e=not_near``
breaks), and that must not re-run piece 1's retreat. A skill whose target is moved off its goal
fails its guard and runs again from where its chain says; "start S" forgets S's completion, so a
re-run counts only once it has ended again (not as soon as the target is back on its goal, held).
The root sequence re-checks every guard at every tick and runs at most one action at a time.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import py_trees
from py_trees.common import ParallelPolicy, Status

from .errors import ExecutionError
from .executor import SETTLE_S, SimWorld, TrialResult, run_tree
from .primitives import DMP_DT
from .skill import Skill
from .tree import Condition, TreeMemory, World, build_tree

PLACE_TOLERANCE_M = 0.02  # design §10: each kit piece within 2 cm of its place


@dataclass
class CompositeMemory(TreeMemory):
    """:class:`~cobt.tree.TreeMemory` plus which skills of the composite have completed since
    they were last started."""

    finished: dict[str, bool] = field(default_factory=dict)


class SkillCompleted(py_trees.behaviour.Behaviour):
    """Succeeds once the chained tree of ``skill`` has ended since it was last started."""

    def __init__(self, skill: str, memory: CompositeMemory):
        super().__init__(name=f"{skill} completed?")
        self.skill, self.memory = skill, memory

    def update(self) -> Status:
        return Status.SUCCESS if self.memory.finished.get(self.skill) else Status.FAILURE


class StartSkill(py_trees.behaviour.Behaviour):
    """Forgets that ``skill`` completed: it is being run (again)."""

    def __init__(self, skill: str, memory: CompositeMemory):
        super().__init__(name=f"start {skill}")
        self.skill, self.memory = skill, memory

    def update(self) -> Status:
        self.memory.finished[self.skill] = False
        return Status.SUCCESS


class FinishSkill(py_trees.behaviour.Behaviour):
    """Records that the chained tree of ``skill`` has ended."""

    def __init__(self, skill: str, memory: CompositeMemory):
        super().__init__(name=f"{skill} completed")
        self.skill, self.memory = skill, memory

    def update(self) -> Status:
        self.memory.finished[self.skill] = True
        return Status.SUCCESS


def skill_subtree(position: int, skill: Skill, world: World | None,
                  memory: CompositeMemory) -> py_trees.behaviour.Behaviour:
    """One skill of a composite: skipped while its target is on its goal and it has completed,
    else its chained tree runs."""
    variable, value = skill.task_goal
    goal = Condition(skill.name, variable, value, world, skill.accepted_values(variable, value))
    done = py_trees.composites.Parallel(
        name=f"{skill.name} done", policy=ParallelPolicy.SuccessOnAll(),
        children=[goal, SkillCompleted(skill.name, memory)],
    )
    run = py_trees.composites.Sequence(
        name=f"run {skill.name}", memory=False,
        children=[StartSkill(skill.name, memory), build_tree(skill, world, memory),
                  FinishSkill(skill.name, memory)],
    )
    return py_trees.composites.Selector(
        name=f"{position}. {skill.name}: {skill.target} -> {skill.goal}", memory=False,
        children=[done, run],
    )


def build_composite_tree(name: str, skills: Sequence[Skill], world: World | None = None,
                         memory: CompositeMemory | None = None) -> py_trees.behaviour.Behaviour:
    """The composite tree of goal-adapted ``skills`` in execution order; ``world=None`` builds
    the structure only (for show/export)."""
    if not skills:
        raise ExecutionError(f"composite {name!r} has no skills")
    memory = memory if memory is not None else CompositeMemory()
    return py_trees.composites.Sequence(
        name=f"composite {name}", memory=False,
        children=[skill_subtree(i, s, world, memory) for i, s in enumerate(skills, start=1)],
    )


def time_limit(skills: Sequence[Skill]) -> float:
    """Simulated seconds a composite may take: per skill what a single skill gets."""
    return sum(2.0 * (s.times[-1] - s.times[0]) + 20.0 for s in skills)


def execute_composite(robot, name: str, skills: Sequence[Skill], max_time_s: float | None = None,
                      on_tick: Callable[[int, py_trees.behaviour.Behaviour], None] | None = None,
                      ) -> tuple[Status, int, str]:
    """Tick the composite tree against ``robot`` until it succeeds or the time runs out; returns
    what :func:`cobt.executor.execute` does."""
    world = SimWorld(robot, list(skills))
    root = build_composite_tree(name, skills, world, CompositeMemory())
    limit = max_time_s if max_time_s is not None else time_limit(skills)
    return run_tree(robot, root, limit, on_tick)


def composite_success(robot, skills: Sequence[Skill]) -> tuple[bool, str]:
    """Judged from the physics: every target resting within PLACE_TOLERANCE_M of its adapted goal
    position (its reference's live pose ∘ the adapted goal offset), the gripper open and the TCP
    clear of every target."""
    from .sim.tasks import OPEN_BELOW, REST_ANGULAR_SPEED, REST_SPEED, TCP_CLEARANCE

    problems, placed = [], []
    tcp = robot.ee_pose().position
    for s in skills:
        where = robot.object_pose(s.target).position
        goal = s.grounder.goal_position(robot.object_pose(s.goal))
        off = float(np.linalg.norm(where - goal))
        speed, spin = (float(np.linalg.norm(v)) for v in robot.object_velocity(s.target))
        if off > PLACE_TOLERANCE_M:
            problems.append(f"{s.target} is {off * 100:.1f} cm from its place "
                            f"(tolerance {PLACE_TOLERANCE_M * 100:.0f} cm)")
        if speed > REST_SPEED or spin > REST_ANGULAR_SPEED:
            problems.append(f"{s.target} still moving ({speed:.3f} m/s, {spin:.2f} rad/s)")
        clearance = float(np.linalg.norm(tcp - where))
        if clearance <= TCP_CLEARANCE:
            problems.append(f"TCP only {clearance * 100:.1f} cm from {s.target}")
        placed.append(f"{s.target} {off * 100:.1f} cm")
    if robot.gripper() > OPEN_BELOW:
        problems.append(f"gripper not open (closedness {robot.gripper():.2f})")
    if problems:
        return False, "; ".join(problems)
    return True, "every piece resting at its place: " + ", ".join(placed) + ", gripper open"


def trial_verdict(robot, skills: Sequence[Skill], task: str, judge_task: bool = False,
                  judge_places: bool = True) -> tuple[bool, str]:
    """A composite trial's success and reason: :func:`composite_success`, and with ``judge_task``
    the task's own success check too; with ``judge_places`` False as well, the task's check alone
    decides and the distances to the composed places are only reported."""
    from .sim.tasks import success

    ok, why = composite_success(robot, skills)
    if not judge_task:
        return ok, why
    task_ok, task_why = success(robot, task)
    if judge_places:
        return ok and task_ok, f"{why}; {task}: {task_why}"
    return task_ok, f"{task}: {task_why} (composed places, not judged: {why})"


def sample_placements(task: str, rng: np.random.Generator) -> dict[str, tuple[float, float, float]]:
    """Random (x, y, yaw) of every object of ``task`` on the table: the task's own sampler
    (``TaskSpec.sampler``) when it has one, else inside the workspace, every two at least
    ``MIN_SEPARATION`` apart, yaws within ±``MAX_YAW`` (the single-skill trial rules, applied to all
    objects of a multi-object scene)."""
    from .errors import SimulationError
    from .sim import tasks
    from .sim.tasks import MAX_YAW, MIN_SEPARATION, WORKSPACE_X, WORKSPACE_Y, get_task

    spec = get_task(task)
    if spec.sampler is not None:  # the task's own rules (kitting: pieces clear of the tray)
        return tasks.sample_placements(task, rng)
    names = spec.object_names
    lo, hi = (WORKSPACE_X[0], WORKSPACE_Y[0]), (WORKSPACE_X[1], WORKSPACE_Y[1])
    for _ in range(10_000):
        xy = rng.uniform(lo, hi, (len(names), 2))
        gaps = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(len(names))
        if gaps.min() >= MIN_SEPARATION:
            yaw = rng.uniform(-MAX_YAW, MAX_YAW, len(names))
            return {n: (float(x), float(y), float(a)) for n, (x, y), a in zip(names, xy, yaw, strict=True)}
    raise SimulationError(f"could not place the {len(names)} objects of task {task!r} "
                          f"{MIN_SEPARATION} m apart in the workspace")


def run_composite_trial(name: str, skills: Sequence[Skill], task: str, seed: int,
                        render: str | None = None, perturb: Callable | None = None,
                        judge_task: bool = False, judge_places: bool = True) -> TrialResult:
    """A fresh scene of ``task`` with every object placed at random (seeded), the composite
    executed and judged by :func:`composite_success` (and, with ``judge_task``, by the task's own
    success check too). With ``judge_places`` False (and ``judge_task``) the task's check alone
    decides and the distances to the composed places are only reported (drawer pick-and-place:
    design §10's criterion is the cube inside the opened drawer, not at one spot in it).
    ``perturb(robot, root, ticks)`` is called after every tick (reactive trials:
    :class:`CompositeReactiveHarness`)."""
    recorder = None
    if render is not None:
        from .render import TrialRecorder  # sets MUJOCO_GL before mujoco loads
    from .sim.robot import SimRobot
    from .sim.tasks import get_task

    spec = get_task(task)
    present = (*spec.object_names, *spec.tracked)
    needed = sorted({o for s in skills for o in (s.target, s.goal)} - set(present))
    if needed:
        raise ExecutionError(
            f"composite {name!r} needs object(s) {', '.join(needed)}, which task {task!r} lacks; "
            f"its objects are {', '.join(present)}"
        )
    robot = SimRobot(task=task, placements=sample_placements(task, np.random.default_rng(seed)),
                     seed=seed)
    if render is not None:
        recorder = TrialRecorder(robot, render)

    def hook(ticks, root):
        if perturb is not None:
            perturb(robot, root, ticks)
        if recorder is not None:
            recorder(ticks, root)

    wall = time.perf_counter()
    status, ticks, tip = execute_composite(robot, name, skills, on_tick=hook)
    robot.command(None, None)
    for _ in range(int(SETTLE_S / DMP_DT)):
        robot.step(int(round(DMP_DT / robot.dt)))
        if recorder is not None:
            recorder()
    if recorder is not None:
        recorder.save()
    ok, why = trial_verdict(robot, skills, task, judge_task, judge_places)
    if status != Status.SUCCESS:
        ok = False
        why = f"timeout: the tree was still running '{tip}' after {robot.time:.1f} s ({why})"
    if perturb is not None and getattr(perturb, "log", None):
        why += " [" + "; ".join(perturb.log) + "]"
    return TrialResult(seed, False, bool(ok), why, round(robot.time, 3),
                       round(time.perf_counter() - wall, 3), ticks)


# --- reactive trials --------------------------------------------------------------------------

MOVE_MIN_M, MOVE_MAX_M = 0.08, 0.15  # how far a reactive move carries an object (widened if needed)


class CompositeReactiveHarness:
    """Moves objects while a composite runs, once per scheduled move (position, label, role,
    fraction): when skill number ``position`` (1-based, execution order) has run its action
    ``label`` for ``fraction`` of the action's duration, the object ``role`` ("target" or "goal"
    of that skill, or an object's name) jumps MOVE_MIN_M–MOVE_MAX_M (further when no spot that
    near is free) to a spot the task's sampler could have chosen, with ``layout_ok(placements,
    moved)`` holding for the new layout. A tracked inner
    body (a drawer) is moved by moving the object it belongs to (the goal of the skill that
    carries it)."""

    def __init__(self, skills: Sequence[Skill], task: str, seed: int,
                 moves: Sequence[tuple[int, str, str, float]],
                 layout_ok: Callable[[dict, str], bool] | None = None):
        self.skills, self.task = list(skills), task
        self.rng = np.random.default_rng(seed + 7919)
        self.pending = list(moves)
        self.layout_ok = layout_ok or (lambda layout, moved: True)
        self.started: dict[tuple[int, str], float] = {}
        self.log: list[str] = []
        self.subtrees = {f"{i}. {s.name}: {s.target} -> {s.goal}": i
                         for i, s in enumerate(self.skills, start=1)}

    def _running(self, tip) -> int | None:
        node = tip
        while node is not None:
            if node.name in self.subtrees:
                return self.subtrees[node.name]
            node = node.parent
        return None

    def __call__(self, robot, root, ticks) -> None:
        if root is None or not self.pending:
            return
        tip = root.tip()
        if tip is None or not tip.name.startswith("Action "):
            return
        position = self._running(tip)
        if position is None:
            return
        skill = self.skills[position - 1]
        index = int(tip.name.split()[1])
        action = skill.actions[index - 1]
        key = (position, tip.name)
        self.started.setdefault(key, robot.time)
        for move in list(self.pending):
            where, label, role, frac = move
            if where != position or action.label != label:
                continue
            if robot.time - self.started[key] < frac * action.primitive.duration:
                continue
            self.pending.remove(move)
            name = {"target": skill.target, "goal": skill.goal}.get(role, role)
            self._jump(robot, self._free_owner(robot, name))

    def _free_owner(self, robot, name: str) -> str:
        if name in robot.free_objects:
            return name
        for s in self.skills:
            if s.target == name and s.goal in robot.free_objects:
                return s.goal
        return name

    def _jump(self, robot, name: str) -> None:
        from .geometry import quat_to_matrix
        from .sim.tasks import sample_placements

        if name not in robot.free_objects:
            self.log.append(f"t={robot.time:.1f}s cannot move {name}: not a free object")
            return
        layout = {}
        for o in robot.free_objects:
            pose = robot.object_pose(o)
            x_axis = quat_to_matrix(pose.quaternion)[:, 0]
            layout[o] = (float(pose.position[0]), float(pose.position[1]),
                         float(np.arctan2(x_axis[1], x_axis[0])))
        here = np.array(layout[name][:2])
        for attempt in range(2000):
            far = MOVE_MAX_M * (1 + attempt // 200)
            x, y, _ = sample_placements(self.task, self.rng)[name]
            dist = float(np.hypot(x - here[0], y - here[1]))
            if not MOVE_MIN_M <= dist <= far:
                continue
            if self.layout_ok({**layout, name: (x, y, layout[name][2])}, name):
                robot.move_object(name, float(x), float(y))
                self.log.append(f"t={robot.time:.1f}s moved {name} {dist * 100:.0f} cm")
                return
        self.log.append(f"t={robot.time:.1f}s found no free spot to move {name} to")


# --- evaluation: composite tasks in cobt eval ------------------------------------------------


@dataclass(frozen=True)
class CompositeEvaluation:
    """How ``cobt eval`` runs a composite task: ``demonstrations`` (skill name, demonstrated task)
    recorded and learned one by one; the goal scene captured from the task's goal arrangement;
    ``reactive_moves`` for :class:`CompositeReactiveHarness`; ``layout_ok`` the dotted path of the
    task's start-layout rule (what a reactive move must keep); ``judge_places``: whether each
    target must also lie within PLACE_TOLERANCE_M of its composed place (kitting: design §10's
    criterion) or the task's own success check alone decides (drawer pick-and-place)."""

    task: str
    demonstrations: tuple[tuple[str, str], ...]
    reactive_moves: tuple[tuple[int, str, str, float], ...]
    layout_ok: str = ""
    judge_places: bool = True

    def layout_rule(self) -> Callable[[dict, str], bool] | None:
        if not self.layout_ok:
            return None
        from importlib import import_module

        module, _, attr = self.layout_ok.rpartition(".")
        return getattr(import_module(module), attr)


COMPOSITE_EVALUATIONS: dict[str, CompositeEvaluation] = {
    # Each piece moved while the hand reaches for it; the tray (the first piece on it, left
    # behind) while the hand reaches for the second; the third piece, just placed, while the hand
    # retreats from it.
    "kitting": CompositeEvaluation(
        "kitting",
        (("kit_cube", "kit_cube"), ("kit_cylinder", "kit_cylinder"), ("kit_block", "kit_block")),
        ((1, "reach", "target", 0.4), (2, "reach", "goal", 0.4), (3, "retreat", "target", 0.5)),
        "cobt.sim.scenes.kitting.layout_ok",
    ),
    # The cube moved while the hand reaches for the drawer's handle and again while it reaches
    # for the cube; the cabinet (drawer open) while the cube is carried to it.
    "drawer_pick_place": CompositeEvaluation(
        "drawer_pick_place",
        (("open_drawer", "drawer"), ("cube_to_tray", "pick_place")),
        ((1, "reach", "cube", 0.4), (2, "reach", "target", 0.4), (2, "transport", "goal", 0.3)),
        "cobt.sim.scenes.drawer_pick_place.layout_ok",
        judge_places=False,  # success: the cube anywhere inside the opened drawer (design §10)
    ),
}


def _composite_trial_job(args) -> TrialResult:
    from .composition import load_composite
    from .knowledge_base import KnowledgeBase

    kb_dir, name, task, seed, reactive = args
    composite = load_composite(KnowledgeBase(kb_dir), name)
    spec = COMPOSITE_EVALUATIONS[task]
    perturb = (CompositeReactiveHarness(composite.skills, task, seed, spec.reactive_moves,
                                        spec.layout_rule()) if reactive else None)
    return run_composite_trial(name, composite.skills, task, seed, perturb=perturb,
                               judge_task=True, judge_places=spec.judge_places)


def evaluate_composite(task: str, trials: int, reactive: int, seed: int, out_dir, jobs: int = 1,
                       progress: Callable[[str], None] = print):
    """Record and learn each single-skill demonstration, capture the goal scene, compose, run
    ``trials`` normal and ``reactive`` reactive composite trials: a
    :class:`cobt.evaluation.TaskResult` whose demonstration time sums the demonstrations and whose
    programming time sums their learning and the composition (no demonstration of the whole)."""
    from pathlib import Path

    from .composition import capture_scene, compose_from_kb, save_composite, save_scene
    from .evaluation import TaskResult, run_trials
    from .knowledge_base import KnowledgeBase
    from .pipeline import learn_file
    from .recorder import record, write_csv

    spec = COMPOSITE_EVALUATIONS[task]
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    kb = KnowledgeBase(out_dir / "kb")
    demo_s = programming = 0.0
    for k, (skill, demo_task) in enumerate(spec.demonstrations):
        rec = record(demo_task, seed=seed + k)  # separate demonstrations, each its own seed
        csv = out_dir / f"{skill}.csv"
        write_csv(rec, csv)
        t0 = time.perf_counter()
        learned = learn_file(csv, skill, kb)
        programming += time.perf_counter() - t0
        demo_s += float(rec.t[-1] - rec.t[0])
        progress(f"{task}: {skill} from one {demo_task} demonstration ({rec.duration:.1f} s), "
                 f"{len(learned.actions)} actions")
    scene = capture_scene(task, seed)
    save_scene(scene, out_dir / "scene.json")
    t0 = time.perf_counter()
    composite = compose_from_kb(scene, task, kb)
    save_composite(kb, composite)
    programming += time.perf_counter() - t0
    progress(f"{task}: composed {', '.join(k.step.skill for k in composite.components)} from "
             f"{out_dir / 'scene.json'} ({composite.timing_s['total'] * 1000:.0f} ms)")
    result = TaskResult(task, demo_time_s=round(demo_s, 2), programming_time_s=round(programming, 3))
    jobs_list = [(str(kb.root), task, task, seed * 1000 + k, False) for k in range(trials)]
    jobs_list += [(str(kb.root), task, task, seed * 1000 + 500 + k, True) for k in range(reactive)]
    run_trials(result, _composite_trial_job, jobs_list, [job[4] for job in jobs_list], kb.root, jobs,
               progress)
    return result
