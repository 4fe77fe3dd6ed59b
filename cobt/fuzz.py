"""The fuzz campaign (``cobt bench fuzz``): malformed demonstrations, RPC payloads and queries
thrown at the learner and the planner, every outcome sorted.

Three kinds of case, each drawn from a seed so any case can be replayed alone:

- ``csv``: a demonstration CSV, either one of the :data:`SENSE_CASES` (the silent-nonsense and
  traceback classes of issue 11: timestamps in milliseconds, a tracker glitch, an inverted
  gripper, …) or a random malformation of a good recording (cut, scrambled, wrong cells, BOMs);
  learned with ``cobt learn`` in-process, or over the planner's ``learn`` handler;
- ``rpc``: a learn, compose, explain, show, get, delete or conditions payload, valid or broken at
  one place, passed to the planner's request handler in-process (no network);
- ``query``: an ASP query, hostile or malformed, answered by the planner in its sandbox.

An outcome is ``error`` (one clean line: a CoBT error or an error reply with a code),
``warning`` (accepted, with warnings), ``accepted`` (accepted without a word), ``traceback`` (any
other exception, or an ``internal`` error reply) or ``hang`` (no answer within the time limit).
A sense case that should be refused or warned about but is accepted without a word is
``silent``. Every case runs against a knowledge base holding one skill learned before the
campaign; if that skill's files change or it no longer loads, the case lost data.

Long because it holds the generators of three kinds of input, their corpus and the harness that
runs them in a killable worker.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import multiprocessing as mp
import random
import shutil
import tempfile
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .demonstration import EE_COLUMNS, Demonstration, from_arrays
from .errors import CobtError

KEEP = "keep"
"""The skill stored before the campaign; no case may change or lose it."""
OUTCOMES = ("error", "warning", "accepted", "traceback", "hang")
CASE_TIMEOUT_S = 60.0
HARNESS_HZ = 50.0
"""The campaign's recordings are sampled at 50 Hz: the same checks, a quarter of the work."""


# --- a good demonstration -----------------------------------------------------------------------


def base_demonstration(seed: int = 0, hz: float = 100.0) -> Demonstration:
    """A pick-and-place as a hand-guiding person records it (design §2): idle, reach, grasp,
    transport, release, retreat, with timestamp jitter, hand tremor and tracker noise."""
    rng = np.random.default_rng(seed)
    cube0, tray = np.array([0.45, -0.2, 0.02]), np.array([0.5, 0.2, 0.005])
    home, place = np.array([0.35, 0.0, 0.30]), tray + np.array([0.0, 0.0, 0.025])
    ee_parts, grip_parts = [], []

    def hold(p, seconds, g0, g1=None):
        n = int(seconds * hz)
        ee_parts.append(np.repeat(p[None], n, axis=0))
        ramp = np.clip((np.arange(n) - n * 0.3) / (0.5 * hz), 0, 1)
        grip_parts.append(g0 + ((g1 if g1 is not None else g0) - g0) * ramp)

    def move(a, b, seconds, g, lift=0.0):
        s = np.linspace(0.0, 1.0, int(seconds * hz))
        s = (10 * s**3 - 15 * s**4 + 6 * s**5)[:, None]
        p = a + (b - a) * s
        p[:, 2] += lift * np.sin(np.pi * s[:, 0])
        ee_parts.append(p)
        grip_parts.append(np.full(len(s), g))

    hold(home, 1.0 + rng.uniform(0, 0.5), 0.0)
    move(home, cube0, 2.5 + rng.uniform(0, 1), 0.0)
    hold(cube0, 1.6, 0.0, 1.0)
    move(cube0, place, 3.0 + rng.uniform(0, 1), 1.0, lift=0.15)
    hold(place, 1.6, 1.0, 0.0)
    move(place, place + np.array([0, 0, 0.15]), 1.5, 0.0)
    hold(place + np.array([0, 0, 0.15]), 1.0, 0.0)
    ee, grip = np.vstack(ee_parts), np.concatenate(grip_parts)
    n = len(ee)
    held = grip > 0.9
    start, stop = int(np.argmax(held)), n - int(np.argmax(held[::-1]))
    cube = np.repeat(cube0[None], n, axis=0)
    cube[start:stop], cube[stop:] = ee[start:stop], ee[stop - 1]
    t = np.maximum.accumulate(np.arange(n) / hz + rng.uniform(0, 0.4 / hz, n))
    ee = ee + rng.normal(0, 2e-4, ee.shape)
    cube = cube + rng.normal(0, 5e-4, cube.shape)
    down = np.repeat([[0.0, 1.0, 0.0, 0.0]], n, axis=0)
    upright = np.repeat([[1.0, 0.0, 0.0, 0.0]], n, axis=0)
    tray_p = np.repeat(tray[None], n, axis=0) + rng.normal(0, 5e-4, (n, 3))
    return from_arrays(
        t,
        np.hstack([ee, down]),
        grip,
        {"cube": np.hstack([cube, upright]), "tray": np.hstack([tray_p, upright])},
        source=f"fuzz:{seed}",
    )


