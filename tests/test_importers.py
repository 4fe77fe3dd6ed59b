"""Importers: ROS bags (ROS 1, ROS 2 sqlite3 and MCAP) and the CoBT authors' pickles, written here
from one simulated demonstration, read back, calibrated and learned."""

from __future__ import annotations

import itertools
import json
import os
import pickle

import numpy as np
import pytest
from bagfiles import TRACKER, in_tracker, write_bag

from cobt import calibration, pipeline
from cobt.calibration import CalibrationError
from cobt.cli import main
from cobt.demonstration import from_arrays, read_csv
from cobt.geometry import Pose, quat_angle
from cobt.importers import RecordingError
from cobt.importers.bag import bag_contents, read_bag
from cobt.importers.cobt_memory import load_memory, memory_joints, read_cobt_memory
from cobt.kinematics import fk
from cobt.sim.recorder import record, write_csv
from cobt.sim.trial import run_trial

EVERY = 2  # bags carry every second sample (250 Hz) to keep the tests fast
KINDS = {"ros1": "demo.bag", "sqlite3": "demo_db3", "mcap": "demo_mcap"}
OBJECTS = {"cube": "/tracker/cube", "tray": "/tracker/tray"}


@pytest.fixture(scope="module")
def rec():
    return record("pick_place", seed=0)


@pytest.fixture(scope="module")
def bags(rec, tmp_path_factory):
    root = tmp_path_factory.mktemp("bags")
    return {kind: write_bag(root / name, rec, kind, every=EVERY) for kind, name in KINDS.items()}


@pytest.fixture(scope="module")
def csv_table(rec, tmp_path_factory):
    path = tmp_path_factory.mktemp("csv") / "demo.csv"
    write_csv(rec, path)
    return table(pipeline.learn(read_csv(path), "cube_to_tray"))


def table(skill):
    return (skill.target, skill.goal, [(a.label, a.pre, a.eff) for a in skill.actions])


def sub(rec, arr):
    return arr[::EVERY]


def read(bags, kind, **kw):
    args = {"ee": "tf:base:tool0", "gripper": "/joint_states:finger_joint", "objects": OBJECTS}
    args.update(kw)
    return read_bag(bags[kind], **args)


def test_forward_kinematics_matches_the_simulated_arm(rec):
    # SimRobot.ee_pose() reads MuJoCo's site pose, computed inside mj_step before the integration:
    # it is the pose of the joint angles one control step earlier.
    pose = fk(rec.joints[:-1])
    assert np.abs(pose[:, :3] - rec.ee[1:, :3]).max() < 1e-9
    dots = np.abs(np.sum(pose[:, 3:] * rec.ee[1:, 3:], axis=1))
    assert np.degrees(2 * np.arccos(np.clip(dots.min(), 0, 1))) < 1e-4


@pytest.mark.parametrize("kind", list(KINDS))
def test_every_bag_format_imports_the_tf_chain_gripper_and_objects(rec, bags, kind):
    demo = read(bags, kind, tracker_to_base=TRACKER)
    assert demo.n_samples == len(sub(rec, rec.t))
    assert np.allclose(demo.t, sub(rec, rec.t) + 0.005, atol=1e-9)  # the bag starts 5 ms earlier
    assert np.abs(demo.ee_positions - sub(rec, rec.ee)[:, :3]).max() < 1e-9
    assert (
        max(
            quat_angle(a, b)
            for a, b in zip(demo.ee_quaternions[::97], sub(rec, rec.ee)[::97, 3:], strict=True)
        )
        < 1e-6
    )
    assert np.array_equal(demo.gripper, sub(rec, rec.gripper))
    for o in demo.objects:
        assert np.abs(o.positions - sub(rec, rec.objects[o.name])[:, :3]).max() < 1e-9


def test_end_effector_from_a_pose_topic_and_gripper_from_a_float64(rec, bags):
    demo = read(bags, "sqlite3", ee="/tcp_pose", gripper="/gripper", tracker_to_base=TRACKER)
    assert np.abs(demo.ee_positions - sub(rec, rec.ee)[:, :3]).max() < 1e-9
    # A Float64 has no stamp: it is placed at the time it was recorded, 0.3 ms after the pose.
    assert np.abs(demo.gripper - sub(rec, rec.gripper)).max() < 0.01


