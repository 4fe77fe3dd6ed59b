"""Segmentation (design §3): where the end-effector's speed changes, an action starts or ends.

The translational speed is computed on a uniform time grid (robust to timestamp jitter and to the
speed spikes naive differencing gives) and ruptures' kernel change-point detection (linear kernel =
the l2 cost, in C) fits it with pieces of constant speed. The candidate boundaries are read from
those pieces:

- **rests**: pieces slower than a level derived from the signal are rest, the others motion; each
  motion's onset and offset is refined to where the speed leaves the rest band;
- **slow-downs**: a piece whose speed falls below SLOW_DOWN (0.4) of the lower of the peaks
  around it, but stays above SLOW_FLOOR (0.5) of the rest band, is a slow-down without a stop —
  a person slowing before a careful phase. Its candidates ('slow', 'resume') are the change
  points where the speed enters and leaves it (SLOW_EDGE: 0.3 of the way up to that peak); it is
  the detector's pieces that show a slow-down, without its change points none is found;
- a gripper event during continuous motion, far from any of these, adds a 'state' candidate.

Grounding then keeps only the candidates across which a state changes (:func:`select_boundaries`):
a slow-down inside a motion whose state does not change is no action.

The parameters, and why: the grid is GRID_HZ (50 Hz: 20 ms resolves a 0.5 s gripper closing and
keeps the detector fast); positions are smoothed over SMOOTHING_S (60 ms, above ~1 mm of hand
tremor); the penalty is 20 σ² ln M, σ the speed's noise from its median absolute first
difference (robust to the motions, so no task sets it) — low enough that a bell of speed is
fitted as a staircase of short pieces and a slow phase stands out as pieces of its own; pieces
last at least MIN_SEGMENT_S (0.16 s). The rest band is the 10th-percentile speed plus 8 % of the
span up to the 98th percentile. Slow-downs: 0.4 of the surrounding peak keeps out a bell's own
flat top (which never dips) and a slow-down to half the peak, which is no change of phase; the
floor of half the rest band keeps out rests, whose pieces lie below 0.35 of it (hand tremor,
smoothed) in the paused recordings of every simulated demonstrator at seeds 0 and 1, novices
included, while the continuous demonstrators' slow phases run at 10–25 % of the peak. Rests
longer than LONG_REST_S are not searched inside, and the motion level (the 98th-percentile
speed) and the noise σ are taken outside them, so that a long idle time before, between or after
the motions does not sink the motion level into the rest.

Long because it holds the whole of segmentation: the speed profile, the change-point detector
and its rest and slow-down rules, the candidates and the boundaries kept, and the trace the
segmentation figure is drawn from.
"""

from __future__ import annotations

import importlib.machinery
import importlib.util
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .demonstration import Demonstration, GripperEvents, edge_median, gripper_events
from .errors import SegmentationError

GRID_HZ = 50.0  # speed grid; 20 ms resolves 0.5 s gripper pauses and keeps ruptures fast
SMOOTHING_S = 0.06  # Gaussian sigma on positions before differencing (hand tremor is ~1 mm)
MIN_SEGMENT_S = 0.16
LONG_REST_S = 20.0  # change points are sought on either side of a rest this long, not across it
REST_BAND = 0.08  # of the span from the rest level up to the motion level: still resting below it
MOTION_WINDOW_S = 0.5  # a motion's speed holds for this long; a median over it ignores spikes
# A slow-down (see the module docstring for why these values): a piece of the detector's fit whose
# speed is below SLOW_DOWN of the lower of the peaks around it and above SLOW_FLOOR of the rest
# band; it spans the neighbouring pieces below SLOW_EDGE of the way from its speed up to that peak.
SLOW_DOWN = 0.4
SLOW_FLOOR = 0.5
SLOW_EDGE = 0.3


@dataclass(frozen=True)
class SpeedProfile:
    """Translational end-effector speed on a uniform grid: ``t`` (M,) s, ``speed`` (M,) m/s."""

    t: np.ndarray
    speed: np.ndarray


@dataclass(frozen=True)
class Candidate:
    """A candidate boundary: ``index`` into the demonstration's samples, ``time`` s, and ``kind``:
    'onset' (motion starts), 'offset' (motion stops), 'slow' (the speed drops into a slow-down),
    'resume' (it rises out of one), 'state' (a state change inside a motion)."""

    index: int
    time: float
    kind: str


