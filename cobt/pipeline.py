"""Learning from one demonstration: the stages of design §1, called in order, nothing else.

demonstration → segmentation → grounding → conditions (ASP) → primitives → tree → knowledge base
"""

from __future__ import annotations

import dataclasses
import hashlib
import time
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from . import conditions, demonstration, explain, grounding, primitives, segmentation, tree
from .knowledge_base import KnowledgeBase, check_name
from .skill import AppliedRepair, LearnedAction, Skill

STATE_STRIDE_S = 0.02  # interior states are grounded every 20 ms (flip detection, candidates)


class _Timer:
    def __init__(self):
        self.timing: dict[str, float] = {}

    @contextmanager
    def stage(self, name: str):
        t0 = time.perf_counter()
        yield
        self.timing[name] = round(self.timing.get(name, 0.0) + time.perf_counter() - t0, 5)


def learn(
    demo: demonstration.Demonstration,
    name: str,
    target: str | None = None,
    goal: str | None = None,
    threshold: float = grounding.NEAR_THRESHOLD_M,
    gripper_threshold: float | None = None,
    timer: _Timer | None = None,
    repair: bool = False,
) -> Skill:
    """Learn a skill from a validated demonstration (nothing is stored here). With ``repair``,
    a conflicted demonstration gets the smallest repair the logic proposes (recorded in
    ``Skill.repairs``); without, its conflicts are only reported."""
    check_name(name)
    timer = timer or _Timer()
    with timer.stage("grounding"):
        events = grounding.gripper_events(demo.gripper, gripper_threshold)
        roles = grounding.assign_roles(demo, events, target, goal)
        grounder = grounding.make_grounder(demo, roles, events, threshold)
        dt = max(float(np.median(np.diff(demo.t))), 1e-4)
        stride = max(1, int(round(STATE_STRIDE_S / dt)))
    with timer.stage("segmentation"):
        # A gripper event during continuous motion (no pause around it) splits the motion there.
        seg = segmentation.segment(demo, events.indices)
    with timer.stage("grounding"):
        cand_states = grounding.ground_samples(demo, grounder, events, [c.index for c in seg.candidates])
        kept = segmentation.select_boundaries(seg.candidates, cand_states)
        boundaries = [seg.candidates[k].index for k in kept]
        states = [cand_states[k] for k in kept]
        if len(boundaries) < 2:
            raise segmentation.SegmentationError(
                f"{demo.source}: no action found: the state never changes across a motion"
            )
        inside = [
            grounding.ground_samples(demo, grounder, events, np.arange(a, b, stride)[1:])
            for a, b in zip(boundaries[:-1], boundaries[1:], strict=True)
        ]
        times = [float(demo.t[b] - demo.t[0]) for b in boundaries]
    with timer.stage("conditions"):
        cset = conditions.derive_conditions(states, times, inside)
        repairs: tuple[AppliedRepair, ...] = ()
        fixes = conditions.propose_repairs(states, times, inside) if repair and cset.conflicts else ()
        if fixes:
            repairs = (AppliedRepair.of(fixes[0], boundaries, times, cset.conflicts),)
            boundaries, states, times = ([seq[k] for k in fixes[0].boundaries]
                                         for seq in (boundaries, states, times))
            cset = fixes[0].conditions
    with timer.stage("grounding"):
        measurements = explain.measure(demo, grounder, events, boundaries)
    with timer.stage("primitives"):
        closed = np.zeros(demo.n_samples, bool)
        for k, (i, v) in enumerate(zip(events.indices, events.values, strict=True)):
            end = events.indices[k + 1] if k + 1 < len(events.indices) else demo.n_samples
            closed[i:end] = v == "close"
        actions = []
        for ac in cset.actions:
            s, e = boundaries[ac.index - 1], boundaries[ac.index]
            prim = primitives.learn_primitive(demo, ac.index, s, e, closed)
            actions.append(LearnedAction(ac.index, s, e, times[ac.index - 1], times[ac.index],
                                         dict(ac.pre), dict(ac.eff), prim))
    skill = Skill(
        name=name,
        target=roles.target,
        goal=roles.goal,
        source=demo.source,
        n_samples=demo.n_samples,
        boundaries=tuple(boundaries),
        times=tuple(times),
        states=tuple(states),
        actions=tuple(actions),
        conflicts=tuple(cset.conflicts),
        grounder=grounder,
        facts=cset.facts,
        objects=demo.object_names,
        created=datetime.now(timezone.utc).isoformat(timespec="seconds"),
        measurements=measurements,
        repairs=repairs,
        entails=cset.entails,
        task_goal=cset.task_goal,
    )
    with timer.stage("tree"):
        tree.build_tree(skill)
    return skill


def learn_file(path: str | Path, name: str, kb: KnowledgeBase, target: str | None = None,
               goal: str | None = None, threshold: float = grounding.NEAR_THRESHOLD_M,
               store: bool = True, repair: bool = False) -> Skill:
    """Read, validate, learn and store a demonstration CSV; returns the stored skill with timings."""
    timer = _Timer()
    t0 = time.perf_counter()
    with timer.stage("read"):
        demo = demonstration.read_csv(path)
        digest = hashlib.sha256(Path(path).read_bytes()).hexdigest()
    skill = learn(demo, name, target, goal, threshold, timer=timer, repair=repair)
    if store:
        with timer.stage("store"):
            kb.save(dataclasses.replace(skill, source_sha256=digest, timing_s=dict(timer.timing)))
    timing = dict(timer.timing)
    timing["total"] = round(time.perf_counter() - t0, 5)
    return dataclasses.replace(skill, source_sha256=digest, timing_s=timing)
