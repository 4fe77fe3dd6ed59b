"""The zenoh network of CoBT's services: which mode, which endpoints, one ``zenoh.Config``.

One machine (the default, no ``--connect``): every process is a zenoh **peer**. Multicast
scouting stays off (it would pick up other people's robots on the LAN); instead the planner
listens on :data:`LOCAL_ENDPOINT` and every other process connects there, listens on an ephemeral
loopback port and learns the others' by gossip, so robots and callers talk directly.

Across machines (``--connect tcp/HOST:7447``): every process is a **client** of the zenoh router(s)
given (``zenohd``, or ``cobt serve router`` where zenohd is not installed). ``--mode`` overrides
the mode, ``--listen`` adds endpoints to accept on, ``--config FILE`` starts from a zenoh JSON5
configuration file (then only the options given on the command line change it).

With credentials (:mod:`services.access`) every process but the one the others connect to is a
zenoh client of it: the planner's access-control rules then see every link, and a process whose
user and password the planner (or router) does not know cannot join at all. A listener on an
address other than loopback is refused without an access file (``--insecure`` allows it).

With TLS files (:mod:`services.tls`, ``--tls DIR/NAME``) every link is zenoh's ``tls/`` transport
with mutual authentication: the defaults above become ``tls/`` endpoints, and a ``tcp/`` endpoint
given by hand is refused (it would bypass the certificates).

The link lease is short (:data:`LEASE_MS`) so that a service whose machine dies or whose network
goes silent is declared gone — its liveliness token dropped — within 2 s, not zenoh's default 10 s.
"""

from __future__ import annotations

import contextlib
import ipaddress
import json
import os
from dataclasses import dataclass
from typing import TYPE_CHECKING

from .access import Access, AccessError, Credentials, acl_config, dictionary_file
from .endpoints import LOCAL_ENDPOINT
from .protocol import UNREACHABLE, Unreachable, log
from .tls import Tls, TlsError

