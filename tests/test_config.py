"""Scenario files (hmhs.config): the paper's scenario from file equals the built-in one; the
generic builder, the detection rule and its Def. 10 (i) check; the CLI commands check/init/run."""

from __future__ import annotations

import json
import tomllib
import warnings

import numpy as np
import pytest

from hmhs import config
from hmhs.errors import ConfigError
from hmhs.examples import intersection as I
from hmhs.simulate import Scenario, simulate
from tests.test_bad_input import cli, example_dict, to_toml


def random_states(params: I.IntersectionParams, n: int, seed: int) -> np.ndarray:
    """States around the conflict box, speeds over the whole admissible range."""
    rng = np.random.default_rng(seed)
    lo1, hi1 = params.L1 - 300, params.U1 + 20
    lo2, hi2 = params.L2 - 300, params.U2 + 20
    return np.column_stack(
        [
            rng.uniform(lo1, hi1, n),
            rng.uniform(params.vmin, params.vmax, n),
            rng.uniform(lo2, hi2, n),
            rng.uniform(params.vmin, params.vmax, n),
        ]
    )


@pytest.fixture(scope="module")
def paper():
    return config.load(config.example_path("intersection"))


# --- the paper's scenario: file == built-in ----------------------------------------------------


def test_shipped_examples_are_listed_and_valid():
    names = config.example_names()
    assert {"intersection", "crossing", "four-way"} <= set(names)
    for name in names:
        if name == "four-way":  # a scene file: tests/test_scene_campaign.py
            assert isinstance(config.parse(tomllib.loads(config.example_path(name).read_text())),
                              config.SceneFile)
            continue
        model = config.load(config.example_path(name))
        assert model.name == name
        assert config.check(model).ok


def test_intersection_file_gives_the_builtin_params(paper):
    assert I.params_from_file(paper) == I.IntersectionParams()
    assert paper.mode_sequence == I.MODES
    assert paper.estimator.modes == I.estimator().modes
    assert paper.estimator.transitions == I.estimator().transitions
    assert paper.estimator.events == I.estimator().events
    assert paper.game == I.game()
    assert paper.estimate_names == tuple(I.ESTIMATE_NAMES[q] for q in I.estimator().modes)


def test_capture_set_membership_equals_builtin_on_random_states(paper):
    params = I.IntersectionParams()
    x = random_states(params, 40_000, seed=11)
    ours, theirs = paper.capture_sets(), I.capture_sets()
    assert set(ours) == set(theirs)
    for q in theirs:
        a, b = ours[q].contains(x), theirs[q].contains(x)
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(ours[q].pre_low.contains(x), theirs[q].pre_low.contains(x))
        np.testing.assert_array_equal(ours[q].pre_high.contains(x), theirs[q].pre_high.contains(x))
        # a non-trivial test: both members and non-members occur
        assert 0.02 < a.mean() < 0.98


@pytest.mark.parametrize(("seed", "supervised"), [(0, True), (7, True), (0, False)])
def test_run_summary_equals_builtin(paper, seed, supervised):
    ours = paper.run(seed=seed, supervised=supervised)
    theirs = I.run(I.IntersectionParams(), I.default_scenario(seed=seed), supervised=supervised)
    assert ours.summary() == theirs.summary()
    np.testing.assert_array_equal(ours.states, theirs.states)
    np.testing.assert_array_equal(ours.estimates, theirs.estimates)
    np.testing.assert_array_equal(ours.u_applied, theirs.u_applied)


def test_non_default_parameters_map_one_to_one():
    """Edited values reach the same objects as IntersectionParams.with_overrides."""
    data = example_dict("intersection")
    data["agents"]["controlled"]["k2"] = 0.0
    data["agents"]["controlled"]["k3"] = 0.05
    data["agents"]["controlled"]["conflict"] = [480.0, 530.0]
    data["agents"]["uncontrolled"]["d_bar"] = 0.35
    data["estimator"]["rule"]["thresholds"]["y_b"] = -0.35
    data["estimator"]["rule"]["window"] = 0.5
    data["supervisor"]["dt"] = 0.05
    model = config.loads(to_toml(data))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        params = I.IntersectionParams().with_overrides(
            k2=0.0, k3=0.05, L1=480.0, U1=530.0, d_bar=0.35, window=0.5, dt=0.05
        )
        assert I.params_from_file(model) == params
        x = random_states(params, 5_000, seed=3)
        for q, cap in I.capture_sets(params).items():
            np.testing.assert_array_equal(model.capture_sets()[q].contains(x), cap.contains(x))
        theirs = I.run(params, I.default_scenario(duration=20.0, seed=2))
    ours = model.run(duration=20.0, seed=2)
    assert ours.summary() == theirs.summary()


