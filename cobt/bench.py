"""``cobt bench``: the performance figures of design §12, printed, never asserted.

- learning: demonstration CSV → stored skill, per stage (median of repeats);
- tree tick: the cost of one tick of the behaviour tree (conditions + one DMP step), without physics;
- control step: one 2 ms servo step of the simulated robot (IK + physics);
- trial: simulated seconds per wall-clock second;
- novice (``cobt bench novice``): novice demonstrations over seeds, their conflicts, repairs and
  one trial each;
- query (``cobt bench query``): ``cobt query`` over a knowledge base of 100 skills.
- composition: a 20-object goal scene against a 200-skill knowledge base.
"""

from __future__ import annotations

import dataclasses
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .composition import GoalScene, SceneObject, compose_from_kb, renamed
from .executor import RobotWorld
from .geometry import Pose
from .knowledge_base import KnowledgeBase
from .pipeline import learn_file
from .primitives import DMP_DT
from .query import query
from .sim.recorder import NOVICE_MISTAKES, record, write_csv
from .sim.robot import SimRobot
from .sim.tasks import sample_placements
from .sim.trial import run_trial
from .skill import Skill
from .tree import TreeMemory, build_tree, connect

BENCH_DEMO_S = 25.0  # s: the figure is for a 25 s, 500 Hz demonstration


def _lasting(rec, seconds: float):
    """The recording with its closing rest held until it lasts ``seconds`` (the last half second
    repeated, so tremor and tracker noise go on)."""
    missing = int(round((seconds - (rec.t[-1] - rec.t[0])) / (rec.t[1] - rec.t[0])))
    if missing <= 0:
        return rec
    tail = min(250, len(rec.t) - 1)
    idx = len(rec.t) - tail + np.arange(missing) % tail
    dt = float(np.median(np.diff(rec.t)))
    t = np.concatenate([rec.t, rec.t[-1] + dt * np.arange(1, missing + 1)])
    return dataclasses.replace(
        rec,
        t=t,
        ee=np.vstack([rec.ee, rec.ee[idx]]),
        gripper=np.concatenate([rec.gripper, rec.gripper[idx]]),
        objects={k: np.vstack([v, v[idx]]) for k, v in rec.objects.items()},
    )


def bench(repeats: int = 5, seed: int = 0, out: Callable[[str], None] = lambda line: None) -> dict:

    figures: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        csv = Path(tmp) / "demo.csv"
        t0 = time.perf_counter()
        rec = _lasting(record("pick_place", seed=seed), BENCH_DEMO_S)
        write_csv(rec, csv)
        figures["record_wall_s"] = round(time.perf_counter() - t0, 3)
        duration = float(rec.t[-1] - rec.t[0])
        out(
            f"demonstration: {len(rec.t)} samples, {duration:.1f} s (recorded in "
            f"{figures['record_wall_s']:.1f} s wall)"
        )
        kb = KnowledgeBase(Path(tmp) / "kb")
        runs = [learn_file(csv, "bench", kb).timing_s for _ in range(repeats)]
        stages = list(runs[0])
        med = {s: statistics.median(r[s] for r in runs) for s in stages}
        figures["learn_s"] = med
        out(
            f"learning (median of {repeats}): "
            + ", ".join(f"{s} {v * 1000:.1f} ms" for s, v in med.items())
        )
        skill = kb.load("bench")
        figures["composition_s"] = bench_composition(skill, Path(tmp) / "kb200", out=out)

    rng = np.random.default_rng(seed)
    robot = SimRobot("pick_place", sample_placements("pick_place", rng), seed=seed)
    world = RobotWorld(robot, [skill])
    root = connect(build_tree(skill, TreeMemory()), world)
    steps = int(round(DMP_DT / robot.dt))
    tick_t, step_t = [], []
    wall0, sim0 = time.perf_counter(), robot.time
    for _ in range(1500):
        a = time.perf_counter()
        root.tick_once()
        b = time.perf_counter()
        robot.step(steps)
        c = time.perf_counter()
        tick_t.append(b - a)
        step_t.append((c - b) / steps)
        if root.status.name == "SUCCESS":
            break
    wall = time.perf_counter() - wall0
    figures["tick_ms"] = {
        "median": 1e3 * statistics.median(tick_t),
        "p99": 1e3 * float(np.percentile(tick_t, 99)),
    }
    figures["control_step_ms"] = {
        "median": 1e3 * statistics.median(step_t),
        "p99": 1e3 * float(np.percentile(step_t, 99)),
    }
    figures["real_time_factor"] = round((robot.time - sim0) / wall, 2)
    out(
        f"tree tick: median {figures['tick_ms']['median']:.3f} ms, p99 {figures['tick_ms']['p99']:.3f} ms "
        "(budget: one 2 ms control cycle)"
    )
    out(
        f"control step (IK + physics, 2 ms simulated): median {figures['control_step_ms']['median']:.3f} ms, "
        f"p99 {figures['control_step_ms']['p99']:.3f} ms"
    )
    out(
        f"trial: {robot.time - sim0:.1f} s simulated in {wall:.1f} s wall = "
        f"{figures['real_time_factor']:.1f}× real time"
    )
    return figures


