"""``cobt bench services``: the acceptance figures of the zenoh
services, printed, never asserted.

It starts a planner and a robot as separate processes on free loopback ports (peer mode,
multicast scouting off, a temporary knowledge base) and measures:

- the pick-and-place flow over RPC: learn a recorded demonstration, execute it on the robot,
  count the status and tree messages received;
- the round trip of a no-op query (``ping``) to the planner and to the robot;
- concurrency: 8 clients × 50 mixed requests (learn, list, get, show, conditions, ping), then
  every learned skill fetched again and compared with a local learn of the same demonstration;
- 1,000 malformed and hostile requests, each of which must get exactly one error reply;
- kill detection: a robot process killed mid-execution, the time until its waiting client fails.

The tests (``tests/test_services.py``) run lighter versions of the same checks with assertions;
:func:`hostile_requests` and :func:`concurrent_clients` are shared with them.

Long because each acceptance figure (round trip, concurrency, hostile requests, kills) needs its own harness.
"""

from __future__ import annotations

import hashlib
import json
import os
import random
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cobt import demonstration, pipeline
from cobt.demonstration import from_arrays, parse_csv
from cobt.sim.recorder import record, write_csv

from . import protocol as p
from .client import CONSOLIDATION, Client

READY_S = 60.0
"""A service process imports numpy, clingo and MuJoCo: seconds on a loaded 2-core machine."""


def free_endpoint() -> str:
    """``tcp/127.0.0.1:<port>`` with a port free at the time of the call."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


AUTH_ENV = ("COBT_CREDENTIALS", "COBT_ACCESS", "COBT_TLS", "COBT_SIGNING_KEY", "COBT_PLANNER_KEY")


class ServiceProcess:
    """A ``cobt serve ...`` process whose output goes to ``log``. Only its ``argv`` says which
    credentials and access rules it uses: $COBT_CREDENTIALS and $COBT_ACCESS of the caller's
    shell are not passed on (a credentialed process cannot join an open planner), nor are
    $COBT_TLS and the signing keys' $COBT_SIGNING_KEY and $COBT_PLANNER_KEY."""

    def __init__(self, name: str, argv: Sequence[str], log_dir: Path):
        self.name = name
        self.log = Path(log_dir) / f"{name}-{time.monotonic_ns()}.log"
        with open(self.log, "w") as out:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "cobt.cli", "serve", *argv],
                stdout=out,
                stderr=subprocess.STDOUT,
                env={k: v for k, v in os.environ.items() if k not in AUTH_ENV},
            )

    def output(self) -> str:
        return self.log.read_text()

    def alive(self) -> bool:
        return self.proc.poll() is None

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(10)


def wait_ready(
    client: Client,
    planner: bool = True,
    robots: Sequence[str] = (),
    procs: Sequence[ServiceProcess] = (),
    timeout: float = READY_S,
) -> None:
    """Wait for the liveliness tokens of the planner and ``robots``; fails at once, with its
    output, when one of ``procs`` exits meanwhile."""
    deadline = time.monotonic() + timeout
    keys = ([p.planner_key(client.prefix, p.ALIVE)] if planner else []) + [
        p.robot_key(client.prefix, r, p.ALIVE) for r in robots
    ]
    for key in keys:
        while not client.liveliness.wait(key, 0.2):
            dead = [s for s in procs if not s.alive()]
            if dead:
                raise RuntimeError(f"{dead[0].name} exited:\n{dead[0].output()}")
            if time.monotonic() > deadline:
                raise RuntimeError(f"{key} not alive after {timeout:g} s")


def wait_listening(endpoint: str, procs: Sequence[ServiceProcess] = (), timeout: float = READY_S):
    """Wait until something accepts TCP connections at ``endpoint`` (``tcp/HOST:PORT``)."""
    host, port = endpoint.split("/", 1)[1].rsplit(":", 1)
    deadline = time.monotonic() + timeout
    while True:
        try:
            with socket.create_connection((host, int(port)), timeout=0.5):
                return
        except OSError:
            dead = [s for s in procs if not s.alive()]
            if dead:
                raise RuntimeError(f"{dead[0].name} exited:\n{dead[0].output()}") from None
            if time.monotonic() > deadline:
                raise RuntimeError(f"nothing listens at {endpoint} after {timeout:g} s") from None
            time.sleep(0.05)


# --- hostile requests ---------------------------------------------------------------------------


