"""The priors store: Dirichlet occurrence statistics of the concept hypotheses.

Each hypothesis level (``"object"``: cube, box, prism, cylinder, sphere;
``"face"``: square, rectangle, rhombus, rhomboid, quadrilateral, circle) holds,
per concept, a Dirichlet pseudo-count ``alpha`` (the default belief, see
``priors/README.md``) and an observed occurrence ``count``.  The prior that
:class:`bayes.engine.Engine` uses is the Dirichlet posterior predictive

    P(concept) = (alpha_c + count_c) / sum_k (alpha_k + count_k),

so every scan added by :func:`update_priors` (``wreath update-priors``) moves
later classifications.

The store is one readable, versioned JSON file::

    {"format": "wreath-priors", "version": 1,
     "levels": {"object": {"cube": {"alpha": 1.5, "count": 0.0}, ...}, "face": {...}},
     "scans": {"<sha256>": {"path": ..., "time": ..., "label": ..., ...}},
     "history": [{"time": ..., "scan": "<sha256>", "path": ..., "added": {...}}, ...]}

Updates never lose or corrupt it: they hold an exclusive ``fcntl.flock`` on a
sidecar ``<store>.lock`` file around read-modify-write (so concurrent updaters
all land), write a temporary file in the same directory, ``fsync`` it and
``os.replace`` it over the store (atomic).  A scan is counted once, keyed by the
SHA-256 of its file bytes.  A missing, corrupt, foreign or wrong-version file is
refused with :class:`~perception.errors.PriorStoreError` and left untouched.

This module does its own file I/O (the store's locking and atomic replace are
its purpose); nothing else in :mod:`bayes` except the CLI touches files.

Examples
--------
>>> store = PriorStore.load()
>>> p = store.predictive("object")
>>> sorted(p) == sorted(["cube", "box", "prism", "cylinder", "sphere"])
True
>>> round(sum(p.values()), 12)
1.0
>>> round(p["box"], 3)    # alpha 3 of a total of 10
0.3
"""
from __future__ import annotations

import contextlib
import copy
import fcntl
import json
import math
import os
import re
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Iterable, Mapping, Sequence

from perception.errors import ParameterError, PriorStoreError
from perception.io import atomic_write

__all__ = ["DEFAULT_PRIORS", "REPO_PRIORS", "PACKAGED_PRIORS", "FORMAT", "VERSION", "LEVELS",
           "PriorStore", "ScanEntry", "ScanUpdate", "SkippedScan", "UpdateReport",
           "update_priors", "entry_from_result", "default_document"]

#: Value of the ``"format"`` key that marks a Wreath priors store.
FORMAT = "wreath-priors"
#: The store version this module reads and writes.
VERSION = 1
#: Hypothesis levels a store must hold.
LEVELS = ("object", "face")
#: Concept names an object posterior may carry besides the store's own (not counted).
_UNCOUNTED = frozenset({"unknown"})

#: The store in the source tree (``<repo>/priors/default.json``).
REPO_PRIORS = Path(__file__).resolve().parents[1] / "priors" / "default.json"
#: The copy shipped as package data, used when the package is installed non-editable.
PACKAGED_PRIORS = Path(__file__).resolve().parent / "data" / "default.json"
#: The default store: the source tree's when present, else the packaged copy.
DEFAULT_PRIORS = REPO_PRIORS if REPO_PRIORS.is_file() else PACKAGED_PRIORS

_MAX_COUNT = 1e12


def _library_concepts(level: str) -> tuple[str, ...]:
    """The concept names of a level, from :mod:`concepts.library` (the names are a contract)."""
    from concepts.library import FACE_CONCEPTS, OBJECT_CONCEPTS
    return tuple(OBJECT_CONCEPTS if level == "object" else FACE_CONCEPTS)


_HASH_RE = re.compile(r"^[0-9a-f]{16,128}$")
_DECIMALS = 6   # counts are stored rounded to 1e-6 (posterior weights are no finer than that)


