"""``cobt serve …`` and ``cobt call …``: registered into the ``cobt`` command by :func:`register`.

    cobt serve planner [--kb DIR] [--prefix cobt] [--listen E] [--connect E]
    cobt serve robot --id r1 --task pick_place [--connect E] [--planner-prefix cobt] [--speed 1]
    cobt serve router --access auth/access.json              # where zenohd is not installed
    cobt serve web [--http 127.0.0.1:8080] [--connect E]     # the live view in the browser
    cobt serve credentials auth                              # users, roles, passwords (0600)
    cobt serve tls tls --host 10.0.0.2                       # a CA and a certificate per process
    cobt serve keys keys                                     # the planner's signing key pair
    cobt call ping [--count 1000]
    cobt call learn demo.csv --name cube_to_tray
    cobt call execute cube_to_tray --robot r1 --watch

``cobt call`` exits 0 on success, 1 when an execution ends without success, 2 on an error reply
or bad input, 3 when the service is not reachable, not authorized or goes away, 4 on a timeout.

Long because it holds the parsers and printers of every ``cobt serve`` and ``cobt call`` method, one short function each.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..services.endpoints import LOCAL_ENDPOINT
from .common import bounded_float, positive_int

if TYPE_CHECKING:
    from ..services.config import Network

# The services' modules (zenoh's configuration, the protocol, access rules, TLS) are imported
# in the functions that run a service or a call: every ``cobt`` command registers this module's
# options, and ``cobt learn`` needs none of them.

EXIT_FAILED, EXIT_ERROR, EXIT_UNREACHABLE, EXIT_TIMEOUT = 1, 2, 3, 4

SERVE_EPILOG = f"""On one machine (no --connect) the services are zenoh peers meeting at {LOCAL_ENDPOINT},
where the planner listens. Across machines, run a zenoh router (zenohd, or `cobt serve router`) and
give every service and caller --connect tcp/ROUTER_HOST:7447.

credentials (zenoh user/password authentication and access control, default deny):
  cobt serve credentials auth          # auth/access.json + planner.cred robot.cred operator.cred reader.cred
  cobt serve planner --kb kb --access auth/access.json
  cobt serve robot --id r1 --task pick_place --credentials auth/robot.cred
  cobt call --credentials auth/operator.cred execute cube_to_tray --robot r1
The process the others connect to (the planner, or the router across machines) takes --access and
refuses at the handshake any user or password not in it; each role (read, teach, operate, planner,
robot) may use only its own methods, and a denied call gets no reply, reported as
"not authorized or not reachable". Without --access nothing listens beyond 127.0.0.1 unless
--insecure is given.

TLS (zenoh's tls/ transport, mutual authentication: a process without a certificate of the set-up's
CA gets no session):
  cobt serve tls tls --host 10.0.0.2   # tls/ca.pem, tls/ca.key, tls/router/, tls/planner/, tls/robot/, ...
  cobt serve router --listen tls/0.0.0.0:7447 --tls tls/router --access auth/access.json
  cobt serve robot --id r1 --task pick_place --connect tls/10.0.0.2:7447 --tls tls/robot --credentials auth/robot.cred
With --tls every endpoint is tls/HOST:PORT.

