"""Persisted campaign chunks: one Parquet file per finished chunk, written atomically.

A :class:`ChunkStore` is a folder that holds the finished chunks of one campaign::

    manifest.json           format, kind, the full specification record, its SHA-256, chunk count
    chunk-000000.parquet    chunk 0: one row per episode (or candidate); a column per array
    chunk-000003.parquet    (chunks are stored as they finish, in any order)
    .lock                   held (flock) by the process writing the store

It is generic: a chunk is any mapping whose leaves are NumPy arrays of one common length (the
rows: episodes, candidates) or JSON scalars (seed, size, seconds, ...), nested mappings allowed.
Arrays become columns named by their path (``results/estimator/collision``; 2-D arrays as
fixed-size lists, dtype and shape recorded), scalars go into the file's key-value metadata, and
:meth:`ChunkStore.read` rebuilds the same mapping with the same dtypes and bits.

Why Parquet (``pyarrow``): a columnar, typed, compressed file format with a self-describing footer
(schema + key-value metadata), so one chunk is one file that pandas, polars, DuckDB or R read
directly; float64 columns are stored bit for bit (NaN is a value, not a null), which the resume
guarantee needs (metrics of a resumed run identical to an uninterrupted one).

Atomicity: a chunk is serialised in memory, written to a temporary file in the same folder,
flushed and ``fsync``-ed, then ``os.replace``-d onto its final name (atomic within a file system,
POSIX ``rename``) and the folder is ``fsync``-ed. A file named ``chunk-*.parquet`` is therefore
complete; a crash or a full disk leaves at most a ``.chunk-*.tmp`` file, which is removed, and the
error is one line (:class:`hmhs.errors.StoreError`). A store opened again (``resume=True``) must
carry the same specification record; the first differing field is named otherwise.

Examples
--------
>>> import tempfile, numpy as np
>>> folder = tempfile.mkdtemp()
>>> with open_store(folder, {"seed": 1, "n": 4}, chunks=2, kind="demo") as st:
...     _ = st.write(0, {"seed": 7, "x": np.array([0.5, np.nan]), "r": {"k": np.array([1, 2])}})
...     st.completed()
[0]
>>> with open_store(folder, {"seed": 1, "n": 4}, chunks=2, kind="demo", resume=True) as st:
...     c = st.read(0)
>>> c["seed"], c["x"].tolist()[0], c["r"]["k"].dtype
(7, 0.5, dtype('int64'))
>>> open_store(folder, {"seed": 2, "n": 4}, chunks=2, kind="demo", resume=True)
Traceback (most recent call last):
...
hmhs.errors.StoreError: resume: ... was written for another specification: seed is 1 there, 2 here
"""

from __future__ import annotations

import dataclasses
import errno
import hashlib
import json
import math
import os
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from hmhs import safeio
from hmhs.errors import StoreError

FORMAT = "hmhs-chunks/2"
#: Suffix of the file next to each chunk holding its SHA-256 (``sha256sum -c`` reads it).
HASH_SUFFIX = ".sha256"
#: Largest chunk file read back (bytes): a chunk is one Parquet file held in memory.
MAX_CHUNK_BYTES = 2 << 30
_HEX64 = re.compile(r"^[0-9a-f]{64}$")
_SIDECAR = re.compile(r"^chunk-(\d{6,})\.parquet\.sha256$")
MANIFEST = "manifest.json"
_CHUNK = re.compile(r"^chunk-(\d{6,})\.parquet$")
_META_KEY = b"hmhs"


