"""Who may use CoBT's services: zenoh user/password authentication and access-control rules.

Two files, both written by ``cobt serve credentials DIR``:

- the **access file** (``access.json``), kept by the process the others connect to (the planner
  on one machine, the router across machines)::

      {"users": {"alice": {"password": "…", "roles": ["read", "teach", "operate"]},
                 "arm1": {"password": "…", "roles": ["robot"], "robots": ["r1"]}, …}}

  (``robots``, optional: the only robot ids a ``robot`` user may serve and claim; any without it)

- one **credentials file** per process (``alice.cred``): the single line ``user:password``, what
  zenoh's ``transport/auth/usrpwd`` sends when the process connects.

The listening process refuses, at the zenoh handshake, a connection whose user and password are
not in its access file, and its access-control rules (default deny) let each user's messages
through by role. A denied query gets no reply at all (zenoh drops it), which the client reports as
"not authorized or not reachable". Rules apply to what crosses the listener's links, so on one
machine every other process is a zenoh client of the planner (no direct links between them).

Roles and what they allow (``<p>`` is the prefix; every authenticated user sees liveliness and may
ping the planner and the robots):

- ``read``: skills/list, skills/show, skills/get, skills/figure, conditions, query, explain;
  robot status and the status and tree streams;
- ``teach``: learn, compose, skills/delete;
- ``operate``: a robot's execute and stop;
- ``planner``: serve ``<p>/planner/**`` (only it may answer there: nobody can pose as the planner);
- ``robot``: serve ``<p>/robot/*/**`` (``<p>/robot/<id>/**`` for its ``robots`` only), publish
  status and tree, claim a robot id, fetch skills.
"""

from __future__ import annotations

import json
import os
import secrets
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .protocol import NAME_RE, RequestError

BAD_ACCESS = "bad_access"

ROLES = ("read", "teach", "operate", "planner", "robot")
READ_METHODS = (
    "skills/list",
    "skills/show",
    "skills/get",
    "skills/figure",
    "conditions",
    "query",
    "explain",
)
TEACH_METHODS = ("learn", "compose", "skills/delete")
OPERATE_METHODS = ("execute", "stop")

DEFAULT_USERS: dict[str, tuple[str, ...]] = {
    "planner": ("planner",),
    "robot": ("robot",),
    "operator": ("read", "teach", "operate"),
    "reader": ("read",),
}
"""Who ``cobt serve credentials`` creates unless told otherwise."""

PASSWORD_CHARS = frozenset(
    "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789-_.~!@#$%^&*+=?"
)


class AccessError(RequestError):
    """An access or credentials file is missing or malformed, or an insecure set-up refused."""

    def __init__(self, message: str):
        super().__init__(BAD_ACCESS, message)


def _check_user(user: Any, where: str) -> str:
    if not isinstance(user, str) or not NAME_RE.fullmatch(user):
        raise AccessError(
            f"{where}: user {str(user)[:64]!r} is not valid: use 1–64 letters, digits, '_' or "
            "'-', starting with a letter"
        )
    return user


def _check_password(password: Any, where: str) -> str:
    if not isinstance(password, str) or not 8 <= len(password) <= 256:
        raise AccessError(f"{where}: the password must be a string of 8–256 characters")
    if not set(password) <= PASSWORD_CHARS:
        raise AccessError(
            f"{where}: the password may hold only letters, digits and -_.~!@#$%^&*+=? "
            "(no spaces, colons or control characters)"
        )
    return password


@dataclass(frozen=True)
class Credentials:
    """The user and password this process authenticates with."""

    user: str
    password: str = field(repr=False)


@dataclass(frozen=True)
class Access:
    """The users a listening process accepts: name → (password, roles)."""

    users: Mapping[str, tuple[str, tuple[str, ...]]]
    robot_ids: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    """user → the only robot ids it may serve (a ``robot`` user not here may serve any)."""

    def with_role(self, role: str) -> list[str]:
        return sorted(u for u, (_, roles) in self.users.items() if role in roles)


def _read(path: str | Path, what: str) -> str:
    try:
        return Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise AccessError(f"cannot read the {what} {path}: {exc}") from None


