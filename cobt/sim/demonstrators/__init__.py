"""The demonstrator scripts, one module per task.

Each module builds a ``cobt.sim.recorder.Plan`` for its task and registers it with
``cobt.sim.recorder.register_demonstrator``; importing this package imports (registers) them all,
pick-and-place first.
"""

import pkgutil
from importlib import import_module

_OTHERS = sorted(m.name for m in pkgutil.iter_modules(__path__) if not m.name.startswith("_"))
SCRIPTS = ("pick_place", *(name for name in _OTHERS if name != "pick_place"))

for _name in SCRIPTS:
    import_module(f"{__name__}.{_name}")
