"""The CoBT authors' published demonstrations: pickled dictionaries, read with a restricted
unpickler into a :class:`~cobt.demonstration.Demonstration`.

A file holds a dict with (at least) these keys:

- ``Dataset`` — the robot's recording, N samples. Either a 2-D array (N, ≥ 9) whose columns are
  ``t, x, y, z, qw, qx, qy, qz, gripper`` followed, when present, by the six joint angles
  (``j1..j6``, rad) — the assumed column order (``DATASET_COLUMNS``), or a dict of arrays keyed by
  column name (``t``/``time``; ``x, y, z`` or ``position`` (N, 3); ``qw, qx, qy, qz`` or
  ``quaternion``/``orientation`` (N, 4), scalar first; ``gripper``; ``joints``/``q`` (N, 6) or
  ``j1..j6``). End-effector positions in metres in the robot base frame.
- ``Target_Object_dataset``, ``Goal_Object_dataset`` — the tracked objects' poses in the
  motion-capture frame: a 2-D array (M, 8) ``t, x, y, z, qw, qx, qy, qz`` on the tracker's own
  clock (resampled onto the robot's: linear, slerp), or (N, 7) ``x, y, z, qw, qx, qy, qz`` row
  aligned with ``Dataset``, or a dict of arrays with the same names as above. Mapped into the base
  frame by ``tracker_to_base`` (or left in the tracker frame for :mod:`cobt.calibration`).
- ``Post_conditions`` — kept as loaded (:func:`load_memory`), not used for learning.

The unpickler admits only numpy array reconstruction (``numpy.core.multiarray._reconstruct`` and
its ``numpy._core`` spelling, ``numpy.ndarray``, ``numpy.dtype``, numpy scalars and
``_frombuffer``) and plain containers; anything else (a class, a function) is refused naming it,
before it is imported. A pandas DataFrame is refused too: save its ``.to_numpy()`` instead.
"""

from __future__ import annotations

import builtins
import importlib
import pickle
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from ..demonstration import Demonstration, from_arrays
from ..geometry import Pose
from . import RecordingError
from .streams import PoseStream, compose

DATASET_COLUMNS = (
    "t",
    "x",
    "y",
    "z",
    "qw",
    "qx",
    "qy",
    "qz",
    "gripper",
    "j1",
    "j2",
    "j3",
    "j4",
    "j5",
    "j6",
)
OBJECT_KEYS = {"target": "Target_Object_dataset", "goal": "Goal_Object_dataset"}
REQUIRED_KEYS = ("Dataset", *OBJECT_KEYS.values())

# (module, name) the unpickler may resolve; numpy 1 and numpy 2 spell the module differently.
_NUMPY_CORE = ("numpy.core", "numpy._core")
_ALLOWED_NUMPY = {
    ("multiarray", "_reconstruct"),
    ("multiarray", "scalar"),
    ("numeric", "_frombuffer"),
}
_ALLOWED_BUILTINS = {"dict", "list", "tuple", "set", "frozenset", "complex", "bytearray"}


class RestrictedUnpickler(pickle.Unpickler):
    """Unpickles numpy arrays, numpy scalars and plain containers only."""

    def __init__(self, file, source: str):
        super().__init__(file)
        self.source = source

    def find_class(self, module: str, name: str):
        if module == "numpy" and name in ("ndarray", "dtype"):
            return getattr(np, name)
        if module.startswith("numpy.dtypes") and name.endswith("DType"):
            return getattr(importlib.import_module("numpy.dtypes"), name)
        for core in _NUMPY_CORE:
            if module.startswith(core + "."):
                sub = module[len(core) + 1 :]
                if (sub, name) in _ALLOWED_NUMPY:
                    return _numpy_core_attr(sub, name)
        if module == "builtins" and name in _ALLOWED_BUILTINS:
            return getattr(builtins, name)
        if (
            module == "_codecs" and name == "encode"
        ):  # protocol 2 spells bytes as encode(str, latin1)
            import _codecs

            return _codecs.encode
        if module == "collections" and name == "OrderedDict":
            from collections import OrderedDict

            return OrderedDict
        raise RecordingError(
            f"{self.source}: refuses to unpickle {module}.{name}: a CoBT demonstration pickle may "
            "hold only numpy arrays, numpy scalars and plain containers (dict, list, tuple, set)"
        )


