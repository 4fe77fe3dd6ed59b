"""``cobt record``, ``run``, ``demo``, ``eval``, ``bench``: everything that drives the simulator."""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path

from .. import bench
from ..composition import load_composite, save_scene
from ..knowledge_base import KnowledgeBase
from ..sim.evaluation import (
    COMPOSITE_EVALUATIONS,
    PAPER_TASKS,
    evaluate_tasks,
    format_table,
    write_chart,
    write_results,
)
from ..sim.reactive import ReactiveHarness
from ..sim.recorder import record, write_csv
from ..sim.tasks import TASKS, goal_scene
from ..sim.trial import TrialResult, run_trial
from . import build_parser, common
from . import skills as skills_cli
from .progress import Progress, wanted


def cmd_record(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    with Progress(f"record {args.task}", unit="samples") as line:
        rec = record(
            args.task,
            seed=args.seed,
            novice=args.novice,
            style=args.style,
            advance=line.hook(f"record {args.task}"),
        )
        out = Path(args.output)
        if out.parent and not out.parent.exists():
            out.parent.mkdir(parents=True)
        line.advance(f"record {args.task}: writing the CSV", len(rec.t))
        write_csv(rec, out)
    n = len(rec.t)
    print(
        f"recorded {args.task} (seed {args.seed}{', novice' if args.novice else ''}"
        f"{', continuous' if args.style == 'continuous' else ''}): {n} samples, "
        f"{rec.t[-1] - rec.t[0]:.1f} s at {n / max(rec.t[-1] - rec.t[0], 1e-9):.0f} Hz, objects "
        f"{', '.join(rec.objects)} -> {out}  ({time.perf_counter() - t0:.1f} s)"
    )
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    if (kb := skills_cli._composite(args)) is not None:
        if args.engine != "py_trees" or args.groot:
            return _refused(
                f"{args.name!r} is a composite skill; composites run in py_trees only (their "
                "XML loads in BehaviorTree.CPP, `cobt show NAME --xml FILE`)"
            )
        return _run_composite(args, kb)
    skill = common.kb(args).load(args.name)
    groot_port = None
    if args.groot:
        if args.engine != "btcpp":
            return _refused("--groot publishes the BehaviorTree.CPP tree: add --engine btcpp")
        from ..btcpp import GROOT_PORT, probe_groot  # BT.CPP's bindings only when asked for

        why_not = probe_groot(GROOT_PORT)
        if why_not is None:
            groot_port = GROOT_PORT
            print(
                f"Groot2: publishing on port {GROOT_PORT} (Groot2 → Monitor → localhost, port "
                f"{GROOT_PORT}); the simulation runs faster than real time",
                flush=True,
            )
        else:
            print(f"Groot2: NOT publishing: {why_not}; running without Groot2", flush=True)
    if skill.conflicted and not args.force:
        kinds = ", ".join(sorted({c.kind for c in skill.conflicts}))
        return _refused(
            f"skill {skill.name!r} has conflicts ({kinds}); its tree may loop. "
            "Re-learn it, or pass --force to run it anyway."
        )

    def trial(k: int, seed: int) -> TrialResult:
        perturb = ReactiveHarness(skill, args.task, seed) if args.reactive else None
        return run_trial(
            skill,
            args.task,
            seed,
            reverse=args.reverse,
            render=args.render if k == 0 else None,
            perturb=perturb,
            engine=args.engine,
            groot_port=groot_port,
            cell=args.perturb,
        )

    kb_flag = f" --kb {args.kb}" if args.kb else ""
    kb_flag += " --engine btcpp" if args.engine == "btcpp" else ""
    options = f"{' --reverse' if args.reverse else ''}{' --reactive' if args.reactive else ''}"
    options += "" if args.perturb == "none" else f" --perturb {args.perturb}"
    return _trials(
        args,
        trial,
        lambda seed: (
            f"    replay it alone: cobt run {skill.name}{kb_flag} --task {args.task} "
            f"--seed {seed}{options} --render trial.mp4"
        ),
    )


def _refused(message: str) -> int:
    """``cobt run`` refusing to run: ``cobt: message`` on stderr, exit status 2."""
    print(f"cobt: {message}", file=sys.stderr)
    return 2


def _trials(
    args: argparse.Namespace,
    trial: Callable[[int, int], TrialResult],
    replay: Callable[[int], str] | None = None,
) -> int:
    """Run ``args.trials`` trials, trial k (from 0) as ``trial(k, args.seed + k)``, a line each
    (and, for a failed one, ``replay(seed)``), then the tally; the exit status."""
    ok = 0
    for k in range(args.trials):
        seed = args.seed + k
        r = trial(k, seed)
        ok += r.success
        mark = "ok  " if r.success else "FAIL"
        print(
            f"trial {k + 1:>3}/{args.trials} seed {seed:<5} {mark} {r.sim_time_s:6.1f} s sim "
            f"{r.wall_time_s:5.1f} s wall  {r.reason}",
            flush=True,
        )
        if not r.success and replay is not None:
            print(replay(seed), flush=True)
    if args.render:
        print(f"trial 1 drawn in {args.render}")
    print(f"{ok}/{args.trials} succeeded")
    return 0 if ok == args.trials else 1


def cmd_demo(args: argparse.Namespace) -> int:
    """Record, learn, show and run: the whole pipeline once."""
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    csv = out / "demo.csv"
    kb_dir = str(out / "kb")
    print(f"== 1. record a hand-guided pick-and-place in simulation -> {csv}")
    # Each step is the command a user would type, parsed by the same parser (its defaults).
    parse = build_parser().parse_args
    cmd_record(parse(["record", "pick_place", "-o", str(csv), "--seed", str(args.seed)]))
    print("\n== 2. learn it")
    skills_cli.cmd_learn(parse(["learn", str(csv), "--name", "cube_to_tray", "--kb", kb_dir]))
    print("\n== 3. the learned tree")
    xml = str(out / "cube_to_tray.xml")
    skills_cli.cmd_show(parse(["show", "cube_to_tray", "--kb", kb_dir, "--xml", xml]))
    rc = 0
    for reverse in (False, True):
        print(
            f"\n== 4{'b' if reverse else 'a'}. run {args.trials} {'reverse ' if reverse else ''}trials "
            "from new random start poses"
        )
        argv = [
            "run",
            "cube_to_tray",
            "--kb",
            kb_dir,
            "--task",
            "pick_place",
            "--trials",
            str(args.trials),
            "--seed",
            "1000" if reverse else "100",
        ]
        rc |= cmd_run(parse(argv + (["--reverse"] if reverse else [])))
    return rc


def cmd_eval(args: argparse.Namespace) -> int:
    tasks = (
        list(PAPER_TASKS)
        if args.tasks == "all"
        else [t.strip() for t in args.tasks.split(",") if t.strip()]
    )
    unknown = [t for t in tasks if t not in TASKS]
    if unknown:
        print(
            f"cobt: error: unknown task(s) {', '.join(unknown)}; valid: {', '.join(TASKS)} or all",
            file=sys.stderr,
        )
        return 2
    out = Path(args.out)
    t0 = time.perf_counter()
    per_task = args.trials + args.reactive
    with Progress("eval", len(tasks) * per_task, unit="trials") as line:
        results = evaluate_tasks(
            tasks,
            args.trials,
            args.reactive,
            args.seed,
            out,
            args.jobs,
            line.say,
            args.perturb,
            advance=line.hook("eval"),
        )
    print()
    print(format_table(results))
    print(
        f"\nresults -> {write_results(results, out)}, chart -> {write_chart(results, out / 'results.png')} "
        f"({time.perf_counter() - t0:.0f} s)"
    )
    ok = all(
        r.normal_success == r.normal_trials and r.reactive_success == r.reactive_trials
        for r in results
    )
    return 0 if ok else 1


def _silent(line: str) -> None:
    """An ``out`` that prints nothing (``--json``)."""


def cmd_bench(args: argparse.Namespace) -> int:
    what = getattr(args, "what", "learning")
    # With --json stdout is one document, and nothing else is printed (not even on stderr).
    # `bench services` has no line: it prints each of its parts as it ends, and counts none.
    enabled = wanted(sys.stderr, args.json) and what not in ("services", "kills", "transports")
    with Progress(f"bench {what}", enabled=enabled) as line:
        hook = line.hook(f"bench {what}")
        if what == "novice":
            seeds = args.seeds if args.seeds is not None else range(20)
            rows = bench.bench_novice(
                seeds, args.trial_seed, out_dir=args.out, out=line.say, advance=hook
            )
            return 0 if sum(bool(r.success) for r in rows) >= args.need else 1
        if what == "tables":
            return _bench_tables(args, line)
        if what == "query":
            bench.bench_query(
                skills=args.skills, repeats=args.repeats, seed=args.seed, out=line.say, advance=hook
            )
            return 0
        if what == "fuzz":
            from ..fuzz import campaign

            quiet = args.json  # --json: stdout is the one JSON object
            fuzzed = campaign(
                args.cases, args.seed, out=_silent if quiet else line.say, advance=hook
            )
            line.close()
            d = fuzzed.as_dict()
            print(json.dumps(d) if quiet else "\n".join(fuzzed.lines()))
            return 1 if d["tracebacks"] or d["hangs"] or d["data_lost"] or d["silent"] else 0
        if what == "long":
            out = _silent if args.json else line.say
            figures = bench.bench_long(args.minutes, args.seed, out=out, advance=hook)
            line.close()
            if args.json:
                print(json.dumps(figures))
            return 0
        if what == "kills":
            line.close()
            figures = bench.bench_kills(kills=args.kills or 100, seed=args.seed)
            if args.json:
                print(json.dumps(figures))
            bad = figures["leftovers_after_open"] or figures["unreadable_versions"]
            return 1 if bad or figures["lost_skills"] else 0
        if what == "transports":
            from ..services.bench import transports

            line.close()
            figures = transports(sessions=args.sessions, pings=args.pings)
            if args.json:
                print(json.dumps(figures))
            return 0
        if what == "services":
            from ..services.bench import run_from_args  # zenoh only where the services are timed

            run_from_args(args)
            return 0
        figures = bench.bench(
            repeats=args.repeats,
            seed=args.seed,
            quick=args.quick,
            with_eval=args.eval,
            out=_silent if args.json else line.say,
            advance=hook,
        )
    if args.json:
        print(json.dumps(figures))
    return 0


def _bench_tables(args: argparse.Namespace, line: Progress) -> int:
    """``cobt bench tables``: exit status 0 when every task and style gets its table from at
    least 9 in 10 of the seeds."""
    from ..sim.tables import EXPECTED

    seeds = args.seeds if args.seeds is not None else range(10)
    if len(seeds) == 1:  # "--seeds N": the first N seeds
        seeds = range(seeds[0])
    tasks = list(EXPECTED) if args.tasks == "all" else args.tasks.split(",")
    unknown = [t for t in tasks if t not in EXPECTED]
    if unknown:
        return _refused(f"no expected table for {', '.join(unknown)}; tasks: {', '.join(EXPECTED)}")
    styles = ("paused", "continuous") if args.style == "both" else (args.style,)
    rows = bench.bench_tables(
        tasks, seeds, styles, jobs=args.jobs, out=line.say, advance=line.hook("bench tables")
    )
    held = [
        10 * sum(r.ok for r in rows if (r.task, r.style) == (task, style)) >= 9 * len(seeds)
        for task in tasks
        for style in styles
    ]
    return 0 if all(held) else 1


def cmd_scene_capture(args: argparse.Namespace) -> int:
    """``cobt scene capture TASK -o SCENE.json``: a goal scene from a simulated arrangement."""
    scene = goal_scene(args.task, args.seed)
    path = save_scene(scene, args.output)
    print(f"captured the goal arrangement of {args.task} (seed {args.seed}) -> {path}")
    for o in scene.objects:
        p, q = o.pose.position, o.pose.quaternion
        print(
            f"  {o.name:<12} position ({p[0]:+.3f}, {p[1]:+.3f}, {p[2]:+.3f}) m  "
            f"quaternion ({q[0]:.3f}, {q[1]:.3f}, {q[2]:.3f}, {q[3]:.3f})"
        )
    return 0


def _run_composite(args: argparse.Namespace, kb: KnowledgeBase) -> int:
    """``cobt run NAME --task TASK`` for a composite: trials in fresh simulated scenes."""
    composite = load_composite(kb, args.name)
    if args.reverse:
        return _refused(
            f"error: --reverse applies to single skills; {args.name!r} is a composite "
            "(its trials place every object at random)"
        )
    if args.reactive and args.task not in COMPOSITE_EVALUATIONS:
        return _refused(
            f"error: --reactive for a composite needs a task with composite reactive "
            f"moves ({', '.join(COMPOSITE_EVALUATIONS)}), not {args.task!r}"
        )
    conflicted = [s.name for s in composite.skills if s.conflicted]
    if conflicted and not args.force:
        return _refused(
            f"composite {args.name!r} uses skill(s) with conflicts ({', '.join(conflicted)}); "
            "its tree may loop. Re-learn them, or pass --force to run it anyway."
        )
    evaluation = COMPOSITE_EVALUATIONS.get(args.task)

    def trial(k: int, seed: int) -> TrialResult:
        perturb = None
        if args.reactive:
            spec = COMPOSITE_EVALUATIONS[args.task]
            perturb = ReactiveHarness(
                composite.skills,
                args.task,
                seed,
                spec.reactive_moves,
                spec.layout_rule(),
                composite=True,
            )
        return run_trial(
            composite.skills,
            args.task,
            seed,
            render=args.render if k == 0 else None,
            perturb=perturb,
            composite=composite.name,
            judge_task=evaluation is not None,
            judge_places=evaluation is None or evaluation.judge_places,
            cell=args.perturb,
        )

    return _trials(args, trial)
