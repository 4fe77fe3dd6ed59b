import numpy as np
import pytest
from synthetic import pick_place

from cobt.demonstration import gripper_events
from cobt.errors import GroundingError
from cobt.geometry import Pose
from cobt.grounding import GroundedState, assign_roles, ground_samples, make_grounder


@pytest.fixture(scope="module")
def demo():
    return pick_place(seed=4)


def test_gripper_signal_is_split_into_close_then_open_events(demo):
    ev = gripper_events(demo.gripper)
    assert ev.values == ("close", "open")
    assert 0.1 < ev.threshold_ < 0.4
    assert ev.state_at(0) is None
    assert ev.state_at(int(ev.indices[0]) + 1) == "close"
    assert ev.state_at(demo.n_samples - 1) == "open"


def test_carried_object_is_the_target_and_the_one_it_ends_near_is_the_goal(demo):
    roles = assign_roles(demo, gripper_events(demo.gripper))
    assert (roles.target, roles.goal) == ("cube", "tray")


def test_explicit_roles_are_checked(demo):
    ev = gripper_events(demo.gripper)
    with pytest.raises(GroundingError, match="'mug' is not in the demonstration.*cube, tray"):
        assign_roles(demo, ev, target="mug")
    with pytest.raises(GroundingError, match="both 'cube'"):
        assign_roles(demo, ev, target="cube", goal="cube")


def test_states_at_start_and_end_of_a_pick_place(demo):
    ev = gripper_events(demo.gripper)
    gr = make_grounder(demo, assign_roles(demo, ev), ev)
    first, last = ground_samples(demo, gr, ev, [0, demo.n_samples - 1])
    assert first == GroundedState(None, None, "not_near")
    assert last == GroundedState("open", "on_goal", "not_near")


def test_near_means_a_threshold_closer_to_the_goal_than_at_the_start(demo):
    ev = gripper_events(demo.gripper)
    gr = make_grounder(demo, assign_roles(demo, ev), ev)
    tray = Pose.of([0.5, 0.2, 0.0])
    goal = gr.goal_position(tray)
    start = 0.4
    toward = goal + np.array([0.0, -0.3, 0.0])  # 30 cm away: 10 cm closer than the start
    assert gr.ground("close", toward, toward, tray, start).o == "near"
    assert gr.ground("close", toward, toward, tray, 0.32).o is None
    assert gr.ground("close", goal, goal, tray, start).o == "on_goal"
    assert gr.ground("open", goal + [0, 0, 0.2], goal, tray, start).e == "not_near"