@dataclass(frozen=True)
class Segmentation:
    """Candidate boundaries from the speed profile, in time order.

    ``rest_level_``/``motion_level_`` (m/s) are the fitted speed levels, ``threshold_`` the rest/motion
    split, ``penalty_`` the ruptures penalty used and ``change_points_`` ruptures' raw breakpoints
    (grid indices); ``slow_downs_`` the slow-downs found, (first, last) grid indices;
    ``gripper_events`` the gripper signal's two-level events, whose changes during
    continuous motion became 'state' candidates.
    """

    candidates: tuple[Candidate, ...]
    profile: SpeedProfile
    gripper_events: GripperEvents
    rest_level_: float
    motion_level_: float
    threshold_: float
    penalty_: float
    change_points_: tuple[int, ...]
    slow_downs_: tuple[tuple[int, int], ...] = ()


def speed_profile(demo: Demonstration, grid_hz: float = GRID_HZ) -> SpeedProfile:
    """Speed on a uniform grid: positions are interpolated over de-duplicated timestamps, smoothed
    and differenced — never differenced at the raw, jittering sample times."""
    t, first = np.unique(demo.t, return_index=True)
    counts = np.diff(np.append(first, demo.t.shape[0]))
    # Average samples that share a timestamp instead of keeping an arbitrary one.
    sums = np.add.reduceat(demo.ee_positions, first, axis=0)
    pos = sums / counts[:, None]
    grid = np.arange(t[0], t[-1], 1.0 / grid_hz)
    if grid.shape[0] < 8:
        raise SegmentationError(f"{demo.source}: too short to segment ({demo.duration:.2f} s)")
    g = np.column_stack([np.interp(grid, t, pos[:, i]) for i in range(3)])
    g = _gaussian_smooth(g, SMOOTHING_S * grid_hz)
    vel = np.gradient(g, 1.0 / grid_hz, axis=0)
    return SpeedProfile(grid, np.linalg.norm(vel, axis=1))


def _gaussian_smooth(x: np.ndarray, sigma: float) -> np.ndarray:
    """Each column of ``x`` (M, k) convolved with a normalised Gaussian of ``sigma`` samples cut
    at 4 sigma, the ends repeated: what ``scipy.ndimage.gaussian_filter1d(x, sigma, axis=0,
    mode="nearest")`` computes, without loading scipy.ndimage (a third of a ``cobt learn``
    process's imports)."""
    radius = int(4.0 * sigma + 0.5)
    if radius < 1:
        return x.copy()
    offsets = np.arange(-radius, radius + 1)
    kernel = np.exp(-0.5 * (offsets / sigma) ** 2)
    kernel /= kernel.sum()
    padded = np.concatenate([np.repeat(x[:1], radius, 0), x, np.repeat(x[-1:], radius, 0)])
    return np.column_stack(
        [np.convolve(padded[:, i], kernel, mode="valid") for i in range(x.shape[1])]
    )


ChangePoints = Callable[[np.ndarray, float, int], list[int]]
"""A change-point detector: (speed (M,) m/s, penalty, minimum segment length in grid samples) →
the grid indices where a piece ends, the last one M, as ruptures' ``predict`` returns them."""


def kernel_change_points(speed: np.ndarray, penalty: float, min_size: int) -> list[int]:
    """ruptures' kernel change-point detection with the linear kernel (the l2 cost, in C), as
    ``KernelCPD(kernel="linear", min_size=min_size).fit(speed).predict(pen=penalty)`` returns it."""
    path = _ekcpd().ekcpd_pelt_L2(np.ascontiguousarray(speed[:, None], float), penalty, min_size)
    ends, end = [], speed.shape[0]
    while end > 0:
        ends.append(int(end))
        end = path[end]
    return ends[::-1]


_EKCPD = "ruptures.detection._detection.ekcpd"


