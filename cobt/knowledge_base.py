"""The knowledge base (design §8): a directory of learned skills, durable and readable by a person.

Layout (documented in ``kb/README.md``)::

    KB/
      skills/<name>/
          current                      the current version's id (one line), replaced atomically
          v0001-20261216T174501-1a2b3c4d/
              skill.json               metadata, boundaries, states, conditions, primitives (no weights)
              facts.lp                 the ASP facts the conditions were derived from
              derived.lp               the skill-scoped facts `cobt query` reads (a cache)
              primitives.npz           DMP weights, one array per action (never pickle)
              trace.json               what the segmentation figure draws (optional: skills
                                       stored before it was kept have none)
          v0002-.../                   older versions are kept: the skill's history
      composites/<name>/               a composite skill (design §9), versioned alike:
          current
          v0001-.../composite.json     the goal scene, component skills (name, version), order, …
          v0001-.../facts.lp           the ASP facts the composition was derived from
      .lock                            held (flock) while the store is written

There are no symbolic links: a copied (``cp -r``) or zipped knowledge base loads. A write builds a
complete version folder under a ``.tmp-`` name and the new ``current`` under another, fsyncs them
(all at once), renames the folder into place (fsync of the name folder) and then swaps ``current``
atomically (``os.replace``, fsync of the folder): a write killed
at any moment leaves the previous version current and readable. ``.tmp-`` leftovers are removed when
the knowledge base is next opened. No operation follows a symbolic link found inside the store.

A knowledge base of the first layout (``KB/<name>`` symlinks into ``KB/.store``, composites under
``KB/composites/<name>`` symlinks) is migrated on open. The default KB is ``$COBT_KB`` if set, else
``./kb``.

Long because durability is all in one place: the layout, atomic writes, the locks, cleaning, migration of the first layout and the records must be read together to be trusted.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import io
import json
import os
import re
import shutil
import stat
import threading
import time
import uuid
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .conditions import Conflict, derive_from_facts
from .errors import KnowledgeBaseError, SegmentationError, SkillNotFoundError
from .geometry import Pose
from .grounding import GroundedState, Grounder, Roles
from .primitives import Primitive
from .query import DERIVED_FILE, derived_facts
from .records import from_json_dict
from .segmentation import SegmentationTrace
from .skill import AppliedRepair, LearnedAction, Measurements, Skill, TreeSpec

FORMAT = "cobt-skill"
FORMAT_VERSION = 2
COMPOSITE_FORMAT = "cobt-composite"
COMPOSITE_VERSION = 1

SKILL = "skill"
COMPOSITE = "composite"
SKILLS = "skills"
COMPOSITES = "composites"
CURRENT = "current"
LOCK = ".lock"
SKILL_FILE = "skill.json"
FACTS_FILE = "facts.lp"
WEIGHTS_FILE = "primitives.npz"
TRACE_FILE = "trace.json"
MAX_TRACE_BYTES = 16 * 1024 * 1024  # a trace file larger than this is refused, not parsed
COMPOSITE_FILE = "composite.json"
RECORD_FILE = {SKILL: SKILL_FILE, COMPOSITE: COMPOSITE_FILE}
KIND_DIR = {SKILL: SKILLS, COMPOSITE: COMPOSITES}
# Names the layout uses for itself; refused as skill or composite names to keep paths unambiguous.
RESERVED = frozenset({SKILLS, COMPOSITES, CURRENT})
NAME_RE = re.compile(r"[A-Za-z][A-Za-z0-9_-]{0,63}")
VERSION_RE = re.compile(r"v(\d{4,})-(\d{8}T\d{6})-([0-9a-f]{8})")
TMP = ".tmp-"
# The first layout: KB/<name> -> .store/<name>.<stamp>.<hex>
LEGACY_STORE = ".store"
LEGACY_COMPOSITES = ".legacy-composites"
LEGACY_LINK_TMP_RE = re.compile(r"\.link-[0-9a-f]{32}")
LEGACY_VERSION_RE = re.compile(r"([A-Za-z][A-Za-z0-9_-]{0,63})\.(\d{8}T\d{6})\.([0-9a-f]{8})")

# Precision of skill.json: positions 1e-9 m, quaternions and angles 1e-12, times 1e-6 s.
POSITION_DIGITS = 9
QUATERNION_DIGITS = 12
ANGLE_DIGITS = 12
TIME_DIGITS = 6
FRACTION_DIGITS = 9


def default_kb_dir() -> Path:
    """``$COBT_KB`` if set, else ``./kb``."""
    return Path(os.environ.get("COBT_KB", "kb"))


def check_name(name: str) -> str:
    """``name`` if it is a valid skill or composite name (1–64 letters, digits, '_' or '-',
    starting with a letter, and not one of the layout's own names), else KnowledgeBaseError."""
    if not isinstance(name, str) or not NAME_RE.fullmatch(name):
        raise KnowledgeBaseError(
            f"skill name {name!r} is not valid: use 1–64 letters, digits, '_' or '-', starting with a letter"
        )
    if name in RESERVED:
        raise KnowledgeBaseError(
            f"skill name {name!r} is not valid: {', '.join(sorted(RESERVED))} are reserved by the "
            "knowledge-base layout; choose another name"
        )
    return name


def _valid(name: object) -> bool:
    return isinstance(name, str) and bool(NAME_RE.fullmatch(name)) and name not in RESERVED


@dataclass(frozen=True)
class VersionRecord:
    """One stored version of a skill or composite (:meth:`KnowledgeBase.history`).

    ``version`` its id (``v0003-20261216T174501-1a2b3c4d``: number, UTC save time, random tag);
    ``number`` the 1-based save count; ``created`` when the version was saved (ISO 8601, UTC, from
    its id); ``learned`` when the skill (or composite) was made, from its record ("" if unknown);
    ``source`` the demonstration (a composite: its goal
    scene) and ``sha256`` its digest ("" if unknown); ``n_actions`` the number of actions (a
    composite: over all components); ``current`` whether it is the version loaded by name;
    ``path`` its folder; ``problem`` why it cannot be read ("" if it can).
    """

    version: str
    number: int
    created: str
    source: str
    sha256: str
    n_actions: int
    current: bool
    path: Path
    learned: str = ""
    problem: str = ""

    def as_dict(self) -> dict[str, Any]:
        return {
            "version": self.version,
            "number": self.number,
            "created": self.created,
            "learned": self.learned,
            "source": self.source,
            "sha256": self.sha256,
            "n_actions": self.n_actions,
            "current": self.current,
            "path": str(self.path),
            "problem": self.problem,
        }


def _record(
    kind: str, name: str, path: Path, fmt: str, newest: int, file_label: str | None = None
) -> dict:
    """The JSON record of the ``kind`` (skill or composite) ``name`` at ``path``, checked to be a
    ``fmt`` record of a version up to ``newest``; ``file_label`` names the file in the message of
    an unreadable one."""
    try:
        record = json.loads(_read_text(path))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        why = f"{file_label} unreadable ({exc})" if file_label else str(exc)
        raise KnowledgeBaseError(f"{kind} {name!r} in {path.parent} is corrupt: {why}") from None
    if not isinstance(record, dict) or record.get("format") != fmt:
        raise KnowledgeBaseError(f"{kind} {name!r} in {path.parent} is corrupt: not a {fmt} record")
    version = record.get("version")
    if not isinstance(version, int) or version > newest:
        raise KnowledgeBaseError(
            f"{kind} {name!r} was written by a newer CoBT (format version {version}); this CoBT "
            f"reads versions up to {newest}: upgrade CoBT"
        )
    return record


class KnowledgeBase:
    """Skills and composite skills stored under ``root`` (default :func:`default_kb_dir`).

    Opening an existing knowledge base migrates the first layout and removes leftovers of
    interrupted writes; a missing ``root`` is created by the first write.
    """

    def __init__(self, root: str | Path | None = None):
        self.root = Path(root) if root is not None else default_kb_dir()
        if self.root.exists() and not self.root.is_dir():
            raise KnowledgeBaseError(f"knowledge base {self.root} is a file, not a directory")
        self._mutex = threading.RLock()
        self._depth = 0
        self._ready = False
        if self.root.is_dir():
            self._prepare(required=False)

    # -- listing ---------------------------------------------------------------------------------
    def names(self) -> list[str]:
        """The stored skills, sorted."""
        return self._names(SKILL)

    def __contains__(self, name: object) -> bool:
        return _valid(name) and self._exists(SKILL, str(name))

    def kind(self, name: str) -> str | None:
        """``"skill"`` or ``"composite"``: what ``name`` is in this knowledge base; None if neither."""
        if not _valid(name):
            return None
        for kind in (SKILL, COMPOSITE):
            if self._exists(kind, name):
                return kind
        return None

    def folder(self, name: str) -> Path:
        """The folder of skill or composite ``name`` holding all its versions (``skills/<name>``
        or ``composites/<name>``)."""
        kind = self.kind(check_name(name))
        if kind is None:
            raise self._not_found(SKILL, name)
        return self._kind_path(kind) / name

    def path(self, name: str) -> Path:
        """The folder of the skill's current version."""
        return self._version_dir(SKILL, check_name(name), None)

    def version(self, name: str) -> str:
        """The id of the skill's current version: changes on every save and rollback."""
        return self.path(name).name

    # -- writing ---------------------------------------------------------------------------------
    def save(self, skill: Skill) -> Path:
        """Store ``skill`` as a new current version (older versions are kept); the folder written."""
        check_name(skill.name)
        meta, arrays = skill_to_record(skill)
        buf = io.BytesIO()
        np.savez(buf, **arrays)  # type: ignore[arg-type]  # numpy's stub checks **kwds against allow_pickle: bool
        files = {
            SKILL_FILE: (json.dumps(meta, indent=2) + "\n").encode(),
            FACTS_FILE: skill.facts.encode(),
            DERIVED_FILE: derived_facts(skill).encode(),
            WEIGHTS_FILE: buf.getvalue(),
        }
        if skill.trace is not None:
            files[TRACE_FILE] = (json.dumps(skill.trace.as_dict()) + "\n").encode()
        return self._commit(SKILL, skill.name, files)

    def delete(self, name: str) -> None:
        """Remove the skill with its whole history (the ``skills/<name>`` folder)."""
        self._delete(SKILL, check_name(name))

    def rollback(self, name: str, version: str) -> Path:
        """Make the stored ``version`` (an id of :meth:`history`) of skill or composite ``name``
        current again, atomically; the version's folder. Refuses an unreadable version."""
        check_name(name)
        kind = self.kind(name)
        if kind is None:
            raise self._not_found(SKILL, name)
        with self._locked():
            self._prepare()
            known = [v for v, _ in self._versions(kind, name)]
            if not isinstance(version, str) or version not in known:
                raise KnowledgeBaseError(
                    f"{kind} {name!r} has no version {version!r}; stored versions: {', '.join(known)}"
                )
            d = self._kind_path(kind) / name / version
            if kind == SKILL:
                self.load(name, version)
            else:
                self.load_composite(name, version)
            self._write_pointer(self._kind_path(kind) / name, version)
        return d

    # -- reading ---------------------------------------------------------------------------------
    def load(self, name: str, version: str | None = None) -> Skill:
        """The skill (its current version, or the stored ``version``)."""
        d = self._version_dir(SKILL, check_name(name), version)
        meta = self._skill_record(name, d)
        try:
            facts = _read_text(d / FACTS_FILE)
            with np.load(io.BytesIO(_read_bytes(d / WEIGHTS_FILE)), allow_pickle=False) as npz:
                arrays = {k: npz[k] for k in npz.files}
            return skill_from_record(meta, arrays, facts)
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise KnowledgeBaseError(f"skill {name!r} in {d} is corrupt: {exc}") from None

    def trace(self, name: str, version: str | None = None) -> SegmentationTrace | None:
        """The segmentation trace stored with the skill (its current version, or ``version``):
        what its segmentation figure draws; None for a skill stored before traces were kept. A
        corrupt ``trace.json`` is a :class:`KnowledgeBaseError` naming the file and what is wrong.
        """
        d = self._version_dir(SKILL, check_name(name), version)
        path = d / TRACE_FILE
        st = _lstat(path)
        if st is None:
            return None
        try:
            if st.st_size > MAX_TRACE_BYTES:
                raise ValueError(f"{st.st_size} bytes, more than a trace has ({MAX_TRACE_BYTES})")
            data = _read_bytes(path)
            return SegmentationTrace.from_dict(json.loads(data.decode("utf-8")), str(path))
        except SegmentationError as exc:
            raise KnowledgeBaseError(f"skill {name!r}: {exc}") from None
        # JSON and UTF-8 errors are ValueErrors; a deeply nested document a RecursionError
        except (OSError, ValueError, RecursionError) as exc:
            raise KnowledgeBaseError(f"skill {name!r}: {path} is corrupt: {exc}") from None

    def record(self, name: str, version: str | None = None) -> dict:
        """The skill's ``skill.json`` alone (no weights, no facts): enough to match it against a
        goal scene without loading it."""
        return self._skill_record(name, self._version_dir(SKILL, check_name(name), version))

    def facts(self, name: str) -> str:
        """The ASP facts the skill's conditions were derived from (``facts.lp``)."""
        d = self.path(name)
        try:
            return _read_text(d / FACTS_FILE)
        except OSError as exc:
            raise KnowledgeBaseError(f"skill {name!r} in {d} is corrupt: {exc}") from None

    def history(self, name: str) -> list[VersionRecord]:
        """Every stored version of skill or composite ``name``, oldest first (version folders
        that are links are not versions and are left out)."""
        check_name(name)
        kind = self.kind(name)
        if kind is None:
            raise self._not_found(SKILL, name)
        try:
            current = self._pointer(kind, name)
        except KnowledgeBaseError:
            current = None  # a damaged pointer: the history is what a rollback needs
        out = []
        for vid, number in self._versions(kind, name):
            d = self._kind_path(kind) / name / vid
            stamp = _version_match(vid).group(2)
            saved = f"{stamp[:4]}-{stamp[4:6]}-{stamp[6:8]}T{stamp[9:11]}:{stamp[11:13]}:{stamp[13:15]}+00:00"
            try:
                if kind == SKILL:
                    r = self._skill_record(name, d)
                    source, sha256, n = (
                        r.get("source", ""),
                        r.get("source_sha256", ""),
                        len(r.get("actions", ())),
                    )
                else:
                    r = self._composite_record(name, d)
                    source, sha256 = r.get("scene_source", ""), ""
                    n = sum(len(k.get("actions", ())) for k in r.get("components", ()))
            except (KnowledgeBaseError, TypeError, AttributeError) as exc:
                out.append(
                    VersionRecord(
                        vid, number, saved, "", "", 0, vid == current, d, problem=str(exc)
                    )
                )
                continue
            out.append(
                VersionRecord(
                    vid,
                    number,
                    saved,
                    str(source),
                    str(sha256),
                    n,
                    vid == current,
                    d,
                    learned=str(r.get("created", "")),
                )
            )
        return out

    # -- composite skills ------------------------------------------------------------------------
    # A composite (design §9) references its component skills by name and version; it lives under
    # composites/, written like a skill.
    def composite_names(self) -> list[str]:
        """The stored composite skills, sorted."""
        return self._names(COMPOSITE)

    def has_composite(self, name: str) -> bool:
        return _valid(name) and self._exists(COMPOSITE, name)

    def save_composite(self, name: str, record: dict, facts: str) -> Path:
        """Store a composite's ``composite.json`` record and the ASP ``facts.lp`` it was composed
        from as a new current version; the folder written."""
        check_name(name)
        files = {
            COMPOSITE_FILE: (json.dumps(record, indent=2) + "\n").encode(),
            FACTS_FILE: facts.encode(),
        }
        return self._commit(COMPOSITE, name, files)

    def load_composite(self, name: str, version: str | None = None) -> tuple[dict, str]:
        """A composite's record (``composite.json``, format checked) and its stored facts."""
        d = self._version_dir(COMPOSITE, check_name(name), version)
        record = self._composite_record(name, d)
        try:
            return record, _read_text(d / FACTS_FILE)
        except OSError as exc:
            raise KnowledgeBaseError(f"composite {name!r} in {d} is corrupt: {exc}") from None

    def delete_composite(self, name: str) -> None:
        """Remove the composite with its whole history (the ``composites/<name>`` folder)."""
        self._delete(COMPOSITE, check_name(name))

    # -- the store -------------------------------------------------------------------------------
    def _kind_path(self, kind: str) -> Path:
        return self.root / KIND_DIR[kind]

    def _real_dir(self, path: Path) -> bool:
        """Whether ``path`` is a directory itself (not a link to one); raises for a link."""
        st = _lstat(path)
        if st is None:
            return False
        if stat.S_ISLNK(st.st_mode):
            raise _link_error(path)
        if not stat.S_ISDIR(st.st_mode):
            raise KnowledgeBaseError(f"{path} is a file; the knowledge base expects a folder there")
        return True

    def _exists(self, kind: str, name: str) -> bool:
        """Whether ``name`` is a stored ``kind``: a real folder with a ``current`` pointer."""
        d = self._kind_path(kind)
        st = _lstat(d)
        if st is None or not stat.S_ISDIR(st.st_mode):
            return False
        st = _lstat(d / name)
        if st is None or not stat.S_ISDIR(st.st_mode):
            return False
        st = _lstat(d / name / CURRENT)
        return st is not None and stat.S_ISREG(st.st_mode)

    def _names(self, kind: str) -> list[str]:
        d = self._kind_path(kind)
        if not self._real_dir(d):
            return []
        return sorted(e for e in os.listdir(d) if _valid(e) and self._exists(kind, e))

    def _not_found(self, kind: str, name: str) -> SkillNotFoundError:
        other = COMPOSITE if kind == SKILL else SKILL
        if _valid(name) and self._exists(other, name):
            return SkillNotFoundError(f"{name!r} in {self.root} is a {other}, not a {kind}")
        if _valid(name) and _lstat(self._kind_path(kind) / name) is not None:
            return SkillNotFoundError(
                f"no {kind} {name!r} in {self.root}: {self._kind_path(kind) / name} is not a "
                f"{kind} folder of this knowledge base (no '{CURRENT}' file, or a link or a file)"
            )
        known = self._names(kind)
        if kind == SKILL:
            hint = (
                f"; stored skills: {', '.join(known)}" if known else "; the knowledge base is empty"
            )
            return SkillNotFoundError(f"no skill {name!r} in {self.root}{hint}")
        hint = f"; stored composites: {', '.join(known)}" if known else "; none is stored"
        return SkillNotFoundError(f"no composite skill {name!r} in {self.root}{hint}")

    def _pointer(self, kind: str, name: str) -> str:
        """The current version id of ``name``, checked."""
        if not self._exists(kind, name):
            raise self._not_found(kind, name)
        pointer = self._kind_path(kind) / name / CURRENT
        try:
            vid = _read_text(pointer).strip()
        except OSError as exc:
            raise KnowledgeBaseError(f"{kind} {name!r}: {pointer} is unreadable ({exc})") from None
        if not VERSION_RE.fullmatch(vid):
            raise KnowledgeBaseError(
                f"{kind} {name!r} is corrupt: {pointer} holds {vid[:80]!r}, "
                "not a version id like v0001-20261216T174501-1a2b3c4d"
            )
        return vid

    def _version_dir(self, kind: str, name: str, version: str | None) -> Path:
        vid = self._pointer(kind, name) if version is None else version
        if version is not None:
            if not self._exists(kind, name):
                raise self._not_found(kind, name)
            if not isinstance(version, str) or not VERSION_RE.fullmatch(version):
                raise KnowledgeBaseError(
                    f"version {version!r} of {kind} {name!r} is not a version id "
                    "like v0001-20261216T174501-1a2b3c4d (see its history)"
                )
        d = self._kind_path(kind) / name / vid
        if not self._real_dir(d):
            raise KnowledgeBaseError(f"{kind} {name!r} has no version {vid!r} (no folder {d})")
        return d

    def _versions(self, kind: str, name: str) -> list[tuple[str, int]]:
        """(id, number) of every version folder of ``name``, oldest first; links are skipped."""
        d = self._kind_path(kind) / name
        if not self._real_dir(d):
            return []
        out = []
        for e in os.listdir(d):
            m = VERSION_RE.fullmatch(e)
            st = _lstat(d / e) if m else None
            if m and st is not None and stat.S_ISDIR(st.st_mode):
                out.append((e, int(m.group(1))))
        return sorted(out, key=lambda v: (v[1], v[0]))

    def _skill_record(self, name: str, d: Path) -> dict:
        return _record("skill", name, d / SKILL_FILE, FORMAT, FORMAT_VERSION, "skill.json")

    def _composite_record(self, name: str, d: Path) -> dict:
        return _record("composite", name, d / COMPOSITE_FILE, COMPOSITE_FORMAT, COMPOSITE_VERSION)

    # -- writes ----------------------------------------------------------------------------------
    @contextlib.contextmanager
    def _locked(self, required: bool = True) -> Iterator[bool]:
        """Hold the store's lock (``KB/.lock``, flock) for a write; yields whether it is held.
        ``required=False``: a read-only knowledge base yields False instead of raising."""
        with self._mutex:
            if self._depth:
                self._depth += 1
                try:
                    yield True
                finally:
                    self._depth -= 1
                return
            fd = None
            try:
                self.root.mkdir(parents=True, exist_ok=True)
                fd = os.open(
                    self.root / LOCK, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644
                )
            except OSError as exc:
                if exc.errno == errno.ELOOP:
                    raise _link_error(self.root / LOCK) from None
                if required or exc.errno not in (errno.EACCES, errno.EPERM, errno.EROFS):
                    raise KnowledgeBaseError(
                        f"cannot write to the knowledge base {self.root}: {exc}"
                    ) from None
            if fd is None:
                yield False
                return
            try:
                fcntl.flock(fd, fcntl.LOCK_EX)
                self._depth = 1
                yield True
            finally:
                self._depth = 0
                os.close(fd)

    def _prepare(self, required: bool = True) -> None:
        """Migrate the first layout and remove leftovers of interrupted writes (once)."""
        if self._ready:
            return
        with self._locked(required) as held:
            if not held:
                if self._legacy_present():
                    raise KnowledgeBaseError(
                        f"knowledge base {self.root} has the first layout (symlinks into .store) and "
                        "is read-only, so it cannot be migrated: copy it somewhere writable and open it there"
                    )
                return
            self._migrate()
            self._clean()
            self._ready = True

    def _clean(self) -> None:
        """Remove ``.tmp-`` entries: kind folders' and name folders'. Never follows links."""
        for kind in (SKILL, COMPOSITE):
            kdir = self._kind_path(kind)
            if not self._real_dir(kdir):
                continue
            for e in os.listdir(kdir):
                if e.startswith(TMP):
                    _remove(kdir / e)
                    continue
                st = _lstat(kdir / e)
                if st is None or not stat.S_ISDIR(st.st_mode):
                    continue
                for f in os.listdir(kdir / e):
                    if f.startswith(TMP):
                        _remove(kdir / e / f)

    def _commit(self, kind: str, name: str, files: dict[str, bytes]) -> Path:
        """Write ``files`` as a new current version of ``name``; its folder."""
        with self._locked():
            self._prepare()
            other = COMPOSITE if kind == SKILL else SKILL
            if _lstat(self._kind_path(other) / name) is not None:
                raise KnowledgeBaseError(
                    f"{name!r} is a {other} in {self.root}; a name is either a skill or a composite: "
                    f"choose another name for the {kind}"
                )
            kdir = self._kind_path(kind)
            if not self._real_dir(kdir):
                os.mkdir(kdir)
                _fsync_dir(self.root)
            ndir = kdir / name
            if not self._real_dir(ndir):
                # First save: the whole name folder is built aside and renamed into place, so a
                # name folder always has a `current` pointer.
                tmp = kdir / f"{TMP}{uuid.uuid4().hex}"
                os.mkdir(tmp)
                try:
                    vid = _version_id(1)
                    written = _write_version(tmp / vid, files, sync=False)
                    _write_file(tmp / CURRENT, (vid + "\n").encode(), sync=False)
                    _fsync_all([*written, tmp / CURRENT, tmp])
                    os.rename(tmp, ndir)
                    _fsync_dir(kdir)
                except BaseException:
                    shutil.rmtree(tmp, ignore_errors=True)  # what is left goes when next opened
                    raise
                return ndir / vid
            numbers = [n for _, n in self._versions(kind, name)]
            vid = _version_id(max(numbers, default=0) + 1)
            tmp = ndir / f"{TMP}{uuid.uuid4().hex}"
            pointer = ndir / f"{TMP}{CURRENT}-{uuid.uuid4().hex}"
            try:
                # The version's files and the new pointer are flushed together, before either is
                # renamed into place; then the version's name, then the pointer's (in that order,
                # so that `current` never names a version that a crash could lose).
                written = _write_version(tmp, files, sync=False)
                _write_file(pointer, (vid + "\n").encode(), sync=False)
                _fsync_all([*written, pointer])
                os.rename(tmp, ndir / vid)
                _fsync_dir(ndir)
                os.replace(pointer, ndir / CURRENT)
            except BaseException:
                shutil.rmtree(tmp, ignore_errors=True)
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(pointer)
                raise
            _fsync_dir(ndir)
            return ndir / vid

    def _write_pointer(self, ndir: Path, vid: str) -> None:
        tmp = ndir / f"{TMP}{CURRENT}-{uuid.uuid4().hex}"
        try:
            _write_file(tmp, (vid + "\n").encode())
            os.replace(tmp, ndir / CURRENT)
        except BaseException:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
            raise
        _fsync_dir(ndir)

    def _delete(self, kind: str, name: str) -> None:
        if not self.root.is_dir():
            raise self._not_found(kind, name)  # and nothing is created
        with self._locked():
            self._prepare()
            kdir = self._kind_path(kind)
            ndir = kdir / name
            st = _lstat(ndir) if self._real_dir(kdir) else None
            if st is not None and stat.S_ISLNK(st.st_mode):
                raise KnowledgeBaseError(
                    f"{ndir} is a symbolic link, not a {kind} of this knowledge base; CoBT never "
                    f"deletes through links: remove the link itself (rm {ndir})"
                )
            if st is None or not stat.S_ISDIR(st.st_mode):
                raise self._not_found(kind, name)
            # A real name folder goes even when its pointer is damaged (or a link): removing it
            # never follows a link. Renamed aside first, so the name disappears at once even if the removal is cut short.
            gone = kdir / f"{TMP}deleted-{uuid.uuid4().hex}"
            os.rename(ndir, gone)
            _fsync_dir(kdir)
            _remove(gone)

    # -- the first layout ------------------------------------------------------------------------
    def _legacy_links(self, links: Path) -> dict[str, str]:
        """Name -> entry of ``links/.store`` of every first-layout link in ``links``."""
        out: dict[str, str] = {}
        if not _is_dir(_lstat(links)):
            return out
        for e in os.listdir(links):
            p = links / e
            st = _lstat(p)
            if st is None or not stat.S_ISLNK(st.st_mode) or not NAME_RE.fullmatch(e):
                continue
            target = os.readlink(p)
            head, _, entry = target.partition(os.sep)
            if head == LEGACY_STORE and entry and os.sep not in entry:
                out[e] = entry
        return out

    def _legacy_present(self) -> bool:
        comps = self.root / COMPOSITES
        st = _lstat(comps)
        legacy_comps = (
            st is not None
            and stat.S_ISDIR(st.st_mode)
            and (_lstat(comps / LEGACY_STORE) is not None or bool(self._legacy_links(comps)))
        )
        return (
            bool(self._legacy_links(self.root))
            or legacy_comps
            or _lstat(self.root / LEGACY_COMPOSITES) is not None
        )

    def _migrate(self) -> None:
        """Move a first-layout knowledge base into this one, losing nothing; resumable."""
        if not self._legacy_present():
            return
        comps, parked = self.root / COMPOSITES, self.root / LEGACY_COMPOSITES
        st = _lstat(comps)
        if (
            st is not None
            and stat.S_ISDIR(st.st_mode)
            and _lstat(parked) is None
            and (_lstat(comps / LEGACY_STORE) is not None or self._legacy_links(comps))
        ):
            # The old composites folder is where the new one goes: park it first.
            os.rename(comps, parked)
            _fsync_dir(self.root)
        self._migrate_kind(SKILL, self.root)
        if _lstat(parked) is not None:
            self._migrate_kind(COMPOSITE, parked)
            if not os.listdir(parked):
                os.rmdir(parked)
                _fsync_dir(self.root)

    def _migrate_kind(self, kind: str, links: Path) -> None:
        store = links / LEGACY_STORE
        if not self._real_dir(store):
            store_entries: list[str] = []
        else:
            store_entries = os.listdir(store)
        linked = {n: e for n, e in self._legacy_links(links).items() if _is_dir(_lstat(store / e))}
        for name in sorted(linked):
            if name in RESERVED:
                raise KnowledgeBaseError(
                    f"the first-layout {kind} {name!r} in {links} has a name reserved by the new "
                    f"layout; rename the link {links / name} (and nothing else), then open again"
                )
        for name in sorted(linked):
            # History: every store entry of that name (older, interrupted writes) plus the linked one.
            versions = []
            for e in store_entries:
                m = LEGACY_VERSION_RE.fullmatch(e)
                st = _lstat(store / e)
                if (
                    st is not None
                    and stat.S_ISDIR(st.st_mode)
                    and (e == linked[name] or (m and m.group(1) == name))
                ):
                    versions.append(e)
            # Oldest first, the linked (current) one last.
            versions = sorted((e for e in versions if e != linked[name]), key=_legacy_stamp) + [
                linked[name]
            ]
            self._import_versions(kind, name, store, versions, linked[name])
            os.unlink(links / name)
            _fsync_dir(links)
            for e in versions:
                _remove(store / e)
        for e in os.listdir(links):
            st = _lstat(links / e)
            if LEGACY_LINK_TMP_RE.fullmatch(e) and st is not None and stat.S_ISLNK(st.st_mode):
                os.unlink(links / e)  # the first layout's interrupted link swaps
        if store_entries and self._real_dir(store):
            for e in os.listdir(store):
                m = LEGACY_VERSION_RE.fullmatch(e)
                if e.startswith(TMP) or (m and self._imported(kind, m.group(1), m.group(2, 3))):
                    _remove(store / e)  # an interrupted write, or a copy already in the new layout
            if not os.listdir(store):
                os.rmdir(store)
                _fsync_dir(links)

    def _imported(self, kind: str, name: str, stamp_tag: tuple[str, ...]) -> bool:
        """Whether ``name`` has a version of that first-layout stamp and tag."""
        if not _valid(name) or not self._real_dir(self._kind_path(kind)):
            return False
        return any(
            _version_match(v).group(2, 3) == stamp_tag for v, _ in self._versions(kind, name)
        )

    def _import_versions(
        self, kind: str, name: str, store: Path, entries: list[str], current: str
    ) -> None:
        """Copy first-layout version folders ``entries`` (oldest first) of ``name`` in as versions;
        ``current`` becomes current. Entries already imported (same stamp and tag) are skipped."""
        kdir = self._kind_path(kind)
        if not self._real_dir(kdir):
            os.mkdir(kdir)
            _fsync_dir(self.root)
        ndir = kdir / name
        existing = {_version_match(v).group(2, 3): v for v, _ in self._versions(kind, name)}
        numbers = [n for _, n in self._versions(kind, name)]
        build = ndir if self._real_dir(ndir) else kdir / f"{TMP}{uuid.uuid4().hex}"
        if build != ndir:
            os.mkdir(build)
        n = max(numbers, default=0)
        current_vid = None
        for e in entries:
            stamp, tag = _legacy_stamp(e), _legacy_tag(e)
            vid = existing.get((stamp, tag))
            if vid is None:
                n += 1
                vid = f"v{n:04d}-{stamp}-{tag}"
                files = {}
                for f in sorted(os.listdir(store / e)):
                    st = _lstat(store / e / f)
                    if st is not None and stat.S_ISREG(
                        st.st_mode
                    ):  # only files; links are not copied
                        data = _read_bytes(store / e / f)
                        files[f] = self._migrated(kind, f, data)
                tmp = build / f"{TMP}{uuid.uuid4().hex}"
                _write_version(tmp, files)
                os.rename(tmp, build / vid)
            if e == current:
                current_vid = vid
        _fsync_dir(build)
        assert current_vid is not None  # ``current`` is one of ``entries``
        if build == ndir:
            self._write_pointer(ndir, current_vid)
        else:
            _write_file(build / CURRENT, (current_vid + "\n").encode())
            _fsync_dir(build)
            os.rename(build, ndir)
            _fsync_dir(kdir)

    def _migrated(self, kind: str, filename: str, data: bytes) -> bytes:
        """A composite's record with its component skill versions renamed to the new version ids."""
        if kind != COMPOSITE or filename != COMPOSITE_FILE:
            return data
        try:
            record = json.loads(data)
        except (UnicodeDecodeError, json.JSONDecodeError):
            return data  # copied as it is; loading it reports the corruption
        changed = False
        for k in record.get("components", ()) if isinstance(record, dict) else ():
            m = (
                LEGACY_VERSION_RE.fullmatch(str(k.get("skill_version", "")))
                if isinstance(k, dict)
                else None
            )
            if m and _valid(m.group(1)) and self._real_dir(self._kind_path(SKILL) / m.group(1)):
                for vid, _ in self._versions(SKILL, m.group(1)):
                    if _version_match(vid).group(2, 3) == m.group(2, 3):
                        k["skill_version"] = vid
                        changed = True
        return (json.dumps(record, indent=2) + "\n").encode() if changed else data


# -- files ---------------------------------------------------------------------------------------
def _version_id(number: int) -> str:
    return f"v{number:04d}-{time.strftime('%Y%m%dT%H%M%S', time.gmtime())}-{uuid.uuid4().hex[:8]}"


def _legacy_stamp(entry: str) -> str:
    m = LEGACY_VERSION_RE.fullmatch(entry)
    return m.group(2) if m else "00000000T000000"


def _legacy_tag(entry: str) -> str:
    m = LEGACY_VERSION_RE.fullmatch(entry)
    return m.group(3) if m else uuid.uuid4().hex[:8]


def _lstat(path: Path) -> os.stat_result | None:
    try:
        return os.lstat(path)
    except FileNotFoundError:
        return None
    except NotADirectoryError:
        return None


def _is_dir(st: os.stat_result | None) -> bool:
    """Whether an :func:`_lstat` result is a directory (None: nothing there)."""
    return st is not None and stat.S_ISDIR(st.st_mode)


def _version_match(vid: str) -> re.Match[str]:
    """The :data:`VERSION_RE` match of a version id :meth:`KnowledgeBase._versions` listed
    (it lists only ids that match)."""
    m = VERSION_RE.fullmatch(vid)
    assert m is not None, vid
    return m


def _link_error(path: Path) -> KnowledgeBaseError:
    return KnowledgeBaseError(
        f"{path} is a symbolic link; the knowledge base never follows links inside it: remove the "
        "link, or put the real folder there"
    )


def _read_bytes(path: Path) -> bytes:
    """The bytes of regular file ``path``, not following a link at ``path``."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise _link_error(path) from None
        raise
    with os.fdopen(fd, "rb") as f:
        if not stat.S_ISREG(os.fstat(f.fileno()).st_mode):
            raise KnowledgeBaseError(f"{path} is not a regular file")
        return f.read()


def _read_text(path: Path) -> str:
    return _read_bytes(path).decode("utf-8")


def _write_file(path: Path, data: bytes, sync: bool = True) -> None:
    """A new file ``path`` holding ``data``; flushed to disk unless ``sync`` is False (the caller
    then flushes it with :func:`_fsync_all` before it renames anything that makes it count)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
        f.flush()
        if sync:
            os.fsync(f.fileno())


def _write_version(path: Path, files: dict[str, bytes], sync: bool = True) -> list[Path]:
    """A new folder ``path`` holding ``files``; what was written (the files, then the folder),
    flushed to disk unless ``sync`` is False (see :func:`_write_file`)."""
    os.mkdir(path)
    for name, data in files.items():
        _write_file(path / name, data, sync)
    written = [path / name for name in files] + [path]
    if sync:
        _fsync_dir(path)
    return written


def _fsync_all(paths: list[Path]) -> None:
    """Flush every file and folder of ``paths`` to disk, all at once: the file system commits
    concurrent flushes together (ext4: one journal commit), so a version of five files costs
    about one flush rather than six in a row. Returns when all are flushed; raises the first
    failure. Threads of their own, not a shared pool: a pool's idle threads do not survive a
    fork, and a forked child would wait on them."""
    fds: list[int] = []
    try:
        for p in paths:
            fds.append(os.open(p, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC))
        if len(fds) == 1:
            os.fsync(fds[0])
            return
        with ThreadPoolExecutor(max_workers=len(fds)) as pool:
            for done in [pool.submit(os.fsync, fd) for fd in fds]:
                done.result()
    finally:
        for fd in fds:
            os.close(fd)


def _remove(path: Path) -> None:
    """Remove ``path``: a link or file is unlinked, a folder removed without following links."""
    st = _lstat(path)
    if st is None:
        return
    if stat.S_ISDIR(st.st_mode):
        shutil.rmtree(path)  # the fd-based rmtree unlinks links inside, never follows them
    else:
        os.unlink(path)


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


# -- skill.json ----------------------------------------------------------------------------------
def _r(x: float, digits: int) -> float:
    return round(float(x), digits) + 0.0  # + 0.0 turns -0.0 into 0.0


def _pose(p: Pose) -> dict[str, list[float]]:
    """A pose as ``{"position": [x, y, z] m, "quaternion": [w, x, y, z]}``."""
    return {
        "position": [_r(x, POSITION_DIGITS) for x in p.position],
        "quaternion": [_r(q, QUATERNION_DIGITS) for q in p.quaternion],
    }


def _pose_of(value: Any) -> Pose:
    """A pose from :func:`_pose`'s form or format version 1's [x, y, z, qw, qx, qy, qz]."""
    if isinstance(value, dict):
        return Pose.of(value["position"], value["quaternion"])
    if len(value) != 7:
        raise ValueError(f"a pose needs 7 numbers (x, y, z, qw, qx, qy, qz), got {len(value)}")
    return Pose.from_array(value)


def _source(source: str) -> str:
    """The demonstration's absolute path when ``source`` names a file, else ``source``."""
    return os.path.abspath(source) if source and os.path.isfile(source) else source


def skill_to_record(skill: Skill) -> tuple[dict, dict[str, np.ndarray]]:
    """The ``skill.json`` record (format version 2) and the weight arrays of ``skill``.
    Positions are kept to 1e-9 m, quaternions and angles to 1e-12, times to 1e-6 s."""
    arrays = {f"weights_{a.index}": a.primitive.weights for a in skill.actions}
    t = TIME_DIGITS
    meta = {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "skill": skill.name,
        "target": skill.target,
        "goal": skill.goal,
        "objects": list(skill.objects),
        "source": _source(skill.source),
        "source_sha256": skill.source_sha256,
        "created": skill.created,
        "n_samples": skill.n_samples,
        "boundaries": list(skill.boundaries),
        "times": [_r(x, t) for x in skill.times],
        "states": [s.as_dict() for s in skill.states],
        "grounding": {
            "threshold_m": skill.grounder.threshold,
            "gripper_threshold": skill.grounder.gripper_threshold,
            "goal_offset": _pose(skill.grounder.goal_offset),
        },
        "actions": [
            {
                "index": a.index,
                "label": a.label,
                "start": a.start,
                "end": a.end,
                "t_start": _r(a.t_start, t),
                "t_end": _r(a.t_end, t),
                "pre": a.pre,
                "eff": a.eff,
                "primitive": {
                    "relative_object": a.primitive.relative_object,
                    "goal_offset": _pose(a.primitive.goal_offset),
                    "duration_s": _r(a.primitive.duration, t),
                    "heading_rad": _r(a.primitive.heading, ANGLE_DIGITS),
                    "n_weights": a.primitive.n_weights,
                    "gripper_before": a.primitive.gripper_before,
                    "gripper_after": a.primitive.gripper_after,
                    "switch_fraction": _r(a.primitive.switch_fraction, FRACTION_DIGITS),
                    "orientation_frame": a.primitive.orientation_frame,
                    "travel_m": _r(a.primitive.travel, POSITION_DIGITS),
                },
            }
            for a in skill.actions
        ],
        "conflicts": [c.as_dict() for c in skill.conflicts],
        "timing_s": {k: _r(v, t) for k, v in skill.timing_s.items()},
    }
    # Optional keys: skills stored before they existed load without them.
    if skill.measurements is not None:
        meta["measurements"] = skill.measurements.as_dict()
    if skill.repairs:
        meta["repairs"] = [r.as_dict() for r in skill.repairs]
    meta["entails"] = [list(e) for e in skill.entails]
    meta["task_goal"] = list(skill.task_goal)
    if skill.tree is not None:
        meta["tree"] = skill.tree.as_dict()
    if skill.warnings:
        meta["warnings"] = list(skill.warnings)
    return meta, arrays


def _orientation_frame(value: object) -> str:
    if value not in ("task", "base"):
        raise ValueError(f"primitive orientation_frame {value!r} is neither 'task' nor 'base'")
    return str(value)


def skill_from_record(meta: dict, arrays: dict[str, np.ndarray], facts: str) -> Skill:
    """The skill of a ``skill.json`` record (format version 1 or 2), its weights and facts."""
    g = meta["grounding"]
    grounder = Grounder(
        Roles(meta["target"], meta["goal"]),
        _pose_of(g["goal_offset"]),
        float(g["threshold_m"]),
        float(g["gripper_threshold"]),
    )
    actions = []
    for a in meta["actions"]:
        p = a["primitive"]
        prim = Primitive(
            action=int(a["index"]),
            relative_object=str(p["relative_object"]),
            goal_offset=_pose_of(p["goal_offset"]),
            duration=float(p["duration_s"]),
            heading=float(p["heading_rad"]),
            weights=np.asarray(arrays[f"weights_{a['index']}"], float),
            n_weights=int(p["n_weights"]),
            gripper_before=float(p["gripper_before"]),
            gripper_after=float(p["gripper_after"]),
            switch_fraction=float(p["switch_fraction"]),
            # Skills stored before the orientation turned with the task frame ran it in the base.
            orientation_frame=_orientation_frame(p.get("orientation_frame", "base")),
            # Skills stored before motions stretched with their travel keep their size.
            travel=float(p.get("travel_m", 0.0)),
        )
        actions.append(from_json_dict(LearnedAction, a, primitive=prim))
    conflicts = tuple(
        Conflict(
            c["kind"], tuple(c["actions"]), tuple(c["variables"]), tuple(c["times"]), c["message"]
        )
        for c in meta["conflicts"]
    )
    return Skill(
        name=meta["skill"],
        source=meta["source"],
        n_samples=int(meta["n_samples"]),
        boundaries=tuple(int(b) for b in meta["boundaries"]),
        times=tuple(float(t) for t in meta["times"]),
        states=tuple(GroundedState(s["g"], s["o"], s["e"]) for s in meta["states"]),
        actions=tuple(actions),
        conflicts=conflicts,
        grounder=grounder,
        facts=facts,
        objects=tuple(meta["objects"]),
        timing_s=dict(meta.get("timing_s", {})),
        source_sha256=meta.get("source_sha256", ""),
        created=meta.get("created", ""),
        measurements=Measurements.from_dict(meta["measurements"])
        if meta.get("measurements")
        else None,
        repairs=tuple(AppliedRepair.from_dict(r) for r in meta.get("repairs", ())),
        **_domain(meta, facts),
        tree=TreeSpec.from_dict(meta["tree"]) if meta.get("tree") else None,
        warnings=tuple(str(w) for w in meta.get("warnings", ())),
    )


def _domain(meta: dict, facts: str) -> dict:
    """``entails`` and ``task_goal`` as stored, or derived again from the facts (skills stored
    before they were recorded)."""
    if "entails" in meta and "task_goal" in meta:
        return {
            "entails": tuple((str(v), str(y), str(x)) for v, y, x in meta["entails"]),
            "task_goal": (str(meta["task_goal"][0]), str(meta["task_goal"][1])),
        }
    derived = derive_from_facts(facts)
    return {"entails": derived.entails, "task_goal": derived.task_goal}