def hostile_requests(
    rng: random.Random,
    demo_csv: str,
    total: int | None = 1000,
    prefix: str = "cobt",
    robot: str = "r1",
    skill: str = "cube_to_tray",
) -> list[tuple[str, bytes | None]]:
    """Malformed or hostile ``(key, payload)`` queries for the planner and robot ``robot``: bad
    encodings and envelopes, unknown methods and selectors, every argument of every method with
    wrong types, invalid names, unknown skills, malformed demonstrations, huge payloads and
    arrays, then random garbage up to ``total`` (None: only the hand-made ones, ~400).
    ``skill`` names a stored skill, so that the arguments next to it are what is wrong."""
    P, R = p.planner_key(prefix), p.robot_key(prefix, robot)
    enc = p.encode_request
    wrong = [1, -3.5, True, None, "x", [], {}, [1, 2], {"a": 1}, "🤖", 1e308, 10**30]
    bad_names = ["", "1abc", "a/b", "../etc", "*", "**", "a b", "x" * 65, "é", "a$b", "a?b", "a#b"]
    out: list[tuple[str, bytes | None]] = []
    # envelopes and encodings
    out += [(f"{P}/ping", b) for b in (b"\xff\xfe", b"\xc3\x28", b'{"args": "\xe9"}', b"\x00" * 10)]
    texts: tuple[str, ...]
    texts = ("{", "[1,", "nul", "{'a': 1}", '{"args": {}', "{} {}", '"abc', "NaN", "Infinity")
    texts += ('{"version": NaN}', '{"args": {"x": Infinity}}', "[" * 100_000, "1" * 5000)
    texts += ('{"args": ' * 5000,)
    out += [(f"{P}/skills/list", t.encode()) for t in texts]
    bodies: tuple[object, ...] = ([], "x", 3, None, True, [{"args": {}}])
    out += [(f"{P}/ping", json.dumps(v).encode()) for v in bodies]
    envelopes: tuple[dict[str, Any], ...] = (
        {"version": 2},
        {"version": "1"},
        {"version": True},
        {"version": 1.5},
    )
    envelopes += ({"args": []}, {"args": "x"}, {"arg": {}}, {"id": 5}, {"id": "x" * 200})
    out += [(f"{P}/ping", json.dumps(v).encode()) for v in (*envelopes, {"version": 0})]
    # unknown methods and bad selectors
    out.append((P, enc({})))
    for key in ("nope", "skills", "skills/get/extra", "learn/x", "SKILLS/LIST", "ping/x/y"):
        out.append((f"{P}/{key}", enc({})))
    out += [
        (f"{P}/*", enc({})),
        (f"{P}/skills/*", enc({})),
        (f"{R}/*", enc({})),
        (f"{P}/skills/show?name={skill}", enc({})),
        (f"{P}/ping?x=1", None),
        (f"{R}/launch", enc({})),
        (f"{R}/execute/now", enc({"skill": skill})),
    ]
    # every method, every argument, wrong types; missing and unknown arguments
    wrong_of = {
        "name": [1, True, [], {}, "", "1bad", "a/b", "x" * 65],
        "text": [1, True, [], {}, 2.5],
        "bool": [1, 0, "true", [], {}],
        "int": ["1", 1.5, True, [], {}, 10**30, -(10**30)],
        "number": ["1", True, [], {}, -1e300, 1e300],
        "list": ["x", 1, {}, True],
        "object": ["x", 1, [], True],
    }
    valid = {"name": skill, "skill": skill, "csv": "t\n", "states": [], "query": "x", "scene": {}}
    for base, table in ((P, p.PLANNER_METHODS), (R, p.ROBOT_METHODS)):
        for method_spec in table.values():
            out.append((f"{base}/{method_spec.name}", enc({"bogus": 1})))
            required = {k: valid[k] for k, spec in method_spec.args.items() if spec.required}
            for arg, spec in method_spec.args.items():
                for v in wrong_of[spec.kind]:
                    out.append((f"{base}/{method_spec.name}", enc({**required, arg: v})))
            if required:
                out.append((f"{base}/{method_spec.name}", enc({})))
    # invalid names and unknown skills
    for name in bad_names:
        for m in ("skills/show", "skills/get", "skills/delete", "explain"):
            out.append((f"{P}/{m}", enc({"name": name})))
        out.append((f"{P}/learn", enc({"name": name, "csv": "t\n"})))
        out.append((f"{R}/execute", enc({"skill": name})))
    for i in range(40):
        method = rng.choice(["skills/show", "skills/get", "skills/delete"])
        out.append((f"{P}/{method}", enc({"name": f"ghost{i}"})))
        out.append((f"{P}/explain", enc({"name": f"ghost{i}", "action": 1})))
    out += [(f"{R}/execute", enc({"skill": f"ghost{i}"})) for i in range(10)]
    # malformed demonstrations
    good = demo_csv.splitlines()
    header, rows = good[0], good[1:]
    with_nan = "\n".join(rows[:300]).replace(rows[100], rows[100].replace(",", ",nan,", 1))
    bad_csvs = [
        "",
        "t,ee_x\n1,2\n",
        header + "\n",
        header + "\n" + "\n".join(rows[:10]),
        header + "\n" + with_nan,
        header.replace("gripper", "grip") + "\n" + "\n".join(rows),
        header + ",extra\n" + "\n".join(rows),
        header + "\n" + "\n".join(reversed(rows)),
        header + "\n" + "\n".join(r.replace(",", ";") for r in rows[:200]),
        header + "\n" + "\n".join(rows[:200]) + "\n1,2,3\n",
        "\n".join([header] + [rows[0]] * 500),  # nothing moves
    ]
    out += [(f"{P}/learn", enc({"name": "bad", "csv": c})) for c in bad_csvs]
    arr = p.demonstration_arrays(parse_csv(demo_csv, "hostile"))
    small: dict[str, Any] = {
        k: (v[:400] if isinstance(v, list) else {o: r[:400] for o, r in v.items()})
        for k, v in arr.items()
    }
    cube = next(iter(small["objects"].values()))

    def variant(**changes):
        a = json.loads(json.dumps(small))
        a.update(changes)
        return (f"{P}/learn", enc({"name": "bad", "arrays": a}))

    out += [
        variant(t=small["t"][:-1]),
        variant(ee=[r[:6] for r in small["ee"]]),
        variant(ee=[[str(x) for x in r] for r in small["ee"]]),
        variant(gripper="closed"),
        variant(objects={}),
        variant(objects={"bad name": cube}),
        variant(objects={f"o{i}": cube for i in range(20)}),
        variant(t=list(reversed(small["t"]))),
        variant(ee=[r[:3] + [2.0, 0, 0, 0] for r in small["ee"]]),
        variant(extra=1),
        (f"{P}/learn", enc({"name": "bad", "arrays": {"t": [0.0]}})),
        (f"{P}/learn", enc({"name": "bad"})),
        (f"{P}/learn", enc({"name": "bad", "csv": "t\n", "arrays": small})),
        (f"{P}/learn", enc({"name": "bad", "csv": demo_csv, "threshold": 7})),
        (f"{P}/learn", enc({"name": "bad", "csv": demo_csv, "target": "unicorn"})),
    ]
    # huge payloads and arrays
    huge_arrays = {"t": [0.0] * (p.MAX_SAMPLES + 1), "ee": [], "gripper": [], "objects": {}}
    out += [
        (f"{P}/learn", b" " * (p.MAX_REQUEST_BYTES + 1)),
        (f"{P}/ping", b"[" + b"0," * (p.MAX_REQUEST_BYTES // 2) + b"0]"),
        (f"{P}/learn", enc({"name": "huge", "arrays": huge_arrays})),
        (f"{P}/learn", enc({"name": "huge", "csv": header + "\n" + "0\n" * (p.MAX_SAMPLES + 5)})),
        (f"{P}/conditions", enc({"states": [{"g": None, "o": None, "e": "near"}] * 1001})),
        (f"{P}/query", enc({"query": "x" * (p.MAX_TEXT + 1)})),
        (f"{P}/explain", enc({"name": skill, "why_not": "e" * 1000})),
    ]
    # bad conditions, queries, explanations, compositions, executions
    near = {"g": None, "o": None, "e": "near"}
    states: tuple[object, ...]
    states = ([], [near], [{**near, "g": "up"}] * 2, [{"g": None, "o": None}] * 2)
    states += ([{**near, "x": 1}] * 2, [1, 2], "ab")
    out += [(f"{P}/conditions", enc({"states": s})) for s in states]
    out += [
        (f"{P}/conditions", enc({"states": [near] * 2, "times": t}))
        for t in ([0.0], [1.0, 0.0], ["a", "b"], [0, 1, 2])
    ]
    out += [(f"{P}/query", enc({"query": q})) for q in ("eff(", "a :- not a.", ":- .", "#show x/")]
    why = ({"action": 99}, {"action": 0}, {"why_not": "eff(x)"}, {"why_not": "eff(1,q,close)"})
    out += [(f"{P}/explain", enc({"name": skill, **a})) for a in (*why, {"why_not": "pre(1,g,w)"})]
    scenes: tuple[dict[str, object], ...]
    scenes = ({}, {"format": "cobt-scene"}, {"format": "cobt-scene", "version": 1, "objects": []})
    out += [(f"{P}/compose", enc({"name": "kit", "scene": s})) for s in scenes]
    executions: tuple[dict[str, object], ...]
    executions = ({"seed": -1}, {"seed": 2**40}, {"max_time_s": 0}, {"max_time_s": 1e9})
    executions += tuple(
        {"placements": pl}
        for pl in (
            {"cube": [0.5, 0.1]},
            {"cube": ["a", 0, 0]},
            {"cube": [50, 0, 0]},
            {"unicorn": [0.5, 0.1, 0]},
            {"bad name": [0.5, 0.1, 0]},
        )
    )
    executions += ({"reverse": "yes"}, {"force": 1})
    out += [(f"{R}/execute", enc({"skill": skill, **a})) for a in executions]
    if total is None:
        return out
    # fill up to total with random garbage and random wrong-typed arguments
    methods = [(P, m) for m in p.PLANNER_METHODS] + [(R, m) for m in p.ROBOT_METHODS]
    while len(out) < total:
        base, m = rng.choice(methods)
        choice = rng.random()
        if choice < 0.3:
            payload = bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 64)))
            if payload[:1] in (b"{", b" "):  # keep it from being a valid (empty) request
                payload = b"\xff" + payload
            out.append((f"{base}/{m}", payload))
        elif choice < 0.6:
            out.append((f"{base}/{m}", enc({f"junk{rng.randint(0, 99)}": rng.choice(wrong)})))
        else:
            out.append((f"{base}/{m}/{rng.choice(['a', 'b', '1'])}", enc({})))
    return out[:total]


