"""``cobt bench``: the performance figures of design §12, printed, never asserted.

- learning: the bench recording → stored skill (median of repeats), beside a naive full-rate
  pipeline timed in the same run, and the whole ``cobt learn`` process;
- control cycle: tick + primitive step + IK + physics of each 2 ms step, for a six-action tree
  and the largest composite;
- the planner's no-op RPC beside a bare zenoh get (:func:`cobt.services.bench.rpc_noop`);
- ``--json``: all of it as one JSON object; ``--eval``: the evaluation's wall time too;
- novice (``cobt bench novice``): novice demonstrations over seeds, their conflicts, repairs and
  one trial each;
- query (``cobt bench query``): ``cobt query`` over a knowledge base of 100 skills.
- composition: a 20-object goal scene against a 200-skill knowledge base.
- tables (``cobt bench tables``): each demonstrated task recorded over seeds in each style
  (paused, continuous) and learned, against its expected table (``cobt.sim.tables``).

Long because each figure needs its own harness and its baseline beside it.
"""

from __future__ import annotations

import dataclasses
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .composition import GoalScene, SceneObject, compose, compose_from_kb, renamed
from .demonstration import from_arrays, read_csv
from .errors import CobtError
from .executor import RobotWorld
from .geometry import Pose
from .knowledge_base import KnowledgeBase
from .pipeline import Sampling, learn, learn_file
from .primitives import DMP_DT
from .query import query
from .sim.recorder import NOVICE_MISTAKES, record, write_csv
from .sim.robot import SimRobot
from .sim.tables import expected_table, table_of
from .sim.tasks import goal_scene, sample_placements
from .sim.trial import run_trial, scene_placements
from .skill import Skill
from .tree import CompositeMemory, TreeMemory, build_composite_tree, build_tree, connect

BENCH_TASK, BENCH_SEED = "pick_place", 0
"""The bench recording: the simulated pick-and-place at seed 0 as recorded (10,853 samples,
21.7 s at 500 Hz), the issue's "20 s, 500 Hz recording"."""
SIX_ACTION_TASK = "insert"  # a six-action tree (o goes _ → near → on_goal)
COMPOSITE_TASK = "kitting"  # the largest composite: three pick-and-place skills, 15 actions
KIT_PIECES = ("cube", "cylinder", "block")


def naive_sampling(demo) -> Sampling:
    """The straightforward pipeline the learning time is compared with: ruptures' Pelt with the
    l2 cost and its defaults (``min_size=2, jump=5``) on the speed at the recording's own rate,
    and the primitives fitted at that rate too."""
    period = float(np.median(np.diff(demo.t)))
    return Sampling(grid_hz=1.0 / period, change_points=_pelt_l2, fit_dt=period)


def _pelt_l2(speed: np.ndarray, penalty: float, min_size: int) -> list[int]:
    """``rpt.Pelt(model="l2").fit(speed).predict(pen=penalty)``: ruptures' defaults, as a
    straightforward pipeline calls it (``min_size``, the learner's own minimum segment, unused)."""
    import ruptures as rpt

    return list(rpt.Pelt(model="l2").fit(speed[:, None]).predict(pen=penalty))


def _core(timing: dict[str, float]) -> float:
    """A learning's seconds (``Skill.timing_s``) but reading the file and storing the skill."""
    return timing["total"] - timing.get("read", 0.0) - timing.get("store", 0.0)


def _same_table(a: Skill, b: Skill) -> bool:
    return a.boundaries == b.boundaries and [(x.pre, x.eff) for x in a.actions] == [
        (x.pre, x.eff) for x in b.actions
    ]


def _percentiles(seconds: list[float]) -> dict[str, float]:
    return {
        "median": round(1e3 * statistics.median(seconds), 4),
        "p99": round(1e3 * float(np.percentile(seconds, 99)), 4),
        "max": round(1e3 * max(seconds), 4),
    }


