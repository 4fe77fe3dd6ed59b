import dataclasses
import json
import os
import random
import shutil
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from cobt.errors import KnowledgeBaseError, SkillNotFoundError
from cobt.knowledge_base import (
    COMPOSITE_FORMAT,
    FORMAT_VERSION,
    KnowledgeBase,
    check_name,
)
from cobt.query import derived_facts
from cobt.tree import build_tree, render_text


def composite_record(name: str, skill_version: str = "") -> dict:
    """The smallest record the store accepts as a composite (the store checks only the format)."""
    return {
        "format": COMPOSITE_FORMAT,
        "version": 1,
        "composite": name,
        "created": "",
        "scene_source": "scene.json",
        "components": [
            {"skill": "cube_to_tray", "skill_version": skill_version, "actions": [{}, {}]}
        ],
    }


def leftovers(root: Path) -> list[str]:
    return sorted(
        str(Path(d, n).relative_to(root))
        for d, dirs, files in os.walk(root)
        for n in dirs + files
        if n.startswith(".tmp-")
    )


def links(root: Path) -> list[str]:
    return sorted(
        str(Path(d, n).relative_to(root))
        for d, dirs, files in os.walk(root)
        for n in dirs + files
        if Path(d, n).is_symlink()
    )


@pytest.fixture
def outside(tmp_path) -> Path:
    """A folder outside the knowledge base with a canary file that must survive everything."""
    d = tmp_path / "outside"
    d.mkdir()
    (d / "canary.txt").write_text("alive")
    return d


def test_saved_skill_loads_back_identical(synthetic_skill, tmp_path):
    kb = KnowledgeBase(tmp_path / "kb")
    path = kb.save(synthetic_skill)
    assert path == tmp_path / "kb" / "skills" / "cube_to_tray" / kb.version("cube_to_tray")
    assert sorted(p.name for p in path.iterdir()) == [
        "derived.lp",
        "facts.lp",
        "primitives.npz",
        "skill.json",
        "trace.json",
    ]
    back = kb.load("cube_to_tray")
    assert back.states == synthetic_skill.states
    assert [a.pre for a in back.actions] == [a.pre for a in synthetic_skill.actions]
    assert [a.eff for a in back.actions] == [a.eff for a in synthetic_skill.actions]
    for a, b in zip(back.actions, synthetic_skill.actions, strict=True):
        assert np.array_equal(a.primitive.weights, b.primitive.weights)
        assert a.primitive.relative_object == b.primitive.relative_object
    assert kb.names() == ["cube_to_tray"]
    assert "holds(" in kb.facts("cube_to_tray")
    assert links(tmp_path / "kb") == []
    trace = kb.trace("cube_to_tray")  # what the segmentation figure draws, to 1 ms and 0.1 mm/s
    assert len(trace.boundaries) == len(back.boundaries)
    assert np.allclose(trace.boundaries, synthetic_skill.trace.boundaries, atol=1e-6)
    assert np.allclose(trace.speed, synthetic_skill.trace.speed, atol=1e-4)


def test_the_loaded_skill_behaves_like_the_saved_one(synthetic_skill, tmp_path):
    kb = KnowledgeBase(tmp_path)
    kb.save(synthetic_skill)
    back = kb.load("cube_to_tray")
    assert derived_facts(back) == derived_facts(synthetic_skill)
    assert render_text(build_tree(back)) == render_text(build_tree(synthetic_skill))
    for a, b in zip(back.actions, synthetic_skill.actions, strict=True):
        assert np.allclose(
            a.primitive.goal_offset.position, b.primitive.goal_offset.position, rtol=0, atol=1e-9
        )
        assert np.allclose(
            a.primitive.goal_offset.quaternion,
            b.primitive.goal_offset.quaternion,
            rtol=0,
            atol=1e-11,
        )
        assert abs(a.primitive.duration - b.primitive.duration) <= 1e-6
        assert abs(a.t_end - b.t_end) <= 1e-6
    assert np.allclose(
        back.grounder.goal_offset.position,
        synthetic_skill.grounder.goal_offset.position,
        rtol=0,
        atol=1e-9,
    )
    assert back.grounder.threshold == synthetic_skill.grounder.threshold


