"""The Python client of CoBT's services: one method per RPC (``cobt call`` is built on it).

    from cobt.services.client import Client

    with Client() as c:                                  # peer mode on this machine
        c.learn_file("demo.csv", "cube_to_tray")
        outcome = c.execute("cube_to_tray", robot="r1", on_status=print)
        c.compose(scene, "kit")                          # a cobt-scene goal scene (dict)
        c.execute("kit", robot="r2")                     # the composite, on another robot

    Client(connect=["tcp/10.0.0.2:7447"])                # through a zenoh router
    Client(credentials=read_credentials("alice.cred"))    # as a user of an access-controlled planner

Every call waits at most ``timeout`` seconds and raises a :class:`~services.protocol.ServiceError`:
``RemoteError`` (the service's error reply; ``.code`` names it), ``Unreachable`` (no such service
is alive), ``NotAuthorized`` (alive, but the query went unanswered: access control), ``Timeout`` or ``Gone`` (the service's liveliness token vanished while waiting, e.g. its
process died). Nothing blocks longer than the timeout. The protocol is in ``services/README.md``.
"""

from __future__ import annotations

import itertools
import json
import os
import queue
import statistics
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import zenoh

from cobt.closing import Closing
from cobt.knowledge_base import skill_from_record

from . import protocol as p
from .access import Credentials
from .config import Network, open_session
from .tls import Tls

DEFAULT_TIMEOUT_S = 10.0
LEARN_TIMEOUT_S = 120.0
EXECUTE_TIMEOUT_S = 3600.0
FINISHED_GRACE_S = 1.0
"""How long ``execute`` waits, once the outcome is in, for the status stream's "finished" message."""
DISCOVERY_S = 3.0
"""How long a call waits for its service's liveliness token to be seen (a peer just started meets
the others within ~100 ms; a client through a router at once)."""
SHORT_CALL_S = 30.0
"""A call with a timeout up to this waits on zenoh's reply channel alone; a longer one (learn,
execute) also watches the service's liveliness token and fails as soon as it vanishes."""
GONE_GRACE_S = 1.0
"""How long a call whose query ended without a reply waits for the service's token to vanish
(then it is ``Gone``, else ``NotAuthorized``)."""

CONSOLIDATION = zenoh.ConsolidationMode.NONE
"""The consolidation of every call's get. One service answers a key, with one reply: there is
nothing to consolidate, and zenoh's default (the latest reply per key) holds the reply back until
the service has finished the query (of a bare get's 0.5 ms on the 2-core machine, 0.05–0.1 ms)."""

_DONE = object()
_GONE = object()
_ids = itertools.count(1)


class Liveliness:
    """The liveliness tokens under ``prefix`` seen by a session, kept current by a subscriber."""

    def __init__(self, session: zenoh.Session, prefix: str):
        self._alive: set[str] = set()
        self._cond = threading.Condition()
        self._watchers: dict[str, list[queue.Queue]] = {}
        self._sub = session.liveliness().declare_subscriber(
            f"{prefix}/**", zenoh.handlers.Callback(self._on_sample, indirect=False), history=True
        )

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        with self._cond:
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive.add(key)
            else:
                self._alive.discard(key)
                for q in self._watchers.get(key, ()):
                    q.put(_GONE)
            self._cond.notify_all()

    def alive(self, key: str) -> bool:
        with self._cond:
            return key in self._alive

    def keys(self) -> set[str]:
        with self._cond:
            return set(self._alive)

    def wait(self, key: str, timeout: float) -> bool:
        if key in self._alive:  # the common case, without the lock: a set is read atomically
            return True
        with self._cond:
            return self._cond.wait_for(lambda: key in self._alive, timeout)

    def wait_gone(self, key: str, timeout: float | None) -> bool:
        with self._cond:
            return self._cond.wait_for(lambda: key not in self._alive, timeout)

    def watch(self, key: str, q: queue.Queue) -> None:
        with self._cond:
            self._watchers.setdefault(key, []).append(q)
            if key not in self._alive:
                q.put(_GONE)

    def unwatch(self, key: str, q: queue.Queue) -> None:
        with self._cond:
            self._watchers.get(key, []).remove(q)

    def close(self) -> None:
        try:
            self._sub.undeclare()
        except zenoh.ZError:
            pass


