"""BehaviorTree.CPP v4 (design §6): the tree exported as XML, run in the real engine, imported back.

The engine is BT.CPP 4 through its Python bindings, behaviortreepy. Those bindings register Python
nodes without ports, and BT.CPP refuses an XML attribute its node type does not declare, so a
custom ``<Condition ID="StateIs" variable="g" value="close"/>`` cannot load. The export therefore
uses BT.CPP's own nodes wherever they express a leaf exactly, and one SubTree for the actions:

=========================  ==================================================================
tree leaf (cobt.tree)      BT.CPP v4 XML
=========================  ==================================================================
condition ``g=close``      ``<ScriptCondition code="g == 'close'"/>`` over blackboard entry ``g``
condition ``o=near``       ``<ScriptCondition code="o == 'near' || o == 'on_goal'"/>`` (on_goal
                           entails near, :func:`cobt.tree.satisfies`)
action k completed         ``<ScriptCondition code="done_3"/>`` over the bool entry ``done_3``
action k                   ``<SubTree ID="RunPrimitive" skill=… action="3" relative_object=…/>``
=========================  ==================================================================

The blackboard entries ``g``, ``o``, ``e`` hold the skill's grounded state (``World.state``),
written before every tick ("" when unknown); ``done_k`` is written by action k's leaf the moment
it starts (false) or completes (true), as :class:`cobt.tree.TreeMemory` is. ``RunPrimitive`` is a
subtree whose ports are declared (in ``<TreeNodesModel>`` for Groot2, and by BT.CPP itself, which
copies a SubTree's literal attributes into the subtree's blackboard); its body is the one custom
leaf, ``PrimitiveStep``, which reads ``skill`` and ``action`` from that blackboard and runs
:class:`cobt.tree.Action` (one DMP step per tick). A composite tree's own leaves become
``Script``/``ScriptCondition`` over ``<skill>_finished``, and every entry is prefixed with the
skill's name (``cube_to_tray_g``) when a tree holds several skills.

Control nodes map one to one: a memoryless Selector is ``ReactiveFallback``, a memoryless
Sequence ``ReactiveSequence``, Parallel[SuccessOnAll] ``Parallel success_count="-1"
failure_count="1"`` (all children; robust to a child being deleted in an editor).

Long because export, the engine run and the import of an edited tree share one mapping between py_trees nodes and BT.CPP XML, which must stay in one place.
"""

from __future__ import annotations

import re
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from datetime import datetime, timezone
from xml.parsers import expat
from xml.sax.saxutils import quoteattr

import py_trees
from py_trees.common import ParallelPolicy, Status

from .errors import BtcppError, TreeImportError
from .executor import RobotWorld
from .grounding import VALUES, VARIABLES
from .primitives import DMP_DT, cartesian_dmp
from .skill import Skill, TreeSpec
from .tree import (
    Action,
    Completed,
    Condition,
    MarkSkill,
    SkillCompleted,
    TreeMemory,
    World,
    build_tree,
)

RUN_PRIMITIVE = (
    "RunPrimitive"  # the subtree an action is, with ports skill, action, relative_object
)
PRIMITIVE_STEP = "PrimitiveStep"  # its body: the one custom leaf, registered from Python
GROOT_PORT = 1667  # Groot2's default monitoring port (BT.CPP's Groot2Publisher)
GROOT_PROBE_S = (
    10.0  # seconds a trial publisher may take to start and stop before it counts as hung
)
# behaviortreepy 0.1.4's Groot2Publisher hangs in its destructor, about every other time, when it is
# destroyed within ~0.1 s of being made (measured: 5 of 8 at once, 0 of 28 after 0.3–3 s alive), so
# a publisher is kept alive at least this long (wall-clock seconds).
GROOT_MIN_LIFE_S = 1.0


# -- export ----------------------------------------------------------------------------------------


