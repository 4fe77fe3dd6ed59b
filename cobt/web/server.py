"""Serving the live view over HTTP (uvicorn) until interrupted: ``cobt serve web``."""

from __future__ import annotations

import contextlib
import ipaddress
import signal
import socket
import threading
from collections.abc import Iterator
from types import FrameType

import uvicorn

from cobt.errors import CobtError
from cobt.services.client import Client

from .app import create_app

DEFAULT_HTTP = "127.0.0.1:8080"
SHUTDOWN_S = 2
"""How long open pages (their event streams) may hold up a shutdown."""


class WebError(CobtError):
    """The live view cannot be served as asked (a bad or refused ``--http`` address)."""


def parse_http(text: str, insecure: bool = False) -> tuple[str, int]:
    """``HOST:PORT`` as ``(host, port)``; a host that is not a loopback address is refused
    unless ``insecure``: the view has no login of its own, and whoever reaches it acts with
    its credentials."""
    host, sep, port_text = text.rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port_text.isdigit() or not 0 <= int(port_text) <= 65535:
        raise WebError(f"--http {text!r}: expected HOST:PORT, e.g. {DEFAULT_HTTP}")
    try:
        addresses = {info[4][0] for info in socket.getaddrinfo(host, None)}
    except OSError as exc:
        raise WebError(f"--http {text!r}: cannot resolve {host!r} ({exc})") from None
    if not insecure and not all(ipaddress.ip_address(a).is_loopback for a in addresses):
        raise WebError(
            f"--http {text!r}: {host} is not a loopback address; the live view has no login "
            "of its own, so anyone who reaches it may start and stop executions with its "
            "credentials: give --insecure to serve it there anyway (or keep it on 127.0.0.1 "
            "behind an authenticating proxy)"
        )
    return host, int(port_text)


class _Server(uvicorn.Server):
    """uvicorn's server, stopped by SIGINT or SIGTERM like the other services: the pages' event
    streams end, the server shuts down and the command returns (uvicorn's own handlers re-raise
    the signal once it has stopped, which would end the process before its zenoh session is
    closed)."""

    def __init__(self, config: uvicorn.Config, closing: threading.Event):
        super().__init__(config)
        self.closing = closing

    @contextlib.contextmanager
    def capture_signals(self) -> Iterator[None]:
        def stop(sig: int, frame: FrameType | None) -> None:
            self.closing.set()
            self.handle_exit(sig, frame)

        previous = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            yield
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)


def serve(client: Client, host: str, port: int) -> None:
    """Serve the live view on ``host:port`` until SIGINT or SIGTERM."""
    app = create_app(client)
    config = uvicorn.Config(
        app,
        host=host,
        port=port,
        log_level="warning",
        timeout_graceful_shutdown=SHUTDOWN_S,
        lifespan="on",
    )
    _Server(config, app.state.hub.closing).run()