def test_structure_differing_from_builtin_is_named():
    model = config.load(config.example_path("crossing"))
    with pytest.raises(ConfigError, match=r"^agents\.uncontrolled\.modes: differs"):
        I.params_from_file(model)


# --- the detection rule ----------------------------------------------------------------------------


def test_threshold_rule_reproduces_moving_average_rule_event_for_event(paper):
    """Random speed traces plus traces sitting exactly on the thresholds 0 and -d_bar."""
    params = I.IntersectionParams()
    rng = np.random.default_rng(5)
    steps, n = 80, 64
    accel = rng.choice([-0.4, 0.0, -1.0, 0.6, 1.0], size=(n, steps)) + rng.uniform(-0.05, 0.05, (n, steps))
    accel[:8] = np.round(accel[:8], 1)  # exact multiples: β lands on a threshold
    v = np.clip(15 + np.cumsum(accel * params.dt, axis=1), params.vmin, params.vmax)
    ours, theirs = paper.rule(), I.MovingAverageRule(params, I.estimator())
    ours.reset(n)
    theirs.reset(n)
    seen = set()
    for k in range(steps):
        a, b = ours.events(v[:, k]), theirs.events(v[:, k])
        np.testing.assert_array_equal(a, b)
        seen |= set(a.tolist())
    assert seen == {0, 1, 2}


def test_rule_check_rejects_threshold_above_the_lower_bound_and_the_bound_is_tight():
    """Def. 10 (i): threshold above LB(q) is refused, and such a rule really rules out q."""
    data = example_dict("intersection")
    data["estimator"]["rule"]["thresholds"]["y_cb"] = 0.01
    with pytest.raises(ConfigError, match=r"^estimator\.rule\.thresholds\.y_cb: must be <= 0\.0"):
        config.from_dict(data)
    # tightness: mode a held at vmax (acceleration 0) gives beta = 0 exactly; the boundary
    # disturbance -d_bar in mode c gives beta = -d_bar. A threshold just above fires wrongly.
    model = config.load(config.example_path("intersection"))
    est = model.estimator
    bad = config.MovingAverageThresholdRule(
        1.0, 0.1, [(est.event_index("y_cb"), 0.01), (est.event_index("y_b"), -0.39)], 30.0
    )
    good = model.rule()
    x0 = np.array([[0.0, 15.0, 0.0, 30.0], [0.0, 15.0, 0.0, 15.0]])  # a at vmax; c with d = -d_bar
    loop = model.closed_loop(supervised=False)
    sc = Scenario(x0, [[np.inf, np.inf], [0.0, np.inf]], 3.0, 0.0,
                  lambda t, x, m: np.where(m == 0, 0.4, -0.4), 0)
    res = simulate(loop, sc)
    bad.reset(2)
    good.reset(2)
    bad_events = np.array([bad.events(res.states[:, k]) for k in range(res.steps + 1)])
    good_events = np.array([good.events(res.states[:, k]) for k in range(res.steps + 1)])
    assert np.all(bad_events[10:, 0] == est.event_index("y_cb"))  # a ruled out while in a
    assert np.all(bad_events[10:, 1] == est.event_index("y_b"))  # c ruled out while in c
    assert np.all(good_events[:, 0] == 0)
    assert np.all(good_events[10:, 1] == est.event_index("y_cb")) and np.all(good_events[:10] == 0)


def test_crossing_estimate_always_contains_the_true_mode():
    """Def. 10 (i) over random and adversarial switch times and disturbances (crossing file)."""
    model = config.load(config.example_path("crossing"))
    rng = np.random.default_rng(9)
    n = 300
    x0 = np.column_stack([np.full(n, -40.0), rng.uniform(1, 14, n), np.zeros(n), rng.uniform(0.5, 2.5, n)])
    t1 = rng.uniform(0, 6, n)
    sw = np.column_stack([t1, t1 + rng.uniform(0, 6, n)])
    # the adversary sits on the rule's thresholds: hurry at beta - d_bar = 0.1, walk at -d_bar,
    # hesitate at its mildest (-0.1: indistinguishable from walking, so never refined)
    adversary = lambda t, x, m: np.where(m == 0, -0.15, np.where(m == 1, -0.15, 0.15))  # noqa: E731
    refined = 0
    for dist in ("uniform", "bang-bang", adversary):
        res = simulate(model.closed_loop(supervised=False), Scenario(x0, sw, 15.0, 0.0, dist, 4))
        refined += int(np.isfinite(res.estimate_switch_times[:, 2]).sum())
        loop_modes = model.mode_sequence
        for j, q in enumerate(model.estimator.modes):
            for m, name in enumerate(loop_modes):
                # estimate held during step k is estimates[:, k]; mode during [t_k, t_k+1) is modes[:, k]
                wrong = (res.estimates[:, :-1] == j) & (res.modes == m) & (name not in q)
                assert not wrong.any(), (q, name)
    # the estimator does refine: some runs reach {hesitate}
    assert refined > 0


