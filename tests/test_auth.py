"""Authenticated services over loopback: zenoh user/password and access control.

A planner (the listener, with ``access.json``) and robot r1 (a client of it, with ``robot.cred``)
run in this process on a free loopback port, multicast scouting off. Every caller is a real zenoh
session: without credentials, with a wrong password, or as a user whose roles allow some methods
and not others. A denied query gets no reply at all (zenoh drops it), so the client reports
``not_authorized`` ("not authorized or not reachable") a moment after the query ends.
"""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh
from synthetic import pick_place

from cobt.cli import main
from cobt.knowledge_base import KnowledgeBase
from cobt.services import planner as planner_service
from cobt.services import protocol as p
from cobt.services import robot as robot_service
from cobt.services.access import (
    AccessError,
    Credentials,
    read_access,
    read_credentials,
    write_credentials,
)
from cobt.services.bench import free_endpoint
from cobt.services.client import Client, call
from cobt.services.config import Network, open_session

REPO = Path(__file__).resolve().parent.parent
USERS = {
    "planner": ("planner",),
    "robot": ("robot",),
    "operator": ("read", "teach", "operate"),
    "reader": ("read",),
    "teacher": ("teach",),
    "arm2": ("robot",),  # may serve robot r2 only
}
SCENE = {"format": "cobt-scene", "version": 1, "objects": {}}  # refused before it is read


@pytest.fixture(scope="module")
def secured(tmp_path_factory):
    """The planner and robot r1 behind access control, a stored skill, a client per user."""
    tmp = tmp_path_factory.mktemp("auth")
    write_credentials(tmp / "auth", USERS, {"arm2": ["r2"]})
    access = read_access(tmp / "auth" / "access.json")
    ep = free_endpoint()
    kb = KnowledgeBase(tmp / "kb")
    psession = open_session(Network(listen=(ep,), access=access), "planner")
    planner = planner_service.Planner(psession, kb, workers=2)
    planner.start()
    stop, failure = threading.Event(), []
    rsession = open_session(
        Network(connect=(ep,), credentials=read_credentials(tmp / "auth" / "robot.cred")),
        "robot",
    )

    def serve_robot():
        try:
            robot_service.run(rsession, "r1", "pick_place", "cobt", None, 0.0, stop)
        except Exception as exc:  # recorded: the claim test asserts there is none
            failure.append(exc)

    robot = threading.Thread(target=serve_robot, daemon=True)
    robot.start()
    clients = {
        u: Client(connect=[ep], credentials=read_credentials(tmp / "auth" / f"{u}.cred"))
        for u in ("operator", "reader", "teacher")
    }
    assert clients["operator"].wait_for_robot("r1", 30), "robot r1 never came up"
    clients["operator"].learn("cube_to_tray", csv=pick_place(seed=0).to_csv_text())
    yield type(
        "Secured",
        (),
        {
            "endpoint": ep,
            "auth": tmp / "auth",
            "kb": kb,
            "robot": robot,
            "failure": failure,
            **clients,
        },
    )
    for c in clients.values():
        c.close()
    stop.set()
    robot.join(10)
    rsession.close()
    planner.close()
    psession.close()


def _names(secured) -> list[str]:
    return secured.kb.names()


WRITES = [
    ("planner", "learn", {"name": "evil", "csv": "t\n0\n"}),
    ("planner", "compose", {"scene": SCENE, "name": "evil_kit"}),
    ("planner", "skills/delete", {"name": "cube_to_tray"}),
    ("robot", "execute", {"skill": "cube_to_tray", "max_time_s": 0.5}),
    ("robot", "stop", {}),
]


def _key(service: str, method: str) -> str:
    return (
        p.planner_key("cobt", method) if service == "planner" else p.robot_key("cobt", "r1", method)
    )


def test_a_client_without_credentials_or_with_a_wrong_password_cannot_join(secured):
    for credentials in (
        None,
        Credentials("reader", "not-the-password"),
        Credentials("eve", "x" * 12),
    ):
        t0 = time.monotonic()
        with pytest.raises(p.Unreachable) as err:
            Client(connect=[secured.endpoint], credentials=credentials)
        assert time.monotonic() - t0 < 10
        assert "--credentials" in err.value.message and secured.endpoint in err.value.message


def test_an_unauthenticated_peer_gets_no_reply_to_any_write_or_robot_command(secured):
    # a peer-mode session opens even when its link is refused; every query it sends ends unanswered
    with open_session(Network(mode="peer", connect=(secured.endpoint,)), "caller") as stranger:
        for service, method, args in WRITES + [("planner", "skills/list", {})]:
            t0 = time.monotonic()
            with pytest.raises(p.Unreachable) as err:
                call(stranger, _key(service, method), args, timeout=1.0)
            assert err.value.code == p.UNREACHABLE and time.monotonic() - t0 < 2, method
    assert _names(secured) == ["cube_to_tray"]
    assert secured.reader.ping("r1")["busy"] is False