@dataclass
class HostileReport:
    """What the services answered to hostile requests: error codes counted, and every request
    that did not get exactly one error reply (key, payload head, replies)."""

    sent: int = 0
    codes: dict[str, int] = field(default_factory=dict)
    problems: list = field(default_factory=list)
    elapsed_s: float = 0.0


def send_hostile(session, requests, timeout: float = 30.0) -> HostileReport:
    """Send each ``(key, payload)`` on ``session`` and check its replies: exactly one, an error
    reply in protocol JSON with a known code (never ``internal``) and a message."""
    report = HostileReport(sent=len(requests))
    t0 = time.perf_counter()
    for key, payload in requests:
        replies = list(session.get(key, payload=payload, timeout=timeout))
        errs = [r.err for r in replies if r.err is not None]
        shown = [
            (r.ok.payload if r.ok is not None else r.err.payload).to_bytes()[:120] for r in replies
        ]
        problem = None
        if len(replies) != 1 or not errs:
            problem = "not exactly one error reply"
        else:
            try:
                body = json.loads(errs[0].payload.to_bytes())
                code = body["error"]["code"]
                ok = body["ok"] is False and body["version"] == p.VERSION
                ok = ok and code in p.ERROR_CODES and bool(body["error"]["message"])
            except (ValueError, KeyError, TypeError):
                ok, code = False, None
            if not ok:
                problem = "not a protocol error reply"
            elif code == p.INTERNAL:
                problem = "internal error"
            else:
                report.codes[code] = report.codes.get(code, 0) + 1
        if problem:
            report.problems.append((problem, key, (payload or b"")[:80], shown))
    report.elapsed_s = time.perf_counter() - t0
    return report


