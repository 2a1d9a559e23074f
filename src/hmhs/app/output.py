"""Output of the commands: the one path check every command runs before any work, and writers.

A command that writes files calls :func:`output_folder` (a folder: ``--out``) or
:func:`output_file` (one file: ``hmhs init``) right after its arguments are validated and before
it simulates anything, so a bad path costs nothing and is reported as one line
(``ConfigError``: the CLI prints it and exits 2). Every file is then written by
:func:`write_file` (atomic, never through a symbolic link: :mod:`hmhs.safeio`), figures by
:func:`save_figure`; every JSON text of a result file is :func:`json_text` (one rule: NaN and
inf as null, NumPy values as numbers and lists).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

from hmhs.errors import ConfigError, field_error


def jsonable(o: Any, default: Any = None) -> Any:
    """``o`` as plain JSON values: NaN and inf become None (JSON has no such numbers), NumPy
    scalars and arrays numbers and lists, keys strings, paths strings; anything else goes to
    ``default`` (None: a ``TypeError`` naming its type)."""
    import math

    import numpy as np

    if isinstance(o, dict):
        return {str(k): jsonable(v, default) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [jsonable(v, default) for v in o]
    if isinstance(o, np.ndarray):
        return jsonable(o.tolist(), default)
    if isinstance(o, (bool, np.bool_)):
        return bool(o)
    if isinstance(o, (int, np.integer)):
        return int(o)
    if isinstance(o, (float, np.floating)):
        return float(o) if math.isfinite(o) else None
    if o is None or isinstance(o, str):
        return o
    if isinstance(o, Path):
        return str(o)
    if default is None:
        raise TypeError(f"not JSON: {type(o).__name__}")
    return jsonable(default(o), None)


def json_text(data: Any, *, indent: int | None = 2, default: Any = None) -> str:
    """The one JSON encoding of the product's result files (:func:`jsonable`, then ``json``).

    Examples
    --------
    >>> import numpy as np
    >>> json_text({"rate": np.float64("nan"), "n": np.int64(3), "ci": np.array([0.0, 0.5])},
    ...           indent=None)
    '{"rate": null, "n": 3, "ci": [0.0, 0.5]}'
    """
    import json

    return json.dumps(jsonable(data, default), indent=indent, allow_nan=False)

#: Pseudo file systems: writable-looking, but no place for results (``/proc/x`` exists as a
#: kernel interface, writes there fail late or do something else).
PSEUDO_ROOTS: tuple[str, ...] = ("/proc", "/sys", "/dev")


def _pseudo(path: Path) -> bool:
    text = str(path)
    return any(text == root or text.startswith(root + "/") for root in PSEUDO_ROOTS)


def _why(exc: OSError) -> str:
    return exc.strerror or type(exc).__name__


def output_folder(path: str | os.PathLike[str], option: str = "--out") -> Path:
    """Check (and create) the output folder ``path``; return it.

    The folder may exist (files in it are overwritten) or not (it is created with its parents).
    Refused: an existing file, a path below a file, a folder under /proc, /sys or /dev, a folder
    this process cannot create or write into (checked by creating and removing a probe file).

    Raises
    ------
    ConfigError
        ``"<option>: <why> (got '<path>')"``, one line.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> base = pathlib.Path(tempfile.mkdtemp())
    >>> output_folder(base / "new" / "run").is_dir()
    True
    >>> (base / "f").write_text("x")
    1
    >>> output_folder(base / "f" / "sub")
    Traceback (most recent call last):
    ...
    hmhs.errors.ConfigError: --out: ... is a file, not a folder ...
    """
    if path is None or str(path).strip() == "":
        raise field_error(ConfigError, option, "must name an output folder", path)
    folder = Path(path).expanduser()
    resolved = folder.resolve()
    if _pseudo(resolved):
        raise field_error(ConfigError, option, "must not be under /proc, /sys or /dev", str(folder))
    for parent in (resolved, *resolved.parents):
        if parent.exists() and not parent.is_dir():
            raise field_error(ConfigError, option, f"{str(parent)!r} is a file, not a folder",
                              str(folder))
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".hmhs-write-check-"):
            pass
    except OSError as exc:
        raise field_error(ConfigError, option, f"cannot write to this folder ({_why(exc)})",
                          str(folder)) from None
    return folder


def output_file(path: str | os.PathLike[str], option: str = "path", *, force: bool = False) -> Path:
    """Check that the file ``path`` can be written (its folder is created); return it.

    Raises
    ------
    ConfigError
        An existing file without ``force``, a folder, a path under /proc, /sys or /dev, or a
        folder that cannot be created or written into.
    """
    if path is None or str(path).strip() == "":
        raise field_error(ConfigError, option, "must name a file", path)
    target = Path(path).expanduser()
    if target.is_dir():
        raise field_error(ConfigError, option, "is a folder, not a file", str(target))
    if target.exists() and not force:
        raise field_error(ConfigError, option, "exists (use --force to overwrite)", str(target))
    output_folder(target.parent if str(target.parent) else ".", option)
    return target


def write_file(path: str | os.PathLike[str], data: bytes | str, option: str = "--out") -> Path:
    """Write ``data`` (str: UTF-8) to ``path``: the one writer of every output file.

    :func:`hmhs.safeio.atomic_write`: a new temporary file in the folder, renamed onto ``path``;
    an existing ``path`` that is a symbolic link, FIFO, device or folder is refused, so nothing
    outside the folder is written and a full disk leaves the old file whole.

    Raises
    ------
    StoreError
        ``"<option>: ..."``, one line.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> p = write_file(pathlib.Path(tempfile.mkdtemp()) / "t.md", "| a |\\n")
    >>> p.read_text()
    '| a |\\n'
    """
    from hmhs.safeio import atomic_write

    return atomic_write(path, data, field=option)


def save_figure(fig: Any, path: str | os.PathLike[str], dpi: int = 110) -> Path:
    """Save a matplotlib figure as PNG (through :func:`write_file`) and close it; return the path."""
    import io

    import matplotlib.pyplot as plt

    out = Path(path)
    buf = io.BytesIO()
    try:
        fig.savefig(buf, format=out.suffix.lstrip(".") or "png", dpi=dpi)
    finally:
        plt.close(fig)
    return write_file(out, buf.getvalue())

