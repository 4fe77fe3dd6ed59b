"""The zenoh services over loopback: every RPC, concurrency, hostile requests, a robot killed
mid-execution, a planner restarted, the ``cobt call`` command.

Services run as separate processes (``python -m cobt.cli serve ...``) on distinct free ports with
multicast scouting off; readiness is awaited through their liveliness tokens; every process is
killed at teardown.
"""

from __future__ import annotations

import json
import os
import random
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from synthetic import GOAL_SCENE as SCENE
from synthetic import pick_place

from cobt import demonstration, pipeline
from cobt.services import protocol as p
from cobt.services.bench import (
    READY_S,
    ServiceProcess,
    concurrent_clients,
    free_endpoint,
    hostile_requests,
    send_hostile,
    wait_listening,
    wait_ready,
)
from cobt.services.client import Client
from cobt.services.config import Network, zenoh_config
from cobt.skill import skill_summary as learn_summary

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def services(tmp_path_factory):
    """Start ``cobt serve ...`` processes on demand; kill them all at the end of the module."""
    started: list[ServiceProcess] = []
    tmp = tmp_path_factory.mktemp("services")

    def start(name: str, *argv: str) -> ServiceProcess:
        s = ServiceProcess(name, argv, tmp)
        started.append(s)
        return s

    start.tmp = tmp
    yield start
    for s in started:
        s.kill()


# --- the peer network: a planner and two robots on one machine ----------------------------------


def start_robot(services, robot_id: str, endpoint: str, speed: str = "0") -> ServiceProcess:
    """``cobt serve robot`` for ``robot_id`` (pick_place), a peer meeting the others at
    ``endpoint``."""
    return services(
        robot_id,
        "robot",
        "--id",
        robot_id,
        "--task",
        "pick_place",
        "--mode",
        "peer",
        "--connect",
        endpoint,
        "--speed",
        speed,
    )


@pytest.fixture(scope="module")
def net(services):
    ep = free_endpoint()
    kb = services.tmp / "kb"
    planner = services("planner", "planner", "--kb", str(kb), "--listen", ep)
    r1 = start_robot(services, "r1", ep)
    r2 = start_robot(services, "r2", ep)
    client = Client(connect=[ep], mode="peer")
    wait_ready(client, robots=("r1", "r2"), procs=(planner, r1, r2))
    yield type(
        "Net",
        (),
        {"endpoint": ep, "kb": kb, "planner": planner, "r1": r1, "r2": r2, "client": client},
    )
    client.close()


@pytest.fixture(scope="module")
def demo_csv():
    return pick_place(seed=0).to_csv_text()


@pytest.fixture(scope="module")
def stored(net, demo_csv):
    """The skill cube_to_tray, learned on the planner."""
    return net.client.learn("cube_to_tray", csv=demo_csv, source="synthetic seed 0")


def _same_skill(a, b) -> None:
    assert a.name == b.name and a.target == b.target and a.goal == b.goal
    assert a.boundaries == b.boundaries and a.states == b.states
    assert [(x.pre, x.eff) for x in a.actions] == [(x.pre, x.eff) for x in b.actions]
    for x, y in zip(a.actions, b.actions, strict=True):
        np.testing.assert_allclose(x.primitive.weights, y.primitive.weights, rtol=0, atol=1e-12)
        assert x.primitive.relative_object == y.primitive.relative_object
    assert a.facts == b.facts


def test_learn_answers_the_summary_of_cobt_learn_json(net, demo_csv, stored):
    local = pipeline.learn(demonstration.parse_csv(demo_csv, "synthetic seed 0"), "cube_to_tray")
    expected = learn_summary(local)
    assert set(stored) == set(expected) | {"stored"}
    for key in set(expected) - {"timing_s"}:  # the skill, its table and conflicts, not the clock
        assert stored[key] == expected[key], key
    assert {"read", "segmentation", "conditions", "store", "total"} <= set(stored["timing_s"])
    assert stored["stored"] is True


def test_learn_accepts_a_demonstration_as_arrays(net):
    demo = pick_place(seed=1)
    s = net.client.learn("from_arrays", arrays=p.demonstration_arrays(demo), store=False)
    assert s["target"] == "cube" and s["goal"] == "tray" and len(s["actions"]) == 5
    assert s["stored"] is False
    assert "from_arrays" not in [x["skill"] for x in net.client.skills()]