def test_crossing_supervisor_prevents_the_collision_of_the_unsupervised_driver():
    model = config.load(config.example_path("crossing"))
    sup, raw = model.run(record=False), model.run(record=False, supervised=False)
    assert not sup.collision.any() and sup.overrides[0] > 0
    assert raw.collision.any()
    assert not sup.initial_in_capture[0]


# --- policies and defaults ---------------------------------------------------------------------


def test_schedule_changes_the_desired_input_at_its_times():
    model = config.load(config.example_path("crossing"))
    res = model.run(duration=8.0, supervised=False)
    k6 = round(6.0 / model.dt)
    assert np.all(res.u_desired[0, :k6] == 0.3) and np.all(res.u_desired[0, k6:] == 1.0)


def test_mode_sequence_defaults_to_the_chain_and_disturbance_to_uniform():
    data = example_dict("intersection")
    del data["drivers"]["uncontrolled"]["mode_sequence"]
    del data["drivers"]["uncontrolled"]["disturbance"]
    del data["campaign"]
    model = config.from_dict(data)
    assert model.mode_sequence == ("a", "c", "b")
    assert model.scenario().disturbance == "uniform"
    assert model.spec.campaign.episodes == 1000


def test_estimator_initial_defaults_to_first_mode_and_q0_to_all_modes():
    data = example_dict("crossing")
    del data["estimator"]["initial"]
    del data["agents"]["uncontrolled"]["initial_modes"]
    model = config.from_dict(data)
    assert model.estimator.initial == frozenset({"hurry", "walk", "hesitate"})
    assert model.system.initial_modes == frozenset({"hurry", "walk", "hesitate"})


# --- CLI -----------------------------------------------------------------------------------------------


def test_cli_init_writes_a_template_that_loads_as_the_paper(tmp_path, capsys, monkeypatch):
    target = tmp_path / "mine.toml"
    code, out, err = cli(capsys, monkeypatch, "init", str(target))
    assert code == 0, err
    text = target.read_text()
    assert text.count("#") > 30  # commented
    assert I.params_from_file(config.loads(text)) == I.IntersectionParams()
    code, out, err = cli(capsys, monkeypatch, "init", str(target))
    assert code == 2 and "exists" in err and err.count("\n") == 1
    assert cli(capsys, monkeypatch, "init", str(target), "--force")[0] == 0


def test_cli_check_prints_def10_thm3_thm5(capsys, monkeypatch):
    code, out, err = cli(capsys, monkeypatch, "check", str(config.example_path("intersection")))
    assert code == 0, err
    assert "Def. 10 (ii)" in out and "Def. 10 (i) detection thresholds: ok" in out
    assert "Thm. 3 Alg. 1 terminates: ok" in out
    assert "Assumption 1 for {a,b,c}: ok" in out and "Assumption 2 (chain test) for 'b': ok" in out
    assert "Thm. 5: ok" in out and "note:" not in out


def test_check_reports_an_open_thm5_premise_without_rejecting_the_file(tmp_path, capsys, monkeypatch):
    # beta_c = beta_a: the velocity sets of {a, c} and b leave a gap (-0.2, 0.2), so Prop. 19 (i)
    # cannot establish Assumption 1; the file is still valid (thresholds correct, Def. 10 (i))
    data = example_dict("intersection")
    data["agents"]["uncontrolled"]["modes"]["c"]["beta"] = 0.6
    f = tmp_path / "gap.toml"
    f.write_text(to_toml(data))
    code, out, err = cli(capsys, monkeypatch, "check", str(f))
    assert code == 0, err
    assert "Assumption 1 for {a,b,c}: not established" in out
    assert "Thm. 5: not established" in out and "note:" in out
    assert not config.check(config.load(f)).ok
    assert config.check(config.load(config.example_path("intersection"))).ok


def test_file_run_settings_are_the_builtin_default_scenario(paper):
    assert paper.scenario() == I.default_scenario()
    assert paper.scenario(duration=12.0, seed=4) == I.default_scenario(duration=12.0, seed=4)