# --- concurrent clients -------------------------------------------------------------------------


@dataclass
class ConcurrencyReport:
    """``learned`` maps each skill name learned to its client; ``failures`` names each error."""

    clients: int
    requests: int
    learned: dict[str, int] = field(default_factory=dict)
    failures: list[str] = field(default_factory=list)
    elapsed_s: float = 0.0


def concurrent_clients(
    connect: Sequence[str],
    demos: Sequence[str],
    expected: Sequence,
    requests: int,
    mode: str | None = "peer",
    learn_every: int = 10,
) -> ConcurrencyReport:
    """One client per demonstration CSV in ``demos``, all at once, each sending ``requests``
    mixed requests (a learn every ``learn_every``-th, else ping, list, get, show or conditions)
    and checking each answer against ``expected[k]``, the skill learned locally from ``demos[k]``
    (boundaries, DMP weights, source digest). Needs a stored skill to ``show``: the first one
    learned."""
    report = ConcurrencyReport(len(demos), requests)
    lock = threading.Lock()
    digests = [hashlib.sha256(d.encode("utf-8")).hexdigest() for d in demos]

    def check_skill(got, k: int, name: str) -> None:
        want = expected[k]
        if got.name != name or list(got.boundaries) != list(want.boundaries):
            raise AssertionError(f"{name}: boundaries {got.boundaries} != {want.boundaries}")
        if got.source_sha256 != digests[k]:
            raise AssertionError(f"{name}: source digest is not that of client {k}'s demo")
        for a, b in zip(got.actions, want.actions, strict=True):
            if not np.allclose(a.primitive.weights, b.primitive.weights, rtol=0, atol=1e-12):
                raise AssertionError(f"{name}: action {a.index} weights differ")

    def worker(k: int) -> None:
        rng = random.Random(k)
        mine: list[str] = []
        try:
            with Client(connect=connect, mode=mode) as c:
                if not c.wait_for_planner(READY_S):
                    raise AssertionError("the planner's token was not seen")
                for i in range(requests):
                    kind = (
                        "learn"
                        if i % learn_every == 0
                        else rng.choice(["ping", "list", "get", "show", "conditions"])
                    )
                    if kind == "learn":
                        name = f"c{k}_{i}"
                        s = c.learn(name, csv=demos[k], source=f"client {k}")
                        if s["boundaries"] != list(expected[k].boundaries):
                            raise AssertionError(f"{name}: learn answered other boundaries")
                        mine.append(name)
                        with lock:
                            report.learned[name] = k
                    elif kind == "ping":
                        if c.ping()["service"] != p.PLANNER:
                            raise AssertionError("ping answered by something else")
                    elif kind == "list":
                        missing = set(mine) - {s["skill"] for s in c.skills()}
                        if missing:
                            raise AssertionError(f"skills/list lost {sorted(missing)}")
                    elif kind == "get" and mine:
                        name = rng.choice(mine)
                        check_skill(c.get(name), k, name)
                    elif kind == "show" and mine:
                        name = rng.choice(mine)
                        if c.show(name)["boundaries"] != list(expected[k].boundaries):
                            raise AssertionError(f"{name}: show answered other boundaries")
                    elif kind == "conditions":
                        r = c.conditions(
                            [
                                {"g": None, "o": None, "e": "not_near"},
                                {"g": None, "o": None, "e": "near"},
                            ]
                        )
                        if r["actions"][0]["eff"] != {"e": "near"}:
                            raise AssertionError(f"conditions answered {r['actions']}")
        except Exception as exc:  # noqa: BLE001 - every failure is reported, none is lost
            with lock:
                report.failures.append(f"client {k}: {type(exc).__name__}: {exc}")

    threads = [threading.Thread(target=worker, args=(k,)) for k in range(len(demos))]
    t0 = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    report.elapsed_s = time.perf_counter() - t0
    # afterwards: every skill learned is listed and intact
    try:
        with Client(connect=connect, mode=mode) as c:
            c.wait_for_planner(READY_S)
            listed = {s["skill"] for s in c.skills()}
            for name, k in sorted(report.learned.items()):
                if name not in listed:
                    report.failures.append(f"{name} (client {k}) is not listed afterwards")
                    continue
                try:
                    check_skill(c.get(name), k, name)
                except (AssertionError, p.ServiceError) as exc:
                    report.failures.append(f"afterwards: {exc}")
    except p.ServiceError as exc:
        report.failures.append(f"afterwards: {exc}")
    return report