def call(
    session: zenoh.Session,
    key: str,
    args: Mapping[str, Any] | None = None,
    timeout: float = DEFAULT_TIMEOUT_S,
    liveliness: Liveliness | None = None,
    alive_key: str | None = None,
    rid: str | None = None,
) -> Any:
    """One RPC on ``key``: its result, or a :class:`~services.protocol.ServiceError`.

    With ``liveliness`` and ``alive_key``, the call first waits (up to :data:`DISCOVERY_S`) for
    the service's token, and fails with ``Gone`` when the service goes away while it waits.
    """
    if liveliness is not None and alive_key is not None:
        if not liveliness.wait(alive_key, min(timeout, DISCOVERY_S)):
            service = alive_key.rsplit("/", 1)[0]
            raise p.Unreachable(
                p.UNREACHABLE,
                f"no service is alive at {service} (no liveliness token {alive_key} within "
                f"{min(timeout, DISCOVERY_S):.1f} s): is it running, with the same prefix, on a "
                "zenoh network this client reaches?",
                key,
            )
    payload = p.encode_request(args, rid)
    get = {
        "payload": payload,
        "timeout": timeout,
        "encoding": zenoh.Encoding.APPLICATION_JSON,
        "consolidation": CONSOLIDATION,
    }
    if timeout <= SHORT_CALL_S or liveliness is None or alive_key is None:  # not watched
        # Wait on zenoh's own channel, the fastest round trip. The query ends by itself: answered,
        # timed out, or cut when the service's transport closes (its process died, or its link
        # lease expired).
        for item in session.get(key, express=True, **get):
            return _result(item, key)
        return _unanswered(key, liveliness, alive_key)
    replies: queue.Queue = queue.Queue()
    liveliness.watch(alive_key, replies)
    try:
        # called on zenoh's own thread (not a relay thread): a hop less per round trip
        handler = zenoh.handlers.Callback(replies.put, lambda: replies.put(_DONE), indirect=False)
        session.get(key, handler, express=True, **get)
        deadline = time.monotonic() + timeout + 1.0
        while True:
            try:
                item = replies.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                raise p.Timeout(p.TIMEOUT, f"{key}: no answer within {timeout:g} s", key) from None
            if item is _GONE:
                raise p.Gone(
                    p.GONE,
                    f"{key}: the service went away while this call waited "
                    f"(its liveliness token {alive_key} vanished)",
                    key,
                )
            if item is _DONE:
                return _unanswered(key, liveliness, alive_key)
            return _result(item, key)
    finally:
        liveliness.unwatch(alive_key, replies)


def _result(reply: zenoh.Reply, key: str) -> Any:
    if reply.ok is not None:
        return p.decode_reply(reply.ok.payload.to_bytes(), key, is_error=False)
    assert reply.err is not None  # a reply is either ok or an error
    return p.decode_reply(reply.err.payload.to_bytes(), key, is_error=True)


def _unanswered(key: str, liveliness: Liveliness | None, alive_key: str | None):
    """Raise for a query that ended without a reply: ``Gone`` when the service's token vanished
    (a service that dies ends its pending queries and drops its token at the same moment, but the
    two news travel on different threads: the token's gets a moment to arrive), else
    ``Unreachable``."""
    if liveliness is not None and alive_key is not None:
        if liveliness.wait_gone(alive_key, GONE_GRACE_S):
            raise p.Gone(p.GONE, f"{key}: the service went away before answering", key)
        raise p.NotAuthorized(
            p.NOT_AUTHORIZED,
            f"{key}: not authorized or not reachable: the service is alive but no reply came "
            "(an access-controlled service drops, unanswered, a query its user's role does not "
            "allow: see `cobt serve credentials --help`)",
            key,
        )
    raise p.Unreachable(
        p.UNREACHABLE,
        f"{key}: no service answered (nothing serves this key expression on the reachable "
        "zenoh network)",
        key,
    )


