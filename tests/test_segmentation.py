import json

import numpy as np
import pytest
from synthetic import along_x, pick_place, slow_down_speed

from cobt.demonstration import from_arrays
from cobt.errors import SegmentationError
from cobt.segmentation import Candidate, segment, select_boundaries, speed_profile


def _step_signal(levels, seconds, hz=500.0, seed=0):
    """An end effector moving along x at constant speeds: known change points at the level steps."""
    rng = np.random.default_rng(seed)
    speeds = np.concatenate([np.full(int(s * hz), v) for v, s in zip(levels, seconds, strict=True)])
    n = speeds.shape[0]
    t = np.arange(n) / hz
    x = np.cumsum(speeds) / hz
    pos = np.column_stack([0.3 + x, np.zeros(n), np.full(n, 0.2)]) + rng.normal(0, 2e-4, (n, 3))
    quat = np.tile([0.0, 1.0, 0.0, 0.0], (n, 1))
    obj = np.hstack(
        [np.column_stack([0.3 + x, np.zeros(n), np.full(n, 0.2)]), np.tile([1.0, 0, 0, 0], (n, 1))]
    )
    return from_arrays(t, np.hstack([pos, quat]), np.zeros(n), {"box": obj})


def test_motion_onsets_and_offsets_are_found_at_known_change_points():
    demo = _step_signal([0.0, 0.3, 0.0, 0.2, 0.0], [1.0, 2.0, 1.5, 2.0, 1.0])
    seg = segment(demo)
    times = [c.time for c in seg.candidates]
    kinds = [c.kind for c in seg.candidates]
    assert kinds == ["onset", "offset", "onset", "offset"]
    # A step in speed is smoothed over ~0.1 s on the grid; boundaries land within 0.2 s of it.
    assert np.allclose(times, [1.0, 3.0, 4.5, 6.5], atol=0.2)


def test_speed_ignores_timestamp_jitter_spikes():
    demo = pick_place(seed=2, realistic=True)
    naive = np.linalg.norm(np.diff(demo.ee_positions, axis=0), axis=1) / np.maximum(
        np.diff(demo.t), 1e-6
    )
    prof = speed_profile(demo)
    assert naive.max() > 5.0  # the recorder-like data has the spikes of design §2
    assert prof.speed.max() < 1.0


def test_pick_place_gives_five_motion_segments():
    demo = pick_place(seed=3)
    seg = segment(demo)
    assert [c.kind for c in seg.candidates] == ["onset", "offset"] * 3


def test_pause_inside_motion_is_not_an_action():
    cands = tuple(
        Candidate(i * 10, float(i), k) for i, k in enumerate(["onset", "offset", "onset", "offset"])
    )
    same = ["a", "a", "a", "b"]
    assert select_boundaries(cands, same) == [0, 3]


def test_boundary_sits_at_the_motion_stop_not_a_mid_motion_state_change():
    cands = (
        Candidate(0, 0.0, "onset"),
        Candidate(5, 0.5, "state"),
        Candidate(9, 0.9, "offset"),
        Candidate(20, 2.0, "onset"),
        Candidate(30, 3.0, "offset"),
    )
    states = ["s0", "s1", "s1", "s2", "s3"]
    assert select_boundaries(cands, states) == [0, 2, 3, 4]


def test_still_end_effector_is_a_segmentation_error():
    n = 1500
    t = np.arange(n) / 500.0
    ee = np.tile([0.4, 0.0, 0.2, 0.0, 1.0, 0.0, 0.0], (n, 1))
    box = np.tile([0.5, 0.0, 0.02, 1.0, 0.0, 0.0, 0.0], (n, 1))
    box[:, 1] = np.linspace(0, 0.2, n)  # pushed by someone else
    demo = from_arrays(t, ee, np.zeros(n), {"box": box})
    with pytest.raises(SegmentationError, match="never moves"):
        segment(demo)


def test_a_slow_down_without_a_stop_is_a_boundary_that_the_change_points_find():
    speed, (slow_from, slow_to) = slow_down_speed(peak=0.3, slow=0.045)
    assert speed[750:2500].min() > 0.02  # between the bells (1.5–5 s), the hand never stops
    demo = along_x(speed)
    seg = segment(demo)
    kinds = [c.kind for c in seg.candidates]
    assert kinds == ["onset", "slow", "resume", "offset"]
    slow, resume = seg.candidates[1:3]
    assert slow_from - 0.3 < slow.time < slow_from + 0.1
    assert slow_to - 0.1 < resume.time < slow_to + 0.3
    # Without the detector's change points there is no slow-down: the detector decides.
    alone = segment(demo, change_points=lambda v, penalty, min_size: [v.shape[0]])
    assert "slow" not in [c.kind for c in alone.candidates]