def _key_prefixes(root: py_trees.behaviour.Behaviour) -> dict[str, str]:
    """Blackboard key prefix of each skill in the tree: "" for a single skill, else ``<skill>_``."""
    skills = []
    for node in root.iterate():
        skill = getattr(node, "skill", None) or (
            node.key[0] if isinstance(node, Completed) else None
        )
        if skill is not None and skill not in skills:
            skills.append(skill)
    return key_prefixes(skills)


def key_prefixes(skills: Sequence[str]) -> dict[str, str]:
    """Blackboard key prefix of each named skill: "" for one, else ``<skill>_`` (a script
    identifier: '-' becomes '_')."""
    if len(skills) <= 1:
        return {s: "" for s in skills}
    prefix = {s: re.sub(r"\W", "_", s) + "_" for s in skills}
    if len(set(prefix.values())) < len(prefix):
        raise BtcppError(
            f"skills {', '.join(skills)} would share blackboard entries in BT.CPP "
            "(names differing only in '-' and '_'); rename one"
        )
    return prefix


def condition_code(variable: str, value: str, prefix: str = "") -> str:
    """The BT.CPP script of condition ``variable=value`` over the blackboard entry of the variable."""
    key = prefix + variable
    if variable == "o" and value == "near":
        return f"{key} == 'near' || {key} == 'on_goal'"
    return f"{key} == '{value}'"


def completed_key(index: int, prefix: str = "") -> str:
    """The bool blackboard entry saying action ``index`` has completed since it was last started."""
    return f"{prefix}done_{index}"


def to_xml(root: py_trees.behaviour.Behaviour, tree_id: str) -> str:
    """BehaviorTree.CPP v4 XML of a py_trees tree built by :func:`cobt.tree.build_tree` (or a
    composite tree), with a ``<TreeNodesModel>`` declaring its custom node types and their ports;
    BT.CPP 4 loads it as it is (:func:`load`) and Groot2 opens it."""
    prefix = _key_prefixes(root)
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<root BTCPP_format="4" main_tree_to_execute={quoteattr(tree_id)}>',
        f"  <BehaviorTree ID={quoteattr(tree_id)}>",
    ]

    def leaf(pad: str, tag: str, name: str, **attrs: str) -> None:
        extra = "".join(f" {k}={quoteattr(v)}" for k, v in attrs.items())
        lines.append(f"{pad}<{tag} name={quoteattr(name)}{extra}/>")

    def emit(node: py_trees.behaviour.Behaviour, depth: int) -> None:
        pad = "  " * depth
        if isinstance(node, Condition):
            leaf(
                pad,
                "ScriptCondition",
                node.name,
                code=condition_code(node.variable, node.value, prefix[node.skill]),
            )
            return
        if isinstance(node, Completed):
            skill, index = node.key
            leaf(pad, "ScriptCondition", node.name, code=completed_key(index, prefix[skill]))
            return
        if isinstance(node, Action):
            leaf(
                pad,
                "SubTree",
                node.name,
                ID=RUN_PRIMITIVE,
                skill=node.skill,
                action=str(node.action.index),
                relative_object=node.action.primitive.relative_object,
            )
            return
        if isinstance(node, SkillCompleted):
            leaf(pad, "ScriptCondition", node.name, code=f"{prefix[node.skill]}finished")
            return
        if isinstance(node, MarkSkill):
            flag = "true" if node.completed else "false"
            leaf(pad, "Script", node.name, code=f"{prefix[node.skill]}finished := {flag}")
            return
        if isinstance(node, py_trees.composites.Parallel):
            if not isinstance(node.policy, ParallelPolicy.SuccessOnAll):
                raise BtcppError(
                    f"parallel {node.name!r} has policy {type(node.policy).__name__}; "
                    "the export supports SuccessOnAll only"
                )
            open_ = (
                f'{pad}<Parallel name={quoteattr(node.name)} success_count="-1" failure_count="1">'
            )
            tag = "Parallel"
        elif isinstance(node, (py_trees.composites.Selector, py_trees.composites.Sequence)):
            base = "Fallback" if isinstance(node, py_trees.composites.Selector) else "Sequence"
            tag = base if node.memory else "Reactive" + base
            open_ = f"{pad}<{tag} name={quoteattr(node.name)}>"
        else:
            raise BtcppError(
                f"node {node.name!r} of type {type(node).__name__} has no BT.CPP "
                "equivalent; known: Condition, Completed, Action, composite leaves, "
                "Selector, Sequence, Parallel"
            )
        lines.append(open_)
        for child in node.children:
            emit(child, depth + 1)
        lines.append(f"{pad}</{tag}>")

    emit(root, 2)
    lines += [
        "  </BehaviorTree>",
        f'  <BehaviorTree ID="{RUN_PRIMITIVE}">',
        f'    <Action ID="{PRIMITIVE_STEP}" name="primitive step"/>',
        "  </BehaviorTree>",
        "  <TreeNodesModel>",
        f'    <SubTree ID="{RUN_PRIMITIVE}">',
        '      <input_port name="skill" type="std::string">the skill whose action runs</input_port>',
        '      <input_port name="action" type="unsigned">the action\'s index, 1..K</input_port>',
        '      <input_port name="relative_object" type="std::string">the object its goal is '
        "relative to (informative: the primitive fixes it)</input_port>",
        "    </SubTree>",
        f'    <Action ID="{PRIMITIVE_STEP}"/>',
        "  </TreeNodesModel>",
        "</root>",
        "",
    ]
    return "\n".join(lines)


