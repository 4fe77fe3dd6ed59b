"""The ``cobt`` command: record, learn, show, run, conditions, explain, query, skills, demo, bench.

Typical session::

    cobt record pick_place -o demo.csv --seed 3     # a hand-guided demonstration, in simulation
    cobt learn demo.csv --name cube_to_tray          # segment, ground, derive conditions, store
    cobt show cube_to_tray                           # the pre/effect table and the tree
    cobt run cube_to_tray --task pick_place --trials 20 --reverse

Long because it declares the options of every command that has no module of its own for them
(``cobt --help`` reads them here without importing any command's code).
"""

from __future__ import annotations

import argparse
import os
import sys
from importlib import import_module

from ..errors import CobtError
from . import common as common_args
from . import imports, serve

# The commands' modules are imported when their command runs: ``cobt learn`` never loads the
# simulator, ``cobt --help`` loads nothing but this package's argument types.
COMMANDS = ("skills", "sim", "compose", "serve")

EPILOG = """examples:
  cobt record pick_place -o demo.csv --seed 3
  cobt learn demo.csv --name cube_to_tray
  cobt show cube_to_tray
  cobt run cube_to_tray --task pick_place --trials 20 --reverse
  cobt conditions states.json --json
  cobt explain cube_to_tray --why-not 'eff(3,g,close)'
  cobt query 'relative_object(S,A,tray)'

The knowledge base is ./kb unless --kb DIR or $COBT_KB says otherwise."""


def _register_compose(add, kb_arg) -> None:
    """``cobt compose`` and ``cobt scene capture``."""
    sp = add(
        "compose",
        "compose:cmd_compose",
        "compose a goal scene from the skills in the knowledge base",
        "Match each object of the goal scene to the skill that carries it, express its new goal "
        "relative to a reference object (the skill's memorised goal object if it is in the "
        "scene, else the nearest object no skill moves), order the skills (logic/"
        'composition.lp) and store the composite skill. SCENE.json: {"format": '
        '"cobt-scene", "version": 1, "objects": {"cube": {"position": [x, y, z], '
        '"quaternion": [w, x, y, z], "role": "place"}, ...}} in the robot base frame; '
        "role is optional (place or reference).",
    )
    sp.add_argument("scene", metavar="SCENE.json", help="the goal scene")
    sp.add_argument(
        "--name", required=True, help="the composite skill's name in the knowledge base"
    )
    kb_arg(sp)
    sp.add_argument(
        "--collision-distance",
        type=common_args.metres,
        default=0.03,
        metavar="M",
        help="placed objects closer than this collide (default 0.03 m)",
    )
    sp.add_argument("--json", action="store_true", help="print the stored record as JSON")

    sp = add("scene", None, "goal scenes: capture one from a simulated arrangement")
    cap = common_args.subcommand(
        common_args.subcommands(sp, "scene_command", "ACTION"),
        "capture",
        "sim:cmd_scene_capture",
        "save a goal scene from the simulator's goal arrangement of a task",
        "Arrange the task's objects as its goal in simulation (pick_place: the cube "
        "dropped into the tray), let physics settle and write their poses as a goal "
        "scene.",
    )
    cap.add_argument("task", help="the task whose goal arrangement to capture (e.g. pick_place)")
    cap.add_argument(
        "-o", "--output", required=True, metavar="SCENE.json", help="where to write it"
    )
    cap.add_argument("--seed", type=int, default=0, help="varies the arrangement (default 0)")


def add_bench_args(ap: argparse.ArgumentParser) -> None:
    """The options of the services benchmark (``cobt bench services``)."""
    ap.add_argument("--clients", type=int, default=8, help="concurrent clients (default 8)")
    ap.add_argument("--requests", type=int, default=50, help="requests per client (default 50)")
    ap.add_argument("--hostile", type=int, default=1000, help="malformed requests (default 1000)")
    ap.add_argument("--pings", type=int, default=1000, help="no-op round trips (default 1000)")
    ap.add_argument(
        "--sessions", type=int, default=20, help="transports: sessions opened (default 20)"
    )
    ap.add_argument(
        "--kills",
        type=int,
        default=None,
        help="services: robots killed mid-execution (default 3); kills: learns killed (default 100)",
    )
    ap.add_argument("--json", action="store_true", help="also print the figures as one JSON object")


