"""The live view (``cobt serve web``) in a real headless browser, against a live planner and a
simulated robot on loopback.

A planner, a robot (``--speed 4``: a run lasts a few seconds) and the web process run as separate
``cobt serve`` processes on free ports with multicast scouting off, as in ``test_services.py``.
A synthetic pick-and-place (``tests/synthetic.py``: made in milliseconds, where recording one in
simulation took ~10 s) is learned through the planner; its skill succeeds on the simulated robot
as a recorded one does. Then Debian's chromium, driven by selenium, opens the skills page, the
skill page (table, explanations, both figures), the robot's run page, starts an execution and
watches node statuses change and the outcome arrive. Screenshots go to the test's temporary directory.

Chromium and its driver come from Debian (``.ci/run`` installs them when missing). In CI
(``CI`` set) a missing browser fails the test; elsewhere it is skipped, saying how to install it.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import socket
import time
import urllib.error
import urllib.request

import pytest
from synthetic import pick_place

from cobt.services.bench import ServiceProcess, free_endpoint, wait_listening, wait_ready
from cobt.services.client import Client
from cobt.web.pages import esc
from cobt.web.server import WebError, parse_http

ROBOT_SPEED = "4"
WAIT_S = 30.0
CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-dev-shm-usage",
    "--window-size=1400,1800",
)
SCENE = {  # the goal scene of one pick-and-place: the cube in the tray
    "format": "cobt-scene",
    "version": 1,
    "objects": {
        "cube": {"position": [0.5, 0.1, 0.02], "quaternion": [1, 0, 0, 0]},
        "tray": {"position": [0.5, 0.1, 0.005], "quaternion": [1, 0, 0, 0]},
    },
}
HOSTILE_SOURCE = '<script>alert("x")</script> & "quoted"'


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    """Planner, robot r1 and the web view; the skill cube_to_tray learned from a synthetic
    demonstration."""
    tmp = tmp_path_factory.mktemp("web")
    ep = free_endpoint()
    port = _free_port()
    procs = [
        ServiceProcess("planner", ("planner", "--kb", str(tmp / "kb"), "--listen", ep), tmp),
        ServiceProcess(
            "r1",
            ("robot", "--id", "r1", "--task", "pick_place", "--mode", "peer", "--connect", ep)
            + ("--speed", ROBOT_SPEED),
            tmp,
        ),
        ServiceProcess(
            "web",
            ("web", "--mode", "peer", "--connect", ep, "--http", f"127.0.0.1:{port}"),
            tmp,
        ),
    ]
    client = Client(connect=[ep], mode="peer")
    try:
        t0 = time.monotonic()
        demo = tmp / "pick_place.csv"
        pick_place(seed=0, tempo=1.5).write_csv(demo)  # runs ~9 s simulated, as a recorded one
        wait_ready(client, robots=("r1",), procs=procs)
        print(f"services up after {time.monotonic() - t0:.1f} s")
        learned = client.learn_file(demo, "cube_to_tray")
        assert len(learned["actions"]) == 5
        client.compose(SCENE, "kit")
        client.learn_file(demo, "hostile_source", source=HOSTILE_SOURCE)
        # The planner keeps no demonstration: from here on the segmentation figures are drawn
        # from the traces stored with the skills, as for a file on another machine.
        demo.unlink()
        wait_listening(f"tcp/127.0.0.1:{port}", procs)
        yield type("Live", (), {"url": f"http://127.0.0.1:{port}", "tmp": tmp, "procs": procs})
    finally:
        client.close()
        for s in procs:
            s.kill()


def _chromium() -> tuple[str, str]:
    """The paths of Debian's chromium and chromedriver; fails in CI, skips elsewhere."""
    binary = shutil.which("chromium") or shutil.which("chromium-browser")
    driver = shutil.which("chromedriver")
    if binary and driver:
        return binary, driver
    why = (
        "Debian's chromium and chromium-driver are not installed "
        "(apt-get install chromium chromium-driver; .ci/run installs them)"
    )
    if os.environ.get("CI"):
        pytest.fail(why + ": the browser test must run in CI")
    pytest.skip(why)