def read_credentials(path: str | Path) -> Credentials:
    """The ``user:password`` line of a credentials file."""
    text = _read(path, "credentials file").strip()
    user, sep, password = text.partition(":")
    if not sep or "\n" in text:
        raise AccessError(f"{path}: expected one line 'user:password'")
    return Credentials(_check_user(user, str(path)), _check_password(password, str(path)))


def read_access(path: str | Path) -> Access:
    """The users of an access file (see the module docstring), checked."""
    try:
        doc = json.loads(_read(path, "access file"))
    except ValueError as exc:
        raise AccessError(f"{path}: not valid JSON ({exc})") from None
    users = doc.get("users") if isinstance(doc, dict) else None
    if not isinstance(users, dict) or not users:
        raise AccessError(f'{path}: expected {{"users": {{name: {{"password", "roles"}}}}}}')
    out, robot_ids = {}, {}
    for user, entry in users.items():
        where = f"{path}: users.{str(user)[:64]}"
        _check_user(user, str(path))
        if not isinstance(entry, dict) or not {"password", "roles"} <= set(entry) <= {
            "password",
            "roles",
            "robots",
        }:
            raise AccessError(f"{where}: expected the keys password, roles and (optional) robots")
        roles = entry["roles"]
        if not isinstance(roles, list) or not all(r in ROLES for r in roles):
            raise AccessError(f"{where}.roles: expected a list of {', '.join(ROLES)}")
        out[user] = (_check_password(entry["password"], where), tuple(roles))
        if "robots" in entry:
            robot_ids[user] = _check_robot_ids(user, tuple(roles), entry["robots"], where)
    return Access(out, robot_ids)


def _check_robot_ids(user: str, roles: tuple[str, ...], ids: Any, where: str) -> tuple[str, ...]:
    if "robot" not in roles:
        raise AccessError(f"{where}.robots: only a user with the robot role serves robot ids")
    if not isinstance(ids, list) or not ids:
        raise AccessError(f"{where}.robots: expected a list of robot ids")
    for robot_id in ids:
        _check_user(robot_id, f"{where}.robots")
    return tuple(ids)


def write_credentials(
    directory: str | Path,
    users: Mapping[str, Sequence[str]],
    robot_ids: Mapping[str, Sequence[str]] | None = None,
) -> list[Path]:
    """Create ``access.json`` and one ``<user>.cred`` per user in ``directory`` (readable by
    the owner only), with random passwords; refuses to overwrite. ``robot_ids``: user → the only
    robot ids it may serve. Returns the files written."""
    root = Path(directory)
    robot_ids = dict(robot_ids or {})
    for user, roles in users.items():
        _check_user(user, "--user")
        bad = [r for r in roles if r not in ROLES]
        if bad or not roles:
            raise AccessError(f"user {user}: roles {list(roles)}; choose from {', '.join(ROLES)}")
    for user, ids in robot_ids.items():
        if user not in users:
            raise AccessError(f"robot ids for {user!r}, who is not among the users")
        _check_robot_ids(user, tuple(users[user]), list(ids), f"user {user}")
    files = [root / "access.json"] + [root / f"{u}.cred" for u in users]
    existing = [f for f in files if f.exists()]
    if existing:
        raise AccessError(f"{existing[0]} exists; choose another directory or remove it")
    try:
        root.mkdir(parents=True, exist_ok=True, mode=0o700)
        passwords = {u: secrets.token_urlsafe(24) for u in users}
        doc = {"users": {u: {"password": passwords[u], "roles": list(r)} for u, r in users.items()}}
        for user, ids in robot_ids.items():
            doc["users"][user]["robots"] = list(ids)
        _write_private(files[0], json.dumps(doc, indent=2) + "\n")
        for user in users:
            _write_private(root / f"{user}.cred", f"{user}:{passwords[user]}\n")
    except OSError as exc:
        raise AccessError(f"cannot write the credentials into {root}: {exc}") from None
    return files


def _write_private(path: Path, text: str) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as out:
        out.write(text)


def dictionary_file(access: Access) -> str:
    """A private temporary file in zenoh's usrpwd dictionary format (``user:password`` lines);
    zenoh reads it when the session opens, so the caller deletes it right after."""
    fd, path = tempfile.mkstemp(prefix="cobt-usrpwd-", suffix=".txt")
    with os.fdopen(fd, "w", encoding="utf-8") as out:
        out.writelines(f"{u}:{pw}\n" for u, (pw, _) in access.users.items())
    return path


