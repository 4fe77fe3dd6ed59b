"""The package as a user installs it: a wheel built from the checkout, installed into a fresh
virtual environment outside the repository, used from a directory with no checkout around.

The fresh environment gets the wheel alone (``--no-deps``); its dependencies are those of the
test's own environment, reached through a ``.pth`` file, so the test needs no network and never
sees the checkout's editable install. Nothing of the repository is on its path.
"""

from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
import time
import zipfile
from pathlib import Path

import pytest

from cobt.services.bench import free_endpoint

REPO = Path(__file__).resolve().parent.parent


def _run(argv, cwd, timeout=300, **kw) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "COBT_KB")}
    done = subprocess.run(
        argv, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout, **kw
    )
    assert done.returncode == 0, f"{' '.join(map(str, argv))} failed:\n{done.stdout}\n{done.stderr}"
    return done


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """``(bin_dir, work_dir, wheel)``: the wheel installed in a fresh venv, a work dir outside
    the checkout."""
    root = tmp_path_factory.mktemp("wheel")
    dist = root / "dist"
    _run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(dist),
            str(REPO),
        ],
        cwd=root,
    )
    (wheel,) = dist.glob("cobt-*.whl")
    venv = root / "venv"
    _run([sys.executable, "-m", "venv", str(venv)], cwd=root)
    py = venv / "bin" / "python"
    site = Path(
        _run(
            [str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], cwd=root
        ).stdout.strip()
    )
    # The test environment's dependencies, not its (editable) cobt: .pth files of that
    # directory are not processed, so the editable finder is never installed.
    (site / "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    _run([str(py), "-m", "pip", "install", "-q", "--no-deps", "--no-index", str(wheel)], cwd=root)
    work = root / "work"
    work.mkdir()
    return venv / "bin", work, wheel


def test_the_wheel_holds_one_package_with_its_asp_programs(installed):
    _, _, wheel = installed
    names = zipfile.ZipFile(wheel).namelist()
    assert {n.split("/")[0] for n in names} == {"cobt", wheel.name.split("-py")[0] + ".dist-info"}
    assert "cobt/logic/conditions.lp" in names and "cobt/services/planner.py" in names
    assert not any(n.startswith("services/") for n in names)


def test_record_learn_show_run_compose_from_the_installed_wheel(installed):
    bin_dir, work, _ = installed
    cobt = str(bin_dir / "cobt")
    where = _run([str(bin_dir / "python"), "-c", "import cobt; print(cobt.__file__)"], cwd=work)
    assert str(bin_dir.parent) in where.stdout and str(REPO) not in where.stdout
    recorded = _run([cobt, "record", "pick_place", "-o", "demo.csv", "--seed", "0"], cwd=work)
    assert recorded.stderr == ""  # piped: no progress line
    assert recorded.stdout.startswith("recorded pick_place") and recorded.stdout.count("\n") == 1
    learned = _run([cobt, "learn", "demo.csv", "--name", "cube_to_tray"], cwd=work).stdout
    assert "5 actions" in learned and "3 transport" in learned
    shown = _run([cobt, "show", "cube_to_tray", "--xml", "tree.xml"], cwd=work).stdout
    assert "Action 5 retreat" in shown and (work / "tree.xml").is_file()
    ran = _run([cobt, "run", "cube_to_tray", "--task", "pick_place", "--seed", "100"], cwd=work)
    assert "1/1 succeeded" in ran.stdout
    _run([cobt, "scene", "capture", "pick_place", "-o", "scene.json"], cwd=work)
    composed = _run([cobt, "compose", "scene.json", "--name", "cube_in_tray"], cwd=work).stdout
    assert "cube_to_tray" in composed
    query = _run([cobt, "query", "eff(S,A,g,close)"], cwd=work).stdout
    assert "cube_to_tray  2" in query


def test_serve_and_call_from_the_installed_wheel(installed):
    bin_dir, work, _ = installed
    cobt = str(bin_dir / "cobt")
    (work / "kb").mkdir(exist_ok=True)
    ep = free_endpoint()
    log = open(work / "planner.log", "w")
    planner = subprocess.Popen(
        [cobt, "serve", "planner", "--kb", "kb", "--listen", ep],
        cwd=work,
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    try:
        deadline = time.monotonic() + 60
        while True:
            done = subprocess.run(
                [cobt, "call", "--connect", ep, "ping"],
                cwd=work,
                capture_output=True,
                text=True,
                timeout=60,
            )
            if done.returncode == 0 or time.monotonic() > deadline or planner.poll() is not None:
                break
            time.sleep(0.5)
        assert done.returncode == 0, (done.stdout, done.stderr, (work / "planner.log").read_text())
        skills = _run([cobt, "call", "--connect", ep, "skills"], cwd=work)
        assert skills.returncode == 0
    finally:
        planner.kill()
        planner.wait(10)
        log.close()
