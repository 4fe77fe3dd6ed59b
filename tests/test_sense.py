"""Demonstrations checked for sense, not only syntax (issue 11, item 3): each class of silent
nonsense is refused or warned about with its rows, valid but unusual files are accepted, the
warnings reach the user, the knowledge base and the planner's reply."""

import json
import os
import re
import time

import pytest
from synthetic import pick_place

from cobt import fuzz, pipeline
from cobt.cli import main
from cobt.demonstration import parse_csv, read_csv
from cobt.errors import CobtError, DemonstrationError
from cobt.knowledge_base import KnowledgeBase
from cobt.skill import skill_summary


@pytest.fixture(scope="module")
def demo():
    return fuzz.base_demonstration(0)


@pytest.fixture(scope="module")
def labels(demo):
    return [a.label for a in pipeline.learn(demo, "base").actions]


# What the user reads for each class: the case's words (design §2: name the row and the fix).
SAYS = {
    "milliseconds": r"t is in milliseconds, not seconds: .*converted to seconds \(divided by 1e\+03\)",
    "microseconds": r"t is in microseconds",
    "nanoseconds": r"t is in nanoseconds",
    "glitch_1000_km": r"cube: removed 1 tracker glitch\(es\) at row\(s\) \d+ \(up to 1e\+06 m",
    "glitch_that_stays": r"row \d+: tray jumps 0.999 m from row \d+ .* and stays there",
    "track_lost": r"cube jumps farther than 5 m/s allows in \d+ rows \(first row \d+",
    "gripper_inverted": r"cube moves 40 cm \(rows \d+–\d+\) while the gripper reads open.*1 − gripper",
    "gripper_toggles_every_sample": r"the gripper changes level \d+ times",
    "gripper_constant_while_carried": r"cube moves 40 cm \(rows \d+–\d+\) but the gripper signal never changes",
    "hand_50_cm_above": r"cube moves 40 cm \(rows \d+–\d+\) while the hand is 50 cm from it",
    "ee_x_y_swapped": r"cube moves 40 cm \(rows \d+–\d+\) while the hand is \d+ cm from it",
    "random_orientation_every_row": r"the orientation of cube turns faster than 30 rad/s in \d+ rows",
    "cut_mid_transport": r"the recording ends mid-motion: the hand moves at .* \(rows \d+–\d+\)",
    "holes_1_25_s": r"2 hole\(s\) in the timestamps, the longest 1.2\d s after row \d+",
    "one_hour_pause": r"row \d+: no sample for 3600.* a hole longer than 60 s is refused",
    "huge_timestamp": r"row \d+: no sample for 1e\+15 s",
    "1e308_position": r"cube: removed 1 tracker glitch",
    "1e308_time": r"time decreases at row \d+: t=[\d.]+ after t=1e\+308",
    "1e308_gripper": r"row \d+, column 'gripper': 1e\+308 is no closedness",
    "1e308_quaternion": r"quaternion cube_qw..cube_qz has norm inf",
    "empty_object_name": r"column '_x' names no object",
    "nan_cell": r"row 9, column 'cube_z': nan is not a finite number",
    "time_decreases": r"time decreases at row 22",
}
ACCEPTED = [name for name, (_, expected) in fuzz.SENSE_CASES.items() if expected == "accepted"]


@pytest.mark.parametrize("name", sorted(SAYS))
def test_each_class_of_nonsense_is_refused_or_warned_about_in_words(demo, name):
    make, expected = fuzz.SENSE_CASES[name]
    text = make(demo)
    if expected == "error":
        with pytest.raises(DemonstrationError, match=SAYS[name]):
            parse_csv(text)
        return
    warned = parse_csv(text).warnings
    assert any(re.search(SAYS[name], w) for w in warned), warned
    assert all("\n" not in w for w in warned)


@pytest.mark.parametrize("name", sorted(ACCEPTED))
def test_valid_but_unusual_files_learn_the_same_table_without_warnings(demo, labels, name):
    d = parse_csv(fuzz.SENSE_CASES[name][0](demo))
    assert d.warnings == ()
    assert [a.label for a in pipeline.learn(d, "x").actions] == labels