def test_cli_run_config_writes_the_summary_of_run_intersection(tmp_path, capsys, monkeypatch):
    path = str(config.example_path("intersection"))
    flags = ["--seed", "3", "--duration", "30", "--no-figures"]
    code, out, err = cli(capsys, monkeypatch, "run", "--config", path, "--out", str(tmp_path / "f"), *flags)
    assert code == 0, err
    code, out, err = cli(capsys, monkeypatch, "run", "intersection", "--out", str(tmp_path / "b"), *flags)
    assert code == 0, err
    ours = json.loads((tmp_path / "f" / "summary.json").read_text())
    theirs = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert ours.pop("scenario_file")["name"] == "intersection"
    common = set(ours) & set(theirs)
    assert {"collision", "overrides", "min_separation", "estimate_switch_times", "final_state",
            "conflict_times", "steps", "seed"} <= common
    for key in common - {"without_supervisor"}:
        assert ours[key] == theirs[key], key
    for key in ("collision", "min_separation"):
        assert ours["without_supervisor"][key] == theirs["without_supervisor"][key]


def test_campaign_spec_from_file_equals_the_builtin_and_runs_the_same(paper):
    from hmhs.app.evaluate import campaign_spec
    from hmhs.campaign.runner import CampaignSpec

    spec = campaign_spec(paper, episodes=12, chunk_size=6, duration=4.0, seed=5)
    assert spec == CampaignSpec(episodes=12, chunk_size=6, duration=4.0, seed=5,
                                params=I.IntersectionParams())
    # the shipped file's own [campaign] is the built-in campaign: 10 000 episodes x 600 steps
    full = campaign_spec(paper)
    assert full == CampaignSpec(episodes=10000, params=I.IntersectionParams())
    assert full.steps == 600


@pytest.mark.parametrize("errors", [False, True])
def test_the_file_as_a_scene_of_one_agent_runs_the_paper_campaign_exactly(paper, errors):
    """One world: the intersection file's campaign scene (its default campaign_spec) and the
    paper's parameter record give the same metrics per supervisor, with and without errors."""
    import dataclasses

    from hmhs.app.evaluate import campaign_spec
    from hmhs.campaign.core import CampaignScene
    from hmhs.campaign.runner import run_campaign
    from hmhs.measurement import ErrorSetting, MeasurementModel

    scene = paper.campaign_spec(episodes=60, chunk_size=30, seed=7, duration=30.0)
    record = campaign_spec(paper, episodes=60, chunk_size=30, seed=7, duration=30.0)
    assert isinstance(scene.params, CampaignScene) and isinstance(record.params, I.IntersectionParams)
    if errors:
        setting = ErrorSetting(MeasurementModel(0.2, 0.1, 0.1, 0.1), policy="random", seed=3)
        scene, record = (dataclasses.replace(s, measurement=setting) for s in (scene, record))
    a, b = run_campaign(scene).metrics, run_campaign(record).metrics
    assert a["supervisors"] == b["supervisors"]
    assert a["supervisors"]["none"]["collisions"] > 0


def test_campaign_distribution_reaches_episode_distribution_and_typos_are_named():
    data = example_dict("intersection")
    data["campaign"]["distribution"] = {"p1": [250.0, 400.0], "p_no_switch": 0.5}
    spec = config.from_dict(data).campaign_spec()
    assert spec.distribution.p1 == (250.0, 400.0) and spec.distribution.p_no_switch == 0.5
    data["campaign"]["distribution"] = {"p_no_swich": 0.5}
    with pytest.raises(ConfigError, match=r"^campaign\.distribution\.p_no_swich: unknown key; did you mean"):
        config.from_dict(data)
    data["campaign"]["distribution"] = {"p_no_switch": 2.0}
    with pytest.raises(ConfigError, match=r"^campaign\.distribution\.p_no_switch: must lie in \[0, 1\]"):
        config.from_dict(data)


# --- campaigns of files without the built-in structure: a scene of one agent -----------------------