@pytest.fixture(scope="module")
def browser(live):
    binary, driver_path = _chromium()
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = binary
    for flag in CHROMIUM_FLAGS:
        options.add_argument(flag)
    options.add_argument(f"--user-data-dir={live.tmp / 'chromium-profile'}")
    service = Service(executable_path=driver_path, log_output=str(live.tmp / "chromedriver.log"))
    driver = webdriver.Chrome(options=options, service=service)
    driver.set_page_load_timeout(WAIT_S)
    yield driver
    driver.quit()


def _wait(driver, what: str, condition, timeout: float = WAIT_S):
    """Poll ``condition(driver)`` until it is truthy; fail naming ``what`` with the page's text."""
    deadline = time.monotonic() + timeout
    while True:
        value = condition(driver)
        if value:
            return value
        if time.monotonic() > deadline:
            body = driver.find_element("tag name", "body").text[:2000]
            pytest.fail(f"{what} not within {timeout:g} s; the page shows:\n{body}")
        time.sleep(0.05)


def _get(url: str, data: bytes | None = None, headers: dict | None = None):
    request = urllib.request.Request(url, data, headers or {})
    try:
        with urllib.request.urlopen(request, timeout=WAIT_S) as r:
            return r.status, r.headers, r.read()
    except urllib.error.HTTPError as exc:
        return exc.code, exc.headers, exc.read()


def test_an_operator_watches_a_run_live_in_a_real_browser(live, browser):
    shots = live.tmp / "screenshots"
    shots.mkdir()
    d = browser

    # the skills page: the learned skill and the robot that is up
    d.get(live.url + "/")
    links = [a.text for a in d.find_elements("css selector", "a.skill")]
    assert "cube_to_tray" in links
    robots = d.find_element("css selector", "table.robots").text
    assert "r1" in robots and "pick_place" in robots
    d.save_screenshot(str(shots / "1-skills.png"))

    # the skill page: five actions in the table, why each condition is there, both figures
    d.find_element("link text", "cube_to_tray").click()
    _wait(d, "the skill page", lambda d: "skill cube_to_tray" in d.title)
    rows = d.find_elements("css selector", "table.conditions tbody tr")
    assert [r.text.split(" ")[1] for r in rows] == [
        "reach",
        "grasp",
        "transport",
        "release",
        "retreat",
    ]
    assert len(d.find_elements("css selector", "section.explained")) == 5
    assert "changed during action" in d.find_element("id", "why-2").text
    for figure in ("segmentation", "tree"):
        _wait(
            d,
            f"the {figure} figure",
            lambda d, f=figure: d.execute_script(
                "const i = document.querySelector('img[data-figure=\"' + arguments[0] + '\"]');"
                "return i && i.complete && i.naturalWidth > 300;",
                f,
            ),
        )
    d.save_screenshot(str(shots / "2-skill.png"))

    # the run page, reached from the skill page: start, watch statuses change, see the outcome
    d.find_element("css selector", "a.run").click()
    _wait(d, "the event stream", lambda d: live_attr(d, "connected") == "yes")
    assert d.find_element("id", "skill").get_attribute("value") == "cube_to_tray"
    d.find_element("id", "start").click()
    current = _wait(
        d,
        "a highlighted current action",
        lambda d: d.execute_script(
            "const c = document.querySelector('#tree li.current > .node');"
            "return c && c.textContent;"
        ),
    )
    assert current.startswith("Action "), current
    # three tree messages that each changed a status: live updates, not one snapshot
    _wait(d, "3 updates of node statuses", lambda d: int(live_attr(d, "updates") or 0) >= 3)
    d.save_screenshot(str(shots / "3-running.png"))
    outcome = _wait(
        d,
        "the outcome",
        lambda d: d.execute_script("return document.getElementById('outcome').dataset.outcome"),
    )
    d.save_screenshot(str(shots / "4-outcome.png"))
    assert outcome == "success", d.find_element("id", "outcome").text
    log = d.find_element("id", "changes").text
    assert "Action 5 retreat: INVALID → RUNNING" in log
    assert "5 retreat: RUNNING → SUCCESS" in log  # the root: the task done
    assert int(live_attr(d, "changes")) >= 3
    # the highlight followed the running action through the whole skill
    assert live_attr(d, "actions").split("|") == [
        "Action 1 reach",
        "Action 2 grasp",
        "Action 3 transport",
        "Action 4 release",
        "Action 5 retreat",
    ]
    for name in ("1-skills", "2-skill", "3-running", "4-outcome"):
        assert (shots / f"{name}.png").stat().st_size > 10_000

    # a second run, stopped from the page while it runs
    d.find_element("id", "start").click()
    _wait(d, "the second run", lambda d: d.find_element("id", "run").text == "2")
    _wait(d, "the second run's first action", lambda d: live_attr(d, "actions"))
    d.find_element("id", "stop").click()
    stopped = _wait(
        d,
        "the stopped outcome",
        lambda d: (
            d.execute_script("return document.getElementById('outcome').dataset.outcome")
            == "stopped"
        ),
    )
    assert stopped and "stopped while running" in d.find_element("id", "outcome").text
    d.save_screenshot(str(shots / "5-stopped.png"))
    print(f"screenshots in {shots}")