def test_skill_json_labels_poses_and_keeps_a_readable_precision(
    synthetic_skill, tmp_path, monkeypatch
):
    (tmp_path / "demo.csv").write_text("t\n")
    monkeypatch.chdir(tmp_path)
    kb = KnowledgeBase("kb")
    path = kb.save(dataclasses.replace(synthetic_skill, source="demo.csv"))
    meta = json.loads((path / "skill.json").read_text())
    assert meta["version"] == FORMAT_VERSION == 2
    assert meta["source"] == str(tmp_path / "demo.csv")
    offset = meta["actions"][0]["primitive"]["goal_offset"]
    assert set(offset) == {"position", "quaternion"}
    assert len(offset["position"]) == 3 and len(offset["quaternion"]) == 4
    assert all(round(x, 9) == x for x in offset["position"])
    assert all(round(t, 6) == t for t in meta["times"])
    assert set(meta["grounding"]["goal_offset"]) == {"position", "quaternion"}
    # A source that is not a file (a recording's label) is kept as it is.
    kb.save(dataclasses.replace(synthetic_skill, name="other", source="record:3"))
    meta = kb.record("other")
    assert meta["source"] == "record:3"


def test_a_version_1_skill_json_with_7_number_poses_still_loads(synthetic_skill, tmp_path):
    kb = KnowledgeBase(tmp_path)
    path = kb.save(synthetic_skill)
    meta = json.loads((path / "skill.json").read_text())
    meta["version"] = 1

    def flat(p):
        return p["position"] + p["quaternion"]

    meta["grounding"]["goal_offset"] = flat(meta["grounding"]["goal_offset"])
    for a in meta["actions"]:
        a["primitive"]["goal_offset"] = flat(a["primitive"]["goal_offset"])
    (path / "skill.json").write_text(json.dumps(meta))
    back = kb.load("cube_to_tray")
    assert np.allclose(
        back.actions[-1].primitive.goal_offset.as_array(),
        synthetic_skill.actions[-1].primitive.goal_offset.as_array(),
        rtol=0,
        atol=1e-9,
    )


def test_saving_again_keeps_the_history_and_rollback_makes_an_old_version_current(
    synthetic_skill, tmp_path
):
    kb = KnowledgeBase(tmp_path)
    first = kb.save(dataclasses.replace(synthetic_skill, source="first demo", source_sha256="aa"))
    second = kb.save(dataclasses.replace(synthetic_skill, source="second demo", source_sha256="bb"))
    assert first != second and first.is_dir()
    history = kb.history("cube_to_tray")
    assert [(v.version, v.number, v.source, v.sha256, v.current) for v in history] == [
        (first.name, 1, "first demo", "aa", False),
        (second.name, 2, "second demo", "bb", True),
    ]
    assert history[0].n_actions == len(synthetic_skill.actions) and history[0].problem == ""
    assert kb.load("cube_to_tray").source == "second demo"
    assert kb.rollback("cube_to_tray", first.name) == first
    assert kb.version("cube_to_tray") == first.name
    assert kb.load("cube_to_tray").source == "first demo"
    assert [v.current for v in kb.history("cube_to_tray")] == [True, False]
    assert kb.load("cube_to_tray", second.name).source == "second demo"
    with pytest.raises(KnowledgeBaseError, match=rf"no version 'v9'.*{first.name}, {second.name}"):
        kb.rollback("cube_to_tray", "v9")
    # A save after a rollback is a new version, numbered after every stored one.
    third = kb.save(synthetic_skill)
    assert third.name.startswith("v0003-") and kb.version("cube_to_tray") == third.name


def test_a_corrupt_version_is_shown_in_the_history_and_cannot_be_rolled_back_to(
    synthetic_skill, tmp_path
):
    kb = KnowledgeBase(tmp_path)
    first = kb.save(synthetic_skill)
    kb.save(synthetic_skill)
    (first / "skill.json").write_text("{not json")
    assert "corrupt" in kb.history("cube_to_tray")[0].problem
    with pytest.raises(KnowledgeBaseError, match="corrupt"):
        kb.rollback("cube_to_tray", first.name)
    assert kb.load("cube_to_tray").states == synthetic_skill.states