ROUTER_ENDPOINT = "tcp/0.0.0.0:7447"
"""Where ``cobt serve router`` listens by default (zenohd's default)."""
EPHEMERAL_LOOPBACK = "tcp/127.0.0.1:0"
LEASE_MS = 1500
KEEP_ALIVE = 4  # keep-alive messages per lease
RETRY = {"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 1.5}
MODES = ("peer", "client", "router")

if TYPE_CHECKING:
    import zenoh
ROLES = ("planner", "robot", "caller", "router")


@dataclass(frozen=True)
class Network:
    """How a process joins the zenoh network. ``mode`` None: peer without ``connect``, client
    with it. Empty ``listen``/``connect``: the role's defaults (see the module docstring)."""

    mode: str | None = None
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    config_file: str | None = None
    credentials: Credentials | None = None
    """What this process authenticates with when it connects."""
    access: Access | None = None
    """Who may connect to this process and what each may do (the planner or router only)."""
    prefix: str = "cobt"
    """The prefix the access-control rules protect."""
    insecure: bool = False
    """Allow listening beyond loopback without an access file."""
    tls: Tls | None = None
    """This process's TLS files: every link is ``tls/`` with mutual authentication."""

    def effective_mode(self, role: str) -> str:
        if role == "router":
            return "router"
        if self.mode is not None:
            return self.mode
        authenticated = self.credentials is not None and role != "planner"
        return "client" if self.connect or authenticated else "peer"

    def describe(self, role: str) -> str:
        mode = self.effective_mode(role)
        listen, connect = self.endpoints(role)
        parts = [f"{mode} mode"]
        if listen:
            parts.append("listening on " + ", ".join(listen))
        if connect:
            parts.append("connecting to " + ", ".join(connect))
        if self.tls is not None:
            parts.append(f"mutual TLS with {self.tls.certificate}")
        if self.credentials is not None:
            parts.append(f"as user {self.credentials.user}")
        if self.access is not None:
            parts.append(f"admitting {len(self.access.users)} users by role, default deny")
        elif listen and not self.insecure:
            parts.append("unauthenticated (loopback only)")
        elif listen:
            parts.append("OPEN to anyone who reaches it (--insecure)")
        return "; ".join(parts)

    def check_secure(self, role: str) -> None:
        """Refuse a listener reachable from other machines without an access file."""
        if self.access is not None and self.effective_mode(role) == "client":
            raise AccessError(
                "--access belongs to the process the others connect to (the planner on one "
                "machine, the router across machines); a client of a router gives --credentials"
            )
        if (
            self.credentials is not None
            and self.effective_mode(role) == "peer"
            and role != "planner"
        ):
            raise AccessError(
                "with --credentials a robot or caller is a zenoh client of the planner or router "
                "(peers would link to each other, past its access control): drop --mode peer"
            )
        if self.tls is not None:
            plain = [e for e in sum(self.endpoints(role), []) if not e.startswith("tls/")]
            if plain:
                raise TlsError(
                    f"with --tls every endpoint is tls/HOST:PORT, not {plain[0]}: its traffic "
                    "would go unencrypted, past the certificates"
                )
        if self.access is not None or self.insecure:
            return
        exposed = [e for e in self.endpoints(role)[0] if not _loopback(e)]
        if exposed:
            raise AccessError(
                f"refusing to listen on {', '.join(exposed)} without authentication: anyone who "
                "reaches it could delete skills and run the robots. Create credentials with "
                "`cobt serve credentials DIR` and pass --access DIR/access.json (with the others "
                "given --credentials DIR/<user>.cred), listen on 127.0.0.1 only, or pass "
                "--insecure to run it open"
            )

    def endpoints(self, role: str) -> tuple[list[str], list[str]]:
        """(listen, connect) endpoints for ``role`` (planner, robot, caller or router)."""
        if role not in ROLES:
            raise ValueError(f"unknown role {role!r}; roles: {', '.join(ROLES)}")
        mode = self.effective_mode(role)
        listen, connect = list(self.listen), list(self.connect)
        if mode == "router":
            return (listen or [ROUTER_ENDPOINT]), connect
        if mode == "client" and not connect and role != "planner":
            connect = [LOCAL_ENDPOINT]
        if mode == "peer":
            if not listen:
                listen = (
                    [LOCAL_ENDPOINT] if role == "planner" and not connect else [EPHEMERAL_LOOPBACK]
                )
            if not connect and role != "planner":
                connect = [LOCAL_ENDPOINT]
        if self.tls is not None:  # the defaults over TLS (explicit endpoints are the user's)
            defaults = (LOCAL_ENDPOINT, ROUTER_ENDPOINT, EPHEMERAL_LOOPBACK)
            listen = [_over_tls(e) if e in defaults and e not in self.listen else e for e in listen]
            connect = [
                _over_tls(e) if e in defaults and e not in self.connect else e for e in connect
            ]
        return listen, connect


def zenoh_config(network: Network, role: str, wait: bool, dictionary: str = "") -> zenoh.Config:
    """The zenoh configuration of a ``role`` process. ``wait``: keep trying to connect (services
    started before their router or planner) rather than failing after a few seconds;
    ``dictionary``: the usrpwd dictionary file of ``network.access``."""
    import zenoh  # imported here so that `cobt` without zenoh installed still runs the rest

    mode = network.effective_mode(role)
    if mode not in MODES:
        raise ValueError(f"unknown zenoh mode {mode!r}; modes: {', '.join(MODES)}")
    listen, connect = network.endpoints(role)
    explicit = network.config_file is not None
    cfg = (
        zenoh.Config.from_file(network.config_file)
        if network.config_file is not None
        else zenoh.Config()
    )

    def put(key: str, value) -> None:
        cfg.insert_json5(key, json.dumps(value))

    if not explicit or network.mode is not None:
        put("mode", mode)
    if not explicit or network.listen or (role == "planner" and mode == "peer"):
        put("listen/endpoints", listen)
    if not explicit or network.connect:
        put("connect/endpoints", connect)
    if not explicit:
        put("scouting/multicast/enabled", False)
        put("transport/link/tx/lease", LEASE_MS)
        put("transport/link/tx/keep_alive", KEEP_ALIVE)
        put("connect/retry", RETRY)
        if mode == "client":
            put("connect/timeout_ms", -1 if wait else 2000)
            put("connect/exit_on_failure", not wait)
    usrpwd: dict[str, str] = {}
    if network.credentials is not None:
        usrpwd.update(user=network.credentials.user, password=network.credentials.password)
    if network.access is not None:
        usrpwd["dictionary_file"] = dictionary
        put("access_control", acl_config(network.access, network.prefix))
    if usrpwd:
        put("transport/auth/usrpwd", usrpwd)
    if network.tls is not None:
        put("transport/link/tls", network.tls.zenoh_config())
    return cfg


def _over_tls(endpoint: str) -> str:
    return "tls/" + endpoint.split("/", 1)[1]


def _loopback(endpoint: str) -> bool:
    """Whether a ``proto/host:port`` endpoint accepts on a loopback address only."""
    host = endpoint.split("/", 1)[-1].rsplit(":", 1)[0].strip("[]").split("#")[0]
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name, or a unix socket: not known to be loopback


def open_session(network: Network, role: str, wait: bool = False) -> zenoh.Session:
    """A zenoh session for ``role``; :class:`Unreachable` when the routers cannot be reached."""
    import zenoh

    network.check_secure(role)
    dictionary = dictionary_file(network.access) if network.access is not None else ""
    try:
        try:
            cfg = zenoh_config(network, role, wait, dictionary)
        except (zenoh.ZError, OSError, ValueError) as exc:
            raise Unreachable(UNREACHABLE, f"invalid zenoh configuration: {exc}") from None
        if wait and network.effective_mode(role) == "client":
            log.info(
                "joining the zenoh network (%s); waiting until admitted: a router or planner not "
                "yet running and one refusing this process's credentials look the same",
                network.describe(role),
            )
        try:
            return zenoh.open(cfg)
        except zenoh.ZError as exc:
            listen, connect = network.endpoints(role)
            where = ", ".join(connect) or ", ".join(listen)
            raise Unreachable(
                UNREACHABLE,
                f"cannot join the zenoh network ({network.describe(role)}): "
                f"{str(exc).split(' at ')[0]}"
                + (
                    f"; is a router or planner running at {where}, and does it know this "
                    "process's --credentials? (a refused user or password looks the same)"
                    if connect
                    else ""
                ),
            ) from None
    finally:
        if dictionary:  # zenoh has read it: no password file is left behind
            with contextlib.suppress(OSError):
                os.unlink(dictionary)
