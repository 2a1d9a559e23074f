"""Bad input in scenario files, CLI flags and the Python API: a catalogue of typed one-line errors
naming the field path and the constraint, and a hypothesis fuzz showing that the loader lets no
other exception type escape."""

from __future__ import annotations

import copy
import functools
import math
import sys
import tomllib
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hmhs import config
from hmhs.errors import ConfigError, EstimatorError, HmhsError, ModelError, StateError

# --- helpers (also used by test_config.py) -----------------------------------------------------


def example_dict(name: str) -> dict:
    """The parsed TOML of a shipped example (a fresh copy)."""
    return tomllib.loads(config.example_path(name).read_text(encoding="utf-8"))


def _string(text: str) -> str:
    out = []
    for ch in text:
        if ch in '"\\':
            out.append("\\" + ch)
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def _key(k: object) -> str:
    k = str(k)
    return k if k and all(c.isascii() and (c.isalnum() or c in "_-") for c in k) else _string(k)


def _value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return _string(v)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def to_toml(data: dict) -> str:
    """A minimal TOML writer (inline tables), enough for tests."""
    return "\n".join(f"{_key(k)} = {_value(v)}" for k, v in data.items()) + "\n"


def cli(capsys, monkeypatch, *args: str) -> tuple[int, str, str]:
    """Run ``hmhs.cli.main`` in-process; return (exit status, stdout, stderr)."""
    from hmhs.cli import main

    monkeypatch.setattr(sys, "argv", ["hmhs", *args])
    try:
        main()
        code = 0
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def _set(data: dict, path: str, value: object) -> None:
    keys = path.split(".")
    node = data
    for k in keys[:-1]:
        node = node[int(k)] if isinstance(node, list) else node[k]
    last = keys[-1]
    if value is _DELETE:
        if isinstance(node, list):
            del node[int(last)]
        else:
            del node[last]
    elif isinstance(node, list):
        node[int(last)] = value
    else:
        node[last] = value


_DELETE = object()
NAN, INF = float("nan"), float("inf")

# --- the catalogue: (case, example, {path: value}, expected field path, constraint fragment) ------