def _utc_now() -> str:
    return datetime.now(timezone.utc).replace(microsecond=0).isoformat().replace("+00:00", "Z")


# ----------------------------------------------------------------------------- the store
@dataclass(frozen=True, eq=False)
class PriorStore:
    """A validated priors store (read-only; change it with :func:`update_priors`).

    Attributes
    ----------
    path : str or None
        File it was read from (None for an in-memory document).
    levels : dict
        ``level -> {concept: {"alpha": float, "count": float}}`` in the file's order.
    scans : dict
        ``content_hash -> record`` of every scan already counted.
    history : list
        What was added, from which scan, when (oldest first).
    """

    path: str | None
    levels: dict
    scans: dict = field(default_factory=dict)
    history: list = field(default_factory=list)
    description: str = ""

    # -- construction -------------------------------------------------------
    @classmethod
    def load(cls, path: str | os.PathLike | None = None) -> "PriorStore":
        """Read and validate a store.

        Parameters
        ----------
        path : path-like, optional
            The JSON file; :data:`DEFAULT_PRIORS` when omitted.

        Raises
        ------
        PriorStoreError
            The file is missing, unreadable, not JSON, not a Wreath priors store,
            of another version, or holds invalid pseudo-counts.
        """
        p = Path(DEFAULT_PRIORS if path is None else path)
        try:
            raw = p.read_bytes()
        except FileNotFoundError:
            raise PriorStoreError(f"priors store {p}: no such file") from None
        except IsADirectoryError:
            raise PriorStoreError(f"priors store {p}: is a directory, expected a JSON file") from None
        except OSError as err:
            raise PriorStoreError(f"priors store {p}: cannot read ({err.strerror or err})") from None
        return cls.from_bytes(raw, source=str(p))

    @classmethod
    def from_bytes(cls, raw: bytes, source: str = "<bytes>") -> "PriorStore":
        """Parse and validate the bytes of a store file (see :meth:`load`)."""
        if not raw.strip():
            raise PriorStoreError(f"priors store {source}: file is empty")
        try:
            doc = json.loads(raw.decode("utf-8"))
        except UnicodeDecodeError:
            raise PriorStoreError(f"priors store {source}: not a text (UTF-8) file") from None
        except json.JSONDecodeError as err:
            raise PriorStoreError(f"priors store {source}: corrupt JSON ({err.msg} at line "
                                  f"{err.lineno} column {err.colno})") from None
        return cls.from_dict(doc, source=source)

    @classmethod
    def from_dict(cls, doc, source: str = "<document>") -> "PriorStore":
        """Validate a parsed store document and wrap it (the document is deep-copied)."""
        where = f"priors store {source}"
        if not isinstance(doc, dict) or doc.get("format") != FORMAT:
            got = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
            raise PriorStoreError(f"{where}: not a Wreath priors store (expected \"format\": "
                                  f"\"{FORMAT}\", got {got!r})")
        version = doc.get("version")
        if version != VERSION:
            raise PriorStoreError(f"{where}: unsupported version {version!r} (this Wreath reads "
                                  f"version {VERSION})")
        levels = doc.get("levels")
        if not isinstance(levels, dict):
            raise PriorStoreError(f"{where}: \"levels\" must be an object with the levels "
                                  f"{', '.join(LEVELS)}")
        clean = {}
        for level in LEVELS:
            concepts = levels.get(level)
            if not isinstance(concepts, dict) or not concepts:
                raise PriorStoreError(f"{where}: level {level!r} is missing or empty")
            clean[level] = {}
            for name, rec in concepts.items():
                if not isinstance(rec, dict):
                    raise PriorStoreError(f"{where}: {level}.{name} must be an object "
                                          f"{{\"alpha\": .., \"count\": ..}}")
                alpha, count = rec.get("alpha"), rec.get("count", 0.0)
                if not _is_number(alpha) or not alpha > 0:
                    raise PriorStoreError(f"{where}: {level}.{name}.alpha must be a finite number "
                                          f"> 0, got {alpha!r}")
                if not _is_number(count) or count < 0:
                    raise PriorStoreError(f"{where}: {level}.{name}.count must be a finite number "
                                          f">= 0, got {count!r}")
                if alpha > _MAX_COUNT or count > _MAX_COUNT:
                    raise PriorStoreError(f"{where}: {level}.{name}: alpha and count must be "
                                          f"<= {_MAX_COUNT:g}")
                clean[level][name] = {"alpha": float(alpha), "count": float(count)}
            known = _library_concepts(level)
            extra = [c for c in clean[level] if c not in known]
            missing = [c for c in known if c not in clean[level]]
            if extra or missing:
                raise PriorStoreError(
                    f"{where}: level {level!r} must hold the concepts {', '.join(known)}"
                    + (f"; unknown: {', '.join(map(repr, extra))}" if extra else "")
                    + (f"; missing: {', '.join(missing)}" if missing else ""))
        scans = doc.get("scans", {})
        history = doc.get("history", [])
        if not isinstance(scans, dict):
            raise PriorStoreError(f"{where}: \"scans\" must be an object keyed by content hash")
        if not isinstance(history, list):
            raise PriorStoreError(f"{where}: \"history\" must be a list")
        desc = doc.get("description", "")
        return cls(path=None if source.startswith("<") else source, levels=clean,
                   scans=copy.deepcopy(scans), history=copy.deepcopy(history),
                   description=desc if isinstance(desc, str) else "")

    @classmethod
    def default(cls) -> "PriorStore":
        """The default pseudo-counts with no observed counts (see :func:`default_document`)."""
        return cls.from_dict(default_document(), source="<defaults>")

    # -- queries -------------------------------------------------------------
    def concepts(self, level: str) -> tuple[str, ...]:
        """Concept names of a level, in the store's order."""
        return tuple(self._level(level))

    def alpha(self, level: str) -> dict[str, float]:
        """Dirichlet pseudo-counts of a level."""
        return {c: r["alpha"] for c, r in self._level(level).items()}

    def counts(self, level: str) -> dict[str, float]:
        """Observed (possibly fractional) occurrence counts of a level."""
        return {c: r["count"] for c, r in self._level(level).items()}

    def predictive(self, level: str) -> dict[str, float]:
        """Dirichlet posterior predictive ``(alpha + count) / sum`` of a level (sums to 1)."""
        lv = self._level(level)
        total = sum(r["alpha"] + r["count"] for r in lv.values())
        return {c: (r["alpha"] + r["count"]) / total for c, r in lv.items()}

    def is_counted(self, content_hash: str) -> bool:
        """Whether the scan with this content hash has been counted already."""
        return content_hash in self.scans

    def to_dict(self) -> dict:
        """The JSON document of the store."""
        return {"format": FORMAT, "version": VERSION,
                "description": self.description or _DESCRIPTION,
                "levels": copy.deepcopy(self.levels),
                "scans": copy.deepcopy(self.scans),
                "history": copy.deepcopy(self.history)}

    def _level(self, level: str) -> dict:
        try:
            return self.levels[level]
        except KeyError:
            raise ParameterError(f"level must be one of {', '.join(LEVELS)}, got {level!r}") from None


