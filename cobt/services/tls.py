"""TLS for the services across machines: a certificate authority and one certificate per process.

``cobt serve tls DIR`` writes, with the ``openssl`` command:

- ``DIR/ca.pem`` and ``DIR/ca.key``: the set-up's own certificate authority (the key stays in
  DIR, readable by its owner only; it signs new certificates and is given to no process);
- ``DIR/<name>/`` for each process (planner, router, robot, operator, …): ``ca.pem`` (a copy),
  ``cert.pem`` (its certificate, signed by the CA, valid for the ``--host`` names and addresses
  and for loopback) and ``key.pem`` (its private key, owner only). That folder is all a process
  needs: ``--tls DIR/<name>``;
- when a ``planner`` is among the names, the planner's signing key pair
  (:mod:`services.signing`): ``DIR/planner/signing.key`` (owner only), with which the planner
  signs every skill it serves, and ``planner.pub`` in every folder, with which a robot started
  with ``--tls DIR/<name>`` verifies what it executes.

With ``--tls`` a process speaks zenoh's ``tls/`` transport with **mutual** authentication
(``enable_mtls``): the side that listens and the side that connects each present a certificate
signed by the CA, so a peer without one of the set-up's certificates gets no session, before any
user/password or access-control rule is consulted. TLS encrypts and authenticates the link;
which user may call which method is still decided by ``--access`` and ``--credentials``
(:mod:`services.access`).
"""

from __future__ import annotations

import ipaddress
import os
import re
import secrets
import shutil
import subprocess
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from . import signing
from .access import AccessError

DEFAULT_NAMES = ("router", "planner", "robot", "operator", "reader")
"""The processes ``cobt serve tls`` makes certificates for unless told otherwise."""
LOOPBACK_HOSTS = ("localhost", "127.0.0.1", "::1")
CA_DAYS, CERT_DAYS = 3650, 825
HOST_RE = re.compile(r"[A-Za-z0-9]([A-Za-z0-9.-]{0,251}[A-Za-z0-9])?")
NAME_RE = re.compile(r"[A-Za-z][A-Za-z0-9_-]{0,63}")
CURVE = ("-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256")


class TlsError(AccessError):
    """TLS files are missing or malformed, cannot be made, or an endpoint would bypass TLS."""


@dataclass(frozen=True)
class Tls:
    """A process's TLS files: the set-up's CA certificate ``ca``, the process's ``certificate``
    (signed by it) and ``private_key``, all PEM."""

    ca: Path
    certificate: Path
    private_key: Path

    def zenoh_config(self) -> dict[str, object]:
        """zenoh's ``transport/link/tls`` section: the same certificate when listening and when
        connecting, and mutual authentication."""
        return {
            "root_ca_certificate": str(self.ca),
            "listen_certificate": str(self.certificate),
            "listen_private_key": str(self.private_key),
            "connect_certificate": str(self.certificate),
            "connect_private_key": str(self.private_key),
            "enable_mtls": True,
        }


def read_tls(directory: str | Path) -> Tls:
    """The TLS files of one process, ``DIR/<name>`` as ``cobt serve tls DIR`` wrote it."""
    root = Path(directory)
    tls = Tls(root / "ca.pem", root / "cert.pem", root / "key.pem")
    for path in (tls.ca, tls.certificate, tls.private_key):
        try:
            head = path.read_bytes()[:64]
        except OSError as exc:
            raise TlsError(
                f"--tls {root}: cannot read {path.name} ({exc.strerror or exc}); give the folder "
                "`cobt serve tls DIR` made for this process, DIR/<name>"
            ) from None
        if not head.startswith(b"-----BEGIN "):
            raise TlsError(f"--tls {root}: {path.name} is not a PEM file")
    return tls


def _san(hosts: Sequence[str]) -> str:
    entries = []
    for host in dict.fromkeys([*LOOPBACK_HOSTS, *hosts]):
        try:
            entries.append(f"IP:{ipaddress.ip_address(host)}")
        except ValueError:
            if not HOST_RE.fullmatch(host):
                raise TlsError(
                    f"--host {host[:64]!r} is neither an IP address nor a host name (letters, "
                    "digits, '.' and '-')"
                ) from None
            entries.append(f"DNS:{host}")
    return ",".join(entries)


