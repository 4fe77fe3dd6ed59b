"""The robot service: one simulated robot in one task's scene, executing skills on request
(``cobt serve robot --id r1 --task pick_place``).

``<prefix>/robot/<id>/execute`` fetches the skill from the planner over zenoh (planner and robots
share no files), builds the scene, ticks the tree and answers when the tree finishes or is
stopped, with the outcome judged from the physics by the task's success check. A composite
(``cobt compose``) arrives as its goal-adapted component skills and runs as the composite tree,
judged piece by piece (:func:`cobt.sim.trial.composite_success`). While it runs the
robot publishes its status and the live tree on ``<prefix>/robot/<id>/status`` and ``…/tree``
about 10 times a second. One execution at a time; ``stop`` ends it between two ticks.

Given the planner's public key (:mod:`services.signing`) the robot executes only what verifies:
each ``skills/get`` carries a fresh nonce, and an answer that is unsigned, signed by another key,
changed, or signed for another skill or request is refused (error ``unverified``, naming which)
before anything is built. An execute refused before its tree starts leaves the status
``refused`` with the error. Without a key the robot executes whatever answers ``skills/get`` on
its planner prefix.

Long because one run is read top to bottom here — fetch and verify, scene, ticks, the status and
tree streams, the outcome — beside the claim that keeps one process per robot id.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np
import py_trees
import zenoh
from py_trees.common import Status

from cobt.errors import CobtError, ExecutionError, SimulationError
from cobt.executor import RobotWorld, execute
from cobt.knowledge_base import skill_from_record
from cobt.primitives import DMP_DT
from cobt.sim.robot import SimRobot
from cobt.sim.tasks import get_task, sample_placements, success
from cobt.sim.trial import SETTLE_S, composite_success

from . import protocol as p
from . import signing
from .client import call

STATUS_PERIOD_S = 0.1
FETCH_TIMEOUT_S = 10.0
CLAIM_QUIET_S = 0.5
"""A robot starts serving once no new peer has connected for this long (gossip has settled)."""
CLAIM_TIMEOUT_S = 5.0


class _Stopped(Exception):
    """Raised from the tick callback to end an execution that was asked to stop."""


class _Run:
    """One execution: its id, skill and stop flag."""

    def __init__(self, number: int, skill: str):
        self.number = number
        self.skill = skill
        self.stop = threading.Event()
        self.started = False
        """Whether its "starting" status went out: until then nothing has ticked."""


def tree_nodes(root: py_trees.behaviour.Behaviour) -> list[dict[str, Any]]:
    """The live tree as data, in pre-order: each node's ``id`` (its pre-order position),
    ``parent`` (an id; None for the root), ``name``, ``type`` (its class) and ``status``
    (SUCCESS, FAILURE, RUNNING or INVALID)."""
    nodes: list[dict[str, Any]] = []

    def visit(node: py_trees.behaviour.Behaviour, parent: int | None) -> None:
        me = len(nodes)
        nodes.append(
            {
                "id": me,
                "parent": parent,
                "name": node.name,
                "type": type(node).__name__,
                "status": node.status.name,
            }
        )
        for child in node.children:
            visit(child, me)

    visit(root, None)
    return nodes


class RobotService:
    """Serves the robot RPCs of robot ``robot_id`` (task ``task``) on ``session``.

    ``speed``: simulated seconds per wall second (1 = real time, like the real arm; 0 = as fast as
    the simulation goes). ``planner_prefix``: where to fetch skills. ``planner_key``: the planner's
    public key; when given, only verified skills are executed.
    """

    def __init__(
        self,
        session: zenoh.Session,
        robot_id: str,
        task: str,
        prefix: str = "cobt",
        planner_prefix: str | None = None,
        speed: float = 1.0,
        planner_key: signing.PlannerKey | None = None,
    ):
        self.session = session
        self.planner_key = planner_key
        self.id = p.check_id("robot id", robot_id)
        self.spec = get_task(task)
        self.task = task
        self.prefix = p.check_prefix(prefix)
        self.planner_prefix = p.check_prefix(planner_prefix or prefix)
        self.speed = float(speed)
        self.base = p.robot_key(self.prefix, self.id)
        self._lock = threading.Lock()
        self._run: _Run | None = None
        self._runs = 0
        self._last_status: dict[str, Any] = self._message(state="idle")
        self._handlers = {
            "ping": self._ping,
            "execute": self._execute,
            "stop": self._stop,
            "status": self._status,
        }
        assert set(self._handlers) == set(p.ROBOT_METHODS)
        self._entities: list = []
        self._status_pub: zenoh.Publisher | None = None
        self._tree_pub: zenoh.Publisher | None = None

    # -- lifecycle -------------------------------------------------------------------------------
    def start(self) -> None:
        self._status_pub = self.session.declare_publisher(
            f"{self.base}/{p.STATUS}", encoding="application/json"
        )
        self._tree_pub = self.session.declare_publisher(
            f"{self.base}/{p.TREE}", encoding="application/json"
        )
        queryable = self.session.declare_queryable(
            f"{self.base}/**", zenoh.handlers.Callback(self._on_query, indirect=False)
        )
        token = self.session.liveliness().declare_token(f"{self.base}/{p.ALIVE}")
        self._entities = [token, queryable, self._status_pub, self._tree_pub]

    def close(self) -> None:
        with self._lock:
            if self._run is not None:
                self._run.stop.set()
        for entity in self._entities:
            entity.undeclare()
        self._entities = []

    def _on_query(self, query: zenoh.Query) -> None:
        key = str(query.key_expr)
        if key == f"{self.base}/execute":
            # The answer comes when the tree finishes: serve it on its own thread so that stop,
            # status and ping stay answerable meanwhile.
            threading.Thread(
                target=p.answer,
                args=(query, self.base, p.ROBOT_METHODS, self._serve, key),
                name=f"execute-{self.id}",
                daemon=True,
            ).start()
        else:
            p.answer(query, self.base, p.ROBOT_METHODS, self._serve, key)

    def _serve(self, request: p.Request) -> Any:
        return self._handlers[request.method](request.args)

    # -- methods ---------------------------------------------------------------------------------
    def _ping(self, args: dict) -> dict:
        with self._lock:
            run = self._run
        return {
            "service": p.ROBOT,
            "task": self.task,
            "protocol": p.VERSION,
            "busy": run is not None,
            "planner_key": self.planner_key.fingerprint if self.planner_key else None,
            **self._run_fields(run),
        }

    def _run_fields(self, run: _Run | None) -> dict:
        """The robot and what it is executing (``run``, ``skill``; None when idle)."""
        return {
            "robot": self.id,
            "run": run.number if run else None,
            "skill": run.skill if run else None,
        }

    def _status(self, args: dict) -> dict:
        with self._lock:
            return dict(self._last_status)

    def _stop(self, args: dict) -> dict:
        with self._lock:
            run = self._run
            if run is not None:
                run.stop.set()
        return {"stopping": run is not None, **self._run_fields(run)}

    def _execute(self, args: dict) -> dict:
        with self._lock:
            if self._run is not None:
                raise p.RequestError(
                    p.BUSY,
                    f"robot {self.id} is executing skill {self._run.skill!r} (run "
                    f"{self._run.number}); stop it first ({self.base}/stop)",
                )
            self._runs += 1
            run = self._run = _Run(self._runs, args["skill"])
        try:
            return self._execute_run(run, args)
        except CobtError as exc:
            if not run.started:
                self._refused(run, exc)
            raise
        finally:
            with self._lock:
                self._run = None

    def _refused(self, run: _Run, exc: CobtError) -> None:
        """Publish that ``run`` was refused before anything ran, with the error it answers."""
        code = p.error_code(exc)
        message = self._message("refused", run, run.skill)
        message["error"] = {"code": code, "message": str(exc)}
        with self._lock:
            self._last_status = message
        if self._status_pub is not None:
            self._put(self._status_pub, message)

    def _fetch(self, name: str) -> tuple[str, list, signing.Verified | None]:
        """``(kind, skills, verified)``: one skill, or a composite's goal-adapted component
        skills; ``verified`` (None without a planner key) what the planner's signature vouches
        for."""
        key = p.planner_key(self.planner_prefix, "skills/get")
        request = {"name": name}
        if self.planner_key is not None:
            request["nonce"] = signing.new_nonce()
        try:
            record = call(self.session, key, request, FETCH_TIMEOUT_S)
        except p.RemoteError:
            raise  # the planner's own answer (not_found, ...) goes back as it is
        except p.ServiceError as exc:
            raise p.RequestError(
                p.PLANNER_UNREACHABLE,
                f"cannot fetch skill {name!r} from the planner ({key}): {exc.message}",
            ) from None
        verified = None
        if self.planner_key is not None:  # before anything of the answer is read
            verified = signing.verify(
                record, self.planner_key, self.planner_prefix, name, request["nonce"], key
            )
        if isinstance(record, dict) and record.get("kind") == p.COMPOSITE:
            components = record.get("components")
            if not isinstance(components, list) or not components:
                raise p.ServiceError(p.BAD_REPLY, f"composite {name!r}: no component skills")
            skills = [p.decode_skill(c, skill_from_record) for c in components]
            return p.COMPOSITE, skills, verified
        return p.SKILL, [p.decode_skill(record, skill_from_record)], verified

    def _execute_run(self, run: _Run, args: dict) -> dict:
        placements = p.check_placements(args["placements"]) if "placements" in args else None
        name = args["skill"]
        kind, skills, verified = self._fetch(name)
        for skill in skills:
            if skill.conflicted and not args["force"]:
                kinds = ", ".join(sorted({c.kind for c in skill.conflicts}))
                raise p.RequestError(
                    p.CONFLICTED,
                    f"skill {skill.name!r} has conflicts ({kinds}); "
                    "its tree may loop: re-learn it, or pass force=true",
                )
        if placements is None:
            placements = sample_placements(
                self.task, np.random.default_rng(args["seed"]), reverse=args["reverse"]
            )
        try:
            robot = SimRobot(task=self.task, placements=placements, seed=args["seed"])
        except SimulationError as exc:
            if "placements" not in args:
                raise
            raise p.RequestError(p.BAD_REQUEST, f"args.placements: {exc}") from None
        world = RobotWorld(robot, skills)  # also checks that the scene has the skills' objects
        conditions = {
            s.name: sorted(
                {(v, x) for a in s.actions for d in (a.pre, a.eff) for v, x in d.items()}
            )
            for s in skills
        }
        # a composite's subtree k is named "k. <skill>: <target> -> <goal>" (cobt.tree)
        subtrees = {f"{i}. {s.name}: ": s.name for i, s in enumerate(skills, start=1)}

        def component(root) -> str:
            """The skill whose subtree is running (a composite's first component before)."""
            node = root.tip() if root is not None and kind == p.COMPOSITE else None
            while node is not None:
                for head, skill_name in subtrees.items():
                    if node.name.startswith(head):
                        return skill_name
                node = node.parent
            return skills[0].name

        wall0 = time.perf_counter()
        sim0 = robot.time
        last = [-1.0]
        count = [0]
        tree: list[py_trees.behaviour.Behaviour] = []

        def publish(ticks: int, root, state: str, extra: dict | None = None) -> None:
            active = component(root)
            message = self._message(
                state, run, name, ticks, robot, world, conditions[active], root, active
            )
            if kind == p.COMPOSITE:
                message["component"] = active
            if extra:
                message.update(extra)
            with self._lock:
                self._last_status = message
            self._put(self._status_pub, message)
            if root is not None:
                self._put(
                    self._tree_pub,
                    {
                        "version": p.VERSION,
                        "robot": self.id,
                        "run": run.number,
                        "skill": name,
                        "ticks": ticks,
                        "sim_time_s": round(robot.time - sim0, 3),
                        "unicode": py_trees.display.unicode_tree(root, show_status=True),
                        "ascii": py_trees.display.ascii_tree(root, show_status=True),
                        "nodes": tree_nodes(root),
                    },
                )

        def on_tick(ticks: int, root) -> None:
            if not tree:
                tree.append(root)
            count[0] = ticks
            if run.stop.is_set():
                raise _Stopped
            if self.speed > 0:
                ahead = (robot.time - sim0) / self.speed - (time.perf_counter() - wall0)
                if ahead > 0:
                    run.stop.wait(ahead)
            now = time.perf_counter()
            if now - last[0] >= STATUS_PERIOD_S:
                last[0] = now
                publish(ticks, root, "running")

        run.started = True
        publish(0, None, "starting", {"placements": {k: list(v) for k, v in placements.items()}})
        stopped = False
        try:
            status, ticks, tip = execute(
                robot,
                skills,
                name if kind == p.COMPOSITE else None,
                args.get("max_time_s"),
                on_tick=on_tick,
            )
        except _Stopped:
            stopped = True
            root = tree[0]
            tip_node = root.tip()
            tip = tip_node.name if tip_node is not None else ""
            root.stop(Status.INVALID)
            ticks, status = count[0], Status.INVALID
        if stopped:
            robot.command(robot.ee_pose(), None)  # hold where it is
        else:
            robot.command(None, None)
        for _ in range(int(SETTLE_S / DMP_DT)):
            robot.step(int(round(DMP_DT / robot.dt)))
        ok, why = (
            composite_success(robot, skills) if kind == p.COMPOSITE else success(robot, self.task)
        )
        if stopped:
            outcome = "stopped"
            why = f"stopped while running '{tip}' ({why})"
        elif status != Status.SUCCESS:
            outcome, ok = "timeout", False
            why = f"timeout: the tree was still running '{tip}' after {robot.time:.1f} s ({why})"
        else:
            outcome = "success" if ok else "failure"
        result = {
            "robot": self.id,
            "task": self.task,
            "skill": name,
            "kind": kind,
            "run": run.number,
            "outcome": outcome,
            "success": bool(ok) and outcome == "success",
            "reason": why,
            "tip": tip,
            "ticks": ticks,
            "sim_time_s": round(robot.time - sim0, 3),
            "wall_time_s": round(time.perf_counter() - wall0, 3),
            "seed": args["seed"],
            "placements": {k: list(v) for k, v in placements.items()},
            "verified": verified.as_dict() if verified is not None else None,
        }
        publish(ticks, tree[0] if tree else None, "finished", {"outcome": result})
        return result

    # -- status messages -------------------------------------------------------------------------
    def _put(self, publisher, message: dict) -> None:
        import json

        try:
            publisher.put(json.dumps(message, allow_nan=False))
        except (zenoh.ZError, ValueError) as exc:
            p.log.warning("robot %s: could not publish: %s", self.id, exc)

    def _message(
        self,
        state: str,
        run: _Run | None = None,
        skill: str | None = None,
        ticks: int = 0,
        robot=None,
        world=None,
        conditions=(),
        root=None,
        component: str | None = None,
    ) -> dict:
        """A status message; ``grounded`` and ``conditions`` are those of skill ``component``
        (the executed skill, or the running component of a composite)."""

        message: dict[str, Any] = {
            "version": p.VERSION,
            "robot": self.id,
            "task": self.task,
            "state": state,
            "run": run.number if run else None,
            "skill": skill,
            "ticks": ticks,
            "time": round(time.time(), 3),
        }
        if robot is not None:
            ee = robot.ee_pose()
            grounded = world.state(component or skill)
            tip = root.tip() if root is not None else None
            message.update(
                {
                    "sim_time_s": round(robot.time, 3),
                    "running": tip.name if tip is not None else None,
                    "grounded": grounded.as_dict(),
                    "conditions": {
                        f"{v}={x}": world.skills[component or skill].satisfies(grounded, v, x)
                        for v, x in conditions
                    },
                    "ee_pose": {
                        "position": [round(float(c), 5) for c in ee.position],
                        "quaternion": [round(float(c), 5) for c in ee.quaternion],
                    },
                    "gripper": round(float(robot.gripper()), 4),
                }
            )
        return message


class _Claim:
    """This process's claim on a robot id: a liveliness token ``<base>/claim/<start>-<zid>``.

    Two processes started with the same id both see each other's claims as soon as zenoh connects
    them, whatever the order of discovery; the later claim (start time in ns, then zenoh id)
    loses. A peer learns of the other peers by gossip a little after its session opens, so the
    check is not a single lookup: the claim is watched for the whole life of the service.
    """

    def __init__(self, session: zenoh.Session, base: str, on_lost):
        self.mine = f"{time.time_ns():016x}-{session.zid()}"
        self.rival: str | None = None
        self._on_lost = on_lost
        self._lock = threading.Lock()
        self._sub = session.liveliness().declare_subscriber(
            f"{base}/claim/*",
            zenoh.handlers.Callback(self._on_sample, indirect=False),
            history=True,
        )
        self._token = session.liveliness().declare_token(f"{base}/claim/{self.mine}")

    def _on_sample(self, sample: zenoh.Sample) -> None:
        other = str(sample.key_expr).rsplit("/", 1)[-1]
        if sample.kind != zenoh.SampleKind.PUT or other >= self.mine:
            return
        with self._lock:
            first = self.rival is None
            self.rival = self.rival or other
        if first:
            self._on_lost()

    @property
    def lost(self) -> bool:
        with self._lock:
            return self.rival is not None

    def close(self) -> None:
        for entity in (self._token, self._sub):
            try:
                entity.undeclare()
            except zenoh.ZError:
                pass


def _settle(
    session: zenoh.Session, lost: threading.Event, quiet_s: float, timeout_s: float
) -> None:
    """Wait until no new zenoh peer has connected for ``quiet_s`` (peers met by gossip have had
    the time to declare their tokens), at most ``timeout_s``, or until ``lost`` is set."""
    deadline = time.monotonic() + timeout_s
    peers = set(map(str, session.info.peers_zid()))
    quiet_until = time.monotonic() + quiet_s
    while not lost.wait(0.05):
        now = time.monotonic()
        current = set(map(str, session.info.peers_zid()))
        if current != peers:
            peers, quiet_until = current, now + quiet_s
        if now >= quiet_until or now >= deadline:
            return


def run(
    session: zenoh.Session,
    robot_id: str,
    task: str,
    prefix: str,
    planner_prefix: str | None,
    speed: float,
    stop: threading.Event,
    planner_key: signing.PlannerKey | None = None,
) -> None:
    """Serve until ``stop`` is set; refuses to start, or stops, when another process serves
    robot ``robot_id`` on ``prefix`` (the one started first keeps the id). ``planner_key``:
    execute only skills the planner signed."""
    base = p.robot_key(p.check_prefix(prefix), p.check_id("robot id", robot_id))
    lost = threading.Event()

    def on_lost() -> None:
        lost.set()
        stop.set()

    claim = _Claim(session, base, on_lost)
    service = None
    try:
        _settle(session, lost, CLAIM_QUIET_S, CLAIM_TIMEOUT_S)
        if not lost.is_set():
            service = RobotService(
                session, robot_id, task, prefix, planner_prefix, speed, planner_key
            )
            service.start()
            stop.wait()
    finally:
        if service is not None:
            service.close()
        claim.close()
    if lost.is_set():
        raise ExecutionError(
            f"a robot {robot_id!r} is already serving on prefix {prefix!r} (its claim "
            f"{base}/claim/{claim.rival} is older than this one's); choose another --id"
        )