def shifted_demos(demo_csv: str, n: int) -> list[str]:
    """``n`` distinct demonstrations: ``demo_csv`` with its clock shifted by k seconds."""
    demo = parse_csv(demo_csv, "bench")
    a = p.demonstration_arrays(demo)
    ee, objects = np.asarray(a["ee"]), {k: np.asarray(v) for k, v in a["objects"].items()}
    return [
        from_arrays(demo.t + k, ee, demo.gripper, objects, source=f"shifted {k}").to_csv_text()
        for k in range(n)
    ]


# --- kill detection -----------------------------------------------------------------------------


def kill_detection(client: Client, robot: ServiceProcess, robot_id: str, skill: str) -> float:
    """Execute ``skill`` on ``robot`` (a service at real-time speed), kill its process once it
    runs, and return the seconds until the waiting call failed with ``Gone``."""
    running = threading.Event()
    outcome: dict = {}

    def on_status(m: dict) -> None:
        if m.get("state") == "running":
            running.set()

    def execute() -> None:
        try:
            outcome["result"] = client.execute(skill, robot_id, on_status=on_status, timeout=120)
        except p.ServiceError as exc:
            outcome["error"] = exc
        outcome["at"] = time.monotonic()

    t = threading.Thread(target=execute, daemon=True)
    t.start()
    if not running.wait(60):
        raise RuntimeError(f"robot {robot_id} did not start running {skill}")
    killed = time.monotonic()
    robot.proc.kill()
    t.join(30)
    if not isinstance(outcome.get("error"), p.Gone):
        raise RuntimeError(f"the waiting call did not fail with gone: {outcome}")
    return outcome["at"] - killed


# --- the no-op round trip beside a bare zenoh get -------------------------------------------------

BARE_KEY = "cobt/bench/bare"
_BARE_QUERYABLE = """
import sys, threading
from cobt.services.config import Network, open_session
import zenoh
session = open_session(Network("peer", (sys.argv[1],)), "planner")
queryable = session.declare_queryable(
    sys.argv[2], zenoh.handlers.Callback(lambda q: q.reply(q.key_expr, b"{}"), indirect=False)
)
print("ready", flush=True)
threading.Event().wait()
"""
"""A process with nothing but a zenoh session of the planner's kind (peer, listening on one
loopback endpoint, multicast scouting off) and a queryable that answers ``{}`` at once."""