# --- the corpus: issue 11's classes of bad input ------------------------------------------------


def _table(demo: Demonstration) -> tuple[list[str], np.ndarray]:
    text = demo.to_csv_text().splitlines()
    return text[0].split(","), np.loadtxt(text[1:], delimiter=",", ndmin=2)


def _text(header: list[str], table: np.ndarray, fmt: str = "%.6f") -> str:
    buf = io.StringIO()
    buf.write(",".join(header) + "\n")
    np.savetxt(buf, table, delimiter=",", fmt=fmt)
    return buf.getvalue()


def _edit(fn: Callable[[list[str], np.ndarray, dict[str, int]], Any], fmt: str = "%.6f"):
    def case(demo: Demonstration) -> str:
        header, table = _table(demo)
        col = {c: i for i, c in enumerate(header)}
        out = fn(header, table, col)
        if isinstance(out, str):
            return out
        header, table = out if out is not None else (header, table)
        return _text(header, table, fmt)

    return case


def _carried(table: np.ndarray, col: dict[str, int]) -> np.ndarray:
    """(N,) bool: the samples at which the cube moves with the hand (its transport)."""
    cube = table[:, [col["cube_x"], col["cube_y"], col["cube_z"]]]
    return np.linalg.norm(cube - cube[0], axis=1) > 0.02


