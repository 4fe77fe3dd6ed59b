"""Services over zenoh's TLS transport with mutual authentication, on loopback.

A planner listens on ``tls/127.0.0.1:<port>`` with its certificate from ``cobt serve tls``, the
set-up's CA and (in the second fixture) an access file. Callers are real zenoh sessions: with a
certificate of the set-up, with the CA only, with a certificate of another CA, or over plain tcp.
"""

from __future__ import annotations

import json
import shutil
import stat
import time

import pytest
import zenoh
from synthetic import pick_place

from cobt.cli import main
from cobt.knowledge_base import KnowledgeBase
from cobt.services import planner as planner_service
from cobt.services import protocol as p
from cobt.services.access import read_access, read_credentials, write_credentials
from cobt.services.bench import free_endpoint
from cobt.services.client import Client, call
from cobt.services.config import Network, open_session
from cobt.services.tls import TlsError, read_tls, write_tls

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="needs openssl")

USERS = {"planner": ("planner",), "operator": ("read", "teach", "operate"), "reader": ("read",)}


def _tls_endpoint() -> str:
    return "tls/" + free_endpoint().split("/", 1)[1]


@pytest.fixture(scope="module")
def certificates(tmp_path_factory):
    """The set-up's certificates, and those of a stranger's set-up (another CA)."""
    tmp = tmp_path_factory.mktemp("tls")
    write_tls(tmp / "tls", ("planner", "operator", "reader"))
    write_tls(tmp / "other", ("eve",))
    return tmp


def _planner(tmp, name: str, access=None):
    ep = _tls_endpoint()
    kb = KnowledgeBase(tmp / f"kb-{name}")
    network = Network(listen=(ep,), access=access, tls=read_tls(tmp / "tls" / "planner"))
    session = open_session(network, "planner")
    planner = planner_service.Planner(session, kb, workers=1)
    planner.start()
    return ep, kb, session, planner


@pytest.fixture(scope="module")
def tls_planner(certificates):
    ep, kb, session, planner = _planner(certificates, "open")
    yield ep
    planner.close()
    session.close()


@pytest.fixture(scope="module")
def secured(certificates):
    """A planner behind TLS and user/password access control."""
    write_credentials(certificates / "auth", USERS)
    ep, kb, session, planner = _planner(
        certificates, "auth", read_access(certificates / "auth" / "access.json")
    )
    yield ep, kb
    planner.close()
    session.close()


def _raw_client(ep: str, tls: dict | None) -> zenoh.Session:
    """A zenoh client session with exactly this ``transport/link/tls`` section."""
    cfg = zenoh.Config()
    for key, value in {
        "mode": "client",
        "connect/endpoints": [ep],
        "scouting/multicast/enabled": False,
        "connect/timeout_ms": 1500,
        "connect/exit_on_failure": True,
    }.items():
        cfg.insert_json5(key, json.dumps(value))
    if tls is not None:
        cfg.insert_json5("transport/link/tls", json.dumps(tls))
    return zenoh.open(cfg)


def test_cobt_serve_tls_writes_a_ca_and_a_private_folder_per_process(tmp_path, capsys):
    assert main(["serve", "tls", str(tmp_path / "t"), "--name", "arm", "--host", "10.1.2.3"]) == 0
    assert "--tls " + str(tmp_path / "t" / "arm") in capsys.readouterr().out
    for key in (tmp_path / "t" / "ca.key", tmp_path / "t" / "arm" / "key.pem"):
        assert stat.S_IMODE(key.stat().st_mode) == 0o600
    tls = read_tls(tmp_path / "t" / "arm")
    assert tls.ca.read_bytes() == (tmp_path / "t" / "ca.pem").read_bytes()
    assert main(["serve", "tls", str(tmp_path / "t")]) == 2  # never overwrites
    assert "exists" in capsys.readouterr().err


def test_a_tls_planner_answers_a_client_with_a_certificate_of_the_setup(certificates, tls_planner):
    client = Client(connect=[tls_planner], tls=read_tls(certificates / "tls" / "operator"))
    try:
        assert client.round_trip(20)["n"] == 20
        client.learn("cube_to_tray", csv=pick_place(seed=0).to_csv_text())
        assert [s["skill"] for s in client.skills()] == ["cube_to_tray"]
    finally:
        client.close()


@pytest.mark.parametrize("who", ["plain tcp", "the CA only", "another CA's certificate"])
def test_a_client_without_a_certificate_of_the_setup_gets_no_session(
    certificates, tls_planner, who
):
    other = read_tls(certificates / "other" / "eve")
    ca = str(certificates / "tls" / "ca.pem")
    attempt = {
        "plain tcp": ("tcp/" + tls_planner.split("/", 1)[1], None),
        "the CA only": (tls_planner, {"root_ca_certificate": ca, "enable_mtls": True}),
        "another CA's certificate": (
            tls_planner,
            {**other.zenoh_config(), "root_ca_certificate": ca},
        ),
    }[who]
    t0 = time.monotonic()
    with pytest.raises(zenoh.ZError):
        _raw_client(*attempt).close()
    assert time.monotonic() - t0 < 10


def test_a_peer_with_another_cas_certificate_gets_no_reply(certificates, tls_planner):
    # a peer-mode session opens even when its link is refused; its queries go unanswered
    eve = read_tls(certificates / "other" / "eve")
    with open_session(Network(mode="peer", connect=(tls_planner,), tls=eve), "caller") as s:
        with pytest.raises(p.Unreachable):
            call(s, p.planner_key("cobt", "skills/delete"), {"name": "cube_to_tray"}, timeout=1.0)


def test_with_tls_a_plain_tcp_endpoint_is_refused(certificates):
    tls = read_tls(certificates / "tls" / "reader")
    with pytest.raises(TlsError, match="every endpoint is tls/"):
        Network(connect=("tcp/10.0.0.2:7447",), tls=tls).check_secure("caller")
    assert Network(tls=tls).endpoints("planner") == (["tls/127.0.0.1:7448"], [])


def test_missing_tls_files_are_one_clear_error(tmp_path):
    with pytest.raises(TlsError, match="cannot read ca.pem"):
        read_tls(tmp_path)


def test_with_tls_and_credentials_unauthenticated_writes_are_refused(certificates, secured):
    ep, kb = secured
    auth, tls = certificates / "auth", certificates / "tls"
    operator = Client(
        connect=[ep],
        credentials=read_credentials(auth / "operator.cred"),
        tls=read_tls(tls / "operator"),
    )
    try:
        operator.learn("cube_to_tray", csv=pick_place(seed=0).to_csv_text())
    finally:
        operator.close()
    # a certificate of the set-up is not enough: without credentials there is no session ...
    with pytest.raises(p.Unreachable):
        Client(connect=[ep], tls=read_tls(tls / "reader"))
    # ... and with a reader's, every write is refused
    reader = Client(
        connect=[ep],
        credentials=read_credentials(auth / "reader.cred"),
        tls=read_tls(tls / "reader"),
    )
    try:
        for method, args in (
            ("learn", {"name": "evil", "csv": "t\n0\n"}),
            ("skills/delete", {"name": "cube_to_tray"}),
        ):
            with pytest.raises(p.NotAuthorized):
                reader.planner(method, args)
        assert [s["skill"] for s in reader.skills()] == ["cube_to_tray"]
    finally:
        reader.close()
    assert kb.names() == ["cube_to_tray"]
