"""Falsification: the parametrised episode, negative controls found, no collision when supervised."""

from __future__ import annotations

import numpy as np
import pytest

from hmhs.campaign import model_context
from hmhs.campaign.falsify import FalsificationSpec, decode, evaluate, falsify
from hmhs.errors import ConfigError
from hmhs.examples import intersection as ix
from hmhs.examples.intersection import IntersectionParams

PAPER = IntersectionParams()  # the paper's intersection (Sec. VIII): the campaign's model

P = ix.IntersectionParams()
SEED = 31


def test_decoded_starts_hug_the_capture_set_from_outside():
    spec = FalsificationSpec(params=PAPER, segments=4)
    rng = np.random.default_rng(SEED)
    theta = rng.random((400, spec.dim))
    dec = decode(spec, theta)
    cap = model_context(P).capture_initial
    assert not np.any(cap.contains(dec.initial_state))
    # moving p2 inward by margin + 1e-6 enters Ĉ wherever the section is non-empty
    ahead = theta[:, 3] >= 0.5
    margin = spec.margin_range[0] + theta[:, 4] * (spec.margin_range[1] - spec.margin_range[0])
    inward = dec.initial_state.copy()
    inward[:, 2] += np.where(ahead, -1.0, 1.0) * (margin + 1e-6)
    inside = cap.contains(inward)
    assert inside.mean() > 0.8
    # switch times on sampling instants, nondecreasing; segments in range
    k = dec.switch_times / P.dt
    assert np.allclose(k, np.round(k)) and np.all(dec.switch_times[:, 1] >= dec.switch_times[:, 0])
    assert np.all(np.abs(dec.w) <= 1) and np.all((dec.u >= P.u_low) & (dec.u <= P.u_high))


def test_objective_is_the_min_separation_and_minus_one_on_collision():
    spec = FalsificationSpec(params=PAPER, supervisor="none", segments=3, horizon=30.0)
    theta = np.random.default_rng(1).random((200, spec.dim))
    res = evaluate(spec, theta)
    assert res["safe_start"].all()
    hit = res["collision"]
    assert hit.any() and (~hit).any()
    assert np.all(res["objective"][hit] == -1.0)
    assert np.array_equal(res["objective"][~hit], res["min_separation"][~hit])
    assert np.all(res["min_separation"][~hit] > 0)


def test_negative_control_without_supervisor_is_found_fast():
    r = falsify(FalsificationSpec(params=PAPER, supervisor="none", corners=256, sobol=256, de_maxiter=3,
                                  de_popsize=2, stop_at_first=True, seed=SEED))
    assert r.found and r.first_collision_evaluation is not None
    assert r.first_collision_evaluation <= 256  # within the corner stage
    assert [s["stage"] for s in r.stages] == ["corners"]


@pytest.mark.parametrize("supervisor", ["estimator", "oracle"])
def test_negative_control_enlarged_disturbance_is_found(supervisor):
    r = falsify(FalsificationSpec(params=PAPER, supervisor=supervisor, disturbance_scale=1.5, corners=256,
                                  sobol=512, de_maxiter=5, de_popsize=3, stop_at_first=True, seed=SEED))
    assert r.found, r.to_dict()
    d = r.to_dict()
    assert d["first_collision_seconds"] is not None and d["best_objective"] == -1.0


@pytest.mark.parametrize("supervisor", ["unaware", "estimator", "set-membership", "oracle"])
def test_supervised_loop_survives_the_search(supervisor):
    r = falsify(FalsificationSpec(params=PAPER, supervisor=supervisor, corners=256, sobol=256, de_popsize=2,
                                  de_maxiter=3, seed=SEED, horizon=30.0))
    assert r.collisions == 0 and not r.found
    assert r.evaluations >= 512 + 2 * r.spec.dim
    assert [s["stage"] for s in r.stages] == ["corners", "sobol", "differential_evolution"]
    # the search does press the loop against the conflict box (margins of centimetres at most)
    assert 0.0 < r.best_objective < 0.05
    assert len(r.best["initial_state"]) == 4


@pytest.mark.parametrize(
    "kwargs",
    [{"supervisor": "magic"}, {"segments": 0}, {"horizon": -1.0}, {"margin_range": (0.0, 1.0)},
     {"p1_range": (300.0, 600.0)}, {"corners": -1}, {"horizon": 0.2, "segments": 6}],
)
def test_bad_spec_raises_config_error(kwargs):
    with pytest.raises(ConfigError):
        FalsificationSpec(params=PAPER, **kwargs)


def test_decode_refuses_wrong_dimension():
    with pytest.raises(ConfigError):
        decode(FalsificationSpec(params=PAPER, segments=2), np.zeros((3, 5)))


def test_cli_falsify_writes_json_and_runs_the_controls(tmp_path):
    import json
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-c", "from hmhs.cli import main; main()", "falsify", "intersection",
         "--supervisor", "oracle", "--corners", "16", "--sobol", "16", "--de-maxiter", "0",
         "--horizon", "20", "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=300,
    )
    assert out.returncode == 0, out.stderr
    data = json.loads((tmp_path / "falsification.json").read_text())
    runs = {(r["supervisor"], r["disturbance_scale"]): r for r in data["results"]}
    assert set(runs) == {("none", 1.0), ("oracle", 1.0), ("oracle", 1.5)}
    assert runs[("none", 1.0)]["found"] and runs[("oracle", 1.0)]["collisions"] == 0
    assert (tmp_path / "falsification.png").stat().st_size > 1000
    bad = subprocess.run(
        [sys.executable, "-c", "from hmhs.cli import main; main()", "falsify", "intersection",
         "--supervisor", "magic"], capture_output=True, text=True, timeout=300,
    )
    assert bad.returncode == 2 and bad.stderr.strip().count("\n") == 0
