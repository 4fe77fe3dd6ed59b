"""The evaluation protocol (design §10): each task learned from one recorded demonstration (a
composite task from its single-skill demonstrations, composed), then run in fresh scenes — normal
trials (for a single skill, every second one in the reverse direction; a composite has no reverse
direction) and reactive trials, in which the harness moves the target or the goal object while the
sub-tasks run.

``cobt eval`` prints the paper's table beside the paper's figures and writes ``results.json`` and a
chart.
"""

from __future__ import annotations

import json
import multiprocessing
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from importlib import import_module
from pathlib import Path
from typing import Any

import numpy as np

from ..composition import compose_from_kb, load_composite, save_composite, save_scene
from ..errors import SimulationError
from ..knowledge_base import KnowledgeBase
from ..pipeline import learn_file
from .reactive import ReactiveHarness
from .recorder import record, write_csv
from .tasks import goal_scene
from .trial import TrialResult, run_trial


@dataclass
class TaskResult:
    """The figures of one task: successes over trials, the demonstration's duration and the
    programming time (demonstration → stored tree), seconds."""

    task: str
    normal_success: int = 0
    normal_trials: int = 0
    reactive_success: int = 0
    reactive_trials: int = 0
    demo_time_s: float = 0.0
    programming_time_s: float = 0.0
    failures: list[dict] = field(default_factory=list)
    failure_sheet: str = ""  # key frames of the first failed trial, when one failed

    def as_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass(frozen=True)
class CompositeEvaluation:
    """How ``cobt eval`` runs a composite task: ``demonstrations`` (skill name, demonstrated task)
    recorded and learned one by one; the goal scene captured from the task's goal arrangement;
    ``reactive_moves`` for :class:`~cobt.sim.reactive.ReactiveHarness`; ``layout_ok`` the dotted path of the
    task's start-layout rule (what a reactive move must keep); ``judge_places``: whether each
    target must also lie within PLACE_TOLERANCE_M of its composed place (kitting: design §10's
    criterion) or the task's own success check alone decides (drawer pick-and-place)."""

    task: str
    demonstrations: tuple[tuple[str, str], ...]
    reactive_moves: tuple[tuple[int, str, str, float], ...]
    layout_ok: str = ""
    judge_places: bool = True

    def layout_rule(self) -> Callable[[dict, str], bool] | None:
        if not self.layout_ok:
            return None
        module, _, attr = self.layout_ok.rpartition(".")
        return getattr(import_module(module), attr)


COMPOSITE_EVALUATIONS: dict[str, CompositeEvaluation] = {
    # Each piece moved while the hand reaches for it; the tray (the first piece on it, left
    # behind) while the hand reaches for the second; the third piece, just placed, while the hand
    # retreats from it.
    "kitting": CompositeEvaluation(
        "kitting",
        (("kit_cube", "kit_cube"), ("kit_cylinder", "kit_cylinder"), ("kit_block", "kit_block")),
        ((1, "reach", "target", 0.4), (2, "reach", "goal", 0.4), (3, "retreat", "target", 0.5)),
        "cobt.sim.scenes.kitting.layout_ok",
    ),
    # The cube moved while the hand reaches for the drawer's handle and again while it reaches
    # for the cube; the cabinet (drawer open) while the cube is carried to it.
    "drawer_pick_place": CompositeEvaluation(
        "drawer_pick_place",
        (("open_drawer", "drawer"), ("cube_to_tray", "pick_place")),
        ((1, "reach", "cube", 0.4), (2, "reach", "target", 0.4), (2, "transport", "goal", 0.3)),
        "cobt.sim.scenes.drawer_pick_place.layout_ok",
        judge_places=False,  # success: the cube anywhere inside the opened drawer (design §10)
    ),
}


