"""Signed skills over loopback: a robot given the planner's public key executes only what the
planner signed.

Two zenoh networks on free loopback ports, multicast scouting off, nothing linking them:

- **A**, the genuine set-up: the planner (signing key ``K``) on a listening session, robot
  ``r1`` (given ``K``'s public key) and a caller, both clients of it;
- **B**, where the planner is down and a stranger answers ``cobt/planner/skills/get``: a bare
  zenoh queryable (:class:`FakePlanner`) on a listening session, robot ``r2`` (given ``K``'s
  public key too) and a caller. The stranger answers with a skill of its own (unsigned, or
  signed by its own key) or with genuine signed answers it gets from A's planner through a
  client session there (another skill's, an earlier one, one it altered).

Every refused execute must leave r2's status ``refused`` with error ``unverified`` and build no
simulated robot (``SimRobot`` is counted per executing thread); the control case — the stranger
relaying the genuine answer unchanged — must execute, so the refusals are the signature's doing.
"""

from __future__ import annotations

import json
import stat
import threading
from collections import Counter

import pytest
import zenoh
from synthetic import GOAL_SCENE as SCENE
from synthetic import pick_place

from cobt import pipeline
from cobt.cli import main
from cobt.errors import SignatureError
from cobt.knowledge_base import KnowledgeBase, skill_to_record
from cobt.services import planner as planner_service
from cobt.services import protocol as p
from cobt.services import robot as robot_service
from cobt.services import signing
from cobt.services.bench import free_endpoint
from cobt.services.client import Client
from cobt.services.config import Network, open_session

GET = p.planner_key("cobt", "skills/get")


class FakePlanner:
    """A bare zenoh queryable on ``cobt/planner/**``: answers every query with the result of
    ``answer(name, nonce)``, and keeps the arguments it was asked with."""

    def __init__(self, session: zenoh.Session):
        self.asked: list[dict] = []
        self.answer = lambda name, nonce: {}
        self._queryable = session.declare_queryable(
            p.planner_key("cobt", "**"), zenoh.handlers.Callback(self._on_query, indirect=False)
        )

    def _on_query(self, query: zenoh.Query) -> None:  # a relay may block: not on zenoh's thread
        threading.Thread(target=self._reply, args=(query,), daemon=True).start()

    def _reply(self, query: zenoh.Query) -> None:
        try:
            body = json.loads(query.payload.to_bytes()) if query.payload is not None else {}
            args = body.get("args", {})
            self.asked.append(args)
            result = self.answer(args.get("name"), args.get("nonce"))
            query.reply(query.key_expr, p.encode_result("skills/get", result, body.get("id")))
        finally:
            query.drop()

    def close(self) -> None:
        self._queryable.undeclare()


