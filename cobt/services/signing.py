"""The planner's signature on what robots execute: Ed25519 keys, signing ``skills/get`` answers
and verifying them on the robot.

A robot executes what ``<prefix>/planner/skills/get`` answers. Whoever answers that key
expression — a stranger while the planner is down, anyone on an open set-up — would have a robot
run a skill that is in no knowledge base. With keys, the planner signs every ``skills/get``
answer and a robot given the planner's public key executes only an answer that verifies:

- ``cobt serve keys DIR`` (or ``cobt serve tls DIR``, into its ``planner/`` folder) writes the
  planner's **signing key** ``signing.key`` (PKCS#8 PEM, readable by its owner only) and its
  public key ``planner.pub`` (PEM), which each robot is given (``--planner-key``, or found in its
  ``--tls`` folder);
- the robot sends a fresh random ``nonce`` with its ``skills/get``; the planner adds to its answer
  ``signature``: ``{"algorithm": "ed25519", "statement": TEXT, "value": BASE64}``. ``value`` is the
  Ed25519 signature of the exact UTF-8 bytes of ``statement``, a JSON text::

      {"purpose": "cobt skills/get", "prefix": "cobt", "skill": "cube_to_tray", "kind": "skill",
       "versions": [{"skill": "cube_to_tray", "version": "v3"}], "nonce": "…", "issued": 1.7e9,
       "key": "ed25519:…", "sha256": "…"}

  ``sha256`` is the digest of the rest of the answer (every field but ``signature``) as canonical
  JSON (:func:`canonical`: keys sorted, no spaces, ASCII);
- the robot checks, in this order, that the answer is signed, that the signature verifies with
  the planner's key, that the statement is for this prefix, this skill (or composite) and kind,
  and this request's nonce, and that the answer's digest is the signed one. Anything else is a
  :class:`~cobt.errors.SignatureError` naming what is wrong, and nothing runs.

The nonce makes a signed answer good for the one request it answers: an earlier answer (of this
skill or another, of a version since re-learned or deleted) replayed later is refused. ``issued``
(the planner's clock) is reported, not checked: the machines' clocks need not agree.
"""

from __future__ import annotations

import base64
import binascii
import dataclasses
import hashlib
import json
import os
import secrets
import stat
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cryptography.exceptions import InvalidSignature, UnsupportedAlgorithm
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

from cobt.errors import SignatureError

from .access import AccessError

ALGORITHM = "ed25519"
PURPOSE = "cobt skills/get"
"""What a statement vouches for: a key's signature over anything else is not one of these."""
SIGNING_KEY_FILE = "signing.key"
PUBLIC_KEY_FILE = "planner.pub"
STATEMENT_KEYS = frozenset(
    ("purpose", "prefix", "skill", "kind", "versions", "nonce", "issued", "key", "sha256")
)


class SigningKeyError(AccessError):
    """A signing or public key file is missing, malformed, readable by others, or cannot be
    written."""


def fingerprint(public: Ed25519PublicKey) -> str:
    """``ed25519:`` and the first 16 hex digits of the sha256 of the raw public key."""
    return f"{ALGORITHM}:{hashlib.sha256(public.public_bytes_raw()).hexdigest()[:16]}"


@dataclass(frozen=True)
class PlannerKey:
    """The planner's public key (``planner.pub``), what a robot verifies with; ``path`` the file
    it was read from."""

    public: Ed25519PublicKey
    path: str = ""

    @property
    def fingerprint(self) -> str:
        return fingerprint(self.public)


@dataclass(frozen=True)
class SigningKey(PlannerKey):
    """The planner's private key (``signing.key``) with its public half, whose fingerprint it
    signs under."""

    private: Ed25519PrivateKey = dataclasses.field(kw_only=True)

    def __repr__(self) -> str:  # never the key itself
        return f"SigningKey({self.fingerprint}, {self.path!r})"