signed skills (a robot given the planner's public key executes only what the planner signed):
  cobt serve keys keys                 # keys/signing.key (0600, the planner's) + keys/planner.pub
  cobt serve planner --kb kb --signing-key keys/signing.key
  cobt serve robot --id r1 --task pick_place --planner-key keys/planner.pub
`cobt serve tls` writes them too: tls/planner/signing.key and planner.pub in every folder, which
--tls picks up. A robot given the planner's key refuses (error unverified) an unsigned, forged or
replayed skill; without one it executes whatever answers <prefix>/planner/skills/get.
COBT_CREDENTIALS, COBT_ACCESS, COBT_TLS, COBT_SIGNING_KEY and COBT_PLANNER_KEY name the files when
the options are not given."""

CALL_EPILOG = """examples:
  cobt call ping --count 1000
  cobt call learn demo.csv --name cube_to_tray
  cobt call skills
  cobt call explain cube_to_tray --action 3
  cobt call execute cube_to_tray --robot r1 --watch
  cobt call --connect tcp/10.0.0.2:7447 robots
  cobt call --credentials auth/operator.cred learn demo.csv --name cube_to_tray
                                   # as a user of an access-controlled planner (cobt serve --help)

exit status: 0 ok, 1 execution without success, 2 error reply or bad input,
3 service unreachable, gone or not authorized, 4 timeout"""


def register(sub, add, kb_arg) -> None:
    """Add the service subcommands to the ``cobt`` argument parser (``sub`` its subparsers,
    ``add(name, fn, help)`` the helper that creates one, ``kb_arg(sp)`` adds ``--kb``)."""
    fmt = argparse.RawDescriptionHelpFormatter
    serve = add(
        "serve",
        _no_service,
        "run a zenoh service: the planner, a robot, a router or the live view",
        "Run one of CoBT's zenoh services until interrupted (Ctrl-C or SIGTERM).\n\n"
        + SERVE_EPILOG,
    )
    services = serve.add_subparsers(dest="service", metavar="SERVICE")
    services.required = True

    def service(name, fn, help_, description, epilog=SERVE_EPILOG):
        sp = services.add_parser(
            name, help=help_, description=description, epilog=epilog, formatter_class=fmt
        )
        sp.set_defaults(fn=fn)
        return sp

    sp = service(
        "planner",
        _serve_planner,
        "learn, skills, conditions, query, explain, compose",
        "The planner: serves the knowledge base on <prefix>/planner/<method>.",
    )
    kb_arg(sp)
    _prefix_arg(sp)
    sp.add_argument(
        "--workers", type=positive_int, default=4, help="requests served at once (default 4)"
    )
    sp.add_argument(
        "--signing-key",
        metavar="FILE",
        default=os.environ.get("COBT_SIGNING_KEY"),
        help="sign every skill served to robots with this key (signing.key from `cobt serve "
        "keys`; default: $COBT_SIGNING_KEY, else signing.key of the --tls folder if there)",
    )
    add_network_args(sp)
    _access_args(sp)

    sp = service(
        "robot",
        _serve_robot,
        "a simulated robot executing skills",
        "A robot: owns a simulated UR5e in one task's scene and "
        "executes skills fetched from the planner; publishes status and the "
        "live tree on <prefix>/robot/<id>/status and .../tree.",
    )
    sp.add_argument("--id", required=True, metavar="NAME", help="the robot's id in key expressions")
    sp.add_argument("--task", required=True, metavar="TASK", help="the scene, e.g. pick_place")
    _prefix_arg(sp)
    sp.add_argument(
        "--planner-prefix",
        metavar="PREFIX",
        default=None,
        help="the planner's prefix to fetch skills from (default: --prefix)",
    )
    sp.add_argument(
        "--speed",
        type=_speed,
        default=1.0,
        help="simulated seconds per wall second: 1 real time (default), 0 as fast as possible",
    )
    sp.add_argument(
        "--planner-key",
        metavar="FILE",
        default=os.environ.get("COBT_PLANNER_KEY"),
        help="the planner's public key (planner.pub): execute only skills it signed (default: "
        "$COBT_PLANNER_KEY, else planner.pub of the --tls folder if there; without one, "
        "skills are not verified)",
    )
    add_network_args(sp)

    sp = service(
        "router",
        _serve_router,
        "a zenoh router (for machines without zenohd)",
        "A zenoh router that services and callers on other machines connect to with --connect.",
        epilog=None,
    )
    sp.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        default=None,
        help="endpoint to listen on (default tcp/0.0.0.0:7447); repeatable",
    )
    sp.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        default=None,
        help="another router to connect to; repeatable",
    )
    _prefix_arg(sp)
    _credentials_arg(sp)
    _access_args(sp)

    sp = service(
        "web",
        _serve_web,
        "the live view in the browser: skills, figures, robots, runs",
        "The live operator view: joins the services as a caller (like `cobt call`) "
        "and serves web pages of the skills and composites (tables, explanations, figures, "
        "XML), the robots that are up, and a run page that starts or stops an execution and "
        "shows the tree's node statuses live. Open http://HOST:PORT/ in a browser.",
    )
    sp.add_argument(
        "--http",
        metavar="HOST:PORT",
        default="127.0.0.1:8080",
        help="where to serve the pages (default 127.0.0.1:8080; loopback only unless --insecure)",
    )
    sp.add_argument(
        "--insecure",
        action="store_true",
        help="serve the pages beyond loopback: the view has no login, anyone who reaches it "
        "may start and stop executions with its credentials",
    )
    _prefix_arg(sp)
    add_network_args(sp)

    sp = service(
        "credentials",
        _serve_credentials,
        "create users, roles and passwords for authenticated services",
        "Create DIR/access.json (every user's password and roles, for the process "
        "the others connect to) and DIR/<user>.cred (one user's 'user:password', for "
        "--credentials), readable by their owner only, with random passwords.",
    )
    sp.add_argument("directory", metavar="DIR", help="where to write the files (created)")
    sp.add_argument(
        "--user",
        action="append",
        metavar="NAME=ROLE[,ROLE]",
        type=_user_roles,
        default=None,
        help="a user and its roles (read, teach, operate, planner, robot); repeatable; default: "
        "planner=planner robot=robot operator=read,teach,operate reader=read",
    )
    sp.add_argument(
        "--robot-ids",
        action="append",
        metavar="NAME=ID[,ID]",
        type=_user_roles,
        default=None,
        help="the only robot ids user NAME (a robot) may serve and claim; repeatable; default: any",
    )

    sp = service(
        "tls",
        _serve_tls,
        "create a certificate authority and a TLS certificate per process",
        "Create DIR/ca.pem and DIR/ca.key (the set-up's certificate authority; the "
        "key stays in DIR) and, for each process NAME, DIR/NAME/ with cert.pem, key.pem "
        "(readable by its owner only) and ca.pem: give that folder to the process with --tls "
        "DIR/NAME. The certificates are valid for loopback and each --host; with --tls every "
        "link is zenoh's tls/ transport with mutual authentication. Needs the openssl command.",
    )
    sp.add_argument("directory", metavar="DIR", help="where to write the files (created)")
    sp.add_argument(
        "--name",
        action="append",
        metavar="NAME",
        default=None,
        help="a process to make a certificate for; repeatable; default: router planner robot "
        "operator reader",
    )
    sp.add_argument(
        "--host",
        action="append",
        metavar="HOST",
        default=None,
        help="a host name or IP address the listening processes are reached at (the router's, "
        "across machines); repeatable; loopback is always included",
    )

    sp = services.add_parser(
        "keys",
        help="create the planner's signing key and its public key for the robots",
        description="Create DIR/signing.key (the planner's Ed25519 signing key, readable by its "
        "owner only: --signing-key) and DIR/planner.pub (its public key, for every robot: "
        "--planner-key). The planner then signs every skill it serves and a robot given the "
        "public key executes only what verifies. `cobt serve tls` writes the same pair into its "
        "folders.",
        epilog=SERVE_EPILOG,
        formatter_class=fmt,
    )
    sp.set_defaults(fn=_serve_keys)
    sp.add_argument("directory", metavar="DIR", help="where to write the files (created)")

    call = add(
        "call",
        _no_service,
        "call a planner or robot service over zenoh",
        "Call one RPC of the planner or of a robot and print its answer.\n\n" + CALL_EPILOG,
    )
    _call_options(call, suppress=False)
    methods = call.add_subparsers(dest="method", metavar="METHOD")
    methods.required = True

    def method(name, fn, help_):
        mp = methods.add_parser(name, help=help_, description=help_, formatter_class=fmt)
        mp.set_defaults(fn=_calling(fn))
        _call_options(mp, suppress=True)
        return mp

    mp = method("ping", _call_ping, "check that the planner (or a robot) answers; time round trips")
    mp.add_argument("--robot", metavar="ID", help="ping this robot instead of the planner")
    mp.add_argument(
        "--count",
        type=positive_int,
        default=1,
        help="ping N times and print the median and p99 round trip",
    )
    mp = method("learn", _call_learn, "learn a skill on the planner from a demonstration CSV")
    mp.add_argument("demo", metavar="DEMO.csv")
    mp.add_argument("--name", required=True)
    mp.add_argument("--target", metavar="OBJ")
    mp.add_argument("--goal", metavar="OBJ")
    mp.add_argument("--threshold", type=float, metavar="M", help="near threshold in metres")
    _no_store_arg(mp, "learn and report, but do not store the skill")
    mp.add_argument(
        "--no-replace",
        dest="replace",
        action="store_false",
        help="refuse if a skill of that name is stored",
    )
    method("skills", _call_skills, "list the planner's skills")
    mp = method("show", _call_show, "a skill's conditions and tree")
    mp.add_argument("name")
    mp = method("get", _call_get, "a skill's full record (JSON), as shipped to robots")
    mp.add_argument("name")
    mp.add_argument("-o", "--output", metavar="FILE", help="write the record here")
    mp = method("delete", _call_delete, "delete a skill from the planner's knowledge base")
    mp.add_argument("name")
    mp = method(
        "conditions", _call_conditions, "derive conditions from grounded states (JSON file)"
    )
    mp.add_argument("states", metavar="STATES.json")
    mp = method("query", _call_query, "an ASP query over every skill of the planner")
    mp.add_argument("query")
    mp = method("explain", _call_explain, "why each condition of a skill is there")
    mp.add_argument("name")
    mp.add_argument("--action", type=positive_int, metavar="K")
    mp.add_argument("--why-not", metavar="ATOM", help="why ATOM (e.g. eff(3,g,close)) is absent")
    mp = method("compose", _call_compose, "compose a goal scene (cobt-scene JSON) from the skills")
    mp.add_argument("scene", metavar="SCENE.json")
    mp.add_argument("--name", required=True, help="the composite's name")
    _no_store_arg(mp, "compose and report, but do not store the composite")
    method("robots", _call_robots, "the robots alive on the network")
    mp = method("execute", _call_execute, "execute a skill on a robot and wait for the outcome")
    mp.add_argument("name", metavar="SKILL")
    mp.add_argument("--robot", required=True, metavar="ID")
    mp.add_argument("--seed", type=int, default=0, help="placement seed (default 0)")
    mp.add_argument(
        "--reverse", action="store_true", help="place objects for the reverse direction"
    )
    mp.add_argument(
        "--max-time",
        type=float,
        dest="max_time_s",
        metavar="S",
        help="simulated seconds before giving up",
    )
    mp.add_argument("--force", action="store_true", help="execute a skill with conflicts")
    mp.add_argument("--watch", action="store_true", help="print the status stream meanwhile")
    mp.add_argument("--tree", action="store_true", help="print the live tree meanwhile")
    mp = method("stop", _call_stop, "stop a robot's execution")
    mp.add_argument("--robot", required=True, metavar="ID")
    mp = method("status", _call_status, "a robot's latest status")
    mp.add_argument("--robot", required=True, metavar="ID")
    mp = method("watch", _call_watch, "print a robot's status (or tree) stream until Ctrl-C")
    mp.add_argument("--robot", required=True, metavar="ID")
    mp.add_argument("--tree", action="store_true", help="print the tree instead of the status")


# --- argument helpers ---------------------------------------------------------------------------


def _no_store_arg(parser, help_: str) -> None:
    parser.add_argument("--no-store", dest="store", action="store_false", help=help_)


def _credentials_arg(parser, suppress: bool = False) -> None:
    parser.add_argument(
        "--credentials",
        metavar="FILE",
        default=argparse.SUPPRESS if suppress else os.environ.get("COBT_CREDENTIALS"),
        help="a 'user:password' file (from `cobt serve credentials`) to authenticate with "
        "(default: $COBT_CREDENTIALS)",
    )
    parser.add_argument(
        "--tls",
        metavar="DIR",
        default=argparse.SUPPRESS if suppress else os.environ.get("COBT_TLS"),
        help="this process's certificate folder (DIR/NAME from `cobt serve tls DIR`): every "
        "link is tls/ with mutual authentication, endpoints are tls/HOST:PORT (default: $COBT_TLS)",
    )


def _access_args(parser) -> None:
    parser.add_argument(
        "--access",
        metavar="FILE",
        default=os.environ.get("COBT_ACCESS"),
        help="admit only the users of this access.json (from `cobt serve credentials`), each "
        "to its roles' methods (default: $COBT_ACCESS)",
    )
    parser.add_argument(
        "--insecure",
        action="store_true",
        help="listen beyond 127.0.0.1 without --access: anyone who reaches it may do anything",
    )


def _user_roles(text: str) -> tuple[str, tuple[str, ...]]:
    """``NAME=A,B`` (a user's roles, or a robot user's ids) as ``(NAME, (A, B))``."""
    user, sep, values = text.partition("=")
    if not sep or not values:
        raise argparse.ArgumentTypeError(f"{text!r}: expected NAME=VALUE[,VALUE], e.g. alice=read")
    return user, tuple(v.strip() for v in values.split(","))


def add_network_args(parser, suppress: bool = False) -> None:
    """``--connect``, ``--listen``, ``--mode``, ``--config`` on an argparse parser.
    ``suppress``: the options repeat a parent parser's (given after a sub-command)."""
    d = (lambda v: argparse.SUPPRESS) if suppress else (lambda v: v)
    parser.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        default=d(None),
        help="zenoh router (or peer) to connect to, e.g. tcp/10.0.0.2:7447; "
        "repeatable; implies client mode (default: peer mode on this machine, "
        f"meeting at {LOCAL_ENDPOINT})",
    )
    parser.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        default=d(None),
        help="endpoint to accept zenoh connections on; repeatable",
    )
    parser.add_argument(
        "--mode",
        choices=("peer", "client"),
        default=d(None),
        help="zenoh mode (default: client with --connect or --credentials, else peer)",
    )
    parser.add_argument(
        "--zenoh-config",
        dest="zenoh_config",
        metavar="FILE",
        default=d(None),
        help="start from this zenoh JSON5 configuration file",
    )
    _credentials_arg(parser, suppress)


