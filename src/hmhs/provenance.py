"""Provenance of a run: what produced an output folder (a dict; the app layer writes it).

:func:`collect` returns a JSON-ready record of the code (hmhs version, git commit and whether the
work tree had changes, when hmhs runs from a git checkout), the full parameters and seeds, the
command line, Python and the versions of the packages that decide the numbers, the machine, and
the start and end times (UTC, ISO 8601). It reads and runs nothing that changes state (``git
rev-parse`` / ``git status`` in hmhs's own checkout, with a timeout) and never writes a file:
``hmhs.app.runs.write_provenance`` writes it as ``provenance.json`` in every output folder
(``hmhs report`` shows it).

Examples
--------
>>> rec = collect("evaluate", {"episodes": 10, "seed": 3}, seeds={"campaign": 3})
>>> rec["hmhs"]["version"] == __import__("hmhs").__version__, rec["parameters"]["seed"]
(True, 3)
>>> sorted(rec)[:4]
['argv', 'command', 'ended', 'format']
"""

from __future__ import annotations

import datetime as _dt
import functools
import os
import platform
import socket
import subprocess
import sys
from collections.abc import Mapping
from importlib import metadata
from pathlib import Path
from typing import Any

FORMAT = "hmhs-provenance/1"

#: Packages whose versions can change the numbers or the files of a run.
KEY_PACKAGES: tuple[str, ...] = (
    "numpy", "scipy", "numba", "llvmlite", "dask", "distributed", "pyarrow", "pydantic", "typer",
    "matplotlib", "networkx", "rich",
)


def now() -> str:
    """The current time, UTC, ISO 8601 with microseconds (``2026-12-16T16:50:00.123456+00:00``)."""
    return _dt.datetime.now(_dt.UTC).isoformat()


def _git(args: list[str], cwd: Path) -> str | None:
    try:
        done = subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip() if done.returncode == 0 else None


@functools.lru_cache(maxsize=1)
def code_version() -> dict[str, Any]:
    """hmhs version, and the git commit of hmhs's own checkout (None when not run from one).

    ``dirty`` is True when tracked files differ from the commit (the numbers may then not be
    reproducible from the commit alone). A git repository that merely contains an installed copy
    of hmhs is not taken for its checkout: its top level must hold this very ``src/hmhs``.
    """
    import hmhs

    package = Path(hmhs.__file__).resolve().parent
    out: dict[str, Any] = {"version": hmhs.__version__, "commit": None, "dirty": None,
                           "source": str(package)}
    top = _git(["rev-parse", "--show-toplevel"], package)
    if top and (Path(top) / "src" / "hmhs").resolve() == package:
        out["commit"] = _git(["rev-parse", "HEAD"], package)
        status = _git(["status", "--porcelain", "--untracked-files=no"], package)
        out["dirty"] = None if status is None else bool(status)
    return out


def package_versions(names: tuple[str, ...] = KEY_PACKAGES) -> dict[str, str | None]:
    """Installed versions (``importlib.metadata``; None when absent), without importing them."""
    out: dict[str, str | None] = {}
    for name in names:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def machine() -> dict[str, Any]:
    """Host name, OS, CPU and memory of this machine."""
    mem = None
    try:
        mem = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        pass
    return {
        "hostname": socket.gethostname(),
        "system": platform.system(),
        "release": platform.release(),
        "machine": platform.machine(),
        "processor": platform.processor() or None,
        "cpu_count": os.cpu_count(),
        "memory_bytes": mem,
        "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
    }


def collect(
    command: str,
    parameters: Any = None,
    *,
    seeds: Any = None,
    started: str | None = None,
    ended: str | None = None,
    argv: list[str] | None = None,
    extra: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The provenance record of a run (JSON-ready dict).

    Parameters
    ----------
    command : str
        What ran (``"evaluate"``, ``"falsify"``, ``"run intersection"``, ``"sumo"``, ...).
    parameters : specification or mapping
        The full parameters (dataclasses, ``to_dict()`` objects and containers are recorded
        field by field, :func:`hmhs.campaign.store.spec_record`).
    seeds : any JSON-ready value, optional
        Every seed the run used (campaign seed, chunk seeds, search seeds).
    started, ended : str, optional
        ISO 8601 times (:func:`now`); ``started`` defaults to now, ``ended`` stays None for a
        run in progress.
    argv : list of str, optional
        The command line (default ``sys.argv``).
    extra : mapping, optional
        More entries (status, outputs, ...), added at the top level.

    Returns
    -------
    dict
        ``format``, ``command``, ``argv``, ``hmhs`` (version, commit, dirty, source),
        ``parameters``, ``seeds``, ``python`` (version, implementation, executable),
        ``packages``, ``machine``, ``started``, ``ended``, and ``extra``'s entries.
    """
    from hmhs.campaign.store import spec_record

    record = {
        "format": FORMAT,
        "command": command,
        "argv": list(sys.argv if argv is None else argv),
        "hmhs": dict(code_version()),
        "parameters": spec_record(parameters, strict=False),
        "seeds": spec_record(seeds, strict=False),
        "python": {"version": platform.python_version(),
                   "implementation": platform.python_implementation(),
                   "executable": sys.executable},
        "packages": package_versions(),
        "machine": machine(),
        "started": started or now(),
        "ended": ended,
    }
    record.update(dict(extra or {}))
    return record


__all__ = ["FORMAT", "KEY_PACKAGES", "code_version", "collect", "machine", "now", "package_versions"]