_DESCRIPTION = ("Dirichlet pseudo-counts (alpha) and observed occurrence counts (count) of the "
                "concept hypotheses of each level; the prior of a concept is the posterior "
                "predictive (alpha + count) / sum over the level. See priors/README.md for where "
                "the pseudo-counts come from.")


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def default_document() -> dict:
    """The default store document: the packaged pseudo-counts with counts, scans and history reset.

    Reads :data:`PACKAGED_PRIORS` (kept identical in its pseudo-counts to
    ``priors/default.json`` by a test), else the source tree's store.
    """
    for p in (PACKAGED_PRIORS, REPO_PRIORS):
        if p.is_file():
            store = PriorStore.load(p)
            break
    else:  # pragma: no cover - a broken installation
        raise PriorStoreError(f"no default priors found at {PACKAGED_PRIORS} or {REPO_PRIORS}")
    doc = store.to_dict()
    for level in doc["levels"].values():
        for rec in level.values():
            rec["count"] = 0.0
    doc["scans"], doc["history"] = {}, []
    return doc


def _dumps(doc: dict) -> str:
    """Readable JSON: one concept record, one scan record and one history entry per line."""
    def one(x) -> str:
        return json.dumps(x, allow_nan=False, ensure_ascii=False)

    def block(items: list[str], indent: str, open_: str, close: str) -> str:
        if not items:
            return open_ + close
        return open_ + "\n" + ",\n".join(indent + "  " + it for it in items) + "\n" + indent + close

    parts = []
    for key, val in doc.items():
        if key == "levels":
            lv = [f"{one(level)}: " + block([f"{one(c)}: {one(r)}" for c, r in concepts.items()],
                                            "    ", "{", "}")
                  for level, concepts in val.items()]
            parts.append(f"{one(key)}: " + block(lv, "  ", "{", "}"))
        elif key == "scans":
            parts.append(f"{one(key)}: " + block([f"{one(h)}: {one(r)}" for h, r in val.items()],
                                                 "  ", "{", "}"))
        elif key == "history":
            parts.append(f"{one(key)}: " + block([one(h) for h in val], "  ", "[", "]"))
        else:
            parts.append(f"{one(key)}: {one(val)}")
    text = "{\n" + ",\n".join("  " + part for part in parts) + "\n}\n"
    json.loads(text)  # the layout must never change the content
    return text