def live_attr(driver, name: str):
    return driver.execute_script(
        "return document.getElementById('live').dataset[arguments[0]]", name
    )


def test_the_xml_downloads_as_a_behaviortree_cpp_file(live):
    status, headers, body = _get(live.url + "/skills/cube_to_tray.xml")
    assert status == 200
    assert headers["Content-Disposition"] == 'attachment; filename="cube_to_tray.xml"'
    text = body.decode()
    assert 'BTCPP_format="4"' in text and 'main_tree_to_execute="cube_to_tray"' in text
    assert text.count("<Action") + text.count("ID=") >= 5


def test_a_composite_has_its_components_tree_and_xml_but_no_segmentation(live):
    status, _, body = _get(live.url + "/skills/kit")
    assert status == 200 and "composite kit" in body.decode()
    assert 'href="/skills/cube_to_tray"' in body.decode()
    status, headers, body = _get(live.url + "/skills/kit/figure/tree.svg")
    assert status == 200 and headers["Content-Type"] == "image/svg+xml"
    assert body.count(b'id="node-action-') >= 5
    status, _, body = _get(live.url + "/skills/kit/figure/segmentation.svg")
    assert status == 503 and b"not_available" in body and b"composite" in body
    status, _, body = _get(live.url + "/skills/kit.xml")
    assert status == 200 and b'main_tree_to_execute="kit"' in body


def test_text_from_peers_is_escaped_in_the_pages(live):
    status, _, body = _get(live.url + "/")
    page = body.decode()
    assert status == 200
    assert "<script>alert" not in page
    assert esc(HOSTILE_SOURCE) in page


def test_figures_are_files_drawn_by_the_planner(live):
    status, headers, body = _get(live.url + "/skills/cube_to_tray/figure/tree.png")
    assert status == 200 and headers["Content-Type"] == "image/png"
    assert body[:8] == b"\x89PNG\r\n\x1a\n"
    # the demonstration file is gone (and hostile_source never named one): drawn from the trace
    for name in ("cube_to_tray", "hostile_source"):
        status, headers, body = _get(live.url + f"/skills/{name}/figure/segmentation.svg")
        assert status == 200 and headers["Content-Type"] == "image/svg+xml"
        assert len(re.findall(rb'id="boundary-\d+"', body)) == 6
    status, _, body = _get(live.url + "/skills/nope/figure/tree.svg")
    assert status == 404 and b"not_found" in body


def test_a_start_request_from_another_site_or_not_json_is_refused(live):
    url = live.url + "/robots/r1/execute"
    body = json.dumps({"skill": "cube_to_tray"}).encode()
    foreign = {"Content-Type": "application/json", "Origin": "http://elsewhere.example"}
    assert _get(url, body, foreign)[0] == 403
    assert _get(url, b"skill=cube_to_tray", {"Content-Type": "text/plain"})[0] == 415
    status, _, answer = _get(
        url, json.dumps({"skill": "nope"}).encode(), {"Content-Type": "application/json"}
    )
    assert status == 404 and json.loads(answer)["error"]["code"] == "not_found"


def test_the_view_is_served_beyond_loopback_only_when_asked():
    assert parse_http("127.0.0.1:8080") == ("127.0.0.1", 8080)
    assert parse_http("localhost:0")[1] == 0
    with pytest.raises(WebError, match="not a loopback address"):
        parse_http("0.0.0.0:8080")
    assert parse_http("0.0.0.0:8080", insecure=True) == ("0.0.0.0", 8080)
    with pytest.raises(WebError, match="HOST:PORT"):
        parse_http("8080")