def test_skills_list_show_get_delete(net, demo_csv, stored):
    c = net.client
    c.learn("doomed", csv=demo_csv)
    listed = {s["skill"]: s for s in c.skills()}
    assert listed["cube_to_tray"]["target"] == "cube" and listed["cube_to_tray"]["actions"] == 5
    shown = c.show("cube_to_tray")
    assert shown["boundaries"] == stored["boundaries"]
    assert "Action 5" in shown["tree"] and "effects of 1 hold" in shown["tree"]
    local = pipeline.learn(demonstration.parse_csv(demo_csv, "synthetic seed 0"), "cube_to_tray")
    _same_skill(c.get("cube_to_tray"), local)
    assert c.delete("doomed") == {"deleted": "doomed", "kind": "skill"}
    assert "doomed" not in [s["skill"] for s in c.skills()]
    with pytest.raises(p.RemoteError) as err:
        c.show("doomed")
    assert err.value.code == p.NOT_FOUND and "doomed" in err.value.message


def test_learn_refuses_to_replace_when_asked_not_to(net, demo_csv, stored):
    with pytest.raises(p.RemoteError) as err:
        net.client.learn("cube_to_tray", csv=demo_csv, replace=False)
    assert err.value.code == p.EXISTS


def test_conditions_reproduce_the_design_table(net):
    states = [
        {"g": None, "o": None, "e": "not_near"},
        {"g": None, "o": None, "e": "near"},
        {"g": "close", "o": None, "e": "near"},
        {"g": "close", "o": "on_goal", "e": "near"},
        {"g": "open", "o": "on_goal", "e": "near"},
        {"g": "open", "o": "on_goal", "e": "not_near"},
    ]
    r = net.client.conditions(states)
    assert [a["eff"] for a in r["actions"]] == [
        {"e": "near"},
        {"g": "close", "e": "near"},
        {"o": "on_goal", "e": "near"},
        {"g": "open", "o": "on_goal"},
        {"o": "on_goal", "e": "not_near"},
    ]
    assert r["conflicts"] == []


def test_explain_and_query_answer_from_the_logic(net, stored):
    e = net.client.explain("cube_to_tray", action=2)
    assert e["skill"] == "cube_to_tray" and [a["index"] for a in e["actions"]] == [2]
    assert "eff(2,g,close)" in e["text"]
    w = net.client.explain("cube_to_tray", why_not="eff(1,g,close)")
    assert w["present"] is False and w["reasons"]
    q = net.client.query("eff(S,A,g,close)")
    rows = [r for t in q["answers"] for r in t["rows"]]
    assert ["cube_to_tray", 2] in rows


def test_compose_answers_the_composite_and_its_explanation_without_storing_it(net, stored):
    r = net.client.compose(SCENE, "kit", store=False)
    assert r["stored"] is False and r["composite"]["composite"] == "kit"
    assert [k["skill"] for k in r["composite"]["components"]] == ["cube_to_tray"]
    assert r["composite"]["components"][0]["reference"] == "tray" and "cube_to_tray" in r["text"]
    assert "kit" not in net.client.planner("skills/list")["composites"]
    with pytest.raises(p.RemoteError) as err:
        net.client.compose({**SCENE, "objects": []}, "kit")
    assert err.value.code == p.BAD_REQUEST and "objects" in err.value.message
    with pytest.raises(p.RemoteError) as err:
        net.client.compose({**SCENE, "objects": {"unicorn": SCENE["objects"]["cube"]}}, "kit")
    assert (
        err.value.code in (p.COMPOSITION_FAILED, p.BAD_REQUEST) and "unicorn" in err.value.message
    )


def test_ping_and_round_trip(net):
    r = net.client.ping()
    assert r["service"] == "planner" and r["protocol"] == p.VERSION
    stats = net.client.round_trip(200)
    assert 0 < stats["median_ms"] <= stats["p99_ms"] <= stats["max_ms"]
    print(
        f"\nround trip over {stats['n']} pings: median {stats['median_ms']} ms, "
        f"p99 {stats['p99_ms']} ms"
    )


def test_robots_answer_under_their_own_ids(net):
    assert net.client.ping("r1")["robot"] == "r1"
    r2 = net.client.ping("r2")
    assert r2["robot"] == "r2" and r2["task"] == "pick_place" and r2["busy"] is False
    assert {"r1", "r2"} <= set(net.client.robots(wait=0))
    with pytest.raises(p.Unreachable):
        net.client.robot("ghost", "ping", timeout=0.5)