# ----------------------------------------------------------------------------- updates
@dataclass(frozen=True)
class ScanEntry:
    """What one scan contributes to the store.

    Attributes
    ----------
    content_hash : str
        SHA-256 (hex) of the scan file's bytes; a scan is counted once per hash.
    path : str or None
        Where the scan was read from (for the history).
    objects : tuple of dict
        Per object, its posterior ``{object concept: probability}`` (mass on
        ``"unknown"`` or missing mass is not counted).
    faces : tuple of dict
        Per planar face (of all objects), its posterior ``{face concept: probability}``.
    label : str or None
        Hard object label: every object of the scan counts exactly 1 for it,
        replacing the object posteriors.  Faces are always counted from their
        posteriors (an object's concept does not fix its faces' concepts: a box
        face may be a square or a rectangle, a prism's sides are rectangles and
        its base a rhomboid or rhombus, an occluded face is a quadrilateral).
    """

    content_hash: str
    path: str | None = None
    objects: tuple = ()
    faces: tuple = ()
    label: str | None = None

    @classmethod
    def from_dict(cls, d: Mapping) -> "ScanEntry":
        """Build from ``{"content_hash", "path", "objects": [{..}], "faces": [{..}], "label"}``."""
        if isinstance(d, ScanEntry):
            return d
        if not isinstance(d, Mapping) or "content_hash" not in d:
            raise ParameterError("a scan entry needs at least a \"content_hash\"")
        return cls(content_hash=d["content_hash"], path=d.get("path"),
                   objects=tuple(d.get("objects", ())), faces=tuple(d.get("faces", ())),
                   label=d.get("label"))


@dataclass(frozen=True)
class ScanUpdate:
    """What one counted scan added: ``{concept: count}`` per level."""

    content_hash: str
    path: str | None
    label: str | None
    objects: dict
    faces: dict
    n_objects: int
    n_faces: int
    time: str