def _ekcpd():
    """ruptures' compiled kernel change-point module, the one KernelCPD calls. Loaded by itself:
    ``import ruptures`` imports every detector and cost of the package and with them
    scipy.stats, scipy.signal and scipy.spatial, which took most of a ``cobt learn`` process
    (seconds on a loaded machine) and none of which segmentation uses."""
    if _EKCPD in sys.modules:
        return sys.modules[_EKCPD]
    package = importlib.util.find_spec("ruptures")  # locates the package without running it
    if package is not None and package.origin is not None:
        folder = Path(package.origin).parent / "detection" / "_detection"
        for suffix in importlib.machinery.EXTENSION_SUFFIXES:
            spec = importlib.util.spec_from_file_location(_EKCPD, folder / f"ekcpd{suffix}")
            if (
                spec is not None
                and spec.loader is not None
                and (folder / f"ekcpd{suffix}").exists()
            ):
                module = importlib.util.module_from_spec(spec)
                spec.loader.exec_module(module)
                sys.modules[_EKCPD] = module
                return module
    return importlib.import_module(_EKCPD)  # another layout: through the package after all


def segment(
    demo: Demonstration,
    gripper_threshold: float | None = None,
    grid_hz: float = GRID_HZ,
    change_points: ChangePoints = kernel_change_points,
) -> Segmentation:
    """Candidate boundaries of ``demo``, from its speed on a ``grid_hz`` grid and the change
    points ``change_points`` finds there.

    The gripper's events (its signal split into two levels at ``gripper_threshold``, default
    midway between its levels) that fall inside a continuous motion with no onset or offset nearby
    become 'state' candidates. The continuous variables (o, e) are grounded only where the speed
    changes.
    """
    events = gripper_events(demo.gripper, gripper_threshold, demo.t)
    state_changes = events.indices
    prof = speed_profile(demo, grid_hz)
    v = prof.speed
    n = v.shape[0]
    rest = float(np.percentile(v, 10))
    # The motion level and the noise are the signal's outside its long rests: a percentile of the
    # whole time span falls into the rest when a short motion sits in a long idle recording.
    active = _outside_long_rests(v, rest, grid_hz)
    # Noise of the speed signal from the median absolute first difference: robust to the motions.
    steps = np.abs(np.diff(v))[active[1:] & active[:-1]]
    sigma = max(1.4826 * float(np.median(steps)) / np.sqrt(2.0), 1e-4)
    penalty = 2.0 * sigma**2 * np.log(n) * 10.0
    min_size = max(2, int(MIN_SEGMENT_S * grid_hz))
    peak = float(np.percentile(v[active], 98))
    rest_band = rest + REST_BAND * (peak - rest)
    bkps = [
        b
        for b in _between_long_rests(v, penalty, min_size, change_points, rest_band, grid_hz)
        if b < n
    ]

    if peak < 3.0 * max(rest, 1e-3) or peak < 0.02:
        raise SegmentationError(
            f"{demo.source}: the end effector never moves (speed {rest:.3f}–{peak:.3f} m/s)"
        )
    threshold = float(np.sqrt(max(rest, 1e-3) * peak))
    edges = [0, *bkps, n]
    moving = np.zeros(n, bool)
    means = np.array([v[a:b].mean() for a, b in zip(edges[:-1], edges[1:], strict=True)])
    for a, b, mean in zip(edges[:-1], edges[1:], means, strict=True):
        moving[a:b] = mean > threshold
    # A slow-down is no rest: the motion goes on through it, and its two ends are candidates.
    slow_downs = [(edges[i], edges[j + 1]) for i, j in _slow_downs(means, rest_band)]
    for a, b in slow_downs:
        moving[a:b] = True
    # The pieces' classification is coarse where ruptures staircases a ramp: refine each onset and
    # offset to where the speed leaves the rest band, searching outwards from the motion.
    runs = _runs(moving)
    if not runs:
        raise SegmentationError(f"{demo.source}: no motion found (threshold {threshold:.3f} m/s)")
    candidates: list[Candidate] = []
    for start, stop in runs:
        s = start
        while s > 0 and v[s - 1] > rest_band:
            s -= 1
        e = stop
        while e < n - 1 and v[e] > rest_band:
            e += 1
        candidates.append(_candidate(demo, prof.t[s], "onset"))
        candidates.append(_candidate(demo, prof.t[e], "offset"))
    for a, b in slow_downs:
        candidates.append(_candidate(demo, prof.t[a], "slow"))
        candidates.append(_candidate(demo, prof.t[min(b, n - 1)], "resume"))

    if state_changes is not None and len(state_changes):
        near_s = 0.5
        for idx in np.asarray(state_changes, int):
            tc = demo.t[idx]
            gi = min(int(np.searchsorted(prof.t, tc)), n - 1)
            if not moving[gi]:
                continue
            if any(abs(c.time - tc) < near_s for c in candidates):
                continue
            candidates.append(Candidate(int(idx), float(tc), "state"))
    candidates.sort(key=lambda c: (c.index, c.kind != "offset"))
    dedup: list[Candidate] = []
    for c in candidates:
        if dedup and c.index <= dedup[-1].index:
            continue
        dedup.append(c)
    return Segmentation(
        candidates=tuple(dedup),
        profile=prof,
        gripper_events=events,
        rest_level_=rest,
        motion_level_=peak,
        threshold_=threshold,
        penalty_=float(penalty),
        change_points_=tuple(int(b) for b in bkps),
        slow_downs_=tuple((int(a), int(b)) for a, b in slow_downs),
    )


