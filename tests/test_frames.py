"""A tracker's axis convention changes nothing learned (design §2, §7).

One recorded pick-and-place, its object frames turned by constant rotations as a motion-capture
system's rigid-body definitions would turn them: the same table, the same primitives' goals in the
world and the same trial outcomes, run through a tracker with that convention.
"""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cobt import pipeline
from cobt.demonstration import from_arrays
from cobt.geometry import Pose, quat_from_yaw, quat_multiply, upright_yaw
from cobt.sim.recorder import record
from cobt.sim.trial import run_trial


def _wxyz(rotation: Rotation) -> np.ndarray:
    x, y, z, w = rotation.as_quat()
    return np.array([w, x, y, z])


CONVENTIONS = {
    "upside_down": _wxyz(Rotation.from_euler("x", 180, degrees=True)),
    "y_up": _wxyz(Rotation.from_euler("x", -90, degrees=True)),
    "random": _wxyz(Rotation.random(random_state=20261216)),
}


def _turned(rec, frame: np.ndarray) -> dict[str, np.ndarray]:
    objects = {}
    for name, arr in rec.objects.items():
        arr = np.array(arr, float)
        arr[:, 3:7] = quat_multiply(arr[:, 3:7], frame)
        objects[name] = arr
    return objects


@pytest.fixture(scope="module")
def rec():
    return record("pick_place", seed=0)


@pytest.fixture(scope="module")
def skills(rec):
    learned = {"tracker_z_up": pipeline.learn(_demo(rec, rec.objects), "p")}
    for name, frame in CONVENTIONS.items():
        learned[name] = pipeline.learn(_demo(rec, _turned(rec, frame)), "p")
    return learned


def _demo(rec, objects):
    return from_arrays(rec.t, rec.ee, rec.gripper, objects, source="record:0")


def test_the_upright_heading_ignores_a_turn_about_the_body_x_axis_and_shifts_for_others():
    yaws = np.linspace(-3.0, 3.0, 7)
    q = np.stack([quat_from_yaw(a) for a in yaws])
    for name in ("upside_down", "y_up"):
        np.testing.assert_allclose(
            upright_yaw(quat_multiply(q, CONVENTIONS[name])), yaws, atol=1e-9
        )
    shift = np.angle(np.exp(1j * (upright_yaw(quat_multiply(q, CONVENTIONS["random"])) - yaws)))
    assert np.ptp(shift) < 1e-9  # one constant offset for every heading
    assert abs(shift[0]) > 0.01  # and not zero: a random turn does shift it


def test_every_convention_learns_the_same_table_and_the_same_goals(skills):
    reference = skills["tracker_z_up"]
    table = [(a.label, a.pre, a.eff) for a in reference.actions]
    for name, skill in skills.items():
        assert [(a.label, a.pre, a.eff) for a in skill.actions] == table, name
        assert [a.primitive.relative_object for a in skill.actions] == [
            a.primitive.relative_object for a in reference.actions
        ]


@pytest.mark.parametrize("name", ["upside_down", "y_up"])
def test_an_upside_down_or_y_up_tracker_learns_goals_in_the_same_upright_frame(skills, name):
    # These conventions keep the body x axis, so the upright frames are the simulator's own: the
    # goals are the same numbers, and the skill runs against the simulator's z-up frames.
    for a, b in zip(skills["tracker_z_up"].actions, skills[name].actions, strict=True):
        np.testing.assert_allclose(
            a.primitive.goal_offset.as_array(), b.primitive.goal_offset.as_array(), atol=1e-9
        )
    r = run_trial(skills[name], "pick_place", 101, reverse=True)
    assert r.success, r.reason


def test_a_skill_learned_through_any_tracker_runs_through_the_same_tracker(skills):
    # Seed 101 is a reverse trial: cube and tray the other way round from the demonstration.
    base = run_trial(skills["tracker_z_up"], "pick_place", 101, reverse=True)
    assert base.success, base.reason
    for name, frame in CONVENTIONS.items():
        frames = {o: frame for o in ("cube", "tray")}
        r = run_trial(skills[name], "pick_place", 101, reverse=True, frames=frames)
        assert r.success, (name, r.reason)
        assert abs(r.ticks - base.ticks) <= 2, (name, r.ticks, base.ticks)


def test_the_upright_frame_of_a_pose_keeps_its_position():
    p = Pose.of([0.4, -0.1, 0.05], _wxyz(Rotation.random(random_state=3)))
    u = p.upright()
    np.testing.assert_array_equal(u.position, p.position)
    assert abs(u.quaternion[1]) < 1e-12 and abs(u.quaternion[2]) < 1e-12  # a turn about z only


def test_the_heading_of_one_orientation_is_bit_for_bit_that_of_a_batch():
    # The executor asks for one heading per tick by the scalar path; it must not change a bit of
    # what learning computed for the whole demonstration at once.
    rng = np.random.default_rng(2)
    q = rng.normal(size=(20000, 4))
    q[:5000] /= np.linalg.norm(q[:5000], axis=1)[:, None]
    q[5000:5005] = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1], [0.5, 0.5, 0.5, 0.5]]
    q[6000:7000, 1:] *= 1e-9
    assert np.array_equal(upright_yaw(q), [upright_yaw(one) for one in q])


def test_one_quaternion_is_normalised_and_multiplied_bit_for_bit_as_a_batch():
    from cobt.geometry import quat_normalize, quat_to_matrix

    rng = np.random.default_rng(4)
    a, b = rng.normal(size=(20000, 4)), rng.normal(size=(20000, 4))
    a[:100, 0] = -0.0
    a[100:200] *= 1e150
    assert np.array_equal(quat_normalize(a), [quat_normalize(q) for q in a])
    assert np.array_equal(
        quat_multiply(a, b), [quat_multiply(p, q) for p, q in zip(a, b, strict=True)]
    )
    n = quat_normalize(a)
    w, x, y, z = n.T
    batch = np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        1,
    )
    assert np.array_equal(batch, [quat_to_matrix(q) for q in a])