@dataclass(frozen=True)
class SkippedScan:
    """A scan that added nothing, and why (e.g. ``"already counted on <time>"``)."""

    content_hash: str
    path: str | None
    reason: str


@dataclass(frozen=True, eq=False)
class UpdateReport:
    """Result of :func:`update_priors`.

    Attributes
    ----------
    path : str
    created : bool
        True when the store did not exist and was created from the defaults.
    added : tuple of ScanUpdate
    skipped : tuple of SkippedScan
    store : PriorStore
        The store as written.
    """

    path: str
    created: bool
    added: tuple
    skipped: tuple
    store: PriorStore


def _check_posterior(post, concepts: Sequence[str], what: str) -> dict[str, float]:
    if not isinstance(post, Mapping):
        raise ParameterError(f"{what}: posterior must be a mapping concept -> probability, "
                             f"got {type(post).__name__}")
    out = {}
    for c, p in post.items():
        if c not in concepts and c not in _UNCOUNTED:
            raise ParameterError(f"{what}: unknown concept {c!r} (the store has "
                                 f"{', '.join(concepts)})")
        if not _is_number(p) or p < 0 or p > 1 + 1e-9:
            raise ParameterError(f"{what}: probability of {c!r} must lie in [0, 1], got {p!r}")
        if c in concepts:
            out[c] = float(p)
    total = sum(float(v) for v in post.values())
    if total > 1 + 1e-6:
        raise ParameterError(f"{what}: probabilities sum to {total:.6g} > 1")
    return out


def _increments(entry: ScanEntry, store: PriorStore, label: str | None) -> tuple[dict, dict]:
    """Counts an entry adds per level (validated; nothing is written)."""
    obj_concepts, face_concepts = store.concepts("object"), store.concepts("face")
    name = entry.path or entry.content_hash[:12]
    obj = {c: 0.0 for c in obj_concepts}
    face = {c: 0.0 for c in face_concepts}
    lab = label if label is not None else entry.label
    if lab is not None:
        if lab not in obj_concepts:
            raise ParameterError(f"--label must be one of {', '.join(obj_concepts)}, got {lab!r}")
        obj[lab] += float(len(entry.objects))
    else:
        for i, post in enumerate(entry.objects):
            for c, p in _check_posterior(post, obj_concepts, f"{name} object {i}").items():
                obj[c] += p
    for i, post in enumerate(entry.faces):
        for c, p in _check_posterior(post, face_concepts, f"{name} face {i}").items():
            face[c] += p
    rnd = lambda d: {c: round(v, _DECIMALS) for c, v in d.items() if round(v, _DECIMALS) > 0}
    return rnd(obj), rnd(face)


@contextlib.contextmanager
def _locked(path: Path):
    """Exclusive advisory lock on the sidecar ``<path>.lock`` (blocks until granted)."""
    lock_path = path.with_name(path.name + ".lock")
    try:
        fd = os.open(lock_path, os.O_RDWR | os.O_CREAT, 0o666)
    except OSError as err:
        raise PriorStoreError(f"priors store {path}: cannot create lock file {lock_path} "
                              f"({err.strerror or err})") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        try:
            fcntl.flock(fd, fcntl.LOCK_UN)
        finally:
            os.close(fd)


def _atomic_write(path: Path, text: str) -> None:
    """Write ``text`` to a temp file beside ``path``, fsync it, and replace ``path`` atomically."""
    atomic_write(path, text.encode("utf-8"), error=PriorStoreError, what=f"priors store {path}")