def spec_record(spec: Any, *, strict: bool = True) -> Any:
    """A JSON-ready record of a specification (dataclasses, ``to_dict()`` objects, containers).

    Dataclasses become dicts of their fields (recursively), objects with ``to_dict()`` their
    dict, tuples and lists lists, NumPy arrays and scalars lists and Python numbers. Two
    specifications with equal records describe the same campaign; :func:`spec_hash`
    fingerprints it. Any other object raises ``TypeError`` when ``strict`` (a store must be able
    to compare it); otherwise (provenance) it is recorded as its type and attributes, or its repr.
    """
    def rec(v: Any) -> Any:
        return spec_record(v, strict=strict)

    if hasattr(spec, "to_dict") and callable(spec.to_dict) and not isinstance(spec, type):
        return rec(spec.to_dict())
    if dataclasses.is_dataclass(spec) and not isinstance(spec, type):
        return {f.name: rec(getattr(spec, f.name)) for f in dataclasses.fields(spec)}
    if isinstance(spec, Mapping):
        return {str(k): rec(v) for k, v in spec.items()}
    if isinstance(spec, (list, tuple, set, frozenset)):
        items = sorted(spec, key=repr) if isinstance(spec, (set, frozenset)) else spec
        return [rec(v) for v in items]
    if isinstance(spec, np.ndarray):
        return rec(spec.tolist())
    if isinstance(spec, np.generic):
        return spec.item()
    if spec is None or isinstance(spec, (bool, int, float, str)):
        return spec
    if strict:
        raise TypeError(f"spec_record: cannot record a {type(spec).__name__}")
    attrs = getattr(spec, "__dict__", None)
    if attrs:
        public = {k: rec(v) for k, v in attrs.items() if not k.startswith("_")}
        return {"type": type(spec).__qualname__, **public}
    return repr(spec)


def _canonical(record: Any) -> str:
    return json.dumps(record, sort_keys=True, separators=(",", ":"), allow_nan=True)


def spec_hash(record: Any) -> str:
    """SHA-256 of the canonical JSON of a specification record (hex)."""
    return hashlib.sha256(_canonical(record).encode()).hexdigest()


def first_difference(stored: Any, given: Any, path: str = "") -> tuple[str, Any, Any] | None:
    """The first field (dotted path) where two records differ, with both values; None if equal."""
    if isinstance(stored, dict) and isinstance(given, dict):
        for key in sorted(set(stored) | set(given)):
            where = f"{path}.{key}" if path else key
            if key not in stored or key not in given:
                return where, stored.get(key, "<absent>"), given.get(key, "<absent>")
            d = first_difference(stored[key], given[key], where)
            if d is not None:
                return d
        return None
    if isinstance(stored, list) and isinstance(given, list) and len(stored) == len(given):
        for i, (a, b) in enumerate(zip(stored, given, strict=True)):
            d = first_difference(a, b, f"{path}[{i}]")
            if d is not None:
                return d
        return None
    same = _canonical(stored) == _canonical(given)
    return None if same else (path or "<record>", stored, given)


def _why(exc: OSError) -> str:
    return exc.strerror or errno.errorcode.get(exc.errno or 0, "") or type(exc).__name__


def _write_bytes(fd: int, data: bytes | memoryview) -> None:
    """Write all of ``data`` to ``fd`` (tests inject a full disk here)."""
    safeio.write_all(fd, data)


