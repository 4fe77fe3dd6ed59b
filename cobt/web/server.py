"""Serving the live view over HTTP (uvicorn) until interrupted: ``cobt serve web``."""

from __future__ import annotations

import ipaddress
import socket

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


def serve(client: Client, host: str, port: int) -> None:
    """Serve the live view on ``host:port`` until SIGINT or SIGTERM (uvicorn's handlers)."""
    config = uvicorn.Config(
        create_app(client),
        host=host,
        port=port,
        log_level="warning",
        timeout_graceful_shutdown=SHUTDOWN_S,
        lifespan="on",
    )
    uvicorn.Server(config).run()
