"""The project's exceptions: one base class, one subclass per kind of failure.

Messages name the input, the offending value and what would be valid.
"""


def one_line(text: str) -> str:
    """``text`` as one printable line: its lines (clingo's messages run over several) stripped and
    joined with "; " (after a colon, with a space), blank ones dropped; the other control
    characters (terminal escapes) shown as ``\\x1b``-style escapes."""
    joined = ""
    for line in (ln.strip() for ln in text.splitlines()):
        if line:
            joined += ("" if not joined else " " if joined.endswith(":") else "; ") + line
    return "".join(c if c.isprintable() else c.encode("unicode_escape").decode() for c in joined)


class CobtError(Exception):
    """Base class of every error CoBT raises on purpose. Its text is one printable line
    (:func:`one_line`), whatever its message holds: it reaches a terminal or an RPC reply."""

    def __str__(self) -> str:
        return one_line(super().__str__())


class DemonstrationError(CobtError):
    """A demonstration (CSV file or arrays) is malformed: names the column, row and reason."""


class SegmentationError(CobtError):
    """No usable actions could be found in a demonstration."""


class GroundingError(CobtError):
    """Target/goal roles or states cannot be determined."""


class LogicError(CobtError):
    """The ASP programs could not be solved, or their input is malformed."""


class KnowledgeBaseError(CobtError):
    """A knowledge-base directory or skill is missing, corrupt or from a newer version."""


class SkillNotFoundError(KnowledgeBaseError):
    """No skill of that name is stored."""


class SimulationError(CobtError):
    """The simulated robot or scene cannot be built or driven as asked."""


class ExecutionError(CobtError):
    """A skill cannot be executed (conflicted, wrong task, missing object)."""


class FigureError(CobtError):
    """A figure cannot be drawn or written as asked (file type, missing or changed source)."""


class BtcppError(CobtError):
    """BehaviorTree.CPP (behaviortreepy) is unavailable, or refused or failed to run a tree."""


class TreeImportError(CobtError):
    """An edited behaviour-tree XML is refused: names the file, the line and the reason."""


class SignatureError(CobtError):
    """What a robot fetched is not verifiably the planner's: unsigned, signed by another key,
    changed after signing, or signed for another skill or request. Names which."""
