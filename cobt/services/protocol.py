"""The wire protocol of CoBT's zenoh services, version 1 (``services/README.md`` documents it).

Every RPC is a zenoh query on ``<prefix>/<service>/<method>``; its payload is a UTF-8 JSON
*request* and the answer is one reply: a JSON *result* on success, a zenoh error reply carrying a
JSON *error* otherwise::

    request  {"version": 1, "id": "c7-12", "args": {...}}        (every key optional; empty = {})
    result   {"version": 1, "id": "c7-12", "method": "skills/get", "ok": true,  "result": {...}}
    error    {"version": 1, "id": "c7-12", "method": "skills/get", "ok": false,
              "error": {"code": "not_found", "message": "no skill 'cube' in kb; ..."}}

This module holds what both sides need: key expressions, the method table with each method's
arguments, request validation (messages name the argument, the offending value and what would be
valid), the size limits, the error codes and exceptions, and the encoding of a skill record.

Long because it is the whole wire contract (keys, envelopes, every method's argument checks, error codes) and must match services/README.md line by line.
"""

from __future__ import annotations

import base64
import functools
import hashlib
import io
import json
import logging
import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cobt import errors
from cobt.errors import CobtError, one_line

log = logging.getLogger("cobt.services")

VERSION = 1
"""The protocol version this CoBT speaks; a request naming another is refused."""

# --- limits -------------------------------------------------------------------------------------
MAX_REQUEST_BYTES = 32 * 1024 * 1024
"""A request payload larger than this is refused unread (a 20 s demonstration at 500 Hz is ~1.5 MB
of CSV text)."""
MAX_SAMPLES = 200_000  # 400 s at 500 Hz
MAX_OBJECTS = 16
MAX_STATES = 1_000
MAX_TEXT = 4_096  # query programs, condition atoms, labels
MAX_ID = 128

NAME_RE = re.compile(r"[A-Za-z][A-Za-z0-9_-]{0,63}")
"""Skill names, robot ids and object names: what ``cobt.knowledge_base.check_name`` accepts, and
safe as one chunk of a key expression."""
PREFIX_RE = re.compile(r"[A-Za-z0-9_-]{1,64}(/[A-Za-z0-9_-]{1,64}){0,3}")

# --- error codes --------------------------------------------------------------------------------
NOT_UTF8 = "not_utf8"
INVALID_JSON = "invalid_json"
TOO_LARGE = "too_large"
BAD_REQUEST = "bad_request"
KNOWLEDGE_BASE = "knowledge_base"
UNSUPPORTED_VERSION = "unsupported_version"
UNKNOWN_METHOD = "unknown_method"
NOT_FOUND = "not_found"
EXISTS = "exists"
INVALID_DEMONSTRATION = "invalid_demonstration"
LEARN_FAILED = "learn_failed"
CONFLICTED = "conflicted"
COMPOSITION_FAILED = "composition_failed"
BUSY = "busy"
NOT_AVAILABLE = "not_available"
PLANNER_UNREACHABLE = "planner_unreachable"
UNVERIFIED = "unverified"
EXECUTION_FAILED = "execution_failed"
FAILED = "failed"
INTERNAL = "internal"
# raised on the client side only
UNREACHABLE = "unreachable"
TIMEOUT = "timeout"
GONE = "gone"
NOT_AUTHORIZED = "not_authorized"
BAD_REPLY = "bad_reply"

ERROR_CODES = (
    NOT_UTF8,
    INVALID_JSON,
    TOO_LARGE,
    BAD_REQUEST,
    UNSUPPORTED_VERSION,
    UNKNOWN_METHOD,
    NOT_FOUND,
    EXISTS,
    KNOWLEDGE_BASE,
    INVALID_DEMONSTRATION,
    LEARN_FAILED,
    CONFLICTED,
    COMPOSITION_FAILED,
    BUSY,
    NOT_AVAILABLE,
    PLANNER_UNREACHABLE,
    UNVERIFIED,
    EXECUTION_FAILED,
    FAILED,
    INTERNAL,
)