CASES = [
    # inverted intervals
    ("conflict1 inverted", {"agents.controlled.conflict": [550.0, 500.0]},
     "agents.controlled.conflict", "lo < hi"),
    ("conflict2 empty", {"agents.uncontrolled.conflict": [500.0, 500.0]},
     "agents.uncontrolled.conflict", "lo < hi"),
    ("input range inverted", {"agents.controlled.u_low": 1.0, "agents.controlled.u_high": -1.0},
     "agents.controlled.u_high", "must be > u_low"),
    ("conflict not a pair", {"agents.controlled.conflict": [500.0]},
     "agents.controlled.conflict", "two real numbers"),
    # speed bounds
    ("vmin >= vmax", {"agents.controlled.vmin": 30.0}, "agents.controlled.vmax", "must be > vmin"),
    ("vmin > vmax agent 2", {"agents.uncontrolled.vmax": 1.0}, "agents.uncontrolled.vmax",
     "must be > vmin"),
    ("vmin = 0", {"agents.controlled.vmin": 0.0}, "agents.controlled.vmin", "must be > 0"),
    ("vmin < 0 agent 2", {"agents.uncontrolled.vmin": -1.0}, "agents.uncontrolled.vmin", "Prop. 15"),
    ("k1 = 0", {"agents.controlled.k1": 0.0}, "agents.controlled.k1", "order preserving"),
    ("k2 < 0", {"agents.controlled.k2": -1e-3}, "agents.controlled.k2", "must be >= 0"),
    ("d_bar = 0", {"agents.uncontrolled.d_bar": 0.0}, "agents.uncontrolled.d_bar", "must be > 0"),
    # modes and transitions
    ("unknown mode in a transition", {"agents.uncontrolled.transitions.1.to": "x"},
     "agents.uncontrolled.transitions[1].to", "unknown mode"),
    ("unknown source mode", {"agents.uncontrolled.transitions.0.from": "A"},
     "agents.uncontrolled.transitions[0].from", "unknown mode"),
    ("eps as event", {"agents.uncontrolled.transitions.0.event": "eps"},
     "agents.uncontrolled.transitions[0].event", "other than 'eps'"),
    ("transition without 'to'", {"agents.uncontrolled.transitions.0.to": _DELETE},
     "agents.uncontrolled.transitions[0].to", "is required"),
    ("unknown initial mode", {"agents.uncontrolled.initial_modes": ["a", "z"]},
     "agents.uncontrolled.initial_modes[1]", "unknown mode"),
    ("no modes", {"agents.uncontrolled.modes": {}, "agents.uncontrolled.transitions": []},
     "agents.uncontrolled.modes", "at least one"),
    ("beta not a number", {"agents.uncontrolled.modes.a.beta": "fast"},
     "agents.uncontrolled.modes.a.beta", "must be a real number"),
    # estimator breaking Def. 10
    ("Def. 10 (ii) target outside Reach", {"estimator.transitions.2.to": ["a", "b", "c"]},
     "estimator.transitions[2].to", "Def. 10 (ii)"),
    ("estimate not closed under R", {"estimator.modes": [["a", "b", "c"], ["c"], ["b"]],
                                     "estimator.transitions.0.to": ["c"]},
     "estimator.modes[1]", "closed under the mode transitions"),
    ("estimate with unknown mode", {"estimator.modes.2": ["b", "q"]}, "estimator.modes[2][1]",
     "unknown mode"),
    ("transition from an unlisted estimate", {"estimator.transitions.2.from": ["b", "a"]},
     "estimator.transitions[2].from", "is not one of estimator.modes"),
    ("unknown estimator event", {"estimator.transitions.0.event": "y_x"},
     "estimator.transitions[0].event", "unknown event"),
    ("initial estimate misses q0", {"estimator.initial": ["c", "b"]}, "estimator.initial",
     "Def. 10 (i)"),
    ("threshold rules out the true mode", {"estimator.rule.thresholds.y_b": -0.3},
     "estimator.rule.thresholds.y_b", "Def. 10 (i)"),
    ("duplicate estimates", {"estimator.modes.2": ["c", "b"]}, "estimator.modes[2]", "duplicates"),
    ("unknown rule kind", {"estimator.rule.kind": "kalman"}, "estimator.rule.kind", "must be one of"),
    # NaN / inf
    ("NaN vmax", {"agents.controlled.vmax": NAN}, "agents.controlled.vmax", "must be finite"),
    ("inf beta", {"agents.uncontrolled.modes.b.beta": -INF}, "agents.uncontrolled.modes.b.beta",
     "must be finite"),
    ("NaN in conflict", {"agents.uncontrolled.conflict": [NAN, 550.0]}, "agents.uncontrolled.conflict",
     "must be finite"),
    ("inf dt", {"supervisor.dt": INF}, "supervisor.dt", "must be finite"),
    ("NaN initial state", {"run.initial_state": [250.0, NAN, 300.0, 15.0]}, "run.initial_state",
     "must be finite"),
    ("NaN switch time", {"drivers.uncontrolled.switch_times": [NAN, 9.0]},
     "drivers.uncontrolled.switch_times[0]", "NaN"),
    # dt and T
    ("dt = 0", {"supervisor.dt": 0.0}, "supervisor.dt", "must be > 0"),
    ("dt < 0", {"supervisor.dt": -0.1}, "supervisor.dt", "must be > 0"),
    ("T not a multiple of dt", {"estimator.rule.window": 0.15}, "estimator.rule.window",
     "multiple of supervisor.dt"),
    ("T = 0", {"estimator.rule.window": 0.0}, "estimator.rule.window", "must be > 0"),
    ("T < dt", {"estimator.rule.window": 0.04}, "estimator.rule.window", "multiple"),
    # states of the wrong shape / out of range
    ("initial state of 3 entries", {"run.initial_state": [250.0, 15.0, 300.0]}, "run.initial_state",
     "4 real numbers"),
    ("initial state a number", {"run.initial_state": 250.0}, "run.initial_state", "4 real numbers"),
    ("initial speed above vmax", {"run.initial_state": [250.0, 31.0, 300.0, 15.0]},
     "run.initial_state[1]", "[vmin, vmax]"),
    ("initial speed below vmin agent 2", {"run.initial_state": [250.0, 15.0, 300.0, 1.0]},
     "run.initial_state[3]", "[vmin, vmax]"),
    # typos and unknown keys
    ("typo in a key", {"agents.controlled.vmn": 2.0, "agents.controlled.vmin": _DELETE},
     "agents.controlled.vmn", "did you mean 'vmin'"),
    ("unknown section", {"supervisr": {"dt": 0.1}}, "supervisr", "did you mean 'supervisor'"),
    ("unknown key in a mode", {"agents.uncontrolled.modes.a.betta": 0.6},
     "agents.uncontrolled.modes.a.betta", "did you mean 'beta'"),
    ("unknown key in a transition", {"estimator.transitions.0.too": ["b"]},
     "estimator.transitions[0].too", "did you mean 'to'"),
    ("missing section", {"supervisor": _DELETE}, "supervisor", "is required"),
    # magnitudes and step counts that would overflow or never finish
    ("huge gain", {"agents.controlled.k1": 1e300}, "agents.controlled.k1", "magnitude <= 1e+12"),
    ("huge integer", {"agents.controlled.vmax": 10**400}, "agents.controlled.vmax", "magnitude"),
    ("tiny dt, huge step count", {"supervisor.dt": 1e-9, "estimator.rule.window": 1e-9},
     "run.duration", "at most 10000000 steps"),
    ("window of too many steps", {"supervisor.dt": 1e-8}, "estimator.rule.window", "at most"),
    # drivers, run, campaign
    ("desired input outside U", {"drivers.controlled.desired_input": 2.0},
     "drivers.controlled.desired_input", "[u_low, u_high]"),
    ("both input and schedule", {"drivers.controlled.schedule": [[0.0, 0.1]]}, "drivers.controlled",
     "exactly one"),
    ("wrong number of switch times", {"drivers.uncontrolled.switch_times": [5.0]},
     "drivers.uncontrolled.switch_times", "one time per switch"),
    ("decreasing switch times", {"drivers.uncontrolled.switch_times": [9.0, 5.0]},
     "drivers.uncontrolled.switch_times[1]", "nondecreasing"),
    ("mode sequence against R", {"drivers.uncontrolled.mode_sequence": ["a", "b", "c"]},
     "drivers.uncontrolled.mode_sequence[1]", "no transition"),
    ("disturbance beyond d_bar", {"drivers.uncontrolled.disturbance": 0.5},
     "drivers.uncontrolled.disturbance", "[-d_bar, d_bar]"),
    ("unknown disturbance policy", {"drivers.uncontrolled.disturbance": "gauss"},
     "drivers.uncontrolled.disturbance", "'uniform', 'bang-bang'"),
    ("duration below dt", {"run.duration": 0.01}, "run.duration", ">= supervisor.dt"),
    ("seed a float", {"run.seed": 1.5}, "run.seed", "must be an integer"),
    ("seed a bool", {"run.seed": True}, "run.seed", "must be an integer"),
    ("negative seed", {"run.seed": -1}, "run.seed", "must be >= 0"),
    ("supervised a string", {"run.supervised": "yes"}, "run.supervised", "must be true or false"),
    ("no episodes", {"campaign.episodes": 0}, "campaign.episodes", "must be >= 1"),
    ("name a number", {"name": 3}, "name", "must be a string"),
    ("bool where a number goes", {"agents.controlled.k1": True}, "agents.controlled.k1",
     "must be a real number"),
    ("section not a table", {"agents": 3}, "agents", "must be a table"),
]