def _trial_job(args: tuple, render: str | None = None) -> TrialResult:
    """One trial of the evaluation, in a worker process: (kb dir, skill or composite name, task,
    seed, reverse, reactive, perturbation level); ``render`` a file to draw it in."""
    kb_dir, name, task, seed, reverse, reactive, cell = args
    kb = KnowledgeBase(kb_dir)
    spec = COMPOSITE_EVALUATIONS.get(task)
    if spec is None:
        skill = kb.load(name)
        perturb = ReactiveHarness(skill, task, seed) if reactive else None
        return run_trial(
            skill, task, seed, reverse=reverse, perturb=perturb, cell=cell, render=render
        )
    composite = load_composite(kb, name)
    perturb = (
        ReactiveHarness(
            composite.skills, task, seed, spec.reactive_moves, spec.layout_rule(), composite=True
        )
        if reactive
        else None
    )
    return run_trial(
        composite.skills,
        task,
        seed,
        perturb=perturb,
        composite=name,
        judge_task=True,
        judge_places=spec.judge_places,
        cell=cell,
        render=render,
    )


def _learn(
    task: str,
    skill: str,
    seed: int,
    out_dir: Path,
    kb: KnowledgeBase,
    advance: Callable[[str, int, int], None],
) -> tuple[float, float, int]:
    """Record one demonstration of ``task`` and learn it as ``skill``: (its duration s, the
    programming time s, the number of actions)."""
    advance(f"recording {task}" if skill == task else f"recording {skill}", 0, 0)
    rec = record(task, seed=seed)
    advance(f"learning {skill}", 0, 0)
    csv = out_dir / f"{skill}.csv"
    write_csv(rec, csv)
    t0 = time.perf_counter()
    learned = learn_file(csv, skill, kb)
    return float(rec.t[-1] - rec.t[0]), time.perf_counter() - t0, len(learned.actions)