def test_a_reader_may_read_and_is_refused_every_write_and_robot_command(secured):
    reader = secured.reader
    assert [s["skill"] for s in reader.skills()] == ["cube_to_tray"]
    assert reader.show("cube_to_tray")["target"] == "cube"
    assert reader.status("r1")["robot"] == "r1"
    for service, method, args in WRITES:
        call_ = reader.planner if service == "planner" else lambda m, a: reader.robot("r1", m, a)
        with pytest.raises(p.NotAuthorized) as err:
            call_(method, args)
        assert err.value.code == p.NOT_AUTHORIZED and "not authorized" in err.value.message
    assert _names(secured) == ["cube_to_tray"] and not secured.kb.composite_names()


def test_a_teacher_may_learn_but_not_operate_a_robot_and_an_operator_may(secured):
    summary = secured.teacher.learn("taught", csv=pick_place(seed=1).to_csv_text())
    assert summary["stored"] is True and "taught" in _names(secured)
    assert secured.teacher.delete("taught")["deleted"] == "taught"
    with pytest.raises(p.NotAuthorized):
        secured.teacher.execute("cube_to_tray", "r1", max_time_s=0.5, timeout=20)
    r = secured.operator.execute("cube_to_tray", "r1", max_time_s=0.5, timeout=60)
    assert r["skill"] == "cube_to_tray" and r["ticks"] > 10, r


def test_a_robot_user_cannot_pose_as_the_planner(secured):
    robot_user = read_credentials(secured.auth / "robot.cred")
    with open_session(Network(connect=(secured.endpoint,), credentials=robot_user), "caller") as s:
        fake = s.declare_queryable(
            p.planner_key("cobt", "**"),
            lambda q: q.reply(q.key_expr, p.encode_result("skills/list", {"skills": []}, None)),
        )
        time.sleep(0.5)  # zenoh's declaration round trips
        replies = list(  # every queryable's answer, not only the best matching one
            secured.reader.session.get(
                p.planner_key("cobt", "skills/list"),
                target=zenoh.QueryTarget.ALL,
                consolidation=zenoh.ConsolidationMode.NONE,
                timeout=2.0,
            )
        )
        fake.undeclare()
    assert len(replies) == 1 and replies[0].ok is not None
    listed = json.loads(replies[0].ok.payload.to_bytes())["result"]["skills"]
    assert [x["skill"] for x in listed] == ["cube_to_tray"]


def test_a_user_without_the_robot_role_cannot_take_a_robot_id(secured):
    # the attack of issue 11: an older claim token makes the robot with that id exit at once
    older = p.robot_key("cobt", "r1", "claim/0000000000000000-x")
    claim = secured.reader.session.liveliness().declare_token(older)
    try:
        time.sleep(1.0)  # without access control r1 exits within 0.22 s
        assert secured.robot.is_alive() and not secured.failure
        assert secured.reader.ping("r1")["robot"] == "r1"
    finally:
        claim.undeclare()


def test_a_robot_user_bound_to_another_id_cannot_claim_or_serve_this_one(secured):
    arm2 = read_credentials(secured.auth / "arm2.cred")
    with open_session(Network(connect=(secured.endpoint,), credentials=arm2), "caller") as s:
        fake = s.declare_queryable(
            p.robot_key("cobt", "r1", "**"),
            lambda q: q.reply(q.key_expr, p.encode_result("ping", {"robot": "fake"}, None)),
        )
        claim = s.liveliness().declare_token(p.robot_key("cobt", "r1", "claim/0000000000000000-x"))
        time.sleep(1.0)
        replies = list(
            secured.reader.session.get(
                p.robot_key("cobt", "r1", "ping"),
                target=zenoh.QueryTarget.ALL,
                consolidation=zenoh.ConsolidationMode.NONE,
                timeout=2.0,
            )
        )
        claim.undeclare()
        fake.undeclare()
    assert len(replies) == 1 and replies[0].ok is not None
    assert json.loads(replies[0].ok.payload.to_bytes())["result"]["robot"] == "r1"
    assert secured.robot.is_alive() and not secured.failure