class ServiceError(CobtError):
    """An RPC failed. ``code`` is one of the error codes above; ``method`` the RPC."""

    def __init__(self, code: str, message: str, method: str = ""):
        super().__init__(message)
        self.code = code
        self.message = one_line(message)
        self.method = method

    def as_dict(self) -> dict[str, str]:
        return {"code": self.code, "message": self.message}


class RequestError(ServiceError):
    """A request is malformed or cannot be served; the service answers it with an error reply."""


class RemoteError(ServiceError):
    """The service answered with an error reply."""


class Unreachable(ServiceError):
    """No service answered: it is not running, or not reachable through the zenoh network."""


class NotAuthorized(Unreachable):
    """The service is alive but its answer never came: zenoh's access control dropped the query
    (the user lacks the role), or the service could not be reached."""


class Timeout(ServiceError):
    """The service did not answer within the timeout."""


class Gone(ServiceError):
    """The service's liveliness token disappeared while a client waited for its answer."""


def printable(text: str, newlines: bool = False) -> str:
    """``text`` from the wire made safe to print: control characters (terminal escapes, carriage
    returns; line breaks too unless ``newlines``) shown as ``\\x1b``-style escapes."""
    return "".join(
        c if c.isprintable() or (newlines and c == "\n") else c.encode("unicode_escape").decode()
        for c in text
    )


# --- key expressions ----------------------------------------------------------------------------
PLANNER = "planner"
ROBOT = "robot"
ALIVE = "alive"
STATUS = "status"
TREE = "tree"
# what skills/get answers: one skill, or a composite's goal-adapted component skills
SKILL = "skill"
COMPOSITE = "composite"
FIGURES = ("segmentation", "tree")
"""What ``skills/figure`` draws."""
FIGURE_TYPES = {"svg": "image/svg+xml", "png": "image/png"}
"""The file formats of ``skills/figure`` and their media types."""


def planner_key(prefix: str, method: str = "") -> str:
    return f"{prefix}/{PLANNER}/{method}" if method else f"{prefix}/{PLANNER}"


def robot_key(prefix: str, robot: str, method: str = "") -> str:
    return f"{prefix}/{ROBOT}/{robot}/{method}" if method else f"{prefix}/{ROBOT}/{robot}"


def check_prefix(prefix: str) -> str:
    return _checked(
        "prefix",
        prefix,
        PREFIX_RE,
        "1–4 '/'-separated chunks of letters, digits, '_' or '-' (no wildcards)",
    )


def check_id(kind: str, name: str) -> str:
    return _checked(kind, name, NAME_RE, "1–64 letters, digits, '_' or '-', starting with a letter")


def _checked(kind: str, value: str, pattern: re.Pattern[str], rule: str) -> str:
    """``value`` if it is a string that ``pattern`` matches whole, else the request error that
    says what it must be (``rule``)."""
    if not isinstance(value, str) or not pattern.fullmatch(value):
        raise RequestError(BAD_REQUEST, f"{kind} {value!r} is not valid: use {rule}")
    return value


# --- argument specifications --------------------------------------------------------------------