def control_cycle(robot: SimRobot, root, max_ticks: int) -> dict[str, Any]:
    """Tick ``root`` (connected to ``robot``) every DMP_DT and servo the robot step by step until
    the tree succeeds or ``max_ticks`` ticks: the time of each 2 ms control cycle (the tick, with
    its condition checks and primitive step, counted in the cycle it starts; then the IK and the
    physics of that step), ms."""
    steps = int(round(DMP_DT / robot.dt))
    ticks, cycles, cpu = [], [], []
    wall0, sim0 = time.perf_counter(), robot.time
    for _ in range(max_ticks):
        # The CPU clock is a system call, where a loaded machine takes the CPU away most often:
        # it brackets the wall clock, so that waiting is no part of the tick's wall time.
        c = time.thread_time()
        a = time.perf_counter()
        root.tick_once()
        tick = time.perf_counter() - a
        cpu.append(time.thread_time() - c)
        ticks.append(tick)
        if root.status.name == "SUCCESS":
            break
        for k in range(steps):
            b = time.perf_counter()
            robot.step(1)
            cycles.append(time.perf_counter() - b + (tick if k == 0 else 0.0))
    wall = time.perf_counter() - wall0
    return {
        "ticks": len(ticks),
        "outcome": root.status.name,
        "tick_ms": _percentiles(ticks),
        "tick_cpu_ms": _percentiles(cpu),
        "cycle_ms": _percentiles(cycles),
        "real_time_factor": round((robot.time - sim0) / wall, 2),
    }


