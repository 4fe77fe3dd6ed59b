import numpy as np
import pytest
from synthetic import pick_place

from cobt.geometry import Pose
from cobt.primitives import PrimitiveRunner, held_object, learn_primitive, relative_object

DOWN = [0.0, 1.0, 0.0, 0.0]


@pytest.fixture(scope="module")
def demo():
    return pick_place(seed=5, realistic=False, cube=(0.45, -0.2), tray=(0.5, 0.2))


def _segments(demo):
    moving = np.linalg.norm(np.gradient(demo.ee_positions, axis=0), axis=1) > 1e-6
    edges = np.flatnonzero(np.diff(moving.astype(int)))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def _run(prim, start, goal):
    runner = PrimitiveRunner(prim, start, goal)
    path = [runner.step().position for _ in range(int(prim.duration / 0.01) + 1)]
    return np.array(path)


def test_relative_objects_of_reach_and_transport(demo):
    (r0, r1), (t0, t1), _ = _segments(demo)
    assert relative_object(demo, r0, r1) == "cube"
    assert relative_object(demo, t0, t1) == "tray"


def test_a_release_is_relative_to_where_the_cube_goes_not_to_the_cube_in_the_hand(demo):
    (r0, _), (_, t1), (x0, _) = _segments(demo)
    closed = demo.gripper > 0.25
    assert held_object(demo, t1, closed) == "cube"
    assert held_object(demo, r0, closed) is None  # open: nothing is held
    assert relative_object(demo, t1, x0) == "cube"  # the nearest object, but it moves with the hand
    assert relative_object(demo, t1, x0, held="cube") == "tray"
    assert learn_primitive(demo, 4, t1, x0, closed).relative_object == "tray"


@pytest.mark.parametrize("goal", [[0.7, 0.1, 0.03], [0.35, -0.15, 0.03], [0.6, 0.35, 0.05]])
def test_transport_dmp_reaches_new_goals_and_keeps_the_lift(demo, goal):
    _, (t0, t1), _ = _segments(demo)
    closed = demo.gripper > 0.25
    prim = learn_primitive(demo, 3, t0, t1, closed)
    start = Pose.of([0.4, -0.3, 0.03], DOWN)
    path = _run(prim, start, Pose.of(goal, DOWN))
    assert np.linalg.norm(path[-1] - goal) < 0.01
    assert path[:, 2].max() > max(goal[2], 0.03) + 0.1  # the demonstrated lift survives


def test_reverse_motion_mirrors_nothing_and_still_lifts(demo):
    _, (t0, t1), _ = _segments(demo)
    prim = learn_primitive(demo, 3, t0, t1, demo.gripper > 0.25)
    a, b = demo.ee_positions[t0], demo.ee_positions[t1]
    path = _run(prim, Pose.of(b, DOWN), Pose.of(a, DOWN))
    assert np.linalg.norm(path[-1] - a) < 0.01
    forward = demo.ee_positions[t0:t1]
    assert abs(path[:, 2].max() - forward[:, 2].max()) < 0.03


def test_goal_moving_during_the_run_is_followed(demo):
    (r0, r1), _, _ = _segments(demo)
    prim = learn_primitive(demo, 1, r0, r1, demo.gripper > 0.25)
    runner = PrimitiveRunner(
        prim, Pose.of([0.35, 0.0, 0.3], DOWN), Pose.of([0.45, -0.2, 0.02], DOWN)
    )
    for k in range(int(prim.duration / 0.01) + 1):
        if k == 50:
            runner.set_goal(Pose.of([0.55, -0.1, 0.02], DOWN))
        p = runner.step().position
    assert np.linalg.norm(p - [0.55, -0.1, 0.02]) < 0.01


def test_gripper_command_switches_when_the_demonstration_did(demo):
    segs = _segments(demo)
    pause = (segs[0][1], segs[1][0])
    prim = learn_primitive(demo, 2, *pause, demo.gripper > 0.25)
    assert (prim.gripper_before, prim.gripper_after) == (0.0, 1.0)
    assert 0.2 < prim.switch_fraction < 0.8
