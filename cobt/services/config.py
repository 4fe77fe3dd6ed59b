"""The zenoh network of CoBT's services: which mode, which endpoints, one ``zenoh.Config``.

One machine (the default, no ``--connect``): every process is a zenoh **peer**. Multicast
scouting stays off (it would pick up other people's robots on the LAN); instead the planner
listens on :data:`LOCAL_ENDPOINT` and every other process connects there, listens on an ephemeral
loopback port and learns the others' by gossip, so robots and callers talk directly.

Across machines (``--connect tcp/HOST:7447``): every process is a **client** of the zenoh router(s)
given (``zenohd``, or ``cobt serve router`` where zenohd is not installed). ``--mode`` overrides
the mode, ``--listen`` adds endpoints to accept on, ``--config FILE`` starts from a zenoh JSON5
configuration file (then only the options given on the command line change it).

The link lease is short (:data:`LEASE_MS`) so that a service whose machine dies or whose network
goes silent is declared gone — its liveliness token dropped — within 2 s, not zenoh's default 10 s.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import TYPE_CHECKING

from .protocol import UNREACHABLE, Unreachable

LOCAL_ENDPOINT = "tcp/127.0.0.1:7448"
"""Where the planner listens, and the others connect, on one machine (zenoh's usual 7447 is left
to a local zenohd)."""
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

    def effective_mode(self, role: str) -> str:
        if role == "router":
            return "router"
        if self.mode is not None:
            return self.mode
        return "client" if self.connect else "peer"

    def describe(self, role: str) -> str:
        mode = self.effective_mode(role)
        listen, connect = self.endpoints(role)
        parts = [f"{mode} mode"]
        if listen:
            parts.append("listening on " + ", ".join(listen))
        if connect:
            parts.append("connecting to " + ", ".join(connect))
        return "; ".join(parts)

    def endpoints(self, role: str) -> tuple[list[str], list[str]]:
        """(listen, connect) endpoints for ``role`` (planner, robot, caller or router)."""
        if role not in ROLES:
            raise ValueError(f"unknown role {role!r}; roles: {', '.join(ROLES)}")
        mode = self.effective_mode(role)
        listen, connect = list(self.listen), list(self.connect)
        if mode == "router":
            return (listen or [ROUTER_ENDPOINT]), connect
        if mode == "peer":
            if not listen:
                listen = (
                    [LOCAL_ENDPOINT] if role == "planner" and not connect else [EPHEMERAL_LOOPBACK]
                )
            if not connect and role != "planner":
                connect = [LOCAL_ENDPOINT]
        return listen, connect


def zenoh_config(network: Network, role: str, wait: bool) -> zenoh.Config:
    """The zenoh configuration of a ``role`` process. ``wait``: keep trying to connect (services
    started before their router or planner) rather than failing after a few seconds."""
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
    return cfg


def open_session(network: Network, role: str, wait: bool = False) -> zenoh.Session:
    """A zenoh session for ``role``; :class:`Unreachable` when the routers cannot be reached."""
    import zenoh

    try:
        cfg = zenoh_config(network, role, wait)
    except (zenoh.ZError, OSError, ValueError) as exc:
        raise Unreachable(UNREACHABLE, f"invalid zenoh configuration: {exc}") from None
    try:
        return zenoh.open(cfg)
    except zenoh.ZError as exc:
        listen, connect = network.endpoints(role)
        where = ", ".join(connect) or ", ".join(listen)
        raise Unreachable(
            UNREACHABLE,
            f"cannot join the zenoh network ({network.describe(role)}): {str(exc).split(' at ')[0]}"
            + (f"; is a router or planner running at {where}?" if connect else ""),
        ) from None