def test_end_effector_from_joint_angles_by_forward_kinematics(rec, bags):
    demo = read(bags, "mcap", ee=None, joints="/joint_states", tracker_to_base=TRACKER)
    assert np.abs(demo.ee_positions - fk(sub(rec, rec.joints))[:, :3]).max() < 1e-9
    assert np.abs(demo.ee_positions - sub(rec, rec.ee)[:, :3]).max() < 0.001  # one step of lag


@pytest.mark.parametrize(
    "kind, sources",
    [
        ("ros1", {"tracker_to_base": TRACKER}),
        ("sqlite3", {"ee": "/tcp_pose", "gripper": "/gripper"}),
        ("mcap", {"ee": None, "joints": "/joint_states"}),
    ],
    ids=["ros1-tf-given", "sqlite3-pose-held", "mcap-joints-held"],
)
def test_imported_bags_learn_the_same_table_as_the_csv(bags, csv_table, kind, sources):
    demo = read(bags, kind, **sources)
    if "tracker_to_base" not in sources:
        cal = calibration.calibrate_held(demo)
        assert cal.residual_mm < 2.0
        demo = calibration.apply(demo, cal.tracker_to_base)
    assert table(pipeline.learn(demo, "cube_to_tray")) == csv_table


def test_held_calibration_recovers_the_tracker_frame(bags):
    cal = calibration.calibrate_held(read(bags, "mcap"))
    assert cal.target == "cube"
    assert cal.residual_mm < 2.0
    assert np.linalg.norm(cal.tracker_to_base.position - TRACKER.position) < 0.01
    assert np.degrees(quat_angle(cal.tracker_to_base.quaternion, TRACKER.quaternion)) < 1.0


def test_held_calibration_refuses_an_object_that_does_not_move_with_the_hand(rec):
    cube = in_tracker(rec.objects["cube"])
    wobble = 0.03 * np.sin(2 * np.pi * 3.0 * rec.t)  # a 3 cm, 3 Hz sway the hand does not make
    cube[:, 0] += wobble
    demo = from_arrays(
        rec.t, rec.ee, rec.gripper, {"cube": cube, "tray": in_tracker(rec.objects["tray"])}
    )
    with pytest.raises(CalibrationError, match=r"mm RMS \(limit 10 mm\)"):
        calibration.calibrate_held(demo)


def test_a_crop_keeps_the_end_effector_samples_between_start_and_end(bags):
    demo = read(bags, "ros1", start=2.0, end=19.0, tracker_to_base=TRACKER)
    assert demo.t[0] >= 2.0 and demo.t[-1] <= 19.0 and demo.t[0] < 2.01 and demo.t[-1] > 18.99


def test_an_object_from_a_slower_tf_link_is_resampled_onto_the_end_effector_clock(rec, bags):
    demo = read(bags, "mcap", objects={"cube": "tf:tracker:marker"})
    expected = in_tracker(sub(rec, rec.objects["cube"]))
    assert np.abs(demo.object("cube").positions - expected[:, :3]).max() < 0.004


def test_a_missing_topic_is_reported_with_the_bags_topics_and_types(bags):
    with pytest.raises(RecordingError) as err:
        read(bags, "sqlite3", ee="/tool_pose")
    msg = str(err.value)
    assert "no topic '/tool_pose'" in msg
    assert (
        "/tcp_pose (geometry_msgs/msg/PoseStamped" in msg
        and "/joint_states (sensor_msgs/msg/JointState" in msg
    )


def test_a_missing_frame_is_reported_with_the_bags_tf_links(bags):
    with pytest.raises(RecordingError) as err:
        read(bags, "ros1", ee="tf:base:tool1")
    msg = str(err.value)
    assert "no TF frame 'tool1'" in msg
    assert "base -> flange" in msg and "flange -> tool0 (static)" in msg


def test_frames_in_separate_tf_trees_are_reported_as_not_connected(bags):
    with pytest.raises(RecordingError, match="'base' and 'marker' .* are not connected"):
        read(bags, "mcap", objects={"cube": "tf:base:marker"})