def _type_name(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "boolean"
    if isinstance(value, (int, float)):
        return "number"
    if isinstance(value, str):
        return "string"
    if isinstance(value, list):
        return "array"
    if isinstance(value, dict):
        return "object"
    return type(value).__name__


def _shown(value: Any) -> str:
    text = json.dumps(value) if isinstance(value, (str, int, float, bool)) or value is None else ""
    if text and len(text) <= 60:
        return f"{text} ({_type_name(value)})"
    return f"a{'n' if _type_name(value)[0] in 'aeiou' else ''} {_type_name(value)}"


def _bad(where: str, expected: str, value: Any) -> RequestError:
    return RequestError(BAD_REQUEST, f"{where}: expected {expected}, got {_shown(value)}")


def _at_most(where: str, value: Any, hi: float, unit: str) -> Any:
    """``value`` if its length is at most ``hi``, else a ``too_large`` RequestError."""
    if len(value) > hi:
        raise RequestError(TOO_LARGE, f"{where}: {len(value)} {unit}; at most {int(hi)}")
    return value


@dataclass(frozen=True)
class Arg:
    """One argument of a method: ``kind`` one of name, text, int, number, bool, list, object,
    any; ``lo``/``hi`` bound numbers (inclusive) and the length of texts and lists."""

    kind: str
    required: bool = False
    default: Any = None
    lo: float | None = None
    hi: float | None = None
    unit: str = ""
    help: str = ""

    def check(self, where: str, value: Any) -> Any:
        kind = self.kind
        if kind == "name":
            if not isinstance(value, str):
                raise _bad(where, "a name (string)", value)
            if not NAME_RE.fullmatch(value):
                raise RequestError(
                    BAD_REQUEST,
                    f"{where}: {value[:80]!r} is not a valid name; use 1–64 letters, digits, '_' or "
                    "'-', starting with a letter",
                )
            return value
        if kind == "text":
            if not isinstance(value, str):
                raise _bad(where, "a string", value)
            return _at_most(
                where, value, self.hi if self.hi is not None else MAX_TEXT, "characters"
            )
        if kind == "bool":
            if not isinstance(value, bool):
                raise _bad(where, "true or false", value)
            return value
        if kind in ("int", "number"):
            ok = isinstance(value, int) if kind == "int" else isinstance(value, (int, float))
            if isinstance(value, bool) or not ok:
                raise _bad(where, "an integer" if kind == "int" else "a number", value)
            if not math.isfinite(value):
                raise _bad(where, "a finite number", value)
            if (self.lo is not None and value < self.lo) or (
                self.hi is not None and value > self.hi
            ):
                unit = f" {self.unit}" if self.unit else ""
                raise RequestError(
                    BAD_REQUEST,
                    f"{where}: {value}{unit} is outside {self.lo:g}–{self.hi:g}{unit}",
                )
            return float(value) if kind == "number" else value
        if kind == "list":
            if not isinstance(value, list):
                raise _bad(where, "an array", value)
            return value if self.hi is None else _at_most(where, value, self.hi, "items")
        if kind == "object":
            if not isinstance(value, dict):
                raise _bad(where, "an object", value)
            return value
        return value


@dataclass(frozen=True)
class Method:
    """An RPC: its arguments, whether they are free-form (passed on to a stage unchecked beyond
    JSON), and what it does."""

    name: str
    args: Mapping[str, Arg] = field(default_factory=dict)
    help: str = ""
    exclusive: tuple[tuple[str, ...], ...] = ()  # groups of which exactly one must be given

    def check_args(self, args: Any) -> dict[str, Any]:
        if not isinstance(args, dict):
            raise _bad("args", "an object", args)
        if not args.keys() <= self.args.keys():
            unknown = sorted(set(args) - set(self.args))
            valid = ", ".join(self.args) or "none"
            raise RequestError(
                BAD_REQUEST,
                f"args: unknown argument {unknown[0][:64]!r} for {self.name} (valid: {valid})",
            )
        out: dict[str, Any] = {}
        for key, spec in self.args.items():
            if key in args and args[key] is not None:
                out[key] = spec.check(f"args.{key}", args[key])
            elif spec.required:
                raise RequestError(BAD_REQUEST, f"args.{key} is required for {self.name}")
            elif spec.default is not None:
                out[key] = spec.default
        for group in self.exclusive:
            given = [k for k in group if k in out]
            if len(given) != 1:
                names = " or ".join(f"args.{k}" for k in group)
                what = "both" if len(given) > 1 else "none"
                raise RequestError(
                    BAD_REQUEST, f"{self.name} needs exactly one of {names}, got {what}"
                )
        return out


def _by_name(*methods: Method) -> dict[str, Method]:
    """A service's method table: each of ``methods`` by its name."""
    return {m.name: m for m in methods}


_NAME = Arg("name", required=True)
PLANNER_METHODS = _by_name(
    Method("ping", help="liveness and version of the planner"),
    Method(
        "learn",
        {
            "name": _NAME,
            "csv": Arg("text", hi=MAX_REQUEST_BYTES, help="the demonstration CSV text"),
            "arrays": Arg(
                "object",
                help='{"t": [N], "ee": [N][7], "gripper": [N], "objects": {name: [N][7]}}',
            ),
            "source": Arg("text", hi=512, help="where the demonstration came from"),
            "target": Arg("name"),
            "goal": Arg("name"),
            "threshold": Arg("number", lo=0.001, hi=0.5, unit="m"),
            "store": Arg("bool", default=True),
            "replace": Arg("bool", default=True),
        },
        "learn a skill from one demonstration; the result is `cobt learn --json`'s summary",
        exclusive=(("csv", "arrays"),),
    ),
    Method("skills/list", help="every stored skill, one line each, and the composites"),
    Method("skills/show", {"name": _NAME}, "a skill's summary, conditions and tree"),
    Method(
        "skills/get",
        {
            "name": _NAME,
            "nonce": Arg("text", hi=MAX_ID, help="a robot's fresh nonce, echoed in the signature"),
        },
        "a skill's full record (or a composite's adapted skills), to ship it to a robot; "
        "signed when the planner has a signing key",
    ),
    Method("skills/delete", {"name": _NAME}, "delete a stored skill or composite"),
    Method(
        "skills/figure",
        {
            "name": _NAME,
            "figure": Arg("text", default="tree", hi=16, help="segmentation or tree"),
            "format": Arg("text", default="svg", hi=8, help="svg or png"),
        },
        "a skill's segmentation figure or tree picture (a composite's tree), as a file",
    ),
    Method(
        "conditions",
        {
            "states": Arg("list", required=True, hi=MAX_STATES),
            "times": Arg("list", hi=MAX_STATES),
        },
        "pre/effect conditions and conflicts derived from grounded states (logic only)",
    ),
    Method(
        "query",
        {"query": Arg("text", required=True)},
        "an ASP query over every skill in the knowledge base",
    ),
    Method(
        "explain",
        {"name": _NAME, "action": Arg("int", lo=1, hi=10_000), "why_not": Arg("text", hi=256)},
        "why each condition of a skill is there, or why one is absent",
    ),
    Method(
        "compose",
        {
            "scene": Arg("object", required=True, help="a cobt-scene goal scene document"),
            "name": _NAME,
            "store": Arg("bool", default=True),
        },
        "a composite skill for a goal scene, composed from the stored skills",
    ),
)

ROBOT_METHODS = _by_name(
    Method("ping", help="liveness, task and state of the robot"),
    Method(
        "execute",
        {
            "skill": _NAME,
            "seed": Arg("int", default=0, lo=0, hi=2**31 - 1),
            "reverse": Arg("bool", default=False),
            "placements": Arg("object"),
            "max_time_s": Arg("number", lo=0.01, hi=3600, unit="s"),
            "force": Arg("bool", default=False),
        },
        "fetch a skill or composite from the planner and execute it; answers when the tree "
        "finishes",
    ),
    Method("stop", help="stop the running execution (its execute call answers 'stopped')"),
    Method("status", help="the latest status of the robot"),
)


# --- requests -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Request:
    method: str
    args: dict[str, Any]
    id: str | None = None


def _no_constants(name: str) -> Any:
    raise ValueError(f"{name} is not a JSON number")


def decode_json(data: bytes, what: str = "request") -> Any:
    """Strict JSON (no NaN/Infinity) from UTF-8 bytes, or a RequestError naming the problem."""
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise RequestError(
            NOT_UTF8,
            f"{what} payload is not UTF-8: byte {data[exc.start]:#04x} at offset {exc.start}",
        ) from None
    try:
        return _DECODER.decode(text)
    except json.JSONDecodeError as exc:
        raise RequestError(
            INVALID_JSON,
            f"{what} payload is not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}",
        ) from None
    except RecursionError:
        raise RequestError(INVALID_JSON, f"{what} payload nests too deeply") from None
    except ValueError as exc:  # NaN/Infinity, integers beyond the digit limit
        raise RequestError(INVALID_JSON, f"{what} payload is not valid JSON: {exc}") from None


_DECODER = json.JSONDecoder(parse_constant=_no_constants)


def parse_request(method: str, payload: bytes | None, methods: Mapping[str, Method]) -> Request:
    """Validate a request for ``method`` (already checked to be in ``methods``)."""
    if payload is None or len(payload) == 0:
        envelope: Any = {}
    else:
        if len(payload) > MAX_REQUEST_BYTES:
            raise RequestError(
                TOO_LARGE, f"request payload is {len(payload)} bytes; at most {MAX_REQUEST_BYTES}"
            )
        envelope = decode_json(payload)
    if not isinstance(envelope, dict):
        raise _bad("request", 'an object {"version": 1, "args": {...}}', envelope)
    if not envelope.keys() <= _ENVELOPE_KEYS:  # the keys are sorted for a bad request only
        unknown = sorted(set(envelope) - _ENVELOPE_KEYS)
        raise RequestError(
            BAD_REQUEST, f"request: unknown key {unknown[0][:64]!r} (valid: version, id, args)"
        )
    version = envelope.get("version", VERSION)
    if isinstance(version, bool) or not isinstance(version, int):
        raise _bad("request.version", "an integer", version)
    if version != VERSION:
        raise RequestError(
            UNSUPPORTED_VERSION,
            f"request uses protocol version {version}; this service speaks version {VERSION}",
        )
    rid = envelope.get("id")
    if rid is not None and (not isinstance(rid, str) or len(rid) > MAX_ID):
        raise _bad("request.id", f"a string of at most {MAX_ID} characters", rid)
    args = methods[method].check_args(envelope.get("args", {}))
    return Request(method, args, rid)


_ENVELOPE_KEYS = frozenset(("version", "id", "args"))


def encode_request(args: Mapping[str, Any] | None = None, rid: str | None = None) -> bytes:
    body: dict[str, Any] = {"version": VERSION, "args": dict(args or {})}
    if rid is not None:
        body["id"] = rid
    return _encode(body)


def encode_result(method: str, result: Any, rid: str | None) -> bytes:
    return _encode({"version": VERSION, "id": rid, "method": method, "ok": True, "result": result})


def encode_error(method: str, error: ServiceError, rid: str | None) -> bytes:
    body = {"version": VERSION, "id": rid, "method": method, "ok": False, "error": error.as_dict()}
    return _encode_error(body)


def _compact_encoder(allow_nan: bool) -> Callable[[Any], bytes]:
    """Compact JSON as UTF-8 bytes, the C encoder made once. ``json.dumps`` and
    ``JSONEncoder.encode`` make a new one on every call (a fifth of a no-op RPC's time in the
    service), each with a fresh table of the containers being encoded, which catches a cycle;
    this one keeps no such table (a failed call would leave it dirty): what the services encode
    is built afresh from JSON values, and a cycle would end in RecursionError, the same internal
    error reply."""
    encoder = json.JSONEncoder(allow_nan=allow_nan, separators=(",", ":"))
    make = getattr(json.encoder, "c_make_encoder", None)
    try:  # the accelerator's constructor is CPython's own: any other Python uses the encoder
        default = json.JSONEncoder().default  # TypeError for what JSON cannot hold
        ascii_string = json.encoder.encode_basestring_ascii
        encode = make(None, default, ascii_string, None, ":", ",", False, False, allow_nan)  # type: ignore[misc]
    except TypeError:  # no accelerator (None is not callable) or another signature
        return lambda value: encoder.encode(value).encode()
    return lambda value: "".join(encode(value, 0)).encode()


_encode = _compact_encoder(allow_nan=False)
_encode_error = _compact_encoder(allow_nan=True)


def decode_reply(data: bytes, method: str, is_error: bool) -> Any:
    """The result of a reply, or raises :class:`RemoteError` for an error reply."""
    try:
        body = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError):
        text = data[:200].decode("utf-8", "replace")
        if is_error and text == "Timeout":
            raise Timeout(TIMEOUT, f"{method}: no answer before the timeout", method) from None
        raise ServiceError(
            BAD_REPLY, f"{method}: the reply is not protocol JSON: {text!r}", method
        ) from None
    if not isinstance(body, dict) or body.get("version") != VERSION:
        raise ServiceError(
            BAD_REPLY, f"{method}: the reply is not protocol version {VERSION}", method
        )
    if is_error or not body.get("ok"):
        error = body.get("error")
        err = error if isinstance(error, dict) else {}
        raise RemoteError(
            str(err.get("code", INTERNAL)), str(err.get("message", "unknown error")), method
        )
    return body.get("result")


