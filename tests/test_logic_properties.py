"""Properties of the derived conditions over random grounded-state sequences (hypothesis, seeded).

Two oracles:

* a direct Python reading of the rule of design §5, which the ASP programs must agree with;
* a symbolic world that runs the chained behaviour tree of design §6 on the derived conditions.

The symbolic world. The state is one value per variable (None = unknown). Running action a takes
three ticks: it starts, then it writes its demonstrated changes (a variable it changes to unknown
is moved away: None) and its effect values, then it succeeds and is marked completed. The tree is
ticked from the root every tick, as py_trees does with memoryless composites:
``T(a) = Fallback(Parallel(eff(a) holds, a completed), Sequence(T(a-1), action a))`` with
``T(0)`` = success; an action that was running and is not ticked in a tick is halted (its
progress is lost). A condition ``v = x`` holds when the world's value entails x (on_goal entails
near). The run ends when the root succeeds, or loops when a whole configuration (world, running
action and its progress, completed actions) comes back: the world is deterministic and finite, so
a repeated configuration is a loop forever.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations

from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from cobt.conditions import ConditionSet, derive_conditions, propose_repairs
from cobt.grounding import VARIABLES, GroundedState

DOMAIN = {"g": ("open", "close", None), "o": ("near", "on_goal", None), "e": ("near", "not_near")}
DOMAIN_WITH_UNKNOWN_E = {**DOMAIN, "e": ("near", "not_near", None)}

SETTINGS = settings(
    derandomize=True,
    database=None,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)


def entails(variable: str, value: str | None, condition: str) -> bool:
    return value == condition or (variable == "o" and value == "on_goal" and condition == "near")


# --- strategies ------------------------------------------------------------------------------


def grounded_states(domain=DOMAIN) -> st.SearchStrategy[GroundedState]:
    return st.builds(
        GroundedState,
        g=st.sampled_from(domain["g"]),
        o=st.sampled_from(domain["o"]),
        e=st.sampled_from(domain["e"]),
    )


@st.composite
def demonstrated_sequences(draw, max_actions: int = 8) -> list[GroundedState]:
    """Like segmentation output: every action changes exactly one variable to another value."""
    state = draw(grounded_states())
    states = [state]
    for _ in range(draw(st.integers(1, max_actions))):
        variable = draw(st.sampled_from(VARIABLES))
        others = [x for x in DOMAIN[variable] if x != state.value(variable)]
        values = state.as_dict() | {variable: draw(st.sampled_from(others))}
        state = GroundedState(**values)
        states.append(state)
    return states


sequences = st.one_of(
    demonstrated_sequences(),
    st.lists(grounded_states(DOMAIN_WITH_UNKNOWN_E), min_size=2, max_size=8),
)


@st.composite
def sequences_with_interiors(draw) -> tuple[list[GroundedState], list[list[GroundedState]]]:
    states = draw(sequences)
    inside = [
        draw(st.lists(grounded_states(DOMAIN_WITH_UNKNOWN_E), max_size=4))
        for _ in range(len(states) - 1)
    ]
    return states, inside


# --- oracle 1: the rule of design §5 read directly -------------------------------------------


@dataclass
class Expected:
    pre: dict[int, dict[str, str]]
    eff: dict[int, dict[str, str]]
    conflicts: set[tuple[str, tuple[int, ...], tuple[str, ...]]]


def expected(states: list[GroundedState], inside=None) -> Expected:
    n = len(states) - 1

    def value(k: int, v: str) -> str | None:
        return states[k].value(v)

    changed = {(a, v) for a in range(1, n + 1) for v in VARIABLES if value(a - 1, v) != value(a, v)}
    pre = {
        a: {v: value(a - 1, v) for v in VARIABLES if value(a - 1, v) is not None}
        for a in range(1, n + 1)
    }
    eff: dict[int, dict[str, str]] = {}
    for a in range(1, n + 1):
        eff[a] = {v: value(a, v) for v in VARIABLES if (a, v) in changed and value(a, v)}
        if a < n:
            eff[a] |= {v: x for v, x in pre[a + 1].items() if (a + 1, v) not in changed}
        elif value(n, "o") is not None:
            eff[a]["o"] = value(n, "o")
        eff[a] = {v: eff[a][v] for v in VARIABLES if v in eff[a]}
    conflicts = set()
    for a in range(1, n):
        for v, x in eff[a].items():
            if (a + 1, v) in changed and not entails(v, value(a + 1, v), x):
                conflicts.add(("livelock", (a, a + 1), (v,)))
    for a in range(1, n + 1):
        if not any((a, v) in changed for v in VARIABLES):
            conflicts.add(("no_change", (a,), ()))
    if value(n, "o") != "on_goal":
        conflicts.add(("goal_not_reached", (n,), ("o",)))
    for a, samples in enumerate(inside or [], start=1):
        path = [states[a - 1], *samples, states[a]]
        for v in VARIABLES:
            values = [s.value(v) for s in path]
            if any(
                values[i] != values[i + 1] and values[i] in values[i + 2 :]
                for i in range(len(values) - 1)
            ):
                conflicts.add(("flip_inside", (a,), (v,)))
    return Expected(pre, eff, conflicts)


@settings(SETTINGS, max_examples=400)
@given(sequences_with_interiors())
def test_asp_derives_exactly_the_rule_of_the_design(case) -> None:
    states, inside = case
    cs = derive_conditions(states, inside=inside)
    want = expected(states, inside)
    assert {a.index: a.pre for a in cs.actions} == want.pre
    assert {a.index: a.eff for a in cs.actions} == want.eff
    assert {(c.kind, c.actions, c.variables) for c in cs.conflicts} == want.conflicts


@settings(SETTINGS, max_examples=300)
@given(sequences)
def test_every_condition_has_a_reason_and_every_reason_a_condition(states) -> None:
    cs = derive_conditions(states)
    conditions = {
        (a.index, role, v, x)
        for a in cs.actions
        for role, cond in (("pre", a.pre), ("eff", a.eff))
        for v, x in cond.items()
    }
    explained = {(r.action, r.role, r.variable, r.value) for r in cs.reasons}
    assert explained == conditions
    for r in cs.reasons:
        if r.kind == "changed":
            assert states[r.action - 1].value(r.variable) == r.detail["from"] != r.value
        elif r.kind == "needed_by":
            assert cs.actions[r.detail["action"] - 1].pre[r.variable] == r.value
        elif r.kind == "task_goal":
            assert r.action == len(cs.actions) and r.variable == "o"
        else:
            assert (r.role, r.detail["boundary"]) == ("pre", r.action - 1)


# --- oracle 2: the chained tree in a symbolic world ------------------------------------------

SUCCESS, RUNNING = "success", "running"


@dataclass
class Run:
    outcome: str  # "success" or "loop"
    ticks: int
    world: dict[str, str | None]


def run_chain(
    cs: ConditionSet,
    states: list[GroundedState],
    world: dict[str, str | None] | None = None,
    perturbation: tuple[int, str, str | None] | None = None,
    max_ticks: int = 100_000,
) -> Run:
    """Tick the chained tree of ``cs`` until its root succeeds or it loops (see module doc).

    ``perturbation`` = (tick, variable, value): the world is moved once, before that tick.
    """
    n = len(cs.actions)
    eff = {a.index: a.eff for a in cs.actions}
    writes = {}
    for a in range(1, n + 1):
        writes[a] = {
            v: states[a].value(v) for v in VARIABLES if states[a].value(v) != states[a - 1].value(v)
        } | eff[a]
    world = dict(states[0].as_dict() if world is None else world)
    completed: set[int] = set()
    running: list[int] = [0, 0]  # action (0 = none), progress
    ticked: list[int] = []

    def tick_action(a: int) -> str:
        ticked.append(a)
        if running[0] != a:
            running[:] = [a, 0]
            return RUNNING
        running[1] += 1
        if running[1] == 1:
            world.update(writes[a])
            return RUNNING
        completed.add(a)
        running[:] = [0, 0]
        return SUCCESS

    def tick_atomic(a: int) -> str:
        if a == 0:
            return SUCCESS
        if a in completed and all(entails(v, world[v], x) for v, x in eff[a].items()):
            return SUCCESS
        status = tick_atomic(a - 1)
        return tick_action(a) if status == SUCCESS else status

    seen = set()
    for tick in range(max_ticks):
        if perturbation is not None and tick == perturbation[0]:
            world[perturbation[1]] = perturbation[2]
        configuration = (tuple(world.values()), tuple(running), frozenset(completed))
        if configuration in seen:
            return Run("loop", tick, world)
        if perturbation is None or tick >= perturbation[0]:
            seen.add(configuration)  # before the move, a succeeded tree just waits for it
        ticked.clear()
        status = tick_atomic(n)
        if running[0] not in ticked:
            running[:] = [0, 0]
        if status == SUCCESS and (perturbation is None or tick >= perturbation[0]):
            return Run(SUCCESS, tick, world)
    raise AssertionError(f"neither success nor a loop in {max_ticks} ticks")


def kinds(cs: ConditionSet) -> set[str]:
    return {c.kind for c in cs.conflicts}


@settings(SETTINGS, max_examples=400)
@given(sequences)
def test_the_chain_reaches_its_goal_exactly_when_no_livelock_is_reported(states) -> None:
    cs = derive_conditions(states)
    run = run_chain(cs, states)
    livelock = "livelock" in kinds(cs)
    event("livelock" if livelock else "livelock-free")
    if livelock:
        assert run.outcome == "loop"
    else:
        assert run.outcome == SUCCESS
        assert run.ticks == 2 * len(cs.actions)  # no action runs twice
        final = cs.actions[-1].eff
        assert all(entails(v, run.world[v], x) for v, x in final.items())


@settings(SETTINGS, max_examples=300)
@given(sequences.filter(lambda s: s[-1].o == "on_goal"))
def test_a_conflict_free_chain_puts_the_target_on_its_goal(states) -> None:
    cs = derive_conditions(states)
    event("conflict-free" if not cs.conflicts else "conflicted")
    if not cs.conflicts:
        assert run_chain(cs, states).world["o"] == "on_goal"


@settings(SETTINGS, max_examples=300)
@given(sequences, grounded_states(DOMAIN_WITH_UNKNOWN_E))
def test_a_livelock_free_chain_reaches_its_goal_from_any_start(states, start) -> None:
    cs = derive_conditions(states)
    run = run_chain(cs, states, world=start.as_dict())
    assert run.outcome == ("loop" if "livelock" in kinds(cs) else SUCCESS)


@settings(SETTINGS, max_examples=300)
@given(
    sequences,
    st.integers(0, 30),
    st.sampled_from(VARIABLES),
    st.sampled_from(("open", "close", "near", "on_goal", "not_near", None)),
)
def test_a_livelock_free_chain_recovers_when_the_world_is_moved_while_it_runs(
    states, tick, variable, value
) -> None:
    cs = derive_conditions(states)
    if "livelock" in kinds(cs):
        return
    event("moved while running" if tick < 2 * len(cs.actions) else "moved after success")
    run = run_chain(cs, states, perturbation=(tick, variable, value))
    assert run.outcome == SUCCESS


# --- repairs: optimal against a brute force over merges -------------------------------------


def smallest_repairs(states: list[GroundedState]) -> set[tuple[tuple[int, ...], tuple]]:
    """Every (merges, drops) of fewest edits, by trying every set of merged boundaries: for a
    given set, the conflicts must not include no_change, and the dropped effects are exactly
    the livelocked ones (dropping is the only way to remove a livelock without merging)."""
    inner = range(1, len(states) - 1)
    best: dict[int, set] = {}
    for size in range(len(inner) + 1):
        for merges in combinations(inner, size):
            kept = [k for k in range(len(states)) if k not in merges]
            cs = derive_conditions([states[k] for k in kept])
            if "no_change" in kinds(cs):
                continue
            drops = tuple(
                sorted(
                    (kept[c.actions[0]], c.variables[0])
                    for c in cs.conflicts
                    if c.kind == "livelock"
                )
            )
            best.setdefault(len(merges) + len(drops), set()).add((merges, drops))
    return best[min(best)] if best else set()


@settings(SETTINGS, max_examples=60)
@given(st.one_of(demonstrated_sequences(5), st.lists(grounded_states(), min_size=2, max_size=6)))
def test_proposed_repairs_are_all_the_smallest_and_each_runs_to_its_goal(states) -> None:
    cs = derive_conditions(states)
    needed = bool(kinds(cs) & {"livelock", "no_change"})
    repairs = propose_repairs(states)
    event("repaired" if repairs else ("no repair exists" if needed else "nothing to repair"))
    if not needed:
        assert repairs == ()
        return
    assert {(r.merges, r.drops) for r in repairs} == smallest_repairs(states)
    for repair in repairs:
        kept = [states[k] for k in repair.boundaries]
        assert not kinds(repair.conditions) & {"livelock", "no_change"}
        assert run_chain(repair.conditions, kept).outcome == SUCCESS