def test_a_missing_gripper_field_is_reported_with_the_numeric_fields_and_joints(bags):
    with pytest.raises(RecordingError) as err:
        read(bags, "mcap", gripper="/joint_states:fingers")
    assert "position[0..6]" in str(err.value) and "finger_joint" in str(err.value)


def test_a_gripper_signal_can_be_any_numeric_field_by_its_dotted_path(rec, bags):
    demo = read(bags, "ros1", gripper="/tcp_pose:pose.position.z", gripper_interpolation="nearest")
    assert np.allclose(demo.gripper, demo.ee_positions[:, 2])
    demo = read(
        bags, "ros1", gripper="/joint_states:position[1]"
    )  # finger_joint, alphabetically second
    assert np.array_equal(demo.gripper, sub(rec, rec.gripper))


def test_a_pose_topic_of_another_type_is_refused_naming_the_valid_types(bags):
    with pytest.raises(
        RecordingError, match="has type std_msgs/msg/Float64; a pose topic must be one of"
    ):
        read(bags, "mcap", ee="/gripper")


def test_bag_contents_list_topics_and_tf_links(bags):
    contents = bag_contents(bags["sqlite3"])
    assert {t.name for t in contents.topics} >= {"/tf", "/tf_static", "/tcp_pose", "/gripper"}
    assert ("flange", "tool0", True) in {(x.parent, x.child, x.static) for x in contents.tf_links}


def test_a_path_that_is_not_a_bag_is_refused(tmp_path):
    (tmp_path / "x.txt").write_text("t,x\n")
    with pytest.raises(RecordingError, match="not a bag"):
        read_bag(tmp_path / "x.txt", ee="tf:a:b", gripper="/g", objects={"o": "/o"})
    with pytest.raises(RecordingError, match="without metadata.yaml"):
        read_bag(tmp_path, ee="tf:a:b", gripper="/g", objects={"o": "/o"})


# --- tracker-to-base poses ---------------------------------------------------------------------


def test_a_tracker_to_base_pose_is_read_from_text_json_and_yaml(tmp_path):
    text = ",".join(str(v) for v in TRACKER.as_array())
    (tmp_path / "x.json").write_text(
        json.dumps({"position": list(TRACKER.position), "quaternion": list(TRACKER.quaternion)})
    )
    w, x, y, z = TRACKER.quaternion
    px, py, pz = TRACKER.position
    (tmp_path / "x.yaml").write_text(
        f"transform:\n  translation: {{x: {px}, y: {py}, z: {pz}}}\n"
        f"  rotation: {{x: {x}, y: {y}, z: {z}, w: {w}}}\n"
    )
    for source in (text, str(tmp_path / "x.json"), str(tmp_path / "x.yaml")):
        assert np.allclose(calibration.parse_pose(source).as_array(), TRACKER.as_array())
    with pytest.raises(CalibrationError, match="norm 2.0000"):
        calibration.parse_pose("0,0,0,2,0,0,0")
    with pytest.raises(CalibrationError, match="x,y,z,qw,qx,qy,qz"):
        calibration.parse_pose("1,2,3")


# --- the CoBT authors' pickles -------------------------------------------------------------------


def memory(rec, layout: str) -> dict:
    """A dict of the authors' structure; objects in the tracker frame, the target on its own clock."""
    cube, tray = in_tracker(rec.objects["cube"]), in_tracker(rec.objects["tray"])
    t_tracker = rec.t[::4] + 0.001  # a 125 Hz tracker, slightly offset
    if layout == "array":
        dataset = np.hstack([rec.t[:, None], rec.ee, rec.gripper[:, None], rec.joints])
        target = np.hstack([t_tracker[:, None], cube[::4]])
    else:
        dataset = {
            "t": rec.t,
            "position": rec.ee[:, :3],
            "quaternion": rec.ee[:, 3:],
            "gripper": rec.gripper,
            "joints": rec.joints,
        }
        target = {"t": t_tracker, "position": cube[::4, :3], "quaternion": cube[::4, 3:]}
    return {
        "Dataset": dataset,
        "Target_Object_dataset": target,
        "Goal_Object_dataset": tray,
        "Post_conditions": {"g": "open", "o": "on_goal", "score": np.float64(1.0)},
    }


