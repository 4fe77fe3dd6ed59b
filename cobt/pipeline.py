"""Learning from one demonstration: the stages of design §1, called in order, nothing else.

demonstration → segmentation → grounding → conditions (ASP) → primitives → tree → knowledge base

Each stage returns one typed result the next one reads: a :class:`~cobt.segmentation.Segmentation`
(candidate boundaries, the gripper's events), a :class:`~cobt.grounding.Grounding` (roles, kept
boundaries, states, interiors, measurements, the closed-gripper mask), a
:class:`~cobt.conditions.ConditionSet`, a :class:`~cobt.primitives.Primitive` per action.
"""

from __future__ import annotations

import dataclasses
import time
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from . import conditions, demonstration, grounding, primitives, segmentation, tree
from .knowledge_base import KnowledgeBase, check_name
from .skill import AppliedRepair, LearnedAction, Skill


@dataclasses.dataclass(frozen=True)
class Sampling:
    """How finely the stages look at the demonstration: segmentation's speed grid ``grid_hz``
    (Hz) and its change-point detector ``change_points``; the primitives' fitting grid ``fit_dt``
    (s). The defaults are what learning uses; ``cobt bench`` times a full-rate baseline too."""

    grid_hz: float = segmentation.GRID_HZ
    change_points: segmentation.ChangePoints = segmentation.kernel_change_points
    fit_dt: float = primitives.FIT_DT


class Timer:
    """Seconds (perf_counter) per named stage, summed over repeats of a stage."""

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
    timer: Timer | None = None,
    repair: bool = False,
    sampling: Sampling = Sampling(),
) -> Skill:
    """Learn a skill from a validated demonstration (nothing is stored here). With ``repair``,
    a conflicted demonstration gets the smallest repair the logic proposes (recorded in
    ``Skill.repairs``); without, its conflicts are only reported."""
    check_name(name)
    timer = timer or Timer()
    with timer.stage("segmentation"):
        seg = segmentation.segment(
            demo, gripper_threshold, sampling.grid_hz, sampling.change_points
        )
    with timer.stage("grounding"):
        grounded = grounding.ground(demo, seg, target, goal, threshold)
    with timer.stage("conditions"):
        times = list(grounded.times)
        cset = conditions.derive_conditions(grounded.states, times, grounded.inside)
        repairs: tuple[AppliedRepair, ...] = ()
        fixes = (
            conditions.propose_repairs(grounded.states, times, grounded.inside)
            if repair and cset.conflicts
            else ()
        )
        if fixes:
            repairs = (AppliedRepair.of(fixes[0], grounded.boundaries, times, cset.conflicts),)
            grounded = grounded.kept(demo, fixes[0].boundaries)
            cset = fixes[0].conditions
    with timer.stage("primitives"):
        actions = []
        bumps: list[str] = []
        for ac in cset.actions:
            s, e = grounded.boundaries[ac.index - 1], grounded.boundaries[ac.index]
            prim = primitives.learn_primitive(
                demo, ac.index, s, e, grounded.closed, sampling.fit_dt
            )
            bump = primitives.moved_unheld(demo, prim, s, e, grounded.closed)
            bumps += [bump] if bump else []
            actions.append(
                LearnedAction(
                    ac.index,
                    s,
                    e,
                    grounded.times[ac.index - 1],
                    grounded.times[ac.index],
                    dict(ac.pre),
                    dict(ac.eff),
                    prim,
                )
            )
    skill = Skill(
        name=name,
        source=demo.source,
        n_samples=demo.n_samples,
        boundaries=grounded.boundaries,
        times=grounded.times,
        states=grounded.states,
        actions=tuple(actions),
        conflicts=tuple(cset.conflicts),
        grounder=grounded.grounder,
        facts=cset.facts,
        objects=demo.object_names,
        created=datetime.now(timezone.utc).isoformat(timespec="seconds"),
        measurements=grounded.measurements,
        repairs=repairs,
        entails=cset.entails,
        task_goal=cset.task_goal,
        warnings=demo.warnings + tuple(bumps),
        trace=segmentation.segmentation_trace(demo, seg, grounded.boundaries),
    )
    with timer.stage("tree"):
        tree.build_tree(skill)
    return skill


def learn_file(
    path: str | Path,
    name: str,
    kb: KnowledgeBase,
    target: str | None = None,
    goal: str | None = None,
    threshold: float = grounding.NEAR_THRESHOLD_M,
    store: bool = True,
    repair: bool = False,
    sampling: Sampling = Sampling(),
) -> Skill:
    """Read, validate, learn and store a demonstration CSV; returns the stored skill with timings."""
    timer = Timer()
    t0 = time.perf_counter()
    with timer.stage("read"):
        demo, digest = demonstration.read_csv_digest(path)
    options = dict(target=target, goal=goal, threshold=threshold, repair=repair)
    return learn_and_store(demo, name, kb, digest, t0, timer, store, sampling=sampling, **options)


def learn_and_store(
    demo: demonstration.Demonstration,
    name: str,
    kb: KnowledgeBase,
    digest: str,
    t0: float,
    timer: Timer,
    store: bool = True,
    **options: Any,
) -> Skill:
    """Learn ``demo`` (read from a file of sha256 ``digest`` since ``t0``, perf_counter s, its
    reading already in ``timer``) with :func:`learn`'s ``options`` and store it: the stored skill
    with every stage's time and the total since ``t0``."""
    with conditions.answers_kept():  # storing derives the reasons of the facts just solved
        skill = learn(demo, name, timer=timer, **options)
        if store:
            with timer.stage("store"):
                kb.save(
                    dataclasses.replace(skill, source_sha256=digest, timing_s=dict(timer.timing))
                )
    timing = dict(timer.timing)
    timing["total"] = round(time.perf_counter() - t0, 5)
    return dataclasses.replace(skill, source_sha256=digest, timing_s=timing)
