"""The N-agent supervisor's override is the nearest admissible input, up to one scan step.

Property checked against an independent dense sampling of the admissible set (admissible <=> the
supervisor passes the input unchanged): for every override from a state where an input bound is
admissible (the states of every in-model run from outside the capture set), every admissible
input nearer to ``u_d`` than the returned one by more than one scan step lies in an admissible
island narrower than the scan step. The previous override (bisection on each side from the
bounds) broke this on these scenes: a wide admissible interval nearer to ``u_d`` was skipped.
"""

from __future__ import annotations

import numpy as np
import pytest

from hmhs.scenes import conflict_states, random_scene
from hmhs.supervisor.plans.reference import SCAN

SEED = 20261216


@pytest.mark.parametrize(("n_agents", "offset"), [(2, 0), (2, 1), (3, 1)])
def test_override_is_nearest_admissible_up_to_one_scan_step(n_agents: int, offset: int) -> None:
    print(f"seed {SEED + offset}, N = {n_agents}")
    scene = random_scene(SEED + offset, n_agents)
    sup = scene.supervisor()
    rng = np.random.default_rng(SEED + offset)
    n = 1500
    x = conflict_states(scene, rng, n)
    ul, uh = scene.u_bounds
    ud = rng.uniform(ul, uh, n)
    full = tuple(frozenset(m.name for m in a.modes) for a in scene.agents)
    idx = np.tile(sup.estimate_index(full), (n, 1))
    u, over = sup.decide_batch(idx, x, ud)
    grid = np.linspace(ul, uh, 561)
    scan = (uh - ul) / SCAN
    checked = 0
    for r in np.flatnonzero(over):
        _, o = sup.decide_batch(np.repeat(idx[r][None], grid.size, 0),
                                np.repeat(x[r][None], grid.size, 0), grid)
        ok = ~o
        if not (ok[0] or ok[-1]):
            continue  # no admissible bound: outside the guarantee, eq. (4) or the scan's hit
        checked += 1
        # the returned input is admissible
        assert not sup.decide(full, x[r], float(u[r])).overridden
        got = abs(float(u[r]) - ud[r])
        nearer = ok & (np.abs(grid - ud[r]) < got - scan)
        if not nearer.any():
            continue
        # every such grid input lies in an island (run of admissible grid inputs) narrower
        # than one scan step
        edges = np.flatnonzero(np.diff(np.r_[0, ok.astype(int), 0]))
        for a, b in zip(edges[::2], edges[1::2], strict=True):
            if nearer[a:b].any():
                assert grid[b - 1] - grid[a] < scan, (r, ud[r], u[r], grid[a], grid[b - 1])
    assert checked >= 10  # the property was exercised
