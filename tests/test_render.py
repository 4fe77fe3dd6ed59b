"""Offscreen rendering of a trial (cobt.render), in a fresh process so that MUJOCO_GL is read
before mujoco loads. Skipped, naming why, on a machine without an offscreen GL back end."""

import dataclasses
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cobt.errors import SimulationError

SCRIPT = """
import sys
from cobt.sim.render import TrialRecorder
from cobt.errors import SimulationError
from cobt.sim.robot import SimRobot
robot = SimRobot("pick_place")
try:
    recorders = [TrialRecorder(robot, p, width=160, height=120) for p in sys.argv[1:]]
except SimulationError as exc:
    print(exc)
    sys.exit(3)
for _ in range(20):
    robot.step(10)
    for r in recorders:
        r()
for r in recorders:
    r.save()
"""


def test_a_trial_is_drawn_as_a_key_frame_sheet_and_a_video(tmp_path):
    png, mp4 = tmp_path / "sheet.png", tmp_path / "trial.mp4"
    done = subprocess.run(
        [sys.executable, "-c", SCRIPT, str(png), str(mp4)],
        capture_output=True,
        text=True,
        cwd=Path(__file__).parent.parent,
        timeout=300,
    )
    if done.returncode == 3:
        pytest.skip(f"no offscreen GL here: {done.stdout.strip()}")
    assert done.returncode == 0, done.stderr
    import imageio.v2 as iio

    sheet = iio.imread(png)
    assert sheet.shape[:2] == (2 * 120, 4 * 160)
    assert np.ptp(sheet) > 50  # a picture, not a blank frame
    assert mp4.stat().st_size > 1000


def test_render_wants_a_png_or_mp4_file():
    from cobt.sim.render import TrialRecorder

    with pytest.raises(SimulationError, match=r"\.mp4.*\.png"):
        TrialRecorder(None, "trial.gif")


def test_eval_draws_the_key_frames_of_a_failed_trial(tmp_path, monkeypatch):
    # The trial is judged failed whatever happens (a stand-in for a real failure); the sheet is
    # drawn by re-running it with rendering on.
    from cobt.sim import evaluation

    real = evaluation.run_trial

    def judged_failed(*args, **kwargs):
        r = real(*args, **kwargs)
        if kwargs.get("render"):
            return r
        return dataclasses.replace(r, success=False, reason="judged failed by the test")

    monkeypatch.setattr(evaluation, "run_trial", judged_failed)
    lines: list[str] = []
    result = evaluation.evaluate_task("pick_place", 1, 0, 0, tmp_path, progress=lines.append)
    assert result.normal_success == 0 and len(result.failures) == 1
    if not result.failure_sheet:
        pytest.skip(next(line for line in lines if "could not draw" in line))
    sheet = Path(result.failure_sheet)
    assert sheet.name == "failed_trial_0.png" and sheet.stat().st_size > 10_000
    assert any(f"-> {sheet}" in line for line in lines)


FAULT_SCRIPT = """
import sys
from synthetic import pick_place
from cobt import pipeline
from cobt.sim import trial
skill = pipeline.learn(pick_place(seed=0), "cube_to_tray")
real = trial.physics_fault
trial.physics_fault = lambda robot: "a test fault" if robot.time > 0.5 else real(robot)
try:
    r = trial.run_trial(skill, "pick_place", 1, render=sys.argv[1])
except Exception as exc:
    if "GL" in str(exc) or "render" in str(exc):
        print(exc)
        sys.exit(3)
    raise
print(r.failure)
"""


def test_a_trial_stopped_by_a_physics_fault_still_draws_its_sheet(tmp_path):
    # Both failed trials of the evaluation at seed 78075 were physics faults, and their sheets
    # were announced but never written: the fault's early return skipped saving them.
    png = tmp_path / "sheet.png"
    done = subprocess.run(
        [sys.executable, "-c", FAULT_SCRIPT, str(png)],
        capture_output=True,
        text=True,
        cwd=Path(__file__).parent,
        timeout=300,
    )
    if done.returncode == 3:
        pytest.skip(f"no offscreen GL here: {done.stdout.strip()}")
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().endswith("physics fault")
    assert png.stat().st_size > 10_000