class Client(Closing):
    """A session on the zenoh network and one method per RPC of the planner and robot services.

    ``connect``/``listen``/``mode``/``config_file``: see :mod:`services.config`; ``credentials``
    the user and password to connect with (:mod:`services.access`); ``prefix`` the services' key
    prefix; ``timeout`` seconds per call unless a method says otherwise.
    """

    def __init__(
        self,
        connect: Sequence[str] = (),
        listen: Sequence[str] = (),
        mode: str | None = None,
        prefix: str = "cobt",
        timeout: float = DEFAULT_TIMEOUT_S,
        config_file: str | None = None,
        credentials: Credentials | None = None,
        tls: Tls | None = None,
    ):
        self.prefix = p.check_prefix(prefix)
        self.timeout = timeout
        self.network = Network(
            mode, tuple(listen), tuple(connect), config_file, credentials, prefix=prefix, tls=tls
        )
        self.session = open_session(self.network, "caller")
        self.liveliness = Liveliness(self.session, self.prefix)
        self._tag = f"{os.getpid():x}-{id(self) & 0xFFFF:x}"

    # -- plumbing --------------------------------------------------------------------------------
    def close(self) -> None:
        self.liveliness.close()
        self.session.close()

    def _rid(self) -> str:
        return f"{self._tag}-{next(_ids)}"

    def planner(
        self, method: str, args: Mapping[str, Any] | None = None, timeout: float | None = None
    ) -> Any:
        """Call a planner RPC by name (``"skills/get"``)."""
        return call(
            self.session,
            p.planner_key(self.prefix, method),
            args,
            self.timeout if timeout is None else timeout,
            self.liveliness,
            p.planner_key(self.prefix, p.ALIVE),
            self._rid(),
        )

    def robot(
        self,
        robot: str,
        method: str,
        args: Mapping[str, Any] | None = None,
        timeout: float | None = None,
    ) -> Any:
        """Call a robot RPC by name (``"execute"``) on robot ``robot``."""
        p.check_id("robot id", robot)
        return call(
            self.session,
            p.robot_key(self.prefix, robot, method),
            args,
            self.timeout if timeout is None else timeout,
            self.liveliness,
            p.robot_key(self.prefix, robot, p.ALIVE),
            self._rid(),
        )

    def wait_for_planner(self, timeout: float = 10.0) -> bool:
        return self.liveliness.wait(p.planner_key(self.prefix, p.ALIVE), timeout)

    def wait_for_robot(self, robot: str, timeout: float = 10.0) -> bool:
        return self.liveliness.wait(p.robot_key(self.prefix, robot, p.ALIVE), timeout)

    def robots(self, wait: float = 0.3) -> list[str]:
        """The ids of the robots whose liveliness token this client sees (after ``wait`` s for
        discovery)."""
        time.sleep(wait)
        head = f"{self.prefix}/{p.ROBOT}/"
        return sorted(
            k[len(head) : -len(p.ALIVE) - 1]
            for k in self.liveliness.keys()
            if k.startswith(head) and k.endswith("/" + p.ALIVE)
        )

    # -- planner ---------------------------------------------------------------------------------
    def ping(self, robot: str | None = None) -> dict:
        return self.robot(robot, "ping") if robot else self.planner("ping")

    def round_trip(self, n: int, robot: str | None = None) -> dict:
        """Time ``n`` pings (after one warm-up): median, p99 and max round trip in ms."""
        self.ping(robot)
        times = []
        for _ in range(n):
            t0 = time.perf_counter()
            self.ping(robot)
            times.append((time.perf_counter() - t0) * 1000.0)
        times.sort()
        return {
            "n": n,
            "median_ms": round(statistics.median(times), 3),
            "p99_ms": round(times[min(n - 1, int(0.99 * n))], 3),
            "max_ms": round(times[-1], 3),
        }

    def learn(
        self,
        name: str,
        csv: str | None = None,
        arrays: Mapping | None = None,
        source: str | None = None,
        target: str | None = None,
        goal: str | None = None,
        threshold: float | None = None,
        store: bool = True,
        replace: bool = True,
        timeout: float = LEARN_TIMEOUT_S,
    ) -> dict:
        """Learn a skill from a demonstration given as CSV text or as arrays (see
        :func:`services.protocol.demonstration_arrays`); returns ``cobt learn --json``'s summary."""
        args = {
            "name": name,
            "csv": csv,
            "arrays": arrays,
            "source": source,
            "target": target,
            "goal": goal,
            "threshold": threshold,
            "store": store,
            "replace": replace,
        }
        return self.planner("learn", {k: v for k, v in args.items() if v is not None}, timeout)

    def learn_file(self, path: str | Path, name: str, **kw) -> dict:
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise p.RequestError(
                p.BAD_REQUEST, f"{path}: cannot read the demonstration ({exc})"
            ) from None
        kw.setdefault("source", str(path))
        return self.learn(name, csv=text, **kw)

    def skills(self) -> list[dict]:
        return self.planner("skills/list")["skills"]

    def show(self, name: str) -> dict:
        return self.planner("skills/show", {"name": name})

    def get_record(self, name: str) -> dict:
        """The skill's record as shipped on the wire (see :func:`services.protocol.encode_skill`)."""
        return self.planner("skills/get", {"name": name})

    def get(self, name: str):
        """The stored skill as a :class:`cobt.skill.Skill`."""
        return p.decode_skill(self.get_record(name), skill_from_record)

    def figure(self, name: str, figure: str = "tree", format: str = "svg") -> bytes:
        """A skill's segmentation figure or tree picture (a composite's tree) as the bytes of an
        SVG or PNG file, drawn by the planner."""
        import base64

        r = self.planner(
            "skills/figure", {"name": name, "figure": figure, "format": format}, LEARN_TIMEOUT_S
        )
        try:
            return base64.b64decode(r["data"], validate=True)
        except (KeyError, TypeError, ValueError) as exc:
            raise p.ServiceError(p.BAD_REPLY, f"skills/figure: malformed data ({exc})") from None

    def delete(self, name: str) -> dict:
        return self.planner("skills/delete", {"name": name})

    def conditions(self, states: list, times: list | None = None) -> dict:
        args: dict[str, Any] = {"states": states}
        if times is not None:
            args["times"] = times
        return self.planner("conditions", args)

    def query(self, query: str) -> dict:
        return self.planner("query", {"query": query}, LEARN_TIMEOUT_S)

    def explain(self, name: str, action: int | None = None, why_not: str | None = None) -> dict:
        args = {"name": name, "action": action, "why_not": why_not}
        return self.planner("explain", {k: v for k, v in args.items() if v is not None})

    def compose(
        self, scene: Mapping, name: str, store: bool = True, timeout: float = LEARN_TIMEOUT_S
    ) -> dict:
        """Compose a goal scene (a ``cobt-scene`` document) from the planner's skills into the
        composite ``name``."""
        return self.planner(
            "compose", {"scene": dict(scene), "name": name, "store": store}, timeout
        )

    # -- robots ----------------------------------------------------------------------------------
    def execute(
        self,
        skill: str,
        robot: str,
        seed: int = 0,
        reverse: bool = False,
        placements: Mapping[str, Sequence[float]] | None = None,
        max_time_s: float | None = None,
        force: bool = False,
        timeout: float = EXECUTE_TIMEOUT_S,
        on_status: Callable[[dict], None] | None = None,
        on_tree: Callable[[dict], None] | None = None,
    ) -> dict:
        """Execute ``skill`` (a skill or a composite of the planner) on ``robot`` and return the
        outcome when its tree finishes or is stopped; ``on_status``/``on_tree`` receive the
        robot's status and tree messages meanwhile. Raises ``Gone`` within ~2 s if the robot's
        service dies."""
        args: dict[str, Any] = {
            "skill": skill,
            "seed": seed,
            "reverse": reverse,
            "force": force,
        }
        if placements is not None:
            args["placements"] = {k: list(v) for k, v in placements.items()}
        if max_time_s is not None:
            args["max_time_s"] = max_time_s
        subs = []
        finished = threading.Event()

        def status(message: dict) -> None:
            # A status of a run overtaken by its "finished" (they can arrive out of order) is
            # stale: the caller never sees a run running again after it finished.
            if finished.is_set() and message.get("state") != "finished":
                return
            on_status(message)  # type: ignore[misc]
            if message.get("state") == "finished":
                finished.set()

        try:
            if on_status is not None:
                subs.append(self.subscribe(robot, p.STATUS, status))
            if on_tree is not None:
                subs.append(self.subscribe(robot, p.TREE, on_tree))
            result = self.robot(robot, "execute", args, timeout)
            if on_status is not None:  # the reply can overtake the robot's last status message
                finished.wait(FINISHED_GRACE_S)
            return result
        finally:
            for s in subs:
                s.undeclare()

    def stop(self, robot: str) -> dict:
        return self.robot(robot, "stop")

    def status(self, robot: str) -> dict:
        return self.robot(robot, "status")

    def subscribe(self, robot: str, stream: str, callback: Callable[[dict], None]):
        """Subscribe to a robot's ``status`` or ``tree`` stream; ``callback`` gets each message
        as a dict. Returns the zenoh subscriber (``undeclare()`` it)."""
        p.check_id("robot id", robot)
        if stream not in (p.STATUS, p.TREE):
            raise ValueError(f"unknown stream {stream!r}; streams: {p.STATUS}, {p.TREE}")

        def on_sample(sample: zenoh.Sample) -> None:
            try:
                message = json.loads(sample.payload.to_bytes())
            except ValueError:
                return
            callback(message)

        return self.session.declare_subscriber(p.robot_key(self.prefix, robot, stream), on_sample)
