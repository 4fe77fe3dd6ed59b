import pytest

from cobt.errors import CobtError, KnowledgeBaseError, one_line
from cobt.services.protocol import INTERNAL, ServiceError

CLINGO = (
    "query:1:1-18: error: unsafe variables in:\n"
    "  p(X):-[#inc_base];not q(X).\n"
    "query:1:3-4: note: 'X' is unsafe\n"
)


def test_clingo_messages_of_several_lines_become_one():
    assert one_line(CLINGO) == (
        "query:1:1-18: error: unsafe variables in: p(X):-[#inc_base];not q(X).; "
        "query:1:3-4: note: 'X' is unsafe"
    )


def test_control_characters_are_shown_as_escapes():
    assert one_line("name 'a\x1b[2Jb'\tbad\x07") == "name 'a\\x1b[2Jb'\\tbad\\x07"


@pytest.mark.parametrize("error", [CobtError(CLINGO), KnowledgeBaseError("a\r\nb\n\n c\x1b")])
def test_every_cobt_error_reads_as_one_printable_line(error):
    assert str(error).isprintable() and str(error)


def test_an_error_reply_carries_one_line():
    assert ServiceError(INTERNAL, CLINGO).as_dict()["message"].isprintable()