def _numpy_core_attr(sub: str, name: str):
    for core in ("numpy._core", "numpy.core"):
        try:
            return getattr(importlib.import_module(f"{core}.{sub}"), name)
        except (ImportError, AttributeError):
            continue
    raise RecordingError(f"this numpy has no {sub}.{name} to rebuild arrays with")


def load_memory(path: str | Path) -> dict:
    """The pickled dictionary, loaded with :class:`RestrictedUnpickler`."""
    path = Path(path)
    if not path.is_file():
        raise RecordingError(f"{path}: no such file (a pickled CoBT demonstration)")
    with open(path, "rb") as f:
        try:
            data = RestrictedUnpickler(f, str(path)).load()
        except RecordingError:
            raise
        except (pickle.UnpicklingError, EOFError, ValueError, TypeError, IndexError) as exc:
            raise RecordingError(f"{path}: not a readable pickle ({exc})") from None
    if not isinstance(data, Mapping):
        raise RecordingError(
            f"{path}: holds a {type(data).__name__}; a dict with keys {', '.join(REQUIRED_KEYS)} is expected"
        )
    missing = [k for k in REQUIRED_KEYS if k not in data]
    if missing:
        raise RecordingError(
            f"{path}: no key(s) {', '.join(missing)}; the file's keys are {', '.join(map(str, data))}"
        )
    return dict(data)


def read_cobt_memory(
    path: str | Path,
    tracker_to_base: Pose | None = None,
    names: Mapping[str, str] | None = None,
) -> Demonstration:
    """Read a CoBT demonstration pickle (module docstring: keys, column layout, assumptions).

    ``tracker_to_base`` the motion-capture frame's pose in the robot base frame (None: objects stay
    in the tracker frame); ``names`` role → object name (default target → "target", goal → "goal").
    """
    data = load_memory(path)
    src = str(path)
    names = {"target": "target", "goal": "goal", **(names or {})}
    ds = _table(data["Dataset"], src, "Dataset")
    t = _column(ds, ("t", "time", "timestamp"), 0, src, "Dataset")
    n = len(t)
    ee = np.hstack(
        [
            _block(ds, ("position", "pos", "ee_position"), ("x", "y", "z"), 1, 3, src, "Dataset"),
            _block(
                ds,
                ("quaternion", "orientation", "quat", "ee_quaternion"),
                ("qw", "qx", "qy", "qz"),
                4,
                4,
                src,
                "Dataset",
            ),
        ]
    )
    gripper = _column(ds, ("gripper", "grip", "gripper_state"), 8, src, "Dataset")
    objects = {}
    for role, key in OBJECT_KEYS.items():
        objects[names[role]] = _object(data[key], t, n, src, key)
    if tracker_to_base is not None:
        for name, arr in objects.items():
            base = (
                np.repeat(tracker_to_base.position[None], n, 0),
                np.repeat(tracker_to_base.quaternion[None], n, 0),
            )
            p, q = compose(base, (arr[:, :3], arr[:, 3:]))
            objects[name] = np.hstack([p, q])
    return from_arrays(t, ee, gripper, objects, source=src)


def memory_joints(path: str | Path) -> np.ndarray | None:
    """The joint angles (N, 6) rad of a CoBT demonstration pickle, or None when it has none."""
    ds = _table(load_memory(path)["Dataset"], str(path), "Dataset")
    if isinstance(ds, dict):
        for k in ("joints", "q", "joint_angles"):
            if k in ds:
                return np.asarray(ds[k], float).reshape(-1, 6)
        if all(f"j{i}" in ds for i in range(1, 7)):
            return np.stack([np.asarray(ds[f"j{i}"], float) for i in range(1, 7)], 1)
        return None
    return ds[:, 9:15] if ds.shape[1] >= 15 else None