def rpc_noop(pings: int = 1000, out: Callable[[str], None] = lambda line: None) -> dict:
    """The planner's no-op RPC (``ping`` through :class:`Client`) and a bare ``session.get`` on a
    bare queryable (:data:`_BARE_QUERYABLE`), both services separate processes of the same
    session kind on 127.0.0.1, called from one client session, interleaved call by call so that
    both see the same load: each ping followed by a bare get, in turn zenoh's default one (done
    when the query is finished) and one made as the RPC makes it (unconsolidated, done at the
    first reply). Returns median and p99 of each (ms) and the ratios."""
    procs: list[ServiceProcess] = []
    bare: subprocess.Popen | None = None
    with tempfile.TemporaryDirectory() as tmp_dir:
        tmp = Path(tmp_dir)
        ep, bare_ep = free_endpoint(), free_endpoint()
        try:
            procs.append(
                ServiceProcess("planner", ("planner", "--kb", str(tmp / "kb"), "--listen", ep), tmp)
            )
            bare = subprocess.Popen(
                [sys.executable, "-c", _BARE_QUERYABLE, bare_ep, BARE_KEY],
                stdout=subprocess.PIPE,
                text=True,
            )
            assert bare.stdout is not None
            bare.stdout.readline()
            wait_listening(bare_ep, procs)
            with Client(connect=[ep, bare_ep], mode="peer") as c:
                wait_ready(c, procs=procs)
                deadline = time.monotonic() + READY_S
                while not list(c.session.get(BARE_KEY, payload=b"{}", express=True)):
                    if time.monotonic() > deadline:
                        raise RuntimeError(f"the bare queryable at {bare_ep} never answered")
                c.ping()
                rpc, raw, first = [], [], []
                for i in range(pings):
                    t0 = time.perf_counter()
                    c.ping()
                    t1 = time.perf_counter()
                    if i % 2 == 0:  # zenoh's default get, done when the query is finished
                        replies = list(c.session.get(BARE_KEY, payload=b"{}", express=True))
                        raw.append(1e3 * (time.perf_counter() - t1))
                        if len(replies) != 1:
                            raise RuntimeError(f"the bare queryable gave {len(replies)} replies")
                    else:  # the get as the RPC makes it: unconsolidated, done at the first reply
                        for _reply in c.session.get(
                            BARE_KEY, payload=b"{}", express=True, consolidation=CONSOLIDATION
                        ):
                            break
                        first.append(1e3 * (time.perf_counter() - t1))
                    rpc.append(1e3 * (t1 - t0))
        finally:
            for proc in procs:
                proc.kill()
            if bare is not None:
                bare.kill()
                bare.wait(10)
    figures = {
        "n": pings,
        "rpc_noop_ms": round(statistics.median(rpc), 4),
        "rpc_noop_p99_ms": round(float(np.percentile(rpc, 99)), 4),
        "bare_zenoh_ms": round(statistics.median(raw), 4),
        "bare_zenoh_p99_ms": round(float(np.percentile(raw, 99)), 4),
    }
    figures["rpc_ratio"] = round(figures["rpc_noop_ms"] / figures["bare_zenoh_ms"], 3)
    figures["bare_zenoh_unconsolidated_ms"] = round(statistics.median(first), 4)
    figures["rpc_ratio_unconsolidated"] = round(
        figures["rpc_noop_ms"] / figures["bare_zenoh_unconsolidated_ms"], 3
    )
    out(
        f"no-op RPC (planner ping, {pings} calls, peer mode on 127.0.0.1, multicast scouting off): "
        f"median {figures['rpc_noop_ms']:.3f} ms, p99 {figures['rpc_noop_p99_ms']:.3f} ms; bare "
        f"zenoh get on a bare queryable, interleaved: median {figures['bare_zenoh_ms']:.3f} ms, "
        f"p99 {figures['bare_zenoh_p99_ms']:.3f} ms; ratio {figures['rpc_ratio']:.2f}×; the bare "
        f"get as the RPC makes it (unconsolidated, done at the first reply): median "
        f"{figures['bare_zenoh_unconsolidated_ms']:.3f} ms, ratio {figures['rpc_ratio_unconsolidated']:.2f}×"
    )
    return figures


TRANSPORTS = ("tcp", "tls", "tcp+usrpwd", "tls+usrpwd")
"""What ``cobt bench transports`` compares: plain tcp, mutual TLS, each with and without user/
password authentication and access control."""


