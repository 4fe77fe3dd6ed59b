"""The task scenes, one module per task: the objects' MJCF (``model.register_kind``), the task's
spec and success check (``tasks.register_task``) and, where it has one, its goal arrangement
(``tasks.register_goal_arrangement``). Importing this package registers them all, pick-and-place
first (the paper's first task).
"""

import pkgutil
from importlib import import_module

_OTHERS = sorted(m.name for m in pkgutil.iter_modules(__path__) if not m.name.startswith("_"))
SCENES = ("pick_place", *(name for name in _OTHERS if name != "pick_place"))

for _name in SCENES:
    import_module(f"{__name__}.{_name}")