def test_a_copied_or_zipped_knowledge_base_still_loads(synthetic_skill, tmp_path):
    kb = KnowledgeBase(tmp_path / "kb")
    kb.save(synthetic_skill)
    kb.save(dataclasses.replace(synthetic_skill, name="again"))
    kb.save_composite("tidy", composite_record("tidy"), "scene_object(cube,1).\n")
    shutil.copytree(tmp_path / "kb", tmp_path / "copy", symlinks=True)
    archive = shutil.make_archive(str(tmp_path / "kb-archive"), "zip", tmp_path / "kb")
    shutil.rmtree(tmp_path / "kb")
    shutil.unpack_archive(archive, tmp_path / "unzipped")
    for root in ("copy", "unzipped"):
        other = KnowledgeBase(tmp_path / root)
        assert other.names() == ["again", "cube_to_tray"]
        assert other.load("again").states == synthetic_skill.states
        assert other.load_composite("tidy")[1] == "scene_object(cube,1).\n"
        assert len(other.history("cube_to_tray")) == 1


def test_a_link_planted_as_a_skill_folder_is_never_followed_nor_deleted_through(
    synthetic_skill, tmp_path, outside
):
    kb = KnowledgeBase(tmp_path / "kb")
    real = kb.save(synthetic_skill)
    # The outside folder looks like a complete skill folder: following the link would load it.
    shutil.copytree(real.parent, outside / "x")
    (tmp_path / "kb" / "skills" / "planted").symlink_to(outside / "x")
    assert kb.names() == ["cube_to_tray"] and "planted" not in kb
    with pytest.raises(SkillNotFoundError, match="not a skill folder"):
        kb.load("planted")
    with pytest.raises(KnowledgeBaseError, match="symbolic link"):
        kb.delete("planted")
    with pytest.raises(KnowledgeBaseError, match="symbolic link"):
        kb.save(dataclasses.replace(synthetic_skill, name="planted"))
    with pytest.raises(SkillNotFoundError, match="not a skill folder"):
        kb.history("planted")
    KnowledgeBase(tmp_path / "kb")
    kb.delete("cube_to_tray")
    assert (outside / "canary.txt").read_text() == "alive"
    assert sorted(p.name for p in (outside / "x").iterdir()) == ["current", real.name]
    assert (tmp_path / "kb" / "skills" / "planted").is_symlink()


def test_a_link_planted_as_a_version_folder_is_never_loaded_nor_deleted_through(
    synthetic_skill, tmp_path, outside
):
    kb = KnowledgeBase(tmp_path / "kb")
    real = kb.save(synthetic_skill)
    shutil.copytree(real, outside / "version")
    planted = real.parent / "v0009-20261216T000000-00000000"
    planted.symlink_to(outside / "version")
    assert [v.version for v in kb.history("cube_to_tray")] == [real.name]
    with pytest.raises(KnowledgeBaseError, match="no version"):
        kb.rollback("cube_to_tray", planted.name)
    (real.parent / "current").write_text(planted.name + "\n")
    with pytest.raises(KnowledgeBaseError, match="symbolic link"):
        kb.load("cube_to_tray")
    # A file planted as a link inside a real version folder is not read either.
    (real / "skill.json").unlink()
    (real / "skill.json").symlink_to(outside / "version" / "skill.json")
    with pytest.raises(KnowledgeBaseError, match="symbolic link"):
        kb.load("cube_to_tray", real.name)
    again = kb.save(synthetic_skill)
    assert kb.load("cube_to_tray").states == synthetic_skill.states and again.name.startswith(
        "v0002-"
    )
    # A pointer planted as a link is not read: the name is not a skill, yet its folder can be deleted.
    (real.parent / "current").unlink()
    (real.parent / "current").symlink_to(outside / "canary.txt")
    assert "cube_to_tray" not in kb and kb.names() == []
    with pytest.raises(SkillNotFoundError, match="not a skill folder"):
        kb.load("cube_to_tray")
    (real.parent / "current").unlink()
    (real.parent / "current").write_text(again.name + "\n")
    KnowledgeBase(tmp_path / "kb")
    (real.parent / "current").unlink()
    (real.parent / "current").symlink_to(outside / "canary.txt")
    kb.delete("cube_to_tray")
    assert not (tmp_path / "kb" / "skills" / "cube_to_tray").exists()
    assert (outside / "canary.txt").read_text() == "alive"
    assert (outside / "version" / "skill.json").is_file()


