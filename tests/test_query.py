"""Queries over the knowledge base: skill-scoped facts cached at save time, atom patterns and ASP
programs over every skill at once, errors that quote clingo, and the ``cobt query`` command."""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import pytest

from cobt import asp
from cobt.cli import main
from cobt.errors import LogicError
from cobt.knowledge_base import KnowledgeBase
from cobt.query import DERIVED_FILE, QueryError, derived_facts, query

README = Path(__file__).resolve().parent.parent / "kb" / "README.md"


@pytest.fixture(scope="module")
def kb(synthetic_skill, tmp_path_factory) -> KnowledgeBase:
    """Three skills: the pick-and-place, a copy, and one whose name is not an ASP constant."""
    kb = KnowledgeBase(tmp_path_factory.mktemp("kb"))
    for name in ("cube_to_tray", "other", "Cube-2"):
        kb.save(dataclasses.replace(synthetic_skill, name=name))
    return kb


def rows(answers, table: int = 0) -> list[tuple]:
    return list(answers.tables[table].rows)


def test_an_atom_pattern_answers_with_the_bindings_of_its_variables(kb) -> None:
    answers = query(kb, "eff(S,A,g,close)")
    assert answers.skills == 3
    (table,) = answers.tables
    assert (table.predicate, table.columns) == (None, ("S", "A"))
    assert rows(answers) == [("Cube-2", 2), ("cube_to_tray", 2), ("other", 2)]  # sorted


def test_which_actions_move_relative_to_the_tray(kb) -> None:
    answers = query(kb, 'relative_object(S,A,tray), label(S,A,L), S != "Cube-2"')
    # The release too: the cube is in the hand, so its goal is where the tray is (primitives).
    assert rows(answers) == [
        ("cube_to_tray", 3, "transport"),
        ("cube_to_tray", 4, "release"),
        ("other", 3, "transport"),
        ("other", 4, "release"),
    ]


def test_a_program_answers_with_the_predicates_it_shows(kb) -> None:
    text = (
        "answer(S,A) :- eff(S,A,g,close), pre(S,A,e,near), target(S,cube). "
        "other(S) :- skill(S). #show answer/2."
    )
    (table,) = query(kb, text).tables
    assert (table.predicate, table.columns) == ("answer/2", ("S", "A"))
    assert len(table.rows) == 3


def test_a_program_without_show_shows_its_rule_heads_only(kb) -> None:
    answers = query(kb, "closes(S) :- eff(S,_,g,close). opens(S,A) :- eff(S,A,g,open).")
    assert [(t.predicate, t.columns) for t in answers.tables] == [
        ("closes/1", ("S",)),
        ("opens/2", ("S", "A")),
    ]
    assert rows(answers, 1) == [("Cube-2", 4), ("cube_to_tray", 4), ("other", 4)]


def test_a_ground_pattern_answers_yes_or_no(kb) -> None:
    assert rows(query(kb, "skill(cube_to_tray)")) == [()]
    assert rows(query(kb, "skill(nothing)")) == []
    assert query(kb, "skill(nothing)").text() == "no"


def test_names_that_are_not_constants_are_strings(kb) -> None:
    assert rows(query(kb, 'target("Cube-2",O)')) == [("cube",)]


def test_measured_distances_and_states_are_queryable(kb, synthetic_skill) -> None:
    near = rows(query(kb, "distance(cube_to_tray,K,ee_target,D), D < 50"))
    expected = [
        (k, round(d * 1000))
        for k, d in enumerate(synthetic_skill.measurements.ee_target)
        if round(d * 1000) < 50
    ]
    assert near == expected
    assert rows(query(kb, "state(cube_to_tray,0,V,unknown)")) == [("g",), ("o",)]


def test_the_facts_of_a_skill_are_its_conditions_labels_and_reasons(synthetic_skill) -> None:
    text = derived_facts(synthetic_skill)
    assert text.startswith(asp.DERIVED_HEADER + "\n")
    for a in synthetic_skill.actions:
        assert f"label(cube_to_tray,{a.index},{a.label})." in text
        for v, x in a.pre.items():
            assert f"pre(cube_to_tray,{a.index},{v},{x})." in text
        for v, x in a.eff.items():
            assert f"eff(cube_to_tray,{a.index},{v},{x})." in text
    assert "reason(cube_to_tray,5,eff,o,on_goal,task_goal)." in text