def _openssl(*args: str) -> None:
    try:
        subprocess.run(["openssl", *args], check=True, capture_output=True, timeout=60)
    except FileNotFoundError:
        raise TlsError(
            "cobt serve tls needs the openssl command (package openssl) to make certificates"
        ) from None
    except subprocess.CalledProcessError as exc:
        detail = exc.stderr.decode("utf-8", "replace").strip().splitlines()
        raise TlsError(f"openssl {args[0]} failed: {detail[-1] if detail else exc}") from None
    except subprocess.TimeoutExpired:
        raise TlsError(f"openssl {args[0]} did not finish within 60 s") from None


def write_tls(
    directory: str | Path, names: Sequence[str] = DEFAULT_NAMES, hosts: Sequence[str] = ()
) -> list[Path]:
    """Create the CA and a certificate folder per process name in ``directory`` (see the module
    docstring); each certificate is valid for ``hosts`` (names or addresses the processes are
    reached at) and loopback. With a ``planner`` among the names, the planner's signing key and
    a copy of its public key in each folder. Refuses to overwrite. Returns the CA certificate
    and the folders."""
    root = Path(directory)
    for name in names:
        if not NAME_RE.fullmatch(name):
            raise TlsError(
                f"--name {name[:64]!r} is not valid: 1–64 letters, digits, '_' or '-', starting "
                "with a letter"
            )
    if not names:
        raise TlsError("no process to make a certificate for: give --name NAME")
    san = _san(hosts)
    if shutil.which("openssl") is None:
        raise TlsError(
            "cobt serve tls needs the openssl command (package openssl) to make certificates"
        )
    targets = [root / "ca.pem", root / "ca.key", *(root / n for n in names)]
    existing = [t for t in targets if t.exists()]
    if existing:
        raise TlsError(f"{existing[0]} exists; choose another directory or remove it")
    ca, ca_key = root / "ca.pem", root / "ca.key"
    try:
        root.mkdir(parents=True, exist_ok=True, mode=0o700)
        _openssl(
            "req", "-x509", *CURVE, "-nodes", "-keyout", str(ca_key), "-out", str(ca),
            "-days", str(CA_DAYS), "-subj", "/CN=cobt services CA",
            "-addext", "basicConstraints=critical,CA:TRUE",
            "-addext", "keyUsage=critical,keyCertSign,cRLSign",
        )  # fmt: skip
        os.chmod(ca_key, 0o600)
        with tempfile.TemporaryDirectory(prefix="cobt-tls-") as scratch:
            extensions = Path(scratch) / "ext.cnf"
            extensions.write_text(
                f"subjectAltName={san}\nbasicConstraints=critical,CA:FALSE\n"
                "keyUsage=critical,digitalSignature\nextendedKeyUsage=serverAuth,clientAuth\n"
            )
            for name in names:
                folder = root / name
                folder.mkdir(mode=0o700)
                key, request = folder / "key.pem", Path(scratch) / f"{name}.csr"
                _openssl(
                    "req", *CURVE, "-nodes", "-keyout", str(key), "-out", str(request),
                    "-subj", f"/CN={name}",
                )  # fmt: skip
                os.chmod(key, 0o600)
                _openssl(
                    "x509", "-req", "-in", str(request), "-CA", str(ca), "-CAkey", str(ca_key),
                    "-set_serial", f"0x{secrets.token_hex(16)}", "-days", str(CERT_DAYS),
                    "-extfile", str(extensions), "-out", str(folder / "cert.pem"),
                )  # fmt: skip
                shutil.copyfile(ca, folder / "ca.pem")
        if "planner" in names:
            signing.write_keys(root / "planner")
            for name in names:
                if name != "planner":
                    shutil.copyfile(
                        root / "planner" / signing.PUBLIC_KEY_FILE,
                        root / name / signing.PUBLIC_KEY_FILE,
                    )
    except OSError as exc:
        raise TlsError(f"cannot write the TLS files into {root}: {exc}") from None
    return [ca, *(root / n for n in names)]