def test_a_link_planted_as_the_skills_folder_is_refused_on_open(synthetic_skill, tmp_path, outside):
    (tmp_path / "kb").mkdir()
    (tmp_path / "kb" / "skills").symlink_to(outside)
    with pytest.raises(KnowledgeBaseError, match="skills is a symbolic link"):
        KnowledgeBase(tmp_path / "kb")
    assert (outside / "canary.txt").read_text() == "alive"


def test_a_name_with_a_trailing_newline_or_a_reserved_name_is_refused(synthetic_skill, tmp_path):
    kb = KnowledgeBase(tmp_path)
    for bad in ("cube\n", "../etc", "", "x" * 65, "1cube", "skills", "composites", "current"):
        with pytest.raises(KnowledgeBaseError, match="not valid"):
            check_name(bad)
    with pytest.raises(KnowledgeBaseError, match=r"'cube\\n' is not valid"):
        kb.save(dataclasses.replace(synthetic_skill, name="cube\n"))
    with pytest.raises(KnowledgeBaseError, match="reserved"):
        kb.save(dataclasses.replace(synthetic_skill, name="composites"))
    assert check_name("x" * 64) == "x" * 64
    assert "cube\n" not in kb and kb.names() == []
    assert not (tmp_path / "skills").exists()


def test_a_name_is_either_a_skill_or_a_composite_and_refusing_loses_neither(
    synthetic_skill, tmp_path
):
    kb = KnowledgeBase(tmp_path)
    kb.save(synthetic_skill)
    with pytest.raises(KnowledgeBaseError, match="'composites' is not valid"):
        kb.save_composite("composites", composite_record("composites"), "")
    with pytest.raises(
        KnowledgeBaseError, match="'cube_to_tray' is a skill.*either a skill or a composite"
    ):
        kb.save_composite("cube_to_tray", composite_record("cube_to_tray"), "")
    kb.save_composite("tidy", composite_record("tidy"), "facts.\n")
    with pytest.raises(KnowledgeBaseError, match="'tidy' is a composite"):
        kb.save(dataclasses.replace(synthetic_skill, name="tidy"))
    assert kb.names() == ["cube_to_tray"] and kb.composite_names() == ["tidy"]
    assert (
        kb.kind("tidy") == "composite"
        and kb.kind("cube_to_tray") == "skill"
        and kb.kind("nope") is None
    )
    assert kb.load("cube_to_tray").states == synthetic_skill.states
    assert kb.load_composite("tidy") == (composite_record("tidy"), "facts.\n")
    with pytest.raises(SkillNotFoundError, match="'tidy' .* is a composite, not a skill"):
        kb.load("tidy")
    kb.delete_composite("tidy")
    assert kb.composite_names() == [] and kb.names() == ["cube_to_tray"]


def test_leftovers_of_interrupted_writes_are_removed_on_open(synthetic_skill, tmp_path, outside):
    kb = KnowledgeBase(tmp_path)
    kb.save(synthetic_skill)
    kb.save(synthetic_skill)
    before = kb.history("cube_to_tray")
    name_dir = tmp_path / "skills" / "cube_to_tray"
    (name_dir / ".tmp-0123").mkdir()
    (name_dir / ".tmp-0123" / "skill.json").write_text("{half")
    (name_dir / ".tmp-current-0123").write_text("v0001")
    (tmp_path / "skills" / ".tmp-first-save").mkdir()
    (tmp_path / "skills" / ".tmp-link").symlink_to(outside)
    again = KnowledgeBase(tmp_path)
    assert leftovers(tmp_path) == []
    assert again.history("cube_to_tray") == before
    assert again.load("cube_to_tray").states == synthetic_skill.states
    assert (outside / "canary.txt").read_text() == "alive"


def test_an_interrupted_pointer_swap_leaves_the_old_version_current(
    synthetic_skill, tmp_path, monkeypatch
):
    kb = KnowledgeBase(tmp_path)
    first = kb.save(synthetic_skill)
    real_replace = os.replace

    def crash(src, dst):
        if str(dst).endswith("current"):
            raise KeyboardInterrupt("power cut")
        return real_replace(src, dst)

    monkeypatch.setattr(os, "replace", crash)
    with pytest.raises(KeyboardInterrupt):
        kb.save(dataclasses.replace(synthetic_skill, source="never current"))
    monkeypatch.undo()
    assert kb.version("cube_to_tray") == first.name
    assert kb.load("cube_to_tray").states == synthetic_skill.states
    assert leftovers(tmp_path) == []