def network_from_args(args, mode: str | None = None) -> Network:
    from ..services.access import read_access, read_credentials
    from ..services.config import Network
    from ..services.tls import read_tls

    credentials = getattr(args, "credentials", None)
    access = getattr(args, "access", None)
    tls = getattr(args, "tls", None)
    return Network(
        mode=mode or getattr(args, "mode", None),
        listen=tuple(getattr(args, "listen", None) or ()),
        connect=tuple(getattr(args, "connect", None) or ()),
        config_file=getattr(args, "zenoh_config", None),
        credentials=read_credentials(credentials) if credentials else None,
        access=read_access(access) if access else None,
        prefix=getattr(args, "prefix", "cobt"),
        insecure=getattr(args, "insecure", False),
        tls=read_tls(tls) if tls else None,
    )


def _speed(text: str) -> float:
    return bounded_float(
        text,
        "a number",
        lambda v: 0 <= v <= 1000,
        "{v} is outside 0–1000 (0 = as fast as possible)",
    )


def _timeout(text: str) -> float:
    return bounded_float(
        text, "a number of seconds", lambda v: 0 < v <= 86400, "{v} s is outside 0–86400 s"
    )


def _prefix_arg(parser, suppress: bool = False) -> None:
    parser.add_argument(
        "--prefix",
        default=argparse.SUPPRESS if suppress else "cobt",
        help="key expression prefix of the services (default cobt)",
    )