def test_every_queryable_predicate_is_documented_in_the_kb_readme() -> None:
    readme = README.read_text(encoding="utf-8")
    for predicate in asp.QUERY_SCHEMA:
        pattern = rf"`{predicate.meta.name}\(" + ",".join(["[A-Za-z]+"] * predicate.meta.arity)
        assert re.search(pattern + r"\)`", readme), f"{predicate.meta.name} is not documented"


def test_the_derived_facts_are_cached_at_save_time(kb, synthetic_skill) -> None:
    cached = (kb.path("other") / DERIVED_FILE).read_text(encoding="utf-8")
    assert cached == derived_facts(dataclasses.replace(synthetic_skill, name="other"))


def test_a_skill_without_cached_or_with_stale_facts_is_derived_at_query_time(
    synthetic_skill, tmp_path
) -> None:
    kb = KnowledgeBase(tmp_path)
    kb.save(synthetic_skill)
    kb.save(dataclasses.replace(synthetic_skill, name="stale"))
    (kb.path("cube_to_tray") / DERIVED_FILE).unlink()
    (kb.path("stale") / DERIVED_FILE).write_text("% cobt derived facts, schema 0\nskill(x).\n")
    assert rows(query(kb, "eff(S,A,g,close)")) == [("cube_to_tray", 2), ("stale", 2)]


def test_a_repaired_skill_is_marked_and_its_conflicts_are_queryable(synthetic_skill) -> None:
    from cobt.skill import AppliedRepair

    record = AppliedRepair((1000,), (4.0,), ((3, "g"),), (), (), "stop checking …", 1)
    facts = derived_facts(dataclasses.replace(synthetic_skill, repairs=(record,)))
    assert "repaired(cube_to_tray)." in facts and "dropped(cube_to_tray,3,g)." in facts


def test_an_empty_knowledge_base_has_no_answers(tmp_path) -> None:
    answers = query(KnowledgeBase(tmp_path / "none"), "skill(S)")
    assert answers.skills == 0 and rows(answers) == []
    assert answers.text() == "no answers (over 0 skills)"


@pytest.mark.parametrize(
    "text, message",
    [
        ("eff(S,A,g,", r"does not parse: query:1:11-12: error: syntax error"),
        ("answer(S) :- eff(S,A,g,close", r"does not parse: .*syntax error"),
        ("answer(X) :- eff(S,A,g,close).", r"cannot be grounded: .*unsafe variables"),
        ("eff(A,g,close)", r"uses eff/3, which no skill fact has; .* eff/4"),
        (":- skill(S).", r"has no answer set"),
    ],
)
def test_a_bad_query_is_a_query_error_quoting_clingo(kb, text, message) -> None:
    with pytest.raises(QueryError, match=message):
        query(kb, text)


def test_a_query_error_is_a_logic_error() -> None:
    assert issubclass(QueryError, LogicError)


def test_an_atom_no_fact_defines_is_a_warning(kb) -> None:
    answers = query(kb, "answer(S) :- eff(S,A,g,close), relative_objekt(S,A,tray).")
    assert rows(answers) == []
    (warning,) = answers.warnings
    assert "relative_objekt(S,A,tray)" in warning and "does not occur in any rule head" in warning


def test_query_prints_a_table(kb, capsys) -> None:
    assert main(["query", "eff(S,A,g,open)", "--kb", str(kb.root)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].split() == ["S", "A"]
    assert out[3].split() == ["cube_to_tray", "4"]
    assert out[-1] == "(3 answers)"


def test_query_json_has_columns_and_rows(kb, capsys) -> None:
    assert (
        main(
            [
                "query",
                "answer(S) :- repaired(S). answer(S) :- skill(S).",
                "--kb",
                str(kb.root),
                "--json",
            ]
        )
        == 0
    )
    out = json.loads(capsys.readouterr().out)
    assert out["skills"] == 3 and out["warnings"] == []
    (answer,) = out["answers"]
    assert answer == {
        "predicate": "answer/1",
        "columns": ["S"],
        "rows": [["Cube-2"], ["cube_to_tray"], ["other"]],
    }


def test_a_bad_query_on_the_command_line_is_an_error_message(kb, capsys) -> None:
    assert main(["query", "eff(S,A,", "--kb", str(kb.root)]) == 2
    assert "syntax error" in capsys.readouterr().err


def test_a_query_with_several_answer_sets_warns_and_answers_from_the_first(kb) -> None:
    answers = query(kb, "{ pick(S) } :- skill(S). #show pick/1.")
    assert "several answer sets" in answers.warnings[-1]


def test_two_statements_without_rules_are_not_a_pattern(kb) -> None:
    with pytest.raises(QueryError, match="not one pattern"):
        query(kb, "skill(S). goal(S,O)")