def test_a_slow_down_to_half_the_peak_is_no_boundary():
    speed, _ = slow_down_speed(peak=0.3, slow=0.15)
    assert [c.kind for c in segment(along_x(speed)).candidates] == ["onset", "offset"]


def _with_idle(demo, before_s, after_s, seed=0):
    """``demo`` with the hand resting (tremor 0.2 mm, tracker noise 0.5 mm) ``before_s`` seconds
    before its first sample and ``after_s`` after its last, at its own sample rate."""
    rng = np.random.default_rng(seed)
    step = float(np.median(np.diff(demo.t)))
    nb, na = int(before_s / step), int(after_s / step)

    def pad(first, last):
        return np.vstack([np.repeat(first[None], nb, 0), last, np.repeat(last[-1][None], na, 0)])

    t = np.concatenate(
        [
            demo.t[0] - step * np.arange(nb, 0, -1),
            demo.t,
            demo.t[-1] + step * np.arange(1, na + 1),
        ]
    )
    n = t.shape[0]
    ee = pad(demo.ee_positions[0], demo.ee_positions)
    ee[:nb] += rng.normal(0, 2e-4, (nb, 3))
    ee[n - na :] += rng.normal(0, 2e-4, (na, 3))
    quat = pad(demo.ee_quaternions[0], demo.ee_quaternions)
    grip = np.concatenate(
        [np.full(nb, demo.gripper[0]), demo.gripper, np.full(na, demo.gripper[-1])]
    )
    objects = {}
    for o in demo.objects:
        p = pad(o.positions[0], o.positions)
        p[:nb] += rng.normal(0, 5e-4, (nb, 3))
        p[n - na :] += rng.normal(0, 5e-4, (na, 3))
        objects[o.name] = np.hstack([p, pad(o.quaternions[0], o.quaternions)])
    return from_arrays(t - t[0], np.hstack([ee, quat]), grip, objects)


@pytest.mark.parametrize(("before_s", "after_s"), [(590, 0), (0, 590), (300, 290), (60, 0)])
def test_a_short_motion_in_a_long_idle_recording_gives_the_same_boundaries(before_s, after_s):
    demo = pick_place(0)
    base = segment(demo)
    idle = _with_idle(demo, before_s, after_s)
    seg = segment(idle)
    assert [c.kind for c in seg.candidates] == [c.kind for c in base.candidates]
    times = [c.time - before_s for c in seg.candidates]
    assert np.allclose(times, [c.time for c in base.candidates], atol=0.2)
    assert seg.motion_level_ == pytest.approx(base.motion_level_, rel=0.05)
    assert len(seg.gripper_events.indices) == len(base.gripper_events.indices)


def test_a_ten_minute_recording_of_a_resting_hand_still_never_moves():
    n = 600 * 500
    rng = np.random.default_rng(0)
    t = np.arange(n) / 500.0
    ee = np.tile([0.4, 0.0, 0.2, 0.0, 1.0, 0.0, 0.0], (n, 1))
    ee[:, :3] += rng.normal(0, 2e-4, (n, 3))
    box = np.tile([0.5, 0.0, 0.02, 1.0, 0.0, 0.0, 0.0], (n, 1))
    box[:, 1] = np.linspace(0, 0.2, n)  # pushed by someone else
    with pytest.raises(SegmentationError, match="never moves"):
        segment(from_arrays(t, ee, np.zeros(n), {"box": box}))


def test_the_trace_rounds_as_python_does_to_the_bit():
    """trace.json's figures are rounded in numpy; halves and huge values are decided by
    Python's ``round``, so the file is what rounding each value in Python wrote."""
    from cobt.segmentation import _rounded

    rng = np.random.default_rng(5)
    halves = np.round(rng.uniform(-30, 30, 2000), 3) + 5e-4  # each a half at 3 digits
    x = np.concatenate([rng.uniform(-30, 30, 2000), halves, [1e18, -1e17, -1e-9, -0.0, 0.0]])
    for digits in (3, 4, 6):
        expected = [round(v, digits) + 0.0 for v in x.tolist()]
        assert json.dumps(_rounded(x, digits)) == json.dumps(expected)