def bench(
    repeats: int = 5,
    seed: int = BENCH_SEED,
    quick: bool = False,
    with_eval: bool = False,
    out: Callable[[str], None] = lambda line: None,
    advance: Callable[[str, int, int], None] = lambda what, done, total: None,
) -> dict[str, Any]:
    """The figures of design §12 and issue 14, each beside a baseline measured in the same run:
    learning against the naive pipeline, the no-op RPC against a bare zenoh get. ``quick``: fewer
    repeats, ticks and calls, no composition benchmark (a smoke test of the figures' shape, not a
    measurement). ``with_eval``: also time ``cobt eval --tasks all --trials 20 --reactive 5
    --jobs 2`` (about 7 minutes). ``advance(what, stages done, stages)`` is told what runs."""
    naive_repeats, process_repeats = (1, 1) if quick else (3, 3)
    stages = 8 + (not quick) + with_eval
    done = 0

    def stage(what: str) -> None:
        nonlocal done
        advance(what, done, stages)
        done += 1

    max_ticks = 200 if quick else 6000  # 60 s simulated at most
    pings = 100 if quick else 1000
    figures: dict[str, Any] = {"cores": os.cpu_count(), "quick": quick}
    with tempfile.TemporaryDirectory() as tmp:
        csv = Path(tmp) / "demo.csv"
        stage(f"recording {BENCH_TASK}")
        rec = record(BENCH_TASK, seed=seed)
        write_csv(rec, csv)
        demo = read_csv(csv)
        figures["recording"] = {
            "task": BENCH_TASK,
            "seed": seed,
            "samples": demo.n_samples,
            "duration_s": round(demo.duration, 2),
        }
        out(
            f"bench recording: simulated {BENCH_TASK} at seed {seed}, {demo.n_samples} samples, "
            f"{demo.duration:.1f} s at {demo.n_samples / demo.duration:.0f} Hz; {os.cpu_count()} "
            "cores (figures are medians; a shared machine makes them noisy)"
        )
        kb = KnowledgeBase(Path(tmp) / "kb")
        stage(f"learning, {repeats} times")
        skill = learn_file(csv, "bench", kb)  # warm-up: lazy imports are not learning
        runs, cpu = [], []
        for _ in range(repeats):
            cpu0 = time.process_time()
            runs.append(learn_file(csv, "bench", kb).timing_s)
            cpu.append(time.process_time() - cpu0)
        figures["learn_s"] = round(statistics.median(r["total"] for r in runs), 5)
        # CPU seconds beside wall seconds: on a shared machine the wall clock also counts waiting
        figures["learn_cpu_s"] = round(statistics.median(cpu), 5)
        figures["learn_stages_s"] = {
            s: round(statistics.median(r[s] for r in runs), 5) for s in runs[0] if s != "total"
        }
        stage("the naive pipeline")
        naive = naive_sampling(demo)
        naive_runs, naive_cpu = [], []
        for _ in range(naive_repeats):
            cpu0 = time.process_time()
            naive_runs.append(learn_file(csv, "bench_naive", kb, sampling=naive))
            naive_cpu.append(time.process_time() - cpu0)
        figures["learn_naive_s"] = round(
            statistics.median(r.timing_s["total"] for r in naive_runs), 5
        )
        figures["learn_naive_cpu_s"] = round(statistics.median(naive_cpu), 5)
        figures["learn_ratio"] = round(figures["learn_naive_s"] / figures["learn_s"], 1)
        figures["learn_cpu_ratio"] = round(figures["learn_naive_cpu_s"] / figures["learn_cpu_s"], 1)
        # Without the file's reading and the skill's storing, which the two pipelines share:
        # what the learner itself costs, demonstration in memory → skill.
        figures["learn_core_s"] = round(statistics.median(_core(r) for r in runs), 5)
        figures["learn_naive_core_s"] = round(
            statistics.median(_core(r.timing_s) for r in naive_runs), 5
        )
        figures["learn_core_ratio"] = round(
            figures["learn_naive_core_s"] / figures["learn_core_s"], 1
        )
        figures["naive_same_table"] = _same_table(skill, naive_runs[0])
        figures["path_error_mm"] = path_errors_mm(demo, skill)
        figures["path_error_naive_mm"] = path_errors_mm(demo, naive_runs[0])
        out(
            f"learning (read → stored skill, median of {repeats}): {figures['learn_s'] * 1e3:.1f} ms ("
            + ", ".join(f"{s} {v * 1e3:.1f}" for s, v in figures["learn_stages_s"].items())
            + " ms)"
        )
        out(
            f"naive pipeline (ruptures Pelt, l2 cost, on the {naive.grid_hz:.0f} Hz speed; "
            f"primitives fitted every {naive.fit_dt * 1e3:.0f} ms; median of {naive_repeats}): "
            f"{figures['learn_naive_s'] * 1e3:.0f} ms = {figures['learn_ratio']:.1f}× the learning "
            f"time; CPU {figures['learn_naive_cpu_s'] * 1e3:.0f} ms against "
            f"{figures['learn_cpu_s'] * 1e3:.0f} ms = {figures['learn_cpu_ratio']:.1f}×; same table: "
            f"{'yes' if figures['naive_same_table'] else 'NO'}"
        )
        out(
            "without reading the file and storing the skill, which both pipelines do alike: "
            f"learning {figures['learn_core_s'] * 1e3:.1f} ms, naive pipeline "
            f"{figures['learn_naive_core_s'] * 1e3:.0f} ms = {figures['learn_core_ratio']:.1f}×"
        )
        out(
            "accuracy kept: each primitive run from the demonstrated start to the demonstrated "
            "end, largest distance from the demonstrated path: "
            + ", ".join(f"{e:.1f}" for e in figures["path_error_mm"])
            + " mm (naive pipeline: "
            + ", ".join(f"{e:.1f}" for e in figures["path_error_naive_mm"])
            + " mm)"
        )
        stage("the `cobt learn` process")
        figures["learn_process_s"] = learn_process(csv, Path(tmp) / "kb_cli", process_repeats)
        p = figures["learn_process_s"]
        out(
            f"the whole `cobt learn` process (median of {process_repeats}, bytecode compiled as "
            f"installed): {p['wall']:.2f} s wall: interpreter start {p['start']:.3f} s, imports "
            f"(and printing) {p['imports']:.3f} s, learning {p['learn']:.3f} s"
        )
        if not quick:
            stage("composition")
            figures["composition_s"] = bench_composition(skill, Path(tmp) / "kb200", out=out)

        six = Path(tmp) / "six.csv"
        stage(f"recording {SIX_ACTION_TASK}")
        write_csv(record(SIX_ACTION_TASK, seed=seed), six)
        six_skill = learn_file(six, "six", kb, store=False)
        robot = SimRobot(
            SIX_ACTION_TASK,
            sample_placements(SIX_ACTION_TASK, np.random.default_rng(seed)),
            seed=seed,
        )
        root = connect(build_tree(six_skill, TreeMemory()), RobotWorld(robot, [six_skill]))
        stage(f"control cycle, {SIX_ACTION_TASK}")
        cyc = control_cycle(robot, root, max_ticks)
        figures["control_cycle"] = {SIX_ACTION_TASK: {**cyc, "actions": len(six_skill.actions)}}

        pieces = [
            renamed(skill, f"kit_{o}", {skill.target: o, skill.goal: "kit_tray"})
            for o in KIT_PIECES
        ]
        composite = compose(goal_scene(COMPOSITE_TASK, seed), "kit", pieces)
        rng = np.random.default_rng(seed)
        robot = SimRobot(COMPOSITE_TASK, scene_placements(COMPOSITE_TASK, rng), seed=seed)
        root = connect(
            build_composite_tree("kit", composite.skills, CompositeMemory()),
            RobotWorld(robot, composite.skills),
        )
        stage(f"control cycle, {COMPOSITE_TASK} composite")
        comp = control_cycle(robot, root, max_ticks)
        n_comp = sum(len(s.actions) for s in composite.skills)
    figures["control_cycle"]["composite"] = {**comp, "actions": n_comp}
    figures["control_cycle_p99_ms"] = cyc["cycle_ms"]["p99"]
    figures["control_cycle_composite_p99_ms"] = comp["cycle_ms"]["p99"]
    figures["tick_p99_ms"] = cyc["tick_ms"]["p99"]
    figures["tick_composite_p99_ms"] = comp["tick_ms"]["p99"]
    for label, c in (
        (f"{SIX_ACTION_TASK} ({len(six_skill.actions)} actions)", cyc),
        (f"{COMPOSITE_TASK} composite ({n_comp} actions)", comp),
    ):
        out(
            f"control cycle, {label}, {c['ticks']} ticks ({c['outcome'].lower()}): tick median "
            f"{c['tick_ms']['median']:.3f} ms, p99 {c['tick_ms']['p99']:.3f} ms (CPU median "
            f"{c['tick_cpu_ms']['median']:.3f} ms, p99 {c['tick_cpu_ms']['p99']:.3f} ms); tick + primitive "
            f"step + IK + physics per 2 ms step: median {c['cycle_ms']['median']:.3f} ms, p99 "
            f"{c['cycle_ms']['p99']:.3f} ms = {c['cycle_ms']['p99'] / 2.0:.0%} of the period; "
            f"{c['real_time_factor']:.1f}× real time"
        )

    from .services.bench import rpc_noop  # zenoh only where the services are timed

    stage("RPC round trips")
    rpc = rpc_noop(pings, out=out)
    figures.update(
        {
            k: rpc[k]
            for k in (
                "rpc_noop_ms",
                "bare_zenoh_ms",
                "rpc_ratio",
                "bare_zenoh_unconsolidated_ms",
                "rpc_ratio_unconsolidated",
            )
        }
    )
    figures["rpc"] = rpc
    if with_eval:
        stage("cobt eval --tasks all")
        figures["eval_s"] = bench_eval(out=out)
    advance("done", stages, stages)
    return figures