@pytest.mark.parametrize("layout", ["array", "dict"])
def test_a_cobt_pickle_calibrates_held_and_learns_the_same_table_as_the_csv(
    rec, csv_table, tmp_path, layout
):
    path = tmp_path / "demo.pkl"
    path.write_bytes(pickle.dumps(memory(rec, layout), protocol=4 if layout == "array" else 2))
    demo = read_cobt_memory(path, names={"target": "cube", "goal": "tray"})
    cal = calibration.calibrate_held(demo)
    assert cal.residual_mm < 2.0
    assert (
        table(pipeline.learn(calibration.apply(demo, cal.tracker_to_base), "cube_to_tray"))
        == csv_table
    )
    assert np.allclose(memory_joints(path), rec.joints)
    assert load_memory(path)["Post_conditions"]["o"] == "on_goal"


class _Exploit:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_a_pickle_that_would_run_code_is_refused_naming_the_class(tmp_path):
    marker = tmp_path / "pwned"
    path = tmp_path / "evil.pkl"
    path.write_bytes(pickle.dumps({"Dataset": _Exploit(marker)}))
    with pytest.raises(RecordingError, match=r"refuses to unpickle (posix|nt|os)\.system"):
        read_cobt_memory(path)
    assert not marker.exists()


def test_a_pickle_without_the_expected_keys_lists_its_keys(tmp_path):
    path = tmp_path / "other.pkl"
    path.write_bytes(pickle.dumps({"Data": np.zeros((3, 3))}))
    with pytest.raises(RecordingError, match="no key.*Dataset.*the file's keys are Data"):
        read_cobt_memory(path)


# --- the command line ------------------------------------------------------------------------------


def test_cobt_import_bag_writes_the_csv_and_says_what_it_read(bags, tmp_path, capsys):
    out = tmp_path / "demo.csv"
    rc = main(
        [
            "import",
            "bag",
            str(bags["ros1"]),
            "-o",
            str(out),
            "--ee",
            "tf:base:tool0",
            "--gripper",
            "/joint_states:finger_joint",
            "--object",
            "cube=/tracker/cube",
            "--object",
            "tray=/tracker/tray",
            "--calibrate",
            "held",
        ]
    )
    text = capsys.readouterr().out
    assert rc == 0
    assert "samples" in text and "250 Hz" in text and "calibration held on cube: residual" in text
    assert read_csv(out).object_names == ("cube", "tray")


def test_cobt_learn_accepts_a_bag_with_the_same_options(bags, csv_table, tmp_path, capsys):
    pose = ",".join(f"{v:.12f}" for v in TRACKER.as_array())
    rc = main(
        [
            "learn",
            str(bags["mcap"]),
            "--name",
            "from_bag",
            "--kb",
            str(tmp_path / "kb"),
            "--ee",
            "tf:base:tool0",
            "--gripper",
            "/gripper",
            "--object",
            "cube=/tracker/cube",
            "--object",
            "tray=/tracker/tray",
            "--tracker-to-base",
            pose,
        ]
    )
    assert rc == 0
    assert "learned 'from_bag'" in capsys.readouterr().out
    from cobt.knowledge_base import KnowledgeBase

    assert table(KnowledgeBase(tmp_path / "kb").load("from_bag")) == csv_table


def test_cobt_import_reports_a_missing_topic_as_an_error(bags, tmp_path, capsys):
    rc = main(
        [
            "import",
            "bag",
            str(bags["ros1"]),
            "-o",
            str(tmp_path / "x.csv"),
            "--ee",
            "/nope",
            "--gripper",
            "/gripper",
            "--object",
            "cube=/tracker/cube",
        ]
    )
    assert rc == 2
    assert "no topic '/nope'" in capsys.readouterr().err


def test_tracker_pose_of_the_test_bags_is_a_y_up_frame():
    # The tracker's y axis is the base's z axis (90° about x), the objects' frames untouched.
    assert np.allclose(
        Pose.of([0, 0, 0], TRACKER.quaternion).compose(Pose.of([0, 1, 0])).position, [0, 0, 1]
    )


