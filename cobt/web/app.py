"""The live view's web application (Starlette): pages from the services' RPCs, figures and XML as
files, executions started and stopped on the robots, their status and tree streams pushed to
the browser as server-sent events.

The application is one more caller of the services: every page is built from planner and robot
RPCs made with a :class:`~cobt.services.client.Client` (its calls block, so they run in
Starlette's thread pool), and the live streams are that client's zenoh subscriptions, fanned out
by :class:`Hub` to the pages watching a robot.

Routes::

    GET  /                                   skills, composites and robots
    GET  /robots                             the robots that are up, with their state
    GET  /skills/NAME                        a skill (or composite): table, explanations, figures
    GET  /skills/NAME/figure/KIND.FMT        segmentation|tree . svg|png (drawn by the planner)
    GET  /skills/NAME.xml                    the BehaviorTree.CPP v4 XML, as a download
    GET  /robots/ID                          the run page
    POST /robots/ID/execute                  {"skill": NAME, "seed": N} (JSON): start a run
    POST /robots/ID/stop                     stop the run
    GET  /robots/ID/events                   server-sent events: hello, status, tree, outcome, run-error
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import json
import logging
import threading
from collections.abc import AsyncIterator
from concurrent.futures import Future
from importlib import resources
from typing import Any

from starlette.applications import Starlette
from starlette.concurrency import run_in_threadpool
from starlette.requests import Request
from starlette.responses import HTMLResponse, JSONResponse, Response, StreamingResponse
from starlette.routing import Mount, Route
from starlette.staticfiles import StaticFiles

from cobt.knowledge_base import skill_from_record
from cobt.services import protocol as p
from cobt.services.client import Client
from cobt.tree import build_composite_tree, build_tree, to_btcpp_xml

from . import pages

log = logging.getLogger("cobt.web")

QUEUE_SIZE = 256
"""Messages kept per watching page; a page that falls this far behind loses the oldest."""
HEARTBEAT_S = 10.0
POLL_S = 0.5
"""How often an idle event stream checks whether the server is shutting down."""
EARLY_ERROR_S = 1.0
"""How long a start request waits for an early refusal (busy, not found, conflicted)."""
STATUS_TIMEOUT_S = 2.0

_HTTP_STATUS = {
    p.NOT_FOUND: 404,
    p.BAD_REQUEST: 400,
    p.BUSY: 409,
    p.CONFLICTED: 409,
    p.NOT_AVAILABLE: 503,
    p.UNREACHABLE: 503,
    p.GONE: 503,
    p.NOT_AUTHORIZED: 403,
    p.TIMEOUT: 504,
}


def _status_of(exc: p.ServiceError) -> int:
    return _HTTP_STATUS.get(exc.code, 502)


class Hub:
    """The robots' status and tree streams and the executions this process started, fanned out to
    the event queues of the pages watching each robot (zenoh callbacks and execution threads
    hand messages to the pages' event loops)."""

    def __init__(self, client: Client):
        self.client = client
        self._lock = threading.Lock()
        self._subscribers: dict[str, list] = {}
        self._listeners: dict[str, set[tuple[asyncio.AbstractEventLoop, asyncio.Queue]]] = {}
        self._last: dict[tuple[str, str], Any] = {}
        self.closing = threading.Event()
        """Set when the server shuts down: the pages' event streams end."""

    def _watch(self, robot: str) -> None:
        """Subscribe to ``robot``'s streams (once; kept while this process runs)."""
        with self._lock:
            if robot in self._subscribers:
                return
            self._subscribers[robot] = []
        subs = [
            self.client.subscribe(robot, stream, functools.partial(self.publish, robot, stream))
            for stream in (p.STATUS, p.TREE)
        ]
        with self._lock:
            self._subscribers[robot] = subs

    def listen(self, robot: str) -> asyncio.Queue:
        """A queue of ``(event, data)`` for the calling event loop, primed with the latest
        status and tree seen."""
        self._watch(robot)
        loop = asyncio.get_running_loop()
        q: asyncio.Queue = asyncio.Queue(QUEUE_SIZE)
        with self._lock:
            self._listeners.setdefault(robot, set()).add((loop, q))
            primed = [
                (s, self._last[(robot, s)]) for s in (p.STATUS, p.TREE) if (robot, s) in self._last
            ]
        for item in primed:
            _put(q, item)
        return q

    def unlisten(self, robot: str, q: asyncio.Queue) -> None:
        with self._lock:
            self._listeners.get(robot, set()).discard((asyncio.get_running_loop(), q))

    def publish(self, robot: str, event: str, data: Any) -> None:
        """Hand ``data`` to every page watching ``robot`` (any thread)."""
        with self._lock:
            if event in (p.STATUS, p.TREE):
                self._last[(robot, event)] = data
            listeners = list(self._listeners.get(robot, ()))
        for loop, q in listeners:
            try:
                loop.call_soon_threadsafe(_put, q, (event, data))
            except RuntimeError:  # that page's loop has closed
                pass

    def execute(self, robot: str, skill: str, seed: int) -> Future:
        """Start executing ``skill`` on ``robot`` on a thread of its own; the outcome (or the
        refusal) is published to the robot's pages and set on the returned future."""
        self._watch(robot)
        done: Future = Future()

        def run() -> None:
            try:
                result = self.client.execute(skill, robot, seed=seed)
            except p.ServiceError as exc:
                self.publish(robot, "run-error", exc.as_dict())
                done.set_exception(exc)
                return
            except Exception as exc:  # a bug: reported on the page, the view stays up
                log.exception("execute %s on %s", skill, robot)
                error = p.ServiceError(p.INTERNAL, f"{type(exc).__name__}: {exc}")
                self.publish(robot, "run-error", error.as_dict())
                done.set_exception(error)
                return
            self.publish(robot, "outcome", result)
            done.set_result(result)

        threading.Thread(target=run, name=f"execute-{robot}", daemon=True).start()
        return done

    def close(self) -> None:
        with self._lock:
            subs = [s for group in self._subscribers.values() for s in group]
            self._subscribers.clear()
        for s in subs:
            try:
                s.undeclare()
            except Exception:  # the session is closing
                pass


def _put(q: asyncio.Queue, item) -> None:
    if q.full():
        q.get_nowait()
    q.put_nowait(item)


def _robot_rows(client: Client) -> list[dict[str, Any]]:
    """Every robot that is up and its latest status (or why it could not be read)."""
    rows = []
    for rid in client.robots(wait=0.0):
        try:
            rows.append(client.robot(rid, "status", timeout=STATUS_TIMEOUT_S))
        except p.ServiceError as exc:
            rows.append({"robot": rid, "state": "unknown", "error": exc.message})
    return rows


def _name(request: Request, key: str = "name") -> str:
    value = request.path_params[key]
    p.check_id("skill name" if key == "name" else "robot id", value)
    return value


def create_app(client: Client) -> Starlette:
    """The live view on ``client``'s zenoh session."""
    hub = Hub(client)

    async def rpc(fn, *args, **kw):
        return await run_in_threadpool(fn, *args, **kw)

    def failed(title: str, exc: p.ServiceError) -> HTMLResponse:
        return HTMLResponse(pages.error_page(title, exc.code, exc.message), _status_of(exc))

    async def index(request: Request) -> Response:
        try:
            listing = await rpc(client.planner, "skills/list")
        except p.ServiceError as exc:
            return failed("Knowledge base", exc)
        return HTMLResponse(pages.index(listing, await rpc(_robot_rows, client)))

    async def robots(request: Request) -> Response:
        return HTMLResponse(pages.robots(await rpc(_robot_rows, client)))

    async def skill(request: Request) -> Response:
        name = _name(request)
        ids = await rpc(client.robots, 0.0)
        try:
            shown = await rpc(client.show, name)
        except p.RemoteError as exc:
            if exc.code != p.NOT_FOUND:
                return failed(f"skill {name}", exc)
            try:  # a composite has no skills/show; its record lists its components
                record = await rpc(client.get_record, name)
            except p.ServiceError as exc2:
                return failed(f"skill {name}", exc2)
            components = [c.get("record", {}) for c in record.get("components", [])]
            return HTMLResponse(pages.composite(name, components, ids))
        except p.ServiceError as exc:
            return failed(f"skill {name}", exc)
        try:
            explained = await rpc(client.explain, name)
        except p.ServiceError as exc:
            log.warning("explain %s: %s", name, exc.message)
            explained = None
        return HTMLResponse(pages.skill(shown, explained, ids))

    async def figure(request: Request) -> Response:
        name = _name(request)
        kind, fmt = request.path_params["kind"], request.path_params["fmt"]
        if kind not in p.FIGURES or fmt not in p.FIGURE_TYPES:
            return Response("no such figure", 404, media_type="text/plain")
        try:
            data = await rpc(client.figure, name, kind, fmt)
        except p.ServiceError as exc:
            return Response(f"[{exc.code}] {exc.message}", _status_of(exc), media_type="text/plain")
        return Response(data, media_type=p.FIGURE_TYPES[fmt], headers={"Cache-Control": "no-cache"})

    async def xml(request: Request) -> Response:
        name = _name(request)
        try:
            record = await rpc(client.get_record, name)
        except p.ServiceError as exc:
            return Response(f"[{exc.code}] {exc.message}", _status_of(exc), media_type="text/plain")
        if record.get("kind") == p.COMPOSITE:
            skills = [p.decode_skill(c, skill_from_record) for c in record["components"]]
            root = build_composite_tree(name, skills)
        else:
            root = build_tree(p.decode_skill(record, skill_from_record))
        return Response(
            to_btcpp_xml(root, name),
            media_type="application/xml",
            headers={"Content-Disposition": f'attachment; filename="{name}.xml"'},
        )

    async def run_page(request: Request) -> Response:
        rid = _name(request, "robot")
        try:
            status = await rpc(client.robot, rid, "status", None, STATUS_TIMEOUT_S)
        except p.ServiceError as exc:
            return failed(f"robot {rid}", exc)
        try:
            listing = await rpc(client.planner, "skills/list")
        except p.ServiceError:
            listing = {"skills": [], "composites": []}
        names = [s["skill"] for s in listing["skills"]] + list(listing.get("composites", []))
        chosen = request.query_params.get("skill")
        return HTMLResponse(pages.run(status, names, chosen))

    def _same_origin(request: Request) -> JSONResponse | None:
        """Refuse a request another site's page could send: only JSON (a cross-site form cannot
        send it without the browser asking first), and no foreign ``Origin``."""
        origin = request.headers.get("origin")
        host = request.headers.get("host", "")
        if origin is not None and origin not in (f"http://{host}", f"https://{host}"):
            return _refused("forbidden", f"origin {origin} is not this view's", 403)
        if request.headers.get("content-type", "").split(";")[0].strip() != "application/json":
            return _refused(p.BAD_REQUEST, "send the request as application/json", 415)
        return None

    async def execute(request: Request) -> Response:
        rid = _name(request, "robot")
        if (refused := _same_origin(request)) is not None:
            return refused
        try:
            body = await request.json()
            if not isinstance(body, dict):
                raise ValueError("expected an object")
            if not isinstance(body.get("skill"), str):
                raise ValueError("skill: expected a skill name")
            name = p.check_id("skill name", body["skill"])
            seed = body.get("seed", 0)
            seed = (
                p.ROBOT_METHODS["execute"]
                .args["seed"]
                .check("seed", int(seed) if isinstance(seed, str) else seed)
            )
        except (ValueError, TypeError) as exc:
            return _refused(p.BAD_REQUEST, f"the request body: {exc}", 400)
        except p.ServiceError as exc:
            return JSONResponse({"ok": False, "error": exc.as_dict()}, _status_of(exc))
        done = hub.execute(rid, name, seed)
        try:
            result = await asyncio.wait_for(asyncio.wrap_future(done), EARLY_ERROR_S)
        except asyncio.TimeoutError:
            return JSONResponse({"ok": True, "started": True, "robot": rid, "skill": name}, 202)
        except p.ServiceError as exc:
            return JSONResponse({"ok": False, "error": exc.as_dict()}, _status_of(exc))
        return JSONResponse({"ok": True, "started": True, "outcome": result})

    async def stop(request: Request) -> Response:
        rid = _name(request, "robot")
        if (refused := _same_origin(request)) is not None:
            return refused
        try:
            r = await rpc(client.stop, rid)
        except p.ServiceError as exc:
            return JSONResponse({"ok": False, "error": exc.as_dict()}, _status_of(exc))
        return JSONResponse({"ok": True, **r})

    async def events(request: Request) -> Response:
        rid = _name(request, "robot")
        q = hub.listen(rid)

        async def stream() -> AsyncIterator[str]:
            try:
                yield _event("hello", {"robot": rid})
                quiet = 0.0
                while not hub.closing.is_set():
                    try:
                        event, data = await asyncio.wait_for(q.get(), POLL_S)
                    except asyncio.TimeoutError:
                        quiet += POLL_S
                        if quiet >= HEARTBEAT_S:
                            quiet = 0.0
                            yield ": keep-alive\n\n"
                        continue
                    quiet = 0.0
                    yield _event(event, data)
            finally:
                hub.unlisten(rid, q)

        return StreamingResponse(
            stream(),
            media_type="text/event-stream",
            headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
        )

    @contextlib.asynccontextmanager
    async def lifespan(app: Starlette) -> AsyncIterator[None]:
        yield
        hub.close()

    static = resources.files("cobt.web") / "static"
    app = Starlette(
        routes=[
            Route("/", index),
            Route("/robots", robots),
            Route("/skills/{name}.xml", xml),
            Route("/skills/{name}", skill),
            Route("/skills/{name}/figure/{kind}.{fmt}", figure),
            Route("/robots/{robot}", run_page),
            Route("/robots/{robot}/execute", execute, methods=["POST"]),
            Route("/robots/{robot}/stop", stop, methods=["POST"]),
            Route("/robots/{robot}/events", events),
            Mount("/static", StaticFiles(directory=str(static)), name="static"),
        ],
        exception_handlers={p.RequestError: _bad_name},
        lifespan=lifespan,
    )
    app.state.hub = hub
    return app


async def _bad_name(request: Request, exc: Exception) -> Response:
    message = exc.message if isinstance(exc, p.ServiceError) else str(exc)
    return Response(f"not found: {message}", 404, media_type="text/plain")


def _refused(code: str, message: str, status: int) -> JSONResponse:
    return JSONResponse({"ok": False, "error": {"code": code, "message": message}}, status)


def _event(event: str, data: Any) -> str:
    """One server-sent event; the data is one line of JSON (``json.dumps`` escapes newlines)."""
    return f"event: {event}\ndata: {json.dumps(data, allow_nan=False)}\n\n"
