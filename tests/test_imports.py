"""What a ``cobt`` process imports: a command loads the modules it runs and no others (a
``cobt learn`` process spent most of its time importing what learning never uses), and the lazy
names of :mod:`cobt.asp` are the ones its star imports gave."""

from __future__ import annotations

import ast
import json
import subprocess
import sys

from synthetic import pick_place

# What learning a CSV does not use: the explanations, the composition, the queries' predicates
# of composition, the services (zenoh, TLS, signing), the simulator, the figures.
NOT_FOR_LEARN = (
    "cobt.explain",
    "cobt.composition",
    "cobt.asp.composition",
    "cobt.cli.compose",
    "cobt.cli.sim",
    "cobt.services.config",
    "cobt.services.protocol",
    "cobt.services.tls",
    "cobt.services.signing",
    "cobt.services.access",
    "cobt.sim",
    "cobt.figures",
    "cobt.btcpp",
    "cobt.importers",
    "zenoh",
    "mujoco",
    "cryptography",
    "matplotlib",
    "scipy",
)
NOT_FOR_HELP = ("numpy", "clorm", "clingo", "py_trees", "cobt.asp", "cobt.knowledge_base")


def _modules_after(argv: list[str]) -> tuple[int, list[str]]:
    """``cobt ARGV`` run through :func:`cobt.cli.main` in a fresh interpreter: its exit status
    and the modules loaded when it returned."""
    code = (
        "import json, sys; from cobt.cli import main; status = main(sys.argv[1:]); "
        "sys.stdout.flush(); print(); print(json.dumps([status, sorted(sys.modules)]))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code, *argv], capture_output=True, text=True, check=True
    )
    status, modules = json.loads(out.stdout.strip().splitlines()[-1])
    return status, modules


def _loaded(modules: list[str], names: tuple[str, ...]) -> list[str]:
    return [n for n in names if any(m == n or m.startswith(n + ".") for m in modules)]


def test_learn_loads_only_what_learning_runs(tmp_path):
    csv = tmp_path / "demo.csv"
    pick_place(seed=3, realistic=True).write_csv(csv)
    status, modules = _modules_after(["learn", str(csv), "--name", "p", "--kb", str(tmp_path)])
    assert status == 0
    assert (tmp_path / "skills" / "p").is_dir()
    assert _loaded(modules, NOT_FOR_LEARN) == []
    # what it does run
    for needed in ("cobt.pipeline", "cobt.asp.conditions", "cobt.knowledge_base", "py_trees"):
        assert needed in modules


def test_help_loads_no_library_of_the_pipeline():
    code = (
        "import contextlib, io, sys; from cobt.cli import main\n"
        "with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit):\n"
        "    main(['--help'])\n"
        "print(sorted(sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    modules = ast.literal_eval(out.stdout.strip())
    assert "cobt.cli.serve" in modules  # its options are registered
    assert _loaded(modules, NOT_FOR_HELP + NOT_FOR_LEARN) == []


def test_lazy_asp_names_are_those_of_the_star_imports():
    """In a fresh interpreter: every name ``from .X import *`` of the five submodules (in their
    order) put into ``cobt.asp`` is the same object through the lazy package, and the other
    modules' names do not load the composition's."""
    code = """
import importlib, sys
import cobt.asp as asp
assert asp.solve_conditions is importlib.import_module("cobt.asp.conditions").solve_conditions
assert "cobt.asp.composition" not in sys.modules
assert asp.CollisionDistance.__module__ == "cobt.asp.composition"  # loads it, first of all
eager = {}
for sub in ("composition", "conditions", "knowledge", "query", "solver"):
    module = importlib.import_module("cobt.asp." + sub)
    eager.update((k, v) for k, v in vars(module).items() if not k.startswith("_"))
for sub in ("composition", "conditions", "knowledge", "query", "solver"):
    eager.setdefault(sub, importlib.import_module("cobt.asp." + sub))
wrong = [k for k, v in eager.items() if getattr(asp, k) is not v]
assert not wrong, wrong
from cobt.asp import Iterable, QueryError, _parsed, solve_composition
assert _parsed is importlib.import_module("cobt.asp.solver")._parsed
try:
    asp.no_such_name
except AttributeError:
    print("ok")
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "ok"
