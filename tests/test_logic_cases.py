"""Named cases for each ASP program under logic/, run with clintest.

Each case grounds the program under test (and the programs it uses) with the input facts that
cobt.asp writes for a sequence of grounded states, then asserts on the atoms of the one model.
"""

from __future__ import annotations

from dataclasses import dataclass

import pytest
from clingo import Model, parse_term
from clintest.assertion import And as AllOf
from clintest.assertion import Assertion, Contains, Implies, Not, Optimal, Or, True_
from clintest.quantifier import All, Any, Exact
from clintest.solver import Clingo
from clintest.test import And, Assert

from cobt import asp
from cobt.conditions import parse_states
from cobt.errors import LogicError

PICK_AND_PLACE = (
    "(_,_,not_near) (_,_,near) (close,_,near) (close,on_goal,near) (open,on_goal,near)"
    " (open,on_goal,not_near)"
)
SIX_ACTIONS = (
    "(_,_,not_near) (_,_,near) (close,_,near) (close,near,near) (close,on_goal,near)"
    " (open,on_goal,near) (open,on_goal,not_near)"
)
REGRASP = (
    "(_,_,not_near) (_,_,near) (close,_,near) (open,_,near) (close,_,near) (close,on_goal,near)"
    " (open,on_goal,near) (open,on_goal,not_near)"
)


class Exactly(Assertion):
    """Holds if the model's atoms of predicate name/arity are exactly the given ones."""

    def __init__(self, name: str, arity: int, atoms: set[str]) -> None:
        self.name, self.arity = name, arity
        self.atoms = {str(parse_term(a)) for a in atoms}

    def __repr__(self) -> str:
        return f"Exactly({self.name}/{self.arity}, {sorted(self.atoms)})"

    def holds_for(self, model: Model) -> bool:
        found = {
            str(s)
            for s in model.symbols(atoms=True)
            if s.name == self.name and len(s.arguments) == self.arity
        }
        return found == self.atoms


class ShowsOnly(Assertion):
    """Holds if every shown atom has one of the given signatures."""

    def __init__(self, signatures: set[tuple[str, int]]) -> None:
        self.signatures = signatures

    def __repr__(self) -> str:
        return f"ShowsOnly({sorted(self.signatures)})"

    def holds_for(self, model: Model) -> bool:
        return all((s.name, len(s.arguments)) in self.signatures for s in model.symbols(shown=True))


class Edits(Assertion):
    """Holds if the model's repair edits (merge/1 and drop/2 atoms) are exactly the given ones."""

    def __init__(self, *atoms: str) -> None:
        self.atoms = {str(parse_term(a)) for a in atoms}

    def __repr__(self) -> str:
        return f"Edits({sorted(self.atoms)})"

    def holds_for(self, model: Model) -> bool:
        found = {str(s) for s in model.symbols(atoms=True) if s.name in ("merge", "drop")}
        return found == self.atoms


@dataclass(frozen=True)
class Case:
    name: str
    states: str
    assertion: Assertion
    inside: tuple[str, ...] | None = None
    extra: str = ""

    def facts(self) -> str:
        inside = None
        if self.inside is not None:
            inside = [parse_states(segment, at_least=0) for segment in self.inside]
        return asp.facts_text(asp.condition_facts(parse_states(self.states), inside=inside))


def _run(case: Case, programs: tuple[str, ...]) -> None:
    solver = Clingo(
        ["0"],
        case.facts() + case.extra,
        [str(asp.LOGIC / name) for name in programs],
    )
    test = Assert(All(), case.assertion)
    solver.solve(test)
    test.assert_()


@dataclass(frozen=True)
class RepairCase:
    name: str
    states: str
    optimal: tuple[Edits, ...]  # every optimal model has one of these edits, and each occurs


REPAIRS_CASES = [
    RepairCase(
        "regrasp_has_four_smallest_repairs_of_two_edits",
        REGRASP,
        (
            Edits("merge(2)", "merge(3)"),
            Edits("merge(3)", "merge(4)"),
            Edits("merge(2)", "drop(3,g)"),
            Edits("drop(2,g)", "drop(3,g)"),
        ),
    ),
    RepairCase(
        "an_action_that_changes_nothing_is_merged_with_a_neighbour",
        "(_,_,not_near) (_,_,near) (_,_,near) (close,on_goal,near)",
        (Edits("merge(1)"), Edits("merge(2)")),
    ),
    RepairCase(
        "leaving_the_goal_is_repaired_by_one_edit",
        "(close,_,near) (close,on_goal,near) (close,near,near) (close,on_goal,near)",
        (Edits("merge(1)"), Edits("drop(1,o)")),
    ),
    RepairCase("a_conflict_free_demonstration_needs_no_edit", PICK_AND_PLACE, (Edits(),)),
    RepairCase(
        "a_goal_not_reached_is_left_to_the_user",
        "(_,_,not_near) (close,_,near) (close,near,near)",
        (Edits(),),
    ),
]


