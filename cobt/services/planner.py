"""The planner service: learn, skills, conditions, query, explain and compose on one knowledge base,
served as zenoh queries on ``<prefix>/planner/<method>`` (``cobt serve planner``).

Requests are answered by a small pool of worker threads, so a slow learn never delays a ping; a
query runs in a worker process under limits (:mod:`cobt.sandbox`), so none can freeze the service. The
knowledge base is guarded by a readers–writer lock: a skill being replaced or deleted is never read
half-way by a concurrent request of this process. With a signing key (:mod:`services.signing`)
every ``skills/get`` answer — what a robot executes — is signed.
"""

from __future__ import annotations

import base64
import dataclasses
import hashlib
import json
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import zenoh

from cobt import __version__ as cobt_version
from cobt import composition, demonstration, pipeline
from cobt import explain as explanations
from cobt.conditions import answers_kept, conditions_to_json, derive_conditions, states_from_json
from cobt.errors import CobtError, FigureError
from cobt.knowledge_base import KnowledgeBase, skill_to_record
from cobt.query import query
from cobt.sandbox import QueryLimits, QuerySandbox
from cobt.skill import skill_summary
from cobt.tree import build_tree, render_text

from . import protocol as p
from . import signing

WORKERS = 4
_FIGURE_LOCK = threading.Lock()
"""matplotlib's pyplot is not thread-safe: the workers draw one figure at a time."""


class _ReadWriteLock:
    """Many readers or one writer."""

    def __init__(self):
        self._cond = threading.Condition()
        self._readers = 0
        self._writer = False

    @contextmanager
    def read(self):
        with self._cond:
            self._cond.wait_for(lambda: not self._writer)
            self._readers += 1
        try:
            yield
        finally:
            with self._cond:
                self._readers -= 1
                self._cond.notify_all()

    @contextmanager
    def write(self):
        with self._cond:
            self._cond.wait_for(lambda: not self._writer and self._readers == 0)
            self._writer = True
        try:
            yield
        finally:
            with self._cond:
                self._writer = False
                self._cond.notify_all()


def _encoded(skill) -> dict:
    meta, arrays = skill_to_record(skill)
    return p.encode_skill(meta, arrays, skill.facts)


def _explain(planner: Planner, args: dict) -> dict:
    skill = planner.load(args["name"])
    if "why_not" in args:
        answer: explanations.WhyNotAnswer | explanations.SkillExplanation = explanations.why_not(
            skill, args["why_not"]
        )
    else:
        answer = explanations.explain(skill, args.get("action"))
    return {**answer.as_dict(), "text": answer.text()}


def _query(planner: Planner, args: dict) -> dict:
    with planner.kb_lock.read():
        answers = query(planner.kb, args["query"], sandbox=planner.sandbox)
    return {**answers.as_dict(), "text": answers.text()}


def _compose(planner: Planner, args: dict) -> dict:
    try:
        scene = composition.scene_from_dict(args["scene"], "args.scene")
    except composition.SceneError as exc:
        raise p.RequestError(p.BAD_REQUEST, str(exc)) from None
    try:
        with planner.kb_lock.read():
            composite = composition.compose_from_kb(scene, args["name"], planner.kb)
    except composition.CompositionError as exc:
        raise p.RequestError(p.COMPOSITION_FAILED, str(exc)) from None
    if args["store"]:
        with planner.kb_lock.write():
            composition.save_composite(planner.kb, composite)
    why = composition.explain(composite)
    return {
        "composite": composition.composite_to_record(composite),
        "explanation": why,
        "text": composition.explanation_text(why),
        "stored": bool(args["store"]),
        "timing_s": composite.timing_s,
    }


def _figure(planner: Planner, args: dict) -> dict:
    """``skills/figure``: the file :mod:`cobt.figures` draws (``cobt show NAME --plot/--tree``),
    base64. The segmentation figure is drawn from the trace stored with the skill; a skill stored
    before traces were kept re-reads its ``source`` file, which only the planner's machine may
    have."""
    from cobt import figures  # matplotlib only once a figure is asked for

    name, kind, fmt = args["name"], args["figure"], args["format"]
    if kind not in p.FIGURES:
        raise p.RequestError(
            p.BAD_REQUEST, f"args.figure: {kind!r} is not a figure; use {' or '.join(p.FIGURES)}"
        )
    if fmt not in p.FIGURE_TYPES:
        raise p.RequestError(
            p.BAD_REQUEST,
            f"args.format: {fmt!r} is not a format; use {' or '.join(p.FIGURE_TYPES)}",
        )
    with planner.kb_lock.read():
        if name not in planner.kb and planner.kb.has_composite(name):
            composite = composition.load_composite(planner.kb, name)
            components = ", ".join(s.name for s in composite.skills)
            if kind != "tree":
                raise p.RequestError(
                    p.NOT_AVAILABLE,
                    f"{name!r} is a composite: it has no demonstration of its own; ask for the "
                    f"segmentation figure of a component ({components})",
                )
            root, skill, trace = composite.tree(), None, None
            title = f"composite {name}: {components}"
        else:
            skill = planner.kb.load(name)
            root, title = build_tree(skill), f"skill {skill.name}: {skill.target} → {skill.goal}"
            trace = planner.kb.trace(name) if kind != "tree" else None
    with tempfile.TemporaryDirectory(prefix="cobt-figure-") as tmp, _FIGURE_LOCK:
        path = Path(tmp) / f"{name}.{fmt}"
        try:
            if kind == "tree":
                drawn: Any = figures.tree_figure(root, path, title=title)
            else:
                assert skill is not None  # a composite's segmentation was refused above
                drawn = figures.skill_figure(skill, path, trace)
        except FigureError as exc:
            raise p.RequestError(p.NOT_AVAILABLE, str(exc)) from None
        data = path.read_bytes()
    return {
        "skill": name,
        "figure": kind,
        "format": fmt,
        "media_type": p.FIGURE_TYPES[fmt],
        "encoding": "base64",
        "data": base64.b64encode(data).decode("ascii"),
        "drawn": {k: v for k, v in dataclasses.asdict(drawn).items() if k != "path"},
    }