def _slow_downs(means: np.ndarray, rest_band: float) -> list[tuple[int, int]]:
    """The slow-downs among the detector's pieces of mean speeds ``means`` (m/s), as (first,
    last) piece positions: around each piece faster than SLOW_FLOOR of ``rest_band`` (m/s) and
    slower than SLOW_DOWN
    of both peaks beside it — the fastest pieces before the nearest slower piece on either side,
    as a valley's depth is measured — the neighbouring pieces slower than SLOW_EDGE of the way up
    to the lower peak. Pieces within a single bell of speed never qualify: one of its sides has
    no higher piece."""
    found: list[tuple[int, int]] = []
    for j in range(1, len(means) - 1):
        level = means[j]
        if level <= SLOW_FLOOR * rest_band:
            continue
        sides = []
        for side in (means[:j][::-1], means[j + 1 :]):
            lower = np.flatnonzero(side < level)
            up_to = side[: lower[0] if lower.size else None]
            sides.append(float(up_to.max()) if up_to.size else 0.0)
        peak = min(sides)
        if level >= SLOW_DOWN * peak:
            continue
        edge = level + SLOW_EDGE * (peak - level)
        first, last = j, j
        while first > 0 and means[first - 1] <= edge:
            first -= 1
        while last < len(means) - 1 and means[last + 1] <= edge:
            last += 1
        if found and first <= found[-1][1]:
            found[-1] = (found[-1][0], max(last, found[-1][1]))
        else:
            found.append((first, last))
    return found


def _outside_long_rests(v: np.ndarray, rest: float, grid_hz: float) -> np.ndarray:
    """Mask (M,) of the grid samples of speed ``v`` (m/s) outside every rest longer than
    LONG_REST_S: what is left of the recording once its long rests, of any length, are cut out. A
    rest here lies below the rest band drawn up from ``rest`` (m/s) to the fastest speed held for
    MOTION_WINDOW_S (a median, so no single spike sets it), which, unlike a percentile, does not
    depend on how long the rests are. Where no rest is that long, or nothing moves, every sample
    is kept."""
    width = max(1, int(MOTION_WINDOW_S * grid_hz)) | 1
    held = float(np.max(edge_median(v, width)))
    band = rest + REST_BAND * (held - rest)
    active = np.ones(v.shape[0], bool)
    for a, b in _runs(v < band):
        if b + 1 - a > LONG_REST_S * grid_hz:
            active[a : b + 1] = False
    return active if active.any() else ~active