def transports(
    sessions: int = 20, pings: int = 1000, out: Callable[[str], None] = print
) -> dict[str, dict]:
    """Session set-up and no-op round trip over each of :data:`TRANSPORTS`: a ``cobt serve
    planner`` process on a free loopback port, configured for it, and from this process
    ``sessions`` times a client session opened (with its liveliness subscriber) until its first
    ping is answered, then ``pings`` pings on one session. Returns, per transport, the median
    and p99 (ms) of both. Needs the openssl command (``cobt serve tls``)."""
    from .access import read_credentials, write_credentials
    from .tls import read_tls, write_tls

    figures: dict[str, dict] = {}
    with tempfile.TemporaryDirectory() as tmp_dir:
        tmp = Path(tmp_dir)
        write_tls(tmp / "tls", ("planner", "operator"))
        write_credentials(tmp / "auth", {"planner": ("planner",), "operator": ("read", "teach")})
        for transport in TRANSPORTS:
            tls, auth = transport.startswith("tls"), transport.endswith("usrpwd")
            ep = free_endpoint().replace("tcp/", "tls/" if tls else "tcp/")
            argv = ["planner", "--kb", str(tmp / f"kb-{len(figures)}"), "--listen", ep]
            argv += ["--tls", str(tmp / "tls" / "planner")] if tls else []
            argv += ["--access", str(tmp / "auth" / "access.json")] if auth else []
            planner = ServiceProcess("planner", argv, tmp)
            options: dict[str, Any] = {
                "connect": [ep],
                "tls": read_tls(tmp / "tls" / "operator") if tls else None,
                "credentials": read_credentials(tmp / "auth" / "operator.cred") if auth else None,
            }
            try:
                wait_listening(ep, [planner])
                with Client(**options) as c:
                    wait_ready(c, procs=[planner])
                    setup = []
                    for _ in range(sessions):
                        t0 = time.perf_counter()
                        with Client(**options) as fresh:
                            fresh.ping()
                            setup.append(1e3 * (time.perf_counter() - t0))
                    rt = c.round_trip(pings)
            finally:
                planner.kill()
            setup.sort()
            figures[transport] = {
                "sessions": sessions,
                "setup_median_ms": round(statistics.median(setup), 2),
                "setup_p99_ms": round(setup[min(sessions - 1, int(0.99 * sessions))], 2),
                "pings": pings,
                "ping_median_ms": rt["median_ms"],
                "ping_p99_ms": rt["p99_ms"],
            }
            f = figures[transport]
            out(
                f"{transport:<11} session set-up + first ping ({sessions}×): median "
                f"{f['setup_median_ms']:.1f} ms, p99 {f['setup_p99_ms']:.1f} ms; ping ({pings}×): "
                f"median {f['ping_median_ms']:.3f} ms, p99 {f['ping_p99_ms']:.3f} ms"
            )
    return figures


# --- the benchmark ------------------------------------------------------------------------------