class Planner:
    """Serves the planner RPCs of ``kb`` on ``session`` under ``prefix``; ``signing_key`` signs
    every ``skills/get`` answer."""

    def __init__(
        self,
        session: zenoh.Session,
        kb: KnowledgeBase,
        prefix: str = "cobt",
        workers: int = WORKERS,
        query_limits: QueryLimits | None = None,
        signing_key: signing.SigningKey | None = None,
    ):
        self.session = session
        self.signing_key = signing_key
        self.kb = kb
        self.prefix = p.check_prefix(prefix)
        self.base = p.planner_key(prefix)
        self._ping_key, self._query_key = f"{self.base}/ping", f"{self.base}/query"
        self.kb_lock = _ReadWriteLock()
        self.started = time.time()
        self._pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="planner")
        # Queries have threads of their own, each with a worker process of the sandbox: queries
        # at their time limit hold up other queries only, never a learn or an explain.
        self._query_pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="query")
        self.sandbox = QuerySandbox(workers, query_limits or QueryLimits())
        self._handlers = {
            "ping": self._ping,
            "learn": self._learn,
            "skills/list": self._list,
            "skills/show": self._show,
            "skills/get": self._get,
            "skills/delete": self._delete,
            "skills/figure": lambda a: _figure(self, a),
            "conditions": self._conditions,
            "query": lambda a: _query(self, a),
            "explain": lambda a: _explain(self, a),
            "compose": lambda a: _compose(self, a),
        }
        assert set(self._handlers) == set(p.PLANNER_METHODS)
        self._queryable: zenoh.Queryable[None] | None = None
        self._token: zenoh.LivelinessToken | None = None

    # -- lifecycle -------------------------------------------------------------------------------
    def start(self) -> None:
        self.sandbox.start()
        self._queryable = self.session.declare_queryable(
            f"{self.base}/**", zenoh.handlers.Callback(self._on_query, indirect=False)
        )
        self._token = self.session.liveliness().declare_token(p.planner_key(self.prefix, p.ALIVE))

    def close(self) -> None:
        for entity in (self._token, self._queryable):
            if entity is not None:
                entity.undeclare()
        self._pool.shutdown(wait=True, cancel_futures=True)
        self._query_pool.shutdown(wait=True, cancel_futures=True)
        self.sandbox.close()

    def _on_query(self, query: zenoh.Query) -> None:
        key = str(query.key_expr)
        if key == self._ping_key:  # no-op: answered at once, not queued behind learns
            p.answer(query, self.base, p.PLANNER_METHODS, self._serve, key)
        else:
            pool = self._query_pool if key == self._query_key else self._pool
            pool.submit(p.answer, query, self.base, p.PLANNER_METHODS, self._serve, key)

    def _serve(self, request: p.Request) -> Any:
        return self._handlers[request.method](request.args)

    # -- knowledge base --------------------------------------------------------------------------
    def load(self, name: str):
        with self.kb_lock.read():
            return self.kb.load(name)

    # -- methods ---------------------------------------------------------------------------------
    def _ping(self, args: dict) -> dict:
        return {
            "service": p.PLANNER,
            "prefix": self.prefix,
            "protocol": p.VERSION,
            "cobt": cobt_version,
            "uptime_s": round(time.time() - self.started, 3),
            "signing_key": self.signing_key.fingerprint if self.signing_key else None,
        }

    def _learn(self, args: dict) -> dict:
        name = args["name"]
        timer = pipeline.Timer()  # the stage timer of `cobt learn`, with read and store added
        t0 = time.perf_counter()
        with timer.stage("read"):
            if "csv" in args:
                text = args["csv"]
                n = text.count("\n")
                if n > p.MAX_SAMPLES + 1:
                    raise p.RequestError(
                        p.TOO_LARGE, f"args.csv: {n} lines; at most {p.MAX_SAMPLES} samples"
                    )
                source = args.get("source", "rpc:learn (csv)")
                demo = demonstration.parse_csv(text, source=source)
                digest = hashlib.sha256(text.encode("utf-8")).hexdigest()
            else:
                arrays = p.check_arrays(args["arrays"])
                source = args.get("source", "rpc:learn (arrays)")
                demo = demonstration.from_arrays(
                    arrays.t, arrays.ee, arrays.gripper, arrays.objects, source=source
                )
                digest = hashlib.sha256(
                    json.dumps(args["arrays"], separators=(",", ":")).encode()
                ).hexdigest()
        kw = {k: args[k] for k in ("target", "goal", "threshold") if k in args}
        with answers_kept():  # storing derives the reasons of the facts just solved
            skill = pipeline.learn(demo, name, timer=timer, **kw)
            skill = dataclasses.replace(skill, source_sha256=digest)
            if args["store"]:
                with self.kb_lock.write():
                    if not args["replace"] and name in self.kb:
                        raise p.RequestError(
                            p.EXISTS,
                            f"a skill {name!r} is already stored; pass replace=true to replace it",
                        )
                    with timer.stage("store"):
                        self.kb.save(dataclasses.replace(skill, timing_s=dict(timer.timing)))
        timing = dict(timer.timing)
        timing["total"] = round(time.perf_counter() - t0, 5)
        summary = skill_summary(dataclasses.replace(skill, timing_s=timing))
        summary["stored"] = bool(args["store"])
        return summary

    def _list(self, args: dict) -> dict:
        skills, unreadable = [], []
        with self.kb_lock.read():
            for name in self.kb.names():
                try:
                    s = self.kb.load(name)
                except CobtError as exc:
                    unreadable.append({"skill": name, "error": str(exc)})
                    continue
                skills.append(
                    {
                        "skill": s.name,
                        "target": s.target,
                        "goal": s.goal,
                        "actions": len(s.actions),
                        "conflicts": len(s.conflicts),
                        "source": s.source,
                        "created": s.created,
                    }
                )
            composites = self.kb.composite_names()
        return {"skills": skills, "composites": composites, "unreadable": unreadable}

    def _show(self, args: dict) -> dict:
        skill = self.load(args["name"])
        summary = skill_summary(skill)
        summary.update(
            source=skill.source,
            created=skill.created,
            objects=list(skill.objects),
            tree=render_text(build_tree(skill)),
        )
        return summary

    def _get(self, args: dict) -> dict:
        name = args["name"]
        with self.kb_lock.read():
            if name not in self.kb and self.kb.has_composite(name):
                composite = composition.load_composite(self.kb, name)
                skills = list(composite.skills)
                answer = {
                    "skill": name,
                    "kind": p.COMPOSITE,
                    "components": [_encoded(s) for s in skills],
                }
            else:
                skills = [self.kb.load(name)]
                answer = {"skill": name, "kind": p.SKILL, **_encoded(skills[0])}
            versions = [{"skill": s.name, "version": self.kb.version(s.name)} for s in skills]
        if self.signing_key is None:
            return answer
        return signing.sign(answer, self.signing_key, self.prefix, versions, args.get("nonce"))

    def _delete(self, args: dict) -> dict:
        name = args["name"]
        with self.kb_lock.write():
            if name not in self.kb and self.kb.has_composite(name):
                self.kb.delete_composite(name)
                return {"deleted": name, "kind": p.COMPOSITE}
            self.kb.delete(name)
        return {"deleted": name, "kind": p.SKILL}

    def _conditions(self, args: dict) -> dict:
        states = states_from_json(args["states"], "args.states")
        times = p.check_times(args["times"]) if "times" in args else None
        if times is not None and len(times) != len(states):
            raise p.RequestError(
                p.BAD_REQUEST,
                f"args.times: {len(times)} times for {len(states)} states; give one per state",
            )
        return conditions_to_json(derive_conditions(states, times))


def run(
    session: zenoh.Session,
    kb: KnowledgeBase,
    prefix: str,
    stop: threading.Event,
    workers: int = WORKERS,
    signing_key: signing.SigningKey | None = None,
) -> None:
    """Serve until ``stop`` is set; refuses to start when a planner already serves ``prefix``.
    ``signing_key``: sign every ``skills/get`` answer."""
    token = p.planner_key(prefix, p.ALIVE)
    if any(r.ok is not None for r in session.liveliness().get(token, timeout=0.5)):
        raise p.RequestError(
            p.EXISTS,
            f"a planner already serves prefix {prefix!r} "
            f"(liveliness token {token}); use another --prefix",
        )
    planner = Planner(session, kb, prefix, workers, signing_key=signing_key)
    planner.start()
    try:
        stop.wait()
    finally:
        planner.close()