@pytest.fixture(scope="module")
def keys(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("keys")
    signing.write_keys(tmp / "planner")
    signing.write_keys(tmp / "stranger")
    return {
        "planner": signing.read_signing_key(tmp / "planner" / "signing.key"),
        "public": signing.read_planner_key(tmp / "planner" / "planner.pub"),
        "stranger": signing.read_signing_key(tmp / "stranger" / "signing.key"),
    }


@pytest.fixture(scope="module")
def nets(tmp_path_factory, keys):
    """Networks A and B (see the module docstring), the skills cube_to_tray and other and the
    composite kit stored on A's planner; SimRobot counted per executing thread."""
    tmp = tmp_path_factory.mktemp("signing")
    built: Counter = Counter()
    real_sim_robot = robot_service.SimRobot

    def counted(*a, **kw):
        built[threading.current_thread().name] += 1
        return real_sim_robot(*a, **kw)

    sessions: list[zenoh.Session] = []
    closing: list = []

    def session(network: Network, role: str) -> zenoh.Session:
        s = open_session(network, role)
        sessions.append(s)
        return s

    def robot(robot_id: str, ep: str) -> None:
        service = robot_service.RobotService(
            session(Network(connect=(ep,)), "robot"),
            robot_id,
            "pick_place",
            speed=0.0,
            planner_key=keys["public"],
        )
        service.start()
        closing.append(service)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(robot_service, "SimRobot", counted)
        ep_a, ep_b = free_endpoint(), free_endpoint()
        planner = planner_service.Planner(
            session(Network(listen=(ep_a,)), "planner"),
            KnowledgeBase(tmp / "kb"),
            workers=2,
            signing_key=keys["planner"],
        )
        planner.start()
        closing.append(planner)
        fake = FakePlanner(session(Network(listen=(ep_b,)), "planner"))
        closing.append(fake)
        robot("r1", ep_a)
        robot("r2", ep_b)
        a, b = Client(connect=[ep_a]), Client(connect=[ep_b])
        closing += [a, b]
        try:
            assert a.wait_for_robot("r1", 20) and b.wait_for_robot("r2", 20)
            a.learn("cube_to_tray", csv=pick_place(seed=0).to_csv_text())
            a.learn("other", csv=pick_place(seed=1).to_csv_text())
            a.compose(SCENE, "kit")
            yield type("Nets", (), {"a": a, "b": b, "fake": fake, "built": built})
        finally:
            for entity in reversed(closing):
                entity.close()
            for s in sessions:
                s.close()


def _relay(nets, name: str, nonce: str | None) -> dict:
    """A genuine signed answer of A's planner, asked for by the stranger through network A."""
    args = {"name": name} if nonce is None else {"name": name, "nonce": nonce}
    return nets.a.planner("skills/get", args)


def _rogue_skill() -> dict:
    """A cube_to_tray that is in no knowledge base: learned by the stranger from its own demo."""
    skill = pipeline.learn(pick_place(seed=3), "cube_to_tray")
    meta, arrays = skill_to_record(skill)
    return {"skill": "cube_to_tray", "kind": p.SKILL, **p.encode_skill(meta, arrays, skill.facts)}


def _refused(nets, answer, expected: str) -> p.RemoteError:
    """r2 is asked to execute cube_to_tray, the stranger answers with ``answer(name, nonce)``:
    the error, after checking that nothing was built and the status says why."""
    nets.fake.answer = answer
    asked_before, built_before = len(nets.fake.asked), nets.built["execute-r2"]
    with pytest.raises(p.RemoteError) as err:
        nets.b.execute("cube_to_tray", "r2", max_time_s=0.5, timeout=60)
    assert err.value.code == p.UNVERIFIED, err.value.message
    assert expected in err.value.message, err.value.message
    assert "\n" not in err.value.message
    assert len(nets.fake.asked) == asked_before + 1  # the robot did ask the stranger
    assert nets.fake.asked[-1]["name"] == "cube_to_tray" and len(nets.fake.asked[-1]["nonce"]) == 32
    assert nets.built["execute-r2"] == built_before  # no scene built, nothing ticked
    status = nets.b.status("r2")
    assert status["state"] == "refused" and status["skill"] == "cube_to_tray"
    assert status["error"] == {"code": p.UNVERIFIED, "message": err.value.message}
    assert nets.b.ping("r2")["busy"] is False
    return err.value


# --- the genuine planner ------------------------------------------------------------------------


def test_the_genuine_planners_signed_skill_is_executed(nets, keys):
    assert nets.a.ping()["signing_key"] == keys["planner"].fingerprint
    assert nets.a.ping("r1")["planner_key"] == keys["public"].fingerprint
    before = nets.built["execute-r1"]
    r = nets.a.execute("cube_to_tray", "r1", max_time_s=0.5, timeout=120)
    assert r["outcome"] == "timeout" and r["ticks"] > 10, r  # it ran (half a simulated second)
    assert nets.built["execute-r1"] == before + 1
    assert r["verified"]["key"] == keys["planner"].fingerprint
    assert [v["skill"] for v in r["verified"]["versions"]] == ["cube_to_tray"]


def test_a_signed_composite_is_executed(nets, keys):
    r = nets.a.execute("kit", "r1", max_time_s=0.5, timeout=120)
    assert r["kind"] == p.COMPOSITE and r["ticks"] > 10, r
    assert r["verified"]["key"] == keys["planner"].fingerprint
    assert [v["skill"] for v in r["verified"]["versions"]] == ["cube_to_tray"]


def test_a_genuine_answer_relayed_unchanged_is_executed(nets):
    """The control of the refusals below: through the stranger, the genuine answer to r2's own
    request runs (the stranger can delay or drop, never change, what r2 executes)."""
    nets.fake.answer = lambda name, nonce: _relay(nets, name, nonce)
    before = nets.built["execute-r2"]
    r = nets.b.execute("cube_to_tray", "r2", max_time_s=0.5, timeout=120)
    assert r["outcome"] == "timeout" and r["ticks"] > 10, r
    assert nets.built["execute-r2"] == before + 1


# --- a stranger answering skills/get ------------------------------------------------------------


def test_an_unsigned_skill_is_refused(nets, keys):
    rogue = _rogue_skill()
    err = _refused(nets, lambda name, nonce: rogue, "is unsigned")
    assert keys["public"].fingerprint in err.message


def test_a_skill_signed_by_another_key_is_refused(nets, keys):
    rogue = _rogue_skill()
    stranger = keys["stranger"]

    def signed_by_the_stranger(name, nonce):
        versions = [{"skill": name, "version": "v1"}]
        return signing.sign(rogue, stranger, "cobt", versions, nonce)

    err = _refused(nets, signed_by_the_stranger, "does not verify with the planner's key")
    assert stranger.fingerprint in err.message and keys["public"].fingerprint in err.message


def test_a_validly_signed_answer_for_another_skill_is_refused(nets):
    # the planner's own signature, over this very request's nonce, but for skill 'other'
    err = _refused(nets, lambda name, nonce: _relay(nets, "other", nonce), "for skill 'other'")
    assert "not 'cube_to_tray'" in err.message


def test_a_validly_signed_composite_replayed_as_a_skill_is_refused(nets):
    _refused(nets, lambda name, nonce: _relay(nets, "kit", nonce), "for skill 'kit'")


def test_an_earlier_signed_answer_of_the_same_skill_is_refused(nets):
    earlier = _relay(nets, "cube_to_tray", signing.new_nonce())
    _refused(nets, lambda name, nonce: earlier, "for another request (nonce")
    unbound = _relay(nets, "cube_to_tray", None)  # what `cobt call get` receives
    _refused(nets, lambda name, nonce: unbound, "nonce None")


def test_a_signed_answer_altered_after_signing_is_refused(nets):
    def altered(name, nonce):
        answer = _relay(nets, name, nonce)
        answer["facts"] += "\npre(1,e,near).\n"
        return answer

    _refused(nets, altered, "does not match its signed digest")


def test_a_forged_statement_does_not_verify(nets):
    def forged(name, nonce):
        answer = _relay(nets, "other", nonce)
        sig = answer["signature"]
        sig["statement"] = sig["statement"].replace('"skill":"other"', '"skill":"cube_to_tray"')
        return answer

    _refused(nets, forged, "does not verify with the planner's key")


# --- signing without the network -----------------------------------------------------------------


def test_sign_and_verify_bind_prefix_skill_kind_nonce_and_content(keys):
    answer = {"skill": "a", "kind": p.SKILL, "record": {"x": 0.1, "n": [1, 2]}, "facts": "f."}
    signed = signing.sign(answer, keys["planner"], "cobt", [{"skill": "a", "version": "v"}], "n1")
    ok = signing.verify(signed, keys["public"], "cobt", "a", "n1", GET)
    assert ok.key == keys["planner"].fingerprint and ok.versions == [{"skill": "a", "version": "v"}]
    # the same answer after a trip through the wire's JSON verifies too
    wire = json.loads(p.encode_result("skills/get", signed, None))["result"]
    signing.verify(wire, keys["public"], "cobt", "a", "n1", GET)
    for args, expected in (
        (("lab", "a", "n1"), "for prefix 'cobt', not 'lab'"),
        (("cobt", "b", "n1"), "for skill 'a', not 'b'"),
        (("cobt", "a", "n2"), "nonce 'n1', not this request's 'n2'"),
    ):
        with pytest.raises(SignatureError, match=expected):
            signing.verify(signed, keys["public"], *args, GET)
    for change in ({"kind": p.COMPOSITE}, {"record": {"x": 0.2, "n": [1, 2]}}, {"extra": 1}):
        with pytest.raises(SignatureError, match="for kind|signed digest"):
            signing.verify({**signed, **change}, keys["public"], "cobt", "a", "n1", GET)
    for bad in ({**signed["signature"], "value": "!!"}, {"algorithm": "rsa"}, "x"):
        with pytest.raises(SignatureError, match="malformed|not base64"):
            signing.verify({**signed, "signature": bad}, keys["public"], "cobt", "a", "n1", GET)


def test_a_planner_without_a_key_serves_unsigned_and_with_one_signs_every_get(tmp_path, keys):
    kb = KnowledgeBase(tmp_path / "kb")
    kb.save(pipeline.learn(pick_place(seed=0), "cube_to_tray"))
    plain = planner_service.Planner(None, kb, workers=1)  # type: ignore[arg-type]
    assert "signature" not in plain._get({"name": "cube_to_tray"})
    signer = planner_service.Planner(None, kb, workers=1, signing_key=keys["planner"])  # type: ignore[arg-type]
    signed = signer._get({"name": "cube_to_tray", "nonce": "abc"})
    statement = json.loads(signed["signature"]["statement"])
    assert statement["versions"] == [
        {"skill": "cube_to_tray", "version": kb.version("cube_to_tray")}
    ]
    assert statement["nonce"] == "abc" and statement["prefix"] == "cobt"
    assert p.PLANNER_METHODS["skills/get"].check_args({"name": "x", "nonce": "abc"})["nonce"]


# --- key files and the command line --------------------------------------------------------------


def test_cobt_serve_keys_writes_a_private_signing_key_and_never_overwrites(tmp_path, capsys):
    assert main(["serve", "keys", str(tmp_path / "k")]) == 0
    out = capsys.readouterr().out
    key, pub = tmp_path / "k" / "signing.key", tmp_path / "k" / "planner.pub"
    assert f"--signing-key {key}" in out and f"--planner-key {pub}" in out
    assert stat.S_IMODE(key.stat().st_mode) == 0o600
    assert signing.read_signing_key(key).fingerprint == signing.read_planner_key(pub).fingerprint
    assert main(["serve", "keys", str(tmp_path / "k")]) == 2
    assert "exists" in capsys.readouterr().err
    key.chmod(0o644)
    with pytest.raises(signing.SigningKeyError, match="readable by others"):
        signing.read_signing_key(key)
    with pytest.raises(signing.SigningKeyError, match="not an unencrypted PEM private key"):
        signing.read_signing_key(_private(tmp_path / "bad.key", b"not a key"))
    with pytest.raises(signing.SigningKeyError, match="not a PEM public key"):
        signing.read_planner_key(key)  # the private key where the public one belongs


def _private(path, data: bytes):
    path.write_bytes(data)
    path.chmod(0o600)
    return path


def test_a_robot_given_a_missing_planner_key_refuses_to_start(tmp_path, capsys):
    missing = tmp_path / "nope.pub"
    rc = main(
        ["serve", "robot", "--id", "r9", "--task", "pick_place", "--planner-key", str(missing)]
    )
    err = capsys.readouterr().err
    assert rc == 2 and f"--planner-key {missing}: cannot read" in err
    assert err.count("\n") == 1  # one line


@pytest.mark.skipif(__import__("shutil").which("openssl") is None, reason="needs openssl")
def test_cobt_serve_tls_gives_the_planner_a_signing_key_and_every_folder_its_public_key(
    tmp_path, capsys
):
    from cobt.cli.serve import _key_file

    assert main(["serve", "tls", str(tmp_path / "t"), "--name", "planner", "--name", "arm"]) == 0
    out = capsys.readouterr().out
    assert "signing.key" in out and "planner.pub" in out
    planner, arm = tmp_path / "t" / "planner", tmp_path / "t" / "arm"
    assert stat.S_IMODE((planner / "signing.key").stat().st_mode) == 0o600
    assert not (arm / "signing.key").exists()
    key = signing.read_signing_key(planner / "signing.key")
    assert signing.read_planner_key(arm / "planner.pub").fingerprint == key.fingerprint
    # --tls DIR/NAME is where each finds its key unless told otherwise
    assert _key_file(None, str(arm), "planner.pub") == str(arm / "planner.pub")
    assert _key_file(None, str(planner), "signing.key") == str(planner / "signing.key")
    assert _key_file("given.pub", str(arm), "planner.pub") == "given.pub"
    assert _key_file(None, None, "planner.pub") is None
    assert main(["serve", "tls", str(tmp_path / "u"), "--name", "arm"]) == 0
    assert not (tmp_path / "u" / "arm" / "planner.pub").exists()  # no planner, no keys
