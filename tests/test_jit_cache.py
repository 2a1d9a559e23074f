"""hmhs's numba cache is keyed by the sources of every kernel module (hmhs._jit).

numba alone keys a cached kernel by its own file: a cached kernel calling another module's
kernel kept the old callee after that module changed (seen twice in this project). These tests
check that the cache directory follows every kernel module's source and only those, and that
the library's kernels are stored there.
"""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

from numba.core import config

import hmhs
from hmhs import _jit
from hmhs.kinematics import state_after
from hmhs.supervisor.plans import reference


def test_hash_follows_kernel_modules_only(tmp_path: Path) -> None:
    root = tmp_path / "hmhs"
    shutil.copytree(Path(hmhs.__file__).parent, root,
                    ignore=shutil.ignore_patterns("__pycache__"))
    h0 = _jit.kernel_sources_hash(root)
    assert h0 == _jit.kernel_sources_hash(root)
    # a module without kernels: same cache
    cli = root / "cli.py"
    assert b"njit" not in cli.read_bytes()
    cli.write_text(cli.read_text() + "\n# edited\n")
    assert _jit.kernel_sources_hash(root) == h0
    # a callee module of the supervisor's kernels: every kernel gets a fresh cache
    kin = root / "kinematics.py"
    kin.write_text(kin.read_text() + "\n# edited\n")
    h1 = _jit.kernel_sources_hash(root)
    assert h1 != h0
    # also a new kernel module
    (root / "extra.py").write_text("from hmhs._jit import njit\n")
    assert _jit.kernel_sources_hash(root) not in (h0, h1)


def test_library_kernels_are_cached_under_the_keyed_directory() -> None:
    here = _jit.cache_dir()
    assert os.path.basename(here) == f"hmhs-{_jit.kernel_sources_hash()}"
    for kernel in (reference.ref_decide_core, state_after):
        assert kernel._cache._cache_path.startswith(here + os.sep)
    # the global setting is restored after each decoration (the user's own numba code keeps its
    # cache location)
    assert config.CACHE_DIR != here


def test_njit_forms_compile_and_agree() -> None:
    def f(x):
        return 2.0 * x + 1.0

    g = _jit.njit(f)
    h = _jit.njit(cache=False)(f)
    assert g(1.5) == h(1.5) == f(1.5)


def test_old_directories_of_other_sources_are_pruned(tmp_path: Path) -> None:
    keep = tmp_path / "hmhs-keep"
    old = tmp_path / "hmhs-old"
    fresh = tmp_path / "hmhs-fresh"
    for d in (keep, old, fresh):
        (d / "sub").mkdir(parents=True)
        (d / "sub" / "x.nbi").write_bytes(b"0")
    t = time.time() - (_jit._PRUNE_DAYS + 1) * 86400
    for p in (old / "sub" / "x.nbi", old / "sub", old, keep / "sub" / "x.nbi"):
        os.utime(p, (t, t))
    _jit._prune(tmp_path, keep)
    assert keep.exists() and fresh.exists() and not old.exists()
