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
    path = [runner.step().position for _ in range(int(round(runner.duration / 0.01)) + 1)]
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


def _tilted(demo, t0, t1, angle=1.05):
    """``demo`` with the hand tipped ``angle`` rad (60°) about the base x axis and back over t0..t1."""
    from dataclasses import replace

    from cobt.geometry import quat_multiply

    tau = np.clip((np.arange(demo.n_samples) - t0) / (t1 - t0), 0.0, 1.0)
    half = angle * np.sin(np.pi * tau) / 2
    tip = np.column_stack([np.cos(half), np.sin(half), 0 * half, 0 * half])
    return replace(demo, ee_quaternions=quat_multiply(tip, demo.ee_quaternions))


def test_a_demonstrated_tilt_turns_with_the_direction_of_the_motion(demo):
    """Orientation runs in the task frame: the same motion laid along a direction turned 90°
    about the vertical tips the hand about the turned axis (a pour faces the same way relative to
    where the motion goes), and without the turn it would tip about the demonstrated axis."""
    from cobt.geometry import quat_from_yaw, quat_multiply

    _, (t0, t1), _ = _segments(demo)
    tilted = _tilted(demo, t0, t1)
    prim = learn_primitive(tilted, 3, t0, t1, tilted.gripper > 0.25)
    assert prim.orientation_frame == "task"
    a, b = tilted.ee_positions[t0], tilted.ee_positions[t1]
    start, goal = Pose.of(a, tilted.ee_quaternions[t0]), Pose.of(b, tilted.ee_quaternions[t1])
    turn = quat_from_yaw(np.pi / 2)
    rot = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    turned_start = Pose.of(a, quat_multiply(turn, start.quaternion))
    turned_goal = Pose.of(a + rot @ (b - a), quat_multiply(turn, goal.quaternion))
    one, two = PrimitiveRunner(prim, start, goal), PrimitiveRunner(prim, turned_start, turned_goal)
    worst = 0.0
    for _ in range(int(prim.duration / 0.01)):
        p, q = one.step(), two.step()
        expected = quat_multiply(turn, p.quaternion)
        worst = max(worst, 2 * np.degrees(np.arccos(min(1.0, abs(float(expected @ q.quaternion))))))
        np.testing.assert_allclose(q.position - a, rot @ (p.position - a), atol=1e-6)
    assert worst < 1e-3
    # Mid-way the hand is tipped about the turned axis (base y), not the demonstrated one (x).
    mid = PrimitiveRunner(prim, turned_start, turned_goal)
    for _ in range(int(prim.duration / 0.02)):
        q = mid.step().quaternion
    tool_z = np.array(
        [
            2 * (q[1] * q[3] + q[0] * q[2]),
            2 * (q[2] * q[3] - q[0] * q[1]),
            1 - 2 * (q[1] ** 2 + q[2] ** 2),
        ]
    )
    assert abs(tool_z[0]) > 0.5 and abs(tool_z[1]) < 0.2  # tipped towards ±x: about the y axis


def test_a_long_action_gets_the_weights_its_duration_needs(demo):
    from cobt.primitives import N_WEIGHTS, WEIGHT_PERIOD

    _, (t0, t1), _ = _segments(demo)
    short = learn_primitive(demo, 3, t0, t1, demo.gripper > 0.25)
    assert short.n_weights == max(N_WEIGHTS, int(np.ceil(short.duration / WEIGHT_PERIOD)))
    slow = _stretched(demo, 6.0)
    long = learn_primitive(slow, 3, t0, t1, slow.gripper > 0.25)
    assert long.n_weights == int(np.ceil(long.duration / WEIGHT_PERIOD)) > N_WEIGHTS


def _stretched(demo, factor):
    from dataclasses import replace

    return replace(demo, t=demo.t * factor)