def _prepare(
    task: str,
    trials: int,
    reactive: int,
    seed: int,
    out_dir: Path,
    cell: str = "none",
    advance: Callable[[str, int, int], None] = lambda what, done, total: None,
) -> tuple[TaskResult, list[tuple], list[str]]:
    """Record the demonstration(s) of ``task`` and learn (and compose) it in ``out_dir``: its
    result so far (demonstration and programming time), its trials as :func:`_trial_job`'s
    arguments (normal ones, then reactive ones) and the lines it has to say. Runs in a worker
    process of the evaluation's pool, or in the evaluation's own."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    kb = KnowledgeBase(out_dir / "kb")
    spec = COMPOSITE_EVALUATIONS.get(task)
    lines = []
    if spec is None:
        demo_s, programming, n = _learn(task, task, seed, out_dir, kb, advance)
        result = TaskResult(
            task, demo_time_s=round(demo_s, 2), programming_time_s=round(programming, 3)
        )
        lines.append(
            f"{task}: demonstration {result.demo_time_s:.1f} s, learned {n} actions "
            f"in {programming:.2f} s"
        )
        reverse = [k % 2 == 1 for k in range(trials)]
    else:
        demo_s = programming = 0.0
        for k, (skill, demo_task) in enumerate(spec.demonstrations):
            # separate demonstrations, each its own seed
            d, p, n = _learn(demo_task, skill, seed + k, out_dir, kb, advance)
            demo_s, programming = demo_s + d, programming + p
            lines.append(
                f"{task}: {skill} from one {demo_task} demonstration ({d:.1f} s), {n} actions"
            )
        advance(f"composing {task}", 0, 0)
        scene = goal_scene(task, seed)
        save_scene(scene, out_dir / "scene.json")
        t0 = time.perf_counter()
        composite = compose_from_kb(scene, task, kb)
        save_composite(kb, composite)
        programming += time.perf_counter() - t0
        lines.append(
            f"{task}: composed {', '.join(c.step.skill for c in composite.components)} from "
            f"{out_dir / 'scene.json'} ({composite.timing_s['total'] * 1000:.0f} ms)"
        )
        result = TaskResult(
            task, demo_time_s=round(demo_s, 2), programming_time_s=round(programming, 3)
        )
        reverse = [False] * trials
    jobs_list = [
        (str(kb.root), task, task, seed * 1000 + k, reverse[k], False, cell) for k in range(trials)
    ]
    jobs_list += [
        (str(kb.root), task, task, seed * 1000 + 500 + k, False, True, cell)
        for k in range(reactive)
    ]
    return result, jobs_list, lines


def _time_limit(result: TaskResult) -> float:
    """The simulated seconds a trial of the task may run (:func:`cobt.executor.time_limit` of
    its skills, from their demonstrations' total duration): what orders the trials, longest
    first."""
    spec = COMPOSITE_EVALUATIONS.get(result.task)
    skills = 1 if spec is None else len(spec.demonstrations)
    return 2.0 * result.demo_time_s + 20.0 * skills


def evaluate_task(
    task: str, trials: int, reactive: int, seed: int, out_dir: Path, **options: Any
) -> TaskResult:
    """:func:`evaluate_tasks` of the one task ``task``, in ``out_dir`` itself: record its
    demonstration(s), learn (and compose), run its ``trials`` normal and ``reactive`` reactive
    trials; ``options`` are evaluate_tasks' (``jobs``, ``progress``, ``cell``, ``advance``)."""
    return evaluate_tasks([task], trials, reactive, seed, out_dir, nest=False, **options)[0]


def evaluate_tasks(
    tasks: list[str],
    trials: int,
    reactive: int,
    seed: int,
    out_dir: Path,
    jobs: int = 1,
    progress: Callable[[str], None] = lambda line: None,
    cell: str = "none",
    advance: Callable[[str, int, int], None] = lambda what, done, total: None,
    nest: bool = True,
) -> list[TaskResult]:
    """Record the demonstration(s) of each of ``tasks``, learn (and compose), run ``trials``
    normal and ``reactive`` reactive trials, each task in ``out_dir``/TASK (``nest`` False: one
    task, in ``out_dir``); ``progress`` gets a line per step and per trial; ``cell``: the
    perturbation level the trials run at (:data:`cobt.sim.cell.LEVELS`); ``advance(what, trials
    done, trials)`` is told what runs now (for a progress line). The tasks share one pool of
    ``jobs`` processes: every task's demonstrations
    are recorded and learned side by side, then all trials of all tasks are queued together,
    the tasks whose trials may run longest first, so that no process waits for another to end
    a task (the last trials are the shortest). Each trial's outcome depends on its arguments
    alone, so the results are those of a serial run (``jobs`` 1); a trial is said when it
    ends, each numbered as a serial run numbers it."""
    out_dir = Path(out_dir)
    dirs = [out_dir / t if nest else out_dir for t in tasks]
    pool = ProcessPoolExecutor(max_workers=jobs) if jobs > 1 else None
    try:
        if pool is None:
            prepared = []
            for t, d in zip(tasks, dirs, strict=True):
                prepared.append(_prepare(t, trials, reactive, seed, d, cell, advance))
                for line in prepared[-1][2]:
                    progress(line)
        else:
            advance(f"recording and learning {', '.join(tasks)}", 0, 0)
            # composites first: their several demonstrations take longest to record
            longest = sorted(
                range(len(tasks)),
                key=lambda i: (
                    -len(getattr(COMPOSITE_EVALUATIONS.get(tasks[i]), "demonstrations", "x"))
                ),
            )
            futures = {
                i: pool.submit(_prepare, tasks[i], trials, reactive, seed, dirs[i], cell)
                for i in longest
            }
            prepared = []
            for i in range(len(tasks)):
                prepared.append(futures[i].result())
                for line in prepared[-1][2]:
                    progress(line)
        results = [r for r, _, _ in prepared]
        work = [(i, job) for i, (_, jobs_list, _) in enumerate(prepared) for job in jobs_list]
        run_trials(results, work, pool, progress, advance)
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)  # after an error, the trials not begun
    failed = [
        (result, jobs_list, d)
        for result, (_, jobs_list, _), d in zip(results, prepared, dirs, strict=True)
        if result.failures
    ]
    for k in range(0, len(failed), jobs):  # ``jobs`` sheets at a time
        _draw_first_failures(failed[k : k + jobs], progress, advance)
    return results