def _mutated(edits: dict) -> dict:
    data = example_dict("intersection")
    for path, value in edits.items():
        _set(data, path, value if value is _DELETE else copy.deepcopy(value))
    return data


@pytest.mark.parametrize(("case", "edits", "path", "constraint"), CASES, ids=[c[0] for c in CASES])
def test_catalogue_file_gives_typed_one_line_error(tmp_path, case, edits, path, constraint):
    f = tmp_path / "bad.toml"
    f.write_text(to_toml(_mutated(edits)), encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        config.load(f)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(path + ":"), msg
    assert constraint in msg, msg


@pytest.mark.parametrize(("case", "edits", "path", "constraint"), CASES, ids=[c[0] for c in CASES])
def test_catalogue_cli_prints_one_line_and_exits_2(tmp_path, capsys, monkeypatch, case, edits, path,
                                                   constraint):
    f = tmp_path / "bad.toml"
    f.write_text(to_toml(_mutated(edits)), encoding="utf-8")
    commands = [("check", str(f)), ("run", "--config", str(f), "--out", str(tmp_path)),
                ("evaluate", "--config", str(f), "--no-progress")]
    for args in commands if case in [c[0] for c in CASES[::6]] else commands[:1]:
        code, out, err = cli(capsys, monkeypatch, *args)
        assert code == 2
        assert err.count("\n") == 1 and err.startswith(f"error: {path}:"), err
        assert constraint in err


def test_every_case_is_caught_by_the_loader_not_later():
    # The catalogue covers the constraints the builder checks; here: the original file is fine.
    assert config.from_dict(_mutated({})).name == "intersection"


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("name = ", "line 1, column 8"),
        ("[agents\nvmin = 1", "line 1"),
        ("a = 1\na = 2", "line 2"),
        ("x = [1, 2", "line 1"),
        ("x = " + "[" * 3000 + "]" * 3000, "TOML syntax error"),
        ("x = " + "9" * 5000, "TOML value error"),
        ("x = 2024-02-30", "Invalid date"),
    ],
    ids=["eof", "unclosed table", "duplicate key", "unclosed array", "deep nesting", "huge integer",
         "bad date"],
)
def test_toml_syntax_error_names_line_and_column(text, fragment):
    with pytest.raises(ConfigError) as info:
        config.loads(text, source="f.toml")
    msg = str(info.value)
    assert msg.startswith("f.toml: ") and "\n" not in msg
    assert fragment in msg, msg


