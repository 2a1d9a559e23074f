"""Output folders of the commands: provenance.json, resumable chunk stores, clean interruption.

- :func:`recorded` decorates a command body; the body calls :func:`record_run` once its output
  folder is checked. ``provenance.json`` (:func:`hmhs.provenance.collect`) is written then, with
  ``status: running``, and again at the end with ``completed``, ``interrupted`` or ``failed`` and
  the end time. A resumed run keeps the earlier attempts under ``attempts``.
- While a decorated body runs, SIGINT and SIGTERM raise ``KeyboardInterrupt`` in the main thread
  (:func:`stop_on_signals`), even when the process started with SIGINT ignored. That is what a
  non-interactive shell does to a background job (``cmd &`` in a script): CPython then leaves
  SIGINT ignored, and a run that seemed to ignore Ctrl-C for > 40 s was that, not a
  blocking kernel: with Python's default handler, an in-process campaign stops in about 1 s.
- :func:`open_chunks` opens the chunk store of a campaign in ``OUT/chunks`` (``--resume``
  reopens it; a finished store is replaced by a fresh run, an interrupted one is never silently
  discarded). A :class:`hmhs.campaign.runner.CampaignInterrupted` leaving a body is reported as
  one line on stderr saying how to resume, and the process exits with status 130.
"""

from __future__ import annotations

import contextlib
import contextvars
import functools
import json
import os
import shlex
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from hmhs.errors import StoreError

PROVENANCE = "provenance.json"
CHUNKS = "chunks"


def lock_folder(folder: Path) -> int:
    """Hold an exclusive lock on ``folder/.lock`` (``hmhs.campaign.store.lock_folder``, the one
    lock of output folders and chunk stores); return its descriptor."""
    from hmhs.campaign.store import lock_folder as lock

    return lock(folder)


def write_provenance(folder: str | Path, record: dict[str, Any]) -> Path:
    """Write ``record`` as ``folder/provenance.json`` atomically (temp file, fsync, rename)."""
    from hmhs.app.output import json_text
    from hmhs.campaign.store import atomic_write

    text = json_text(record, indent=1, default=str)  # objects of the record (specs) as text
    return atomic_write(Path(folder) / PROVENANCE, (text + "\n").encode())