def test_an_unheld_relative_object_that_moves_is_warned_about(demo):
    from dataclasses import replace

    from cobt.primitives import moved_unheld

    _, (t0, t1), _ = _segments(demo)
    closed = demo.gripper > 0.25
    prim = learn_primitive(demo, 3, t0, t1, closed)
    assert prim.relative_object == "tray"
    assert moved_unheld(demo, prim, t0, t1, closed) is None
    tray = demo.object("tray")
    bumped = tray.positions.copy()
    bumped[(t0 + t1) // 2 :] += [0.0, 0.03, 0.0]
    objects = tuple(replace(o, positions=bumped) if o.name == "tray" else o for o in demo.objects)
    warning = moved_unheld(replace(demo, objects=objects), prim, t0, t1, closed)
    assert warning is not None and "tray moved 3.0 cm during action 3" in warning


def _along(path, start, goal):
    """Each point's distance along the horizontal start→goal direction, metres."""
    u = (goal - start)[:2] / np.linalg.norm((goal - start)[:2])
    return (path[:, :2] - start[:2]) @ u


@pytest.mark.parametrize("factor", [0.5, 1.5])
def test_a_carry_shorter_or_longer_than_demonstrated_keeps_its_shape_along_the_way(demo, factor):
    # Seeds 31337 (trial 31337500) and 2026 (trial 2026012): unscaled, the spring's step response
    # to a nearer goal drove a carry backwards first (out of the arm's reach), and to a farther one
    # forwards before it had lifted (a finger through the piece in its way).
    _, (t0, t1), _ = _segments(demo)
    prim = learn_primitive(demo, 3, t0, t1, demo.gripper > 0.25)
    a, b = demo.ee_positions[t0], demo.ee_positions[t1]
    assert prim.travel == pytest.approx(np.linalg.norm((b - a)[:2]), abs=1e-6)
    goal = a + factor * (b - a) * [1, 1, 0]
    goal[2] = b[2]
    path = _run(prim, Pose.of(a, DOWN), Pose.of(goal, DOWN))
    along, travel = _along(path, a, goal), float(np.linalg.norm((goal - a)[:2]))
    assert np.linalg.norm(path[-1] - goal) < 0.01
    assert along.min() > -0.005  # never away from the goal
    assert along.max() < travel + 0.005  # nor beyond it
    # The lift keeps pace with the progress: at each fraction of the way as high as demonstrated.
    shown = _run(prim, Pose.of(a, DOWN), Pose.of(b, DOWN))
    shown_along = _along(shown, a, b)
    for fraction in (0.1, 0.25, 0.5):
        here = np.argmax(along >= fraction * travel)
        there = np.argmax(shown_along >= fraction * np.linalg.norm((b - a)[:2]))
        assert path[here, 2] == pytest.approx(shown[there, 2], abs=0.01)


def test_a_motion_that_turns_back_keeps_its_demonstrated_size(demo):
    from dataclasses import replace

    _, (t0, t1), _ = _segments(demo)
    a, b = demo.ee_positions[t0], demo.ee_positions[t1]
    # The same carry, ending where it started plus 5 cm: it turns back along its travel.
    back = demo.ee_positions.copy()
    k = np.arange(t0, t1 + 1)
    back[k, :2] = a[:2] + (back[k, :2] - a[:2]) * (1 - 2 * (k - t0) / (t1 - t0))[:, None]
    back[k, :2] += np.outer((k - t0) / (t1 - t0), [0.0, 0.05])
    turned = replace(demo, ee_positions=back)
    prim = learn_primitive(turned, 3, t0, t1, turned.gripper > 0.25)
    assert prim.travel == 0.0
    runner = PrimitiveRunner(prim, Pose.of(a, DOWN), Pose.of(b, DOWN))
    assert runner.scale == 1.0


def test_a_skill_stored_before_travel_was_kept_runs_unscaled(demo):
    from dataclasses import replace

    _, (t0, t1), _ = _segments(demo)
    prim = replace(learn_primitive(demo, 3, t0, t1, demo.gripper > 0.25), travel=0.0)
    a, b = demo.ee_positions[t0], demo.ee_positions[t1]
    assert PrimitiveRunner(prim, Pose.of(a, DOWN), Pose.of(a + 0.5 * (b - a), DOWN)).scale == 1.0


@pytest.mark.parametrize("factor", [0.6, 1.0, 1.6])
def test_a_carry_longer_than_demonstrated_takes_longer_at_the_demonstrated_speed(demo, factor):
    # Kitting at seed 41110: carried 1.5 times as far in the demonstrated time, the cylinder slid
    # 1.5–2 cm along the finger pads and was set down more than 2 cm from its place.
    _, (t0, t1), _ = _segments(demo)
    prim = learn_primitive(demo, 3, t0, t1, demo.gripper > 0.25)
    a, b = demo.ee_positions[t0], demo.ee_positions[t1]
    goal = a + factor * (b - a) * [1, 1, 0]
    goal[2] = b[2]
    runner = PrimitiveRunner(prim, Pose.of(a, DOWN), Pose.of(goal, DOWN))
    # In proportion to its most stretched part (all but the approach, stretched more than the
    # whole: see test_a_stretched_reach_comes_down_onto_its_goal_as_demonstrated).
    assert runner.peak_stretch >= factor - 1e-9
    assert runner.duration == pytest.approx(prim.duration * max(1.0, runner.peak_stretch), rel=1e-6)
    shown = _run(prim, Pose.of(a, DOWN), Pose.of(b, DOWN))
    path = _run(prim, Pose.of(a, DOWN), Pose.of(goal, DOWN))
    peak = np.linalg.norm(np.diff(path, axis=0), axis=1).max()
    shown_peak = np.linalg.norm(np.diff(shown, axis=0), axis=1).max()
    # Longer: as fast as demonstrated, not faster (its height, not stretched, changes slower than
    # demonstrated, and so may its approach); shorter: slower, in the demonstrated time.
    if factor >= 1:
        assert 0.85 * shown_peak < peak < 1.1 * shown_peak
    else:
        assert peak < shown_peak


def _height_at(path, goal, distance):
    """The height of ``path`` when it first comes within ``distance`` m (horizontally) of ``goal``."""
    near = np.linalg.norm(path[:, :2] - goal[:2], axis=1) <= distance
    return float(path[np.argmax(near), 2])


@pytest.mark.parametrize("factor", [1.5, 1.9, 2.5])
def test_a_stretched_reach_comes_down_onto_its_goal_as_demonstrated(demo, factor):
    # drawer_pick_place, seed 78075, trial 78075010: a reach 1.9 times as long as demonstrated,
    # stretched evenly, came down onto the cube 1.9 times as flat and pushed a finger into the top
    # of the cabinet beside it (this reach, so stretched, is 3.6 cm lower than demonstrated 6 cm
    # from its goal).
    (r0, r1), _, _ = _segments(demo)
    prim = learn_primitive(demo, 1, r0, r1, demo.gripper > 0.25)
    a, b = demo.ee_positions[r0], demo.ee_positions[r1]
    goal = a + factor * (b - a) * [1, 1, 0]
    goal[2] = b[2]
    shown = _run(prim, Pose.of(a, DOWN), Pose.of(b, DOWN))
    path = _run(prim, Pose.of(a, DOWN), Pose.of(goal, DOWN))
    assert np.linalg.norm(path[-1] - goal) < 0.005
    # Over the approach (primitives.APPROACH_M, the last 6 cm), at each distance from the goal as
    # high as demonstrated there.
    for distance in np.linspace(0.01, 0.06, 6):
        assert _height_at(path, goal, distance) == pytest.approx(
            _height_at(shown, b, distance), abs=0.003
        )
    # The stretch is in the rest of the way: no lower there than the evenly stretched reach went
    # (as high as the demonstration at the distance over ``factor``), nor beyond the goal.
    for distance in (0.08, 0.12, 0.16):
        assert _height_at(path, goal, distance) > _height_at(shown, b, distance / factor) - 0.002
    along, travel = _along(path, a, goal), float(np.linalg.norm((goal - a)[:2]))
    assert along.min() > -0.005 and along.max() < travel + 0.005