# --- novice demonstrations ----------------------------------------------------------------------


@dataclass(frozen=True)
class NoviceRow:
    """One novice seed of :func:`bench_novice`: the mistakes the demonstrator made, the actions
    and conflicts as segmented, the repair applied, the actions and conflicts after it, the signs
    of each mistake found in the learned skill, and the trial's outcome (``None``: not run,
    because conflicts remained)."""

    seed: int
    mistakes: tuple[str, ...]
    actions_before: int
    conflicts: tuple[str, ...]
    repair: str
    actions_after: int
    conflicts_after: tuple[str, ...]
    signs: dict[str, bool]
    success: bool | None
    reason: str


def _changes(skill, a) -> set[str]:
    """The variables action ``a`` (1-based) of ``skill`` changes between its boundaries."""
    s0, s1 = skill.states[a - 1], skill.states[a]
    return {v for v in ("g", "o", "e") if s0.value(v) != s1.value(v)}


def mistake_signs(skill) -> dict[str, bool]:
    """What each novice mistake of pick-and-place looks like in a skill learned as segmented
    (evaluation only, never used for learning): a re-grasp is a conflict on the gripper (a flip
    inside an action, or a livelock between extra close/open actions); reaching and grasping in
    one move, or releasing in the transport and retreat, is one action changing the end effector
    and the gripper together; a sloppy retreat ends the demonstration with the end effector still
    near the cube."""
    gripper_actions = [a.index for a in skill.actions if "g" in _changes(skill, a.index)]
    return {
        "regrasp": any("g" in c.variables for c in skill.conflicts),
        "merged_grasp": any(
            {"g", "e"} <= _changes(skill, a) and skill.states[a].g == "close"
            for a in gripper_actions
        ),
        "merged_release": any(
            {"g", "e"} <= _changes(skill, a) and skill.states[a].g == "open"
            for a in gripper_actions
        ),
        "sloppy_retreat": skill.states[-1].e == "near",
    }


def bench_novice(
    seeds: Iterable[int] = range(20),
    trial_seed: int = 100,
    task: str = "pick_place",
    out_dir: str | Path | None = None,
    out: Callable[[str], None] = lambda line: None,
) -> list[NoviceRow]:
    """Novice demonstrations, one per seed: record (``cobt record TASK --novice --seed N``),
    learn as segmented (the conflicts), learn with ``--repair``, and run the repaired skill once
    in a fresh scene (``cobt run --trials 1 --seed trial_seed``). Prints a row per seed and the
    totals; CSVs and the knowledge base go to ``out_dir`` (default: a temporary directory)."""

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(out_dir) if out_dir is not None else Path(tmp)
        root.mkdir(parents=True, exist_ok=True)
        kb = KnowledgeBase(root / "kb")
        out(
            f"novice {task} demonstrations, seeds {_span(seeds)}; trial seed {trial_seed}; "
            f"files in {root if out_dir is not None else 'a temporary directory'}"
        )
        header = (
            f"{'seed':>4}  {'mistakes':<30} {'acts':>4}  {'conflicts found':<34} "
            f"{'repair':<10} {'acts':>4}  {'left':<10} trial"
        )
        out(header)
        out("-" * len(header))
        for seed in seeds:
            t0 = time.perf_counter()
            rec = record(task, seed=seed, novice=True)
            csv = root / f"{seed}.csv"
            write_csv(rec, csv)
            name = f"n{seed}"
            before = learn_file(csv, name, kb, store=False)
            skill = learn_file(csv, name, kb, repair=True)
            success, reason = None, "refused: conflicts remain (cobt run needs --force)"
            if not skill.conflicted:
                result = run_trial(skill, task, trial_seed)
                success, reason = result.success, result.reason
            row = NoviceRow(
                seed,
                rec.mistakes,
                len(before.actions),
                tuple(_conflict_text(c) for c in before.conflicts),
                _repair_kind(skill),
                len(skill.actions),
                tuple(_conflict_text(c) for c in skill.conflicts),
                mistake_signs(before),
                success,
                reason,
            )
            rows.append(row)
            outcome = {None: "refused", True: "ok", False: "FAIL"}[success]
            out(
                f"{seed:>4}  {','.join(row.mistakes):<30} {row.actions_before:>4}  "
                f"{'; '.join(row.conflicts) or '-':<34} {row.repair:<10} {row.actions_after:>4}  "
                f"{'; '.join(row.conflicts_after) or '-':<10} {outcome}  "
                f"({time.perf_counter() - t0:.0f} s)" + ("" if success else f"  {reason}")
            )
    _novice_totals(rows, out)
    return rows