@pytest.mark.parametrize("case", REPAIRS_CASES, ids=lambda c: c.name)
def test_repairs_lp(case: RepairCase) -> None:
    solver = Clingo(
        ["0", "--opt-mode=optN", "--warn=none"],
        asp.facts_text(asp.condition_facts(parse_states(case.states))),
        [str(asp.LOGIC / name) for name in asp.REPAIR_PROGRAMS],
    )
    test = And(
        Assert(All(), Implies(Optimal(), Or(*case.optimal))),
        *(Assert(Any(), AllOf(Optimal(), edits)) for edits in case.optimal),
    )
    solver.solve(test)
    test.assert_()


def test_repairs_lp_has_no_model_when_the_state_never_changes() -> None:
    solver = Clingo(
        ["0"],
        asp.facts_text(asp.condition_facts(parse_states("(_,_,near) (_,_,near) (_,_,near)"))),
        [str(asp.LOGIC / name) for name in asp.REPAIR_PROGRAMS],
    )
    test = Assert(Exact(0), True_())
    solver.solve(test)
    test.assert_()


def _all(*assertions: Assertion) -> Assertion:
    return AllOf(*assertions)


NO_CONFLICT = _all(
    Exactly("livelock", 4, set()),
    Exactly("no_change", 1, set()),
    Exactly("goal_not_reached", 3, set()),
    Exactly("flip_inside", 4, set()),
)

CONDITIONS_CASES = [
    Case(
        "pick_and_place_reproduces_the_design_table",
        PICK_AND_PLACE,
        _all(
            Exactly(
                "pre",
                3,
                {
                    "pre(1,e,not_near)",
                    "pre(2,e,near)",
                    "pre(3,g,close)",
                    "pre(3,e,near)",
                    "pre(4,g,close)",
                    "pre(4,o,on_goal)",
                    "pre(4,e,near)",
                    "pre(5,g,open)",
                    "pre(5,o,on_goal)",
                    "pre(5,e,near)",
                },
            ),
            Exactly(
                "eff",
                3,
                {
                    "eff(1,e,near)",
                    "eff(2,g,close)",
                    "eff(2,e,near)",
                    "eff(3,o,on_goal)",
                    "eff(3,e,near)",
                    "eff(4,g,open)",
                    "eff(4,o,on_goal)",
                    "eff(5,o,on_goal)",
                    "eff(5,e,not_near)",
                },
            ),
        ),
    ),
    Case(
        "six_action_task_keeps_o_near_as_an_effect_of_the_approach",
        SIX_ACTIONS,
        Exactly(
            "eff",
            3,
            {
                "eff(1,e,near)",
                "eff(2,g,close)",
                "eff(2,e,near)",
                "eff(3,g,close)",
                "eff(3,o,near)",
                "eff(3,e,near)",
                "eff(4,o,on_goal)",
                "eff(4,e,near)",
                "eff(5,g,open)",
                "eff(5,o,on_goal)",
                "eff(6,o,on_goal)",
                "eff(6,e,not_near)",
            },
        ),
    ),
    Case(
        "unknown_counts_as_a_value_but_is_never_a_condition",
        "(close,on_goal,near) (close,_,near) (close,_,not_near)",
        _all(
            Contains("changed(1,o)"),
            Not(Contains("changed(2,o)")),
            Exactly(
                "pre",
                3,
                {
                    "pre(1,g,close)",
                    "pre(1,o,on_goal)",
                    "pre(1,e,near)",
                    "pre(2,g,close)",
                    "pre(2,e,near)",
                },
            ),
            Exactly("eff", 3, {"eff(1,g,close)", "eff(2,e,not_near)"}),
        ),
    ),
    Case(
        "on_goal_entails_near_and_not_the_reverse",
        SIX_ACTIONS,
        _all(
            Contains("entails(o,on_goal,near)"),
            Contains("entails(o,near,near)"),
            Not(Contains("entails(o,near,on_goal)")),
        ),
    ),
    Case(
        "actions_run_between_consecutive_boundaries",
        PICK_AND_PLACE,
        _all(
            Exactly("start", 2, {f"start({a},{a - 1})" for a in range(1, 6)}),
            Exactly("last", 1, {"last(5)"}),
        ),
    ),
    Case(
        "a_merge_makes_one_action_of_two",
        REGRASP,
        _all(
            Exactly(
                "start",
                2,
                {
                    "start(1,0)",
                    "start(2,1)",
                    "start(4,2)",
                    "start(5,4)",
                    "start(6,5)",
                    "start(7,6)",
                },
            ),
            Contains("pre(4,g,close)"),
            Not(Contains("changed(4,g)")),
        ),
        extra="merge(3).",
    ),
]

