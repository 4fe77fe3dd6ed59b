"""Record → learn → run, with the simulated hand-guiding demonstrator (design §2, §3, §10)."""

import numpy as np
import pytest
from synthetic import PICK_PLACE_TABLE

from cobt import pipeline
from cobt.cli import main
from cobt.demonstration import from_arrays, read_csv
from cobt.sim.recorder import record, write_csv
from cobt.sim.trial import run_trial


def _table(skill):
    return [(a.pre, a.eff) for a in skill.actions]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "demo.csv"
    write_csv(record("pick_place", seed=0), path)
    return path


@pytest.mark.parametrize("seed", range(3))
def test_recorded_pick_place_gives_the_five_action_table(seed):
    rec = record("pick_place", seed=seed)
    demo = from_arrays(rec.t, rec.ee, rec.gripper, rec.objects, source=f"record:{seed}")
    skill = pipeline.learn(demo, "p")
    assert _table(skill) == PICK_PLACE_TABLE, [str(s) for s in skill.states]
    assert not skill.conflicts


def test_recorder_like_corruption_keeps_the_table(recorded):
    """Timestamp jitter (repeats, 11 ms gaps), noisier tracking: what a real recorder delivers."""
    demo = read_csv(recorded)
    rng = np.random.default_rng(1)
    n = demo.n_samples
    t = demo.t + rng.uniform(0, 0.004, n)
    t[::613] += 0.011
    t = np.maximum.accumulate(t)
    rep = rng.random(n) < 0.03
    t[1:][rep[1:]] = t[:-1][rep[1:]]
    objects = {
        o.name: np.hstack([o.positions + rng.normal(0, 1e-3, o.positions.shape), o.quaternions])
        for o in demo.objects
    }
    noisy = from_arrays(
        t,
        np.hstack([demo.ee_positions, demo.ee_quaternions]),
        demo.gripper * 0.8 + 0.1,
        objects,
        source="noisy",
    )
    naive = np.linalg.norm(np.diff(noisy.ee_positions, axis=0), axis=1) / np.maximum(
        np.diff(noisy.t), 1e-6
    )
    assert naive.max() > 10  # speed spikes of design §2 under naive differencing
    assert _table(pipeline.learn(noisy, "p")) == PICK_PLACE_TABLE


def test_record_learn_run_succeeds_from_new_start_poses(recorded, tmp_path, capsys):
    assert main(["learn", str(recorded), "--name", "cube_to_tray", "--kb", str(tmp_path)]) == 0
    assert (
        main(["run", "cube_to_tray", "--kb", str(tmp_path), "--trials", "2", "--seed", "40"]) == 0
    )
    out = capsys.readouterr().out
    assert "2/2 succeeded" in out
    from cobt.knowledge_base import KnowledgeBase

    skill = KnowledgeBase(tmp_path).load("cube_to_tray")
    assert run_trial(skill, "pick_place", 41, reverse=True).success
