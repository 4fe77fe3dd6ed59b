"""A demonstration (design §2): a multivariate time series read from the CSV interchange format.

CSV: one header row, one row per sample::

    t,ee_x,ee_y,ee_z,ee_qw,ee_qx,ee_qy,ee_qz,gripper,<obj>_x,<obj>_y,<obj>_z,<obj>_qw,<obj>_qx,<obj>_qy,<obj>_qz,...

Positions in metres, quaternions scalar first, all in the robot base frame. Everything is validated
here, at the boundary; later stages trust a :class:`Demonstration`.
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import DemonstrationError
from .geometry import quat_normalize

EE_COLUMNS = ("t", "ee_x", "ee_y", "ee_z", "ee_qw", "ee_qx", "ee_qy", "ee_qz", "gripper")
POSE_SUFFIXES = ("x", "y", "z", "qw", "qx", "qy", "qz")
MIN_SAMPLES = 50
MIN_DURATION_S = 1.0
QUATERNION_TOLERANCE = 0.01  # |‖q‖ − 1| beyond this is not rounding
MIN_OBJECT_TRAVEL_M = 0.01


@dataclass(frozen=True)
class ObjectTrack:
    """One tracked object: ``positions`` (N, 3) metres, ``quaternions`` (N, 4) wxyz, base frame."""

    name: str
    positions: np.ndarray
    quaternions: np.ndarray

    @property
    def travel(self) -> float:
        """Largest distance (metres) of the object from its first position."""
        return float(np.max(np.linalg.norm(self.positions - self.positions[0], axis=1)))


@dataclass(frozen=True)
class Demonstration:
    """A validated demonstration of N samples.

    ``t`` (N,) seconds, non-decreasing; ``ee_positions`` (N, 3) metres and ``ee_quaternions`` (N, 4)
    wxyz of the tool centre point; ``gripper`` (N,) closedness, 0 open … 1 closed (raw levels allowed);
    ``objects`` the tracked objects; ``source`` where it came from (a path or a description).
    """

    t: np.ndarray
    ee_positions: np.ndarray
    ee_quaternions: np.ndarray
    gripper: np.ndarray
    objects: tuple[ObjectTrack, ...]
    source: str = ""
    columns: tuple[str, ...] = field(default=(), compare=False)

    @property
    def n_samples(self) -> int:
        return int(self.t.shape[0])

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])

    @property
    def object_names(self) -> tuple[str, ...]:
        return tuple(o.name for o in self.objects)

    def object(self, name: str) -> ObjectTrack:
        for o in self.objects:
            if o.name == name:
                return o
        raise DemonstrationError(
            f"{self.source or 'demonstration'}: no object named {name!r}; "
            f"the objects are {', '.join(self.object_names)}"
        )

    def to_csv_text(self) -> str:
        cols = list(EE_COLUMNS) + [f"{o.name}_{s}" for o in self.objects for s in POSE_SUFFIXES]
        parts = [self.t[:, None], self.ee_positions, self.ee_quaternions, self.gripper[:, None]]
        for o in self.objects:
            parts += [o.positions, o.quaternions]
        table = np.hstack(parts)
        buf = io.StringIO()
        buf.write(",".join(cols) + "\n")
        np.savetxt(buf, table, delimiter=",", fmt="%.6f")
        return buf.getvalue()

    def write_csv(self, path: str | Path) -> None:
        Path(path).write_text(self.to_csv_text())


# --- the gripper signal, split into two levels (design §2) ---------------------------------------


@dataclass(frozen=True)
class GripperEvents:
    """The gripper signal split into two levels: ``threshold_`` (closedness), and the events as
    ``indices`` (sample where the level changes) with the new ``values`` ("open"/"close")."""

    threshold_: float
    indices: np.ndarray
    values: tuple[str, ...]

    def state_at(self, index: int) -> str | None:
        """The last event strictly before sample ``index``; None before the first event."""
        k = int(np.searchsorted(self.indices, index, side="left")) - 1
        return self.values[k] if k >= 0 else None


def gripper_events(gripper: np.ndarray, threshold: float | None = None) -> GripperEvents:
    """Split a raw gripper signal into open/close events with hysteresis around ``threshold``
    (default: midway between the signal's low and high levels)."""
    lo, hi = float(np.percentile(gripper, 1)), float(np.percentile(gripper, 99))
    if threshold is None:
        if hi - lo < 0.05:
            return GripperEvents(0.5 if hi < 0.5 else lo - 0.1, np.zeros(0, int), ())
        threshold = (lo + hi) / 2.0
    band = 0.1 * max(hi - lo, 0.05)
    # Outside the hysteresis band the level is the side of the threshold; an event is where it
    # differs from the level at the previous sample outside the band (at first: sample 0's side).
    outside = np.flatnonzero(np.abs(gripper - threshold) >= band / 2)
    level = gripper[outside] > threshold
    before = np.concatenate([[gripper[0] > threshold], level[:-1]])
    changes = level != before
    return GripperEvents(
        float(threshold),
        outside[changes].astype(int),
        tuple("close" if c else "open" for c in level[changes]),
    )


def read_csv(path: str | Path) -> Demonstration:
    """Read and validate a demonstration CSV file (design §2)."""
    path = Path(path)
    if not path.exists():
        raise DemonstrationError(f"{path}: no such file")
    if path.is_dir():
        raise DemonstrationError(f"{path}: is a directory, expected a CSV file")
    try:
        lines = path.read_text().splitlines()  # the text itself is not kept: memory
    except UnicodeDecodeError as exc:
        raise DemonstrationError(f"{path}: not a text CSV file ({exc.reason})") from None
    return _parse_lines(lines, str(path))


def parse_csv(text: str, source: str = "<csv>") -> Demonstration:
    """Parse and validate demonstration CSV text."""
    return _parse_lines(text.splitlines(), source)


def _parse_lines(lines: list[str], source: str) -> Demonstration:
    """Parse and validate the lines of a CSV text; empties ``lines`` once they are parsed.

    Lines, not one io.StringIO of the text: StringIO holds 4 bytes a character, and with the
    text and its lines kept while the arrays are built, reading was a 10-minute recording's
    peak memory."""
    first = lines.pop(0) if lines else ""
    rest = lines
    if not first.strip():
        raise DemonstrationError(
            f"{source}: empty file, expected a header row {','.join(EE_COLUMNS)},..."
        )
    header = [c.strip() for c in first.split(",")]
    _check_header(header, source)
    try:
        table = np.loadtxt(rest, delimiter=",", ndmin=2)
    except ValueError as exc:
        body = [ln for ln in rest if ln.strip()]
        raise DemonstrationError(f"{source}: {_locate_bad_cell(body, header)} ({exc})") from None
    if table.shape[0] < MIN_SAMPLES:
        raise DemonstrationError(
            f"{source}: {table.shape[0]} samples; a demonstration needs at least {MIN_SAMPLES}"
        )
    if table.shape[1] != len(header):
        raise DemonstrationError(
            f"{source}: rows have {table.shape[1]} values but the header has {len(header)} columns"
        )
    rest.clear()
    return from_table(header, table, source)


def from_arrays(
    t,
    ee,
    gripper,
    objects: dict[str, np.ndarray],
    source: str = "<arrays>",
) -> Demonstration:
    """Build and validate a demonstration from arrays: ``ee`` (N, 7) and each object (N, 7) as
    x, y, z, qw, qx, qy, qz."""
    try:
        cols = [
            np.asarray(t, float)[:, None],
            np.asarray(ee, float),
            np.asarray(gripper, float)[:, None],
        ]
        header = list(EE_COLUMNS)
        for name, arr in objects.items():
            cols.append(np.asarray(arr, float))
            header += [f"{name}_{s}" for s in POSE_SUFFIXES]
        table = np.hstack(cols)
    except (ValueError, TypeError, IndexError) as exc:
        raise DemonstrationError(
            f"{source}: arrays do not fit the demonstration layout ({exc})"
        ) from None
    _check_header(header, source)
    if table.shape[0] < MIN_SAMPLES:
        raise DemonstrationError(
            f"{source}: {table.shape[0]} samples; a demonstration needs at least {MIN_SAMPLES}"
        )
    return from_table(header, table, source)


def from_table(header: list[str], table: np.ndarray, source: str) -> Demonstration:
    """Validate a numeric table whose columns are named by ``header`` (already checked)."""
    col = {name: i for i, name in enumerate(header)}
    bad = ~np.isfinite(table)
    if bad.any():
        row, c = np.argwhere(bad)[0]
        raise DemonstrationError(
            f"{source}: row {row + 2}, column {header[c]!r}: {table[row, c]} is not a finite number"
        )
    t = table[:, col["t"]]
    dt = np.diff(t)
    if (dt < 0).any():
        i = int(np.argmax(dt < 0)) + 1
        raise DemonstrationError(
            f"{source}: time decreases at row {i + 2}: t={t[i]:.6f} after t={t[i - 1]:.6f}; "
            "timestamps must be non-decreasing"
        )
    if t[-1] - t[0] < MIN_DURATION_S:
        raise DemonstrationError(
            f"{source}: lasts {t[-1] - t[0]:.3f} s; a demonstration needs at least {MIN_DURATION_S} s"
        )

    def pose(prefix: str) -> tuple[np.ndarray, np.ndarray]:
        pos = table[:, [col[f"{prefix}_{s}"] for s in ("x", "y", "z")]]
        quat = table[:, [col[f"{prefix}_{s}"] for s in ("qw", "qx", "qy", "qz")]]
        norm = np.linalg.norm(quat, axis=1)
        off = np.abs(norm - 1.0) > QUATERNION_TOLERANCE
        if off.any():
            row = int(np.argmax(off))
            raise DemonstrationError(
                f"{source}: row {row + 2}: quaternion {prefix}_qw..{prefix}_qz has norm {norm[row]:.4f}; "
                f"a unit quaternion (norm 1 ± {QUATERNION_TOLERANCE}) is required"
            )
        return pos, quat_normalize(quat)

    ee_pos, ee_quat = pose("ee")
    objects = []
    for name in _object_names(header):
        pos, quat = pose(name)
        objects.append(ObjectTrack(name, pos, quat))
    if not any(o.travel >= MIN_OBJECT_TRAVEL_M for o in objects):
        travels = ", ".join(f"{o.name} {o.travel * 100:.1f} cm" for o in objects)
        raise DemonstrationError(
            f"{source}: no object moves (largest travel: {travels}); a demonstration must move "
            f"at least one object by {MIN_OBJECT_TRAVEL_M * 100:.0f} cm"
        )
    return Demonstration(
        t=t.copy(),
        ee_positions=ee_pos,
        ee_quaternions=ee_quat,
        gripper=table[:, col["gripper"]].copy(),
        objects=tuple(objects),
        source=source,
        columns=tuple(header),
    )


def _object_names(header: list[str]) -> list[str]:
    names = []
    for c in header[len(EE_COLUMNS) :]:
        name = c.rsplit("_", 1)[0]
        if name not in names:
            names.append(name)
    return names


def _check_header(header: list[str], source: str) -> None:
    seen: set[str] = set()
    for c in header:
        if not c:
            raise DemonstrationError(f"{source}: header has an empty column name")
        if c in seen:
            raise DemonstrationError(f"{source}: column {c!r} appears twice in the header")
        seen.add(c)
    missing = [c for c in EE_COLUMNS if c not in seen]
    if missing:
        raise DemonstrationError(
            f"{source}: missing column(s) {', '.join(missing)}; the header must start with "
            f"{','.join(EE_COLUMNS)}"
        )
    extra = [c for c in header if c not in EE_COLUMNS]
    if not extra:
        raise DemonstrationError(
            f"{source}: no object columns; add <obj>_x,<obj>_y,<obj>_z,<obj>_qw,<obj>_qx,<obj>_qy,<obj>_qz "
            "for every tracked object"
        )
    for c in extra:
        if "_" not in c or c.rsplit("_", 1)[1] not in POSE_SUFFIXES:
            raise DemonstrationError(
                f"{source}: column {c!r} is not an object pose column <obj>_{{{','.join(POSE_SUFFIXES)}}}"
            )
    for name in _object_names(header):
        lacking = [f"{name}_{s}" for s in POSE_SUFFIXES if f"{name}_{s}" not in seen]
        if lacking:
            raise DemonstrationError(
                f"{source}: object {name!r} lacks column(s) {', '.join(lacking)}"
            )


def _locate_bad_cell(body: list[str], header: list[str]) -> str:
    for r, line in enumerate(body):
        cells = line.split(",")
        if len(cells) != len(header):
            return f"row {r + 2} has {len(cells)} values, the header has {len(header)} columns"
        for c, cell in enumerate(cells):
            try:
                float(cell)
            except ValueError:
                return f"row {r + 2}, column {header[c]!r}: {cell.strip()!r} is not a number"
    return "unreadable numbers"
