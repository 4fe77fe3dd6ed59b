"""The fuzz campaign at a size for CI (issue 11, item 5): generated malformed CSVs, RPC payloads
and queries, and the corpus of the item-3 cases, against the learner and the planner's request
handler in-process. Every input gets a clean error or is accepted (with or without warnings);
none escapes as a traceback, and the skill stored before never changes. ``cobt bench fuzz``
runs the same cases by the ten thousand."""

import json
import random

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cobt import fuzz
from cobt.cli import main
from cobt.services import protocol as p

CLEAN = ("error", "warning", "accepted")


def _examples(n: int):
    return settings(
        max_examples=n,
        deadline=None,
        derandomize=True,  # the same cases every run: a CI failure replays
        suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
    )


@pytest.fixture(scope="module")
def harness(tmp_path_factory):
    h = fuzz.Harness.create(tmp_path_factory.mktemp("fuzz"))
    yield h
    h.close()


def _check(harness, outcome, detail):
    assert outcome in CLEAN, detail
    if outcome == "error":  # one printable line, whatever clingo or the input put in it
        assert detail.isprintable(), detail
    assert not harness.data_lost(), "the stored skill changed or no longer loads"


@pytest.mark.parametrize("name", sorted(fuzz.SENSE_CASES))
def test_every_corpus_case_gets_what_it_must_over_the_planner(harness, name):
    make, expected = fuzz.SENSE_CASES[name]
    outcome, detail = harness.learn_rpc(make(harness.demo))
    if expected == "accepted":
        assert outcome == "accepted", detail
    else:
        assert outcome == expected, detail  # never silently accepted
    _check(harness, outcome, detail)


@_examples(60)
@given(seed=st.integers(0, 2**32 - 1), over_rpc=st.booleans())
def test_malformed_csvs_get_a_clean_error_or_are_learned(harness, seed, over_rpc):
    data = fuzz.mutate_csv(harness.csv_text, random.Random(seed))
    outcome, detail = (harness.learn_rpc if over_rpc else harness.learn_cli)(data)
    _check(harness, outcome, detail)
    if outcome == "error" and not over_rpc:
        assert detail.count("\n") == 0 and detail.startswith("cobt: error: ")


_json = st.recursive(
    st.none()
    | st.booleans()
    | st.integers()
    | st.floats(allow_nan=False)
    | st.text(max_size=20)
    | st.sampled_from(["keep", "keep\n", "composites", "cube", "tray", "../x", "#include"]),
    lambda inner: (
        st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=8), inner, max_size=5)
    ),
    max_leaves=20,
)
_METHODS = ["learn", "compose", "explain", "skills/show", "skills/get", "conditions", "query"]


@_examples(80)
@given(
    method=st.sampled_from(_METHODS),
    args=st.dictionaries(
        st.sampled_from(
            [
                "name",
                "csv",
                "arrays",
                "scene",
                "store",
                "replace",
                "target",
                "goal",
                "threshold",
                "states",
                "times",
                "query",
                "action",
                "why_not",
                "source",
                "x",
            ]
        ),
        _json,
        max_size=5,
    ),
)
def test_hypothesis_rpc_payloads_get_one_clean_reply(harness, method, args):
    if method == "learn" and args.get("name") == fuzz.KEEP:
        args["replace"] = False  # a replace of the kept skill is what it asks for, not a loss
    payload = json.dumps({"version": 1, "args": args}).encode()
    _check(harness, *harness.rpc(method, payload))


@_examples(80)
@given(seed=st.integers(0, 2**32 - 1))
def test_generated_rpc_payloads_get_one_clean_reply(harness, seed):
    method, payload = fuzz.rpc_payload(random.Random(seed), harness.demo, harness.csv_text)
    _check(harness, *harness.rpc(method, payload))


@_examples(60)
@given(
    text=st.one_of(
        st.sampled_from(fuzz._QUERIES),
        st.text(max_size=60),
        st.lists(
            st.sampled_from(
                [
                    "skill(S)",
                    ":-",
                    "not",
                    "#include",
                    '"/etc/passwd"',
                    "#script",
                    "(",
                    ")",
                    ".",
                    "X",
                    "1..9",
                    ",",
                    "#show",
                    "#const",
                    "{",
                    "}",
                    "=",
                    "\x00",
                    "%*",
                ]
            ),
            max_size=10,
        ).map(" ".join),
    )
)
def test_queries_get_answers_or_a_clean_error(harness, text):
    outcome, detail = harness.rpc("query", json.dumps({"args": {"query": text}}).encode())
    _check(harness, outcome, detail)
    if "#include" in text or "#script" in text:
        assert outcome == "error"


@pytest.mark.parametrize(
    "text",
    [
        "p(X) :- not q(X).",  # clingo: "unsafe variables in:", the rule, a note: three lines
        "a :- b(X), X > Y.",
        "\x1b[2J p(1).",  # a terminal escape, echoed by clingo's lexer error
        "p(1). % \x1b]52;c;aGVsbG8=\x07\n q(",
    ],
)
def test_a_query_error_is_one_printable_line_over_rpc_and_the_command_line(harness, text, capsys):
    outcome, detail = harness.rpc("query", json.dumps({"args": {"query": text}}).encode())
    assert outcome == "error" and detail.isprintable(), detail
    assert main(["query", text, "--kb", str(harness.root / "kb")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("cobt: error: the query ") and err.count("\n") == 1, err
    assert err.rstrip("\n").isprintable(), err


def test_include_and_script_are_refused(harness):
    for text in ('#include "/etc/passwd".', "#script (python) import os #end."):
        outcome, detail = harness.rpc("query", json.dumps({"args": {"query": text}}).encode())
        assert outcome == "error" and detail.startswith(f"[{p.BAD_REQUEST}]"), detail


def test_the_campaign_counts_its_cases_in_a_worker_and_loses_nothing():
    figures = fuzz.campaign(cases=40, seed=11)
    d = figures.as_dict()
    assert d["tried"] == 40
    assert d["clean_errors"] + d["accepted_with_warning"] + d["accepted"] >= 38
    assert d["multiline_errors"] == {}, figures.failures
    assert (d["tracebacks"], d["hangs"], d["data_lost"], d["silent"]) == (0, 0, 0, 0), (
        figures.failures
    )
    assert "tracebacks             0" in figures.lines()