# -- the engine ------------------------------------------------------------------------------------


def available() -> bool:
    """Whether BehaviorTree.CPP's bindings (behaviortreepy) import."""
    try:
        import behaviortreepy  # noqa: F401
    except ImportError:
        return False
    return True


def _bindings():
    try:
        import behaviortreepy
    except ImportError as exc:
        raise BtcppError(
            f"BehaviorTree.CPP is not available: behaviortreepy does not import ({exc}); "
            "install it with `pip install 'behaviortreepy>=0.1.4,<0.2'`"
        ) from None
    return behaviortreepy


def load(xml: str, register: Callable | None = None):
    """The BT.CPP tree of ``xml`` (a ``behaviortreepy.Tree``); ``register(factory)`` registers the
    PrimitiveStep leaf, else a stand-in that fails (enough to check that a tree loads)."""
    bt = _bindings()
    factory = bt.BehaviorTreeFactory()
    if register is not None:
        register(factory)
    else:
        factory.register_simple_stateful_action(
            PRIMITIVE_STEP, lambda n: bt.NodeStatus.FAILURE, lambda n: bt.NodeStatus.FAILURE
        )
    try:
        return factory.create_tree_from_text(xml)
    except RuntimeError as exc:
        raise BtcppError(f"BehaviorTree.CPP refused the tree: {exc}") from None


@dataclass
class _Tip:
    """What :meth:`py_trees.behaviour.Behaviour.tip` gives a tick hook: the node's ``name``."""

    name: str