def run_trials(
    results: list[TaskResult],
    work: list[tuple[int, tuple]],
    pool: ProcessPoolExecutor | None,
    progress: Callable[[str], None],
    advance: Callable[[str, int, int], None],
) -> None:
    """Run every trial of ``work`` ((index of its task's result, :func:`_trial_job`'s
    arguments)) in ``pool`` (None: here, in order), each said as it ends, and add them to
    their tasks' results in the order of ``work`` (what a serial run adds). In a pool the trials
    of the tasks with the longest time limit go first."""
    totals = {i: sum(1 for j, _ in work if j == i) for i in range(len(results))}
    numbers, counted = [], dict.fromkeys(totals, 0)
    for i, _ in work:  # each trial's number within its task, as a serial run counts them
        counted[i] += 1
        numbers.append(counted[i])

    def say(n: int, r: TrialResult, done: int) -> None:
        i, job = work[n]
        progress(_line(results[i].task, job, r, numbers[n], totals[i]))
        advance("running", done, len(work))

    advance("running", 0, len(work))
    outcomes: list[TrialResult] = []
    if pool is None:
        for n, (_, job) in enumerate(work):
            outcomes.append(_trial_job(job))
            say(n, outcomes[-1], n + 1)
    else:
        order = sorted(
            range(len(work)),
            key=lambda n: (-_time_limit(results[work[n][0]]), not work[n][1][5], n),
        )
        futures = {pool.submit(_trial_job, work[n][1]): n for n in order}
        for done, future in enumerate(as_completed(futures), 1):
            say(futures[future], future.result(), done)
        outcomes = [f.result() for f in sorted(futures, key=futures.__getitem__)]
    for (i, job), r in zip(work, outcomes, strict=True):
        _add(results[i], job, r)


def _kind(job: tuple, r: TrialResult) -> str:
    return "reactive" if job[5] else ("reverse" if r.reverse else "normal")


def _line(task: str, job: tuple, r: TrialResult, n: int, total: int) -> str:
    """The progress line of trial ``r`` of ``job``, the ``n``th of ``total`` of ``task``."""
    return (
        f"  {task} {n:>3}/{total} {_kind(job, r):<8} seed {r.seed:<6} "
        f"{'ok  ' if r.success else 'FAIL'} {r.reason}"
    )


def _add(result: TaskResult, job: tuple, r: TrialResult) -> None:
    """Add trial ``r`` of ``job`` to ``result``, a failure with the command that replays it
    alone."""
    task, is_reactive, kb_root = result.task, job[5], job[0]
    if is_reactive:
        result.reactive_trials += 1
        result.reactive_success += r.success
    else:
        result.normal_trials += 1
        result.normal_success += r.success
    if not r.success:
        result.failures.append(
            {
                **r.as_dict(),
                "kind": _kind(job, r),
                "replay": f"cobt run {task} --kb {kb_root} --task {task} --seed {r.seed}"
                + (" --reverse" if r.reverse else "")
                + (" --reactive" if is_reactive else "")
                + (f" --perturb {job[6]}" if job[6] != "none" else ""),
            }
        )