def atomic_write(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (:func:`hmhs.safeio.atomic_write`: temp file created
    exclusively, fsync, rename; an existing symbolic link or non-regular target is refused).

    Raises
    ------
    StoreError
        The folder is not writable or the disk is full (one line; no partial ``path`` is left).
    """
    return safeio.atomic_write(path, data, writer=_write_bytes)


def check_folder(folder: str | os.PathLike[str]) -> Path:
    """Create ``folder`` (and parents) and prove a file can be written and synced there.

    Called before any work, so an unwritable or full output folder fails in the first second.

    Raises
    ------
    StoreError
        One line naming the folder and the reason.
    """
    target = Path(folder)
    try:
        target.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise StoreError(f"out: cannot create folder {str(target)!r} ({_why(exc)})") from None
    if not target.is_dir():
        raise StoreError(f"out: {str(target)!r} is not a folder")
    probe = target / f".write-check.{os.getpid()}"
    atomic_write(probe, b"hmhs write check\n" * 64)
    try:
        probe.unlink()
    except OSError as exc:
        raise StoreError(f"out: cannot remove {str(probe)!r} ({_why(exc)})") from None
    return target


# --- chunk <-> Arrow table ---------------------------------------------------------------------


def _flatten(obj: Mapping[str, Any], prefix: str, arrays: dict[str, np.ndarray],
             scalars: dict[str, Any]) -> None:
    for key, value in obj.items():
        key = str(key)
        if "/" in key:
            raise ValueError(f"chunk key {key!r}: '/' separates nested keys")
        name = prefix + key
        if isinstance(value, Mapping):
            if value:
                _flatten(value, name + "/", arrays, scalars)
            else:
                scalars[name] = {}
        elif isinstance(value, np.ndarray) and value.ndim >= 1:
            arrays[name] = value
        else:
            scalars[name] = spec_record(value)


def _nest(flat: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, value in flat.items():
        *path, leaf = name.split("/")
        node = out
        for p in path:
            node = node.setdefault(p, {})
        node[leaf] = value
    return out


def chunk_table(chunk: Mapping[str, Any], extra: Mapping[str, Any] | None = None) -> Any:
    """Arrow table of a chunk (see the module docstring); ``extra`` goes into the metadata."""
    import pyarrow as pa

    arrays: dict[str, np.ndarray] = {}
    scalars: dict[str, Any] = {}
    _flatten(chunk, "", arrays, scalars)
    rows = {a.shape[0] for a in arrays.values()}
    if len(rows) > 1:
        raise ValueError(f"chunk arrays must share their first dimension (got {sorted(rows)})")
    columns, shapes, dtypes = {}, {}, {}
    for name, a in arrays.items():
        dtypes[name] = a.dtype.str
        if a.ndim == 1:
            columns[name] = pa.array(a)
        else:
            shapes[name] = list(a.shape[1:])
            width = int(np.prod(a.shape[1:]))
            flat = np.ascontiguousarray(a).reshape(-1)
            columns[name] = pa.FixedSizeListArray.from_arrays(pa.array(flat), width)
    meta = {"scalars": scalars, "shapes": shapes, "dtypes": dtypes, "rows": rows.pop() if rows else 0,
            **(extra or {})}
    table = pa.table(columns) if columns else pa.table({})
    return table.replace_schema_metadata({_META_KEY: json.dumps(meta, allow_nan=True).encode()})


def table_chunk(table: Any) -> tuple[dict[str, Any], dict[str, Any]]:
    """Inverse of :func:`chunk_table`: ``(chunk, metadata)``."""
    meta = json.loads(table.schema.metadata[_META_KEY])
    flat: dict[str, Any] = dict(meta["scalars"])
    for name in table.column_names:
        col = table.column(name).combine_chunks()
        dtype = np.dtype(meta["dtypes"][name])
        if name in meta["shapes"]:
            values = col.flatten().to_numpy(zero_copy_only=False)
            a = values.reshape(len(col), *meta["shapes"][name])
        else:
            a = col.to_numpy(zero_copy_only=False)
        flat[name] = np.array(a, dtype=dtype)  # own, writable copy
    return _nest(flat), meta


# --- the store ---------------------------------------------------------------------------------


class ChunkStore:
    """A folder of finished chunks of one campaign (use :func:`open_store`).

    Attributes
    ----------
    folder : Path
    kind : str
        What wrote it (``"evaluate"``, ``"falsify"``, ...).
    record : dict
        The specification record; ``spec_sha256`` its hash (stamped into every chunk file).
    chunks : int or None
        Number of chunks of the campaign, when known in advance.
    """

    def __init__(self, folder: Path, manifest: Mapping[str, Any], lock_fd: int | None) -> None:
        self.folder = folder
        self.manifest = dict(manifest)
        self.kind: str = manifest["kind"]
        self.record = manifest["spec"]
        self.spec_sha256: str = manifest["spec_sha256"]
        self.chunks: int | None = manifest.get("chunks")
        self._lock_fd = lock_fd

    def __enter__(self) -> ChunkStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Release the folder's lock (the files stay)."""
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None

    def path(self, index: int) -> Path:
        return self.folder / f"chunk-{int(index):06d}.parquet"

    def completed(self) -> list[int]:
        """Indices of the stored chunks, ascending."""
        found = []
        for entry in os.scandir(self.folder):
            m = _CHUNK.match(entry.name)
            if m and os.path.lexists(self._sidecar(int(m.group(1)))):  # hash written: complete
                found.append(int(m.group(1)))
        return sorted(found)

    def has(self, index: int) -> bool:
        """Whether chunk ``index`` is stored (its file and its SHA-256 record exist)."""
        return self.path(index).exists() and os.path.lexists(self._sidecar(index))

    def missing(self, total: int | None = None) -> list[int]:
        """Indices below ``total`` (default: ``chunks``) not stored yet."""
        n = self.chunks if total is None else total
        if n is None:
            raise ValueError("missing: the store does not know its chunk count; pass total")
        done = set(self.completed())
        return [i for i in range(int(n)) if i not in done]

    def write(self, index: int, chunk: Mapping[str, Any]) -> Path:
        """Store chunk ``index`` atomically (replaces an earlier copy of the same index), then its
        SHA-256 in ``chunk-NNNNNN.parquet.sha256`` (``sha256sum`` format); a chunk counts as
        stored only once both exist, so a crash between the two recomputes it."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        table = chunk_table(chunk, {"index": int(index), "spec_sha256": self.spec_sha256, "format": FORMAT})
        sink = pa.BufferOutputStream()
        pq.write_table(table, sink, compression="zstd")
        data = sink.getvalue().to_pybytes()
        path = self.path(index)
        digest = hashlib.sha256(data).hexdigest()
        self._sidecar(index).unlink(missing_ok=True)  # the old hash must not vouch for new bytes
        atomic_write(path, data)
        atomic_write(self._sidecar(index), f"{digest}  {path.name}\n".encode())
        return path

    def _sidecar(self, index: int) -> Path:
        return self.folder / f"chunk-{int(index):06d}.parquet{HASH_SUFFIX}"

    def _recorded_hash(self, index: int) -> str:
        side = self._sidecar(index)
        try:
            text = safeio.read_regular(side, limit=4096, field="store", error=StoreError).decode("ascii")
        except UnicodeDecodeError:
            text = ""
        parts = text.split()
        if len(parts) != 2 or parts[1] != self.path(index).name or not _HEX64.match(parts[0]):
            raise StoreError(f"store: chunk {index}: {side} is not a SHA-256 record of "
                             f"{self.path(index).name} (the store was altered; delete both files to "
                             "recompute the chunk)")
        return parts[0]

    def _verified_bytes(self, index: int) -> bytes:
        path = self.path(index)
        data = safeio.read_regular(path, limit=MAX_CHUNK_BYTES, field="store", error=StoreError)
        if hashlib.sha256(data).hexdigest() != self._recorded_hash(index):
            raise StoreError(f"store: chunk {index} ({path}) does not match the SHA-256 recorded when "
                             "it was written (the file changed on disk); delete it and its .sha256 "
                             "to recompute it")
        return data

    def verify(self) -> list[int]:
        """Check the SHA-256 of every stored chunk; return their indices (``StoreError`` naming
        the first chunk whose bytes changed since they were written)."""
        done = self.completed()
        for i in done:
            self._verified_bytes(i)
        return done

    def read(self, index: int) -> dict[str, Any]:
        """The stored chunk ``index`` (same keys, dtypes and values as written).

        Raises
        ------
        StoreError
            Missing file, unreadable file, bytes that differ from the SHA-256 recorded when it was
            written, a malformed file, or a chunk of another specification or index.
        """
        import pyarrow as pa
        import pyarrow.parquet as pq

        path = self.path(index)
        data = self._verified_bytes(index)
        try:
            chunk, meta = table_chunk(pq.read_table(pa.BufferReader(data)))
        except (OSError, ValueError, KeyError, TypeError, AttributeError, IndexError,
                pa.ArrowException) as exc:
            raise StoreError(f"store: chunk {index} ({path}) is malformed "
                             f"({' '.join(f'{type(exc).__name__}: {exc}'.split())[:200]})") from None
        if meta.get("spec_sha256") != self.spec_sha256 or meta.get("index") != int(index):
            raise StoreError(
                f"store: {path} belongs to another campaign or chunk (spec {meta.get('spec_sha256')}, "
                f"index {meta.get('index')}; expected {self.spec_sha256}, {index})"
            )
        return chunk

    @property
    def complete(self) -> bool:
        """Whether :meth:`mark_complete` was called (the run that wrote it finished)."""
        return bool(self.manifest.get("complete"))

    def mark_complete(self) -> None:
        """Record in the manifest that the run finished (a later fresh run may replace it)."""
        self.manifest["complete"] = True
        atomic_write(self.folder / MANIFEST, json.dumps(self.manifest, indent=1, allow_nan=True).encode())

    def read_all(self, total: int | None = None) -> list[dict[str, Any]]:
        """Every chunk ``0 .. total-1`` in index order (``StoreError`` if one is missing)."""
        missing = self.missing(total)
        if missing:
            raise StoreError(f"store: {self.folder} lacks chunks {missing[:10]} of {total or self.chunks}")
        n = self.chunks if total is None else total
        return [self.read(i) for i in range(int(n))]  # type: ignore[arg-type]


def cached(store: ChunkStore | None, index: int, key: np.ndarray,
           compute: Any) -> dict[str, Any]:
    """Chunk ``index`` of a sequential computation: read back if stored, else computed and stored.

    For searches whose next batch depends on the previous results (falsification: corners,
    Sobol, differential evolution): replaying the search with the stored results of its first
    batches reproduces exactly the candidates it proposed, so a resumed search continues with the
    same candidates and ends with the same results. ``key`` (the batch's candidates, rows) is
    stored with the result and must match bit for bit when read back.

    Raises
    ------
    StoreError
        The stored chunk was computed for other candidates (the search did not replay: the code
        or the specification changed).
    """
    key = np.asarray(key)
    if store is None:
        return dict(compute())
    if store.has(index):
        chunk = store.read(index)
        old = chunk["key"]
        if old.shape != key.shape or old.dtype != key.dtype or old.tobytes() != key.tobytes():
            raise StoreError(f"resume: chunk {index} of {store.folder} was computed for other candidates "
                             "(the search does not replay; was hmhs changed?)")
        return chunk["value"]
    value = dict(compute())
    store.write(index, {"key": key, "value": value})
    return value


def lock_folder(folder: str | os.PathLike[str]) -> int:
    """Hold an exclusive lock (``flock``) on ``folder/.lock`` (never through a link); return its
    descriptor. The store and the application layer's output folders use this one lock.

    Raises
    ------
    StoreError
        Another running process holds it (two commands writing one folder), or it cannot be
        created.
    """
    import fcntl

    try:
        fd = os.open(Path(folder) / ".lock", os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0), 0o644)
    except OSError as exc:
        raise StoreError(f"out: cannot write {str(folder)!r} ({_why(exc)})") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        raise StoreError(f"out: {str(folder)!r} is being written by another running process") from None
    return fd


def open_store(
    folder: str | os.PathLike[str],
    spec: Any,
    *,
    kind: str,
    chunks: int | None = None,
    resume: bool = False,
    replace: bool = False,
) -> ChunkStore:
    """Create a chunk store for ``spec`` in ``folder``, or reopen one to resume it.

    Parameters
    ----------
    folder : path
        Created if absent. A folder that already holds a store is refused unless ``resume``.
    spec : specification object or record
        Anything :func:`spec_record` accepts; compared field by field when resuming.
    kind : str
        What writes the store (``"evaluate"``, ``"falsify"``; also compared when resuming).
    chunks : int, optional
        Number of chunks of the campaign (known for Monte Carlo, not for a search).
    resume : bool
        Reopen an existing store (its chunks are kept); a fresh folder is created as usual.
    replace : bool
        Without ``resume``: delete an existing store's chunks and start afresh.

    Raises
    ------
    StoreError
        The folder cannot be written, holds a store and ``resume`` is False, holds a store of
        another specification (the first differing field is named), or is locked by a running
        process.
    """
    target = check_folder(folder)
    record = spec_record(spec)
    manifest_path = target / MANIFEST
    lock_fd = lock_folder(target)
    try:
        for entry in os.scandir(target):  # leftovers of a writer that died mid-write
            if entry.name.startswith(".") and entry.name.endswith(".tmp"):
                os.unlink(entry.path)
        given = {"format": FORMAT, "kind": kind, "spec": record, "spec_sha256": spec_hash(record),
                 "chunks": None if chunks is None else int(chunks)}
        if os.path.lexists(manifest_path):
            stored = read_manifest(target)
            if resume:
                _check_same(target, stored, given)
                store = ChunkStore(target, stored, lock_fd)
                store.verify()  # a changed chunk: refused before any work
                return store
            if not replace:
                raise StoreError(
                    f"out: {str(target)!r} already holds the chunks of a {stored.get('kind', '?')} run "
                    "(resume it, or choose another folder)"
                )
            for entry in os.scandir(target):
                if _CHUNK.match(entry.name) or _SIDECAR.match(entry.name):
                    os.unlink(entry.path)
            manifest_path.unlink()
        if any(_CHUNK.match(e.name) for e in os.scandir(target)):
            raise StoreError(f"out: {str(target)!r} holds chunk files but no {MANIFEST}")
        atomic_write(manifest_path, json.dumps(given, indent=1, allow_nan=True).encode())
        return ChunkStore(target, given, lock_fd)
    except BaseException:
        os.close(lock_fd)
        raise


def read_manifest(folder: str | os.PathLike[str]) -> dict[str, Any]:
    """The checked ``manifest.json`` of a store folder.

    Raises
    ------
    StoreError
        Unreadable, not JSON, not of the expected shape, or a specification record that does not
        hash to its recorded ``spec_sha256`` (the manifest was altered): one line.
    """
    path = Path(folder) / MANIFEST
    try:
        stored = json.loads(safeio.read_regular(path, limit=64 << 20, field="store", error=StoreError))
    except (ValueError, RecursionError) as exc:
        raise StoreError(f"store: cannot read {path} ({' '.join(str(exc).split())[:120]})") from None
    shape = {"format": str, "kind": str, "spec_sha256": str}
    bad = [k for k, t in shape.items() if not isinstance(stored, dict) or not isinstance(stored.get(k), t)]
    if not bad and "spec" not in stored:
        bad = ["spec"]
    if not bad and not (stored.get("chunks") is None or (isinstance(stored["chunks"], int)
                                                         and not isinstance(stored["chunks"], bool))):
        bad = ["chunks"]
    if bad:
        raise StoreError(f"store: {path} is malformed (field {bad[0]!r} missing or of the wrong type)")
    if stored["format"] == FORMAT and spec_hash(stored["spec"]) != stored["spec_sha256"]:
        raise StoreError(f"store: {path} was altered: its specification does not match its recorded "
                         "SHA-256")
    return stored


def _check_same(target: Path, stored: Mapping[str, Any], given: Mapping[str, Any]) -> None:
    if stored.get("format") != FORMAT:
        raise StoreError(f"resume: {target / MANIFEST} has format {stored.get('format')!r}, "
                         f"this hmhs reads {FORMAT!r}")
    for key in ("kind", "chunks"):
        if stored.get(key) != given[key]:
            raise StoreError(f"resume: {str(target)!r} was written for another specification: "
                             f"{key} is {stored.get(key)!r} there, {given[key]!r} here")
    diff = first_difference(stored["spec"], given["spec"])
    if diff is not None:
        where, a, b = diff
        raise StoreError(f"resume: {str(target)!r} was written for another specification: "
                         f"{where} is {_short(a)} there, {_short(b)} here")


def _short(value: Any, limit: int = 60) -> str:
    text = json.dumps(value, allow_nan=True) if not isinstance(value, str) else repr(value)
    if isinstance(value, float) and math.isfinite(value):
        text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


__all__ = [
    "FORMAT",
    "ChunkStore",
    "atomic_write",
    "cached",
    "check_folder",
    "chunk_table",
    "first_difference",
    "open_store",
    "read_manifest",
    "spec_hash",
    "spec_record",
    "table_chunk",
]