def _call_options(parser, suppress: bool) -> None:
    d = (lambda v: argparse.SUPPRESS) if suppress else (lambda v: v)
    _prefix_arg(parser, suppress)
    parser.add_argument(
        "--timeout",
        type=_timeout,
        metavar="S",
        default=d(None),
        help="seconds to wait for the answer (default: 10; learn 120; execute 3600)",
    )
    parser.add_argument(
        "--json", action="store_true", default=d(False), help="print the answer as JSON"
    )
    add_network_args(parser, suppress)


def _no_service(args) -> int:  # pragma: no cover - argparse requires a sub-command
    return EXIT_ERROR


@contextlib.contextmanager
def _serving(network: Network, role: str) -> Iterator[tuple[Any, threading.Event]]:
    """``(session, stop)``: the service's zenoh session, closed when the block ends, and an event
    set by Ctrl-C or SIGTERM. While the session opens (it waits for its router or planner, in
    zenoh's native code that Python's signal handlers cannot interrupt), the signals keep their
    default: they end the process."""
    from ..services.config import open_session

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_DFL)
    session = open_session(network, role, wait=True)
    try:
        stop = threading.Event()
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())
        yield session, stop
    finally:
        session.close()


def _logging() -> None:
    import logging  # not at the top: every ``cobt`` command imports this module

    logging.basicConfig(
        level=logging.INFO,
        stream=sys.stderr,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )


# --- serve --------------------------------------------------------------------------------------


def _key_file(given: str | None, tls: str | None, name: str) -> str | None:
    """The key file given, else file ``name`` of the --tls folder when it is there."""
    if given:
        return given
    if tls and (Path(tls) / name).is_file():
        return str(Path(tls) / name)
    return None


def _serve_planner(args) -> int:
    from ..knowledge_base import KnowledgeBase
    from ..services import planner, signing
    from ..services import protocol as p

    _logging()
    p.check_prefix(args.prefix)
    kb = KnowledgeBase(args.kb)
    network = network_from_args(args)
    key_file = _key_file(args.signing_key, args.tls, signing.SIGNING_KEY_FILE)
    key = signing.read_signing_key(key_file) if key_file else None
    with _serving(network, "planner") as (session, stop):
        signs = f"signing skills with {key.fingerprint} ({key_file})" if key else "skills unsigned"
        print(
            f"planner: prefix {args.prefix}, knowledge base {kb.root} ({len(kb.names())} skills), "
            f"{signs}, {network.describe('planner')}",
            flush=True,
        )
        planner.run(session, kb, args.prefix, stop, args.workers, key)
    return 0


def _serve_robot(args) -> int:
    from ..services import protocol as p
    from ..services import robot, signing
    from ..sim.tasks import get_task

    _logging()
    p.check_prefix(args.prefix)
    p.check_id("robot id", args.id)
    get_task(args.task)
    network = network_from_args(args)
    key_file = _key_file(args.planner_key, args.tls, signing.PUBLIC_KEY_FILE)
    key = signing.read_planner_key(key_file) if key_file else None
    with _serving(network, "robot") as (session, stop):
        verifies = (
            f"executing only skills signed by {key.fingerprint} ({key_file})"
            if key
            else "skills NOT verified (no --planner-key)"
        )
        print(
            f"robot {args.id}: task {args.task}, prefix {args.prefix}, planner prefix "
            f"{args.planner_prefix or args.prefix}, speed {args.speed:g}, {verifies}, "
            f"{network.describe('robot')}",
            flush=True,
        )
        robot.run(
            session, args.id, args.task, args.prefix, args.planner_prefix, args.speed, stop, key
        )
    return 0