def read_provenance(folder: str | Path) -> dict[str, Any] | None:
    """The ``provenance.json`` of ``folder`` (None if absent or unreadable)."""
    try:
        return json.loads((Path(folder) / PROVENANCE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


class _Run:
    def __init__(self, command: str) -> None:
        self.command = command
        self.folder: Path | None = None
        self.record: dict[str, Any] | None = None
        self.stores: list[Path] = []  # chunk stores opened by the body (open_chunks)
        self.lock_fd: int | None = None  # the output folder's lock, held until finish()

    def start(self, folder: Path, parameters: Any, seeds: Any, extra: dict[str, Any],
              resume: bool) -> dict[str, Any]:
        from hmhs.provenance import collect

        if self.lock_fd is None:  # every write of the command, the last included, inside it
            self.lock_fd = lock_folder(folder)
        previous = read_provenance(folder) if resume else None
        record = collect(self.command, parameters, seeds=seeds, extra={"status": "running", **extra})
        if previous is not None:
            attempts = list(previous.pop("attempts", []))
            attempts.append({k: previous.get(k) for k in ("started", "ended", "status", "argv", "hmhs")})
            record["attempts"] = attempts
        self.folder, self.record = folder, record
        write_provenance(folder, record)
        return record

    def finish(self, status: str, error: BaseException | None = None) -> None:
        from hmhs.provenance import now

        if self.record is None or self.folder is None:
            return
        self.record["status"] = status
        self.record["ended"] = now()
        if error is not None:
            self.record["error"] = " ".join(f"{type(error).__name__}: {error}".split())
        try:
            write_provenance(self.folder, self.record)
        except StoreError:
            if error is None:
                raise  # a failure of its own; otherwise keep the error that ended the run


_current: contextvars.ContextVar[_Run | None] = contextvars.ContextVar("hmhs_run", default=None)


def record_run(folder: str | Path, parameters: Any, *, seeds: Any = None, resume: bool = False,
               **extra: Any) -> dict[str, Any]:
    """Write ``provenance.json`` in the checked output ``folder`` of the running command.

    Call it from a body decorated with :func:`recorded`, after the folder check and before the
    work; the decorator completes the record at the end. Returns the record (the body may add
    entries, e.g. ``record["outputs"]``; they are written at the end). Outside a decorated body
    the record is written once, as it is.
    """
    run = _current.get()
    if run is None:
        from hmhs.provenance import collect

        record = collect("python", parameters, seeds=seeds, extra=extra)
        write_provenance(folder, record)
        return record
    return run.start(Path(folder), parameters, seeds, extra, resume)


@contextmanager
def stop_on_signals() -> Iterator[None]:
    """SIGINT and SIGTERM raise ``KeyboardInterrupt`` (main thread only; restored on exit).

    Each also asks a campaign to stop (:func:`hmhs.campaign.runner.request_stop`): the
    ``KeyboardInterrupt`` alone can be swallowed by numba while it compiles a kernel.
    """
    from hmhs.campaign.runner import clear_stop, request_stop

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def _raise(signum: int, frame: Any) -> None:
        request_stop()
        raise KeyboardInterrupt

    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    signal.signal(signal.SIGINT, _raise)
    signal.signal(signal.SIGTERM, _raise)
    try:
        yield
    finally:
        for s, handler in old.items():
            signal.signal(s, handler if handler is not None else signal.SIG_DFL)
        clear_stop()


def _total_chunks(stores: list[Path]) -> int | None:
    """Chunks the interrupted run's stores were opened for (their manifests), if all say."""
    from hmhs.campaign.store import read_manifest
    from hmhs.errors import StoreError

    try:
        counts = [read_manifest(p).get("chunks") for p in stores]
    except StoreError:
        return None
    return sum(counts) if counts and all(isinstance(c, int) for c in counts) else None


def resume_command(argv: list[str] | None = None) -> str:
    """The command line that resumes this one (``--resume`` added once)."""
    args = list(sys.argv[1:] if argv is None else argv)
    if "--resume" not in args:
        args.append("--resume")
    return shlex.join(["hmhs", *args])


def recorded(command: str, *, interruptible: bool = True) -> Callable[[Callable[..., Any]],
                                                                      Callable[..., Any]]:
    """Decorate a command body: provenance at start and end, Ctrl-C/SIGTERM as a clean stop.

    A ``CampaignInterrupted`` leaving the body prints one line on stderr (chunks stored, the
    command that resumes) and exits with status 130.
    """

    def deco(fn: Callable[..., Any]) -> Callable[..., Any]:
        @functools.wraps(fn)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            from hmhs.campaign.runner import CampaignInterrupted

            run = _Run(command)
            token = _current.set(run)
            try:
                with stop_on_signals() if interruptible else contextlib.nullcontext():
                    result = fn(*args, **kwargs)
            except CampaignInterrupted as exc:
                run.finish("interrupted", exc)
                hint = f"; resume with: {resume_command()}" if exc.folder is not None else ""
                print(f"{exc}{hint}", file=sys.stderr, flush=True)
                raise SystemExit(130) from None
            except KeyboardInterrupt as exc:
                run.finish("interrupted", exc)
                if not run.stores:
                    raise
                stored = sum(len(list(p.glob("chunk-*.parquet.sha256"))) for p in run.stores)
                where = run.folder if run.folder is not None else run.stores[0]
                total = _total_chunks(run.stores)
                of = "" if total is None else f" of {total}"
                print(f"interrupted: {stored}{of} chunks stored in {where}; resume with: {resume_command()}",
                      file=sys.stderr, flush=True)
                raise SystemExit(130) from None
            except BaseException as exc:
                run.finish("failed", exc)
                raise
            else:
                run.finish("completed")
                return result
            finally:
                _current.reset(token)
                if run.lock_fd is not None:
                    os.close(run.lock_fd)

        return wrapper

    return deco


#: Files a finished run leaves besides its ``outputs`` (``hmhs report`` writes the page later).
STALE = ("metrics.json", "table.md", "falsification.json", "summary.json", "report.html")


def clear_outputs(folder: Path) -> list[str]:
    """Remove the result files of an earlier run from ``folder`` (a run replacing it whole):
    the ``outputs`` its ``provenance.json`` lists and :data:`STALE`; chunk stores are replaced by
    :func:`open_chunks`. Only plain names directly in the folder; returns the names removed."""
    previous = read_provenance(folder) or {}
    listed = previous.get("outputs") if isinstance(previous, dict) else None
    names = {n for n in (listed if isinstance(listed, list) else []) if isinstance(n, str)} | set(STALE)
    removed = []
    for n in sorted(names):
        if "/" in n or n in ("", ".", "..", PROVENANCE) or n.endswith("/"):
            continue
        try:
            os.unlink(folder / n)  # a link is removed, never what it points to
            removed.append(n)
        except FileNotFoundError:
            pass
        except OSError as exc:
            raise StoreError(f"out: cannot remove {str(folder / n)!r} of the earlier run "
                             f"({exc.strerror or type(exc).__name__})") from None
    return removed


def open_chunks(folder: Path, spec: Any, *, kind: str, chunks: int | None, resume: bool,
                name: str | None = None, overwrite: bool = False) -> Any:
    """The chunk store of a campaign in ``folder/chunks[/name]`` (checked before any work).

    Without ``resume``: a store left complete by an earlier run of the same specification is
    replaced whole (its result files too, :func:`clear_outputs`: nothing stale is left beside the
    new chunks); of another specification it is refused unless ``overwrite`` (a smaller run never
    deletes a finished one unasked); an interrupted one is refused (``StoreError``: resume it
    with ``--resume`` or choose another ``--out``). With ``resume``: a store of another
    specification is refused naming the differing field.
    """
    from hmhs.campaign.store import MANIFEST, first_difference, open_store, spec_record

    target = folder / CHUNKS if name is None else folder / CHUNKS / name
    replace = False
    if not resume and os.path.lexists(target / MANIFEST):
        try:
            stored = json.loads((target / MANIFEST).read_text(encoding="utf-8"))
        except (OSError, ValueError, RecursionError):
            stored = {}
        if not isinstance(stored, dict):
            stored = {}
        if not stored.get("complete"):
            done = len(list(target.glob("chunk-*.parquet.sha256")))
            total = stored.get("chunks")
            raise StoreError(
                f"--out: {str(folder)!r} holds an interrupted {kind} run ({done}"
                f"{'' if total is None else f' of {total}'} chunks stored): continue it with --resume, "
                "or choose another --out"
            )
        diff = first_difference(stored.get("spec"), spec_record(spec))
        if diff is not None and not overwrite:
            where, old, new = diff
            raise StoreError(
                f"--out: {str(folder)!r} holds a finished {kind} run of another specification "
                f"({where} is {_brief(old)} there, {_brief(new)} here): choose another --out, or add "
                "--overwrite to replace it"
            )
        clear_outputs(folder)
        replace = True
    store = open_store(target, spec, kind=kind, chunks=chunks, resume=resume, replace=replace)
    run = _current.get()
    if run is not None:
        run.stores.append(store.folder)
    return store


def _brief(value: Any, limit: int = 40) -> str:
    text = json.dumps(value, allow_nan=True, default=str)
    return text if len(text) <= limit else text[: limit - 3] + "..."


__all__ = [
    "CHUNKS",
    "STALE",
    "clear_outputs",
    "PROVENANCE",
    "open_chunks",
    "read_provenance",
    "record_run",
    "recorded",
    "resume_command",
    "stop_on_signals",
    "write_provenance",
]