def bench_services(
    clients: int = 8,
    requests: int = 50,
    hostile: int = 1000,
    pings: int = 1000,
    kills: int = 3,
    seed: int = 0,
    out: Callable[[str], None] = print,
) -> dict:
    """Run the services benchmark (module docstring) and return its figures."""
    figures: dict = {}
    procs: list[ServiceProcess] = []
    with tempfile.TemporaryDirectory() as tmp_dir:
        tmp = Path(tmp_dir)
        rec = record("pick_place", seed=seed)
        write_csv(rec, tmp / "demo.csv")
        demo_csv = (tmp / "demo.csv").read_text()
        ep = free_endpoint()

        def start(name: str, *argv: str) -> ServiceProcess:
            s = ServiceProcess(name, argv, tmp)
            procs.append(s)
            return s

        try:
            planner = start("planner", "planner", "--kb", str(tmp / "kb"), "--listen", ep)
            r1 = start(
                "r1", "robot", "--id", "r1", "--task", "pick_place", "--connect", ep,
                "--mode", "peer", "--speed", "0",
            )  # fmt: skip
            with Client(connect=[ep], mode="peer") as c:
                wait_ready(c, robots=("r1",), procs=(planner, r1))
                out(f"services: planner and robot r1 (pick_place) in peer mode at {ep}")

                # the flow
                t0 = time.perf_counter()
                s = c.learn("cube_to_tray", csv=demo_csv, source=f"recorder seed {seed}")
                learn_s = time.perf_counter() - t0
                statuses: list[dict] = []
                trees: list[dict] = []
                t0 = time.perf_counter()
                r = c.execute(
                    "cube_to_tray", "r1", seed=seed, on_status=statuses.append,
                    on_tree=trees.append, timeout=600,
                )  # fmt: skip
                execute_s = time.perf_counter() - t0
                t0 = time.perf_counter()
                c.learn("cube_to_tray_again", csv=demo_csv, store=False)
                warm_s = time.perf_counter() - t0
                figures["flow"] = {
                    "learn_rpc_s": round(learn_s, 3),
                    "learn_again_rpc_s": round(warm_s, 3),
                    "learn_pipeline_s": s["timing_s"]["total"],
                    "execute_rpc_s": round(execute_s, 3),
                    "outcome": r["outcome"],
                    "ticks": r["ticks"],
                    "sim_time_s": r["sim_time_s"],
                    "status_messages": len(statuses),
                    "tree_messages": len(trees),
                }
                out(
                    f"flow: learn {learn_s * 1000:.0f} ms over RPC ({len(s['actions'])} actions; "
                    f"{warm_s * 1000:.0f} ms the second time), "
                    f"execute on r1: {r['outcome']} after {r['ticks']} ticks, "
                    f"{r['sim_time_s']:.1f} s simulated in {execute_s:.1f} s; "
                    f"{len(statuses)} status and {len(trees)} tree messages received"
                )

                # round trip of a no-op query
                for who, robot in (("planner", None), ("robot r1", "r1")):
                    rt = c.round_trip(pings, robot)
                    figures[f"round_trip_{'robot' if robot else 'planner'}_ms"] = rt
                    out(
                        f"round trip of a no-op query to the {who} ({rt['n']} pings): median "
                        f"{rt['median_ms']:.3f} ms, p99 {rt['p99_ms']:.3f} ms, max "
                        f"{rt['max_ms']:.3f} ms"
                    )

                # the same no-op query without the client layer: what the binding costs
                key = p.planner_key(c.prefix, "ping")
                times = []
                for _ in range(pings):
                    t0 = time.perf_counter()
                    list(c.session.get(key, payload=b"{}"))
                    times.append((time.perf_counter() - t0) * 1000.0)
                times.sort()
                figures["round_trip_raw_get_ms"] = {
                    "n": pings,
                    "median_ms": round(statistics.median(times), 3),
                    "p99_ms": round(times[min(pings - 1, int(0.99 * pings))], 3),
                }
                out(
                    f"the same query as a bare zenoh get (no client layer): median "
                    f"{statistics.median(times):.3f} ms, p99 "
                    f"{figures['round_trip_raw_get_ms']['p99_ms']:.3f} ms"
                )

                # concurrency
                demos = shifted_demos(demo_csv, clients)
                expected = [
                    pipeline.learn(demonstration.parse_csv(d, f"client {k}"), f"c{k}")
                    for k, d in enumerate(demos)
                ]
                rep = concurrent_clients([ep], demos, expected, requests)
                figures["concurrency"] = {
                    "clients": clients,
                    "requests_per_client": requests,
                    "errors": len(rep.failures),
                    "skills_learned": len(rep.learned),
                    "elapsed_s": round(rep.elapsed_s, 2),
                    "requests_per_s": round(clients * requests / rep.elapsed_s, 1),
                }
                out(
                    f"concurrency: {clients} clients x {requests} requests in "
                    f"{rep.elapsed_s:.1f} s ({clients * requests / rep.elapsed_s:.0f} requests/s): "
                    f"{len(rep.failures)} errors; {len(rep.learned)} skills learned, "
                    + ("all listed and intact" if not rep.failures else "PROBLEMS")
                )
                for f in rep.failures[:10]:
                    out(f"  {f}")

                # hostile requests
                reqs = hostile_requests(random.Random(seed), demo_csv, hostile)
                h = send_hostile(c.session, reqs)
                up = planner.alive() and r1.alive() and c.ping()["service"] == p.PLANNER
                figures["hostile"] = {
                    "sent": h.sent,
                    "error_replies": sum(h.codes.values()),
                    "problems": len(h.problems),
                    "codes": h.codes,
                    "elapsed_s": round(h.elapsed_s, 2),
                    "services_up": up,
                }
                out(
                    f"hostile: {h.sent} malformed requests in {h.elapsed_s:.1f} s, "
                    f"{sum(h.codes.values())} error replies, {len(h.problems)} problems; "
                    f"services {'still up' if up else 'DOWN'}; codes "
                    + ", ".join(f"{k} {v}" for k, v in sorted(h.codes.items()))
                )
                for prob in h.problems[:10]:
                    out(f"  {prob}")

                # kill detection
                latencies = []
                for i in range(kills):
                    rid = f"k{i}"
                    robot_proc = start(
                        rid, "robot", "--id", rid, "--task", "pick_place", "--connect", ep,
                        "--mode", "peer", "--speed", "1",
                    )  # fmt: skip
                    wait_ready(c, planner=False, robots=(rid,), procs=(robot_proc,))
                    latencies.append(kill_detection(c, robot_proc, rid, "cube_to_tray"))
                if latencies:
                    figures["kill_detection_ms"] = {
                        "n": len(latencies),
                        "each": [round(1000 * x, 1) for x in latencies],
                        "median": round(1000 * statistics.median(latencies), 1),
                        "max": round(1000 * max(latencies), 1),
                    }
                    out(
                        f"kill detection: a robot killed mid-execution, its waiting client failed "
                        f"after median {1000 * statistics.median(latencies):.0f} ms, max "
                        f"{1000 * max(latencies):.0f} ms ({len(latencies)} kills; bound 2000 ms)"
                    )
        finally:
            for proc in procs:
                proc.kill()
    return figures


def run_from_args(args) -> dict:
    figures = bench_services(
        args.clients,
        args.requests,
        args.hostile,
        args.pings,
        3 if args.kills is None else args.kills,
        getattr(args, "seed", 0),
    )
    if args.json:
        print(json.dumps(figures))
    return figures