def _serve_router(args) -> int:
    network = network_from_args(args, mode="router")
    with _serving(network, "router") as (_session, stop):
        print(f"router: {network.describe('router')}", flush=True)
        stop.wait()
    return 0


def _serve_web(args) -> int:
    from ..services import protocol as p
    from ..web import server

    _logging()
    p.check_prefix(args.prefix)
    host, port = server.parse_http(args.http, args.insecure)
    net = network_from_args(args)
    with _client(net, args.prefix) as client:
        shown = f"[{host}]" if ":" in host else host
        print(
            f"web: http://{shown}:{port}/ (prefix {args.prefix}, {net.describe('caller')})",
            flush=True,
        )
        server.serve(client, host, port)
    return 0


def _client(net, prefix: str):
    """A services client on ``net`` (what ``cobt call`` and ``cobt serve web`` both use)."""
    from ..services.client import Client

    return Client(
        net.connect,
        net.listen,
        net.mode,
        prefix,
        config_file=net.config_file,
        credentials=net.credentials,
        tls=net.tls,
    )


def _serve_tls(args) -> int:
    from ..services.signing import PUBLIC_KEY_FILE, SIGNING_KEY_FILE
    from ..services.tls import DEFAULT_NAMES, write_tls

    written = write_tls(args.directory, tuple(args.name or DEFAULT_NAMES), tuple(args.host or ()))
    print(f"wrote {written[0]} and {written[0].with_suffix('.key')} (the CA: keep ca.key here)")
    for folder in written[1:]:
        files = ["cert.pem", "key.pem", "ca.pem"]
        files += [k for k in (SIGNING_KEY_FILE, PUBLIC_KEY_FILE) if (folder / k).exists()]
        print(f"wrote {folder}/ ({', '.join(files)}: --tls {folder})")
    return 0


def _serve_keys(args) -> int:
    from ..services.signing import read_signing_key, write_keys

    key, public = write_keys(args.directory)
    fp = read_signing_key(key).fingerprint
    print(f"wrote {key} (the planner's signing key {fp}, owner only: --signing-key {key})")
    print(f"wrote {public} (its public key, for every robot: --planner-key {public})")
    return 0


def _serve_credentials(args) -> int:
    from ..services.access import DEFAULT_USERS, write_credentials

    users = dict(args.user) if args.user else DEFAULT_USERS
    files = write_credentials(args.directory, users, dict(args.robot_ids or ()))
    print(f"wrote {files[0]} (every user's password and roles: give it to the planner or router)")
    for path, (user, roles) in zip(files[1:], users.items(), strict=True):
        print(f"wrote {path} (user {user}, roles {', '.join(roles)}: --credentials {path})")
    return 0


# --- call ---------------------------------------------------------------------------------------


def _calling(fn):
    """Run a ``cobt call`` method with a client, mapping failures to exit codes."""

    def run(args) -> int:
        from ..services import protocol as p

        try:
            with _client(network_from_args(args), args.prefix) as client:
                return fn(client, args)
        except p.ServiceError as exc:
            code = {
                p.UNREACHABLE: EXIT_UNREACHABLE,
                p.GONE: EXIT_UNREACHABLE,
                p.NOT_AUTHORIZED: EXIT_UNREACHABLE,
                p.TIMEOUT: EXIT_TIMEOUT,
            }.get(exc.code, EXIT_ERROR)
            if args.json:
                print(json.dumps({"ok": False, "error": exc.as_dict()}))
            print(f"cobt: error [{exc.code}]: {p.printable(exc.message)}", file=sys.stderr)
            return code

    return run


def _timeout_of(args, default: float) -> float:
    return args.timeout if args.timeout is not None else default


def _out(args, result, text: str | None = None) -> None:
    """Print the answer: JSON, or ``text`` with the control characters it may carry from the
    request or the knowledge base (a skill's ``source``) escaped."""
    from ..services import protocol as p

    if args.json or text is None:
        print(json.dumps(result, indent=2))
    else:
        print(p.printable(text, newlines=True))