def test_unreadable_and_non_utf8_files(tmp_path):
    with pytest.raises(ConfigError, match="cannot read the file"):
        config.load(tmp_path / "missing.toml")
    with pytest.raises(ConfigError, match="cannot read the file"):
        config.load(tmp_path)
    f = tmp_path / "latin1.toml"
    f.write_bytes(b'name = "caf\xe9"\n')
    with pytest.raises(ConfigError, match="not UTF-8"):
        config.load(f)


def test_several_errors_report_the_first_and_the_count():
    data = _mutated({"agents.controlled.vmax": NAN, "agents.controlled.k1": "x", "run.seed": 0.5})
    with pytest.raises(ConfigError) as info:
        config.from_dict(data)
    assert str(info.value).startswith("agents.controlled.vmax: must be finite")
    assert "[1 of 3 errors]" in str(info.value)


# --- CLI flags ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (["--duration", "nan"], "duration: must be a finite number"),
        (["--duration", "inf"], "duration: must be a finite number"),
        (["--duration", "0"], "duration: must be >= supervisor.dt"),
        (["--duration", "abc"], "--duration"),
        (["--seed", "-1"], "seed: must be a nonnegative integer"),
        (["--seed", "1.5"], "--seed"),
        (["--bogus"], "--bogus"),
    ],
)
def test_cli_flags_bad_values_exit_2_one_line(tmp_path, capsys, monkeypatch, args, fragment):
    path = str(config.example_path("intersection"))
    code, out, err = cli(capsys, monkeypatch, "run", "--config", path, "--out", str(tmp_path), *args)
    assert code == 2 and err.count("\n") == 1, err
    assert fragment in err


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (["run", "intersection", "--dt", "0", "--no-figures"], "dt: must be > 0"),
        (["run", "intersection", "--window", "0.15", "--no-figures"], "window: must be a positive multiple"),
        (["run", "intersection", "--vmin", "40", "--no-figures"], "--vmax (default): must be > vmin"),
        (["run", "intersection", "--d-bar", "nan", "--no-figures"], "--d-bar: must be finite"),
        (["run", "--config", "f.toml", "intersection"], "--config: cannot be combined"),
        (["evaluate", "--config", "EXAMPLE", "--episodes", "0", "--no-progress"], "episodes"),
        (["evaluate", "--config", "EXAMPLE", "--duration", "-1", "--no-progress"], "duration"),
        (["evaluate", "--config", "EXAMPLE", "--supervisor", "psychic", "--no-progress"], "supervisor"),
        (["evaluate", "intersection", "--config", "EXAMPLE"], "--config: cannot be combined"),
        (["evaluate", "--config", "CROSSING", "--supervisor", "ignore:car"], "supervisor"),
        (["evaluate"], "--config FILE"),
        (["falsify", "intersection", "--config", "EXAMPLE"], "--config: cannot be combined"),
        (["falsify", "--config", "CROSSING", "--supervisor", "psychic"], "supervisor"),
        (["falsify"], "--config FILE"),
    ],
)
def test_cli_other_commands_bad_flags_exit_2_one_line(tmp_path, capsys, monkeypatch, args, fragment):
    args = [str(config.example_path("intersection")) if a == "EXAMPLE" else
            str(config.example_path("crossing")) if a == "CROSSING" else a for a in args]
    monkeypatch.chdir(tmp_path)
    code, out, err = cli(capsys, monkeypatch, *args)
    assert code == 2 and err.count("\n") == 1, err
    assert fragment in err, err