def _span(seeds: Iterable[int]) -> str:
    seeds = list(seeds)
    if seeds and seeds == list(range(seeds[0], seeds[-1] + 1)):
        return f"{seeds[0]}–{seeds[-1]}"
    return ", ".join(str(s) for s in seeds)


def _conflict_text(c) -> str:
    return f"{c.kind} {','.join(str(a) for a in c.actions)} {','.join(c.variables)}".rstrip()


def _repair_kind(skill) -> str:
    """How the skill was repaired: merges, drops, accepted retries (or '-')."""
    parts = []
    for r in skill.repairs:
        if r.merged:
            parts.append(f"merge×{len(r.merged)}")
        if r.drops:
            parts.append(f"drop×{len(r.drops)}")
        if r.accepted:
            parts.append(f"accept×{len(r.accepted)}")
    return "+".join(parts) or "-"


def _novice_totals(rows: list[NoviceRow], out) -> None:
    n = len(rows)
    out("")
    for m in NOVICE_MISTAKES:
        made = [r for r in rows if m in r.mistakes]
        seen = sum(r.signs[m] for r in made)
        false = sum(r.signs[m] for r in rows if m not in r.mistakes)
        out(
            f"{m:<15} made in {len(made):>2} seeds, its sign found in {seen:>2} "
            f"(and in {false} seed(s) without it)"
        )
    conflicted = sum(bool(r.conflicts) for r in rows)
    out(
        f"conflicts found in {conflicted}/{n} demonstrations; repaired {sum(r.repair != '-' for r in rows)}; "
        f"conflict-free after --repair {sum(not r.conflicts_after for r in rows)}/{n}"
    )
    out(f"trials succeeded after --repair: {sum(bool(r.success) for r in rows)}/{n}")


# --- queries over the knowledge base ------------------------------------------------------------

QUERIES = (
    "eff(S,A,g,close)",
    "relative_object(S,A,tray), label(S,A,L)",
    "distance(S,K,ee_target,D), D < 10",
    "answer(S,A) :- eff(S,A,g,close), pre(S,A,e,near), target(S,cube). #show answer/2.",
)
"""The queries timed by :func:`bench_query` (those of kb/README.md)."""


