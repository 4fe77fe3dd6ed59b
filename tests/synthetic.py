"""Synthetic demonstrations with known structure, for tests that need no simulator.

A pick-and-place as a hand-guiding person would record it, with what a real recorder adds
(design §2): ~500 Hz with timestamp jitter and repeated stamps, hand tremor, noisy object tracking.
"""

from __future__ import annotations

import numpy as np

from cobt.demonstration import Demonstration, from_arrays
from cobt.sim.tables import FIVE_ACTIONS, SIX_ACTIONS, conditions_of

DOWN = np.array([0.0, 1.0, 0.0, 0.0])  # tool pointing down (180° about x)

# The five actions' (pre, eff) of a pick-and-place (design §4), learned from any of its recordings.
PICK_PLACE_TABLE = conditions_of(FIVE_ACTIONS)
# The states of a place with the extra o=near boundary (design §4: erasing, insert).
NEAR_GOAL_STATES = [
    "(_,_,not_near)",
    "(_,_,near)",
    "(close,_,near)",
    "(close,near,near)",
    "(close,on_goal,near)",
    "(open,on_goal,near)",
    "(open,on_goal,not_near)",
]
# The actions between those states: the extra boundary splits off a place.
NEAR_GOAL_LABELS = [label for label, _, _ in SIX_ACTIONS]


def _min_jerk(n: int) -> np.ndarray:
    s = np.linspace(0.0, 1.0, n)
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def pick_place(
    seed: int = 0,
    realistic: bool = True,
    cube=(0.45, -0.2),
    tray=(0.5, 0.2),
    extra_pause_in_transport: bool = False,
    tempo: float = 1.0,
) -> Demonstration:
    """A pick-and-place demonstration: idle, reach, grasp (pause, gripper closes), transport,
    release (pause, gripper opens), retreat, idle. 500 Hz nominal. ``tempo`` > 1 moves faster
    (each motion takes 1/tempo of its time; the pauses are unchanged)."""
    rng = np.random.default_rng(seed)
    hz = 500.0
    cube0 = np.array([cube[0], cube[1], 0.02])
    tray_pos = np.array([tray[0], tray[1], 0.005])
    home = np.array([0.35, 0.0, 0.30])
    place = tray_pos + np.array([0.0, 0.0, 0.025])
    ee_path, grip_path = [], []

    def hold(p, seconds, g0, g1=None):
        n = int(seconds * hz)
        ee_path.append(np.repeat(p[None], n, axis=0))
        if g1 is None:
            grip_path.append(np.full(n, g0))
        else:
            ramp = np.clip((np.arange(n) - n * 0.3) / (0.5 * hz), 0, 1)
            grip_path.append(g0 + (g1 - g0) * ramp)

    def move(a, b, seconds, g, lift=0.0):
        n = int(seconds / tempo * hz)
        s = _min_jerk(n)[:, None]
        p = a + (b - a) * s
        p[:, 2] += lift * np.sin(np.pi * s[:, 0])
        ee_path.append(p)
        grip_path.append(np.full(n, g))

    closed = 0.5
    hold(home, 1.0 + rng.uniform(0, 0.5), 0.0)
    move(home, cube0, 2.5 + rng.uniform(0, 1), 0.0)
    hold(cube0, 1.6 + rng.uniform(0, 0.4), 0.0, closed)
    if extra_pause_in_transport:
        mid = (cube0 + place) / 2 + np.array([0, 0, 0.12])
        move(cube0, mid, 1.5, closed)
        hold(mid, 1.0, closed)
        move(mid, place, 1.5, closed)
    else:
        move(cube0, place, 3.0 + rng.uniform(0, 1), closed, lift=0.15)
    hold(place, 1.6 + rng.uniform(0, 0.4), closed, 0.0)
    move(place, place + np.array([0, 0, 0.15]), 1.5 + rng.uniform(0, 0.5), 0.0)
    hold(place + np.array([0, 0, 0.15]), 1.0, 0.0)
    ee = np.vstack(ee_path)
    grip = np.concatenate(grip_path)
    n = ee.shape[0]
    t = np.arange(n) / hz
    # The cube moves with the end effector while the gripper holds it.
    held = grip > closed * 0.9
    start = int(np.argmax(held))
    stop = n - int(np.argmax(held[::-1]))
    cube_p = np.repeat(cube0[None], n, axis=0)
    cube_p[start:stop] = ee[start:stop]
    cube_p[stop:] = ee[stop - 1]
    if realistic:
        t = t + rng.uniform(0, 0.004, n)
        t = np.maximum.accumulate(t)
        dup = rng.random(n) < 0.02
        t[1:][dup[1:]] = t[:-1][dup[1:]]
        t[::997] += 0.011  # occasional late samples
        t = np.maximum.accumulate(t)
        tremor = np.cumsum(rng.normal(0, 1e-4, (n, 3)), axis=0)
        tremor -= np.convolve(tremor[:, 0], np.ones(250) / 250, "same")[:, None] * 0
        tremor = (
            tremor
            - np.array([np.convolve(tremor[:, i], np.ones(500) / 500, "same") for i in range(3)]).T
        )
        ee = ee + np.clip(tremor, -0.002, 0.002)
        cube_p = cube_p + rng.normal(0, 5e-4, cube_p.shape)
    quat = np.repeat(DOWN[None], n, axis=0)
    cube_q = np.repeat(np.array([[1.0, 0, 0, 0]]), n, axis=0)
    tray_arr = np.hstack([np.repeat(tray_pos[None], n, axis=0), cube_q])
    if realistic:
        tray_arr[:, :3] += rng.normal(0, 5e-4, (n, 3))
    return from_arrays(
        t,
        np.hstack([ee, quat]),
        grip,
        {"cube": np.hstack([cube_p, cube_q]), "tray": tray_arr},
        source=f"synthetic:{seed}",
    )