@dataclass(frozen=True)
class Verified:
    """A verified answer: the key that signed it, when (the planner's clock, s) and the skill
    versions it vouches for."""

    key: str
    issued: float
    versions: list[dict[str, str]]

    def as_dict(self) -> dict[str, Any]:
        return {"key": self.key, "issued": self.issued, "versions": self.versions}


# --- key files ----------------------------------------------------------------------------------


def write_keys(directory: str | Path) -> tuple[Path, Path]:
    """A new key pair: ``directory/signing.key`` (owner only) and ``directory/planner.pub``.
    Refuses to overwrite. Returns the two paths."""
    root = Path(directory)
    key_path, pub_path = root / SIGNING_KEY_FILE, root / PUBLIC_KEY_FILE
    existing = [p for p in (key_path, pub_path) if p.exists()]
    if existing:
        raise SigningKeyError(f"{existing[0]} exists; choose another directory or remove it")
    private = Ed25519PrivateKey.generate()
    pem = private.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )
    try:
        root.mkdir(parents=True, exist_ok=True, mode=0o700)
        fd = os.open(key_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "wb") as out:
            out.write(pem)
        pub_path.write_bytes(
            private.public_key().public_bytes(
                serialization.Encoding.PEM, serialization.PublicFormat.SubjectPublicKeyInfo
            )
        )
    except OSError as exc:
        raise SigningKeyError(f"cannot write the signing keys into {root}: {exc}") from None
    return key_path, pub_path


def _read(path: str | Path, what: str, option: str) -> bytes:
    try:
        return Path(path).read_bytes()
    except OSError as exc:
        raise SigningKeyError(
            f"{option} {path}: cannot read the {what} ({exc.strerror or exc}); "
            "`cobt serve keys DIR` makes one"
        ) from None


def _pem(data: bytes, load: Callable[[bytes], object], where: str, form: str) -> object:
    """The key that ``load`` reads from the PEM ``data`` of ``where`` (the option and the file);
    data it cannot read is a SigningKeyError saying it is not ``form``."""
    try:
        return load(data)
    except (ValueError, TypeError, UnsupportedAlgorithm) as exc:
        raise SigningKeyError(f"{where}: not {form} ({str(exc)[:120]})") from None


def read_signing_key(path: str | Path) -> SigningKey:
    """The planner's signing key; refused when others may read the file."""
    data = _read(path, "signing key", "--signing-key")
    where = f"--signing-key {path}"
    mode = stat.S_IMODE(os.stat(path).st_mode)
    if mode & 0o077:
        raise SigningKeyError(
            f"{where}: readable by others (mode {mode:04o}); whoever reads it can sign skills "
            f"as the planner: chmod 600 {path}"
        )
    private = _pem(
        data,
        lambda pem: serialization.load_pem_private_key(pem, password=None),
        where,
        "an unencrypted PEM private key",
    )
    if not isinstance(private, Ed25519PrivateKey):
        raise SigningKeyError(f"{where}: not an Ed25519 key")
    return SigningKey(private.public_key(), str(path), private=private)


def read_planner_key(path: str | Path) -> PlannerKey:
    """The planner's public key, as ``cobt serve keys`` or ``cobt serve tls`` wrote it."""
    data = _read(path, "planner's public key", "--planner-key")
    where = f"--planner-key {path}"
    public = _pem(data, serialization.load_pem_public_key, where, "a PEM public key")
    if not isinstance(public, Ed25519PublicKey):
        raise SigningKeyError(f"{where}: not an Ed25519 public key")
    return PlannerKey(public, str(path))


# --- signing and verifying ----------------------------------------------------------------------


def canonical(value: Any) -> bytes:
    """``value`` as canonical JSON: what it reads back as from the wire (a JSON round trip:
    tuples become lists, keys strings), keys sorted, no spaces, ASCII only, no NaN."""
    wire = json.loads(json.dumps(value, allow_nan=False))
    return json.dumps(
        wire, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False
    ).encode("ascii")


def _digest(answer: dict[str, Any]) -> str:
    return hashlib.sha256(
        canonical({k: v for k, v in answer.items() if k != "signature"})
    ).hexdigest()