def test_cobt_call_passes_credentials_and_names_a_refusal(secured, tmp_path):
    def cobt_call(user: str, *argv: str) -> subprocess.CompletedProcess:
        return subprocess.run(
            [sys.executable, "-m", "cobt.cli", "call", *argv, "--connect", secured.endpoint],
            cwd=REPO,
            env=dict(os.environ, COBT_CREDENTIALS=str(secured.auth / f"{user}.cred")),
            capture_output=True,
            text=True,
            timeout=60,
        )

    r = cobt_call("reader", "skills")
    assert r.returncode == 0 and "cube_to_tray" in r.stdout, r.stderr
    r = cobt_call("reader", "delete", "cube_to_tray")
    assert r.returncode == 3 and "[not_authorized]" in r.stderr, r.stderr
    assert _names(secured) == ["cube_to_tray"]


def test_listening_beyond_loopback_without_an_access_file_is_refused(tmp_path, capsys):
    rc = main(["serve", "planner", "--kb", str(tmp_path), "--listen", "tcp/0.0.0.0:0"])
    err = capsys.readouterr().err
    assert rc == 2 and "without authentication" in err and "cobt serve credentials" in err
    assert main(["serve", "router"]) == 2  # its default, tcp/0.0.0.0:7447
    with pytest.raises(AccessError, match="without authentication"):
        Network(listen=("tcp/[::]:7447",)).check_secure("planner")
    Network(listen=("tcp/0.0.0.0:7447",), insecure=True).check_secure("planner")
    Network(listen=("tcp/127.0.0.1:7447",)).check_secure("planner")
    Network(listen=("tcp/localhost:7447",)).check_secure("router")
    with pytest.raises(AccessError, match="drop --mode peer"):
        Network(mode="peer", credentials=Credentials("reader", "x" * 12)).check_secure("caller")


def test_serve_help_teaches_how_to_set_credentials(capsys):
    with pytest.raises(SystemExit):
        main(["serve", "planner", "--help"])
    out = capsys.readouterr().out
    assert "cobt serve credentials auth" in out and "--access" in out and "--credentials" in out
    assert "not authorized or not reachable" in out


def test_credentials_are_private_random_and_never_overwritten(tmp_path):
    files = write_credentials(tmp_path / "a", {"alice": ("read",), "bob": ("teach", "operate")})
    assert [f.name for f in files] == ["access.json", "alice.cred", "bob.cred"]
    assert all(stat.S_IMODE(f.stat().st_mode) == 0o600 for f in files)
    access = read_access(files[0])
    alice = read_credentials(files[1])
    assert access.users["alice"] == (alice.password, ("read",)) and len(alice.password) >= 24
    assert alice.password != read_credentials(files[2]).password
    assert "password" not in repr(alice) and alice.password not in repr(alice)
    with pytest.raises(AccessError, match="exists"):
        write_credentials(tmp_path / "a", {"alice": ("read",)})
    with pytest.raises(AccessError, match="roles"):
        write_credentials(tmp_path / "b", {"alice": ("admin",)})
    (tmp_path / "bad.cred").write_text("alice\n")
    with pytest.raises(AccessError, match="user:password"):
        read_credentials(tmp_path / "bad.cred")


def test_a_denied_query_from_a_raw_session_ends_with_no_reply_at_once(secured):
    """What zenoh's access control does to a denied query, as a bare zenoh client sees it."""
    session: zenoh.Session = secured.reader.session
    t0 = time.monotonic()
    replies = list(session.get(p.planner_key("cobt", "skills/delete"), timeout=5.0))
    assert replies == [] and time.monotonic() - t0 < 1.0


def test_through_a_router_with_the_access_file_the_same_roles_hold(secured, tmp_path):
    """The README's across-machines set-up on loopback: the router keeps the access file, the
    planner and the callers are its clients with credentials."""
    ep = free_endpoint()
    cred = {u: read_credentials(secured.auth / f"{u}.cred") for u in USERS}
    access = read_access(secured.auth / "access.json")
    with open_session(Network(listen=(ep,), access=access), "router"):
        psession = open_session(Network(connect=(ep,), credentials=cred["planner"]), "planner")
        planner = planner_service.Planner(psession, KnowledgeBase(tmp_path / "kb"), workers=1)
        planner.start()
        try:
            with (
                Client(connect=[ep], credentials=cred["operator"]) as operator,
                Client(connect=[ep], credentials=cred["reader"]) as reader,
            ):
                assert operator.wait_for_planner(10)
                assert operator.learn("routed", csv=pick_place(seed=2).to_csv_text())["stored"]
                assert [s["skill"] for s in reader.skills()] == ["routed"]
                with pytest.raises(p.NotAuthorized):
                    reader.delete("routed")
        finally:
            planner.close()
            psession.close()