# --- the arguments that need more than a type check ---------------------------------------------


def _numbers(where: str, value: Any, n: int | None = None) -> list:
    if not isinstance(value, list):
        raise _bad(where, "an array of numbers", value)
    if n is not None and len(value) != n:
        raise RequestError(BAD_REQUEST, f"{where}: {len(value)} values; expected {n}")
    for i, x in enumerate(value):
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            raise _bad(f"{where}[{i}]", "a number", x)
    return value


def _rows(where: str, value: Any, n: int, width: int) -> list:
    if not isinstance(value, list):
        raise _bad(where, f"an array of {n} rows of {width} numbers", value)
    if len(value) != n:
        raise RequestError(BAD_REQUEST, f"{where}: {len(value)} rows; args.arrays.t has {n}")
    for i, row in enumerate(value):
        _numbers(f"{where}[{i}]", row, width)
    return value


@dataclass(frozen=True)
class DemonstrationArrays:
    """A demonstration sent as arrays: ``t`` (N,) s; ``ee`` (N, 7) x, y, z m, qw, qx, qy, qz;
    ``gripper`` (N,) closedness; ``objects`` name → (N, 7), robot base frame."""

    t: np.ndarray
    ee: np.ndarray
    gripper: np.ndarray
    objects: dict[str, np.ndarray]


