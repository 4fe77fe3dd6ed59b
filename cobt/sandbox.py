"""Queries from users, answered in worker processes with limits (design §11: a query is
sandboxed and no request can freeze a service).

A query is an ASP program: it can ground without end (``n(X+1) :- n(X).``), take minutes and
gigabytes (``p(X,Y) :- X=1..2000, Y=1..2000.``) or answer with millions of rows. Its directives
are checked first (:func:`cobt.asp.refuse_directives`: no ``#include``, no ``#script``), then it
runs in a pre-started worker process of a :class:`QuerySandbox` under :class:`QueryLimits`: a
wall-time limit (the worker is killed and replaced when it overruns), an address-space limit
(``RLIMIT_AS``, Linux), and caps on the number of answers and on their size. A runaway query
costs its own worker only; the other workers go on answering.

Workers are forked from a forkserver process that has imported clingo and :mod:`cobt.asp` once,
so a query does not pay Python's start-up, and a killed worker is replaced in milliseconds. (Not
multiprocessing's own forkserver: it runs the caller's main module again in every new worker.)

Long because the worker processes, their forkserver, the limits and the replacement of a killed worker only make sense read together.
"""

from __future__ import annotations

import atexit
import contextlib
import ctypes
import json
import logging
import math
import os
import resource
import signal
import socket
import subprocess
import sys
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from multiprocessing import reduction
from multiprocessing.connection import Connection
from typing import NoReturn, cast

from cobt import asp
from cobt.asp import QueryAnswers, QueryError
from cobt.closing import Closing

__all__ = [
    "QueryLimits",
    "QuerySandbox",
    "default_sandbox",
    "run_query_limited",
]

_MB = 1024 * 1024


@dataclass(frozen=True)
class QueryLimits:
    """What one query may use.

    time_s: wall time from the query reaching its worker to its answer, seconds.
    memory_mb: address space the query may add to its worker, MB (MiB) (``RLIMIT_AS`` on top of the
        worker's size when the query starts; not enforced on systems without it).
    max_rows: answers (rows of all tables together).
    max_bytes: size of the answers written as compact JSON, bytes (the reply grows with it).
    """

    time_s: float = 5.0
    memory_mb: int = 512
    max_rows: int = 20_000
    max_bytes: int = 4_000_000

    def __post_init__(self) -> None:
        for name in ("time_s", "memory_mb", "max_rows", "max_bytes"):
            value = getattr(self, name)
            if not (value > 0 and math.isfinite(value)):
                raise QueryError(f"query limit {name}={value!r} must be positive and finite")


# --- the worker process ----------------------------------------------------------------------

_OK, _REFUSED, _OUT_OF_MEMORY = "ok", "refused", "out_of_memory"
_READY = "ready"

STARTUP_S = 60.0
"""How long the forkserver may take to start, seconds (it imports clingo and cobt, about a
second; a worker forked from it is ready in milliseconds)."""

_log = logging.getLogger(__name__)


def _worker_main(conn: Connection) -> None:
    """A worker's loop: receive (query, texts, limits), answer, until the pipe closes."""
    conn.send(_READY)
    while True:
        try:
            query, texts, limits = conn.recv()
        except EOFError:
            return
        conn.send(_answer(query, texts, limits))


def _forkserver_main(fd: int) -> None:
    """The forkserver's loop (a process of its own, started by :class:`_Forkserver`): it has
    imported clingo and :mod:`cobt.asp` once and forks a worker per ``"fork"`` request, sending
    back its pid and the caller's end of its socket; ``("reap", pid)`` waits for a worker that
    was killed and sends back its exit code (negative: the signal)."""
    conn = Connection(fd)
    conn.send(_READY)
    while True:
        try:
            request = conn.recv()
        except EOFError:  # the caller is gone; its workers read EOF too
            return
        if request == "fork":
            ours, theirs = socket.socketpair()
            pid = os.fork()
            if pid == 0:
                conn.close()
                ours.close()
                _die_with_parent()
                _run_worker(theirs)
            theirs.close()
            conn.send(pid)
            reduction.send_handle(conn, ours.fileno(), 0)
            ours.close()
        else:
            _, pid = request
            _, status = os.waitpid(pid, 0)
            conn.send(os.waitstatus_to_exitcode(status))