def test_a_save_killed_at_any_moment_leaves_every_skill_readable(synthetic_skill, tmp_path):
    root = tmp_path / "kb"
    kb = KnowledgeBase(root)
    for name in ("a", "b"):
        kb.save(dataclasses.replace(synthetic_skill, name=name))
    first_a = kb.version("a")
    rng = random.Random(0)
    t0 = time.monotonic()
    for kill in range(20):
        pid = os.fork()
        if pid == 0:  # the child saves, rolls back and composes until it is killed
            try:
                child = KnowledgeBase(root)
                for i in range(10_000):
                    child.save(
                        dataclasses.replace(synthetic_skill, name="ab"[i % 2], source=f"{kill}.{i}")
                    )
                    child.rollback("a", first_a)
                    child.save_composite("tidy", composite_record("tidy"), f"% {i}\n")
            finally:
                os._exit(0)
        time.sleep(rng.uniform(0.0, 0.5))
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
    kb = KnowledgeBase(root)
    assert leftovers(root) == []
    assert kb.names() == ["a", "b"]
    for name in ("a", "b"):
        assert kb.load(name).states == synthetic_skill.states
        for v in kb.history(name):
            assert v.problem == ""
            assert kb.load(name, v.version).states == synthetic_skill.states
    if kb.has_composite("tidy"):
        assert all(v.problem == "" for v in kb.history("tidy"))
    assert len(kb.history("a")) > 2  # the children did write
    assert time.monotonic() - t0 < 20


def _legacy_kb(synthetic_skill, tmp_path) -> tuple[Path, str]:
    """A knowledge base in the first layout, built by hand: two skills (one with an older version
    left in .store by an interrupted write), a composite pinning a skill version, leftovers."""
    scratch = KnowledgeBase(tmp_path / "scratch")
    root = tmp_path / "legacy"
    (root / ".store").mkdir(parents=True)
    current = "cube_to_tray.20261213T014501.1a2b3c4d"
    for entry, skill in (
        (current, synthetic_skill),
        (
            "cube_to_tray.20261212T000000.00000000",
            dataclasses.replace(synthetic_skill, source="older demo"),
        ),
        ("other.20261213T020000.2b3c4d5e", dataclasses.replace(synthetic_skill, name="other")),
    ):
        version = scratch.save(skill)
        shutil.copytree(version, root / ".store" / entry)
        meta = json.loads((root / ".store" / entry / "skill.json").read_text())
        meta["version"] = 1
        (root / ".store" / entry / "skill.json").write_text(json.dumps(meta))
    os.symlink(".store/" + current, root / "cube_to_tray")
    os.symlink(".store/other.20261213T020000.2b3c4d5e", root / "other")
    (root / ".store" / ".tmp-0123abcd").mkdir()  # an interrupted write of the first layout
    (root / "demo.csv").write_text("t\n")  # not the knowledge base's: left alone
    comp_store = root / "composites" / ".store" / "tidy.20261213T030000.3c4d5e6f"
    comp_store.mkdir(parents=True)
    (comp_store / "composite.json").write_text(json.dumps(composite_record("tidy", current)))
    (comp_store / "facts.lp").write_text("scene_object(cube,1).\n")
    os.symlink(".store/tidy.20261213T030000.3c4d5e6f", root / "composites" / "tidy")
    return root, current


def test_a_first_layout_knowledge_base_is_migrated_on_open_losing_nothing(
    synthetic_skill, tmp_path
):
    root, _ = _legacy_kb(synthetic_skill, tmp_path)
    kb = KnowledgeBase(root)
    assert links(root) == [] and leftovers(root) == []
    assert not (root / ".store").exists() and not (root / ".legacy-composites").exists()
    assert sorted(p.name for p in root.iterdir()) == [".lock", "composites", "demo.csv", "skills"]
    assert kb.names() == ["cube_to_tray", "other"]
    history = kb.history("cube_to_tray")
    assert [(v.version, v.source, v.current) for v in history] == [
        ("v0001-20261212T000000-00000000", "older demo", False),
        ("v0002-20261213T014501-1a2b3c4d", synthetic_skill.source, True),
    ]
    assert kb.load("cube_to_tray").states == synthetic_skill.states
    assert kb.load("other").name == "other"
    record, facts = kb.load_composite("tidy")
    assert record["components"][0]["skill_version"] == kb.version("cube_to_tray")
    assert facts == "scene_object(cube,1).\n"
    assert kb.composite_names() == ["tidy"]
    # Opening again changes nothing.
    assert KnowledgeBase(root).history("cube_to_tray") == history