def check_arrays(value: dict) -> DemonstrationArrays:
    where = "args.arrays"
    unknown = sorted(set(value) - {"t", "ee", "gripper", "objects"})
    if unknown:
        raise RequestError(
            BAD_REQUEST,
            f"{where}: unknown key {unknown[0][:64]!r} (valid: t, ee, gripper, objects)",
        )
    for key in ("t", "ee", "gripper", "objects"):
        if key not in value:
            raise RequestError(BAD_REQUEST, f"{where}.{key} is required")
    t = value["t"]
    if isinstance(t, list) and len(t) > MAX_SAMPLES:
        raise RequestError(TOO_LARGE, f"{where}.t: {len(t)} samples; at most {MAX_SAMPLES}")
    n = len(_numbers(f"{where}.t", t))
    _rows(f"{where}.ee", value["ee"], n, 7)
    _numbers(f"{where}.gripper", value["gripper"], n)
    objects = value["objects"]
    if not isinstance(objects, dict) or not objects:
        raise _bad(f"{where}.objects", "an object {name: [N][7]} with at least one object", objects)
    if len(objects) > MAX_OBJECTS:
        raise RequestError(
            TOO_LARGE, f"{where}.objects: {len(objects)} objects; at most {MAX_OBJECTS}"
        )
    for name, rows in objects.items():
        if not NAME_RE.fullmatch(name):
            raise RequestError(
                BAD_REQUEST, f"{where}.objects: {name[:64]!r} is not a valid object name"
            )
        _rows(f"{where}.objects.{name}", rows, n, 7)
    return DemonstrationArrays(
        np.asarray(t, float),
        np.asarray(value["ee"], float),
        np.asarray(value["gripper"], float),
        {k: np.asarray(v, float) for k, v in objects.items()},
    )