def bench_query(
    skills: int = 100,
    demos: int = 4,
    repeats: int = 5,
    seed: int = 0,
    out: Callable[[str], None] = lambda line: None,
) -> dict:
    """``cobt query`` over a knowledge base of ``skills`` skills, learned from ``demos``
    recorded pick-and-place demonstrations (half of them a novice's) and stored under distinct
    names: the median time of each query in the process (``query()``: reading every skill's
    derived facts, grounding and solving) and of one whole ``cobt query`` command (interpreter
    start and imports included)."""

    figures: dict = {"skills": skills, "query_ms": {}}
    with tempfile.TemporaryDirectory() as tmp:
        kb = KnowledgeBase(Path(tmp) / "kb")
        learned = []
        for k in range(demos):
            csv = Path(tmp) / f"{k}.csv"
            write_csv(record("pick_place", seed=seed + k, novice=k % 2 == 1), csv)
            learned.append(learn_file(csv, f"demo{k}", kb, store=False, repair=True))
        t0 = time.perf_counter()
        for i in range(skills):
            kb.save(dataclasses.replace(learned[i % demos], name=f"skill{i:03d}"))
        out(
            f"knowledge base: {skills} skills from {demos} demonstrations, stored in "
            f"{time.perf_counter() - t0:.1f} s"
        )
        # CPU time beside wall time: on a shared machine the wall clock also counts waiting.
        # In the process (isolated=False) and, as a user's query runs, in the sandbox's worker.
        query(kb, QUERIES[0])  # the sandbox's forkserver starts once, not in a timed query
        for q in QUERIES:
            runs, cpu, sandboxed, answers = [], [], [], None
            for _ in range(repeats):
                a, c = time.perf_counter(), time.process_time()
                answers = query(kb, q, isolated=False)
                runs.append(time.perf_counter() - a)
                cpu.append(time.process_time() - c)
                a = time.perf_counter()
                query(kb, q)
                sandboxed.append(time.perf_counter() - a)
            ms, cpu_ms = 1e3 * statistics.median(runs), 1e3 * statistics.median(cpu)
            sandbox_ms = 1e3 * statistics.median(sandboxed)
            figures["query_ms"][q] = {
                "wall": round(ms, 1),
                "cpu": round(cpu_ms, 1),
                "sandbox_wall": round(sandbox_ms, 1),
            }
            assert answers is not None  # repeats >= 1: the query ran
            rows = sum(len(t.rows) for t in answers.tables)
            out(
                f"query over {answers.skills} skills, median of {repeats}: {ms:6.1f} ms wall, "
                f"{cpu_ms:6.1f} ms CPU in process, {sandbox_ms:6.1f} ms wall sandboxed, "
                f"{rows:>4} answers  {q}"
            )
        command = [sys.executable, "-m", "cobt.cli", "query", QUERIES[0], "--kb", str(kb.root)]
        runs, cpu = [], []
        for _ in range(3):
            a, c = time.perf_counter(), _children_cpu()
            subprocess.run(command, check=True, capture_output=True)
            runs.append(time.perf_counter() - a)
            cpu.append(_children_cpu() - c)
        figures["command_s"] = {
            "wall": round(statistics.median(runs), 3),
            "cpu": round(statistics.median(cpu), 3),
        }
        out(
            f"the whole command `cobt query '{QUERIES[0]}'` (interpreter start and imports "
            f"included), median of 3: {figures['command_s']['wall']:.2f} s wall, "
            f"{figures['command_s']['cpu']:.2f} s CPU"
        )
    return figures


def _children_cpu() -> float:
    """CPU seconds (user + system) used by finished child processes so far."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def bench_composition(
    skill: Skill,
    kb_dir: str | Path,
    n_skills: int = 200,
    n_objects: int = 20,
    repeats: int = 5,
    out: Callable[[str], None] = lambda line: None,
) -> dict[str, Any]:
    """Compose an ``n_objects`` goal scene (2 trays, the rest pieces on them) against a knowledge
    base of ``n_skills`` skills (``skill`` renamed: piece k → tray k mod 2, half the pieces
    carried by two skills). Prints and returns the median wall time per stage, seconds."""
    kb = KnowledgeBase(kb_dir)
    n_pieces = n_skills // 2
    for i in range(n_skills):
        kb.save(
            renamed(
                skill,
                f"s{i:03d}",
                {skill.target: f"piece{i % n_pieces}", skill.goal: f"tray{i % 2}"},
            )
        )
    objects = [SceneObject(f"tray{k}", Pose.of([0.35 + 0.2 * k, -0.3, 0.01])) for k in range(2)]
    for i in range(n_objects - 2):
        tray = objects[i % 2].pose.position
        objects.append(
            SceneObject(
                f"piece{i}",
                Pose.of(tray + [0.05 * (i // 2 % 3) - 0.05, 0.05 * (i // 6) - 0.05, 0.02]),
            )
        )
    scene = GoalScene(tuple(objects), "benchmark scene")
    runs = [compose_from_kb(scene, "bench_composite", kb).timing_s for _ in range(repeats)]
    median = {k: float(np.median([r[k] for r in runs])) for k in runs[0]}
    out(
        f"composition ({n_objects}-object goal scene, {n_skills}-skill knowledge base, median of "
        f"{repeats}): total {median['total'] * 1000:.0f} ms (read {median['read'] * 1000:.0f} ms, "
        f"facts {median['facts'] * 1000:.0f} ms, logic {median['logic'] * 1000:.0f} ms, adapt "
        f"{median['adapt'] * 1000:.0f} ms) for {n_objects - 2} matched skills"
    )
    return median