def _command(fn):
    """The function of a command: ``"module:function"`` of this package, imported now."""
    if callable(fn):
        return fn
    module, _, name = fn.partition(":")
    return getattr(import_module(f"{__name__}.{module}"), name)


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
        sp = sub.add_parser(
            name,
            help=help_,
            description=desc or help_,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        sp.set_defaults(fn=fn)
        return sp

    def kb_arg(sp):
        sp.add_argument(
            "--kb",
            metavar="DIR",
            default=None,
            help="knowledge base directory (default: $COBT_KB or ./kb)",
        )

    def perturb_arg(sp):
        sp.add_argument(
            "--perturb",
            choices=("none", "realistic", "hard"),
            default="none",
            metavar="LEVEL",
            help="what a real cell brings: none (default); realistic: tracking noise 1 mm / 0.5°, "
            "20 ms latency, 2%% dropped frames, object mass and friction ±20%%, carried objects' "
            "size ±5%%, starts over a wider area (2 cm nearer the robot, 4 cm further to each "
            "side, within reach) with yaws to ±45°; hard: 3 mm / 2°, 50 ms, 10%%, mass ±50%%, "
            "friction ±40%%, size ±15%% (the insert's peg at most 38 mm), area 4 cm / 8 cm wider, "
            "yaws to ±60° (cobt.sim.cell)",
        )

    sp = add(
        "record",
        "sim:cmd_record",
        "record a hand-guided demonstration in simulation",
        "Move the simulated UR5e the way a person guiding it by hand would, and write what its "
        "joints and an object tracker measure, at 500 Hz, in the demonstration CSV format.",
    )
    sp.add_argument(
        "task", help="the task to demonstrate: pick_place, insert, erasing, drawer, pouring"
    )
    sp.add_argument("-o", "--output", required=True, metavar="CSV", help="where to write the CSV")
    sp.add_argument(
        "--seed", type=int, default=0, help="varies placements, speeds, pauses (default 0)"
    )
    sp.add_argument(
        "--novice", action="store_true", help="make a novice's mistakes (re-grasps, merged actions)"
    )
    sp.add_argument(
        "--style",
        choices=("paused", "continuous"),
        default="paused",
        help="paused (default): rest while the gripper acts; continuous: never stop, slow down "
        "instead",
    )

    sp = add(
        "learn",
        "skills:cmd_learn",
        "learn a skill from one demonstration (CSV, ROS bag or CoBT pickle)",
        "Segment the demonstration, ground the state at each boundary, derive the pre/effect "
        "conditions in ASP, learn a DMP per action, build the tree and store the skill.",
    )
    sp.add_argument(
        "demo",
        metavar="DEMO",
        help="a CSV t,ee_x..ee_qz,gripper,<obj>_x..<obj>_qz,...; "
        "or a bag (.bag, .db3, .mcap, ROS 2 bag directory) or .pkl, imported first "
        "(bag options below)",
    )
    sp.add_argument("--name", required=True, help="the skill's name in the knowledge base")
    kb_arg(sp)
    sp.add_argument(
        "--target", metavar="OBJ", help="the carried object (default: found from the data)"
    )
    sp.add_argument("--goal", metavar="OBJ", help="the object the target ends at (default: found)")
    sp.add_argument(
        "--threshold",
        type=common_args.threshold,
        default=0.05,
        metavar="M",
        help="near/on-goal distance threshold in metres (default 0.05)",
    )
    sp.add_argument(
        "--json", action="store_true", help="print the skill summary as one JSON object"
    )
    sp.add_argument(
        "--plot",
        metavar="FILE",
        help="also draw the segmented demonstration (speed, "
        "change points, boundaries, gripper, grounded states) as a .png or .svg",
    )
    sp.add_argument(
        "--repair",
        action="store_true",
        help="apply the smallest repair the logic proposes when the skill has conflicts",
    )

    sp = add("show", "skills:cmd_show", "print a skill's pre/effect table and its behaviour tree")
    sp.add_argument("name")
    kb_arg(sp)
    sp.add_argument("--xml", metavar="FILE", help="also export BehaviorTree.CPP v4 XML (Groot2)")
    sp.add_argument(
        "--tree",
        metavar="FILE",
        help="also draw the tree as a .svg or .png (SVG for big composites)",
    )
    sp.add_argument(
        "--plot",
        metavar="FILE",
        help="also draw the skill's segmented demonstration, "
        "re-read from its CSV, as a .png or .svg",
    )

    sp = add(
        "run",
        "sim:cmd_run",
        "execute a skill in fresh simulated scenes and judge each trial",
        "Place the objects at random in the 80 × 40 cm workspace, execute the learned tree (its "
        "conditions ticked against the live physics, the DMPs retargeted to where the objects "
        "are) and judge success from the physics.",
    )
    sp.add_argument("name")
    kb_arg(sp)
    sp.add_argument(
        "--task",
        default="pick_place",
        help="the scene, a task of cobt.sim.tasks (default pick_place)",
    )
    sp.add_argument(
        "--trials", type=common_args.positive_int, default=1, help="number of trials (default 1)"
    )
    sp.add_argument(
        "--seed", type=int, default=0, help="seed of the first trial; trial k uses seed+k"
    )
    sp.add_argument(
        "--reverse",
        action="store_true",
        help="place objects so that the motion goes opposite to the demonstration",
    )
    sp.add_argument("--force", action="store_true", help="run a skill even though it has conflicts")
    sp.add_argument(
        "--reactive",
        action="store_true",
        help="move the target or the goal object while the sub-tasks run (each task's own "
        "moves; pick_place: the cube while reaching, the tray while carrying, the cube out of "
        "the tray while retreating): the tree must re-achieve what was undone",
    )
    sp.add_argument(
        "--render",
        metavar="FILE",
        help="draw the first trial offscreen: a .mp4 video or a .png sheet of key frames",
    )
    sp.add_argument(
        "--engine",
        choices=("py_trees", "btcpp"),
        default="py_trees",
        help="tick the tree in py_trees (default) or its exported XML in "
        "BehaviorTree.CPP v4 (behaviortreepy)",
    )
    sp.add_argument(
        "--groot",
        action="store_true",
        help="with --engine btcpp: publish the running tree to Groot2 on port 1667 "
        "(skipped, with a message, when the publisher hangs or the port is taken)",
    )
    perturb_arg(sp)

    sp = add("tree", None, "behaviour trees: import one edited in Groot2 or a text editor")
    imp = common_args.subcommand(
        common_args.subcommands(sp, "tree_command", "ACTION"),
        "import",
        "skills:cmd_tree_import",
        "store an edited BehaviorTree.CPP XML of a skill's tree as a new skill",
        "Read FILE.xml (as `cobt show SKILL --xml` wrote it, then edited: conditions "
        "removed, fallbacks reordered, actions dropped), check every node against "
        "SKILL's actions and the conditions of its domain, and store SKILL with that "
        "tree as NEW. A refused file is reported with its line and the reason.",
    )
    imp.add_argument("skill", help="the skill whose actions the tree runs")
    imp.add_argument("xml", metavar="FILE.xml", help="the edited tree")
    imp.add_argument("--name", required=True, help="the new skill's name")
    kb_arg(imp)

    sp = add(
        "conditions",
        "skills:cmd_conditions",
        "derive pre/effect conditions from grounded states (logic only)",
        'Input: a JSON list of states, one per boundary, e.g. [{"g": null, "o": null, "e": '
        '"not_near"}, ...]; null is unknown.',
    )
    sp.add_argument("states", metavar="STATES.json")
    sp.add_argument("--json", action="store_true", help="print {actions, conflicts} as JSON")

    sp = add(
        "explain",
        "skills:cmd_explain",
        "say why each condition of a skill is there, or why one is not",
    )
    sp.add_argument("name")
    kb_arg(sp)
    sp.add_argument(
        "--action",
        type=common_args.positive_int,
        metavar="K",
        help="only the conditions of action K",
    )
    sp.add_argument(
        "--why-not", metavar="ATOM", help="why a condition is absent, e.g. 'eff(3,g,close)'"
    )
    sp.add_argument("--json", action="store_true", help="print the explanation as JSON")

    sp = add(
        "query",
        "skills:cmd_query",
        "ask the knowledge base in ASP, over the facts of every skill",
        "QUERY is an atom pattern such as 'eff(S,A,g,close)' or an ASP program such as "
        "'answer(S) :- eff(S,A,g,close), relative_object(S,A,tray). #show answer/1.'; "
        "kb/README.md lists the queryable predicates.",
    )
    sp.add_argument("query")
    kb_arg(sp)
    sp.add_argument("--json", action="store_true", help="print the answers as JSON")

    sp = add(
        "skills",
        "skills:cmd_skills",
        "list the skills in the knowledge base; delete one, show "
        "its stored versions or make an older version current",
    )
    kb_arg(sp)
    what = sp.add_mutually_exclusive_group()
    what.add_argument(
        "--delete",
        metavar="NAME",
        help="delete this skill (or composite) with all its stored versions",
    )
    what.add_argument(
        "--history", metavar="NAME", help="list the stored versions of this skill (or composite)"
    )
    what.add_argument(
        "--rollback",
        nargs=2,
        metavar=("NAME", "VERSION"),
        help="make stored VERSION (see --history) the current version of NAME",
    )

    serve.register(sub, add, kb_arg)
    imports.register(sub, add, kb_arg)
    _register_compose(add, kb_arg)

    sp = add(
        "demo",
        "sim:cmd_demo",
        "record, learn, show and run pick-and-place end to end (what `make demo` runs)",
    )
    sp.add_argument("--out", default="demo_out", help="output directory (default demo_out)")
    sp.add_argument("--seed", type=int, default=0, help="recorder seed (default 0)")
    sp.add_argument(
        "--trials",
        type=common_args.positive_int,
        default=5,
        help="trials per direction (default 5)",
    )

    sp = add(
        "eval",
        "sim:cmd_eval",
        "reproduce the paper's results table in simulation",
        "For each task: record one demonstration, learn it, run normal trials (every second one "
        "reversed) and reactive trials (objects moved while the tree runs), print the table and "
        "write DIR/results.json and DIR/results.png. Failed trials name their seed for replay.",
    )
    sp.add_argument(
        "--tasks",
        default="all",
        help="comma-separated task names, or all (default): the paper's seven, pick_place, insert, "
        "erasing, drawer, pouring, kitting, drawer_pick_place",
    )
    sp.add_argument(
        "--trials",
        type=common_args.positive_int,
        default=20,
        help="normal trials per task (default 20)",
    )
    sp.add_argument("--reactive", type=int, default=5, help="reactive trials per task (default 5)")
    perturb_arg(sp)
    sp.add_argument("--seed", type=int, default=0, help="recorder and trial seed (default 0)")
    sp.add_argument("--out", default="eval_out", help="output directory (default eval_out)")
    sp.add_argument(
        "--jobs",
        type=common_args.positive_int,
        default=2,
        help="parallel trial processes (default 2)",
    )

    sp = add(
        "bench",
        "sim:cmd_bench",
        "print the performance figures: learning time, tree tick, control step",
        "Record a pick-and-place, learn it several times, and time one execution tick by tick "
        "(`cobt bench`); evaluate novice demonstrations (`cobt bench novice`); time queries over "
        "a knowledge base of 100 skills (`cobt bench query`); count the seeds whose paused and "
        "continuous demonstrations learn each task's expected table (`cobt bench tables`); throw "
        "malformed demonstrations, RPC payloads and queries at the learner and the planner "
        "(`cobt bench fuzz`); learn a 10-minute recording (`cobt bench long`). Figures are printed, "
        "not asserted.",
    )
    sp.add_argument(
        "what",
        nargs="?",
        default="learning",
        choices=(
            "learning",
            "long",
            "novice",
            "query",
            "services",
            "transports",
            "kills",
            "tables",
            "fuzz",
        ),
        help="learning (default): learning time, tree tick, control step; novice: novice "
        "demonstrations over --seeds, their conflicts, repairs and one trial each; tables: how "
        "many --seeds of each of --tasks in each --style learn the task's expected table; query: "
        "cobt query over a knowledge base of --skills skills; services: the zenoh services' "
        "round trip, concurrency, hostile requests and kill detection (services/bench.py); "
        "transports: session set-up and ping over tcp and mutual TLS, with and without user/"
        "password (needs openssl); kills: --kills `cobt learn` processes killed with SIGKILL, "
        "then leftovers, unreadable versions and lost skills counted; fuzz: "
        "--cases malformed inputs, counted as clean errors, tracebacks, hangs, warnings and "
        "data lost (cobt/fuzz.py); long: a --minutes long 500 Hz recording with real motion "
        "learned in a process of its own (time, CPU, peak memory, time a sample)",
    )
    sp.add_argument(
        "--minutes",
        type=lambda text: common_args.bounded_float(
            text, "a number of minutes", lambda v: 0.5 <= v <= 120.0, "{v:g} is not within 0.5–120"
        ),
        metavar="MIN",
        default=10.0,
        help="long: the recording's length (default 10 minutes)",
    )
    sp.add_argument(
        "--repeats",
        type=common_args.positive_int,
        default=5,
        help="learning repeats, or repeats of each query (default 5)",
    )
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument(
        "--seeds",
        type=common_args.seeds,
        default=None,
        metavar="A-B",
        help="novice: recorder seeds (default 0-19); tables: N for seeds 0..N-1, or A-B "
        "(default 10)",
    )
    sp.add_argument(
        "--tasks",
        default="all",
        metavar="T1,T2",
        help="tables: the demonstrated tasks (default all: those with an expected table)",
    )
    sp.add_argument(
        "--style",
        choices=("paused", "continuous", "both"),
        default="both",
        help="tables: the demonstrators' style (default both)",
    )
    sp.add_argument(
        "--jobs", type=common_args.positive_int, default=1, help="tables: processes (default 1)"
    )
    sp.add_argument(
        "--trial-seed", type=int, default=100, help="novice: the trial's seed (default 100)"
    )
    sp.add_argument(
        "--need",
        type=int,
        default=18,
        help="novice: successful trials for exit status 0 (default 18)",
    )
    sp.add_argument(
        "--out",
        metavar="DIR",
        default=None,
        help="novice: keep the CSVs and the knowledge base here (default: a temporary dir)",
    )
    sp.add_argument(
        "--skills",
        type=common_args.positive_int,
        default=100,
        help="query: skills in the knowledge base (default 100)",
    )
    sp.add_argument(
        "--cases",
        type=common_args.positive_int,
        default=10_000,
        help="fuzz: cases to try (default 10000)",
    )
    sp.add_argument(
        "--quick",
        action="store_true",
        help="learning: fewer repeats, ticks and calls (a smoke test)",
    )
    sp.add_argument(
        "--eval", action="store_true", help="learning: also time cobt eval --tasks all (~7 min)"
    )
    add_bench_args(sp)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return _command(args.fn)(args)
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
