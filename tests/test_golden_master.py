"""The golden master (tests/golden_master.py): today's results, bit for bit.

Each group of recorded results is recomputed and its hashes compared with
``tests/golden_master.json``: exact equality, never a tolerance. A difference names the entry
(``run/intersection.main: changed``). A change of results that is intended is recorded again with
``python -m tests.golden_master --write`` and explained in its commit.

Float results are bit-exact only for the library builds and CPU kind they were recorded with, so
the comparison runs in the recorded environment (Python, NumPy, numba, SciPy, platform) and skips
elsewhere, saying which version differs.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests import golden_master as gm
from tests.conftest import require_extra

STORED = json.loads(gm.GOLDEN.read_text(encoding="utf-8"))
ENGINES = {"sumo": ("libsumo", "sumo"), "gym": ("highway_env", "gym")}


def _same_environment() -> None:
    now = gm.environment()
    differ = {k: (v, now.get(k)) for k, v in STORED["environment"].items() if now.get(k) != v}
    if differ:
        pytest.skip(f"golden master recorded with other builds: {differ}")


@pytest.mark.parametrize("group", sorted(gm.GROUPS))
def test_golden_master(group: str) -> None:
    if group in ENGINES:
        require_extra(*ENGINES[group])
    _same_environment()
    now = {group: gm.GROUPS[group]()}
    diffs = gm.compare({group: STORED["hashes"][group]}, now)
    assert not diffs, "results changed:\n" + "\n".join(diffs)


def test_digest_sees_one_bit() -> None:
    """The encoding is exact: one flipped bit of one float changes the digest, and so does a
    dtype or shape change of the same bytes."""
    a = np.random.default_rng(0).normal(size=(50, 4))
    b = a.copy()
    b.view(np.uint64)[17, 2] ^= 1
    assert gm.digest(a) != gm.digest(b)
    assert gm.digest(a) != gm.digest(a.reshape(100, 2))
    assert gm.digest(a) != gm.digest(a.view(np.int64))
    assert gm.digest({"x": 0.1}) != gm.digest({"x": 0.1 + 2**-56})
    assert gm.digest({"x": 1.0, "y": 2}) == gm.digest({"y": 2, "x": 1.0})


def test_scrub_keeps_results() -> None:
    """Only time measurements and locations are dropped, never a result such as a clearing time."""
    d = {"seconds": 1.0, "clear_time": {"mean": 3.0}, "runs": {"hmhs": {"control_seconds_per_step": 2.0,
         "collisions": 0}}, "env_ms_per_step": 4.0, "load_average_start_end": [1.0]}
    assert gm.scrub(d) == {"clear_time": {"mean": 3.0}, "runs": {"hmhs": {"collisions": 0}}}