def along_x(speed: np.ndarray, hz: float = 500.0, seed: int = 0) -> Demonstration:
    """An end effector moving along +x at ``speed`` (m/s, one value per sample at ``hz``), with
    0.2 mm of tracking noise, the gripper open and a box carried along (a demonstration moves an
    object)."""
    rng = np.random.default_rng(seed)
    n = speed.shape[0]
    x = 0.3 + np.cumsum(speed) / hz
    pos = np.column_stack([x, np.zeros(n), np.full(n, 0.2)]) + rng.normal(0, 2e-4, (n, 3))
    quat = np.tile(DOWN, (n, 1))
    box = np.hstack([pos - [0.0, 0.0, 0.05], np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))])
    return from_arrays(np.arange(n) / hz, np.hstack([pos, quat]), np.zeros(n), {"box": box})


def slow_down_speed(
    peak: float = 0.3, slow: float = 0.045, hz: float = 500.0
) -> tuple[np.ndarray, tuple[float, float]]:
    """Speed (m/s per sample at ``hz``) of a hand that rests 1 s, makes a bell of ``peak`` m/s,
    slows to ``slow`` m/s for about a second without stopping, makes another bell and rests
    again; and the slow phase's (start, end) s, where the bells have fallen to ``slow``."""
    t = np.arange(int(7.0 * hz)) / hz

    def bell(start: float, end: float) -> np.ndarray:
        tau = np.clip((t - start) / (end - start), 0.0, 1.0)
        return peak * 16 * tau**2 * (1 - tau) ** 2  # peaks at ``peak`` half way

    def step(at: float, ramp: float = 0.3) -> np.ndarray:
        s = np.clip((t - at) / ramp, 0.0, 1.0)
        return 3 * s**2 - 2 * s**3

    plateau = slow * (step(2.2) - step(3.6))
    speed = bell(1.0, 2.8) + plateau + bell(3.3, 5.5)
    inside = (t > 2.0) & (t < 4.0)
    low = t[inside][speed[inside] <= 1.01 * slow]
    return speed, (float(low[0]), float(low[-1]))


# A goal scene of the pick-and-place objects (format "cobt-scene"): the cube on the tray.
GOAL_SCENE = {
    "format": "cobt-scene",
    "version": 1,
    "objects": {
        "cube": {"position": [0.5, 0.1, 0.02], "quaternion": [1, 0, 0, 0]},
        "tray": {"position": [0.5, 0.1, 0.005], "quaternion": [1, 0, 0, 0]},
    },
}
