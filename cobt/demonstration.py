"""A demonstration (design §2): a multivariate time series read from the CSV interchange format.

CSV: one header row, one row per sample::

    t,ee_x,ee_y,ee_z,ee_qw,ee_qx,ee_qy,ee_qz,gripper,<obj>_x,<obj>_y,<obj>_z,<obj>_qw,<obj>_qx,<obj>_qy,<obj>_qz,...

Positions in metres, quaternions scalar first, all in the robot base frame; columns in any order.
Everything is validated here, at the boundary; later stages trust a :class:`Demonstration`.

Checked for sense, not only syntax (:func:`check_sense`): timestamps in milliseconds, microseconds
or nanoseconds are converted to seconds; a hole in the timestamps longer than a minute is refused
(learning's cost would follow the time span), shorter holes are warned about; tracker glitches (a
sample farther than an object can move, 5 m/s) are removed, a jump that does not come back is
refused with its row; an object that moves while the hand is far from it, while the gripper never
closes or while it reads open (an inverted signal), a gripper that chatters and a recording that
ends mid-motion are warned about. The warnings travel with the demonstration into the skill.

Long because the checks for sense belong with the format they check: one boundary, one module.
"""

from __future__ import annotations

import codecs
import hashlib
import io
import stat
import threading
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Generic, Protocol, TypeVar

import numpy as np

from .errors import DemonstrationError
from .geometry import quat_normalize

EE_COLUMNS = ("t", "ee_x", "ee_y", "ee_z", "ee_qw", "ee_qx", "ee_qy", "ee_qz", "gripper")
POSE_SUFFIXES = ("x", "y", "z", "qw", "qx", "qy", "qz")
MIN_SAMPLES = 50
MIN_DURATION_S = 1.0
QUATERNION_TOLERANCE = 0.01  # |‖q‖ − 1| beyond this is not rounding
MIN_OBJECT_TRAVEL_M = 0.01
MAX_CSV_BYTES = 4_000_000_000


class _Named(Protocol):
    @property
    def name(self) -> str: ...


_O = TypeVar("_O", bound=_Named)