def demonstration_arrays(demo) -> dict[str, Any]:
    """The ``args.arrays`` of a :class:`cobt.demonstration.Demonstration`."""
    return {
        "t": demo.t.tolist(),
        "ee": np.hstack([demo.ee_positions, demo.ee_quaternions]).tolist(),
        "gripper": demo.gripper.tolist(),
        "objects": {o.name: np.hstack([o.positions, o.quaternions]).tolist() for o in demo.objects},
    }


def check_placements(
    value: dict, where: str = "args.placements"
) -> dict[str, tuple[float, float, float]]:
    out = {}
    if len(value) > MAX_OBJECTS:
        raise RequestError(TOO_LARGE, f"{where}: {len(value)} objects; at most {MAX_OBJECTS}")
    for name, p in value.items():
        if not NAME_RE.fullmatch(name):
            raise RequestError(BAD_REQUEST, f"{where}: {name[:64]!r} is not a valid object name")
        _numbers(f"{where}.{name}", p, 3)
        if not all(math.isfinite(x) for x in p):
            raise _bad(f"{where}.{name}", "finite [x m, y m, yaw rad]", p)
        if max(abs(p[0]), abs(p[1])) > 2.0:
            raise RequestError(
                BAD_REQUEST, f"{where}.{name}: ({p[0]}, {p[1]}) m is beyond 2 m of the robot base"
            )
        out[name] = (float(p[0]), float(p[1]), float(p[2]))
    return out