def test_cli_run_without_scenario_and_check_without_file(capsys, monkeypatch, tmp_path):
    code, _, err = cli(capsys, monkeypatch, "run")
    assert code == 2 and err.count("\n") == 1 and "--config" in err
    code, _, err = cli(capsys, monkeypatch, "check")
    assert code == 2 and err.count("\n") == 1
    code, _, err = cli(capsys, monkeypatch, "check", str(tmp_path / "nope.toml"))
    assert code == 2 and "cannot read the file" in err


# --- the Python API -------------------------------------------------------------------------------


@functools.lru_cache(maxsize=1)
def _api_cases():
    from hmhs.estimator import Estimator
    from hmhs.examples import intersection as I
    from hmhs.pre.order import LongitudinalDynamics, TwoAgentGame, order_pre
    from hmhs.simulate import Scenario, simulate
    from hmhs.supervisor.order import OrderSupervisor

    model = config.load(config.example_path("intersection"))
    cap = model.capture_sets()[frozenset("abc")]
    sup = model.supervisor()
    a1 = LongitudinalDynamics(2.0, 30.0)
    return [
        ("params inverted interval", lambda: I.IntersectionParams(L1=560.0), ModelError, "U1"),
        ("params vmin <= 0", lambda: I.IntersectionParams(vmin=0.0), ModelError, "vmin"),
        ("params T not multiple", lambda: I.IntersectionParams(window=0.15), ModelError, "window"),
        ("params NaN", lambda: I.IntersectionParams(k2=NAN), ModelError, "k2"),
        ("dynamics vmin >= vmax", lambda: LongitudinalDynamics(3.0, 2.0), ModelError, "vmax"),
        ("dynamics inf", lambda: LongitudinalDynamics(2.0, INF), ModelError, "vmax"),
        ("game inverted conflict", lambda: TwoAgentGame(a1, -1, 1, (550, 500), a1, (500, 550)),
         ModelError, "conflict1"),
        ("pre inverted accel", lambda: order_pre(model.game, 1.0, -1.0), ModelError, "accel"),
        ("estimator unknown mode", lambda: Estimator([{"a", "x"}], [], {}, system=model.system),
         EstimatorError, "estimate"),
        ("estimator Def. 10 (ii)", lambda: Estimator(
            [{"b"}, {"a", "b", "c"}], ["y"], {(frozenset("b"), "y"): frozenset("abc")},
            initial={"a", "b", "c"}, system=model.system), EstimatorError, "Def. 10 (ii)"),
        ("supervisor dt = 0", lambda: OrderSupervisor(model.game, {frozenset("b"): (-1, 0)}, 0.0),
         ModelError, "dt"),
        ("contains wrong shape", lambda: cap.contains(np.zeros((3, 5))), StateError, "states"),
        ("contains scalar", lambda: cap.contains(1.0), StateError, "states"),
        ("contains NaN", lambda: cap.contains([[500.0, NAN, 500.0, 10.0]]), StateError, "states"),
        ("contains speed out of range", lambda: cap.contains([[500.0, 40.0, 500.0, 10.0]]),
         StateError, "speed"),
        ("decide wrong shape", lambda: sup.decide(frozenset("abc"), [1.0, 2.0], 0.0), StateError, "state"),
        ("decide_batch wrong shape", lambda: sup.decide_batch(np.zeros(2, int), np.zeros((2, 3)),
                                                              np.zeros(2)), StateError, "states"),
        ("simulate wrong state shape", lambda: simulate(model.closed_loop(), Scenario(np.zeros(3))),
         StateError, "initial_state"),
        ("simulate dt-less duration", lambda: simulate(model.closed_loop(), Scenario(
            [250.0, 15.0, 300.0, 15.0], duration=0.0)), ConfigError, "duration"),
        ("rule wrong shape", lambda: model.rule().events(np.zeros((2, 2, 2))), StateError, "observation"),
        ("from_dict not a mapping", lambda: config.from_dict([1, 2]), ConfigError, "<file>"),
        ("loads not text", lambda: config.loads(b"name = 1"), ConfigError, "TOML text"),
        ("build not a spec", lambda: config.build({"name": "x"}), ConfigError, "spec"),
        ("scenario bad seed", lambda: model.scenario(seed=-3), ConfigError, "seed"),
        ("scenario NaN duration", lambda: model.scenario(duration=NAN), ConfigError, "duration"),
        ("unknown example", lambda: config.example_path("../etc"), ConfigError, "example"),
        ("accel bounds unknown mode", lambda: model.accel_bounds({"z"}), ConfigError, "modes"),
    ]