def test_a_second_robot_with_a_taken_id_refuses_to_start(services, net):
    dup = start_robot(services, "r1", net.endpoint, speed="1")
    assert dup.proc.wait(READY_S) != 0
    assert "already serving" in dup.output()
    assert net.client.ping("r1")["robot"] == "r1"


def test_execute_fetches_the_skill_and_streams_status_and_tree(net, stored):
    statuses, trees = [], []
    r = net.client.execute(
        "cube_to_tray", "r1", seed=0, on_status=statuses.append, on_tree=trees.append, timeout=120
    )
    assert r["outcome"] == "success" and r["success"] is True, r
    assert r["robot"] == "r1" and r["skill"] == "cube_to_tray" and r["ticks"] > 100
    running = [m for m in statuses if m["state"] == "running"]
    assert len(running) >= 3
    m = running[-1]
    assert m["robot"] == "r1" and m["run"] == r["run"] and m["running"].startswith("Action")
    assert set(m["grounded"]) == {"g", "o", "e"} and "e=near" in m["conditions"]
    assert len(m["ee_pose"]["position"]) == 3 and len(m["ee_pose"]["quaternion"]) == 4
    assert [x["ticks"] for x in running] == sorted(x["ticks"] for x in running)
    assert statuses[-1]["state"] == "finished" and statuses[-1]["outcome"]["outcome"] == "success"
    assert trees and "Action 1 reach" in trees[-1]["unicode"] and "[" in trees[-1]["ascii"]
    assert net.client.status("r1")["state"] == "finished"


def test_stop_ends_an_execution_and_a_busy_robot_refuses_another(net, stored):
    first = threading.Event()

    def on_status(m):
        if m["state"] == "running":
            first.set()

    result = {}
    t = threading.Thread(
        target=lambda: result.update(
            net.client.execute("cube_to_tray", "r2", seed=5, on_status=on_status, timeout=120)
        )
    )
    t.start()
    assert first.wait(30)
    with pytest.raises(p.RemoteError) as err:
        net.client.execute("cube_to_tray", "r2", timeout=30)
    assert err.value.code == p.BUSY
    assert net.client.stop("r2")["stopping"] is True
    t.join(30)
    assert result["outcome"] == "stopped" and result["success"] is False
    assert net.client.ping("r2")["busy"] is False


def test_execute_of_an_unknown_skill_names_it(net):
    with pytest.raises(p.RemoteError) as err:
        net.client.execute("no_such_skill", "r1", timeout=30)
    assert err.value.code == p.NOT_FOUND and "no_such_skill" in err.value.message


# --- concurrency ---------------------------------------------------------------------------------


def test_concurrent_clients_lose_and_corrupt_nothing(net, stored):
    demos = [pick_place(seed=10 + k).to_csv_text() for k in range(4)]
    expected = [pipeline.learn(demonstration.parse_csv(d, "x"), "x") for d in demos]
    report = concurrent_clients([net.endpoint], demos, expected, requests=10, learn_every=5)
    assert not report.failures, report.failures
    assert sorted(report.learned) == sorted(f"c{k}_{i}" for k in range(4) for i in (0, 5))
    for name in report.learned:
        net.client.delete(name)


# --- hostile requests ----------------------------------------------------------------------------


def test_hostile_requests_each_get_one_error_reply_and_the_services_stay_up(net, stored, demo_csv):
    requests = hostile_requests(random.Random(7), demo_csv, total=None)
    assert len(requests) > 400
    report = send_hostile(net.client.session, requests)
    assert not report.problems, report.problems[:5]
    assert sum(report.codes.values()) == len(requests)
    assert {
        p.NOT_UTF8,
        p.INVALID_JSON,
        p.TOO_LARGE,
        p.BAD_REQUEST,
        p.UNKNOWN_METHOD,
        p.NOT_FOUND,
        p.INVALID_DEMONSTRATION,
        p.UNSUPPORTED_VERSION,
    } <= set(report.codes)
    assert net.planner.alive() and net.r1.alive()
    assert net.client.ping()["service"] == "planner" and net.client.ping("r1")["robot"] == "r1"
    names = {s["skill"] for s in net.client.skills()}
    assert "cube_to_tray" in names and "bad" not in names and "huge" not in names


# --- failures: a robot killed, a planner restarted (through a zenoh router) -------------------------


