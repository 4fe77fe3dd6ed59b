"""The ``cobt`` command: record, learn, show, run, tree import, conditions, explain, query, skills,
demo, bench.

Typical session::

    cobt record pick_place -o demo.csv --seed 3     # a hand-guided demonstration, in simulation
    cobt learn demo.csv --name cube_to_tray          # segment, ground, derive conditions, store
    cobt show cube_to_tray                           # the pre/effect table and the tree
    cobt run cube_to_tray --task pick_place --trials 20 --reverse
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from .errors import CobtError

EPILOG = """examples:
  cobt record pick_place -o demo.csv --seed 3
  cobt learn demo.csv --name cube_to_tray
  cobt show cube_to_tray
  cobt run cube_to_tray --task pick_place --trials 20 --reverse
  cobt run cube_to_tray --engine btcpp --groot
  cobt show cube_to_tray --xml tree.xml && cobt tree import cube_to_tray tree.xml --name edited
  cobt conditions states.json --json
  cobt explain cube_to_tray --why-not 'eff(3,g,close)'
  cobt query 'relative_object(S,A,tray)'

The knowledge base is ./kb unless --kb DIR or $COBT_KB says otherwise."""


def _kb(args):
    from .knowledge_base import KnowledgeBase

    return KnowledgeBase(args.kb)


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"{v} must be at least 1")
    return v


def _threshold(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number (metres)") from None
    if not 0.001 <= v <= 0.5:
        raise argparse.ArgumentTypeError(f"{v} m is outside 0.001–0.5 m")
    return v


def cmd_record(args) -> int:
    from .recorder import record, write_csv

    t0 = time.perf_counter()
    rec = record(args.task, seed=args.seed, novice=args.novice)
    out = Path(args.output)
    if out.parent and not out.parent.exists():
        out.parent.mkdir(parents=True)
    write_csv(rec, out)
    n = len(rec.t)
    print(f"recorded {args.task} (seed {args.seed}{', novice' if args.novice else ''}): {n} samples, "
          f"{rec.t[-1] - rec.t[0]:.1f} s at {n / max(rec.t[-1] - rec.t[0], 1e-9):.0f} Hz, objects "
          f"{', '.join(rec.objects)} -> {out}  ({time.perf_counter() - t0:.1f} s)")
    return 0


def learn_summary(skill) -> dict:
    """The JSON summary of a learned skill (``cobt learn --json``)."""
    return {
        "skill": skill.name,
        "target": skill.target,
        "goal": skill.goal,
        "n_samples": skill.n_samples,
        "boundaries": list(skill.boundaries),
        "states": [s.as_dict() for s in skill.states],
        "actions": [
            {
                "index": a.index,
                "label": a.label,
                "start": a.start,
                "end": a.end,
                "t_start": round(a.t_start, 4),
                "t_end": round(a.t_end, 4),
                "pre": a.pre,
                "eff": a.eff,
                "relative_object": a.primitive.relative_object,
            }
            for a in skill.actions
        ],
        "conflicts": [c.as_dict() for c in skill.conflicts],
        "repairs": [r.as_dict() for r in skill.repairs],
        "timing_s": skill.timing_s,
    }


def cmd_learn(args) -> int:
    from .pipeline import learn_file

    kb = _kb(args)
    skill = learn_file(args.demo, args.name, kb, args.target, args.goal, args.threshold,
                       repair=getattr(args, "repair", False))
    if args.json:
        print(json.dumps(learn_summary(skill), indent=2))
        return 0
    print(f"learned {skill.name!r}: target {skill.target}, goal {skill.goal}, "
          f"{len(skill.actions)} actions from {skill.n_samples} samples "
          f"({skill.timing_s.get('total', 0) * 1000:.0f} ms) -> {kb.root / skill.name}")
    print(_table(skill))
    if getattr(args, "repair", False) and (skill.repairs or skill.conflicts):
        from .explain import repair_report

        print("\n" + repair_report(skill))
    if skill.conflicts:
        print(f"\n{len(skill.conflicts)} conflict(s): `cobt run` refuses this skill unless --force")
    return 0


def _cell(d: dict) -> str:
    return ", ".join(f"{v}={d[v]}" for v in ("g", "o", "e") if v in d) or "—"


def _table(skill) -> str:
    rows = [("action", "pre", "eff", "relative object", "t (s)")]
    for a in skill.actions:
        rows.append((f"{a.index} {a.label}", _cell(a.pre), _cell(a.eff), a.primitive.relative_object,
                     f"{a.t_start:.2f}–{a.t_end:.2f}"))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    for c in skill.conflicts:
        lines.append(f"conflict [{c.kind}] {c.message}")
    return "\n".join(lines)


def _composite(args):
    """The knowledge base when ``args.name`` names a composite skill (and no skill), else None."""
    kb = _kb(args)
    return kb if args.name not in kb and kb.has_composite(args.name) else None


def cmd_show(args) -> int:
    from .tree import build_tree, render_text, to_btcpp_xml

    if (kb := _composite(args)) is not None:
        from .composition import command_show

        return command_show(args, kb)
    skill = _kb(args).load(args.name)
    print(f"skill {skill.name}: target {skill.target}, goal {skill.goal}, from {skill.source}")
    print("states at the boundaries: " + " ".join(str(s) for s in skill.states))
    print()
    print(_table(skill))
    print()
    root = build_tree(skill)
    print(render_text(root))
    if args.xml:
        Path(args.xml).write_text(to_btcpp_xml(root, skill.name))
        print(f"BehaviorTree.CPP v4 XML -> {args.xml}")
    return 0


def cmd_run(args) -> int:
    from .executor import run_trial

    if (kb := _composite(args)) is not None:
        from .composition import command_run

        if getattr(args, "engine", "py_trees") != "py_trees" or getattr(args, "groot", False):
            print(f"cobt: {args.name!r} is a composite skill; composites run in py_trees only (their "
                  "XML loads in BehaviorTree.CPP, `cobt show NAME --xml FILE`)", file=sys.stderr)
            return 2
        return command_run(args, kb)
    skill = _kb(args).load(args.name)
    if skill.conflicted and not args.force:
        kinds = ", ".join(sorted({c.kind for c in skill.conflicts}))
        print(f"cobt: skill {skill.name!r} has conflicts ({kinds}); its tree may loop. "
              "Re-learn it, or pass --force to run it anyway.", file=sys.stderr)
        return 2
    engine = getattr(args, "engine", "py_trees")
    groot_port = None
    if getattr(args, "groot", False):
        from .btcpp import GROOT_PORT, probe_groot

        if engine != "btcpp":
            print("cobt: --groot publishes the BehaviorTree.CPP tree: add --engine btcpp", file=sys.stderr)
            return 2
        why_not = probe_groot(GROOT_PORT)
        if why_not is None:
            groot_port = GROOT_PORT
            print(f"Groot2: publishing on port {GROOT_PORT} (Groot2 → Monitor → localhost, port "
                  f"{GROOT_PORT}); the simulation runs faster than real time", flush=True)
        else:
            print(f"Groot2: NOT publishing: {why_not}; running without Groot2", flush=True)
    ok = 0
    for k in range(args.trials):
        seed = args.seed + k
        render = args.render if k == 0 else None
        perturb = None
        if args.reactive:
            from .evaluation import ReactiveHarness

            perturb = ReactiveHarness(skill, seed, task=args.task)
        r = run_trial(skill, args.task, seed, reverse=args.reverse, render=render, perturb=perturb,
                      engine=engine, groot_port=groot_port)
        ok += r.success
        mark = "ok  " if r.success else "FAIL"
        print(f"trial {k + 1:>3}/{args.trials} seed {seed:<5} {mark} {r.sim_time_s:6.1f} s sim "
              f"{r.wall_time_s:5.1f} s wall  {r.reason}", flush=True)
        if not r.success:
            kb_flag = f" --kb {args.kb}" if args.kb else ""
            kb_flag += " --engine btcpp" if engine == "btcpp" else ""
            print(f"    replay it alone: cobt run {skill.name}{kb_flag} --task {args.task} --seed {seed}"
                  f"{' --reverse' if args.reverse else ''}{' --reactive' if args.reactive else ''}"
                  " --render trial.mp4", flush=True)
    if args.render:
        print(f"trial 1 drawn in {args.render}")
    print(f"{ok}/{args.trials} succeeded")
    return 0 if ok == args.trials else 1


def cmd_tree_import(args) -> int:
    from .btcpp import import_tree, imported_skill

    kb = _kb(args)
    skill = kb.load(args.skill)
    path = Path(args.xml)
    try:
        text = path.read_text()
    except OSError as exc:
        print(f"cobt: error: cannot read {path}: {exc.strerror}", file=sys.stderr)
        return 2
    spec = import_tree(skill, text, str(path))
    new = imported_skill(skill, spec, args.name, str(path))
    kb.save(new)
    from .tree import build_tree, render_text

    print(f"imported the tree of {path} over skill {skill.name!r} as {new.name!r} -> {kb.root / new.name}")
    print(render_text(build_tree(new)))
    return 0


def cmd_conditions(args) -> int:
    from .conditions import conditions_to_json, derive_conditions, format_table, load_states_json

    states = load_states_json(args.states)
    cs = derive_conditions(states)
    if args.json:
        print(json.dumps(conditions_to_json(cs), indent=2))
    else:
        print(format_table(cs))
    return 0


def cmd_explain(args) -> int:
    from .explain import command

    if (kb := _composite(args)) is not None:
        from .composition import command_explain

        return command_explain(args, kb)
    return command(args)


def cmd_query(args) -> int:
    from .query import command

    return command(args)


def cmd_skills(args) -> int:
    kb = _kb(args)
    if args.delete:
        kb.delete(args.delete)
        print(f"deleted {args.delete!r} from {kb.root}")
        return 0
    names = kb.names()
    if not names:
        print(f"no skills in {kb.root}")
        return 0
    for n in names:
        try:
            s = kb.load(n)
            flag = f"  {len(s.conflicts)} conflict(s)" if s.conflicts else ""
            print(f"{n:<24} {s.target} -> {s.goal}  {len(s.actions)} actions  {s.source}{flag}")
        except CobtError as exc:
            print(f"{n:<24} UNREADABLE: {exc}")
    return 0


def cmd_demo(args) -> int:
    """Record, learn, show and run: the whole pipeline once."""
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    csv = out / "demo.csv"
    kb_dir = str(out / "kb")
    print(f"== 1. record a hand-guided pick-and-place in simulation -> {csv}")
    cmd_record(argparse.Namespace(task="pick_place", output=str(csv), seed=args.seed, novice=False))
    print("\n== 2. learn it")
    cmd_learn(argparse.Namespace(demo=str(csv), name="cube_to_tray", kb=kb_dir, target=None, goal=None,
                                 threshold=0.05, json=False))
    print("\n== 3. the learned tree")
    cmd_show(argparse.Namespace(name="cube_to_tray", kb=kb_dir, xml=str(out / "cube_to_tray.xml")))
    rc = 0
    for reverse in (False, True):
        print(f"\n== 4{'b' if reverse else 'a'}. run {args.trials} {'reverse ' if reverse else ''}trials "
              "from new random start poses")
        rc |= cmd_run(argparse.Namespace(name="cube_to_tray", kb=kb_dir, task="pick_place",
                                         trials=args.trials, seed=1000 if reverse else 100,
                                         reverse=reverse, force=False, render=None, reactive=False))
    return rc


def cmd_eval(args) -> int:
    from .evaluation import PAPER_TASKS, evaluate_task, format_table, write_chart, write_results
    from .sim.tasks import TASKS

    tasks = list(PAPER_TASKS) if args.tasks == "all" else [t.strip() for t in args.tasks.split(",") if t.strip()]
    unknown = [t for t in tasks if t not in TASKS]
    if unknown:
        print(f"cobt: error: unknown task(s) {', '.join(unknown)}; valid: {', '.join(TASKS)} or all",
              file=sys.stderr)
        return 2
    out = Path(args.out)
    t0 = time.perf_counter()
    results = [evaluate_task(t, args.trials, args.reactive, args.seed, out / t, args.jobs) for t in tasks]
    print()
    print(format_table(results))
    print(f"\nresults -> {write_results(results, out)}, chart -> {write_chart(results, out / 'results.png')} "
          f"({time.perf_counter() - t0:.0f} s)")
    ok = all(r.normal_success == r.normal_trials and r.reactive_success == r.reactive_trials for r in results)
    return 0 if ok else 1


def cmd_bench(args) -> int:
    from . import bench

    what = getattr(args, "what", "learning")
    if what == "novice":
        rows = bench.bench_novice(args.seeds, args.trial_seed, out_dir=args.out)
        return 0 if sum(bool(r.success) for r in rows) >= args.need else 1
    if what == "query":
        bench.bench_query(skills=args.skills, repeats=args.repeats, seed=args.seed)
        return 0
    if what == "services":
        from services.bench import run_from_args

        run_from_args(args)
        return 0
    bench.bench(repeats=args.repeats, seed=args.seed)
    return 0


def _seeds(text: str) -> range:
    """``A-B`` (inclusive) or ``N`` as a range of seeds."""
    first, _, last = text.partition("-")
    try:
        lo, hi = int(first), int(last or first)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a seed range like 0-19 or 7") from None
    if hi < lo:
        raise argparse.ArgumentTypeError(f"{text!r}: the last seed {hi} is below the first {lo}")
    return range(lo, hi + 1)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="cobt",
        description="Program a robot arm by showing it a task once: a demonstration becomes a "
        "reactive, explainable behaviour tree.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    def add(name, fn, help_, desc=None):
        sp = sub.add_parser(name, help=help_, description=desc or help_,
                            formatter_class=argparse.RawDescriptionHelpFormatter)
        sp.set_defaults(fn=fn)
        return sp

    def kb_arg(sp):
        sp.add_argument("--kb", metavar="DIR", default=None,
                        help="knowledge base directory (default: $COBT_KB or ./kb)")

    sp = add("record", cmd_record, "record a hand-guided demonstration in simulation",
             "Move the simulated UR5e the way a person guiding it by hand would, and write what its "
             "joints and an object tracker measure, at 500 Hz, in the demonstration CSV format.")
    sp.add_argument("task", help="the task to demonstrate: pick_place, insert, erasing, drawer, pouring")
    sp.add_argument("-o", "--output", required=True, metavar="CSV", help="where to write the CSV")
    sp.add_argument("--seed", type=int, default=0, help="varies placements, speeds, pauses (default 0)")
    sp.add_argument("--novice", action="store_true", help="make a novice's mistakes (re-grasps, merged actions)")

    sp = add("learn", cmd_learn, "learn a skill from one demonstration CSV",
             "Segment the demonstration, ground the state at each boundary, derive the pre/effect "
             "conditions in ASP, learn a DMP per action, build the tree and store the skill.")
    sp.add_argument("demo", metavar="DEMO.csv", help="t,ee_x..ee_qz,gripper,<obj>_x..<obj>_qz,...")
    sp.add_argument("--name", required=True, help="the skill's name in the knowledge base")
    kb_arg(sp)
    sp.add_argument("--target", metavar="OBJ", help="the carried object (default: found from the data)")
    sp.add_argument("--goal", metavar="OBJ", help="the object the target ends at (default: found)")
    sp.add_argument("--threshold", type=_threshold, default=0.05, metavar="M",
                    help="near/on-goal distance threshold in metres (default 0.05)")
    sp.add_argument("--json", action="store_true", help="print the skill summary as one JSON object")
    sp.add_argument("--repair", action="store_true",
                    help="apply the smallest repair the logic proposes when the skill has conflicts")

    sp = add("show", cmd_show, "print a skill's pre/effect table and its behaviour tree")
    sp.add_argument("name")
    kb_arg(sp)
    sp.add_argument("--xml", metavar="FILE", help="also export BehaviorTree.CPP v4 XML (Groot2)")

    sp = add("run", cmd_run, "execute a skill in fresh simulated scenes and judge each trial",
             "Place the objects at random in the 80 × 40 cm workspace, execute the learned tree (its "
             "conditions ticked against the live physics, the DMPs retargeted to where the objects "
             "are) and judge success from the physics.")
    sp.add_argument("name")
    kb_arg(sp)
    sp.add_argument("--task", default="pick_place",
                    help="the scene, a task of cobt.sim.tasks (default pick_place)")
    sp.add_argument("--trials", type=_positive_int, default=1, help="number of trials (default 1)")
    sp.add_argument("--seed", type=int, default=0, help="seed of the first trial; trial k uses seed+k")
    sp.add_argument("--reverse", action="store_true",
                    help="place objects so that the motion goes opposite to the demonstration")
    sp.add_argument("--force", action="store_true", help="run a skill even though it has conflicts")
    sp.add_argument("--reactive", action="store_true",
                    help="move the target or the goal object while the sub-tasks run (each task's own "
                    "moves; pick_place: the cube while reaching, the tray while carrying, the cube out of "
                    "the tray while retreating): the tree must re-achieve what was undone")
    sp.add_argument("--render", metavar="FILE", help="draw the first trial offscreen: a .mp4 video or a "
                    ".png sheet of key frames")
    sp.add_argument("--engine", choices=("py_trees", "btcpp"), default="py_trees",
                    help="tick the tree in py_trees (default) or its exported XML in BehaviorTree.CPP v4 "
                    "(behaviortreepy)")
    sp.add_argument("--groot", action="store_true",
                    help="with --engine btcpp: publish the running tree to Groot2 on port 1667 (skipped, "
                    "with a message, when behaviortreepy's publisher hangs or the port is taken)")

    sp = add("tree", None, "behaviour trees: import one edited in Groot2 or a text editor")
    tree_sub = sp.add_subparsers(dest="tree_command", metavar="ACTION")
    tree_sub.required = True
    imp = tree_sub.add_parser(
        "import", help="store an edited BehaviorTree.CPP XML of a skill's tree as a new skill",
        description="Read FILE.xml (as `cobt show SKILL --xml` wrote it, then edited: conditions "
                    "removed, fallbacks reordered, actions dropped), check every node against SKILL's "
                    "actions and the conditions of its domain, and store SKILL with that tree as NEW. "
                    "A refused file is reported with its line and the reason.")
    imp.set_defaults(fn=cmd_tree_import)
    imp.add_argument("skill", help="the skill whose actions the tree runs")
    imp.add_argument("xml", metavar="FILE.xml", help="the edited tree")
    imp.add_argument("--name", required=True, help="the new skill's name")
    kb_arg(imp)

    sp = add("conditions", cmd_conditions, "derive pre/effect conditions from grounded states (logic only)",
             'Input: a JSON list of states, one per boundary, e.g. [{"g": null, "o": null, "e": '
             '"not_near"}, ...]; null is unknown.')
    sp.add_argument("states", metavar="STATES.json")
    sp.add_argument("--json", action="store_true", help="print {actions, conflicts} as JSON")

    sp = add("explain", cmd_explain, "say why each condition of a skill is there, or why one is not")
    sp.add_argument("name")
    kb_arg(sp)
    sp.add_argument("--action", type=_positive_int, metavar="K", help="only the conditions of action K")
    sp.add_argument("--why-not", metavar="ATOM", help="why a condition is absent, e.g. 'eff(3,g,close)'")
    sp.add_argument("--json", action="store_true", help="print the explanation as JSON")

    sp = add("query", cmd_query, "ask the knowledge base in ASP, over the facts of every skill",
             "QUERY is an atom pattern such as 'eff(S,A,g,close)' or an ASP program such as "
             "'answer(S) :- eff(S,A,g,close), relative_object(S,A,tray). #show answer/1.'; "
             "kb/README.md lists the queryable predicates.")
    sp.add_argument("query")
    kb_arg(sp)
    sp.add_argument("--json", action="store_true", help="print the answers as JSON")

    sp = add("skills", cmd_skills, "list (or delete) the skills in the knowledge base")
    kb_arg(sp)
    sp.add_argument("--delete", metavar="NAME", help="delete this skill")

    from services.cli import register as register_services

    register_services(sub, add, kb_arg)

    from .composition import register as register_composition

    register_composition(sub, add, kb_arg)

    sp = add("demo", cmd_demo, "record, learn, show and run pick-and-place end to end (what `make demo` runs)")
    sp.add_argument("--out", default="demo_out", help="output directory (default demo_out)")
    sp.add_argument("--seed", type=int, default=0, help="recorder seed (default 0)")
    sp.add_argument("--trials", type=_positive_int, default=5, help="trials per direction (default 5)")

    sp = add("eval", cmd_eval, "reproduce the paper's results table in simulation",
             "For each task: record one demonstration, learn it, run normal trials (every second one "
             "reversed) and reactive trials (objects moved while the tree runs), print the table and "
             "write DIR/results.json and DIR/results.png. Failed trials name their seed for replay.")
    sp.add_argument("--tasks", default="all", help="comma-separated task names, or all (default): the paper's seven, pick_place, insert, "
                         "erasing, drawer, pouring, kitting, drawer_pick_place")
    sp.add_argument("--trials", type=_positive_int, default=20, help="normal trials per task (default 20)")
    sp.add_argument("--reactive", type=int, default=5, help="reactive trials per task (default 5)")
    sp.add_argument("--seed", type=int, default=0, help="recorder and trial seed (default 0)")
    sp.add_argument("--out", default="eval_out", help="output directory (default eval_out)")
    sp.add_argument("--jobs", type=_positive_int, default=2, help="parallel trial processes (default 2)")

    sp = add("bench", cmd_bench, "print the performance figures: learning time, tree tick, control step",
             "Record a pick-and-place, learn it several times, and time one execution tick by tick "
             "(`cobt bench`); evaluate novice demonstrations (`cobt bench novice`); time queries over "
             "a knowledge base of 100 skills (`cobt bench query`). Figures are printed, not asserted.")
    sp.add_argument("what", nargs="?", default="learning", choices=("learning", "novice", "query", "services"),
                    help="learning (default): learning time, tree tick, control step; novice: novice "
                    "demonstrations over --seeds, their conflicts, repairs and one trial each; query: "
                    "cobt query over a knowledge base of --skills skills; services: the zenoh services' "
                    "round trip, concurrency, hostile requests and kill detection (services/bench.py)")
    sp.add_argument("--repeats", type=_positive_int, default=5,
                    help="learning repeats, or repeats of each query (default 5)")
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument("--seeds", type=_seeds, default=range(20), metavar="A-B",
                    help="novice: recorder seeds (default 0-19)")
    sp.add_argument("--trial-seed", type=int, default=100, help="novice: the trial's seed (default 100)")
    sp.add_argument("--need", type=int, default=18,
                    help="novice: successful trials for exit status 0 (default 18)")
    sp.add_argument("--out", metavar="DIR", default=None,
                    help="novice: keep the CSVs and the knowledge base here (default: a temporary dir)")
    sp.add_argument("--skills", type=_positive_int, default=100,
                    help="query: skills in the knowledge base (default 100)")
    from services.bench import add_bench_args

    add_bench_args(sp)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.fn(args)
    except CobtError as exc:
        print(f"cobt: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("cobt: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the output was piped into a reader that stopped (head, less)
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