def _die_with_parent() -> None:
    """Have Linux kill this process when its parent (the single-threaded forkserver) dies, so
    that a caller killed mid-query leaves no worker running (elsewhere: RLIMIT_CPU ends it)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
    except (OSError, AttributeError):  # not Linux
        return
    if os.getppid() == 1:  # the forkserver died before prctl took effect
        os._exit(1)


_PR_SET_PDEATHSIG = 1


def _run_worker(sock: socket.socket) -> NoReturn:
    """The forked worker: its loop, then exit (never back into the forkserver's loop)."""
    code = 1
    try:
        _worker_main(Connection(sock.detach()))
        code = 0
    except Exception:  # logged here; the exit code tells the caller, who reports it
        _log.exception("the query worker failed")
    finally:
        os._exit(code)


def _answer(query: str, texts: Sequence[str], limits: QueryLimits) -> tuple:
    """``(kind, payload)``: the answers, or a refusal's message, under ``limits``."""
    memory = resource.getrlimit(resource.RLIMIT_AS)
    cpu = resource.getrlimit(resource.RLIMIT_CPU)
    size = _address_space()
    if size is not None:
        soft = _capped(size + limits.memory_mb * _MB, memory)
        resource.setrlimit(resource.RLIMIT_AS, (soft, memory[1]))
    # A second guard should the caller fail to kill an overrunning worker: SIGXCPU ends it.
    used = resource.getrusage(resource.RUSAGE_SELF)
    cpu_limit = int(used.ru_utime + used.ru_stime + limits.time_s) + 2
    resource.setrlimit(resource.RLIMIT_CPU, (_capped(cpu_limit, cpu), cpu[1]))
    try:
        answers = asp.run_query(query, texts, max_rows=limits.max_rows)
        size_b = _json_size(answers)
        if size_b > limits.max_bytes:
            return _REFUSED, (
                f"the answers to the query {query!r} take {size_b} bytes, more than the limit "
                f"of {limits.max_bytes}; narrow it (bind more arguments, #show fewer predicates)"
            )
        return _OK, answers
    except QueryError as error:
        return _REFUSED, str(error)
    except MemoryError:
        return _OUT_OF_MEMORY, ""
    except RuntimeError as error:  # clingo's std::bad_alloc
        if "bad_alloc" not in str(error):
            raise
        return _OUT_OF_MEMORY, ""
    finally:
        resource.setrlimit(resource.RLIMIT_AS, memory)
        resource.setrlimit(resource.RLIMIT_CPU, cpu)


def _capped(value: int, limit: tuple[int, int]) -> int:
    """``value``, or the hard limit when lower (a soft limit may not exceed it)."""
    hard = limit[1]
    return value if hard == resource.RLIM_INFINITY else min(value, hard)


def _address_space() -> int | None:
    """This process's address space, bytes (None where /proc is missing)."""
    try:
        with open("/proc/self/statm", encoding="ascii") as statm:
            pages = int(statm.read().split()[0])
    except OSError:
        return None
    return pages * os.sysconf("SC_PAGE_SIZE")


def _json_size(answers: QueryAnswers) -> int:
    """Bytes of ``answers`` as compact JSON (what an RPC reply carries, about)."""
    data = [[t.predicate, t.columns, t.rows] for t in answers.tables] + [answers.warnings]
    return len(json.dumps(data, separators=(",", ":")).encode("utf-8"))


# --- the caller's side -----------------------------------------------------------------------


class _Forkserver:
    """The caller's handle on its forkserver process (started on first use, restarted when it
    died): forks workers and reaps them."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._conn: Connection | None = None
        self._process: subprocess.Popen | None = None

    def fork(self) -> tuple[int, Connection]:
        """A new worker: its pid and the caller's end of its socket.

        Raises:
            QueryError: the forkserver did not start within :data:`STARTUP_S`.
        """
        with self._lock:
            try:
                conn = self._running()
                conn.send("fork")
                pid = conn.recv()
                fd = reduction.recv_handle(conn)
            except (OSError, EOFError):  # it died: start another, once
                self._stop()
                conn = self._running()
                conn.send("fork")
                pid = conn.recv()
                fd = reduction.recv_handle(conn)
        return pid, Connection(fd)

    def reap(self, pid: int) -> int | None:
        """Wait for worker ``pid``, killed or exited; its exit code (negative: the signal), or
        None when the forkserver that forked it is gone."""
        with self._lock:
            if self._conn is None:
                return None
            try:
                self._conn.send(("reap", pid))
                return self._conn.recv()
            except (OSError, EOFError):
                self._stop()
                return None

    def close(self) -> None:
        with self._lock:
            self._stop()

    def _running(self) -> Connection:
        if self._conn is not None:
            return self._conn
        ours, theirs = socket.socketpair()
        command = f"from cobt.sandbox import _forkserver_main; _forkserver_main({theirs.fileno()})"
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
        self._process = subprocess.Popen(
            [sys.executable, "-c", command],
            pass_fds=(theirs.fileno(),),
            stdin=subprocess.DEVNULL,  # nothing a query does may wait on the caller's terminal
            env=env,
        )
        theirs.close()
        conn = Connection(ours.detach())
        try:
            ready = conn.poll(STARTUP_S) and conn.recv() == _READY
        except EOFError:
            ready = False
        if not ready:
            self._process.kill()
            self._process.wait()
            raise QueryError(f"the query forkserver did not start within {STARTUP_S:g} s")
        self._conn = conn
        return conn

    def _stop(self) -> None:
        if self._conn is not None:
            self._conn.close()  # it reads EOF and exits
            self._conn = None
        if self._process is not None:
            try:
                self._process.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                self._process.kill()
                self._process.wait()
            self._process = None


class _Worker:
    """One worker process (a fork of the forkserver) and the caller's end of its socket."""

    def __init__(self, forkserver: _Forkserver):
        self._forkserver = forkserver
        self.pid, self.conn = forkserver.fork()
        self.exitcode: int | None = None
        self._reaped = False
        try:
            ready = self.conn.poll(STARTUP_S) and self.conn.recv() == _READY
        except EOFError:
            ready = False
        if not ready:
            self.kill()
            raise QueryError(f"a query worker did not start within {STARTUP_S:g} s")

    def kill(self) -> int | None:
        """Stop the worker (SIGKILL; it may have exited already) and reap it, once; its exit
        code (negative: the signal; None when unknown)."""
        if not self._reaped:
            with contextlib.suppress(ProcessLookupError):  # unreaped, so the pid is still its
                os.kill(self.pid, signal.SIGKILL)
            self.exitcode = self._forkserver.reap(self.pid)
            self._reaped = True
            self.conn.close()
        return self.exitcode


class QuerySandbox(Closing):
    """Worker processes that answer queries under limits, at most ``workers`` at once.

    Thread-safe: each caller takes an idle worker (or forks one, up to ``workers``), so
    concurrent queries run in parallel and a runaway one delays none of the others. A query
    that finds every worker busy waits for one, at most its own time limit. The workers are
    forked from a forkserver of the sandbox's own, a Python process started once (about a
    second) that has imported clingo and :mod:`cobt.asp`.
    """

    def __init__(self, workers: int = 4, limits: QueryLimits = QueryLimits()):
        if workers < 1:
            raise QueryError(f"a query sandbox needs at least 1 worker, not {workers}")
        self.workers = workers
        self.limits = limits
        self._forkserver = _Forkserver()
        self._lock = threading.Lock()
        self._idle: list[_Worker] = []
        self._free = threading.Semaphore(workers)
        self._closed = False

    def start(self, workers: int = 1) -> None:
        """Start ``workers`` workers and wait until they are ready, so that the first queries
        do not wait for them.

        Raises:
            QueryError: a worker did not start within :data:`STARTUP_S`.
        """
        with self._lock:
            missing = min(workers, self.workers) - len(self._idle)
        for worker in [_Worker(self._forkserver) for _ in range(missing)]:
            self._give_back(worker)

    def close(self) -> None:
        """Stop the idle workers; a query still running stops its worker when it ends."""
        with self._lock:
            self._closed = True
            idle, self._idle = self._idle, []
        for worker in idle:
            worker.kill()
        self._forkserver.close()

    def run(
        self, query: str, texts: Sequence[str], limits: QueryLimits | None = None
    ) -> QueryAnswers:
        """Answer ``query`` over ``texts`` (see :func:`cobt.asp.run_query`) in a worker.

        Raises:
            QueryError: the query is refused (a directive, a parse error, …, as
                :func:`cobt.asp.run_query`), or exceeds a limit of ``limits`` (default: the
                sandbox's), or no worker became free within the time limit.
        """
        limits = limits or self.limits
        asp.refuse_directives(query)  # at once, without a round trip
        if not self._free.acquire(timeout=limits.time_s):
            raise QueryError(
                f"all {self.workers} query workers stayed busy for {limits.time_s:g} s; "
                "try the query again later"
            )
        try:
            worker = self._take()
            try:
                try:
                    kind, payload = self._call(worker, query, texts, limits)
                except _IdleWorkerDied:  # killed from outside while idle: once more, afresh
                    worker.kill()
                    worker = _Worker(self._forkserver)
                    kind, payload = self._call(worker, query, texts, limits)
            except BaseException:
                self._replace(worker)
                raise
            if kind == _OUT_OF_MEMORY:
                self._replace(worker)  # its heap may be in any state after running out
            else:
                self._give_back(worker)
        finally:
            self._free.release()
        if kind == _OK:
            return cast(QueryAnswers, payload)  # the worker sends run_query's answers
        if kind == _OUT_OF_MEMORY:
            raise QueryError(_memory_message(query, limits))
        raise QueryError(payload)

    def _take(self) -> _Worker:
        with self._lock:
            if self._closed:
                raise QueryError("the query sandbox is closed")
            if self._idle:
                return self._idle.pop()
        return _Worker(self._forkserver)

    def _replace(self, worker: _Worker) -> None:
        """Kill ``worker`` and start another in its place, so the next query need not wait."""
        worker.kill()
        with self._lock:
            if self._closed:
                return
        try:
            replacement = _Worker(self._forkserver)
        except QueryError as error:  # the next query forks one; keep the query's own error
            _log.warning("no worker in place of a stopped one: %s", error)
            return
        self._give_back(replacement)

    def _give_back(self, worker: _Worker) -> None:
        with self._lock:
            if not self._closed:
                self._idle.append(worker)
                return
        worker.kill()

    def _call(
        self, worker: _Worker, query: str, texts: Sequence[str], limits: QueryLimits
    ) -> tuple[str, object]:
        # An idle worker has nothing to say: a readable socket is the end of a dead one.
        if worker.conn.poll(0):
            raise _IdleWorkerDied
        try:
            worker.conn.send((query, list(texts), limits))
        except OSError:
            raise _IdleWorkerDied from None
        if not worker.conn.poll(limits.time_s):
            raise QueryError(
                f"the query {query!r} exceeded its time limit of {limits.time_s:g} s and was "
                "stopped; narrow it (bind more arguments, bound the ranges of its rules)"
            )
        try:
            return worker.conn.recv()
        except (EOFError, OSError):
            raise QueryError(_death_message(query, limits, worker.kill())) from None


class _IdleWorkerDied(Exception):
    """A worker taken from the idle ones was dead (killed from outside, the OOM killer)."""


def _memory_message(query: str, limits: QueryLimits) -> str:
    return (
        f"the query {query!r} exceeded its memory limit of {limits.memory_mb} MB and was "
        "stopped; narrow it (bind more arguments, bound the ranges of its rules)"
    )


def _death_message(query: str, limits: QueryLimits, exitcode: int | None) -> str:
    if exitcode == -signal.SIGXCPU:
        return (
            f"the query {query!r} exceeded its time limit of {limits.time_s:g} s (CPU) and was "
            "stopped"
        )
    if exitcode is not None and exitcode > 0:
        return (
            f"the worker answering the query {query!r} failed (exit code {exitcode}; its error "
            "is in the log)"
        )
    how = f"signal {signal.Signals(-exitcode).name}" if exitcode else "unknown cause"
    return (
        f"the worker answering the query {query!r} died ({how}); the likeliest cause is the "
        f"memory limit of {limits.memory_mb} MB or the system running out of memory"
    )


_default: QuerySandbox | None = None
_default_lock = threading.Lock()


def default_sandbox() -> QuerySandbox:
    """The process's shared sandbox (4 workers, default limits), created on first use and
    closed at exit."""
    global _default
    with _default_lock:
        if _default is None:
            _default = QuerySandbox()
            atexit.register(_default.close)
        return _default


def run_query_limited(
    query: str,
    texts: Sequence[str],
    limits: QueryLimits | None = None,
    *,
    sandbox: QuerySandbox | None = None,
) -> QueryAnswers:
    """:func:`cobt.asp.run_query` in a worker process of ``sandbox`` (default: the shared one)
    under ``limits`` (default: the sandbox's, :class:`QueryLimits`).

    Raises:
        QueryError: the query is refused, malformed, or exceeds a limit; the message names the
            limit (``exceeded its time limit of 5 s``).
    """
    return (sandbox or default_sandbox()).run(query, texts, limits)