def test_a_client_waiting_on_a_killed_robot_fails_within_two_seconds(services, net, stored):
    r3 = start_robot(services, "r3", net.endpoint, speed="1")
    wait_ready(net.client, planner=False, robots=("r3",), procs=(r3,))
    running = threading.Event()
    outcome: dict = {}

    def on_status(m):
        if m["state"] == "running":
            running.set()

    def execute():
        try:
            outcome["result"] = net.client.execute(
                "cube_to_tray", "r3", on_status=on_status, timeout=120
            )
        except p.ServiceError as exc:
            outcome["error"] = exc
        outcome["at"] = time.monotonic()

    t = threading.Thread(target=execute)
    t.start()
    assert running.wait(30)
    killed = time.monotonic()
    r3.proc.kill()
    t.join(10)
    assert not t.is_alive()
    assert isinstance(outcome.get("error"), p.Gone), outcome
    detected = outcome["at"] - killed
    assert detected < 2.0
    print(f"\nrobot killed mid-execution: the waiting client failed after {detected * 1000:.0f} ms")


def test_cobt_call_execute_exits_nonzero_when_its_robot_is_killed(services, net, stored):
    r4 = start_robot(services, "r4", net.endpoint, speed="1")
    wait_ready(net.client, planner=False, robots=("r4",), procs=(r4,))
    running = threading.Event()
    sub = net.client.subscribe(
        "r4", p.STATUS, lambda m: running.set() if m["state"] == "running" else None
    )
    call = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "cobt.cli",
            "call",
            "execute",
            "cube_to_tray",
            "--robot",
            "r4",
            "--watch",
            "--mode",
            "peer",
            "--connect",
            net.endpoint,
        ],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert running.wait(READY_S), "r4 never ran the skill"
        r4.proc.kill()
        killed = time.monotonic()
        rc = call.wait(10)
        # Seen at once (the killed peer's socket closes); the bound only keeps out the 10 s
        # reply timeout, with room for a loaded 2-core machine. `cobt bench services` measures it.
        assert time.monotonic() - killed < 5.0
        out, err = call.communicate(timeout=10)
        assert rc == 3 and "[gone]" in err, err
        assert "[r4] starting" in out
    finally:
        sub.undeclare()
        if call.poll() is None:
            call.kill()
        call.wait(10)


def test_through_a_router_a_restarted_planner_keeps_its_skills(services, demo_csv, tmp_path):
    router_ep = free_endpoint()
    kb = tmp_path / "kb"
    router = services("router", "router", "--listen", router_ep)
    wait_listening(router_ep, (router,))
    planner = services("planner-a", "planner", "--kb", str(kb), "--connect", router_ep)
    robot = services(
        "rr", "robot", "--id", "rr", "--task", "pick_place", "--connect", router_ep, "--speed", "0"
    )
    with Client(connect=[router_ep]) as c:
        wait_ready(c, robots=("rr",), procs=(router, planner, robot))
        c.learn("kept", csv=demo_csv)
        before = c.get_record("kept")
        planner.proc.kill()  # no clean shutdown
        planner.proc.wait(10)
        assert c.liveliness.wait_gone(p.planner_key("cobt", p.ALIVE), 5)
        with pytest.raises(p.Unreachable):
            c.planner("skills/list", timeout=0.5)
        again = services("planner-b", "planner", "--kb", str(kb), "--connect", router_ep)
        wait_ready(c, procs=(again,))
        assert [s["skill"] for s in c.skills()] == ["kept"]
        assert c.get_record("kept") == before
        # the robot fetches the skill through the router from the new planner and runs it (for
        # half a simulated second: a whole execution is the business of other tests)
        r = c.execute("kept", "rr", seed=2, max_time_s=0.5, timeout=120)
        assert r["skill"] == "kept" and r["outcome"] == "timeout" and r["ticks"] > 10, r


# --- the cobt call command ----------------------------------------------------------------------