def _mid_transport(table, col) -> int:
    rows = np.flatnonzero(_carried(table, col))
    return int(rows[len(rows) // 3])


def _scale_t(factor: float):
    def fn(h, tb, col):
        tb[:, col["t"]] *= factor
        return h, tb

    return _edit(fn, fmt="%.9g")


def _set(column: str, row: str, value: float):
    def fn(h, tb, col):
        r = {"first": 0, "mid": len(tb) // 2, "last": len(tb) - 1}[row]
        tb[r, col[column]] = value
        return h, tb

    return _edit(fn, fmt="%.17g")


def _glitch(h, tb, col):
    tb[_mid_transport(tb, col), col["cube_x"]] += 1e6  # 1000 km away, one sample
    return h, tb


def _teleport(h, tb, col):
    tb[len(tb) // 2 :, col["tray_x"]] += 1.0
    return h, tb


def _lost_track(h, tb, col):
    rng = np.random.default_rng(0)
    rows = rng.random(len(tb)) < 0.1
    tb[rows, col["cube_y"]] += rng.uniform(1, 5, rows.sum())
    return h, tb


def _invert(h, tb, col):
    tb[:, col["gripper"]] = 1.0 - tb[:, col["gripper"]]
    return h, tb


def _toggle(h, tb, col):
    tb[:, col["gripper"]] = np.arange(len(tb)) % 2
    return h, tb


def _constant_gripper(h, tb, col):
    tb[:, col["gripper"]] = 0.0
    return h, tb


def _hand_above(h, tb, col):
    tb[:, col["ee_z"]] += 0.5
    return h, tb


def _swap_xy(h, tb, col):
    tb[:, [col["ee_x"], col["ee_y"]]] = tb[:, [col["ee_y"], col["ee_x"]]]
    return h, tb


def _random_orientation(h, tb, col):
    q = np.random.default_rng(1).normal(size=(len(tb), 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    tb[:, [col["cube_qw"], col["cube_qx"], col["cube_qy"], col["cube_qz"]]] = q
    return h, tb


def _cut_mid_transport(h, tb, col):
    return h, tb[: _mid_transport(tb, col) + 1]


def _holes(h, tb, col):
    for frac in (0.3, 0.6):
        tb[int(len(tb) * frac) :, col["t"]] += 1.25
    return h, tb


def _hour_pause(h, tb, col):
    tb[len(tb) // 2 :, col["t"]] += 3600.0
    return h, tb


def _empty_name(h, tb, col):
    return [c.replace("tray_", "_") for c in h], tb


def _objects_first(h, tb, col):
    order = list(range(len(EE_COLUMNS), len(h))) + list(range(len(EE_COLUMNS)))
    return [h[i] for i in order], tb[:, order]


def _slow(h, tb, col):  # a slow demonstrator: the same path in 12 times the time (~1.3 cm/s)
    tb[:, col["t"]] *= 12.0
    return h, tb


def _idle_long(h, tb, col):  # 10 minutes, mostly idle before the motion
    n_idle = int(590 / np.median(np.diff(tb[:, col["t"]])))
    idle = np.repeat(tb[:1], n_idle, axis=0)
    idle[:, col["t"]] = tb[0, col["t"]] + np.arange(n_idle) * np.median(np.diff(tb[:, 0]))
    rest = tb.copy()
    rest[:, col["t"]] += idle[-1, col["t"]] + 0.01
    return h, np.vstack([idle, rest])


def _bom(h, tb, col):
    return "\ufeff" + _text(h, tb)


def _nan(h, tb, col):
    tb[7, col["cube_z"]] = np.nan
    return h, tb


def _decreasing(h, tb, col):
    tb[20, col["t"]] = tb[10, col["t"]]
    tb[21, col["t"]] = -1.0
    return h, tb


SENSE_CASES: dict[str, tuple[Callable[[Demonstration], str], str]] = {
    "milliseconds": (_scale_t(1e3), "warning"),
    "microseconds": (_scale_t(1e6), "warning"),
    "nanoseconds": (_scale_t(1e9), "warning"),
    "glitch_1000_km": (_edit(_glitch), "warning"),
    "glitch_that_stays": (_edit(_teleport), "error"),
    "track_lost": (_edit(_lost_track), "error"),
    "gripper_inverted": (_edit(_invert), "warning"),
    "gripper_toggles_every_sample": (_edit(_toggle), "warning"),
    "gripper_constant_while_carried": (_edit(_constant_gripper), "warning"),
    "hand_50_cm_above": (_edit(_hand_above), "warning"),
    "ee_x_y_swapped": (_edit(_swap_xy), "warning"),
    "random_orientation_every_row": (_edit(_random_orientation), "error"),
    "cut_mid_transport": (_edit(_cut_mid_transport), "warning"),
    "holes_1_25_s": (_edit(_holes), "warning"),
    "one_hour_pause": (_edit(_hour_pause), "error"),
    "huge_timestamp": (_set("t", "last", 1e15), "error"),
    "1e308_position": (_set("cube_x", "mid", 1e308), "warning"),
    "1e308_time": (_set("t", "mid", 1e308), "error"),
    "1e308_gripper": (_set("gripper", "mid", 1e308), "error"),
    "1e308_quaternion": (_set("cube_qw", "mid", 1e308), "error"),
    "empty_object_name": (_edit(_empty_name), "error"),
    "nan_cell": (_edit(_nan), "error"),
    "time_decreases": (_edit(_decreasing), "error"),
    "byte_order_mark": (_edit(_bom), "accepted"),
    "objects_before_ee": (_edit(_objects_first), "accepted"),
    "slow_demonstrator": (_edit(_slow), "accepted"),
    "ten_minutes_mostly_idle": (_edit(_idle_long), "accepted"),
}
"""Name → (the case's CSV text from a good demonstration, what it must get): ``error`` or
``warning`` (a silent acceptance is wrong), or ``accepted`` (a valid file; refusing it is wrong)."""


# --- random malformations -----------------------------------------------------------------------

_TOKENS = (
    "",
    "nan",
    "inf",
    "-inf",
    "1e308",
    "-1e308",
    "1e-320",
    "abc",
    "0x10",
    "1,2",
    '"1"',
    " ",
    "1e999",
    "٣",
    "\x00",
    "\x1b[2J",
    "-0",
    "+.5",
    "1_000",
    "True",
    "NULL",
)


def mutate_csv(text: str, rng: random.Random) -> str | bytes:
    """One to three random malformations of a demonstration CSV text (bytes when the
    malformation is an encoding one)."""
    lines = text.splitlines()
    for _ in range(rng.randint(1, 3)):
        lines = lines or [""]  # a cut or a few rows may leave nothing to damage further
        kind = rng.randrange(14)
        r = rng.randrange(1, len(lines)) if len(lines) > 1 else 0
        if kind == 0:  # cut anywhere
            cut = rng.randrange(len("\n".join(lines)) + 1)
            lines = "\n".join(lines)[:cut].splitlines() or [""]
        elif kind == 1:  # a cell replaced
            cells = lines[r].split(",")
            cells[rng.randrange(len(cells))] = rng.choice(_TOKENS)
            lines[r] = ",".join(cells)
        elif kind == 2:  # a cell scaled
            cells = lines[r].split(",")
            c = rng.randrange(len(cells))
            with contextlib.suppress(ValueError):
                cells[c] = repr(float(cells[c]) * rng.choice((-1, 1e3, 1e6, 1e-6, 1e300)))
            lines[r] = ",".join(cells)
        elif kind == 3:  # rows swapped, dropped or doubled
            a = rng.randrange(1, len(lines)) if len(lines) > 1 else 0
            op = rng.randrange(3)
            if op == 0:
                lines[a], lines[r] = lines[r], lines[a]
            elif op == 1:
                del lines[a : a + rng.randint(1, 50)]
            else:
                lines.insert(a, lines[a])
        elif kind == 4:  # header damaged
            cols = lines[0].split(",")
            op = rng.randrange(4)
            i = rng.randrange(len(cols))
            if op == 0:
                cols[i] = cols[rng.randrange(len(cols))]
            elif op == 1:
                del cols[i]
            elif op == 2:
                cols[i] = rng.choice(("", "x", "ee", "cube_w", "_x", "t ", "T", "cube__x"))
            else:
                rng.shuffle(cols)
            lines[0] = ",".join(cols)
        elif kind == 5:  # a column dropped everywhere
            c = rng.randrange(len(lines[0].split(",")))
            lines = [",".join(x for j, x in enumerate(ln.split(",")) if j != c) for ln in lines]
        elif kind == 6:  # blank, comment or garbage lines
            lines.insert(r, rng.choice(("", " ", "#", ",,,", "garbage", "\t")))
        elif kind == 7:  # a few rows only
            lines = lines[: rng.randint(0, 60)]
        elif kind == 8:  # a column multiplied (units, a frame)
            c = rng.randrange(len(lines[0].split(",")))
            f = rng.choice((1e3, -1.0, 0.0, 1e-3, 100.0))
            out = [lines[0]]
            for ln in lines[1:]:
                cells = ln.split(",")
                with contextlib.suppress(ValueError, IndexError):
                    cells[c] = f"{float(cells[c]) * f:.9g}"
                out.append(",".join(cells))
            lines = out
        elif kind == 9:  # another separator, spaces, CRLF
            sep = rng.choice((";", "\t", ", ", " ,"))
            lines = [ln.replace(",", sep) for ln in lines]
        elif kind == 10:  # a huge line
            lines.insert(r, ",".join(["1"] * rng.choice((10, 1000, 100_000))))
        elif kind == 11:  # the same timestamp everywhere after a row
            cells0 = lines[r].split(",")
            for j in range(r, len(lines)):
                cells = lines[j].split(",")
                cells[0] = cells0[0]
                lines[j] = ",".join(cells)
        elif kind == 12:  # bytes: a BOM, invalid UTF-8, NUL bytes
            data = "\n".join(lines).encode()
            choice = rng.randrange(3)
            if choice == 0:
                return b"\xef\xbb\xbf" + data
            pos = rng.randrange(len(data) + 1)
            return data[:pos] + (b"\xff\xfe" if choice == 1 else b"\x00" * 8) + data[pos:]
        else:  # an object's track replaced by noise
            cols = lines[0].split(",")
            c = rng.randrange(len(EE_COLUMNS), len(cols)) if len(cols) > len(EE_COLUMNS) else 0
            out = [lines[0]]
            for ln in lines[1:]:
                cells = ln.split(",")
                if c < len(cells):
                    cells[c] = f"{rng.uniform(-2, 2):.6f}"
                out.append(",".join(cells))
            lines = out
    return "\n".join(lines) + ("\n" if rng.random() < 0.8 else "")


# --- RPC payloads and queries -------------------------------------------------------------------

LEARN_NAME = "fz_file"
"""The name the file cases learn under: one the RPC cases never use, so that a composite an RPC
case stored under their names cannot refuse a valid file."""
_NAMES = ("fz", "fz2", "composites", "keep\n", "../x", "", "a" * 65, "Ünï", "x y", "1a", "fz-3")
_QUERIES = (
    "skill(S)",
    "action(S, A, L)",
    "p(X,Y) :- X=1..300, Y=1..300.",
    "n(0). n(X+1) :- n(X), X < 100000.",
    '#include "/etc/passwd".',
    '#include "/dev/stdin".',
    "#script (python) import os #end.",
    "#external a.",
    "#program base.",
    "eff(",
    ":- .",
    "a :- not a.",
    "#show x/",
    "x(" * 500,
    "\x00",
    "skill(S), not skill(S)",
    "#const n = 10. q(1..n).",
    "&diff{ x - y } <= 1.",
    "#theory t { }.",
    "q(X) :- X = #sum { Y : Y = 1..10000 }.",
)


def random_value(rng: random.Random, depth: int = 0) -> Any:
    """A JSON value of any type, size or depth (shallow mostly)."""
    k = rng.randrange(11 if depth < 3 else 8)
    if k == 8:
        return [random_value(rng, depth + 1) for _ in range(rng.randint(0, 4))]
    if k == 9:
        return {rng.choice(("a", "t", "x", "")): random_value(rng, depth + 1) for _ in range(3)}
    if k == 10:
        return [[rng.random() for _ in range(7)] for _ in range(rng.randint(0, 60))]
    return (
        None,
        True,
        rng.randint(-(2**70), 2**70),
        rng.uniform(-1e6, 1e6),
        rng.choice((0, -1, 1e308, -1e-320, 2**63)),
        "",
        rng.choice(_NAMES + ("\x1b[2J", "a" * 5000)),
        rng.choice(("1", "true", "{}", "[]")),
    )[k]


def _arrays(demo: Demonstration) -> dict[str, Any]:
    return {
        "t": demo.t.tolist(),
        "ee": np.hstack([demo.ee_positions, demo.ee_quaternions]).tolist(),
        "gripper": demo.gripper.tolist(),
        "objects": {o.name: np.hstack([o.positions, o.quaternions]).tolist() for o in demo.objects},
    }


def _scene(rng: random.Random) -> dict[str, Any]:
    objects = {
        name: {"position": [0.5, 0.2 * i, 0.03], "quaternion": [1.0, 0.0, 0.0, 0.0]}
        for i, name in enumerate(("cube", "tray"))
    }
    return {"format": "cobt-scene", "version": 1, "objects": objects}


def _broken(value: Any, rng: random.Random) -> Any:
    """``value`` (a JSON document) broken at one randomly chosen place."""
    if isinstance(value, dict) and value and rng.random() < 0.8:
        key = rng.choice(sorted(value))
        out = dict(value)
        op = rng.randrange(4)
        if op == 0:
            del out[key]
        elif op == 1:
            out[key] = random_value(rng)
        elif op == 2:
            out[rng.choice(("extra", "", "__proto__", key + "\n"))] = random_value(rng)
        else:
            out[key] = _broken(value[key], rng)
        return out
    if isinstance(value, list) and value and rng.random() < 0.8:
        out_l = list(value)
        i = rng.randrange(len(out_l))
        op = rng.randrange(3)
        if op == 0:
            del out_l[i]
        elif op == 1:
            out_l[i] = _broken(out_l[i], rng)
        else:
            out_l.append(random_value(rng))
        return out_l
    return random_value(rng)


def rpc_payload(rng: random.Random, demo: Demonstration, csv_text: str) -> tuple[str, bytes]:
    """A planner method and a request payload for it: valid, broken at one place, or garbage."""
    method = rng.choice(
        (
            "learn",
            "learn",
            "learn",
            "compose",
            "explain",
            "skills/show",
            "skills/get",
            "skills/delete",
            "conditions",
            "query",
        )
    )
    name = rng.choice(("fz", "fz2", KEEP) if method != "learn" else ("fz", "fz2"))
    if method == "skills/delete" and name == KEEP:
        name = "fz"
    args: dict[str, Any] = {"name": name}
    if method == "learn":
        args["csv" if rng.random() < 0.5 else "arrays"] = (
            csv_text if rng.random() < 0.5 else _arrays(demo)
        )
        if "arrays" in args and rng.random() < 0.3:
            args["arrays"] = _arrays(demo)
        for k, v in (("store", rng.random() < 0.7), ("target", "cube"), ("threshold", 0.05)):
            if rng.random() < 0.3:
                args[k] = v
    elif method == "compose":
        args.update(scene=_scene(rng), store=rng.random() < 0.5)
    elif method == "explain":
        args.update(action=rng.randint(0, 8)) if rng.random() < 0.5 else args.update(
            why_not=rng.choice(("eff(1,g,close)", "pre(2,e,near)", "x", "eff(", '#include "x".'))
        )
    elif method == "conditions":
        near = {"g": None, "o": None, "e": "near"}
        far = {"g": None, "o": None, "e": "not_near"}
        args = {"states": [far, near, {**near, "g": "close"}]}
    elif method == "query":
        args = {"query": rng.choice(_QUERIES)}
    envelope: Any = {"version": 1, "id": f"fz-{rng.randrange(1000)}", "args": args}
    choice = rng.random()
    if choice < 0.55:
        envelope = _broken(envelope, rng)
    if method == "learn" and isinstance(envelope, dict):  # never a legitimate replace of KEEP
        a = envelope.get("args")
        if isinstance(a, dict) and a.get("name") == KEEP:
            a["replace"] = False
    data = json.dumps(envelope).encode()
    if choice > 0.95:
        data = rng.choice(
            (
                b"",
                b"{",
                b"\xff\xfe",
                b"[1,2]",
                b"null",
                b'{"args": NaN}',
                b"[" * 10000,
                data[: rng.randrange(len(data) + 1)],
            )
        )
    return method, data


class FakeQuery:
    """What :func:`cobt.services.protocol.answer` reads of a zenoh query: the key, selector
    parameters and payload; it records the one reply."""

    def __init__(self, key: str, payload: bytes):
        self.key_expr = key
        self.parameters: list[tuple[str, str]] = []
        self.payload = _Payload(payload) if payload else None
        self.reply_ok: bytes | None = None
        self.reply_error: bytes | None = None

    def reply(self, key: str, data: bytes, encoding: str = "") -> None:
        self.reply_ok = data

    def reply_err(self, data: bytes, encoding: str = "") -> None:
        self.reply_error = data

    def drop(self) -> None:
        pass


class _Payload:
    def __init__(self, data: bytes):
        self.data = data

    def __len__(self) -> int:
        return len(self.data)

    def to_bytes(self) -> bytes:
        return self.data


# --- running one case ---------------------------------------------------------------------------


@dataclass
class Harness:
    """A knowledge base holding :data:`KEEP`, a planner on it (no session: its handlers are
    called in-process) and the good demonstration the cases are made from."""

    root: Path
    demo: Demonstration
    csv_text: str
    planner: Any
    keep_digest: str = ""

    @classmethod
    def create(cls, root: Path, seed: int = 0) -> Harness:
        from .knowledge_base import KnowledgeBase
        from .pipeline import learn_file
        from .services.planner import Planner

        demo = base_demonstration(seed, hz=HARNESS_HZ)
        text = demo.to_csv_text()
        (root / "good.csv").write_text(text)
        kb = KnowledgeBase(root / "kb")
        learn_file(root / "good.csv", KEEP, kb)
        planner = Planner(None, kb, workers=1)  # type: ignore[arg-type]
        planner.sandbox.start(1)
        h = cls(root, demo, text, planner)
        h.keep_digest = h.digest()
        return h

    def close(self) -> None:
        self.planner.sandbox.close()

    def digest(self) -> str:
        """A digest of every file of :data:`KEEP`'s current version (unreadable: "")."""
        kb = self.planner.kb
        try:
            folder = kb.path(KEEP)
            kb.load(KEEP)
            files = sorted(p for p in folder.rglob("*") if p.is_file())
            return hashlib.sha256(b"".join(p.read_bytes() for p in files)).hexdigest()
        except (CobtError, OSError):
            return ""

    def data_lost(self) -> bool:
        return self.digest() != self.keep_digest

    # -- the three kinds of case ------------------------------------------------------------------
    def learn_cli(self, data: str | bytes) -> tuple[str, str]:
        """``cobt learn`` in-process on ``data`` written to a file: (outcome, detail)."""
        from .cli import main

        path = self.root / "case.csv"
        path.write_bytes(data if isinstance(data, bytes) else data.encode("utf-8", "replace"))
        err, out = io.StringIO(), io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
            rc = main(["learn", str(path), "--name", LEARN_NAME, "--kb", str(self.root / "kb")])
        lines = [ln for ln in err.getvalue().splitlines() if ln.strip()]
        errors = [ln for ln in lines if not ln.startswith("cobt: warning: ")]
        if rc != 0:
            clean = bool(errors) and errors[0].startswith("cobt: error: ")
            return ("error" if clean else "traceback"), "\n".join(errors)[:500]
        warned = [ln for ln in lines if ln.startswith("cobt: warning: ")]
        return ("warning" if warned else "accepted"), "\n".join(warned)[:500]

    def rpc(self, method: str, payload: bytes) -> tuple[str, str]:
        """One request to the planner's handler, as a zenoh query would bring it."""
        from .services import protocol as p

        q = FakeQuery(f"{self.planner.base}/{method}", payload)
        p.answer(q, self.planner.base, p.PLANNER_METHODS, self.planner._serve)
        if q.reply_error is not None:
            error = json.loads(q.reply_error)["error"]
            outcome = "traceback" if error["code"] == p.INTERNAL else "error"
            return outcome, f"[{error['code']}] {error['message'][:400]}"
        if q.reply_ok is None:
            return "traceback", "no reply"
        result = json.loads(q.reply_ok)["result"]
        warnings = result.get("warnings") if isinstance(result, dict) else None
        return ("warning" if warnings else "accepted"), "\n".join(warnings or ())[:500]

    def learn_rpc(self, data: str | bytes) -> tuple[str, str]:
        text = data.decode("utf-8", "replace") if isinstance(data, bytes) else data
        payload = json.dumps({"args": {"name": LEARN_NAME, "csv": text}}).encode()
        return self.rpc("learn", payload)


def case(index: int, seed: int, h: Harness) -> tuple[str, str, str, str]:
    """Run case ``index`` of the campaign of ``seed``: (kind, label, outcome, detail)."""
    rng = random.Random(f"{seed}:{index}")
    names = list(SENSE_CASES)
    roll = rng.random()
    if roll < 0.15:
        label = names[index % len(names)]
        make, expected = SENSE_CASES[label]
        data: str | bytes = make(h.demo)
        outcome, detail = (h.learn_cli if rng.random() < 0.5 else h.learn_rpc)(data)
        if expected != "accepted" and outcome == "accepted":
            outcome = "silent"
        elif expected == "accepted" and outcome == "error":
            outcome = "refused_valid"
        return "csv", f"sense:{label}", outcome, detail
    if roll < 0.55:
        data = mutate_csv(h.csv_text, rng)
        outcome, detail = (h.learn_cli if rng.random() < 0.7 else h.learn_rpc)(data)
        return "csv", "mutated", outcome, detail
    if roll < 0.9:
        method, payload = rpc_payload(rng, h.demo, h.csv_text)
        return "rpc", method, *h.rpc(method, payload)
    text = rng.choice(_QUERIES)
    if rng.random() < 0.5:
        cut = rng.randrange(len(text) + 1)
        text = text[:cut] + rng.choice(("", "(", ".", '"', "#", "X", "\x00", "%")) + text[cut:]
    payload = json.dumps({"args": {"query": text}}).encode()
    return "query", "query", *h.rpc("query", payload)


def _safe_case(index: int, seed: int, h: Harness) -> tuple[str, str, str, str]:
    try:
        return case(index, seed, h)
    except Exception as exc:  # the campaign counts what escapes; it must not stop on it
        return "?", "escaped", "traceback", f"{type(exc).__name__}: {str(exc)[:300]}"


# --- the campaign -------------------------------------------------------------------------------


@dataclass
class Figures:
    """The campaign's counts: ``outcomes`` over every case, ``by_kind`` per kind of case,
    ``silent`` sense cases accepted without a word, ``data_lost`` cases after which the stored
    skill had changed or was unreadable, ``failures`` (kind, label, outcome, detail) of every
    traceback, hang, silent or data-losing case."""

    tried: int = 0
    outcomes: Counter = field(default_factory=Counter)
    by_kind: dict[str, Counter] = field(default_factory=dict)
    data_lost: int = 0
    multiline: Counter = field(default_factory=Counter)
    failures: list[tuple[int, str, str, str, str]] = field(default_factory=list)
    seconds: float = 0.0

    def add(self, index: int, kind: str, label: str, outcome: str, detail: str, lost: bool):
        self.tried += 1
        self.outcomes[outcome] += 1
        self.by_kind.setdefault(kind, Counter())[outcome] += 1
        self.data_lost += lost
        if outcome == "error" and "\n" in detail:
            self.multiline[label] += 1
        if outcome in ("traceback", "hang", "silent", "refused_valid") or lost:
            self.failures.append((index, kind, label, outcome, detail))

    def as_dict(self) -> dict[str, Any]:
        return {
            "tried": self.tried,
            "clean_errors": self.outcomes["error"],
            "tracebacks": self.outcomes["traceback"],
            "hangs": self.outcomes["hang"],
            "accepted_with_warning": self.outcomes["warning"],
            "accepted": self.outcomes["accepted"],
            "silent": self.outcomes["silent"],
            "refused_valid": self.outcomes["refused_valid"],
            "data_lost": self.data_lost,
            "multiline_errors": dict(self.multiline),
            "by_kind": {k: dict(v) for k, v in sorted(self.by_kind.items())},
            "seconds": round(self.seconds, 1),
        }

    def lines(self) -> list[str]:
        d = self.as_dict()
        out = [
            f"tried                  {d['tried']}",
            f"clean errors           {d['clean_errors']}",
            f"tracebacks             {d['tracebacks']}",
            f"hangs                  {d['hangs']}",
            f"accepted with warning  {d['accepted_with_warning']}",
            f"accepted               {d['accepted']}",
            f"silent nonsense        {d['silent']}",
            f"valid files refused    {d['refused_valid']}",
            f"data lost              {d['data_lost']}",
            f"errors of more than one line: {sum(self.multiline.values())} "
            + (
                f"({', '.join(f'{k} {n}' for k, n in self.multiline.items())})"
                if self.multiline
                else ""
            ),
            f"time                   {d['seconds']} s",
        ]
        out += [
            f"  {k}: " + ", ".join(f"{o} {n}" for o, n in v.items())
            for k, v in d["by_kind"].items()
        ]
        worst = sorted(self.failures, key=lambda f: f[3] == "refused_valid")  # the worst first
        out += [f"  case {i} ({k} {lbl}): {o}: {det[:300]!r}" for i, k, lbl, o, det in worst[:20]]
        return out


def _worker(conn, seed: int, root: str) -> None:
    h = Harness.create(Path(root), seed)
    conn.send("ready")
    while True:
        index = conn.recv()
        if index is None:
            break
        kind, label, outcome, detail = _safe_case(index, seed, h)
        conn.send((kind, label, outcome, detail, h.data_lost()))
        if h.data_lost():  # count each loss once: the next cases start from a good store again
            h.keep_digest = h.digest()
    h.close()


def campaign(
    cases: int = 1000,
    seed: int = 0,
    timeout_s: float = CASE_TIMEOUT_S,
    out: Callable[[str], None] = lambda line: None,
    advance: Callable[[str, int, int], None] = lambda what, done, total: None,
) -> Figures:
    """Run ``cases`` cases of the campaign of ``seed`` in one worker process (one core), each
    within ``timeout_s``: a worker that does not answer in time is killed (a hang) and another
    takes over from the next case. ``advance(what, cases done, cases)`` after each case."""
    figures = Figures()
    t0 = time.perf_counter()
    ctx = mp.get_context("spawn")
    index = 0
    with tempfile.TemporaryDirectory(prefix="cobt-fuzz-") as tmp:
        while index < cases:
            root = Path(tmp) / f"w{index}"
            root.mkdir()
            parent, child = ctx.Pipe()
            proc = ctx.Process(target=_worker, args=(child, seed, str(root)), daemon=True)
            proc.start()
            advance("starting a worker", index, cases)
            if not parent.poll(300) or parent.recv() != "ready":
                raise CobtError("the fuzz worker did not start within 300 s")
            while index < cases:
                parent.send(index)
                if not parent.poll(timeout_s):
                    figures.add(index, "?", "?", "hang", f"no answer in {timeout_s:g} s", False)
                    proc.kill()
                    index += 1
                    break
                kind, label, outcome, detail, lost = parent.recv()
                figures.add(index, kind, label, outcome, detail, lost)
                index += 1
                advance(f"{kind} cases", index, cases)
                if index % 500 == 0:
                    out(
                        f"{index} cases, {figures.outcomes['traceback']} tracebacks, "
                        f"{figures.outcomes['hang']} hangs, {figures.data_lost} data lost "
                        f"({time.perf_counter() - t0:.0f} s)"
                    )
            else:
                parent.send(None)
                proc.join(30)
            proc.join(5)
            shutil.rmtree(root, ignore_errors=True)
    figures.seconds = time.perf_counter() - t0
    return figures