def test_a_ten_minute_mostly_idle_recording_learns_the_same_skill(demo):
    d = parse_csv(fuzz.SENSE_CASES["ten_minutes_mostly_idle"][0](demo))
    base, idle = pipeline.learn(demo, "base"), pipeline.learn(d, "idle")
    assert [a.label for a in idle.actions] == [a.label for a in base.actions]
    assert [(a.pre, a.eff) for a in idle.actions] == [(a.pre, a.eff) for a in base.actions]


def test_millisecond_timestamps_learn_the_right_skill_within_ten_seconds(demo, labels, tmp_path):
    path = tmp_path / "ms.csv"
    path.write_text(fuzz.SENSE_CASES["milliseconds"][0](demo))
    t0 = time.perf_counter()
    skill = pipeline.learn_file(path, "ms", KnowledgeBase(tmp_path / "kb"))
    assert time.perf_counter() - t0 < 10.0
    assert [a.label for a in skill.actions] == labels
    assert skill.times[-1] < 20.0  # seconds, not milliseconds
    assert skill.warnings and "milliseconds" in skill.warnings[0]


def test_good_recordings_get_no_warning():
    for seed in range(3):
        for realistic in (True, False):
            assert parse_csv(pick_place(seed, realistic=realistic).to_csv_text()).warnings == ()
    assert fuzz.base_demonstration(1).warnings == ()


def test_warnings_are_printed_stored_and_loaded(demo, tmp_path, capsys):
    path = tmp_path / "inverted.csv"
    path.write_text(fuzz.SENSE_CASES["gripper_inverted"][0](demo))
    kb = tmp_path / "kb"
    assert main(["learn", str(path), "--name", "inv", "--kb", str(kb)]) == 0
    err = capsys.readouterr().err
    assert err.startswith("cobt: warning: cube moves 40 cm")
    record = json.loads((KnowledgeBase(kb).path("inv") / "skill.json").read_text())
    assert record["warnings"] and "1 = open" in record["warnings"][0]
    assert KnowledgeBase(kb).load("inv").warnings == tuple(record["warnings"])
    assert main(["learn", str(path), "--name", "inv", "--kb", str(kb), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["warnings"] == record["warnings"]


def test_a_skill_stored_before_warnings_loads_without_them(demo, tmp_path):
    kb = KnowledgeBase(tmp_path / "kb")
    kb.save(pipeline.learn(demo, "old"))
    path = kb.path("old") / "skill.json"
    record = json.loads(path.read_text())
    assert "warnings" not in record  # a clean skill's record is what it was before warnings
    assert kb.load("old").warnings == ()
    assert skill_summary(kb.load("old"))["warnings"] == []


def test_the_planner_returns_the_warnings_of_a_learn(demo, tmp_path):
    h = fuzz.Harness.create(tmp_path)
    try:
        text = fuzz.SENSE_CASES["holes_1_25_s"][0](demo)
        outcome, detail = h.learn_rpc(text)
        assert outcome == "warning" and "hole(s) in the timestamps" in detail
        outcome, detail = h.learn_rpc(fuzz.SENSE_CASES["one_hour_pause"][0](demo))
        assert outcome == "error" and detail.startswith("[invalid_demonstration]")
    finally:
        h.close()


@pytest.mark.parametrize("kind", ["fifo", "device", "directory", "missing", "binary"])
def test_files_that_cannot_be_read_fail_in_one_line_naming_the_path(tmp_path, kind):
    path = tmp_path / "x.csv"
    if kind == "fifo":
        os.mkfifo(path)  # reading it would wait for a writer forever
    elif kind == "device":
        path = tmp_path / "zero"
        os.symlink("/dev/zero", path)  # reading it would never end
    elif kind == "directory":
        path.mkdir()
    elif kind == "binary":
        path.write_bytes(b"t,ee_x\n\xff\xfe\x00")
    with pytest.raises(CobtError) as exc:
        read_csv(path)
    message = str(exc.value)
    assert message.startswith(str(path)) and "\n" not in message


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads every file")
def test_an_unreadable_file_is_one_line(tmp_path):
    path = tmp_path / "x.csv"
    path.write_text("t\n")
    path.chmod(0)
    with pytest.raises(DemonstrationError, match="cannot be read"):
        read_csv(path)