def cobt_call(net, *argv: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "cobt.cli",
            "call",
            *argv,
            "--mode",
            "peer",
            "--connect",
            net.endpoint,
        ],
        cwd=REPO,
        env=dict(os.environ, PYTHONPATH=str(REPO)),
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_cobt_call_mirrors_the_rpcs_with_exit_codes(net, demo_csv, stored, tmp_path):
    csv = tmp_path / "demo.csv"
    csv.write_text(demo_csv)
    r = cobt_call(net, "learn", str(csv), "--name", "cli_skill", "--json")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["skill"] == "cli_skill" and summary["boundaries"] == stored["boundaries"]
    r = cobt_call(net, "skills")
    assert r.returncode == 0 and "cli_skill" in r.stdout and "cube_to_tray" in r.stdout
    r = cobt_call(net, "ping", "--count", "50")
    assert r.returncode == 0 and "median" in r.stdout and "p99" in r.stdout
    r = cobt_call(net, "show", "no_such")
    assert r.returncode == 2 and "[not_found]" in r.stderr and "no_such" in r.stderr
    r = cobt_call(net, "ping", "--robot", "ghost", "--timeout", "1")
    assert r.returncode == 3 and "[unreachable]" in r.stderr
    r = cobt_call(net, "delete", "cli_skill")
    assert r.returncode == 0


def test_cobt_call_composes_a_scene_and_a_robot_executes_the_composite(net, stored, tmp_path):
    scene = tmp_path / "scene.json"
    scene.write_text(json.dumps(SCENE))
    r = cobt_call(net, "compose", str(scene), "--name", "kit")
    assert r.returncode == 0 and "cube_to_tray" in r.stdout, r.stdout + r.stderr
    assert "kit" in net.client.planner("skills/list")["composites"]
    got = net.client.get_record("kit")
    assert got["kind"] == "composite" and len(got["components"]) == 1
    r = cobt_call(net, "execute", "kit", "--robot", "r2", "--seed", "3", "--watch", "--json")
    assert r.returncode == 0, r.stdout + r.stderr
    lines = r.stdout.splitlines()
    statuses = [json.loads(x) for x in lines if x.startswith('{"version"')]
    result = json.loads("\n".join(x for x in lines if not x.startswith('{"version"')))
    assert result["kind"] == "composite" and result["outcome"] == "success", result
    assert result["skill"] == "kit" and statuses[-1]["state"] == "finished"
    assert {m.get("component") for m in statuses if m["state"] == "running"} == {"cube_to_tray"}
    r = cobt_call(net, "delete", "kit")
    assert r.returncode == 0 and "kit" not in net.client.planner("skills/list")["composites"]


def test_a_client_with_no_planner_fails_fast_and_names_the_problem():
    ep = free_endpoint()  # nothing listens here
    t0 = time.monotonic()
    with pytest.raises(p.Unreachable) as err:
        Client(connect=[ep])
    assert time.monotonic() - t0 < 10 and ep in err.value.message
    with Client(connect=[ep], mode="peer") as c, pytest.raises(p.Unreachable) as err:
        c.planner("ping", timeout=0.5)
    assert "cobt/planner" in err.value.message


def test_the_zenoh_config_keeps_multicast_off_and_a_short_lease():
    for role in ("planner", "robot", "caller"):
        for net in (Network(), Network(connect=("tcp/127.0.0.1:1",))):
            cfg = zenoh_config(net, role, wait=False)
            assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
            assert json.loads(cfg.get_json("transport/link/tx/lease")) <= 2000
    assert Network().endpoints("planner")[0] == ["tcp/127.0.0.1:7448"]
    assert Network().endpoints("robot")[1] == ["tcp/127.0.0.1:7448"]
    assert Network(connect=("tcp/h:7447",)).effective_mode("robot") == "client"


def test_a_name_with_a_trailing_newline_is_refused_at_the_rpc_boundary():
    with pytest.raises(p.RequestError, match="not valid"):
        p.check_id("skill", "cube_to_tray\n")
    assert p.check_id("skill", "cube_to_tray") == "cube_to_tray"


def test_cobt_call_prints_text_from_the_wire_with_control_characters_escaped(capsys):
    from argparse import Namespace

    from cobt.cli import serve

    evil = "demo.csv\x1b[2J\x1b]52;c;cm0gLXJmIH4=\x07\rforged line"

    class Planner:
        def planner(self, method, args=None, timeout=None):
            skill = {"skill": "s", "target": "cube", "goal": "tray", "actions": 5}
            listed = {**skill, "conflicts": 0, "source": evil}
            return {"skills": [listed], "unreadable": [{"skill": "u", "error": evil}]}

    assert serve._call_skills(Planner(), Namespace(json=False, timeout=None)) == 0
    out = capsys.readouterr().out
    assert "\x1b" not in out and "\r" not in out and "\x07" not in out
    assert out.count("\\x1b[2J") == 2 and "\\rforged line" in out
    assert p.printable("a\nb", newlines=True) == "a\nb" and p.printable("a\nb") == "a\\nb"