def check_times(value: list, where: str = "args.times") -> list[float]:
    _numbers(where, value)
    if not all(math.isfinite(x) for x in value):
        raise _bad(where, "finite numbers (seconds)", value)
    return [float(x) for x in value]


# --- skill records ------------------------------------------------------------------------------


def encode_skill(meta: dict, arrays: Mapping[str, np.ndarray], facts: str) -> dict[str, Any]:
    """A skill record (:func:`cobt.knowledge_base.skill_to_record`) as JSON: the metadata, the
    ASP facts and the weights as base64 of .npz bytes with their sha256 (never pickle)."""
    buf = io.BytesIO()
    np.savez(buf, **{k: np.asarray(v) for k, v in arrays.items()})  # type: ignore[arg-type]  # numpy's stub checks **kwds against allow_pickle: bool
    data = buf.getvalue()
    return {
        "record": meta,
        "facts": facts,
        "arrays": {
            "format": "npz",
            "encoding": "base64",
            "sha256": hashlib.sha256(data).hexdigest(),
            "data": base64.b64encode(data).decode("ascii"),
        },
    }


def decode_skill(value: Any, from_record: Callable[[dict, dict, str], Any]):
    """The skill of an :func:`encode_skill` value, checked; ``from_record`` is
    :func:`cobt.knowledge_base.skill_from_record`."""
    what = "skill record"
    if not isinstance(value, dict) or not {"record", "facts", "arrays"} <= set(value):
        raise ServiceError(BAD_REPLY, f"{what}: expected an object with record, facts and arrays")
    arrays = value["arrays"]
    if (
        not isinstance(arrays, dict)
        or arrays.get("format") != "npz"
        or arrays.get("encoding") != "base64"
    ):
        raise ServiceError(BAD_REPLY, f"{what}: arrays must be base64 npz")
    try:
        data = base64.b64decode(str(arrays.get("data", "")), validate=True)
    except ValueError as exc:
        raise ServiceError(BAD_REPLY, f"{what}: arrays.data is not base64 ({exc})") from None
    if hashlib.sha256(data).hexdigest() != arrays.get("sha256"):
        raise ServiceError(BAD_REPLY, f"{what}: arrays.data does not match its sha256 (corrupted)")
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            loaded = {k: npz[k] for k in npz.files}
        if not isinstance(value["record"], dict) or not isinstance(value["facts"], str):
            raise TypeError("record must be an object and facts a string")
        return from_record(value["record"], loaded, value["facts"])
    except (OSError, ValueError, KeyError, TypeError, IndexError) as exc:
        raise ServiceError(BAD_REPLY, f"{what} is malformed: {exc}") from None