# Tables of cases, one Case per row: rows alike in shape by nature.
CONFLICTS_CASES = [
    Case("pick_and_place_has_no_conflict", PICK_AND_PLACE, NO_CONFLICT),
    Case("six_action_task_has_no_conflict_because_on_goal_entails_near", SIX_ACTIONS, NO_CONFLICT),
    Case(
        "regrasp_is_a_livelock",
        REGRASP,
        Exactly("livelock", 4, {"livelock(2,g,close,open)", "livelock(3,g,open,close)"}),
    ),
    Case(
        "leaving_the_goal_after_reaching_it_is_a_livelock_coming_back_is_not",
        "(close,_,near) (close,on_goal,near) (close,near,near) (close,on_goal,near)",
        Exactly("livelock", 4, {"livelock(1,o,on_goal,near)"}),
    ),
    Case(
        "an_effect_changed_to_unknown_is_a_livelock",
        "(close,_,near) (close,near,near) (close,_,near) (close,on_goal,near)",
        Contains("livelock(1,o,near,unknown)"),
    ),
    Case(
        "an_action_that_changes_nothing",
        "(_,_,not_near) (_,_,near) (_,_,near) (close,on_goal,near)",
        Exactly("no_change", 1, {"no_change(2)"}),
    ),
    Case(
        "last_action_ending_near_the_goal_does_not_reach_it",
        "(_,_,not_near) (close,_,near) (close,near,near)",
        Exactly("goal_not_reached", 3, {"goal_not_reached(2,o,near)"}),
    ),
    Case(
        "last_action_with_the_target_unknown_does_not_reach_the_goal",
        "(_,_,not_near) (_,_,near)",
        Exactly("goal_not_reached", 3, {"goal_not_reached(1,o,unknown)"}),
    ),
    Case(
        "gripper_closing_and_opening_inside_one_segment_is_a_flip",
        "(_,_,not_near) (open,_,near) (open,on_goal,near)",
        Exactly("flip_inside", 4, {"flip_inside(2,g,open,close)"}),
        inside=("", "(open,_,near) (close,_,near) (close,near,near) (open,near,near)"),
    ),
    Case(
        "an_end_effector_leaving_and_coming_back_inside_a_segment_is_a_flip",
        "(_,_,not_near) (_,_,near) (close,on_goal,near)",
        Exactly("flip_inside", 4, {"flip_inside(1,e,not_near,near)"}),
        inside=("(_,_,near) (_,_,not_near)", ""),
    ),
    Case(
        "an_unknown_sample_between_two_known_values_is_a_flip",
        "(close,near,near) (close,on_goal,near)",
        Exactly("flip_inside", 4, {"flip_inside(1,o,near,unknown)"}),
        inside=("(close,_,near) (close,near,near)",),
    ),
    Case(
        "a_change_in_steps_inside_a_segment_is_no_flip",
        "(close,_,near) (close,on_goal,near)",
        Exactly("flip_inside", 4, set()),
        inside=("(close,_,near) (close,near,near) (close,near,near) (close,on_goal,near)",),
    ),
    Case(
        "merging_the_regrasp_into_one_action_removes_the_livelocks_and_keeps_its_flip",
        REGRASP,
        _all(
            Contains("start(4,1)"),
            Contains("changed(4,g)"),
            Exactly("livelock", 4, set()),
            Exactly("flip_inside", 4, {"flip_inside(4,g,close,open)"}),
        ),
        extra="merge(2). merge(3).",
    ),
    Case(
        "merging_the_release_and_regrasp_leaves_an_action_that_changes_nothing",
        REGRASP,
        _all(
            Exactly("no_change", 1, {"no_change(4)"}),
            Exactly("flip_inside", 4, {"flip_inside(4,g,close,open)"}),
            Exactly("livelock", 4, set()),
        ),
        extra="merge(3).",
    ),
    Case(
        "dropping_the_broken_effects_removes_the_livelocks",
        REGRASP,
        Exactly("livelock", 4, set()),
        extra="drop(2,g). drop(3,g).",
    ),
    Case(
        "conflict_marks_every_action_involved",
        REGRASP,
        Exactly("conflict", 1, {"conflict(2)", "conflict(3)", "conflict(4)"}),
    ),
]