class BtcppTree:
    """A BT.CPP tree ticked against a world: the grounded states go onto the blackboard before each
    tick, the PrimitiveStep leaves run :class:`cobt.tree.Action`. Tick hooks get this object in
    place of a py_trees root: ``tip()`` names the action leaf ticked last, ``status`` the root's."""

    def __init__(self, xml: str, skills: Sequence[Skill], world: World):
        self.bt = _bindings()
        self.skills = {s.name: s for s in skills}
        self.world = world
        self.memory = TreeMemory()
        self.leaves: dict[int, Action] = {}
        self.status = Status.INVALID
        self._error: BaseException | None = None
        self._tip = ""
        self.tree = load(xml, self._register)
        self.name = self.tree.root_node().name()
        self.blackboard = self.tree.root_blackboard()
        self.prefix = key_prefixes([s.name for s in skills])
        for s in skills:
            for a in s.actions:
                self.blackboard.set_bool(completed_key(a.index, self.prefix[s.name]), False)
            self.blackboard.set_bool(self.prefix[s.name] + "finished", False)

    def _register(self, factory) -> None:
        factory.register_simple_stateful_action(
            PRIMITIVE_STEP, self._on_start, self._on_running, self._on_halted
        )

    def _leaf(self, node) -> Action:
        leaf = self.leaves.get(node.uid())
        if leaf is None:
            bb = node.config().blackboard
            skill, index = bb.get_string("skill"), bb.get_string("action")
            s = self.skills.get(skill)
            actions = {str(a.index): a for a in s.actions} if s is not None else {}
            if index not in actions:
                raise BtcppError(
                    f"{RUN_PRIMITIVE} {node.full_path()!r} asks for action {index!r} of skill "
                    f"{skill!r}; the skills run are {', '.join(self.skills)}"
                    + (f", whose actions are {', '.join(actions)}" if actions else "")
                )
            leaf = Action(skill, actions[index], self.memory)
            leaf.setup(world=self.world)
            self.leaves[node.uid()] = leaf
        return leaf

    def _step(self, node, start: bool):
        try:
            leaf = self._leaf(node)
            if start:
                leaf.initialise()
            status = leaf.update()
            self._tip = leaf.name
            done = self.memory.completed.get((leaf.skill, leaf.action.index), False)
            self.blackboard.set_bool(
                completed_key(leaf.action.index, self.prefix[leaf.skill]), done
            )
        except Exception as exc:  # raised again after the tick: BT.CPP cannot carry it through C++
            self._error = exc
            return self.bt.NodeStatus.FAILURE
        ok = {
            Status.SUCCESS: self.bt.NodeStatus.SUCCESS,
            Status.RUNNING: self.bt.NodeStatus.RUNNING,
        }
        return ok.get(status, self.bt.NodeStatus.FAILURE)

    def _on_start(self, node):
        return self._step(node, start=True)

    def _on_running(self, node):
        return self._step(node, start=False)

    def _on_halted(self, node) -> None:
        leaf = self.leaves.get(node.uid())
        if leaf is not None:
            leaf.terminate(Status.INVALID)

    def tick(self) -> Status:
        """One tick: the grounded states of every skill onto the blackboard, then the tree."""
        for name, p in self.prefix.items():
            state = self.world.state(name)
            for v in VARIABLES:
                self.blackboard.set_string(p + v, state.value(v) or "")
        self._tip = ""
        result = self.tree.tick_exactly_once()
        if self._error is not None:
            error, self._error = self._error, None
            raise error
        self.status = {
            self.bt.NodeStatus.SUCCESS: Status.SUCCESS,
            self.bt.NodeStatus.FAILURE: Status.FAILURE,
            self.bt.NodeStatus.RUNNING: Status.RUNNING,
        }.get(result, Status.INVALID)
        return self.status

    def tip(self) -> _Tip:
        return _Tip(self._tip or self.name)

    def halt(self) -> None:
        self.tree.halt_tree()


def run_in_btcpp(
    skills: Sequence[Skill],
    robot,
    limit_s: float,
    xml: str | None = None,
    on_tick: Callable[[int, BtcppTree], None] | None = None,
    groot_port: int | None = None,
) -> tuple[Status, int, str]:
    """Tick the BT.CPP tree of ``xml`` (default: the exported tree of the one skill) against
    ``robot`` every DMP_DT until it succeeds or ``limit_s`` simulated seconds pass, the servo
    stepping between ticks; returns what :func:`cobt.executor.run_tree` does: the final status,
    the number of ticks and the name of the action running at the end. ``groot_port``: publish
    the tree to Groot2 there (check first with :func:`probe_groot`, which notices a hang)."""
    if xml is None:
        if len(skills) != 1:
            raise BtcppError(f"{len(skills)} skills given and no XML: pass the XML of their tree")
        xml = to_xml(build_tree(skills[0]), skills[0].name)
    world = RobotWorld(robot, list(skills))
    tree = BtcppTree(xml, skills, world)
    cartesian_dmp()  # the primitives' library loaded before the first tick, as connect does
    publisher = None
    if groot_port is not None:
        try:
            publisher = tree.bt.Groot2Publisher(tree.tree, groot_port)
        except (RuntimeError, AttributeError) as exc:
            raise BtcppError(
                f"the Groot2 publisher cannot start on port {groot_port}: {exc}"
            ) from None
        born = time.monotonic()
    steps = max(1, int(round(DMP_DT / robot.dt)))
    t0 = robot.time
    ticks = 0
    status = Status.RUNNING
    try:
        while robot.time - t0 < limit_s:
            status = tree.tick()
            ticks += 1
            if on_tick is not None:
                on_tick(ticks, tree)
            if status == Status.SUCCESS:
                break
            robot.step(steps)
        return status, ticks, tree.tip().name
    finally:
        tree.halt()
        if publisher is not None:
            time.sleep(max(0.0, GROOT_MIN_LIFE_S - (time.monotonic() - born)))
            del publisher