# --- answering a query --------------------------------------------------------------------------

_CODES = (  # most specific first
    (errors.SkillNotFoundError, NOT_FOUND),
    (errors.KnowledgeBaseError, KNOWLEDGE_BASE),
    (errors.DemonstrationError, INVALID_DEMONSTRATION),
    (errors.SegmentationError, LEARN_FAILED),
    (errors.GroundingError, LEARN_FAILED),
    (errors.LogicError, BAD_REQUEST),
    (errors.SimulationError, EXECUTION_FAILED),
    (errors.ExecutionError, EXECUTION_FAILED),
    (errors.SignatureError, UNVERIFIED),
)


def error_code(exc: CobtError) -> str:
    """The error code of a CoBT error raised while serving a request."""
    if isinstance(exc, ServiceError):
        return exc.code
    for kind, code in _CODES:
        if isinstance(exc, kind):
            return code
    return FAILED


@functools.cache
def _json_encoding():
    """zenoh's JSON encoding, made once (a string is parsed into one on every reply)."""
    import zenoh  # the services only: the protocol's checks are used without a session too

    return zenoh.Encoding.APPLICATION_JSON


def answer(
    query,
    base: str,
    methods: Mapping[str, Method],
    serve: Callable[[Request], Any],
    key: str | None = None,
) -> None:
    """Answer one zenoh ``query`` on ``<base>/<method>``: validate it, ``serve`` it, reply with
    the result or an error reply. Never raises; always finalises the query. ``key``: the query's
    key expression as text, when the caller has it already.

    Lean on purpose: a no-op RPC is this function and a zenoh round trip, and its Python runs
    with cold caches (in the service, between requests, several times what it costs in a loop)."""
    method, rid = "", None
    try:
        key_expr = query.key_expr
        key = str(key_expr) if key is None else key
        method = key[len(base) + 1 :] if key.startswith(base + "/") else ""
        if method not in methods:
            shown = method if len(method) <= 80 else method[:80] + "…"
            raise RequestError(
                UNKNOWN_METHOD,
                f"{base} has no method {shown!r} (query on {key[:160]!r}); methods: "
                + ", ".join(methods),
            )
        parameters = query.parameters
        params = [k for k, _ in parameters if not k.startswith("_")] if parameters else ()
        if params:
            raise RequestError(
                BAD_REQUEST,
                f"selector parameter {params[0][:64]!r} is not used: send the arguments as the JSON "
                'payload {"version": 1, "args": {...}}',
            )
        payload = query.payload
        if payload is not None and len(payload) > MAX_REQUEST_BYTES:
            raise RequestError(
                TOO_LARGE, f"request payload is {len(payload)} bytes; at most {MAX_REQUEST_BYTES}"
            )
        request = parse_request(
            method, payload.to_bytes() if payload is not None else None, methods
        )
        rid = request.id
        result = serve(request)
        # the query's own key expression: a string would be parsed and checked again
        query.reply(key_expr, encode_result(method, result, rid), encoding=_json_encoding())
    except CobtError as exc:
        code = error_code(exc)
        if code == INTERNAL:
            log.exception("%s: %s failed", base, method or "?")
        _reply_err(query, method, ServiceError(code, str(exc)), rid)
    except Exception as exc:  # a bug must cost one request, never the service
        log.exception("%s: %s failed", base, method or "?")
        _reply_err(
            query,
            method,
            ServiceError(INTERNAL, f"internal error: {type(exc).__name__}: {str(exc)[:300]}"),
            rid,
        )
    finally:
        try:
            query.drop()
        except Exception:  # already finalised
            pass


def _reply_err(query, method: str, error: ServiceError, rid: str | None) -> None:
    try:
        query.reply_err(encode_error(method, error, rid), encoding=_json_encoding())
    except Exception as exc:  # the querier gave up (timeout) or its session closed
        log.warning("could not send the error reply to %s: %s", method or "?", exc)
