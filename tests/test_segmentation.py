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