class NamedObjects(Generic[_O]):
    """What a demonstration and a goal scene share: ``objects`` that each have a name, the names
    in order and the object of a name; :meth:`no_object` words the error for a name not there."""

    objects: tuple[_O, ...]

    @property
    def object_names(self) -> tuple[str, ...]:
        return tuple(o.name for o in self.objects)

    def object(self, name: str) -> _O:
        for o in self.objects:
            if o.name == name:
                return o
        raise self.no_object(name)

    def no_object(self, name: str) -> Exception:
        raise NotImplementedError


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
class Demonstration(NamedObjects[ObjectTrack]):
    """A validated demonstration of N samples.

    ``t`` (N,) seconds, non-decreasing; ``ee_positions`` (N, 3) metres and ``ee_quaternions`` (N, 4)
    wxyz of the tool centre point; ``gripper`` (N,) closedness, 0 open … 1 closed (raw levels allowed);
    ``objects`` the tracked objects; ``source`` where it came from (a path or a description);
    ``warnings`` what the checks for sense found and repaired or doubt (one sentence each).
    """

    t: np.ndarray
    ee_positions: np.ndarray
    ee_quaternions: np.ndarray
    gripper: np.ndarray
    objects: tuple[ObjectTrack, ...]
    source: str = ""
    columns: tuple[str, ...] = field(default=(), compare=False)
    warnings: tuple[str, ...] = field(default=(), compare=False)

    @property
    def n_samples(self) -> int:
        return int(self.t.shape[0])

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])

    def no_object(self, name: str) -> DemonstrationError:
        return DemonstrationError(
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
        return self.states_at([index])[0]

    def states_at(self, indices) -> list[str | None]:
        """:meth:`state_at` of every sample of ``indices``, from one search."""
        last = (np.searchsorted(self.indices, np.asarray(indices, int), side="left") - 1).tolist()
        return [self.values[k] if k >= 0 else None for k in last]


GRIPPER_HELD_S = 0.5  # a gripper level is one the signal holds this long, not a spike


def gripper_events(
    gripper: np.ndarray, threshold: float | None = None, t: np.ndarray | None = None
) -> GripperEvents:
    """Split a raw gripper signal into open/close events with hysteresis around ``threshold``
    (default: midway between the signal's low and high levels).

    The levels are its 1st and 99th percentiles, widened, when the sample times ``t`` (s) are
    given, to the lowest and highest values it holds for GRIPPER_HELD_S (a running median): a
    percentile is a fraction of the time, so a grasp of a few seconds in a long idle recording
    would not reach the 99th."""
    lo, hi = float(np.percentile(gripper, 1)), float(np.percentile(gripper, 99))
    if t is not None and gripper.shape[0] > 2:
        step = float(np.median(np.diff(t)))
        width = int(min(GRIPPER_HELD_S / step, gripper.shape[0])) if step > 0 else 1
        if width > 1:
            held = _running_median(gripper, width | 1)
            lo, hi = min(lo, float(held.min())), max(hi, float(held.max()))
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


def _running_median(x: np.ndarray, width: int) -> np.ndarray:
    """The median of ``x`` over each window of ``width`` (odd) samples that fits inside it."""
    # Subsampled so that a window holds at most 25 samples: a 500 Hz signal's 0.5 s median is
    # the level it holds either way, at a twentieth of the cost.
    stride = max(1, width // 25)
    windows = np.lib.stride_tricks.sliding_window_view(x[::stride], max(1, width // stride))
    return np.median(windows, axis=1)


def read_csv(path: str | Path) -> Demonstration:
    """Read and validate a demonstration CSV file (design §2)."""
    return _read_csv(Path(path), digest=False)[0]


def read_csv_digest(path: str | Path) -> tuple[Demonstration, str]:
    """:func:`read_csv`, and the sha256 (hex) of the file's bytes: the file is read once."""
    return _read_csv(Path(path), digest=True)


def _read_csv(path: Path, digest: bool) -> tuple[Demonstration, str]:
    try:
        st = path.stat()
    except FileNotFoundError:
        raise DemonstrationError(f"{path}: no such file") from None
    except OSError as exc:
        raise DemonstrationError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    if stat.S_ISDIR(st.st_mode):
        raise DemonstrationError(f"{path}: is a directory, expected a CSV file")
    if not stat.S_ISREG(st.st_mode):  # a FIFO waits for a writer, /dev/zero never ends
        raise DemonstrationError(f"{path}: not a regular file (a pipe or a device); save it first")
    if st.st_size > MAX_CSV_BYTES:
        raise DemonstrationError(
            f"{path}: {st.st_size / 1e9:.1f} GB; at most {MAX_CSV_BYTES / 1e9:.0f} GB of CSV"
        )
    try:
        data = path.read_bytes()
    except MemoryError:
        raise DemonstrationError(f"{path}: too large to read into memory") from None
    except OSError as exc:
        raise DemonstrationError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    # The digest is taken on the other core while the table is parsed: hashlib lets go of the
    # interpreter's lock over large data, numpy's parser does not.
    hasher = hashlib.sha256()
    hashing = threading.Thread(target=hasher.update, args=(data,), daemon=True)
    if digest:
        hashing.start()
    source = str(path)
    try:
        parsed = _table_of_bytes(data, source)
    finally:
        if digest:
            hashing.join()
    sha256 = hasher.hexdigest() if digest else ""
    if parsed is not None:
        del data  # not held while the table is checked: a long recording's peak memory
        return _checked(*parsed, source), sha256
    try:  # utf-8-sig: the byte-order mark spreadsheet programs write is no column name
        lines = data.decode("utf-8-sig").splitlines()
    except UnicodeDecodeError as exc:
        raise DemonstrationError(f"{source}: not a text CSV file ({exc.reason})") from None
    except MemoryError:
        raise DemonstrationError(f"{source}: too large to read into memory") from None
    del data
    return _parse_lines(lines, source), sha256


def _table_of_bytes(data: bytes, source: str) -> tuple[list[str], np.ndarray] | None:
    """The header and the numeric table of an ASCII CSV file's bytes (``\\n`` or ``\\r\\n`` line
    ends), parsed as they are (no decoded copy of the text). None for anything else and for a
    bad cell or byte: :func:`_parse_lines` then parses the text and locates what is wrong."""
    if data.startswith(codecs.BOM_UTF8):  # written by spreadsheet programs; no column name
        data = data[len(codecs.BOM_UTF8) :]
    if not data.isascii():
        return None
    if b"\r" in data:  # the \r\n of a spreadsheet export; a lone \r is left to the lines
        data = data.replace(b"\r\n", b"\n")
        if b"\r" in data:
            return None
    f = io.BytesIO(data)  # shares the bytes
    header = _header(f.readline().decode("ascii"), source)
    try:
        with warnings.catch_warnings():  # no rows: a warning, then the check of the count
            warnings.simplefilter("ignore", UserWarning)
            return header, np.loadtxt(f, delimiter=",", ndmin=2, encoding="latin1")
    except (ValueError, MemoryError):
        return None


def parse_csv(text: str, source: str = "<csv>") -> Demonstration:
    """Parse and validate demonstration CSV text."""
    return _parse_lines(text.splitlines(), source)


def _parse_lines(lines: list[str], source: str) -> Demonstration:
    """Parse and validate the lines of a CSV text; empties ``lines`` once they are parsed.

    Lines, not one io.StringIO of the text: StringIO holds 4 bytes a character, and with the
    text and its lines kept while the arrays are built, reading was a 10-minute recording's
    peak memory."""
    header = _header(lines.pop(0) if lines else "", source)
    rest = lines
    if not any(ln.strip() for ln in rest):  # loadtxt would warn and return an empty table
        raise DemonstrationError(
            f"{source}: 0 samples; a demonstration needs at least {MIN_SAMPLES}"
        )
    try:
        table = np.loadtxt(rest, delimiter=",", ndmin=2)
    except ValueError as exc:
        body = [ln for ln in rest if ln.strip()]
        raise DemonstrationError(f"{source}: {_locate_bad_cell(body, header)} ({exc})") from None
    rest.clear()
    return _checked(header, table, source)


def _header(first: str, source: str) -> list[str]:
    """The column names of header row ``first``, checked (design §2)."""
    first = first.lstrip("\ufeff")
    if not first.strip():
        raise DemonstrationError(
            f"{source}: empty file, expected a header row {','.join(EE_COLUMNS)},..."
        )
    header = [c.strip() for c in first.split(",")]
    _check_header(header, source)
    return header


def _checked(header: list[str], table: np.ndarray, source: str) -> Demonstration:
    """The demonstration of ``table``, parsed under ``header``, once its shape is checked."""
    if table.shape[0] < MIN_SAMPLES:
        raise DemonstrationError(
            f"{source}: {table.shape[0]} samples; a demonstration needs at least {MIN_SAMPLES}"
        )
    if table.shape[1] != len(header):
        raise DemonstrationError(
            f"{source}: rows have {table.shape[1]} values but the header has {len(header)} columns"
        )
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
    """Validate a numeric table whose columns are named by ``header`` (already checked), and check
    it for sense (:func:`check_sense`)."""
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
            f"{source}: time decreases at row {i + 2}: t={_seconds(t[i])} after "
            f"t={_seconds(t[i - 1])}; "
            "timestamps must be non-decreasing"
        )
    warnings: list[str] = []
    t = _in_seconds(t, warnings)
    if t[-1] - t[0] < MIN_DURATION_S:
        raise DemonstrationError(
            f"{source}: lasts {t[-1] - t[0]:.3f} s; a demonstration needs at least {MIN_DURATION_S} s"
        )
    step = _check_holes(t, source, warnings)
    gripper = table[:, col["gripper"]].copy()
    if (np.abs(gripper) > MAX_GRIPPER).any():
        row = int(np.argmax(np.abs(gripper) > MAX_GRIPPER))
        raise DemonstrationError(
            f"{source}: row {row + 2}, column 'gripper': {gripper[row]:g} is no closedness "
            f"(0 open … 1 closed, or a raw level within ±{MAX_GRIPPER:g})"
        )

    def pose(prefix: str) -> tuple[np.ndarray, np.ndarray]:
        pos = table[:, [col[f"{prefix}_{s}"] for s in ("x", "y", "z")]]
        quat = table[:, [col[f"{prefix}_{s}"] for s in ("qw", "qx", "qy", "qz")]]
        with np.errstate(over="ignore"):  # 1e308 in a cell: an infinite norm, refused below
            norm = np.linalg.norm(quat, axis=1)
        off = ~(np.abs(norm - 1.0) <= QUATERNION_TOLERANCE)
        if off.any():
            row = int(np.argmax(off))
            raise DemonstrationError(
                f"{source}: row {row + 2}: quaternion {prefix}_qw..{prefix}_qz has norm {norm[row]:.4f}; "
                f"a unit quaternion (norm 1 ± {QUATERNION_TOLERANCE}) is required"
            )
        quat = quat_normalize(quat)
        pos = _without_glitches(prefix, pos, t, step, source, warnings)
        _check_turns(prefix, quat, t, step, source)
        return pos, quat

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
    demo = Demonstration(
        t=t.copy(),
        ee_positions=ee_pos,
        ee_quaternions=ee_quat,
        gripper=gripper,
        objects=tuple(objects),
        source=source,
        columns=tuple(header),
    )
    return replace(demo, warnings=tuple(warnings) + check_sense(demo))


# --- checks for sense: units, holes, glitches, and what the objects did ------------------------

MAX_STEP_S = 0.2
"""A median step between samples longer than this (slower than 5 Hz) suggests another unit."""
TIME_UNITS = ((1e3, "milliseconds"), (1e6, "microseconds"), (1e9, "nanoseconds"))
HOLE_STEPS = 20.0
HOLE_MIN_S = 0.25
"""A step longer than both HOLE_STEPS median steps and HOLE_MIN_S is a hole in the timestamps."""
MAX_HOLE_S = 60.0
"""A longer hole is refused: no recorder pauses a minute between two samples of one motion."""
MAX_SPEED_M_S = 5.0
"""Faster than a hand or a tracked object moves (real hand-guiding: 0.1–0.6 m/s)."""
GLITCH_MIN_M = 0.05
MAX_POSITION_M = 100.0
"""Farther from the robot base than any tracked workspace: a glitch whatever the neighbours."""
MAX_GLITCH_FRACTION = 0.02
MAX_TURN_RAD_S = 30.0
MAX_GRIPPER = 1e6
MOVING_M_S = 0.05
"""An object or the hand moving faster than this is in motion (hand tremor is ~0.02 m/s)."""
FAR_M = 0.3
"""The hand farther than this from a moving object is not moving it."""
END_WINDOW_S = 0.3
SENSE_GRID_S = 0.05


def _seconds(x: float) -> str:
    return f"{x:.6f}" if abs(x) < 1e9 else f"{x:.6g}"


def _rows(indices) -> str:
    """Row numbers (CSV lines: the header is line 1) of sample ``indices``, at most five shown."""
    rows = [str(int(i) + 2) for i in indices]
    return ", ".join(rows[:5]) + (f" … ({len(rows)} rows)" if len(rows) > 5 else "")


def _median_step(t: np.ndarray) -> float:
    steps = np.diff(t)
    steps = steps[steps > 0]
    return float(np.median(steps)) if steps.size else 0.0


def _in_seconds(t: np.ndarray, warnings: list[str]) -> np.ndarray:
    """``t`` in seconds: a recording whose median step is slower than 5 Hz is in milliseconds,
    microseconds or nanoseconds when that unit gives a plausible rate and at least
    MIN_DURATION_S; it is converted, and the conversion is a warning."""
    med = _median_step(t)
    if med <= MAX_STEP_S:
        return t
    for factor, unit in TIME_UNITS:
        if med / factor <= MAX_STEP_S and (t[-1] - t[0]) / factor >= MIN_DURATION_S:
            warnings.append(
                f"t is in {unit}, not seconds: its median step {med:g} would be "
                f"{1 / med:.3g} Hz over {(t[-1] - t[0]) / 3600:.3g} h in seconds, "
                f"{factor / med:.0f} Hz over {(t[-1] - t[0]) / factor:.1f} s in {unit}; "
                f"converted to seconds (divided by {factor:.0e})"
            )
            return t[0] / factor + (t - t[0]) / factor
    return t


def _check_holes(t: np.ndarray, source: str, warnings: list[str]) -> float:
    """The median step (s); a hole longer than MAX_HOLE_S is refused, shorter ones warned about."""
    med = _median_step(t)
    steps = np.diff(t)
    longest = int(np.argmax(steps))
    if steps[longest] > MAX_HOLE_S:
        raise DemonstrationError(
            f"{source}: row {longest + 3}: no sample for {steps[longest]:.6g} s after "
            f"t={t[longest]:.6g} s (row {longest + 2}); a hole longer than {MAX_HOLE_S:.0f} s is "
            "refused: cut the recording there, or check that t is one clock in one unit"
        )
    holes = np.flatnonzero(steps > max(HOLE_STEPS * med, HOLE_MIN_S))
    if holes.size:
        warnings.append(
            f"{holes.size} hole(s) in the timestamps, the longest {steps[longest]:.2f} s after "
            f"row {longest + 2} (t={t[longest]:.2f} s; median step {med * 1000:.1f} ms), at "
            f"row(s) {_rows(holes + 1)}: the motion across a hole is interpolated"
        )
    return med


def edge_median(x: np.ndarray, width: int) -> np.ndarray:
    """The median of each sample of ``x`` (N,) or (N, k) and its neighbours, over a window of
    ``width`` (odd) samples along the first axis, the ends repeated: what
    ``scipy.ndimage.median_filter(x, size=(width, 1), mode="nearest")`` computes, without loading
    scipy.ndimage into learning."""
    half = width // 2
    padded = np.concatenate([np.repeat(x[:1], half, 0), x, np.repeat(x[-1:], half, 0)])
    return np.median(np.lib.stride_tricks.sliding_window_view(padded, width, axis=0), axis=-1)


def _without_glitches(
    name: str, pos: np.ndarray, t: np.ndarray, step: float, source: str, warnings: list[str]
) -> np.ndarray:
    """``pos`` (N, 3) m with tracker glitches removed: samples farther from their neighbours'
    median than MAX_SPEED_M_S allows are interpolated over (a warning names their rows); more
    than MAX_GLITCH_FRACTION of them, or a jump that does not come back, is refused."""
    half = 4
    clipped = np.clip(pos, -MAX_POSITION_M, MAX_POSITION_M)
    tol = max(GLITCH_MIN_M, MAX_SPEED_M_S * half * step)
    # A sample within ``half`` steps of every other in its window is at most ``half`` times the
    # largest step (per axis) from their median: when that bound is within ``tol`` no sample is a
    # glitch, and the median filter is not needed (a clean 500 Hz track: mm against 5 cm).
    largest = np.abs(np.diff(clipped, axis=0)).max(axis=0) if len(pos) > 1 else np.zeros(3)
    if half * float(np.linalg.norm(largest)) <= tol:
        dev = np.zeros(len(pos))
    else:
        dev = np.linalg.norm(clipped - edge_median(clipped, 2 * half + 1), axis=1)
    bad = (dev > tol) | (np.abs(pos) > MAX_POSITION_M).any(axis=1)
    if bad.any():
        k = int(bad.sum())
        first = int(np.argmax(bad))
        if k > max(5, MAX_GLITCH_FRACTION * len(pos)):
            raise DemonstrationError(
                f"{source}: {name} jumps farther than {MAX_SPEED_M_S:g} m/s allows in {k} rows "
                f"(first row {first + 2}: {dev[first]:.3g} m from its neighbours); a few tracker "
                "glitches are removed, this many mean the track is lost: fix the recording"
            )
        good, raw = ~bad, pos
        pos = pos.copy()
        for c in range(3):
            pos[bad, c] = np.interp(t[bad], t[good], pos[good, c])
        with np.errstate(over="ignore", invalid="ignore"):
            far = float(np.max(np.linalg.norm(raw[bad] - pos[bad], axis=1)))
        warnings.append(
            f"{name}: removed {k} tracker glitch(es) at row(s) {_rows(np.flatnonzero(bad))} "
            f"(up to {far:.3g} m from where it was, more than "
            f"{MAX_SPEED_M_S:g} m/s); interpolated over"
        )
    jumps = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    allowed = np.maximum(GLITCH_MIN_M, MAX_SPEED_M_S * np.maximum(np.diff(t), 2 * step))
    over = np.flatnonzero(jumps > allowed)
    if over.size:
        i = int(over[0])
        raise DemonstrationError(
            f"{source}: row {i + 3}: {name} jumps {jumps[i]:.3g} m from row {i + 2} in "
            f"{t[i + 1] - t[i]:.3g} s and stays there (more than {MAX_SPEED_M_S:g} m/s); a tracker "
            "glitch or a swapped object: fix the recording"
        )
    return pos


def _check_turns(name: str, quat: np.ndarray, t: np.ndarray, step: float, source: str) -> None:
    """Refuses an orientation that turns faster than MAX_TURN_RAD_S in more than
    MAX_GLITCH_FRACTION of the rows (random orientations, a scrambled quaternion column)."""
    dots = np.clip(np.abs(np.sum(quat[1:] * quat[:-1], axis=1)), 0.0, 1.0)
    angle = 2.0 * np.arccos(dots)
    allowed = np.maximum(0.5, MAX_TURN_RAD_S * np.maximum(np.diff(t), 2 * step))
    over = np.flatnonzero(angle > allowed)
    if over.size > max(5, MAX_GLITCH_FRACTION * len(quat)):
        raise DemonstrationError(
            f"{source}: the orientation of {name} turns faster than {MAX_TURN_RAD_S:g} rad/s in "
            f"{over.size} rows (first row {over[0] + 3}: {angle[over[0]]:.2f} rad in one step); "
            "check the quaternion columns (scalar first: qw, qx, qy, qz)"
        )


def _closed(demo: Demonstration, events: GripperEvents) -> np.ndarray:
    """(N,) bool: the gripper's level at each sample (True closed)."""
    k = np.searchsorted(events.indices, np.arange(demo.n_samples), side="right") - 1
    values = np.array([v == "close" for v in events.values] + [False])
    return np.where(k >= 0, values[k], bool(demo.gripper[0] > events.threshold_))


def check_sense(demo: Demonstration) -> tuple[str, ...]:
    """Warnings about what the objects, the hand and the gripper did, in words with rows: an
    object moving while the hand is far from it, while the gripper never changes or while it
    reads open (an inverted signal), a chattering gripper, a recording that ends mid-motion."""
    out: list[str] = []
    t = demo.t
    grid = np.arange(t[0], t[-1], SENSE_GRID_S)
    if grid.size < 3:
        return ()
    events = gripper_events(demo.gripper, t=demo.t)
    closed = _closed(demo, events)
    at = np.clip(np.searchsorted(t, grid[1:]), 0, demo.n_samples - 1)
    ee = np.column_stack([np.interp(grid, t, demo.ee_positions[:, c]) for c in range(3)])
    for o in demo.objects:
        if o.travel < 2 * MIN_OBJECT_TRAVEL_M:
            continue
        p = np.column_stack([np.interp(grid, t, o.positions[:, c]) for c in range(3)])
        moving = np.linalg.norm(np.diff(p, axis=0), axis=1) / SENSE_GRID_S > MOVING_M_S
        if moving.sum() * SENSE_GRID_S < 0.25:
            continue
        rows = f"rows {at[moving][0] + 2}–{at[moving][-1] + 2}"
        hand = np.linalg.norm(ee[1:] - p[1:], axis=1)[moving]
        what = f"{o.name} moves {o.travel * 100:.0f} cm ({rows})"
        if np.mean(hand > FAR_M) > 0.5:
            out.append(
                f"{what} while the hand is {np.median(hand) * 100:.0f} cm from it: is it tracked "
                "in the robot base frame, and are the ee columns the right ones?"
            )
        elif not events.indices.size:
            out.append(
                f"{what} but the gripper signal never changes ({np.median(demo.gripper):g} "
                "throughout): was the gripper recorded?"
            )
        elif np.mean(closed[at[moving]]) < 0.2:
            out.append(
                f"{what} while the gripper reads open, and it reads closed while nothing is "
                "carried: is 1 = open? CoBT reads 0 = open … 1 = closed; invert the column "
                "(1 − gripper)"
            )
    if events.indices.size > 10 and demo.duration / events.indices.size < 0.5:
        out.append(
            f"the gripper changes level {events.indices.size} times (every "
            f"{demo.duration / events.indices.size:.2f} s on average, rows "
            f"{_rows(events.indices[:5])}): a noisy signal? smooth it or give its threshold"
        )
    last = np.flatnonzero(t >= t[-1] - END_WINDOW_S)
    first = int(min(last[0], demo.n_samples - 3))
    span = float(t[-1] - t[first])
    if span > 0:
        for name, p in [("the hand", demo.ee_positions)] + [
            (o.name, o.positions) for o in demo.objects
        ]:
            v = float(np.linalg.norm(p[-1] - p[first])) / span
            if v > MOVING_M_S:
                out.append(
                    f"the recording ends mid-motion: {name} moves at {v:.2f} m/s over its last "
                    f"{span:.2f} s (rows {first + 2}–{demo.n_samples + 1}); was it cut short?"
                )
                break
    return tuple(out)


def _object_names(header: list[str]) -> list[str]:
    names = []
    for c in header:
        if c in EE_COLUMNS:
            continue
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
        if not c.rsplit("_", 1)[0].strip():
            raise DemonstrationError(
                f"{source}: column {c!r} names no object before _{c.rsplit('_', 1)[1]}"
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