def update_priors(path: str | os.PathLike | None, entries: Iterable[ScanEntry | Mapping],
                  label: str | None = None) -> UpdateReport:
    """Add the occurrences of scans to a store, atomically, under a lock, once per scan.

    Parameters
    ----------
    path : path-like or None
        The store; :data:`DEFAULT_PRIORS` when None.  Created from the default
        pseudo-counts when it does not exist (its directory must).
    entries : iterable of ScanEntry or dict
        One per scan (see :class:`ScanEntry`).
    label : str, optional
        Hard object label for every object of every entry (overrides ``entry.label``):
        each object adds exactly 1 to ``label``.  Unlabelled objects add their
        posterior probabilities (expected counts).  Faces always add their posteriors.

    Returns
    -------
    UpdateReport

    Raises
    ------
    PriorStoreError
        The store is corrupt, foreign, of another version, or cannot be written;
        the file is then left byte-for-byte as it was.
    ParameterError
        A bad label, concept name or probability in the entries (nothing is written).
    """
    p = Path(DEFAULT_PRIORS if path is None else path)
    entries = [ScanEntry.from_dict(e) for e in entries]
    for e in entries:
        if not isinstance(e.content_hash, str) or not _HASH_RE.match(e.content_hash):
            raise ParameterError(f"scan entry {e.path!r}: content_hash must be a lower-case hex "
                                 f"digest, got {e.content_hash!r}")
    if not p.parent.is_dir():
        raise PriorStoreError(f"priors store {p}: directory {p.parent} does not exist")
    if p.is_dir():
        raise PriorStoreError(f"priors store {p}: is a directory, expected a JSON file")
    with _locked(p):
        created = not p.exists()
        store = PriorStore.default() if created else PriorStore.load(p)
        doc = store.to_dict()
        # validate everything before changing anything
        plans = [(e, _increments(e, store, label)) for e in entries]
        added, skipped = [], []
        now = _utc_now()
        for e, (obj, face) in plans:
            if e.content_hash in doc["scans"]:
                when = doc["scans"][e.content_hash].get("time", "?")
                skipped.append(SkippedScan(e.content_hash, e.path, f"already counted on {when}"))
                continue
            lab = label if label is not None else e.label
            if not e.objects and not e.faces:
                skipped.append(SkippedScan(e.content_hash, e.path, "no object or face to count"))
                continue
            for level, inc in (("object", obj), ("face", face)):
                for c, v in inc.items():
                    rec = doc["levels"][level][c]
                    rec["count"] = round(rec["count"] + v, _DECIMALS)
            doc["scans"][e.content_hash] = {"path": e.path, "time": now, "label": lab,
                                            "objects": len(e.objects), "faces": len(e.faces)}
            doc["history"].append({"time": now, "scan": e.content_hash, "path": e.path,
                                   "label": lab, "mode": "label" if lab else "posterior",
                                   "added": {"object": obj, "face": face}})
            added.append(ScanUpdate(e.content_hash, e.path, lab, obj, face,
                                    len(e.objects), len(e.faces), now))
        new_store = PriorStore.from_dict(doc, source=str(p))
        if added or created:
            _atomic_write(p, _dumps(doc))
    return UpdateReport(path=str(p), created=created, added=tuple(added),
                        skipped=tuple(skipped), store=new_store)


def entry_from_result(result, content_hash: str, path: str | None = None,
                      label: str | None = None) -> ScanEntry:
    """A :class:`ScanEntry` from a :class:`bayes.engine.ScanResult`.

    Uses ``result.objects[i].probabilities`` and ``result.objects[i].faces[j].probabilities``.
    An object the engine calls ``"unknown"`` (no hypothesis fits it) adds no
    posterior-weighted count: its posterior over the known concepts is not
    evidence for any of them.  It still counts 1 under a hard ``label``.
    """
    objects, faces = [], []
    for obj in getattr(result, "objects", ()):
        if getattr(obj, "concept", None) in _UNCOUNTED:
            objects.append({"unknown": 1.0})
        else:
            objects.append(dict(obj.probabilities))
        for f in getattr(obj, "faces", ()):
            probs = getattr(f, "probabilities", None)
            if probs:
                faces.append(dict(probs))
    return ScanEntry(content_hash=content_hash, path=path, objects=tuple(objects),
                     faces=tuple(faces), label=label)