def _call_ping(client, args) -> int:
    if args.count > 1:
        stats = client.round_trip(args.count, args.robot)
        who = f"robot {args.robot}" if args.robot else "planner"
        _out(
            args,
            stats,
            f"{stats['n']} pings to the {who}: median {stats['median_ms']:.3f} ms, "
            f"p99 {stats['p99_ms']:.3f} ms, max {stats['max_ms']:.3f} ms",
        )
        return 0
    import time

    t0 = time.perf_counter()
    if args.robot:
        r = client.robot(args.robot, "ping", timeout=_timeout_of(args, 10.0))
        text = f"robot {r['robot']}: task {r['task']}, " + (
            f"executing {r['skill']} (run {r['run']})" if r["busy"] else "idle"
        )
    else:
        r = client.planner("ping", timeout=_timeout_of(args, 10.0))
        text = (
            f"planner on prefix {r['prefix']}: protocol {r['protocol']}, cobt {r['cobt']}, "
            f"up {r['uptime_s']:.1f} s"
        )
    ms = (time.perf_counter() - t0) * 1000
    _out(args, r, f"{text} ({ms:.1f} ms)")
    return 0


def _cell(d: dict) -> str:
    return ", ".join(f"{v}={d[v]}" for v in ("g", "o", "e") if v in d) or "—"


def _summary_table(summary: dict) -> str:
    rows = [("action", "pre", "eff", "relative object", "t (s)")]
    for a in summary["actions"]:
        rows.append(
            (
                f"{a['index']} {a['label']}",
                _cell(a["pre"]),
                _cell(a["eff"]),
                a["relative_object"],
                f"{a['t_start']:.2f}–{a['t_end']:.2f}",
            )
        )
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    lines += [f"conflict [{c['kind']}] {c['message']}" for c in summary["conflicts"]]
    return "\n".join(lines)


def _call_learn(client, args) -> int:
    kw = {
        k: getattr(args, k) for k in ("target", "goal", "threshold") if getattr(args, k) is not None
    }
    s = client.learn_file(
        args.demo,
        args.name,
        store=args.store,
        replace=args.replace,
        timeout=_timeout_of(args, 120.0),
        **kw,
    )
    head = (
        f"learned {s['skill']!r} on the planner: target {s['target']}, goal {s['goal']}, "
        f"{len(s['actions'])} actions from {s['n_samples']} samples "
        f"({s['timing_s'].get('total', 0) * 1000:.0f} ms)"
        + ("" if s.get("stored", True) else ", not stored")
    )
    _out(args, s, head + "\n" + _summary_table(s))
    return 0


def _call_skills(client, args) -> int:
    from ..services import protocol as p

    r = client.planner("skills/list", timeout=_timeout_of(args, 10.0))
    lines = [
        f"{s['skill']:<24} {s['target']} -> {s['goal']}  {s['actions']} actions  "
        + p.printable(str(s["source"]))
        + (f"  {s['conflicts']} conflict(s)" if s["conflicts"] else "")
        for s in r["skills"]
    ]
    lines += [
        f"{u['skill']:<24} UNREADABLE: {p.printable(str(u['error']))}" for u in r["unreadable"]
    ]
    lines += [f"{c:<24} composite" for c in r.get("composites", ())]
    _out(args, r, "\n".join(lines) if lines else "no skills on the planner")
    return 0


def _call_show(client, args) -> int:
    from ..services import protocol as p

    s = client.planner("skills/show", {"name": args.name}, _timeout_of(args, 10.0))
    text = (
        f"skill {s['skill']}: target {s['target']}, goal {s['goal']}, "
        f"from {p.printable(str(s['source']))}\n\n" + _summary_table(s) + "\n\n" + s["tree"]
    )
    _out(args, s, text)
    return 0


def _call_get(client, args) -> int:
    r = client.planner("skills/get", {"name": args.name}, _timeout_of(args, 30.0))
    if args.output:
        Path(args.output).write_text(json.dumps(r, indent=2) + "\n")
        print(f"skill {args.name!r} record -> {args.output}")
    else:
        print(json.dumps(r, indent=2))
    return 0


def _call_delete(client, args) -> int:
    r = client.planner("skills/delete", {"name": args.name}, _timeout_of(args, 10.0))
    _out(args, r, f"deleted {r['deleted']!r} from the planner's knowledge base")
    return 0


def _read_json(path: str):
    from ..services import protocol as p

    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise p.RequestError(p.BAD_REQUEST, f"{path}: cannot read JSON ({exc})") from None


def _call_conditions(client, args) -> int:
    r = client.planner("conditions", {"states": _read_json(args.states)}, _timeout_of(args, 30.0))
    lines = [f"{a['index']}  pre {_cell(a['pre'])}  eff {_cell(a['eff'])}" for a in r["actions"]]
    lines += [f"conflict [{c['kind']}] {c['message']}" for c in r["conflicts"]]
    _out(args, r, "\n".join(lines))
    return 0


