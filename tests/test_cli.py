import json

import pytest
from synthetic import pick_place

from cobt.cli import main


@pytest.fixture(scope="module")
def demo_csv(tmp_path_factory):
    path = tmp_path_factory.mktemp("demo") / "demo.csv"
    pick_place(seed=7, realistic=True).write_csv(path)
    return path


def test_learn_json_on_recorder_like_data_gives_the_five_action_table(demo_csv, tmp_path, capsys):
    assert main(["learn", str(demo_csv), "--name", "p", "--kb", str(tmp_path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) >= {
        "skill",
        "target",
        "goal",
        "n_samples",
        "boundaries",
        "states",
        "actions",
        "conflicts",
        "timing_s",
    }
    assert (out["target"], out["goal"]) == ("cube", "tray")
    assert [(a["pre"], a["eff"]) for a in out["actions"]] == [
        ({"e": "not_near"}, {"e": "near"}),
        ({"e": "near"}, {"g": "close", "e": "near"}),
        ({"g": "close", "e": "near"}, {"o": "on_goal", "e": "near"}),
        ({"g": "close", "o": "on_goal", "e": "near"}, {"g": "open", "o": "on_goal"}),
        ({"g": "open", "o": "on_goal", "e": "near"}, {"o": "on_goal", "e": "not_near"}),
    ]
    assert out["states"][0] == {"g": None, "o": None, "e": "not_near"}
    assert out["conflicts"] == []
    assert len(out["boundaries"]) == 6 and out["boundaries"] == sorted(out["boundaries"])


def test_bad_csv_is_a_specific_error_and_stores_nothing(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("t,ee_x\n0,1\n")
    assert main(["learn", str(bad), "--name", "p", "--kb", str(tmp_path / "kb")]) == 2
    err = capsys.readouterr().err
    assert "missing column" in err and "ee_y" in err
    assert not (tmp_path / "kb").exists()


def test_show_prints_table_and_tree(demo_csv, tmp_path, capsys):
    main(["learn", str(demo_csv), "--name", "p", "--kb", str(tmp_path)])
    capsys.readouterr()
    assert main(["show", "p", "--kb", str(tmp_path), "--xml", str(tmp_path / "p.xml")]) == 0
    out = capsys.readouterr().out
    assert "1 reach" in out and "5 retreat" in out and "Action 3 transport" in out
    assert (tmp_path / "p.xml").read_text().startswith("<?xml")


def test_unknown_skill_and_bad_flags(tmp_path, capsys):
    assert main(["show", "ghost", "--kb", str(tmp_path)]) == 2
    assert "no skill 'ghost'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["run", "ghost", "--trials", "0"])
    assert "must be at least 1" in capsys.readouterr().err


def test_skills_history_rollback_and_delete_say_what_they_changed_and_where(
    synthetic_skill, tmp_path, capsys
):
    import dataclasses

    from cobt.knowledge_base import KnowledgeBase

    kb = KnowledgeBase(tmp_path)
    first = kb.save(dataclasses.replace(synthetic_skill, source="first demo"))
    second = kb.save(dataclasses.replace(synthetic_skill, source="second demo"))
    assert main(["skills", "--history", "cube_to_tray", "--kb", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "2 version(s)" in out and f"*  {second.name}" in out and "first demo" in out
    assert main(["skills", "--rollback", "cube_to_tray", first.name, "--kb", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert f"now {first.name} (was {second.name}) -> {first}" in out
    assert kb.load("cube_to_tray").source == "first demo"
    assert main(["skills", "--rollback", "cube_to_tray", "v0009", "--kb", str(tmp_path)]) == 2
    assert (
        f"no version 'v0009'; stored versions: {first.name}, {second.name}"
        in capsys.readouterr().err
    )
    assert main(["skills", "--delete", "cube_to_tray", "--kb", str(tmp_path)]) == 0
    assert (
        f"2 stored version(s): removed {tmp_path / 'skills' / 'cube_to_tray'}"
        in capsys.readouterr().out
    )
    assert kb.names() == []


def test_demo_records_learns_shows_and_runs_as_make_demo_does(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path / "out"), "--trials", "1"]) == 0
    out = capsys.readouterr().out
    assert "5 actions" in out and "Action 5 retreat" in out
    assert out.count("1/1 succeeded") == 2
    assert (tmp_path / "out" / "cube_to_tray.xml").is_file()