def _draw_first_failures(
    failed: list[tuple[TaskResult, list[tuple], Path]],
    progress: Callable[[str], None],
    advance: Callable[[str, int, int], None],
) -> None:
    """Re-run the first failed trial of each (result, its trials' arguments, its directory) of
    ``failed`` with rendering on, side by side: its key frames in DIRECTORY/failed_trial_SEED.png
    (``result.failure_sheet``)."""
    drawing = []
    for result, jobs_list, out_dir in failed:
        first = result.failures[0]
        job = next(
            j for j in jobs_list if j[3] == first["seed"] and j[5] == (first["kind"] == "reactive")
        )
        drawing.append((result, first["seed"], out_dir / f"failed_trial_{first['seed']}.png", job))
    what = ", ".join(f"{seed} of {result.task}" for result, seed, _, _ in drawing)
    advance(f"drawing the failed trial {what}", 0, 0)
    # Each in a process of its own: a second offscreen GL context after a failed one aborted
    # the whole evaluation in libc++ (seen at the end of a 175-trial run), losing its results.
    spawn = multiprocessing.get_context("spawn")
    renderers = [ProcessPoolExecutor(1, mp_context=spawn) for _ in drawing]
    try:
        futures = [
            one.submit(_trial_job, job, str(sheet))
            for one, (_, _, sheet, job) in zip(renderers, drawing, strict=True)
        ]
        for future, (result, seed, sheet, _) in zip(futures, drawing, strict=True):
            task = result.task
            try:
                future.result()
                if not sheet.is_file():
                    progress(f"{task}: could not draw the failed trial {seed}: no sheet written")
                    continue
                result.failure_sheet = str(sheet)
                progress(f"{task}: key frames of the failed trial {seed} -> {sheet}")
            except SimulationError as exc:  # no offscreen GL: the figures stand without it
                progress(f"{task}: could not draw the failed trial {seed}: {exc}")
            except BrokenProcessPool:
                progress(f"{task}: could not draw the failed trial {seed}: the renderer died")
    finally:
        for one in renderers:
            one.shutdown()


def write_results(results: list[TaskResult], out_dir: Path) -> Path:
    path = out_dir / "results.json"
    path.write_text(json.dumps({"tasks": [r.as_dict() for r in results]}, indent=2) + "\n")
    return path


# The paper reports these overall figures (design §10 and the paper's abstract); its per-task
# table is not reproduced here.
PAPER_OVERALL = {"success": 0.93, "programming_time_s": 7.5}
# The paper's seven tasks, in its order: what ``cobt eval --tasks all`` runs. Other registered
# tasks (the single-piece kitting demonstrations kit_cube, …) can be named one by one.
PAPER_TASKS = (
    "pick_place",
    "insert",
    "erasing",
    "drawer",
    "pouring",
    "kitting",
    "drawer_pick_place",
)


def format_table(results: list[TaskResult]) -> str:
    rows = [("task", "normal", "reactive", "demo time", "programming time")]
    for r in results:
        rows.append(
            (
                r.task,
                f"{r.normal_success}/{r.normal_trials}",
                f"{r.reactive_success}/{r.reactive_trials}",
                f"{r.demo_time_s:.1f} s",
                f"{r.programming_time_s:.2f} s",
            )
        )
    n = sum(r.normal_trials + r.reactive_trials for r in results)
    k = sum(r.normal_success + r.reactive_success for r in results)
    prog = np.mean([r.programming_time_s for r in results]) if results else 0.0
    rows.append(
        ("overall", f"{k}/{n} = {100 * k / max(n, 1):.0f} %", "", "", f"{prog:.2f} s (mean)")
    )
    rows.append(
        (
            "paper",
            f"~{PAPER_OVERALL['success'] * 100:.0f} %",
            "",
            "",
            f"{PAPER_OVERALL['programming_time_s']:.1f} s (mean)",
        )
    )
    widths = [max(len(r[i]) for r in rows) for i in range(5)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def write_chart(results: list[TaskResult], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [r.task for r in results]
    normal = [100 * r.normal_success / max(r.normal_trials, 1) for r in results]
    reactive = [100 * r.reactive_success / max(r.reactive_trials, 1) for r in results]
    x = np.arange(len(names))
    fig, ax = plt.subplots(figsize=(1.6 + 1.3 * len(names), 3.6))
    ax.bar(x - 0.2, normal, 0.4, label="normal (half reverse)")
    ax.bar(x + 0.2, reactive, 0.4, label="reactive")
    ax.axhline(100 * PAPER_OVERALL["success"], color="gray", ls="--", lw=1, label="paper, overall")
    ax.set_xticks(x, names)
    ax.set_ylim(0, 105)
    ax.set_ylabel("success (%)")
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title("CoBT in simulation: one demonstration per task")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