_PROBE = """
import sys, time, behaviortreepy as bt
f = bt.BehaviorTreeFactory()
f.register_simple_condition("Probe", lambda n: bt.NodeStatus.SUCCESS)
t = f.create_tree_from_text('<root BTCPP_format="4"><BehaviorTree ID="P"><Condition ID="Probe"/>'
                            '</BehaviorTree></root>')
p = bt.Groot2Publisher(t, int(sys.argv[1]))
t0 = time.monotonic()
while time.monotonic() - t0 < float(sys.argv[2]):
    t.tick_exactly_once()
    time.sleep(0.01)
del p
"""


def probe_groot(port: int = GROOT_PORT, timeout_s: float = GROOT_PROBE_S) -> str | None:
    """Start and stop behaviortreepy's Groot2 publisher on ``port`` in a child process: None when
    it works, else why not (it hung for ``timeout_s`` seconds, the port is taken, no bindings).
    A child process, because a publisher that hangs inside the bindings would hang the run; the
    child keeps its publisher GROOT_MIN_LIFE_S alive, as a run does."""
    try:
        r = subprocess.run(
            [sys.executable, "-c", _PROBE, str(port), str(GROOT_MIN_LIFE_S)],
            capture_output=True,
            text=True,
            timeout=timeout_s,
        )
    except subprocess.TimeoutExpired:
        return (
            f"behaviortreepy's Groot2 publisher did not start and stop on port {port} within "
            f"{timeout_s:.0f} s (it hangs)"
        )
    if r.returncode != 0:
        lines = (r.stderr or r.stdout).strip().splitlines()
        return f"behaviortreepy's Groot2 publisher failed on port {port}: {lines[-1] if lines else r.returncode}"
    return None


# -- import ----------------------------------------------------------------------------------------


@dataclass
class _Element:
    tag: str
    attrs: dict[str, str]
    line: int
    children: list[_Element]


def _parse(text: str, source: str) -> _Element:
    """The XML's elements with their line numbers (expat reports them; ElementTree does not)."""
    parser = expat.ParserCreate()
    stack: list[_Element] = []
    top: list[_Element] = []

    def start(tag, attrs):
        e = _Element(tag, dict(attrs), parser.CurrentLineNumber, [])
        (stack[-1].children if stack else top).append(e)
        stack.append(e)

    parser.StartElementHandler = start
    parser.EndElementHandler = lambda tag: stack.pop()
    try:
        parser.Parse(text, True)
    except expat.ExpatError as exc:
        raise TreeImportError(
            f"{source}:{exc.lineno}: not well-formed XML: {expat.ErrorString(exc.code)}"
        ) from None
    return top[0]


_COMPOSITES = {
    "ReactiveFallback": "fallback",
    "ReactiveSequence": "sequence",
    "Parallel": "parallel",
}
_NAME_ATTRS = {"name", "_description"}
_SCRIPT = re.compile(r"^\s*(\w+)\s*==\s*(['\"])(\w+)\2\s*$")
_DONE = re.compile(r"^\s*done_(\d+)\s*(==\s*true\s*)?$")


def _node_type(e: _Element) -> str:
    """The node type of an element: its tag, or the ID of a generic <Action ID=…> form."""
    if e.tag in ("Action", "Condition", "Control", "Decorator") and "ID" in e.attrs:
        return e.attrs["ID"]
    return e.tag