@pytest.mark.parametrize("where", ["unlink:other", "rmtree:other.", "unlink:tidy", "rmtree:tidy."])
def test_an_interrupted_migration_is_finished_on_the_next_open(
    synthetic_skill, tmp_path, monkeypatch, where
):
    root, _ = _legacy_kb(synthetic_skill, tmp_path)
    call, _, marker = where.partition(":")
    module = os if call == "unlink" else shutil
    real = getattr(module, call)

    def crash(path, *args, **kwargs):
        if Path(path).name.startswith(marker):
            raise KeyboardInterrupt("power cut")
        return real(path, *args, **kwargs)

    monkeypatch.setattr(module, call, crash)
    with pytest.raises(KeyboardInterrupt):
        KnowledgeBase(root)
    monkeypatch.undo()
    kb = KnowledgeBase(root)
    assert links(root) == [] and leftovers(root) == []
    assert sorted(p.name for p in root.iterdir()) == [".lock", "composites", "demo.csv", "skills"]
    assert kb.names() == ["cube_to_tray", "other"] and kb.composite_names() == ["tidy"]
    assert [v.number for v in kb.history("other")] == [1]
    assert len(kb.history("cube_to_tray")) == 2 and len(kb.history("tidy")) == 1
    assert kb.load_composite("tidy")[0]["components"][0]["skill_version"] == kb.version(
        "cube_to_tray"
    )


def test_corrupt_and_newer_skills_get_clear_errors(synthetic_skill, tmp_path):
    kb = KnowledgeBase(tmp_path)
    path = kb.save(synthetic_skill)
    meta = json.loads((path / "skill.json").read_text())
    meta["version"] = 99
    (path / "skill.json").write_text(json.dumps(meta))
    with pytest.raises(KnowledgeBaseError, match="newer CoBT.*version 99"):
        kb.load("cube_to_tray")
    (path / "skill.json").write_text("{not json")
    with pytest.raises(KnowledgeBaseError, match="corrupt"):
        kb.load("cube_to_tray")
    (path.parent / "current").write_text("../../elsewhere\n")
    with pytest.raises(KnowledgeBaseError, match="corrupt.*not a version id"):
        kb.load("cube_to_tray")


def test_unknown_skill_lists_the_stored_ones_and_delete_removes_the_history(
    synthetic_skill, tmp_path
):
    kb = KnowledgeBase(tmp_path)
    kb.save(synthetic_skill)
    kb.save(synthetic_skill)
    with pytest.raises(SkillNotFoundError, match="no skill 'nope'.*stored skills: cube_to_tray"):
        kb.load("nope")
    kb.delete("cube_to_tray")
    assert kb.names() == []
    assert not (tmp_path / "skills" / "cube_to_tray").exists() and leftovers(tmp_path) == []
    with pytest.raises(SkillNotFoundError, match="no skill 'cube_to_tray'"):
        kb.delete("cube_to_tray")


def test_opening_a_missing_knowledge_base_creates_nothing(tmp_path):
    kb = KnowledgeBase(tmp_path / "kb")
    assert kb.names() == [] and kb.composite_names() == []
    assert not (tmp_path / "kb").exists()


def test_a_damaged_pointer_can_be_repaired_by_a_rollback(synthetic_skill, tmp_path):
    kb = KnowledgeBase(tmp_path)
    first = kb.save(synthetic_skill)
    (first.parent / "current").write_text("garbage\n")
    with pytest.raises(KnowledgeBaseError, match="not a version id"):
        kb.load("cube_to_tray")
    assert [(v.version, v.current) for v in kb.history("cube_to_tray")] == [(first.name, False)]
    kb.rollback("cube_to_tray", first.name)
    assert kb.load("cube_to_tray").states == synthetic_skill.states