# --- access-control rules -----------------------------------------------------------------------


def _rule(rid: str, messages: Sequence[str], flow: str, keys: Sequence[str]) -> dict[str, Any]:
    return {
        "id": rid,
        "messages": list(messages),
        "flows": [flow],
        "permission": "allow",
        "key_exprs": list(keys),
    }


def _serve_rules(role: str, keys: Sequence[str]) -> list[dict[str, Any]]:
    """Rules for a user that answers queries on ``keys``: queries go to it, replies come back."""
    return [
        _rule(f"{role}-queryable", ["declare_queryable"], "ingress", keys),
        _rule(f"{role}-queries", ["query"], "egress", keys),
        _rule(f"{role}-replies", ["reply"], "ingress", keys),
    ]


def _call_rules(role: str, keys: Sequence[str]) -> list[dict[str, Any]]:
    """Rules for a user that calls ``keys``: its queries go in, the replies go back out."""
    return [
        _rule(f"{role}-queries", ["query"], "ingress", keys),
        _rule(f"{role}-replies", ["reply"], "egress", keys),
    ]


def _robot_rules(rid: str, prefix: str, robot_id: str) -> list[dict[str, Any]]:
    """What a robot serving ``robot_id`` (``*``: any) needs: its queryable, its streams and
    tokens, and fetching skills from the planner."""
    robot = f"{prefix}/robot/{robot_id}"
    return [
        *_serve_rules(rid, [f"{robot}/**"]),
        *_call_rules(f"{rid}-fetch", [f"{prefix}/planner/skills/get"]),
        _rule(f"{rid}-streams", ["put"], "ingress", [f"{robot}/status", f"{robot}/tree"]),
        _rule(
            f"{rid}-tokens", ["liveliness_token"], "ingress", [f"{robot}/alive", f"{robot}/claim/*"]
        ),
    ]


def acl_config(access: Access, prefix: str) -> dict[str, Any]:
    """zenoh's ``access_control`` section for ``access`` on ``prefix``: default deny, one
    policy per role (see the module docstring)."""
    planner, robot = f"{prefix}/planner", f"{prefix}/robot/*"
    streams = [f"{robot}/status", f"{robot}/tree"]
    rules = {
        "everyone": [
            _rule("everyone-see", ["liveliness_token"], "egress", [f"{prefix}/**"]),
            _rule(
                "everyone-watch",
                ["declare_liveliness_subscriber", "liveliness_query"],
                "ingress",
                [f"{prefix}/**"],
            ),
            *_call_rules("everyone", [f"{planner}/ping", f"{robot}/ping"]),
        ],
        "read": [
            *_call_rules("read", [f"{planner}/{m}" for m in READ_METHODS] + [f"{robot}/status"]),
            _rule("read-subscribe", ["declare_subscriber"], "ingress", streams),
            _rule("read-streams", ["put"], "egress", streams),
        ],
        "teach": _call_rules("teach", [f"{planner}/{m}" for m in TEACH_METHODS]),
        "operate": _call_rules("operate", [f"{robot}/{m}" for m in OPERATE_METHODS]),
        "planner": [
            *_serve_rules("planner", [f"{planner}/**"]),
            _rule("planner-alive", ["liveliness_token"], "ingress", [f"{planner}/alive"]),
        ],
        "robot": _robot_rules("robot", prefix, "*"),
    }
    holders = {"everyone": sorted(access.users), **{r: access.with_role(r) for r in ROLES}}
    holders["robot"] = [u for u in holders["robot"] if u not in access.robot_ids]
    for user, ids in access.robot_ids.items():  # a subject of its own, its ids only
        rules[f"robot-{user}"] = [
            r
            for i, robot_id in enumerate(ids)
            for r in _robot_rules(f"robot-{user}-{i}", prefix, robot_id)
        ]
        holders[f"robot-{user}"] = [user]
    used = [group for group in rules if holders[group]]
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": [r for group in used for r in rules[group]],
        "subjects": [{"id": group, "usernames": holders[group]} for group in used],
        "policies": [
            {"rules": [r["id"] for r in rules[group]], "subjects": [group]} for group in used
        ],
    }