def import_tree(skill: Skill, text: str, source: str = "<xml>") -> TreeSpec:
    """The tree structure of an edited BT.CPP v4 XML (Groot2 or a text editor), checked against
    ``skill``: every node type one the export writes, every condition a ``variable=value`` of the
    skill's domain (design §4), every action one of the skill's, every control node with children
    and every leaf without. Raises TreeImportError naming ``source``, the line and the reason."""
    root = _parse(text, source)

    def refuse(e: _Element, why: str) -> TreeImportError:
        return TreeImportError(f"{source}:{e.line}: <{e.tag}>: {why}")

    if root.tag != "root":
        raise refuse(root, 'the document element must be <root BTCPP_format="4">')
    if root.attrs.get("BTCPP_format", "4") != "4":
        raise refuse(root, f"BTCPP_format={root.attrs['BTCPP_format']!r}; only format 4 is read")
    trees = [e for e in root.children if e.tag == "BehaviorTree"]
    main_id = root.attrs.get("main_tree_to_execute")
    mains = (
        [e for e in trees if e.attrs.get("ID") == main_id]
        if main_id
        else [e for e in trees if e.attrs.get("ID") != RUN_PRIMITIVE]
    )
    if len(mains) != 1:
        ids = ", ".join(repr(e.attrs.get("ID")) for e in trees) or "none"
        raise refuse(
            root,
            f"cannot tell the tree to run: main_tree_to_execute={main_id!r}, "
            f"BehaviorTree IDs {ids}",
        )
    for e in trees:
        if e.attrs.get("ID") == RUN_PRIMITIVE:
            body = [_node_type(c) for c in e.children]
            if body != [PRIMITIVE_STEP] or e.children[0].children:
                raise refuse(
                    e,
                    f"the {RUN_PRIMITIVE} subtree must hold exactly one "
                    f'<Action ID="{PRIMITIVE_STEP}"/>, it holds {body}',
                )
    main = mains[0]
    if len(main.children) != 1:
        raise refuse(
            main, f"a BehaviorTree holds exactly one root node, this one {len(main.children)}"
        )
    actions = {a.index: a for a in skill.actions}
    domain = ", ".join(f"{v}={x}" for v in VARIABLES for x in VALUES[v])

    def check_attrs(e: _Element, allowed: set[str]) -> None:
        extra = sorted(set(e.attrs) - allowed - _NAME_ATTRS - {"ID"})
        if extra:
            raise refuse(
                e,
                f"attribute(s) {', '.join(extra)} are not read for {_node_type(e)}; "
                f"allowed: {', '.join(sorted(allowed | _NAME_ATTRS))}",
            )

    def condition(e: _Element) -> TreeSpec:
        code = e.attrs.get("code", "")
        name = e.attrs.get("name", "")
        m = _DONE.match(code)
        if m:
            index = int(m.group(1))
            if index not in actions:
                raise refuse(
                    e,
                    f"{code!r} refers to action {index}; {skill.name!r} has actions "
                    f"{', '.join(map(str, actions))}",
                )
            return TreeSpec("completed", name, action=index)
        terms = [_SCRIPT.match(t) for t in code.split("||")]
        if not code or not all(terms):
            raise refuse(
                e,
                f"code {code!r} is not a condition the tree can check; write "
                "\"V == 'X'\" for a condition V=X of the domain, \"o == 'near' || "
                'o == \'on_goal\'" for o=near, or "done_K" for action K completed',
            )
        pairs = [(m.group(1), m.group(3)) for m in terms if m is not None]
        if pairs == [("o", "near"), ("o", "on_goal")]:
            return TreeSpec("condition", name, variable="o", value="near")
        if len(pairs) != 1 or pairs[0] == ("o", "near"):
            hint = (
                " (o=on_goal entails o=near: write \"o == 'near' || o == 'on_goal'\")"
                if ("o", "near") in pairs
                else ""
            )
            raise refuse(e, f"code {code!r} is not one condition of the domain {domain}{hint}")
        variable, value = pairs[0]
        if variable not in VALUES or value not in VALUES[variable]:
            raise refuse(e, f"{variable}={value} is not a condition of the domain; valid: {domain}")
        return TreeSpec("condition", name, variable=variable, value=value)

    def action(e: _Element) -> TreeSpec:
        # Groot2 writes _autoremap on subtrees; the leaf reads only literal ports either way.
        check_attrs(e, {"skill", "action", "relative_object", "_autoremap"})
        text_index = e.attrs.get("action", "")
        if not text_index.isdigit() or int(text_index) not in actions:
            raise refuse(
                e,
                f"action={text_index!r} is not an action of {skill.name!r}; valid: "
                f"{', '.join(map(str, actions))}",
            )
        a = actions[int(text_index)]
        if e.attrs.get("skill", skill.name) != skill.name:
            raise refuse(
                e, f"skill={e.attrs['skill']!r}, but the tree is imported into skill {skill.name!r}"
            )
        rel = e.attrs.get("relative_object", a.primitive.relative_object)
        if rel != a.primitive.relative_object:
            raise refuse(
                e,
                f"relative_object={rel!r}: action {a.index}'s primitive was learned "
                f"relative to {a.primitive.relative_object!r}, which it must stay",
            )
        return TreeSpec("action", e.attrs.get("name", ""), action=a.index)

    def convert(e: _Element) -> TreeSpec:
        kind = _node_type(e)
        if kind in _COMPOSITES:
            if kind == "Parallel":
                check_attrs(e, {"success_count", "failure_count"})
                n = str(len(e.children))
                if (
                    e.attrs.get("success_count", "-1") not in ("-1", n)
                    or e.attrs.get("failure_count", "1") != "1"
                ):
                    raise refuse(
                        e,
                        f"success_count={e.attrs.get('success_count')!r} "
                        f"failure_count={e.attrs.get('failure_count')!r}: only success on "
                        f'all children is read: success_count="-1" (or {n}) '
                        'failure_count="1"',
                    )
            else:
                check_attrs(e, set())
            if not e.children:
                raise refuse(e, "a control node needs at least one child")
            return TreeSpec(
                _COMPOSITES[kind], e.attrs.get("name", ""), tuple(convert(c) for c in e.children)
            )
        if e.children:
            raise refuse(e, f"{kind} is a leaf; it cannot have children")
        if kind == "ScriptCondition":
            check_attrs(e, {"code"})
            return condition(e)
        if kind == "SubTree" and e.attrs.get("ID") == RUN_PRIMITIVE:
            return action(e)
        raise refuse(
            e,
            f"node type {kind!r}{' ' + repr(e.attrs.get('ID')) if kind == 'SubTree' else ''} "
            "is not one the tree runs; valid: ReactiveFallback, ReactiveSequence, Parallel, "
            f'ScriptCondition, SubTree ID="{RUN_PRIMITIVE}"',
        )

    spec = convert(main.children[0])
    if not any(n.kind == "action" for n in _walk(spec)):
        raise refuse(main, f"the tree runs no action of {skill.name!r}")
    return spec


def _walk(spec: TreeSpec):
    yield spec
    for c in spec.children:
        yield from _walk(c)


def imported_skill(skill: Skill, spec: TreeSpec, name: str, source: str) -> Skill:
    """``skill`` under a new ``name`` whose tree is ``spec`` (the imported one); its actions,
    primitives and conditions are the original's. Refused (TreeImportError) unless BT.CPP loads
    the re-exported tree, when behaviortreepy is installed."""
    new = replace(
        skill,
        name=name,
        tree=spec,
        source=f"{source} (tree imported over skill {skill.name})",
        created=datetime.now(timezone.utc).isoformat(timespec="seconds"),
    )
    if available():
        try:
            load(to_xml(build_tree(new), name))
        except BtcppError as exc:
            raise TreeImportError(f"{source}: {exc}") from None
    return new
