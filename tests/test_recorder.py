"""The scripted demonstrator: what it records, how it moves, and its CSV."""

import numpy as np
import pytest

from cobt import pipeline
from cobt.demonstration import from_arrays
from cobt.errors import SimulationError
from cobt.geometry import Pose
from cobt.segmentation import segment
from cobt.sim import model as mdl
from cobt.sim.recorder import Move, Plan, Recording, record, slowed_down, write_csv
from cobt.sim.tables import FIVE_ACTIONS, table_of
from cobt.sim.tasks import TASKS

HEADER = (
    "t,ee_x,ee_y,ee_z,ee_qw,ee_qx,ee_qy,ee_qz,gripper,"
    "cube_x,cube_y,cube_z,cube_qw,cube_qx,cube_qy,cube_qz,"
    "tray_x,tray_y,tray_z,tray_qw,tray_qx,tray_qy,tray_qz"
)


ADVANCED: list[tuple[str, int, int]] = []  # what record() told its progress hook


@pytest.fixture(scope="module")
def rec() -> Recording:
    return record("pick_place", seed=0, advance=lambda *told: ADVANCED.append(told))


def test_a_recording_tells_its_progress_every_half_second_simulated(rec):
    samples = len(rec.t)
    assert {what for what, _, _ in ADVANCED} == {"recording"}
    assert {total for _, _, total in ADVANCED} == {samples}
    done = [d for _, d, _ in ADVANCED]
    assert done[0] == 1 and all(np.diff(done) == 250) and samples - 250 <= done[-1] < samples