def _between_long_rests(
    v: np.ndarray,
    penalty: float,
    min_size: int,
    change_points: ChangePoints,
    rest_band: float,
    grid_hz: float,
) -> list[int]:
    """``change_points(v, penalty, min_size)``, with the inside of every rest (speed within
    ``rest_band``) longer than LONG_REST_S taken as one piece: the detector's cost grows with the
    square of the span since its last change point, so a long pause made segmentation quadratic
    in the recording's length. Each side of such a rest keeps LONG_REST_S / 2 of it for the
    detector; the rest piece between is no motion, so it adds no candidate. Where no rest is
    that long, nothing changes."""
    keep = int(LONG_REST_S * grid_hz / 2)
    skipped = [
        (a + keep, b + 1 - keep) for a, b in _runs(v < rest_band) if b + 1 - a >= 2 * keep + 1
    ]
    if not skipped:
        return change_points(v, penalty, min_size)
    found: list[int] = []
    start = 0
    for skip_from, skip_to in [*skipped, (v.shape[0], v.shape[0])]:
        if skip_from > start:
            found += [start + e for e in change_points(v[start:skip_from], penalty, min_size)]
        if skip_to > skip_from:
            found.append(skip_to)
        start = skip_to
    return found


def select_boundaries(candidates: tuple[Candidate, ...], states: list) -> list[int]:
    """Positions (into ``candidates``) of the boundaries kept: the first (motion starts), the last
    (motion ends), and every candidate across which a grounded state changes.

    Within a run of candidates that share one state, the boundary is placed at a motion onset or
    offset rather than at a mid-motion state change: boundaries sit where the speed changes.
    """
    if len(candidates) < 2:
        return list(range(len(candidates)))
    kept = [0]
    i = 1
    last = len(candidates) - 1
    while i <= last:
        if states[i] == states[kept[-1]]:
            i += 1
            continue
        j = i
        while j + 1 <= last and states[j + 1] == states[i]:
            j += 1
        run = list(range(i, j + 1))
        pick = next((k for k in run if candidates[k].kind != "state"), run[0])
        kept.append(pick)
        i = j + 1
    if kept[-1] != last and states[last] == states[kept[-1]]:
        # Idle after the last motion is part of no action: the last boundary is where motion ends.
        if candidates[kept[-1]].kind == "onset":
            kept[-1] = last
        elif len(kept) == 1:
            kept.append(last)
    return kept


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    idx = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(int), [0]])))
    return [(int(a), int(b) - 1) for a, b in zip(idx[::2], idx[1::2], strict=True)]


def _candidate(demo: Demonstration, time: float, kind: str) -> Candidate:
    idx = int(np.clip(np.searchsorted(demo.t, time), 0, demo.n_samples - 1))
    return Candidate(idx, float(demo.t[idx]), kind)


# --- the trace kept with a skill ----------------------------------------------------------------

TRACE_FORMAT = "cobt-segmentation-trace"
TRACE_VERSION = 1
MAX_TRACE_POINTS = 200_000  # a trace longer than this is refused on read (a day at the 50 Hz grid)