EXPLANATIONS_CASES = [
    Case(
        "pick_and_place_reasons_name_change_need_goal_and_start",
        PICK_AND_PLACE,
        _all(
            Contains("reason(1,eff,e,near,changed(not_near,0,1))"),
            Contains("reason(1,eff,e,near,needed_by(2))"),
            Contains("reason(2,eff,g,close,changed(unknown,1,2))"),
            Contains("reason(3,eff,e,near,needed_by(4))"),
            Contains("reason(4,pre,o,on_goal,holds_before(3))"),
            Contains("reason(5,eff,o,on_goal,task_goal)"),
            Not(Contains("reason(5,eff,o,on_goal,needed_by(6))")),
        ),
    ),
    Case(
        "the_goal_of_the_last_action_can_also_be_a_change",
        "(close,_,near) (close,on_goal,near)",
        Exactly(
            "reason",
            5,
            {
                "reason(1,pre,g,close,holds_before(0))",
                "reason(1,pre,e,near,holds_before(0))",
                "reason(1,eff,o,on_goal,changed(unknown,0,1))",
                "reason(1,eff,o,on_goal,task_goal)",
            },
        ),
    ),
    Case(
        "a_dropped_effect_has_no_reason",
        REGRASP,
        Not(Contains("reason(2,eff,g,close,changed(unknown,1,2))")),
        extra="drop(2,g).",
    ),
]

WHY_NOT_CASES = [
    Case(
        "an_effect_the_next_action_changes_is_not_handed_on",
        PICK_AND_PLACE,
        Exactly(
            "why_not",
            5,
            {
                "why_not(3,eff,g,close,unchanged(2))",
                "why_not(3,eff,g,close,next_changes(4,open))",
                "why_not(3,eff,g,close,goal_on(o))",
            },
        ),
        extra="ask(3,eff,g,close).",
    ),
    Case(
        "a_precondition_that_does_not_hold_names_the_value_that_does",
        PICK_AND_PLACE,
        Exactly("why_not", 5, {"why_not(2,pre,o,on_goal,starts_other(1,unknown))"}),
        extra="ask(2,pre,o,on_goal).",
    ),
    Case(
        "an_unchanged_value_of_the_last_action_is_not_needed",
        PICK_AND_PLACE,
        Exactly(
            "why_not",
            5,
            {
                "why_not(5,eff,g,open,unchanged(4))",
                "why_not(5,eff,g,open,last)",
                "why_not(5,eff,g,open,goal_on(o))",
            },
        ),
        extra="ask(5,eff,g,open).",
    ),
    Case(
        "the_goal_variable_before_the_last_action_is_not_the_goal",
        SIX_ACTIONS,
        Contains("why_not(1,eff,o,near,ends_other(1,unknown))"),
        extra="ask(1,eff,o,near).",
    ),
    Case(
        "an_unchanged_goal_variable_is_not_the_goal_before_the_last_action",
        "(_,on_goal,not_near) (_,on_goal,near) (close,_,near) (close,on_goal,near)",
        Exactly(
            "why_not",
            5,
            {
                "why_not(1,eff,o,on_goal,unchanged(0))",
                "why_not(1,eff,o,on_goal,next_changes(2,unknown))",
                "why_not(1,eff,o,on_goal,not_last(2))",
            },
        ),
        extra="ask(1,eff,o,on_goal).",
    ),
    Case(
        "a_weaker_condition_is_entailed_by_the_stronger_one",
        PICK_AND_PLACE,
        _all(
            Contains("why_not(4,pre,o,near,entailed_by(on_goal))"),
            Contains("why_not(4,pre,o,near,starts_other(3,on_goal))"),
        ),
        extra="ask(4,pre,o,near).",
    ),
    Case(
        "a_dropped_effect_is_absent_because_of_the_repair_only",
        REGRASP,
        Exactly("why_not", 5, {"why_not(2,eff,g,close,dropped)"}),
        extra="drop(2,g). ask(2,eff,g,close).",
    ),
    Case(
        "a_condition_that_is_there_is_present",
        PICK_AND_PLACE,
        Exactly("why_not", 5, {"why_not(3,eff,o,on_goal,present)"}),
        extra="ask(3,eff,o,on_goal).",
    ),
    Case(
        "an_action_that_does_not_exist",
        PICK_AND_PLACE,
        Exactly("why_not", 5, {"why_not(7,eff,g,open,no_action(5))"}),
        extra="ask(7,eff,g,open).",
    ),
]