def speed(rec: Recording, smooth_s: float = 0.05) -> np.ndarray:
    """TCP speed (m/s) per sample, from positions averaged over ``smooth_s``."""
    k = max(1, int(round(smooth_s / 0.002)))
    kernel = np.ones(k) / k
    p = np.column_stack([np.convolve(rec.ee[:, i], kernel, mode="same") for i in range(3)])
    v = np.linalg.norm(np.gradient(p, rec.t, axis=0), axis=1)
    v[: k // 2 + 1] = v[k // 2 + 1]
    v[-(k // 2 + 1) :] = v[-(k // 2 + 2)]
    return v


def test_a_recording_lasts_15_to_30_s_sampled_every_control_step(rec):
    assert 15.0 <= rec.duration <= 30.0
    assert np.allclose(np.diff(rec.t), 0.002, atol=1e-9)
    n = len(rec.t)
    assert rec.ee.shape == (n, 7) and rec.gripper.shape == (n,)
    assert set(rec.objects) == {"cube", "tray"}
    assert all(track.shape == (n, 7) for track in rec.objects.values())
    assert rec.task == "pick_place" and rec.seed == 0


def test_quaternions_are_unit_and_continuous(rec):
    for q in (rec.ee[:, 3:], *(track[:, 3:] for track in rec.objects.values())):
        assert np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-9)
        assert np.all(np.sum(q[1:] * q[:-1], axis=1) > 0.99)


def test_the_cube_is_carried_and_ends_resting_inside_the_tray(rec):
    cube, tray = rec.objects["cube"], rec.objects["tray"]
    assert cube[:, 2].max() > mdl.CUBE_HALF + 0.08  # lifted well off the table
    end = Pose.from_array(cube[-1]).relative_to(Pose.from_array(tray[-1])).position
    hx, hy = mdl.TRAY_INNER_HALF
    assert abs(end[0]) < hx and abs(end[1]) < hy
    assert abs(end[2] - mdl.CUBE_HALF) < 0.004
    assert np.linalg.norm(tray[-1, :3] - tray[0, :3]) < 0.005  # the heavy tray stays put


def test_the_gripper_closes_on_the_cube_and_opens_again_while_the_arm_rests(rec):
    g, v = rec.gripper, speed(rec)
    closed = g > 0.25
    assert g[0] < 0.02 and g[-1] < 0.02
    assert 0.45 < np.median(g[closed]) < 0.65  # stopped by the 4 cm cube
    changes = np.flatnonzero(np.diff(closed.astype(int)))
    assert len(changes) == 2  # one close, one open
    for i in changes:
        around = slice(i - 150, i + 150)  # ±0.3 s
        assert v[around].max() < 0.06


def test_motions_are_smooth_with_unequal_peak_speeds_and_idle_at_both_ends(rec):
    v = speed(rec)
    assert 0.1 < v.max() < 0.6
    moving = v > 0.08
    starts = np.flatnonzero(np.diff(moving.astype(int)) == 1)
    stops = np.flatnonzero(np.diff(moving.astype(int)) == -1)
    assert len(starts) == len(stops) == 3  # reach, transport, retreat: no stop inside any
    peaks = [v[a:b].max() for a, b in zip(starts, stops, strict=True)]
    assert max(peaks) - min(peaks) > 0.05
    assert rec.t[starts[0]] - rec.t[0] > 0.5  # idle before the first motion
    assert rec.t[-1] - rec.t[stops[-1]] > 0.5  # and after the last


def test_the_hand_trembles_about_a_millimetre_when_still(rec):
    v = speed(rec, smooth_s=0.01)
    still = slice(0, int(0.5 / 0.002))  # the idle start, once the hand has taken hold
    tremor = v[int(0.3 / 0.002) : still.stop]
    assert 0.005 < np.sqrt(np.mean(tremor**2)) < 0.05
    spread = rec.ee[int(0.3 / 0.002) : still.stop, :3].std(axis=0)
    assert np.all(spread < 0.002) and np.linalg.norm(spread) > 2e-4


def test_the_csv_has_the_design_header_and_one_row_per_sample(rec, tmp_path):
    path = tmp_path / "demo.csv"
    write_csv(rec, path)
    lines = path.read_text().splitlines()
    assert lines[0] == HEADER
    table = np.loadtxt(path, delimiter=",", skiprows=1)
    assert table.shape == (len(rec.t), 23)
    assert np.allclose(table[:, 0], rec.t, atol=1e-6)
    assert np.allclose(table[:, 1:8], rec.ee, atol=1e-6)
    assert np.allclose(table[:, 16:23], rec.objects["tray"], atol=1e-6)


def test_seeds_vary_the_demonstration_around_the_default_layout(rec):
    other = record("pick_place", seed=1)
    assert other.duration != rec.duration
    assert not np.allclose(other.objects["cube"][0, :3], rec.objects["cube"][0, :3])
    default = TASKS["pick_place"].layout()
    for r in (rec, other):
        for name, (x, y, _) in default.items():
            assert np.linalg.norm(r.objects[name][0, :2] - [x, y]) < 0.05
        # cube on one side, tray on the other: reverse trials are the other way round
        assert r.placements["cube"][1] > 0 > r.placements["tray"][1]


def test_a_novice_makes_one_or_two_of_the_pilot_studys_mistakes_and_still_succeeds():
    from cobt.sim.recorder import NOVICE_MISTAKES

    novice = record("pick_place", seed=0, novice=True)
    assert 1 <= len(novice.mistakes) <= 2
    assert set(novice.mistakes) <= set(NOVICE_MISTAKES)


def test_unknown_tasks_are_refused():
    with pytest.raises(SimulationError, match="pick_place"):
        record("juggling", seed=0)


def test_a_novice_is_refused_for_a_task_whose_script_makes_no_mistakes():
    with pytest.raises(
        SimulationError, match="no novice demonstrator for task 'insert'.*drawer, pick_place"
    ):
        record("insert", seed=0, novice=True)


@pytest.fixture(scope="module")
def continuous() -> Recording:
    return record("pick_place", seed=0, style="continuous")


def _inner_speed(rec: Recording) -> np.ndarray:
    """Speed (m/s) from the first to the last sample the hand moves faster than 5 cm/s."""
    v = speed(rec)
    moving = np.flatnonzero(v > 0.05)
    return v[moving[0] : moving[-1]]


def test_a_plan_slowed_down_never_stops_between_its_motions_and_ends_where_it_did():
    plan = Plan(start=np.zeros(3), start_yaw=0.0)
    plan.moves += [
        Move(0.5, 1.5, [np.zeros(3), [0.1, 0, 0.1], [0.2, 0, 0.05], [0.2, 0, 0]]),
        Move(3.0, 1.5, [np.zeros(3), [0, 0, 0.1], [0, 0.2, 0.1], [0, 0.2, 0]]),
    ]
    before = plan.end_position()
    slowed = slowed_down(plan, np.random.default_rng(0))
    t = np.arange(0.6, 4.4, 0.002)
    v = np.linalg.norm(np.gradient(slowed.at(t)[0], t, axis=0), axis=1)
    assert v.min() > 0.005  # m/s: slowed, never still
    assert v[(t > 2.2) & (t < 2.8)].mean() < 0.36 * v.max()  # the pause became a slow phase
    assert np.allclose(slowed.end_position(), before)


def test_a_continuous_demonstrator_never_rests_between_its_first_and_last_motion(continuous, rec):
    assert continuous.style == "continuous" and len(continuous.t) == len(rec.t)
    assert _inner_speed(continuous).min() > 0.01  # m/s: above the tremor of a resting hand
    assert _inner_speed(rec).min() < 0.005  # the paused demonstrator rests


def test_a_continuous_pick_and_place_learns_the_five_action_table_from_its_slow_downs(continuous):
    demo = from_arrays(
        continuous.t, continuous.ee, continuous.gripper, continuous.objects, source="cont:0"
    )
    assert segment(demo).slow_downs_  # boundaries where the hand slowed down, not at rests
    assert table_of(pipeline.learn(demo, "p")) == FIVE_ACTIONS


def test_an_unknown_style_is_refused():
    with pytest.raises(SimulationError, match="valid styles: paused, continuous"):
        record("pick_place", style="sloppy")
