"""The one way hmhs writes a file, and the one way it reads a file it did not necessarily write.

:func:`atomic_write` writes ``data`` to a new temporary file in the target's folder (created with
``O_CREAT | O_EXCL | O_NOFOLLOW``, a random name: nothing planted there is followed or reused),
flushes and ``fsync``-s it, then ``os.replace``-s it onto the target and ``fsync``-s the folder.
``rename`` replaces the directory entry, never what a symbolic link points to, and an existing
target that is a symbolic link, a FIFO, a device or a folder is refused before anything is
written: no file outside the folder is ever created or changed, and a reader sees the old file
or the new one, never a truncated one (a full disk leaves the old file and no temporary).

:func:`read_regular` reads a file only if it is a regular file (not a symbolic link, FIFO,
device or folder; checked with ``lstat`` and again on the open descriptor, opened with
``O_NOFOLLOW | O_NONBLOCK`` so a FIFO swapped in cannot block) of at most ``limit`` bytes.

Both raise one-line :class:`hmhs.errors.HmhsError` subclasses naming the field and the path.
Every file the product writes goes through :func:`atomic_write` (the chunk store, the output
files of the commands, through :mod:`hmhs.app.output`).

Examples
--------
>>> import os, tempfile, pathlib
>>> d = pathlib.Path(tempfile.mkdtemp())
>>> atomic_write(d / "a.txt", b"one\\n").read_bytes()
b'one\\n'
>>> read_regular(d / "a.txt", limit=100)
b'one\\n'
>>> os.symlink(d / "elsewhere", d / "link.txt")
>>> atomic_write(d / "link.txt", b"x")
Traceback (most recent call last):
...
hmhs.errors.StoreError: out: refusing to write ... it is a symbolic link
>>> (d / "elsewhere").exists()
False
"""

from __future__ import annotations

import os
import secrets
import stat
from collections.abc import Callable
from pathlib import Path

from hmhs.errors import ConfigError, HmhsError, StoreError


def _why(exc: OSError) -> str:
    return exc.strerror or type(exc).__name__


def _kind(mode: int) -> str:
    if stat.S_ISLNK(mode):
        return "a symbolic link"
    if stat.S_ISDIR(mode):
        return "a folder"
    if stat.S_ISFIFO(mode):
        return "a FIFO"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def check_target(path: str | os.PathLike[str], field: str = "out",
                 error: type[HmhsError] = StoreError) -> Path:
    """Refuse ``path`` as a write target if it exists and is not a regular file (one line)."""
    target = Path(path)
    try:
        st = os.lstat(target)
    except FileNotFoundError:
        return target
    except OSError as exc:
        raise error(f"{field}: cannot write {str(target)!r} ({_why(exc)})") from None
    if not stat.S_ISREG(st.st_mode):
        raise error(f"{field}: refusing to write {str(target)!r}: it is {_kind(st.st_mode)}")
    return target


def write_all(fd: int, data: bytes | memoryview) -> None:
    """Write all of ``data`` to the descriptor ``fd`` (the one place bytes reach the disk)."""
    view = memoryview(data)
    while view:
        n = os.write(fd, view)
        view = view[n:]


def atomic_write(path: str | os.PathLike[str], data: bytes | str, *, field: str = "out",
                 error: type[HmhsError] = StoreError,
                 writer: Callable[[int, bytes], None] | None = None) -> Path:
    """Write ``data`` (str: UTF-8) to ``path`` atomically, never through a link (module docstring).

    Raises
    ------
    StoreError (or ``error``)
        The target is a symbolic link or not a regular file, the folder is not writable, the disk
        is full: ``"<field>: ..."``, one line; the old file (if any) is left as it was.
    """
    target = check_target(path, field, error)
    raw = data.encode("utf-8") if isinstance(data, str) else bytes(data)
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
    tmp: Path | None = None
    try:
        for _ in range(16):  # a name taken by someone else: draw another one
            candidate = target.with_name(f".{target.name}.{secrets.token_hex(6)}.tmp")
            try:
                fd = os.open(candidate, flags, 0o644)
            except FileExistsError:
                continue
            tmp = candidate
            break
        else:
            raise FileExistsError(f"no free temporary name next to {target}")
        try:
            (writer or write_all)(fd, raw)
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, target)
        tmp = None
        _fsync_dir(target.parent)
    except BaseException as exc:  # also Ctrl-C mid-write: no temporary is left behind
        if tmp is not None:
            try:
                tmp.unlink(missing_ok=True)
            except OSError:
                pass
        if isinstance(exc, OSError):
            raise error(f"{field}: cannot write {str(target)!r} ({_why(exc)})") from None
        raise
    return target


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder if str(folder) else ".", os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def read_regular(path: str | os.PathLike[str], *, limit: int, field: str = "file",
                 error: type[HmhsError] = ConfigError, follow: bool = False,
                 what: str | None = None) -> bytes:
    """The bytes of the regular file ``path`` (at most ``limit`` bytes; module docstring).

    ``follow``: a symbolic link to a regular file is read (a file the user names, e.g. a scenario
    file); otherwise a link is refused (files found in a folder, e.g. a report's inputs).

    Raises
    ------
    ConfigError (or ``error``)
        ``"<field>: cannot read <what> (<why>)"``: missing, a symbolic link, a FIFO, device or
        folder, larger than ``limit``, unreadable.
    """
    p = Path(path)
    name = repr(str(p)) if what is None else what

    def fail(why: str) -> HmhsError:
        return error(f"{field}: cannot read {name} ({why})")

    try:
        st = os.stat(p) if follow else os.lstat(p)
    except OSError as exc:
        raise fail(_why(exc)) from None
    if not stat.S_ISREG(st.st_mode):
        raise fail(f"it is {_kind(st.st_mode)}, not a regular file")
    if st.st_size > limit:
        raise fail(f"{st.st_size} bytes, over the cap of {limit} bytes")
    flags = os.O_RDONLY | (0 if follow else getattr(os, "O_NOFOLLOW", 0)) | getattr(os, "O_NONBLOCK", 0) | \
        getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(p, flags)
    except OSError as exc:
        raise fail(_why(exc)) from None
    try:
        fst = os.fstat(fd)
        if not stat.S_ISREG(fst.st_mode) or (fst.st_dev, fst.st_ino) != (st.st_dev, st.st_ino):
            raise fail("it changed while it was opened")
        chunks, left = [], limit + 1
        while left > 0:
            b = os.read(fd, min(left, 1 << 20))
            if not b:
                break
            chunks.append(b)
            left -= len(b)
    except OSError as exc:
        raise fail(_why(exc)) from None
    finally:
        os.close(fd)
    data = b"".join(chunks)
    if len(data) > limit:
        raise fail(f"over the cap of {limit} bytes")
    return data


__all__ = ["atomic_write", "check_target", "read_regular", "write_all"]