def test_crossing_campaign_is_a_scene_of_one_agent_with_the_files_numbers():
    from hmhs.campaign.core import CampaignScene

    model = config.load(config.example_path("crossing"))
    spec = model.campaign_spec(episodes=8, chunk_size=8)
    cs = spec.params
    assert isinstance(cs, CampaignScene) and cs.scene.n_agents == 1
    agent = cs.scene.agents[0]
    assert (cs.scene.name, agent.name) == ("crossing", "pedestrian")
    assert [(m.name, m.beta) for m in agent.modes] == [("hurry", 0.25), ("walk", 0.0), ("hesitate", -0.25)]
    assert agent.d_bar == 0.15 and agent.zones[0].ego == (40.0, 50.0) and agent.zones[0].agent == (2.0, 9.0)
    assert cs.scene.u_bounds == (-3.0, 1.5) and cs.scene.dt == 0.05
    d = tomllib.loads(config.example_path("crossing").read_text())["campaign"]["distribution"]
    assert cs.positions == (tuple(d["p1"]), tuple(d["p2"])) and cs.speeds == (tuple(d["v1"]), tuple(d["v2"]))
    # the file's estimator and detection rule: the scene's estimate and events are the file's
    est = cs.scene.estimators[0]
    assert set(est.modes) == {frozenset(q) for q in model.spec.estimator.modes}
    assert spec.supervisors == ("none", "unaware", "estimator", "set-membership", "oracle")


def test_crossing_campaign_keeps_the_guarantee_and_the_driver_alone_collides():
    from hmhs.campaign.runner import run_campaign

    spec = config.load(config.example_path("crossing")).campaign_spec(episodes=60, chunk_size=60, seed=3)
    sups = run_campaign(spec).metrics["supervisors"]
    assert sups["none"]["collisions"] > 0
    for name in ("unaware", "estimator", "set-membership", "oracle"):
        assert sups[name]["collisions"] == 0, name
        assert sups[name]["estimator"]["violation_steps"] == 0, name


@pytest.mark.parametrize(("edit", "match"), [
    (lambda d: d["campaign"]["distribution"].update(v2=[0.5, 3.0]),
     r"^campaign\.distribution\.v2: must lie in \[vmin, vmax\] = \[0\.5, 2\.5\]"),
    (lambda d: d["campaign"]["distribution"].update(initial_mode_weights=[0.4, 0.4, 0.2]),
     r"^campaign\.distribution\.initial_mode_weights: must be 0 for mode 'hesitate'"),
    (lambda d: (d["agents"]["uncontrolled"]["modes"].pop("hesitate"),
                d["agents"]["uncontrolled"]["transitions"].pop(),
                d["estimator"].update(modes=[["hurry", "walk"], ["walk"]], initial=["hurry", "walk"],
                                      transitions=[{"from": ["hurry", "walk"], "event": "not_hurrying",
                                                    "to": ["walk"]}]),
                d["estimator"]["rule"]["thresholds"].pop("hesitating"),
                d["drivers"]["uncontrolled"].update(mode_sequence=["hurry", "walk"], switch_times=[1.5])),
     r"^agents\.uncontrolled\.modes: must form a chain of 3 modes"),
])
def test_campaign_of_a_scenario_file_names_the_field_it_cannot_use(edit, match):
    data = tomllib.loads(config.example_path("crossing").read_text())
    edit(data)
    model = config.from_dict(data)  # the file itself is valid; its campaign is what fails
    with pytest.raises(ConfigError, match=match):
        model.campaign_spec()


@pytest.mark.parametrize("name", ["intersection", "crossing", "four-way"])
def test_every_shipped_file_evaluates_and_falsifies_with_config(tmp_path, capsys, monkeypatch, name):
    path = str(config.example_path(name))
    code, out, err = cli(capsys, monkeypatch, "evaluate", "--config", path, "--episodes", "30",
                         "--chunk-size", "30", "--no-progress", "--out", str(tmp_path / "e"))
    assert code == 0, err
    sups = json.loads((tmp_path / "e" / "metrics.json").read_text())["supervisors"]
    assert {"none", "estimator", "oracle"} <= set(sups)
    assert all(v["collisions"] == 0 for k, v in sups.items() if k != "none")
    code, out, err = cli(capsys, monkeypatch, "falsify", "--config", path, "--supervisor", "estimator",
                         "--corners", "32", "--sobol", "32", "--de-maxiter", "0",
                         "--out", str(tmp_path / "f"))
    assert code == 0, err
    results = json.loads((tmp_path / "f" / "falsification.json").read_text())["results"]
    ours = [r for r in results if r["supervisor"] == "estimator" and r["disturbance_scale"] == 1.0]
    controls = [r for r in results if r not in ours]
    assert len(ours) == 1 and ours[0]["collisions"] == 0
    assert controls and all(r["collisions"] > 0 for r in controls)  # the negative controls find them


def test_example_files_parse_with_plain_tomllib():
    for name in config.example_names():
        data = tomllib.loads(config.example_path(name).read_text())
        assert config.parse(data).name == name