def _table(value, src: str, key: str):
    """A dict of arrays (lower-case keys) or a 2-D float array."""
    if isinstance(value, Mapping):
        return {str(k).lower(): v for k, v in value.items()}
    try:
        arr = np.asarray(value, float)
    except (TypeError, ValueError):
        raise RecordingError(
            f"{src}: {key} is neither a dict of arrays nor a numeric 2-D array"
        ) from None
    if arr.ndim != 2:
        raise RecordingError(
            f"{src}: {key} has shape {arr.shape}; a 2-D array (samples × columns) is expected"
        )
    return arr


def _column(table, keys, index: int, src: str, what: str) -> np.ndarray:
    if isinstance(table, dict):
        for k in keys:
            if k in table:
                return np.asarray(table[k], float).reshape(-1)
        raise RecordingError(
            f"{src}: {what} has no column {' / '.join(keys)}; its columns are {', '.join(table)}"
        )
    if table.shape[1] <= index:
        raise RecordingError(
            f"{src}: {what} has {table.shape[1]} columns; at least {index + 1} are expected "
            f"({', '.join(DATASET_COLUMNS[: index + 1])})"
        )
    return table[:, index]


def _block(table, keys, columns, index: int, width: int, src: str, what: str) -> np.ndarray:
    if isinstance(table, dict):
        for k in keys:
            if k in table:
                return np.asarray(table[k], float).reshape(-1, width)
        if all(c in table for c in columns):
            return np.stack([np.asarray(table[c], float).reshape(-1) for c in columns], 1)
        raise RecordingError(
            f"{src}: {what} has no {' / '.join(keys)} nor {', '.join(columns)} columns; its columns "
            f"are {', '.join(table)}"
        )
    if table.shape[1] < index + width:
        raise RecordingError(
            f"{src}: {what} has {table.shape[1]} columns; {index + width} are expected at least "
            f"({', '.join(DATASET_COLUMNS[: index + width])})"
        )
    return table[:, index : index + width]


def _object(value, t: np.ndarray, n: int, src: str, key: str) -> np.ndarray:
    """Object poses (N, 7) on the Dataset's clock."""
    table = _table(value, src, key)
    if isinstance(table, dict):
        pos = _block(table, ("position", "pos"), ("x", "y", "z"), 0, 3, src, key)
        quat = _block(
            table, ("quaternion", "orientation", "quat"), ("qw", "qx", "qy", "qz"), 0, 4, src, key
        )
        times = next(
            (
                np.asarray(table[k], float).reshape(-1)
                for k in ("t", "time", "timestamp")
                if k in table
            ),
            None,
        )
    elif table.shape[1] == 8:
        times, pos, quat = table[:, 0], table[:, 1:4], table[:, 4:8]
    elif table.shape[1] == 7:
        times, pos, quat = None, table[:, :3], table[:, 3:7]
    else:
        raise RecordingError(
            f"{src}: {key} has {table.shape[1]} columns; expected 8 (t, x, y, z, qw, qx, qy, qz) or "
            "7 (x, y, z, qw, qx, qy, qz, one row per Dataset row)"
        )
    if times is None:
        if len(pos) != n:
            raise RecordingError(
                f"{src}: {key} has {len(pos)} rows and no time column; without one it must have one "
                f"row per Dataset row ({n})"
            )
        return np.hstack([pos, quat])
    if not (np.isfinite(times).all() and np.isfinite(pos).all() and np.isfinite(quat).all()):
        raise RecordingError(f"{src}: {key} holds values that are not finite numbers")
    norm = np.linalg.norm(quat, axis=1)
    if (norm < 1e-9).any():
        raise RecordingError(f"{src}: {key} row {int(np.argmax(norm < 1e-9))}: zero quaternion")
    p, q = PoseStream.build(times, pos, quat).at(t)
    return np.hstack([p, q])
