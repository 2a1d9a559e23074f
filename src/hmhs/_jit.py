"""``njit`` with an on-disk cache that any edit of a kernel module invalidates.

numba keys a cached function by its own source file only (modification time and size, plus the
function's bytecode). A cached kernel that calls a kernel of another module therefore keeps the
old compiled callee after that other module changes: a stale supervisor kernel runs silently
(found twice in this project: plans -> kinematics, sumo -> plans). Here every cached hmhs kernel
is stored under a directory named by a hash of the sources of all hmhs modules that define
kernels, so changing any of them starts a fresh cache for all of them. The directory lies under
``NUMBA_CACHE_DIR`` when set, else under the user cache (``$XDG_CACHE_HOME`` or ``~/.cache``);
where it cannot be written numba falls back to its usual ``__pycache__`` locations. Directories
of other sources not used for ``_PRUNE_DAYS`` days are removed.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numba
from numba.core import config

_ROOT = Path(__file__).resolve().parent
_PRUNE_DAYS = 14


def kernel_sources_hash(root: Path = _ROOT) -> str:
    """Hash (16 hex digits) of every ``.py`` file under ``root`` that mentions ``njit``."""
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        data = path.read_bytes()
        if b"njit" in data:
            h.update(path.relative_to(root).as_posix().encode())
            h.update(b"\0")
            h.update(data)
    return h.hexdigest()[:16]


@functools.cache
def cache_dir() -> str:
    """The cache directory of hmhs's kernels for the sources installed now."""
    base = os.environ.get("NUMBA_CACHE_DIR")
    if not base:
        user = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        base = os.path.join(user, "hmhs", "numba")
    here = os.path.join(base, f"hmhs-{kernel_sources_hash()}")
    _prune(Path(base), Path(here))
    return here


def _prune(base: Path, keep: Path) -> None:
    """Remove cache directories of other hmhs sources unused for ``_PRUNE_DAYS`` days (another
    checkout in use keeps touching its own, so it is never removed)."""
    import shutil
    import time

    with contextlib.suppress(OSError):
        limit = time.time() - _PRUNE_DAYS * 86400
        for d in base.glob("hmhs-*"):
            if d != keep and d.is_dir() and max(
                    (p.stat().st_mtime for p in d.rglob("*")), default=d.stat().st_mtime) < limit:
                shutil.rmtree(d, ignore_errors=True)


@contextlib.contextmanager
def _cache_dir_set() -> Iterator[None]:
    # numba picks a function's cache locator when the dispatcher is created, from the global
    # config: set it only for that moment so the caller's other numba code is unaffected
    old = config.CACHE_DIR
    config.CACHE_DIR = cache_dir()
    try:
        yield
    finally:
        config.CACHE_DIR = old


def njit(*args: Any, **kwargs: Any) -> Any:
    """``numba.njit``; with ``cache=True`` the cache lives in :func:`cache_dir`."""
    if not kwargs.get("cache"):
        return numba.njit(*args, **kwargs)
    if len(args) == 1 and callable(args[0]):  # @njit(cache=True) is the other form
        with _cache_dir_set():
            return numba.njit(args[0], **kwargs)
    decorator = numba.njit(*args, **kwargs)

    def apply(fn: Callable[..., Any]) -> Any:
        with _cache_dir_set():
            return decorator(fn)

    return apply