def new_nonce() -> str:
    """A fresh nonce for one ``skills/get`` request (128 random bits, hex)."""
    return secrets.token_hex(16)


def sign(
    answer: dict[str, Any],
    key: SigningKey,
    prefix: str,
    versions: list[dict[str, str]],
    nonce: str | None,
    issued: float | None = None,
) -> dict[str, Any]:
    """``answer`` (a ``skills/get`` result: ``skill``, ``kind``, …) with its ``signature``."""
    statement = json.dumps(
        {
            "purpose": PURPOSE,
            "prefix": prefix,
            "skill": answer["skill"],
            "kind": answer["kind"],
            "versions": versions,
            "nonce": nonce,
            "issued": round(time.time() if issued is None else issued, 3),
            "key": key.fingerprint,
            "sha256": _digest(answer),
        },
        separators=(",", ":"),
    )
    value = key.private.sign(statement.encode("utf-8"))
    return {
        **answer,
        "signature": {
            "algorithm": ALGORITHM,
            "statement": statement,
            "value": base64.b64encode(value).decode("ascii"),
        },
    }


def verify(
    answer: Any, key: PlannerKey, prefix: str, name: str, nonce: str, where: str
) -> Verified:
    """Check a ``skills/get`` answer for skill ``name`` fetched from ``where`` with ``nonce``
    (see the module docstring); raises :class:`~cobt.errors.SignatureError` naming what is
    wrong."""
    head = f"skill {name!r} from {where}"
    signature = answer.get("signature") if isinstance(answer, dict) else None
    if signature is None:
        raise SignatureError(
            f"{head} is unsigned: this robot executes only what the planner signs with key "
            f"{key.fingerprint} (--planner-key {key.path}); was the planner started with "
            "--signing-key, or did something else answer?"
        )
    assert isinstance(answer, dict)
    if (
        not isinstance(signature, dict)
        or signature.get("algorithm") != ALGORITHM
        or not isinstance(signature.get("statement"), str)
        or not isinstance(signature.get("value"), str)
    ):
        raise SignatureError(
            f"{head}: its signature is malformed (expected algorithm {ALGORITHM!r}, a statement "
            "text and a base64 value)"
        )
    try:
        value = base64.b64decode(signature["value"], validate=True)
    except (binascii.Error, ValueError):
        raise SignatureError(f"{head}: its signature value is not base64") from None
    text = signature["statement"]
    try:
        key.public.verify(value, text.encode("utf-8"))
    except (InvalidSignature, UnicodeEncodeError):
        claimed = _field(text, "key")
        other = f" (it names key {claimed})" if claimed and claimed != key.fingerprint else ""
        raise SignatureError(
            f"{head}: its signature does not verify with the planner's key {key.fingerprint}"
            f"{other}: not signed by the planner, or changed on the way"
        ) from None
    try:
        statement = json.loads(text)
    except ValueError:
        statement = None
    if not isinstance(statement, dict) or set(statement) != STATEMENT_KEYS:
        raise SignatureError(f"{head}: its signed statement is malformed")
    for field, expected in (
        ("purpose", PURPOSE),
        ("prefix", prefix),
        ("skill", name),
        ("kind", answer.get("kind")),
    ):
        if statement[field] != expected:
            raise SignatureError(
                f"{head}: the signed answer is for {field} {statement[field]!r}, not "
                f"{expected!r} (a replayed answer)"
            )
    if statement["nonce"] != nonce:
        raise SignatureError(
            f"{head}: the signed answer is for another request (nonce {statement['nonce']!r}, "
            f"not this request's {nonce!r}): a replayed answer"
        )
    if statement["sha256"] != _digest(answer):
        raise SignatureError(
            f"{head}: the answer does not match its signed digest: changed after signing"
        )
    return Verified(statement["key"], statement["issued"], statement["versions"])


def _field(text: str, name: str) -> str | None:
    """Field ``name`` of an unverified statement, for an error message only."""
    try:
        value = json.loads(text).get(name)
    except (ValueError, AttributeError):
        return None
    return value[:64] if isinstance(value, str) else None