@pytest.mark.parametrize("kind", list(KINDS))
def test_the_fast_decoders_agree_with_rosbags(bags, kind):
    from cobt.importers import wire
    from cobt.importers.bag import _Bag

    with _Bag(bags[kind]) as bag:
        for topic, decoder in [
            ("/tf", wire.decode_tf),
            ("/tcp_pose", wire.decode_pose),
            ("/joint_states", wire.decode_joint_state),
            ("/gripper", wire.decode_float64),
        ]:
            fast = bag._fast(topic, decoder)[:40]
            slow = list(itertools.islice(bag._messages(topic), 40))
            for (t_fast, f), (t_slow, m) in zip(fast, slow, strict=True):
                assert t_fast == t_slow
                if topic == "/tf":
                    tr = m.transforms[0]
                    assert f[0][:2] == (tr.header.frame_id, tr.child_frame_id)
                    assert f[0][4] == (
                        tr.transform.rotation.w,
                        tr.transform.rotation.x,
                        tr.transform.rotation.y,
                        tr.transform.rotation.z,
                    )
                elif topic == "/tcp_pose":
                    assert f[1] == (m.pose.position.x, m.pose.position.y, m.pose.position.z)
                    assert f[0] == m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
                elif topic == "/joint_states":
                    assert f[1] == tuple(m.name) and f[2] == tuple(m.position)
                else:
                    assert f == m.data


def test_a_tf_chain_read_the_other_way_round_is_the_inverse_pose(bags):
    forward = read(bags, "sqlite3", tracker_to_base=TRACKER)
    backward = read(bags, "sqlite3", ee="tf:tool0:base", tracker_to_base=TRACKER)
    for k in (0, 1234, 4000):
        pose = Pose.of(forward.ee_positions[k], forward.ee_quaternions[k]).inverse()
        assert np.allclose(pose.position, backward.ee_positions[k], atol=1e-9)
        assert quat_angle(pose.quaternion, backward.ee_quaternions[k]) < 1e-6


def test_cobt_import_cobt_memory_and_learn_a_pickle(rec, csv_table, tmp_path, capsys):
    path = tmp_path / "demo.pkl"
    path.write_bytes(pickle.dumps(memory(rec, "array")))
    out = tmp_path / "demo.csv"
    assert main(["import", "cobt-memory", str(path), "-o", str(out), "--calibrate", "held"]) == 0
    assert "calibration held on target: residual" in capsys.readouterr().out
    assert read_csv(out).object_names == ("target", "goal")
    assert (
        main(
            [
                "learn",
                str(path),
                "--name",
                "from_pickle",
                "--kb",
                str(tmp_path / "kb"),
                "--calibrate",
                "held",
            ]
        )
        == 0
    )
    from cobt.knowledge_base import KnowledgeBase

    learned = table(KnowledgeBase(tmp_path / "kb").load("from_pickle"))
    assert learned == ("target", "goal", csv_table[2])


@pytest.fixture(scope="module")
def csv_trials(rec, tmp_path_factory):
    path = tmp_path_factory.mktemp("csv_run") / "demo.csv"
    write_csv(rec, path)
    skill = pipeline.learn(read_csv(path), "cube_to_tray")
    return [run_trial(skill, "pick_place", seed, reverse=seed % 2 == 1).success for seed in TRIALS]


TRIALS = (300, 301)  # a normal and a reverse trial


@pytest.mark.parametrize("source", ["mcap-joints-held", "pickle-held"])
def test_a_skill_from_a_y_up_tracker_runs_with_the_same_success_as_from_the_csv(
    rec, bags, csv_trials, tmp_path, source
):
    # The tracker's frame is Y up and offset from the base, its rigid bodies Y up: the skill is
    # learned in each object's upright frame and runs against the simulator's own frames.
    if source == "pickle-held":
        path = tmp_path / "demo.pkl"
        path.write_bytes(pickle.dumps(memory(rec, "array")))
        demo = read_cobt_memory(path, names={"target": "cube", "goal": "tray"})
    else:
        demo = read(bags, "mcap", ee=None, joints="/joint_states")
    demo = calibration.apply(demo, calibration.calibrate_held(demo).tracker_to_base)
    skill = pipeline.learn(demo, "cube_to_tray")
    results = [run_trial(skill, "pick_place", s, reverse=s % 2 == 1) for s in TRIALS]
    assert [r.success for r in results] == csv_trials == [True, True], [r.reason for r in results]