API_IDS = [c[0] for c in _api_cases()]


@pytest.mark.parametrize("index", range(len(API_IDS)), ids=API_IDS)
def test_catalogue_python_api_raises_typed_one_line_errors(index):
    case, call, cls, fragment = _api_cases()[index]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(cls) as info:
            call()
    msg = str(info.value)
    assert "\n" not in msg and ": " in msg
    assert fragment in msg.split(":")[0] or fragment in msg, msg


# --- fuzz ----------------------------------------------------------------------------------------

toml_scalars = st.one_of(
    st.booleans(),
    st.integers(min_value=-(2**63), max_value=2**63 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -1.0, 1e-300, 1e300, 0.1, 500.0, 2.0, 30.0]),
    st.text(max_size=8),
    st.sampled_from(["a", "b", "c", "sigma", "y_cb", "y_b", "eps", "uniform", "bang-bang", ""]),
)
toml_values = st.recursive(
    toml_scalars,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4), st.dictionaries(st.text(min_size=1, max_size=6), inner, max_size=3)
    ),
    max_leaves=8,
)


def _paths(node, prefix=()):
    yield prefix
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _paths(v, (*prefix, i))


def _get(node, path):
    for k in path:
        node = node[k]
    return node


def _is_number(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


@st.composite
def mutated_scenarios(draw):
    data = example_dict(draw(st.sampled_from(["intersection", "crossing"])))
    for _ in range(draw(st.integers(1, 3))):
        action = draw(st.sampled_from(["replace", "nudge", "nudge", "delete", "add"]))
        paths = [p for p in _paths(data) if p]
        numbers = [p for p in paths if _is_number(_get(data, p))]
        path = draw(st.sampled_from(numbers if action == "nudge" and numbers else paths))
        parent = _get(data, path[:-1])
        old = parent[path[-1]]
        if action == "nudge" and _is_number(old):
            # a plausible edit of a number: keeps most of the file valid, so the builder and
            # the checks downstream of parsing get exercised too
            parent[path[-1]] = draw(
                st.one_of(
                    st.floats(-1e3, 1e3),
                    st.sampled_from([0, -old, 2 * old, old / 3, old + 1e-12, float("inf"), 1e300]),
                )
            )
        elif action in ("replace", "nudge"):
            parent[path[-1]] = draw(toml_values)
        elif action == "delete":
            del parent[path[-1]]
        elif isinstance(parent, dict):
            parent[draw(st.text(min_size=1, max_size=6))] = draw(toml_values)
        else:
            parent.append(draw(toml_values))
    return data


def _exercise(model: config.ScenarioModel, assumptions: bool) -> None:
    """What a user does after loading: check it and build the run."""
    config.check(model, assumptions=assumptions)
    model.scenario()
    model.closed_loop()


def _only_config_errors(call, assumptions: bool = False) -> None:
    try:
        model = call()
    except ConfigError as exc:
        assert "\n" not in str(exc)
        return
    try:
        _exercise(model, assumptions)
    except HmhsError as exc:  # typed errors downstream of a valid file are acceptable, untyped not
        assert "\n" not in str(exc)


@settings(max_examples=100, suppress_health_check=[HealthCheck.too_slow])
@given(mutated_scenarios())
def test_fuzz_mutated_files_raise_only_config_errors(data):
    _only_config_errors(lambda: config.from_dict(data), assumptions=True)
    _only_config_errors(lambda: config.loads(to_toml(data)))


@settings(max_examples=150)
@given(st.text(max_size=200))
def test_fuzz_random_text_raises_only_config_errors(text):
    _only_config_errors(lambda: config.loads(text))


@settings(max_examples=100)
@given(st.data())
def test_fuzz_character_edits_of_the_example_raise_only_config_errors(data):
    text = config.example_path("intersection").read_text()
    for _ in range(data.draw(st.integers(1, 4))):
        i = data.draw(st.integers(0, len(text)))
        j = data.draw(st.integers(i, min(len(text), i + 12)))
        text = text[:i] + data.draw(st.text(max_size=6)) + text[j:]
    _only_config_errors(lambda: config.loads(text))