def _call_query(client, args) -> int:
    r = client.planner("query", {"query": args.query}, _timeout_of(args, 120.0))
    _out(args, r, r.get("text"))
    return 0


def _call_explain(client, args) -> int:
    a = {"name": args.name, "action": args.action, "why_not": args.why_not}
    r = client.planner(
        "explain", {k: v for k, v in a.items() if v is not None}, _timeout_of(args, 30.0)
    )
    _out(args, r, r.get("text"))
    return 0


def _call_compose(client, args) -> int:
    r = client.compose(_read_json(args.scene), args.name, args.store, _timeout_of(args, 120.0))
    _out(args, r, r.get("text"))
    return 0


def _call_robots(client, args) -> int:
    ids = client.robots()
    _out(args, {"robots": ids}, "\n".join(ids) if ids else "no robots alive")
    return 0


def _status_line(m: dict) -> str:
    from ..services import protocol as p

    if m.get("state") == "refused" and isinstance(m.get("error"), dict):
        e = m["error"]
        why = p.printable(f"[{e.get('code')}] {e.get('message')}")
        return f"[{m.get('robot')}] refused: {why}"
    if m.get("state") != "running":
        return f"[{m.get('robot')}] {m.get('state')}"
    g = {k: v if v is not None else "_" for k, v in m.get("grounded", {}).items()}
    pos = m.get("ee_pose", {}).get("position", [0, 0, 0])
    return (
        f"[{m['robot']}] t={m.get('sim_time_s', 0):6.2f} s  tick {m['ticks']:>5}  "
        f"{m.get('running')!s:<24} g={g.get('g')} o={g.get('o')} e={g.get('e')}  "
        f"ee=({pos[0]:+.3f}, {pos[1]:+.3f}, {pos[2]:+.3f})"
    )


def _call_execute(client, args) -> int:
    # The streams print from zenoh's threads: one lock keeps their lines whole, and nothing of
    # them is printed once the result is (a late message would run into the result's lines).
    lock, finished = threading.Lock(), [False]

    def on_status(m):
        with lock:
            if not finished[0]:
                print(json.dumps(m) if args.json else _status_line(m), flush=True)

    def on_tree(m):
        with lock:
            if not finished[0]:
                print(m.get("unicode", ""), flush=True)

    try:
        r = client.execute(
            args.name,
            args.robot,
            seed=args.seed,
            reverse=args.reverse,
            max_time_s=args.max_time_s,
            force=args.force,
            timeout=_timeout_of(args, 3600.0),
            on_status=on_status if args.watch else None,
            on_tree=on_tree if args.tree else None,
        )
    except KeyboardInterrupt:
        client.stop(args.robot)
        print(f"cobt: interrupted; asked robot {args.robot} to stop", file=sys.stderr)
        return 130
    with lock:
        finished[0] = True
    _out(
        args,
        r,
        f"robot {r['robot']}: {r['outcome']}: {r['reason']} ({r['ticks']} ticks, "
        f"{r['sim_time_s']:.1f} s simulated, {r['wall_time_s']:.1f} s wall)",
    )
    return 0 if r["success"] else EXIT_FAILED


def _call_stop(client, args) -> int:
    r = client.robot(args.robot, "stop", timeout=_timeout_of(args, 10.0))
    _out(
        args,
        r,
        f"robot {args.robot}: "
        + (f"stopping run {r['run']} ({r['skill']})" if r["stopping"] else "nothing running"),
    )
    return 0


def _call_status(client, args) -> int:
    r = client.robot(args.robot, "status", timeout=_timeout_of(args, 10.0))
    _out(args, r, _status_line(r))
    return 0


def _call_watch(client, args) -> int:
    from ..services import protocol as p

    if not client.wait_for_robot(args.robot, _timeout_of(args, 3.0)):
        raise p.Unreachable(p.UNREACHABLE, f"robot {args.robot} is not alive")

    def show(m):
        text = m.get("unicode", "") if args.tree else _status_line(m)
        print(json.dumps(m) if args.json else text, flush=True)

    sub = client.subscribe(args.robot, p.TREE if args.tree else p.STATUS, show)
    try:
        client.liveliness.wait_gone(p.robot_key(client.prefix, args.robot, p.ALIVE), None)
    except KeyboardInterrupt:
        return 0
    finally:
        sub.undeclare()
    raise p.Gone(p.GONE, f"robot {args.robot} went away")