@dataclass(frozen=True)
class SegmentationTrace:
    """What the segmentation figure draws, kept with a skill so that it can be drawn where the
    demonstration file is not (another machine's planner, a moved or deleted file).

    Times are seconds from the demonstration's first sample. ``t`` (M,) the speed grid,
    ``speed`` (M,) m/s on it, ``gripper`` (M,) the gripper's closedness sampled at ``t``;
    ``threshold`` the rest/motion speed (m/s), ``gripper_threshold`` the gripper's two-level split;
    ``change_points`` (C,) the detector's change points, ``boundaries`` (K+1,) the kept ones;
    ``gripper_events`` how many open/close events the gripper made; ``n_samples`` and
    ``duration`` (s) of the demonstration. The grounded states are the skill's own (skill.json).
    """

    t: np.ndarray
    speed: np.ndarray
    gripper: np.ndarray
    threshold: float
    gripper_threshold: float
    change_points: np.ndarray
    boundaries: np.ndarray
    gripper_events: int
    n_samples: int
    duration: float

    def as_dict(self) -> dict:
        """The trace as JSON (``trace.json`` of a skill version): 1 ms, 0.1 mm/s, 1e-4 closedness."""

        r = _rounded
        return {
            "format": TRACE_FORMAT,
            "version": TRACE_VERSION,
            "n_samples": self.n_samples,
            "duration_s": round(self.duration, 6),
            "threshold_m_s": round(self.threshold, 6),
            "gripper_threshold": round(self.gripper_threshold, 6),
            "gripper_events": self.gripper_events,
            "change_points_s": r(self.change_points, 3),
            "boundaries_s": r(self.boundaries, 6),
            "t_s": r(self.t, 3),
            "speed_m_s": r(self.speed, 4),
            "gripper": r(self.gripper, 4),
        }

    @classmethod
    def from_dict(cls, d: object, where: str) -> SegmentationTrace:
        """A trace from untrusted JSON; :class:`SegmentationError` naming ``where`` and the key
        that is wrong."""

        def bad(what: str) -> SegmentationError:
            return SegmentationError(
                f"{where}: {what}; re-learn the skill, or remove the file to draw the figure "
                "from the demonstration file"
            )

        if not isinstance(d, dict):
            raise bad("not a JSON object")
        if d.get("format") != TRACE_FORMAT or d.get("version") != TRACE_VERSION:
            raise bad(
                f"format {d.get('format')!r} version {d.get('version')!r}, expected "
                f"{TRACE_FORMAT!r} version {TRACE_VERSION}"
            )

        def number(key: str) -> float:
            v = d.get(key)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
                raise bad(f"{key} is {v!r}, not a finite number")
            return float(v)

        def count(key: str) -> int:
            v = d.get(key)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise bad(f"{key} is {v!r}, not a count")
            return v

        def array(key: str, increasing: bool = False) -> np.ndarray:
            v = d.get(key)
            if not isinstance(v, list) or len(v) > MAX_TRACE_POINTS:
                raise bad(f"{key} is not a list of at most {MAX_TRACE_POINTS} numbers")
            if any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in v):
                raise bad(f"{key} holds something other than numbers")
            a = np.asarray(v, float)
            if not np.all(np.isfinite(a)):
                raise bad(f"{key} holds a number that is not finite")
            if increasing and np.any(np.diff(a) < 0):
                raise bad(f"{key} is not in time order")
            return a

        t, speed, gripper = array("t_s", True), array("speed_m_s"), array("gripper")
        if not (len(t) == len(speed) == len(gripper)) or len(t) < 2:
            raise bad(
                f"t_s, speed_m_s and gripper have {len(t)}, {len(speed)} and {len(gripper)} "
                "values; they need one each per grid time, at least 2"
            )
        return cls(
            t=t,
            speed=speed,
            gripper=gripper,
            threshold=number("threshold_m_s"),
            gripper_threshold=number("gripper_threshold"),
            change_points=array("change_points_s", True),
            boundaries=array("boundaries_s", True),
            gripper_events=count("gripper_events"),
            n_samples=count("n_samples"),
            duration=number("duration_s"),
        )


def segmentation_trace(
    demo: Demonstration, seg: Segmentation, boundaries: tuple[int, ...]
) -> SegmentationTrace:
    """The trace of ``demo`` as ``seg`` segmented it, with the kept ``boundaries`` (sample
    indices): the gripper is sampled on the speed grid, so the trace is small whatever the rate."""
    t0 = float(demo.t[0])
    grid = seg.profile.t
    t, first = np.unique(demo.t, return_index=True)
    return SegmentationTrace(
        t=grid - t0,
        speed=seg.profile.speed,
        gripper=np.interp(grid, t, demo.gripper[first]),
        threshold=float(seg.threshold_),
        gripper_threshold=float(seg.gripper_events.threshold_),
        change_points=np.asarray([grid[cp] - t0 for cp in seg.change_points_], float),
        boundaries=np.asarray([demo.t[b] - t0 for b in boundaries], float),
        gripper_events=len(seg.gripper_events.indices),
        n_samples=demo.n_samples,
        duration=demo.duration,
    )


def _rounded(x: np.ndarray, digits: int) -> list[float]:
    """``[round(v, digits) + 0.0 for v in x]`` (``+ 0.0``: no -0.0), to the bit, in numpy.
    ``np.round`` scales, rounds to an integer and scales back: the same float as Python's
    correctly rounded ``round`` but where the scaled value lies within rounding error of a
    half, which ``round`` decides again, as it does values too large to scale exactly."""
    x = np.asarray(x, float)
    scaled = x * 10.0**digits
    values = (np.round(x, digits) + 0.0).tolist()
    again = (np.abs(scaled - np.floor(scaled) - 0.5) < 1e-6) | ~(np.abs(scaled) < 2.0**52)
    for i in np.flatnonzero(again).tolist():
        values[i] = round(float(x[i]), digits) + 0.0
    return values