def path_errors_mm(demo, skill: Skill) -> list[float]:
    """For each action of ``skill`` learned from ``demo``: its primitive run from the demonstrated
    start to the demonstrated end pose, the largest distance (mm) from the demonstrated path at
    the same time: the accuracy the fitting keeps."""
    from .primitives import PrimitiveRunner

    errors = []
    for action in skill.actions:
        s, e = action.start, action.end
        start = Pose(demo.ee_positions[s], demo.ee_quaternions[s])
        goal = Pose(demo.ee_positions[e], demo.ee_quaternions[e])
        runner = PrimitiveRunner(action.primitive, start, goal)
        times, reproduced = [0.0], [runner.current().position]
        while not runner.finished:
            reproduced.append(runner.step().position)
            times.append(runner.elapsed)
        t = demo.t[s : e + 1] - demo.t[s]
        shown = np.column_stack(
            [np.interp(times, t, demo.ee_positions[s : e + 1, i]) for i in range(3)]
        )
        errors.append(
            round(1e3 * float(np.linalg.norm(np.array(reproduced) - shown, axis=1).max()), 2)
        )
    return errors


def long_recording(demo, minutes: float):
    """``demo`` played forwards and backwards in turn (the object carried there and back) for
    ``minutes`` at its own rate: a long recording with real motion throughout."""
    dt = float(np.median(np.diff(demo.t)))
    n = int(round(minutes * 60.0 / dt))
    forth = np.arange(demo.n_samples)
    idx = np.concatenate([forth if k % 2 == 0 else forth[::-1] for k in range(n // len(forth) + 1)])
    idx = idx[:n]
    objects = {o.name: np.hstack([o.positions, o.quaternions])[idx] for o in demo.objects}
    ee = np.hstack([demo.ee_positions, demo.ee_quaternions])[idx]
    return from_arrays(dt * np.arange(n), ee, demo.gripper[idx], objects, source="long recording")


_PEAK = (
    "import sys\nfrom cobt.cli import main\ncode = main(sys.argv[1:])\n"
    "hwm = [ln for ln in open('/proc/self/status') if ln.startswith('VmHWM')]\n"
    "print(hwm[0].split()[1] if hwm else -1, file=sys.stderr)\nsys.exit(code)\n"
)
"""``cobt learn`` that prints its peak resident memory (kB, VmHWM) last on stderr: the kernel's
rusage of a child counts the parent's memory it was forked from, /proc/self/status does not."""


def _learn_child(csv: Path, kb_dir: Path, env: dict[str, str]) -> dict[str, Any]:
    """``cobt learn CSV --json`` in a process of its own (environment ``env``): its wall and CPU
    seconds, its peak resident memory (MB; -1 where /proc is not there) and its in-process stage
    times."""
    command = [sys.executable, "-c", _PEAK, "learn", str(csv), "--name", "long"]
    t0 = time.perf_counter()
    cpu0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    done = subprocess.run(
        [*command, "--kb", str(kb_dir), "--json"], capture_output=True, text=True, env=env
    )
    wall = time.perf_counter() - t0
    cpu1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        raise CobtError(f"cobt learn {csv} failed (exit {done.returncode}): {done.stderr[-300:]}")
    timing = json.loads(done.stdout)["timing_s"]
    peak_kb = float(done.stderr.strip().splitlines()[-1])
    return {
        "wall_s": round(wall, 3),
        "cpu_s": round(cpu1.ru_utime - cpu0.ru_utime + cpu1.ru_stime - cpu0.ru_stime, 3),
        "peak_mb": round(peak_kb / 1024.0, 1) if peak_kb >= 0 else -1.0,
        "learn_s": round(timing["total"], 3),
        "stages_s": {k: round(v, 3) for k, v in timing.items() if k != "total"},
    }


def bench_long(
    minutes: float = 10.0,
    seed: int = BENCH_SEED,
    out: Callable[[str], None] = lambda line: None,
    advance: Callable[[str, int, int], None] = lambda what, done, total: None,
) -> dict[str, Any]:
    """Learning a ``minutes``-long 500 Hz recording with real motion throughout
    (:func:`long_recording` of the bench recording), beside the bench recording itself, each in
    a ``cobt learn`` process of its own: the time per sample says whether learning is linear.
    ``advance(what, steps done, steps)`` is told what runs."""
    figures: dict[str, Any] = {"minutes": minutes, "cores": os.cpu_count()}
    with tempfile.TemporaryDirectory() as tmp:
        bench_csv = Path(tmp) / "bench.csv"
        advance("recording the bench demonstration", 0, 3)
        write_csv(record(BENCH_TASK, seed=seed), bench_csv)
        short = read_csv(bench_csv)
        rows: dict[str, dict[str, Any]] = {}
        env = as_installed(Path(tmp) / "pycache")
        _learn_child(bench_csv, Path(tmp) / "kb_compile", env)  # compiles the bytecode, uncounted
        for label, demo in (("bench", short), ("long", long_recording(short, minutes))):
            csv = Path(tmp) / f"{label}.csv"
            advance(f"learning the {label} recording", 1 + len(rows), 3)
            if label != "bench":
                demo.write_csv(csv)
            run = _learn_child(csv, Path(tmp) / f"kb_{label}", env)
            run.update(samples=demo.n_samples, duration_s=round(demo.duration, 1))
            run["file_mb"] = round(csv.stat().st_size / 1e6, 1)
            run["us_per_sample"] = round(1e6 * run["learn_s"] / demo.n_samples, 2)
            rows[label] = run
            out(
                f"{label} recording: {demo.n_samples} samples ({demo.duration:.0f} s, "
                f"{run['file_mb']:.0f} MB of CSV): `cobt learn` {run['wall_s']:.2f} s wall, "
                f"{run['cpu_s']:.2f} s CPU, peak {run['peak_mb']:.0f} MB; learning "
                f"{run['learn_s']:.2f} s = {run['us_per_sample']:.1f} µs a sample ("
                + ", ".join(f"{k} {v:.2f}" for k, v in run["stages_s"].items())
                + " s)"
            )
    advance("done", 3, 3)
    figures.update(rows)
    figures["per_sample_ratio"] = round(
        rows["long"]["us_per_sample"] / rows["bench"]["us_per_sample"], 2
    )
    out(
        f"time a sample, long against bench recording: {figures['per_sample_ratio']:.2f}× "
        "(1.0: learning is linear in the number of samples)"
    )
    return figures


def as_installed(cache: Path) -> dict[str, str]:
    """The environment of a ``cobt`` process as an installed package runs: its modules' bytecode
    compiled once and kept (in ``cache``, outside the checkout) even where the environment says
    not to write it (``PYTHONDONTWRITEBYTECODE``, set on some CI machines), as pip compiles an
    installed package's; otherwise every run compiles each module from source again."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env["PYTHONPYCACHEPREFIX"] = str(cache)
    return env


def learn_process(csv: Path, kb_dir: Path, repeats: int) -> dict[str, float]:
    """``cobt learn CSV --json`` as a user runs it, ``repeats`` times after one run that compiles
    the bytecode (:func:`as_installed`): the median wall time of the process, of its in-process
    learning (``timing_s.total``) and of a bare interpreter's start (``python -c pass``), s. The
    rest of the process is imports (and printing the answer)."""
    env = as_installed(kb_dir.parent / "pycache")
    walls, learns, starts = [], [], []
    for k in range(repeats + 1):
        command = [sys.executable, "-m", "cobt.cli", "learn", str(csv), "--name", f"p{k}"]
        t0 = time.perf_counter()
        done = subprocess.run(
            [*command, "--kb", str(kb_dir), "--json"],
            check=True,
            capture_output=True,
            text=True,
            env=env,
        )
        wall = time.perf_counter() - t0
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", "pass"], check=True, env=env)
        start = time.perf_counter() - t0
        if k:  # the first run compiled the bytecode
            walls.append(wall)
            learns.append(json.loads(done.stdout)["timing_s"]["total"])
            starts.append(start)
    wall, learn, start = (statistics.median(x) for x in (walls, learns, starts))
    return {
        "wall": round(wall, 3),
        "learn": round(learn, 4),
        "start": round(start, 3),
        "imports": round(wall - learn - start, 3),
    }


def bench_eval(out: Callable[[str], None] = lambda line: None) -> float:
    """Wall seconds of ``cobt eval --tasks all --trials 20 --reactive 5 --jobs 2``."""
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        subprocess.run(
            [sys.executable, "-m", "cobt.cli", "eval", "--tasks", "all", "--trials", "20"]
            + ["--reactive", "5", "--jobs", "2", "--out", tmp],
            check=False,
            capture_output=True,
        )
        wall = round(time.perf_counter() - t0, 1)
    out(f"evaluation (cobt eval --tasks all --trials 20 --reactive 5 --jobs 2): {wall:.0f} s")
    return wall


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
    advance: Callable[[str, int, int], None] = lambda what, done, total: None,
) -> list[NoviceRow]:
    """Novice demonstrations, one per seed: record (``cobt record TASK --novice --seed N``),
    learn as segmented (the conflicts), learn with ``--repair``, and run the repaired skill once
    in a fresh scene (``cobt run --trials 1 --seed trial_seed``). Prints a row per seed and the
    totals; CSVs and the knowledge base go to ``out_dir`` (default: a temporary directory).
    ``advance(what, seeds done, seeds)`` is told which seed runs."""
    seeds = list(seeds)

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
        for k, seed in enumerate(seeds):
            advance(f"seed {seed}", k, len(seeds))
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
    advance: Callable[[str, int, int], None] = lambda what, done, total: None,
) -> dict:
    """``cobt query`` over a knowledge base of ``skills`` skills, learned from ``demos``
    recorded pick-and-place demonstrations (half of them a novice's) and stored under distinct
    names: the median time of each query in the process (``query()``: reading every skill's
    derived facts, grounding and solving) and of one whole ``cobt query`` command (interpreter
    start and imports included). ``advance(what, steps done, steps)`` is told what runs."""

    figures: dict = {"skills": skills, "query_ms": {}}
    steps = demos + 1 + len(QUERIES) + 1
    with tempfile.TemporaryDirectory() as tmp:
        kb = KnowledgeBase(Path(tmp) / "kb")
        learned = []
        for k in range(demos):
            advance(f"recording and learning demonstration {k + 1}", k, steps)
            csv = Path(tmp) / f"{k}.csv"
            write_csv(record("pick_place", seed=seed + k, novice=k % 2 == 1), csv)
            learned.append(learn_file(csv, f"demo{k}", kb, store=False, repair=True))
        t0 = time.perf_counter()
        advance(f"storing {skills} skills", demos, steps)
        for i in range(skills):
            kb.save(dataclasses.replace(learned[i % demos], name=f"skill{i:03d}"))
        out(
            f"knowledge base: {skills} skills from {demos} demonstrations, stored in "
            f"{time.perf_counter() - t0:.1f} s"
        )
        # CPU time beside wall time: on a shared machine the wall clock also counts waiting.
        # In the process (isolated=False) and, as a user's query runs, in the sandbox's worker.
        query(kb, QUERIES[0])  # the sandbox's forkserver starts once, not in a timed query
        for n, q in enumerate(QUERIES):
            advance(f"query {n + 1}", demos + 1 + n, steps)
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
        advance("the whole `cobt query` command", steps - 1, steps)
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


@dataclass(frozen=True)
class TableRow:
    """One demonstration of ``cobt bench tables``: whether the ``style`` recording of ``task`` at
    ``seed`` learned the task's expected table, and if not, what it learned (or why not)."""

    task: str
    style: str
    seed: int
    ok: bool
    detail: str


def table_row(task: str, style: str, seed: int) -> TableRow:
    """Record ``task`` at ``seed`` in ``style``, learn it, and compare with its expected table."""
    try:
        rec = record(task, seed=seed, style=style)
        demo = from_arrays(rec.t, rec.ee, rec.gripper, rec.objects, source=f"{task}:{seed}")
        learned = table_of(learn(demo, f"{task}_{seed}"))
    except CobtError as exc:
        return TableRow(task, style, seed, False, f"{type(exc).__name__}: {exc}")
    if learned == expected_table(task):
        return TableRow(task, style, seed, True, "")
    return TableRow(task, style, seed, False, " | ".join(label for label, _, _ in learned))


def bench_tables(
    tasks: Iterable[str],
    seeds: Iterable[int],
    styles: Iterable[str],
    jobs: int = 1,
    out: Callable[[str], None] = lambda line: None,
    advance: Callable[[str, int, int], None] = lambda what, done, total: None,
) -> list[TableRow]:
    """Every task recorded at every seed in every style and learned (``jobs`` processes), seed by
    seed: a line per demonstration as it is done, then per task and style how many seeds gave the
    task's table. ``advance(what, demonstrations done, demonstrations)`` as each is done."""
    tasks, seeds, styles = list(tasks), list(seeds), list(styles)
    work = [(task, style, seed) for seed in seeds for task in tasks for style in styles]
    rows: list[TableRow] = []
    advance("recording and learning", 0, len(work))
    with ProcessPoolExecutor(jobs) as pool:
        for row in pool.map(table_row, *zip(*work, strict=True)):
            rows.append(row)
            advance(f"{row.task} {row.style} seed {row.seed}", len(rows), len(work))
            verdict = "ok" if row.ok else f"MISSED  {row.detail}"
            out(f"{row.task:<14} {row.style:<10} seed {row.seed:>3}  {verdict}")
    out(f"expected tables learned, seeds {_span(seeds)}:")
    out(f"{'task':<14}" + "".join(f"{style:>12}" for style in styles))
    for task in tasks:
        cells = []
        for style in styles:
            mine = [r for r in rows if r.task == task and r.style == style]
            cells.append(f"{sum(r.ok for r in mine)}/{len(mine)}")
        out(f"{task:<14}" + "".join(f"{c:>12}" for c in cells))
    return rows


# --- kill -9 during learns ----------------------------------------------------------------------

KILL_NAMES = ("a", "b", "c")
"""The skills the killed learns write: two stored before, one new."""
KILL_WINDOW_S = 0.1  # a learn's store stage takes 35–65 ms on the loaded 2-core machine


def _tmp_entries(root: Path) -> int:
    """``.tmp-`` entries (interrupted writes) anywhere under ``root``."""
    return sum(n.startswith(".tmp-") for _, dirs, files in os.walk(root) for n in (*dirs, *files))


def bench_kills(
    kills: int = 100, seed: int = 0, out: Callable[[str], None] = print
) -> dict[str, Any]:
    """``cobt learn`` processes killed with SIGKILL while they store, ``kills`` times, on one
    knowledge base holding two skills learned before; then the knowledge base opened again and
    every skill and version read. Each learn is watched (a poll of the knowledge base's folders
    every 0.5 ms, after the previous kill's leftovers were cleaned by opening it) until its write
    begins (a ``.tmp-`` entry appears) and killed a random 0–KILL_WINDOW_S later, so kills land
    anywhere from the first file written to after the pointer swap; a learn
    whose write is not seen before it exits counts as finished. Counts, after the reopen:
    leftovers, unreadable versions, and lost skills (stored before, or by a learn that exited
    0, and no longer loading, or with fewer versions than learns that finished)."""
    import random
    import signal

    rng = random.Random(seed)
    with tempfile.TemporaryDirectory() as tmp_dir:
        tmp = Path(tmp_dir)
        write_csv(record("pick_place", seed=seed), tmp / "demo.csv")
        root = tmp / "kb"
        kb = KnowledgeBase(root)
        for name in KILL_NAMES[:2]:
            learn_file(tmp / "demo.csv", name, kb)
        command = [sys.executable, "-m", "cobt.cli", "learn", str(tmp / "demo.csv"), "--kb"]
        finished = dict.fromkeys(KILL_NAMES, 0)
        finished.update(a=1, b=1)
        killed, unseen, left, not_cleaned = 0, 0, 0, 0
        for _ in range(kills):
            # what the last kill left, cleaned by the next open (so no stale entry is taken for
            # the next learn's write)
            left += _tmp_entries(root) > 0
            KnowledgeBase(root)
            not_cleaned += _tmp_entries(root)
            name = rng.choice(KILL_NAMES)
            proc = subprocess.Popen(
                [*command, str(root), "--name", name],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
            while proc.poll() is None and not _tmp_entries(root):
                time.sleep(0.0005)
            if proc.poll() is None:
                time.sleep(rng.uniform(0.0, KILL_WINDOW_S))
                if proc.poll() is None:
                    os.kill(proc.pid, signal.SIGKILL)
                    killed += 1
            else:
                unseen += 1
            if proc.wait() == 0:
                finished[name] += 1
        before = _tmp_entries(root)
        kb = KnowledgeBase(root)  # the next open cleans what the kills left
        after = _tmp_entries(root)
        unreadable, lost = 0, []
        for name, done in finished.items():
            if not done:
                continue
            try:
                kb.load(name)
                versions = kb.history(name)
            except CobtError:
                lost.append(name)
                continue
            unreadable += sum(v.problem != "" for v in versions)
            if len(versions) < done:
                lost.append(name)
        stored = sum(len(kb.history(n)) for n in kb.names())
    figures = {
        "learns": kills,
        "killed_while_storing": killed,
        "finished_first": sum(finished.values()) - 2,
        "write_not_seen": unseen,
        "versions_stored": stored,
        "kills_that_left_leftovers": left + (before > 0),
        "leftovers_after_open": after + not_cleaned,
        "unreadable_versions": unreadable,
        "lost_skills": len(lost),
    }
    out(
        f"{kills} `cobt learn` processes, each killed with SIGKILL 0–{1e3 * KILL_WINDOW_S:.0f} ms "
        "after its write began: "
        f"{killed} killed while storing, {figures['finished_first']} finished first "
        f"({unseen} without their write seen); {stored} versions stored in all; "
        f"{figures['kills_that_left_leftovers']} kills left .tmp- leftovers, "
        f"{figures['leftovers_after_open']} remained after the next open; {unreadable} "
        f"unreadable versions; {len(lost)} lost skills"
    )
    return figures