OUTPUT_CASES = [
    Case(
        "only_the_contract_is_shown",
        REGRASP,
        ShowsOnly(
            {
                (kind.meta.name, kind.meta.arity)
                for kind in (*asp.CONDITION_OUTPUT, asp.Merge, asp.Drop)
            }
        ),
        inside=("",) * 7,
    ),
    Case(
        "conditions_conflicts_and_reasons_are_shown",
        REGRASP,
        _all(
            Contains("action(1)"),
            Contains("start(1,0)"),
            Contains("pre(1,e,not_near)"),
            Contains("eff(1,e,near)"),
            Contains("livelock(2,g,close,open)"),
            Contains("reason(1,pre,e,not_near,holds_before(0))"),
        ),
    ),
]


@pytest.mark.parametrize("case", CONDITIONS_CASES, ids=lambda c: c.name)
def test_conditions_lp(case: Case) -> None:
    _run(case, ("conditions.lp",))


@pytest.mark.parametrize("case", CONFLICTS_CASES, ids=lambda c: c.name)
def test_conflicts_lp(case: Case) -> None:
    _run(case, ("conditions.lp", "conflicts.lp"))


@pytest.mark.parametrize("case", EXPLANATIONS_CASES, ids=lambda c: c.name)
def test_explanations_lp(case: Case) -> None:
    _run(case, ("conditions.lp", "explanations.lp"))


@pytest.mark.parametrize("case", WHY_NOT_CASES, ids=lambda c: c.name)
def test_why_not_lp(case: Case) -> None:
    _run(case, ("conditions.lp", "why_not.lp"))


@pytest.mark.parametrize("case", OUTPUT_CASES, ids=lambda c: c.name)
def test_output_lp(case: Case) -> None:
    _run(case, asp.CONDITION_PROGRAMS)


def test_every_shown_atom_is_read_back_as_a_typed_predicate() -> None:
    facts = asp.condition_facts(parse_states(REGRASP), inside=[[]] * 7)
    symbols = asp.solve(asp.CONDITION_PROGRAMS, facts)
    assert len(asp.unify(asp.CONDITION_OUTPUT, symbols)) == len(symbols)


def test_every_program_opens_with_input_used_and_output_headers() -> None:
    for path in sorted(asp.LOGIC.glob("*.lp")):
        header = path.read_text(encoding="utf-8").split("\n\n")[0]
        for word in ("Input", "Used", "Output"):
            assert f"% {word}" in header, f"{path.name} header has no '{word}' section"


def test_a_missing_logic_directory_is_a_logic_error_naming_it(monkeypatch, tmp_path) -> None:
    missing = tmp_path / "no_logic_here"
    monkeypatch.setattr(asp.solver, "LOGIC", missing)
    asp.program.cache_clear()
    asp._parsed.cache_clear()
    try:
        with pytest.raises(LogicError, match="logic/ folder is missing"):
            asp.solve(("conditions.lp",))
    finally:
        asp.program.cache_clear()
        asp._parsed.cache_clear()


def test_a_missing_program_is_a_logic_error_listing_the_available_ones() -> None:
    with pytest.raises(LogicError, match="conditions.lp"):
        asp.solve(("no_such_program.lp",))


def test_malformed_asp_text_is_a_logic_error() -> None:
    with pytest.raises(LogicError, match="could not ground"):
        asp.solve((), texts=("p(X) :- .",))


def test_a_program_without_a_model_is_a_logic_error() -> None:
    with pytest.raises(LogicError, match="no model"):
        asp.solve(("conditions.lp",), texts=(":- action(1).", "boundary(0..1)."))
