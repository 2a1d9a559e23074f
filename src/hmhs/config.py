"""Scenario files: a two-agent order-preserving game with a hidden-mode agent, in TOML.

A scenario file describes, without Python, everything the intersection application of
Sec. IV-B / VIII is built from, for any conflict of the same kind (another intersection, a merge,
a crossing pedestrian):

``[agents.controlled]``
    vehicle 1 of Def. 22: ``p̈1 = k1 u − k2 v1² − k3`` (eq. (1)), speeds in ``[vmin, vmax]``,
    ``u ∈ [u_low, u_high]``, its conflict interval ``[L1, U1]``;
``[agents.uncontrolled]``
    vehicle 2 with hidden modes (Def. 1-4): ``p̈2 = βq + d``, ``|d| <= d_bar`` (eq. (2)), speeds in
    ``[vmin, vmax]``, its conflict interval ``[L2, U2]``, one table per mode (``beta``), the
    transitions ``R(q, σ) = q'`` and ``q̄o``;
``[estimator]``
    estimator modes (sets of modes), events, ``R̂`` and the moving-average detection rule
    (window ``T`` and one threshold per event) of Sec. VIII, checked against Def. 10;
``[supervisor]``
    the sampling step ``dt`` of the supervisor (eq. (3)-(4)) and of the estimator;
``[drivers]``
    the drivers' policies in a run: vehicle 1's desired input, vehicle 2's mode sequence,
    switch times and disturbance policy;
``[run]`` / ``[campaign]``
    closed-loop run and Monte Carlo settings.

Validation has two stages, both ending in :class:`hmhs.errors.ConfigError` whose one-line message
is the dotted field path and the violated constraint (``agents.controlled.vmin: must be > 0 ...
(got -1.0)``; with several errors the first one and the count): pydantic models
(``extra="forbid"``, so typos are errors, with a suggestion) check types and shapes; then
:func:`build` checks the cross-field constraints (intervals, speed bounds, mode names, Def. 10,
the multiple ``T = n dt``) and builds the very objects the Python API uses: ``TwoAgentGame``,
``HiddenModeSystem``, ``Estimator``, the detection rule, ``OrderSupervisor``, ``TwoVehicleLoop``
and ``hmhs.simulate.Scenario``.

Correctness of the detection rule (Def. 10 (i)) is checked, not assumed. The rule emits, at each
sample, the event with the lowest threshold θ_y that the average acceleration
``β(t) = (v2(t) − v2(t − T)) / T`` is below by the guard band. Vehicle 2's instantaneous
acceleration is ``β_{q(s)} + d(s)``, or 0 while it is held at a speed bound, and every mode active
in the window ``[t − T, t]`` is ``q(t)`` or a mode that can reach it. Hence, with ``Anc(q)`` the
modes that can reach ``q``, ``β(t) >= LB(q) = min(0, min_{q' ∈ Anc(q) ∪ {q}} β_q' − d̄)`` whenever
``q(t) = q``, and an event that removes ``q`` from the estimate is correct iff
``θ_y <= LB(q)``. For the paper (``βa = 0.6, βc = 0, d̄ = 0.4``) this gives ``LB(a) = 0`` and
``LB(c) = −0.4``: exactly the thresholds of Sec. VIII. Estimator modes must be closed under ``R``
(``Reach(q̂) = q̂``): a threshold rule cannot detect the hidden switch that would leave a
non-closed estimate, and then ε is the reset event Def. 10 asks for.
"""

from __future__ import annotations

import difflib
import math
import tomllib
import types
import typing
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError
from pydantic_core import PydanticCustomError

from hmhs import tolerances
from hmhs.detection import MovingAverageThresholdRule
from hmhs.errors import ConfigError, HmhsError, field_error

__all__ = [
    "ScenarioFile",
    "ScenarioModel",
    "MovingAverageThresholdRule",
    "CheckReport",
    "load",
    "loads",
    "from_dict",
    "parse",
    "build",
    "check",
    "example_path",
    "example_names",
    "template",
]

# --- value types ------------------------------------------------------------------------------


def _fail(constraint: str) -> PydanticCustomError:
    # the message template is the constraint itself; braces would be read as placeholders
    return PydanticCustomError("hmhs", constraint.replace("{", "(").replace("}", ")"))


#: Largest magnitude of a number in a scenario file: keeps products in the closed-form motion
#: (k1 u, k2 v², v² + 2 c Δp) far from overflow. 1e12 m, m/s, s: far beyond any physical scenario.
MAX_MAGNITUDE: float = 1e12
#: Most sampling steps in a run, a campaign episode or an estimator window (memory and time).
MAX_STEPS: int = 10_000_000
#: Largest scenario file read (bytes); the shipped files are a few KiB.
MAX_FILE_BYTES: int = 4 << 20


def _real(value: Any) -> float:
    """A finite real number (TOML integer or float; no bool, no string), |x| <= MAX_MAGNITUDE."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise _fail("must be a real number")
    try:
        x = float(value)
    except OverflowError:  # a TOML integer beyond the float range
        raise _fail(f"must have magnitude <= {MAX_MAGNITUDE:g}") from None
    if not math.isfinite(x):
        raise _fail("must be finite")
    if abs(x) > MAX_MAGNITUDE:
        raise _fail(f"must have magnitude <= {MAX_MAGNITUDE:g}")
    return x


def _time(value: Any) -> float:
    """A real number or ``inf`` (never), not NaN; finite values as in :func:`_real`."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise _fail("must be a real number (inf = never)")
    try:
        x = float(value)
    except OverflowError:
        raise _fail(f"must have magnitude <= {MAX_MAGNITUDE:g} (or be inf = never)") from None
    if math.isnan(x):
        raise _fail("must not be NaN")
    if math.isfinite(x) and abs(x) > MAX_MAGNITUDE:
        raise _fail(f"must have magnitude <= {MAX_MAGNITUDE:g} (or be inf = never)")
    return x


def _pair(value: Any) -> tuple[float, float]:
    if not isinstance(value, list | tuple) or len(value) != 2:
        raise _fail("must be an array [lo, hi] of two real numbers")
    out = []
    for v in value:
        try:
            out.append(_real(v))
        except PydanticCustomError as exc:
            raise _fail(f"[lo, hi] entries {exc.message()}") from None
    return (out[0], out[1])


def _state(value: Any) -> tuple[float, float, float, float]:
    if not isinstance(value, list | tuple) or len(value) != 4:
        what = f"{len(value)} entries" if isinstance(value, list | tuple) else "a " + type(value).__name__
        raise _fail(f"must be an array [p1, v1, p2, v2] of 4 real numbers, not {what}")
    out = []
    for v in value:
        try:
            out.append(_real(v))
        except PydanticCustomError as exc:
            raise _fail(f"entries {exc.message()}") from None
    return (out[0], out[1], out[2], out[3])


def _disturbance(value: Any) -> str | float:
    if isinstance(value, str):
        if value not in ("uniform", "bang-bang"):
            raise _fail("must be 'uniform', 'bang-bang' or a number in [-d_bar, d_bar]")
        return value
    try:
        return _real(value)
    except PydanticCustomError:
        raise _fail("must be 'uniform', 'bang-bang' or a finite number in [-d_bar, d_bar]") from None


def _int(value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise _fail("must be an integer")
    return value


Real = Annotated[float, BeforeValidator(_real)]
Time = Annotated[float, BeforeValidator(_time)]
Pair = Annotated[tuple[float, float], BeforeValidator(_pair)]
State = Annotated[tuple[float, float, float, float], BeforeValidator(_state)]
Disturbance = Annotated[str | float, BeforeValidator(_disturbance)]
Int = Annotated[int, BeforeValidator(_int)]
Name = Annotated[str, Field(strict=True)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=False)


# --- the file's schema ------------------------------------------------------------------------


class _ControlledVehicle(_Strict):
    """``p̈ = k1 u − k2 v² − k3``, speed in ``[vmin, vmax]``, ``u ∈ [u_low, u_high]`` (eq. (1))."""

    vmin: Real
    vmax: Real
    k1: Real = 1.0
    k2: Real = 0.0
    k3: Real = 0.0
    u_low: Real
    u_high: Real


class ControlledAgent(_ControlledVehicle):
    """Vehicle 1 (controlled) of a two-agent file, with its conflict interval ``[L1, U1]``."""

    name: Name = "vehicle 1"
    conflict: Pair


class HiddenMode(_Strict):
    """One hidden mode q of vehicle 2: nominal acceleration ``βq`` (eq. (2))."""

    beta: Real


class ModeTransition(_Strict):
    """``R(from, event) = to`` (Def. 1)."""

    source: Name = Field(alias="from")
    event: Name
    target: Name = Field(alias="to")


class UncontrolledAgent(_Strict):
    """Vehicle 2 (hidden modes): ``p̈2 = βq + d``, ``|d| <= d_bar``, speed in ``[vmin, vmax]``."""

    name: Name = "vehicle 2"
    vmin: Real
    vmax: Real
    conflict: Pair
    d_bar: Real
    modes: dict[Name, HiddenMode]
    transitions: tuple[ModeTransition, ...] = ()
    initial_modes: tuple[Name, ...] | None = None


class Agents(_Strict):
    controlled: ControlledAgent
    uncontrolled: UncontrolledAgent


class EstimateTransition(_Strict):
    """``R̂(from, event) = to`` (Def. 10); estimates are written as arrays of mode names."""

    source: tuple[Name, ...] = Field(alias="from")
    event: Name
    target: tuple[Name, ...] = Field(alias="to")


class MovingAverageRuleConfig(_Strict):
    """Detection rule of Sec. VIII: thresholds on ``β(t) = (v2(t) − v2(t − T)) / T``."""

    kind: Literal["moving_average"] = "moving_average"
    window: Real
    thresholds: dict[Name, Real]


class EstimatorConfig(_Strict):
    modes: tuple[tuple[Name, ...], ...]
    initial: tuple[Name, ...] | None = None
    transitions: tuple[EstimateTransition, ...] = ()
    rule: MovingAverageRuleConfig


class SupervisorConfig(_Strict):
    dt: Real


def _bounds(value: Any) -> float | tuple[float, ...]:
    """One error bound for every vehicle, or an array (controlled vehicle first)."""
    if isinstance(value, list | tuple):
        return tuple(_real(v) for v in value)
    return _real(value)


class MeasurementConfig(_Strict):
    """``[measurement]``: error bounds, delays, simulated error policy, envelope (docs/noise.md)."""

    position_error: Annotated[float | tuple[float, ...], BeforeValidator(_bounds)] = 0.0
    speed_error: Annotated[float | tuple[float, ...], BeforeValidator(_bounds)] = 0.0
    measurement_delay: Real = 0.0
    actuation_delay: Real = 0.0
    error_policy: Literal["random", "bias", "adversarial"] = "random"
    ignore_errors: bool = False
    envelope: Pair | None = None


class ControlledDriver(_Strict):
    """Vehicle 1's driver: a constant desired input, or a schedule of ``[time, input]`` pairs."""

    desired_input: Real | None = None
    schedule: tuple[Pair, ...] | None = None


class UncontrolledDriver(_Strict):
    """Vehicle 2's hidden driver: the mode sequence, its switch times, the disturbance policy."""

    mode_sequence: tuple[Name, ...] | None = None
    switch_times: tuple[Time, ...] = ()
    disturbance: Disturbance = "uniform"


class Drivers(_Strict):
    controlled: ControlledDriver = ControlledDriver(desired_input=0.0)
    uncontrolled: UncontrolledDriver = UncontrolledDriver()


class RunConfig(_Strict):
    initial_state: State
    duration: Real = 60.0
    seed: Int = 0
    supervised: Annotated[bool, Field(strict=True)] = True


def _supervisors(value: Any) -> str | tuple[str, ...]:
    if isinstance(value, str):
        return value
    if isinstance(value, list | tuple) and value and all(isinstance(v, str) for v in value):
        return tuple(value)
    raise _fail("must be \"all\" or a non-empty array of supervisor names")


class CampaignConfig(_Strict):
    """Monte Carlo settings of ``hmhs evaluate`` (``hmhs.campaign.CampaignSpec``).

    ``distribution`` holds fields of ``hmhs.campaign.EpisodeDistribution`` (episode sampling
    ranges and weights); unset fields keep that class's defaults.
    """

    episodes: Int = 1000
    seed: Int = 0
    chunk_size: Int = 5000
    duration: Real | None = None
    supervisors: Annotated[str | tuple[str, ...], BeforeValidator(_supervisors)] = "all"
    disturbance_scale: Real = 1.0
    distribution: dict[Name, Any] = {}


class ScenarioFile(_Strict):
    """Root of a scenario file (see the module docstring and ``docs/scenarios.md``)."""

    name: Name
    description: Name = ""
    agents: Agents
    estimator: EstimatorConfig
    supervisor: SupervisorConfig
    drivers: Drivers = Drivers()
    run: RunConfig
    campaign: CampaignConfig = CampaignConfig()
    measurement: MeasurementConfig | None = None


# --- pydantic errors -> one-line ConfigError ----------------------------------------------------


_PHRASES = {
    "missing": "is required",
    "model_type": "must be a table",
    "model_attributes_type": "must be a table",
    "dict_type": "must be a table",
    "tuple_type": "must be an array",
    "list_type": "must be an array",
    "string_type": "must be a string",
    "bool_type": "must be true or false",
    "int_type": "must be an integer",
    "float_type": "must be a real number",
}


class _Short:
    """``repr`` of a user value cut to one short line."""

    def __init__(self, value: object) -> None:
        self.value = value

    def __repr__(self) -> str:
        text = repr(self.value)
        return text if len(text) <= 60 else text[:57] + "..."


def _path(loc: Sequence[Any]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            text = str(part)
            if not text or not text.isprintable() or any(c in text for c in " .[]\"'"):
                text = repr(text)  # a user's odd key stays on one line and unambiguous
            out += ("." if out else "") + text
    return out or "<file>"


def _unwrap(annotation: Any) -> list[Any]:
    """The model classes reachable one level down an annotation (through Optional, tuple, dict)."""
    origin = typing.get_origin(annotation)
    if origin is Annotated:
        return _unwrap(typing.get_args(annotation)[0])
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    if origin in (typing.Union, types.UnionType, tuple, dict, list):
        out = []
        for arg in typing.get_args(annotation):
            if arg is not Ellipsis:
                out.extend(_unwrap(arg))
        return out
    return []


def _allowed_keys(loc: Sequence[Any], root: type[BaseModel] | None = None) -> list[str]:
    """Keys allowed in the table at ``loc`` (for 'did you mean' on a typo)."""
    current: list[type[BaseModel]] = [root or ScenarioFile]
    for part in loc:
        if isinstance(part, int):
            continue
        nxt: list[type[BaseModel]] = []
        for model in current:
            for name, info in model.model_fields.items():
                if part in (name, info.alias):
                    nxt.extend(_unwrap(info.annotation))
        # no field of that name: a free dict key (a mode name), whose value model is current
        current = nxt or current
    keys: list[str] = []
    for model in current:
        keys.extend(info.alias or name for name, info in model.model_fields.items())
    return keys


def _from_validation(exc: ValidationError, root: type[BaseModel] | None = None) -> ConfigError:
    errors = exc.errors(include_url=False)
    # a typo shows up twice (unknown key + missing key): name the typo, with its suggestion
    first = next((e for e in errors if e["type"] == "extra_forbidden"), errors[0])
    loc = tuple(first["loc"])
    kind = first["type"]
    value: object = _Short(first.get("input"))
    if kind == "extra_forbidden":
        allowed = _allowed_keys(loc[:-1], root)
        close = difflib.get_close_matches(str(loc[-1]), allowed, n=1)
        hint = f"; did you mean {close[0]!r}?" if close else f"; allowed: {sorted(set(allowed))}"
        constraint = "unknown key" + hint
        value = None
    elif kind == "missing":
        constraint, value = "is required", None
    elif kind == "hmhs":
        constraint = first["msg"]
    elif kind == "literal_error":
        constraint = f"must be one of {first.get('ctx', {}).get('expected', '')}"
    else:
        msg = str(first["msg"])
        constraint = _PHRASES.get(kind, msg.replace("Input should be", "must be"))
    if len(errors) > 1:
        constraint += f" [1 of {len(errors)} errors]"
    err = field_error(ConfigError, _path(loc), constraint, value)
    assert isinstance(err, ConfigError)
    return err


def _err(path: str, constraint: str, value: object = None) -> ConfigError:
    err = field_error(ConfigError, path, constraint, None if value is None else _Short(value))
    assert isinstance(err, ConfigError)
    return err


# --- reading -------------------------------------------------------------------------------------


def parse(data: Mapping[str, Any]) -> ScenarioFile | SceneFile:
    """Validate the types and shapes of a scenario mapping (stage 1 of 2; see :func:`build`).

    A mapping whose ``agents`` is an array of tables is a scene file (:func:`parse_scene`).

    Raises
    ------
    ConfigError
        The dotted field path and the constraint of the first error (and the error count).
    """
    if not isinstance(data, Mapping):
        raise _err("<file>", "must be a table of sections", type(data).__name__)
    if isinstance(data.get("agents"), list):
        return parse_scene(data)
    try:
        return ScenarioFile.model_validate(dict(data))
    except ValidationError as exc:
        raise _from_validation(exc) from None
    except RecursionError:
        raise _err("<file>", "is nested too deeply") from None


def _toml(text: str, source: str) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        msg = str(exc)
        if msg.endswith("(at end of document)"):
            # Python 3.11's tomllib gives no position there; the end is a line and column too
            lines = text.split("\n")
            msg = msg[: -len(")")] + f", line {len(lines)}, column {len(lines[-1]) + 1})"
        raise _err(source, f"TOML syntax error: {msg}") from None
    except ValueError as exc:  # tomllib lets some conversions through (an integer of > 4300 digits)
        raise _err(source, f"TOML value error: {' '.join(str(exc).split())[:120]}") from None
    except RecursionError:
        raise _err(source, "TOML syntax error: nested too deeply") from None


def from_dict(data: Mapping[str, Any], source: str | None = None) -> ScenarioModel | SceneModel:
    """Validate a scenario given as a mapping (the parsed TOML) and build its objects.

    A file whose ``agents`` is an array of tables (``[[agents]]``) is a scene file of N agents
    (:class:`SceneFile`, built into a :class:`SceneModel` holding an ``hmhs.scene.Scene``);
    otherwise it is the two-agent format (:class:`ScenarioFile`).
    """
    spec = parse(data)
    if isinstance(spec, SceneFile):
        return build_scene(spec, source=source)
    return build(spec, source=source)


def loads(text: str, source: str = "<string>") -> ScenarioModel:
    """Parse, validate and build a scenario from TOML text."""
    if not isinstance(text, str):
        raise _err(source, "must be TOML text (str)", type(text).__name__)
    return from_dict(_toml(text, source), source=source)


def load(path: str | Path) -> ScenarioModel:
    """Read, validate and build a scenario file.

    Raises
    ------
    ConfigError
        Unreadable file, invalid UTF-8, a TOML syntax error (with line and column), or any
        violated constraint (dotted field path + constraint, one line).
    """
    from hmhs.safeio import read_regular

    p = Path(path)
    # a regular file (a FIFO or device would block or never end), of a sane size
    raw = read_regular(p, limit=MAX_FILE_BYTES, field=str(p), follow=True, what="the file")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise _err(str(p), f"is not UTF-8 text (byte {exc.start})") from None
    return loads(text.removeprefix("\ufeff"), source=str(p))  # a UTF-8 byte order mark: allowed


# --- stage 2: cross-field checks ---------------------------------------------------------------


def _interval(path: str, pair: tuple[float, float], what: str = "lo < hi") -> None:
    if not pair[0] < pair[1]:
        raise _err(path, f"must satisfy {what} (an interval [lo, hi] with lo < hi)", list(pair))


def _speeds(path: str, vmin: float, vmax: float) -> None:
    if vmin <= 0:
        raise _err(
            f"{path}.vmin",
            "must be > 0 (the exact Pre of Prop. 15 needs speeds >= zeta > 0: positions strictly "
            "increase)",
            vmin,
        )
    if not vmin < vmax:
        raise _err(f"{path}.vmax", f"must be > vmin = {vmin!r}", vmax)


def _ancestors(transitions: Mapping[tuple[str, str], str], mode: str) -> frozenset[str]:
    """Modes that can reach ``mode`` through ``R`` (``mode`` included)."""
    preds: dict[str, set[str]] = {}
    for (src, _), dst in transitions.items():
        preds.setdefault(dst, set()).add(src)
    seen = {mode}
    stack = [mode]
    while stack:
        for q in preds.get(stack.pop(), ()):
            if q not in seen:
                seen.add(q)
                stack.append(q)
    return frozenset(seen)


def _fmt(modes: Sequence[str] | frozenset[str]) -> str:
    return "{" + ",".join(modes if not isinstance(modes, frozenset) else sorted(modes)) + "}"


def _check_agents(spec: ScenarioFile) -> None:
    c, u = spec.agents.controlled, spec.agents.uncontrolled
    base = "agents.controlled"
    _speeds(base, c.vmin, c.vmax)
    if c.k1 <= 0:
        raise _err(f"{base}.k1", "must be > 0 (the flow must be order preserving in u, Def. 22)", c.k1)
    if c.k2 < 0:
        raise _err(f"{base}.k2", "must be >= 0", c.k2)
    if not c.u_low < c.u_high:
        raise _err(f"{base}.u_high", f"must be > u_low = {c.u_low!r}", c.u_high)
    _interval(f"{base}.conflict", c.conflict, "L1 < U1")
    base = "agents.uncontrolled"
    _speeds(base, u.vmin, u.vmax)
    _interval(f"{base}.conflict", u.conflict, "L2 < U2")
    if u.d_bar <= 0:
        raise _err(f"{base}.d_bar", "must be > 0", u.d_bar)
    if not u.modes:
        raise _err(f"{base}.modes", "must define at least one hidden mode")
    for name in u.modes:
        if not name or name == "eps":
            raise _err(f"{base}.modes", "mode names must be non-empty and not 'eps'", name)
    names = list(u.modes)
    seen: set[tuple[str, str]] = set()
    for i, tr in enumerate(u.transitions):
        where = f"{base}.transitions[{i}]"
        for key, mode in (("from", tr.source), ("to", tr.target)):
            if mode not in u.modes:
                raise _err(f"{where}.{key}", f"unknown mode; modes are {names}", mode)
        if not tr.event or tr.event == "eps":
            raise _err(f"{where}.event", "must be a non-empty event name other than 'eps'", tr.event)
        if (tr.source, tr.event) in seen:
            raise _err(where, "duplicate (from, event): R must be a function", [tr.source, tr.event])
        seen.add((tr.source, tr.event))
    if u.initial_modes is not None:
        if not u.initial_modes:
            raise _err(f"{base}.initial_modes", "must hold at least one mode")
        for i, mode in enumerate(u.initial_modes):
            if mode not in u.modes:
                raise _err(f"{base}.initial_modes[{i}]", f"unknown mode; modes are {names}", mode)


def _check_estimator(spec: ScenarioFile, transitions: Mapping[tuple[str, str], str]) -> None:
    from hmhs.model import reach

    u = spec.agents.uncontrolled
    est = spec.estimator
    names = list(u.modes)
    if not est.modes:
        raise _err("estimator.modes", "must hold at least one estimator mode")
    sets: list[frozenset[str]] = []
    for i, q in enumerate(est.modes):
        where = f"estimator.modes[{i}]"
        if not q:
            raise _err(where, "an estimator mode must be a non-empty set of modes")
        for j, mode in enumerate(q):
            if mode not in u.modes:
                raise _err(f"{where}[{j}]", f"unknown mode; modes are {names}", mode)
        fq = frozenset(q)
        if len(fq) != len(q):
            raise _err(where, "lists a mode twice", list(q))
        if fq in sets:
            raise _err(where, f"duplicates estimator mode {sets.index(fq)}", list(q))
        closure = reach(transitions, fq)
        if closure != fq:
            raise _err(
                where,
                f"must be closed under the mode transitions (Reach = {_fmt(closure)}): a threshold "
                "rule cannot detect the hidden switch that leaves it (Def. 10 (i))",
                list(q),
            )
        sets.append(fq)

    def estimate(path: str, q: Sequence[str]) -> frozenset[str]:
        fq = frozenset(q)
        if fq not in sets:
            raise _err(path, "is not one of estimator.modes", list(q))
        return fq

    rule = est.rule
    for event in rule.thresholds:
        if not event or event == "eps":
            raise _err("estimator.rule.thresholds", "event names must be non-empty and not 'eps'", event)
    events = list(rule.thresholds)
    if not events:
        raise _err("estimator.rule.thresholds", "must define at least one event threshold")
    seen: set[tuple[frozenset[str], str]] = set()
    d_bar = u.d_bar
    for i, tr in enumerate(est.transitions):
        where = f"estimator.transitions[{i}]"
        src = estimate(f"{where}.from", tr.source)
        dst = estimate(f"{where}.to", tr.target)
        if tr.event not in rule.thresholds:
            raise _err(f"{where}.event", f"unknown event; events (estimator.rule.thresholds) are {events}",
                       tr.event)
        if (src, tr.event) in seen:
            raise _err(where, "duplicate (from, event): R-hat must be a function", tr.event)
        seen.add((src, tr.event))
        allowed = reach(transitions, src)
        if not dst <= allowed:
            raise _err(
                f"{where}.to",
                f"Def. 10 (ii) requires R-hat(q, y) within Reach(q) = {_fmt(allowed)}",
                list(tr.target),
            )
        theta = rule.thresholds[tr.event]
        for q in sorted(src - dst, key=names.index):
            bound = _accel_lower_bound(spec, transitions, q)
            if theta > bound:
                raise _err(
                    f"estimator.rule.thresholds.{tr.event}",
                    f"must be <= {bound!r} for {where} to be correct (Def. 10 (i)): in mode {q!r} the "
                    f"average acceleration can be as low as min(0, beta - d_bar) = {bound!r} "
                    f"(d_bar = {d_bar!r}, over {q!r} and the modes that reach it)",
                    theta,
                )
    initial = sets[0] if est.initial is None else estimate("estimator.initial", est.initial)
    q0 = frozenset(u.initial_modes) if u.initial_modes is not None else frozenset(u.modes)
    if not q0 <= initial:
        raise _err(
            "estimator.initial",
            f"must contain the initial modes {_fmt([m for m in names if m in q0])} (Def. 10 (i) at t = 0)",
            list(initial),
        )
    if rule.window <= 0:
        raise _err("estimator.rule.window", "must be > 0 (a zero-length window measures nothing)",
                   rule.window)
    dt = spec.supervisor.dt
    steps = tolerances.steps_of(rule.window, dt) if dt > 0 else None
    if steps is None:
        raise _err("estimator.rule.window", f"must be a positive multiple of supervisor.dt = {dt!r}",
                   rule.window)
    if steps > MAX_STEPS:
        raise _err("estimator.rule.window", f"must span at most {MAX_STEPS} steps of supervisor.dt",
                   rule.window)


def _accel_lower_bound(spec: ScenarioFile, transitions: Mapping[tuple[str, str], str], mode: str) -> float:
    """``LB(q) = min(0, min over Anc(q) ∪ {q} of β − d̄)`` (module docstring)."""
    u = spec.agents.uncontrolled
    return min(0.0, min(u.modes[m].beta for m in _ancestors(transitions, mode)) - u.d_bar)


def _check_run(spec: ScenarioFile, transitions: Mapping[tuple[str, str], str]) -> tuple[str, ...]:
    c, u = spec.agents.controlled, spec.agents.uncontrolled
    names = list(u.modes)
    if spec.supervisor.dt <= 0:
        raise _err("supervisor.dt", "must be > 0", spec.supervisor.dt)
    dt = spec.supervisor.dt
    drv = spec.drivers.controlled
    if (drv.desired_input is None) == (drv.schedule is None):
        raise _err("drivers.controlled", "must set exactly one of desired_input or schedule")
    inputs = [drv.desired_input] if drv.schedule is None else [s[1] for s in drv.schedule]
    if drv.schedule is not None:
        if not drv.schedule:
            raise _err("drivers.controlled.schedule", "must hold at least one [time, input] pair")
        times = [s[0] for s in drv.schedule]
        if times[0] != 0:
            raise _err("drivers.controlled.schedule[0]", "must start at time 0", list(drv.schedule[0]))
        for i in range(1, len(times)):
            if times[i] <= times[i - 1]:
                raise _err(f"drivers.controlled.schedule[{i}]", "times must be increasing", times[i])
    for i, value in enumerate(inputs):
        if not c.u_low <= value <= c.u_high:
            where = "drivers.controlled.desired_input" if drv.schedule is None else \
                f"drivers.controlled.schedule[{i}]"
            raise _err(where, f"input must lie in [u_low, u_high] = [{c.u_low}, {c.u_high}]", value)

    hid = spec.drivers.uncontrolled
    base = "drivers.uncontrolled"
    if hid.mode_sequence is None:
        seq = _default_sequence(names, transitions, u.initial_modes)
    else:
        seq = hid.mode_sequence
        if not seq:
            raise _err(f"{base}.mode_sequence", "must hold at least one mode")
        for i, mode in enumerate(seq):
            if mode not in u.modes:
                raise _err(f"{base}.mode_sequence[{i}]", f"unknown mode; modes are {names}", mode)
        for i in range(1, len(seq)):
            if not any(src == seq[i - 1] and dst == seq[i] for (src, _), dst in transitions.items()):
                raise _err(
                    f"{base}.mode_sequence[{i}]",
                    f"no transition from {seq[i - 1]!r} to {seq[i]!r} in agents.uncontrolled.transitions",
                    seq[i],
                )
    q0 = set(u.initial_modes) if u.initial_modes is not None else set(names)
    if seq[0] not in q0:
        raise _err(f"{base}.mode_sequence[0]", f"must be an initial mode {sorted(q0)}", seq[0])
    sw = hid.switch_times
    if len(sw) != len(seq) - 1:
        raise _err(
            f"{base}.switch_times",
            f"must hold one time per switch of the mode sequence ({len(seq) - 1}; inf = never)",
            list(sw),
        )
    for i, t in enumerate(sw):
        if t < 0 or (i and t < sw[i - 1]):
            raise _err(f"{base}.switch_times[{i}]", "must be >= 0 and nondecreasing", t)
    _check_disturbance(f"{base}.disturbance", hid.disturbance, u.d_bar)

    run = spec.run
    if run.duration < dt:
        raise _err("run.duration", f"must be >= supervisor.dt = {dt!r}", run.duration)
    if run.duration / dt > MAX_STEPS:
        raise _err("run.duration", f"must span at most {MAX_STEPS} steps of supervisor.dt", run.duration)
    _check_state("run.initial_state", run.initial_state, spec)
    if run.seed < 0:
        raise _err("run.seed", "must be >= 0", run.seed)
    _check_campaign(spec)
    return tuple(seq)


def _check_campaign(spec: ScenarioFile) -> None:
    """``[campaign]`` against ``hmhs.campaign`` (CampaignSpec / EpisodeDistribution checks)."""
    import dataclasses

    camp = spec.campaign
    for name in ("episodes", "chunk_size"):
        if getattr(camp, name) < 1:
            raise _err(f"campaign.{name}", "must be >= 1", getattr(camp, name))
    if camp.seed < 0:
        raise _err("campaign.seed", "must be >= 0", camp.seed)
    if camp.duration is not None and camp.duration < spec.supervisor.dt:
        raise _err("campaign.duration", f"must be >= supervisor.dt = {spec.supervisor.dt!r}", camp.duration)
    if camp.duration is not None and camp.duration / spec.supervisor.dt > MAX_STEPS:
        raise _err("campaign.duration", f"must span at most {MAX_STEPS} steps of supervisor.dt",
                   camp.duration)
    if camp.disturbance_scale <= 0:
        raise _err("campaign.disturbance_scale", "must be > 0", camp.disturbance_scale)
    try:
        from hmhs.campaign.core import check_supervisors
        from hmhs.campaign.episodes import EpisodeDistribution
    except ImportError:  # pragma: no cover - the campaign module is optional for scenario files
        return
    try:
        check_supervisors(camp.supervisors)
    except HmhsError as exc:
        raise ConfigError(f"campaign.{' '.join(str(exc).split())}") from None
    allowed = [f.name for f in dataclasses.fields(EpisodeDistribution)]
    for key in camp.distribution:
        if key not in allowed:
            close = difflib.get_close_matches(key, allowed, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else f"; allowed: {allowed}"
            raise _err(f"campaign.distribution.{key}", "unknown key" + hint)
    try:
        EpisodeDistribution(**_tuples(camp.distribution))
    except HmhsError as exc:
        raise ConfigError(f"campaign.distribution.{' '.join(str(exc).split())}") from None
    except (TypeError, ValueError, AttributeError) as exc:  # a value of a shape the class rejects untyped
        raise _err("campaign.distribution", f"invalid value ({type(exc).__name__}: {exc})") from None


def _tuples(value: Any) -> Any:
    """TOML arrays -> tuples (the campaign dataclasses take tuples), recursively."""
    if isinstance(value, list | tuple):
        return tuple(_tuples(v) for v in value)
    if isinstance(value, dict):
        return {k: _tuples(v) for k, v in value.items()}
    return value


def _check_disturbance(path: str, value: str | float, d_bar: float) -> None:
    if not isinstance(value, str) and abs(value) > d_bar:
        raise _err(path, f"must lie in [-d_bar, d_bar] = [{-d_bar}, {d_bar}]", value)


def _check_state(path: str, x: Sequence[float], spec: ScenarioFile) -> None:
    for i, agent in ((1, spec.agents.controlled), (3, spec.agents.uncontrolled)):
        if not agent.vmin <= x[i] <= agent.vmax:
            which = "controlled" if i == 1 else "uncontrolled"
            raise _err(
                f"{path}[{i}]",
                f"speed must lie in [vmin, vmax] = [{agent.vmin}, {agent.vmax}] of agents.{which}",
                x[i],
            )


def _default_sequence(
    names: list[str], transitions: Mapping[tuple[str, str], str], initial: Sequence[str] | None
) -> tuple[str, ...]:
    """The chain of modes from the first initial mode while each mode has one successor."""
    start = names[0] if initial is None else next(m for m in names if m in initial)
    seq = [start]
    while True:
        succ = sorted({dst for (src, _), dst in transitions.items() if src == seq[-1] and dst != src},
                      key=names.index)
        if not succ:
            return tuple(seq)
        if len(succ) > 1 or succ[0] in seq:
            raise _err(
                "drivers.uncontrolled.mode_sequence",
                f"is required: the modes do not form a simple chain from {start!r}",
            )
        seq.append(succ[0])


# --- the built scenario --------------------------------------------------------------------------


def _error_setting(m: MeasurementConfig | None, seed: int, dt: float) -> Any:
    """A ``[measurement]`` table as an ``hmhs.measurement.ErrorSetting`` (None if absent; errors
    name ``measurement.<field>``)."""
    if m is None:
        return None
    from hmhs.measurement import setting_from_options

    return setting_from_options(
        m.position_error, m.speed_error, m.measurement_delay, m.actuation_delay, m.error_policy,
        m.ignore_errors, envelope=m.envelope, seed=seed, dt=dt, prefix="measurement.",
    )


@dataclass(frozen=True)
class ScenarioModel:
    """A validated scenario and the library objects built from it.

    Attributes
    ----------
    spec : ScenarioFile
        The validated file.
    source : str or None
        Where it came from (file path).
    game : TwoAgentGame
        Def. 22 / Prop. 15 (``hmhs.pre.order``).
    system : HiddenModeSystem
        H of Def. 1-4: the hidden modes, ``x = (p1, v1, p2, v2)``, ``Bad`` = the conflict box.
    estimator : Estimator
        Validated against Def. 10 on ``system``.
    mode_sequence : tuple of str
        The hidden driver's modes in a run (``drivers.uncontrolled``).
    """

    spec: ScenarioFile
    source: str | None
    game: Any
    system: Any
    estimator: Any
    mode_sequence: tuple[str, ...]

    @property
    def measurement(self) -> Any:
        """The ``[measurement]`` table as an ``hmhs.measurement.ErrorSetting`` (None if absent)."""
        return _error_setting(self.spec.measurement, self.spec.run.seed, self.dt)

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def agent_names(self) -> tuple[str, str]:
        """Display names of the controlled and the uncontrolled agent (figures)."""
        return (self.spec.agents.controlled.name, self.spec.agents.uncontrolled.name)

    @property
    def dt(self) -> float:
        return self.spec.supervisor.dt

    @property
    def beta(self) -> dict[str, float]:
        """Nominal acceleration ``βq`` per hidden mode."""
        return {q: m.beta for q, m in self.spec.agents.uncontrolled.modes.items()}

    @property
    def d_bar(self) -> float:
        return self.spec.agents.uncontrolled.d_bar

    def accel_bounds(self, modes: frozenset[str] | set[str]) -> tuple[float, float]:
        """``(min βq − d̄, max βq + d̄)`` over ``modes`` (as ``intersection.accel_bounds``)."""
        modes = frozenset(modes)
        if not modes or not modes <= set(self.beta):
            raise _err("modes", f"must be a non-empty subset of {list(self.beta)}", sorted(modes))
        betas = [self.beta[q] for q in modes]
        return (min(betas) - self.d_bar, max(betas) + self.d_bar)

    def rule(self, speed_error: float = 0.0) -> MovingAverageThresholdRule:
        """A fresh detection rule (``estimator.rule``); thresholds lowered by ``2 ē_v / T`` for
        speed readings with errors up to ``speed_error`` (docs/noise.md)."""
        r = self.spec.estimator.rule
        return MovingAverageThresholdRule(
            r.window,
            self.dt,
            [(self.estimator.event_index(e), t) for e, t in r.thresholds.items()],
            self.game.agent2.vmax,
            speed_error=speed_error,
        )

    def pre_operator(self) -> Callable:
        """``Pre(q̄, Bad)`` of Prop. 15 for a set of modes (``order_pre_operator``)."""
        from hmhs.pre.order import order_pre_operator

        return order_pre_operator(self.game, self.accel_bounds)

    def capture_sets(self) -> Mapping[frozenset[str], Any]:
        """``Ĉ_q̂ = Pre(Reach(q̂), Bad)`` for every estimator mode (Lemma 1 + Prop. 15)."""
        from hmhs.capture import capture_sets

        return capture_sets(
            self.estimator, self.system.unsafe, self.pre_operator(), method="lemma1", system=self.system
        )

    def supervisor(self) -> Any:
        """``OrderSupervisor`` (eq. (3)-(4)) with the acceleration bounds of ``Reach(q̂)``."""
        from hmhs.supervisor.order import OrderSupervisor

        bounds = {q: self.accel_bounds(self.system.reach(q)) for q in self.estimator.modes}
        return OrderSupervisor(self.game, bounds, self.dt)

    @property
    def estimate_names(self) -> tuple[str, ...]:
        """Display names of the estimates (file order; modes sorted: ``hmhs.capture.describe_estimate``)."""
        from hmhs.capture import describe_estimate

        return tuple(describe_estimate(q) for q in self.spec.estimator.modes)

    def closed_loop(self, *, supervised: bool | None = None) -> Any:
        """The ``TwoVehicleLoop`` of ``hmhs.simulate`` (supervisor per ``run.supervised``); with a
        ``[measurement]`` table the supervised loop senses through it (``TwoVehicleLoop.measurement``;
        the rule's thresholds allow for the speed error unless ``ignore_errors``)."""
        from hmhs.simulate import TwoVehicleLoop

        sup = self.spec.run.supervised if supervised is None else bool(supervised)
        setting = self.measurement if sup else None
        ev = float(setting.model.errors(2)[1][1]) if setting is not None and setting.robust else 0.0
        return TwoVehicleLoop(
            agent1=self.game.agent1,
            agent2=self.game.agent2,
            conflict1=self.game.conflict1,
            conflict2=self.game.conflict2,
            u_bounds=(self.game.u_low, self.game.u_high),
            modes=self.mode_sequence,
            beta=tuple(self.beta[q] for q in self.mode_sequence),
            d_bar=self.d_bar,
            dt=self.dt,
            estimator=self.estimator,
            rule_factory=(lambda: self.rule(speed_error=ev)) if ev else self.rule,
            supervisor=self.supervisor() if sup else None,
            capture=self.capture_sets(),
            estimate_names=self.estimate_names,
            measurement=setting,
        )

    def scenario(self, *, duration: float | None = None, seed: int | None = None) -> Any:
        """The ``hmhs.simulate.Scenario`` of ``[run]`` and ``[drivers]`` (overrides optional)."""
        from hmhs.simulate import Scenario

        run = self.spec.run
        drv = self.spec.drivers
        if duration is not None:
            d = _real_option("duration", duration)
            if d < self.dt:
                raise _err("duration", f"must be >= supervisor.dt = {self.dt!r}", d)
            if d / self.dt > MAX_STEPS:
                raise _err("duration", f"must span at most {MAX_STEPS} steps of supervisor.dt", d)
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
            raise _err("seed", "must be a nonnegative integer", seed)
        desired: Any = drv.controlled.desired_input
        if drv.controlled.schedule is not None:
            desired = _schedule_policy(drv.controlled.schedule)
        return Scenario(
            initial_state=run.initial_state,
            switch_times=drv.uncontrolled.switch_times,
            duration=float(run.duration if duration is None else duration),
            desired_input=desired,
            disturbance=drv.uncontrolled.disturbance,
            seed=int(run.seed if seed is None else seed),
        )

    def run(
        self,
        *,
        duration: float | None = None,
        seed: int | None = None,
        supervised: bool | None = None,
        record: bool = True,
    ) -> Any:
        """Simulate the file's run (``hmhs.simulate.simulate``)."""
        from hmhs.simulate import simulate

        return simulate(
            self.closed_loop(supervised=supervised),
            self.scenario(duration=duration, seed=seed),
            record=record,
        )

    def campaign_spec(self, **overrides: Any) -> Any:
        """``hmhs.campaign.CampaignSpec`` of ``[campaign]`` (keyword overrides: episodes, seed,
        chunk_size, duration, supervisors, disturbance_scale).

        The campaign module simulates the built-in intersection model, so the file must have its
        structure (:meth:`intersection_params`).
        """
        from hmhs.campaign.episodes import EpisodeDistribution
        from hmhs.campaign.runner import CampaignSpec

        try:
            params = self.intersection_params()
        except ConfigError as exc:
            raise ConfigError(
                f"campaign: hmhs.campaign simulates the intersection model only; {exc}"
            ) from None
        camp = self.spec.campaign
        settings = {
            "episodes": camp.episodes,
            "seed": camp.seed,
            "chunk_size": camp.chunk_size,
            # unset: CampaignSpec's own default (60 s), not the single run's duration
            "duration": camp.duration,
            "supervisors": camp.supervisors,
            "disturbance_scale": camp.disturbance_scale,
            "measurement": self.measurement,
        }
        unknown = sorted(set(overrides) - set(settings))
        if unknown:
            raise _err(unknown[0], f"is not a campaign setting; settings are {sorted(settings)}")
        settings.update({k: v for k, v in overrides.items() if v is not None})
        settings = {k: v for k, v in settings.items() if v is not None}
        return CampaignSpec(
            distribution=EpisodeDistribution(**_tuples(camp.distribution)), params=params, **settings
        )

    def intersection_params(self) -> Any:
        """The ``IntersectionParams`` of this file if it has the built-in model's structure.

        The built-in model (``hmhs.examples.intersection``) fixes the modes a -> c -> b, one event,
        equal speed bounds, the estimator of Sec. VIII and the thresholds ``(0, −d̄)``.

        Raises
        ------
        ConfigError
            Naming the first field that departs from that structure.
        """
        from hmhs.examples.intersection import IntersectionParams

        s = self.spec
        c, u = s.agents.controlled, s.agents.uncontrolled
        checks = [
            ("agents.uncontrolled.modes", list(u.modes) == ["a", "c", "b"]),
            ("agents.uncontrolled.transitions",
             {(t.source, t.target) for t in u.transitions} == {("a", "c"), ("c", "b")}
             and len({t.event for t in u.transitions}) == 1),
            ("agents.uncontrolled.vmin", (u.vmin, u.vmax) == (c.vmin, c.vmax)),
            ("agents.uncontrolled.initial_modes",
             u.initial_modes is None or set(u.initial_modes) == {"a", "b", "c"}),
            ("estimator.modes",
             [frozenset(q) for q in s.estimator.modes]
             == [frozenset("abc"), frozenset("cb"), frozenset("b")]),
            ("estimator.rule.thresholds",
             sorted(s.estimator.rule.thresholds.values()) == [-u.d_bar, 0.0]),
        ]
        for path, ok in checks:
            if not ok:
                raise _err(path, "differs from the built-in intersection model's structure")
        return IntersectionParams(
            L1=c.conflict[0], U1=c.conflict[1], L2=u.conflict[0], U2=u.conflict[1],
            u_low=c.u_low, u_high=c.u_high, d_bar=u.d_bar,
            beta_a=u.modes["a"].beta, beta_c=u.modes["c"].beta, beta_b=u.modes["b"].beta,
            k1=c.k1, k2=c.k2, k3=c.k3, vmin=c.vmin, vmax=c.vmax, dt=s.supervisor.dt,
            window=s.estimator.rule.window,
        )


def _real_option(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise _err(name, "must be a finite number", value)
    return float(value)


def _schedule_policy(schedule: Sequence[tuple[float, float]]) -> Callable[[float, np.ndarray], np.ndarray]:
    """Piecewise-constant desired input: ``schedule[i][1]`` from time ``schedule[i][0]`` on."""
    times = np.array([s[0] for s in schedule])
    values = np.array([s[1] for s in schedule])

    def policy(t: float, states: np.ndarray) -> np.ndarray:
        # a change at time t_i takes effect at the first sample at or after it (guard band)
        k = np.searchsorted(times, t + tolerances.guard(t), side="right") - 1
        return np.full(states.shape[0], values[max(k, 0)])

    return policy


def build(spec: ScenarioFile, source: str | None = None) -> ScenarioModel:
    """Check the cross-field constraints of ``spec`` and build its objects (stage 2 of 2).

    Raises
    ------
    ConfigError
        The dotted field path and the violated constraint, one line.
    """
    from hmhs.estimator import Estimator
    from hmhs.model import HiddenModeSystem
    from hmhs.pre.order import LongitudinalDynamics, TwoAgentGame, two_agent_vector_field
    from hmhs.sets import Box

    if not isinstance(spec, ScenarioFile):
        raise _err("spec", "must be a ScenarioFile (use hmhs.config.parse)", type(spec).__name__)
    _check_agents(spec)
    c, u = spec.agents.controlled, spec.agents.uncontrolled
    transitions = {(t.source, t.event): t.target for t in u.transitions}
    if spec.supervisor.dt <= 0:
        raise _err("supervisor.dt", "must be > 0", spec.supervisor.dt)
    _check_estimator(spec, transitions)
    if spec.measurement is not None and spec.measurement.envelope is not None:
        lo, hi = spec.measurement.envelope
        if not lo < hi:
            raise _err("measurement.envelope", "must satisfy low < high", [lo, hi])
    seq = _check_run(spec, transitions)

    section = "agents"
    try:
        agent1 = LongitudinalDynamics(c.vmin, c.vmax, k1=c.k1, k2=c.k2, k3=c.k3)
        agent2 = LongitudinalDynamics(u.vmin, u.vmax, k1=1.0, k2=0.0, k3=0.0)
        game = TwoAgentGame(agent1, c.u_low, c.u_high, c.conflict, agent2, u.conflict)
        events = tuple(dict.fromkeys(t.event for t in u.transitions))
        system = HiddenModeSystem(
            modes=tuple(u.modes),
            events=events,
            transitions=transitions,
            dynamics={q: two_agent_vector_field(agent1, agent2, m.beta) for q, m in u.modes.items()},
            state_dim=4,
            control_set=Box([c.u_low], [c.u_high]),
            disturbance_set=Box([-u.d_bar], [u.d_bar]),
            unsafe=game.unsafe,
            initial_modes=u.initial_modes,
            state_names=("p1", "v1", "p2", "v2"),
        )
        section = "estimator"
        est = spec.estimator
        estimator = Estimator(
            modes=[frozenset(q) for q in est.modes],
            events=tuple(est.rule.thresholds),
            transitions={(frozenset(t.source), t.event): frozenset(t.target) for t in est.transitions},
            initial=None if est.initial is None else frozenset(est.initial),
            system=system,
        )
    except ConfigError:
        raise
    except HmhsError as exc:  # a constraint not pre-checked above: keep the section in the path
        raise ConfigError(f"{section}: {' '.join(str(exc).split())}") from None
    model = ScenarioModel(spec, source, game, system, estimator, seq)
    model.measurement  # noqa: B018 -- validates [measurement] (delays against dt) now
    return model


# --- scene files: one controlled vehicle and N agents (hmhs.scene.Scene) -------------------------


class SceneEgo(_ControlledVehicle):
    """The controlled vehicle of a scene file (its zones are listed per agent)."""

    name: Name = "ego"


class SceneZone(_Strict):
    """One conflict zone: an interval on the ego's path times one on the agent's path (m)."""

    ego: Pair
    agent: Pair


class SceneAgent(_Strict):
    """One human-driven agent: its modes form the chain of the table's order (q0 -> q1 -> ...),
    its estimator is Sec. VIII's for that chain (the suffixes {q_j, ...}; event ``y_<suffix>``
    rules out the modes before it) and its moving-average ``thresholds`` name those events."""

    name: Name
    vmin: Real
    vmax: Real
    d_bar: Real
    modes: dict[Name, Real]
    zones: tuple[SceneZone, ...]
    thresholds: dict[Name, Real]
    envelope: Pair | None = None


class SceneSettings(_Strict):
    dt: Real
    window: Real = 1.0
    family: Literal["constant", "switch-once"] | None = None


class SceneRun(_Strict):
    initial_state: tuple[Real, ...]
    switch_times: tuple[tuple[Time, ...], ...] = ()
    desired_input: Real = 0.0
    disturbance: Disturbance = "uniform"
    duration: Real = 60.0
    seed: Int = 0


class SceneCampaign(_Strict):
    episodes: Int = 1000
    seed: Int = 0
    chunk_size: Int = 2000
    duration: Real = 60.0
    supervisors: Annotated[str | tuple[str, ...], BeforeValidator(_supervisors)] = "all"
    positions: tuple[Pair, ...]
    speeds: tuple[Pair, ...]
    distribution: dict[Name, Any] = {}
    disturbance_scale: Real = 1.0


class SceneFile(_Strict):
    """Root of a scene file (``[[agents]]``; docs/scenarios.md, "Scene files")."""

    name: Name
    description: Name = ""
    scene: SceneSettings
    ego: SceneEgo
    agents: tuple[SceneAgent, ...]
    run: SceneRun
    campaign: SceneCampaign
    measurement: MeasurementConfig | None = None


def parse_scene(data: Mapping[str, Any]) -> SceneFile:
    """Stage 1 for scene files: types and shapes (one-line ``ConfigError`` with the path)."""
    try:
        return SceneFile.model_validate(dict(data))
    except ValidationError as exc:
        raise _from_validation(exc, SceneFile) from None


def _suffix_event(modes: Sequence[str]) -> str:
    return "y_" + "".join(modes)


@dataclass(frozen=True)
class SceneModel:
    """A validated scene file and its :class:`hmhs.scene.Scene` (``scene``)."""

    spec: SceneFile
    source: str | None
    scene: Any

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def dt(self) -> float:
        return float(self.scene.dt)

    @property
    def measurement(self) -> Any:
        """The ``[measurement]`` table as an ``hmhs.measurement.ErrorSetting`` (None if absent);
        its bounds are per vehicle (ego first, one number for all) and already in :attr:`scene`."""
        return _error_setting(self.spec.measurement, self.spec.run.seed, self.dt)

    def closed_loop(self, **kwargs: Any) -> Any:
        """``scene.closed_loop(...)`` sensing through ``[measurement]`` when the file has one."""
        return self.scene.closed_loop(errors=self.measurement, **kwargs)

    def scenario(self, *, duration: float | None = None, seed: int | None = None) -> Any:
        """The ``hmhs.simulate.SceneScenario`` of ``[run]`` (overrides optional, validated)."""
        from hmhs.simulate import SceneScenario

        run = self.spec.run
        if duration is not None:
            d = _real_option("duration", duration)
            if d < self.dt:
                raise _err("duration", f"must be >= scene.dt = {self.dt!r}", d)
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
            raise _err("seed", "must be a nonnegative integer", seed)
        return SceneScenario(
            run.initial_state, switch_times=[tuple(t) for t in run.switch_times] or None,
            duration=float(run.duration if duration is None else duration),
            desired_input=run.desired_input, disturbance=run.disturbance,
            seed=int(run.seed if seed is None else seed),
        )

    def campaign_model(self) -> Any:
        """``hmhs.campaign.core.CampaignScene`` of the scene and ``[campaign]``'s boxes."""
        from hmhs.campaign.core import CampaignScene

        c = self.spec.campaign
        return CampaignScene(self.scene, c.positions, c.speeds)

    def campaign_spec(self, **overrides: Any) -> Any:
        """``CampaignSpec`` of ``[campaign]`` (keyword overrides as for two-agent files)."""
        from hmhs.campaign.core import check_scene_supervisors
        from hmhs.campaign.episodes import EpisodeDistribution
        from hmhs.campaign.runner import CampaignSpec

        c = self.spec.campaign
        settings = {"episodes": c.episodes, "seed": c.seed, "chunk_size": c.chunk_size,
                    "duration": c.duration, "supervisors": c.supervisors,
                    "disturbance_scale": c.disturbance_scale, "measurement": self.measurement}
        unknown = sorted(set(overrides) - set(settings))
        if unknown:
            raise _err(unknown[0], f"is not a campaign setting; settings are {sorted(settings)}")
        settings.update({k: v for k, v in overrides.items() if v is not None})
        settings = {k: v for k, v in settings.items() if v is not None}
        spec = CampaignSpec(distribution=EpisodeDistribution(**_tuples(c.distribution)),
                            params=self.campaign_model(), **settings)
        check_scene_supervisors(spec.supervisors, self.scene)
        return spec


def _check_scene_sizes(spec: SceneFile) -> None:
    """Seeds, switch times and sizes of a scene file, as for two-agent files, before the scene is
    built: a run, a campaign episode and the estimator window span at most MAX_STEPS steps."""
    dt = spec.scene.dt
    run, camp = spec.run, spec.campaign
    for path, seed in (("run.seed", run.seed), ("campaign.seed", camp.seed)):
        if seed < 0:
            raise _err(path, "must be >= 0", seed)
    for name in ("episodes", "chunk_size"):
        if getattr(camp, name) < 1:
            raise _err(f"campaign.{name}", "must be >= 1", getattr(camp, name))
    for i, times in enumerate(run.switch_times):
        for j, t in enumerate(times):
            if t < 0 or (j and t < times[j - 1]):
                raise _err(f"run.switch_times[{i}][{j}]", "must be >= 0 and nondecreasing", t)
    if not (math.isfinite(dt) and dt > 0):
        return  # the Scene names it
    for path, value in (("run.duration", run.duration), ("campaign.duration", camp.duration),
                        ("scene.window", spec.scene.window)):
        if value / dt > MAX_STEPS:
            raise _err(path, f"must span at most {MAX_STEPS} steps of scene.dt = {dt!r}", value)
    if camp.duration < dt:
        raise _err("campaign.duration", f"must be >= scene.dt = {dt!r}", camp.duration)


def build_scene(spec: SceneFile, source: str | None = None) -> SceneModel:
    """Stage 2 for scene files: cross-field checks, then the ``Scene`` (its own validation, Def. 10
    thresholds included, reported with the dotted path of the agent)."""
    from hmhs.kinematics import LongitudinalDynamics
    from hmhs.scene import Agent, ConflictZone, EstimatorSpec, Mode, MovingAverageDetection, Scene

    _check_scene_sizes(spec)
    e = spec.ego
    if not e.vmin < e.vmax:
        raise _err("ego.vmax", f"must be > vmin = {e.vmin!r}", e.vmax)
    if not e.u_low < e.u_high:
        raise _err("ego.u_high", f"must be > u_low = {e.u_low!r}", e.u_high)
    if not spec.agents:
        raise _err("agents", "must hold at least one agent")
    names = [a.name for a in spec.agents]
    if len(set(names)) != len(names):
        raise _err("agents", "agent names must be unique", names)
    try:
        ego = LongitudinalDynamics(e.vmin, e.vmax, k1=e.k1, k2=e.k2, k3=e.k3)
    except HmhsError as exc:
        raise ConfigError(f"ego: {' '.join(str(exc).split())}") from None
    agents = []
    for i, a in enumerate(spec.agents):
        where = f"agents[{i}]"
        if not a.zones:
            raise _err(f"{where}.zones", "must hold at least one zone")
        for j, z in enumerate(a.zones):
            _interval(f"{where}.zones[{j}].ego", z.ego)
            _interval(f"{where}.zones[{j}].agent", z.agent)
        chain = list(a.modes)
        if not chain:
            raise _err(f"{where}.modes", "must define at least one mode")
        suffixes = [frozenset(chain[j:]) for j in range(len(chain))]
        events = [_suffix_event(chain[j:]) for j in range(1, len(chain))]
        for ev in a.thresholds:
            if ev not in events:
                raise _err(f"{where}.thresholds.{ev}", f"unknown event; events are {events}")
        trans = {}
        for j in range(len(chain)):
            for k in range(j + 1, len(chain)):
                if _suffix_event(chain[k:]) in a.thresholds:
                    trans[(suffixes[j], _suffix_event(chain[k:]))] = suffixes[k]
        try:
            agents.append(Agent(
                a.name, LongitudinalDynamics(a.vmin, a.vmax), tuple(Mode(q, b) for q, b in a.modes.items()),
                a.d_bar, tuple(ConflictZone(ego=z.ego, agent=z.agent) for z in a.zones),
                transitions={(chain[j], "sigma"): chain[j + 1] for j in range(len(chain) - 1)},
                estimator=EstimatorSpec(tuple(suffixes), tuple(ev for ev in events if ev in a.thresholds),
                                        trans),
                detection=MovingAverageDetection(dict(a.thresholds)) if a.thresholds else None,
                envelope=a.envelope,
            ))
        except HmhsError as exc:
            raise ConfigError(f"{where}: {' '.join(str(exc).split())}") from None
    try:
        measurement = None
        if spec.measurement is not None:
            import dataclasses

            from hmhs.measurement import MeasurementModel

            m = spec.measurement
            try:
                measurement = MeasurementModel(m.position_error, m.speed_error, m.measurement_delay,
                                               m.actuation_delay)
            except HmhsError as exc:
                raise ConfigError(f"measurement.{' '.join(str(exc).split())}") from None
            if m.envelope is not None:  # one envelope for every agent without its own
                agents = [a if a.envelope is not None else dataclasses.replace(a, envelope=tuple(m.envelope))
                          for a in agents]
        scene = Scene(ego, (e.u_low, e.u_high), tuple(agents), dt=spec.scene.dt, window=spec.scene.window,
                      family=spec.scene.family, name=spec.name, measurement=measurement)
        scene.estimators  # noqa: B018 - builds and checks every estimator (Def. 10) now
        for i in range(len(agents)):
            scene.detection_rule(i)  # thresholds against Def. 10 (i)
    except HmhsError as exc:
        raise ConfigError(f"scene: {' '.join(str(exc).split())}") from None
    dim = 2 * len(agents) + 2
    run = spec.run
    if len(run.initial_state) != dim:
        raise _err("run.initial_state", f"must hold {dim} numbers (p, v of the ego, then of each agent)",
                   list(run.initial_state))
    if run.switch_times and len(run.switch_times) != len(agents):
        raise _err("run.switch_times", f"must hold one list per agent ({len(agents)})", len(run.switch_times))
    if run.duration < spec.scene.dt:
        raise _err("run.duration", f"must be >= scene.dt = {spec.scene.dt!r}", run.duration)
    try:
        x0 = scene.check_state(np.array(run.initial_state), "run.initial_state")
    except HmhsError as exc:
        raise ConfigError(" ".join(str(exc).split())) from None
    del x0
    c = spec.campaign
    for name in ("positions", "speeds"):
        if len(getattr(c, name)) != len(agents) + 1:
            raise _err(f"campaign.{name}", f"must hold {len(agents) + 1} ranges (ego first)",
                       len(getattr(c, name)))
    model = SceneModel(spec, source, scene)
    try:
        model.campaign_model()
        model.campaign_spec()
    except HmhsError as exc:
        raise ConfigError(f"campaign.{' '.join(str(exc).split())}") from None
    return model


# --- hmhs check -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class CheckReport:
    """What ``hmhs check`` prints: one ``(topic, verdict, detail)`` row per check."""

    rows: tuple[tuple[str, str, str], ...]

    @property
    def ok(self) -> bool:
        """True when no check fails or stays open (``unavailable`` and ``info`` rows aside)."""
        return all(v in ("ok", "unavailable", "info") for _, v, _ in self.rows)

    def lines(self) -> list[str]:
        return [f"{t}: {v}" + (f" ({d})" if d else "") for t, v, d in self.rows]


def check(model: ScenarioModel, *, assumptions: bool = True) -> CheckReport:
    """The checks of ``hmhs check``: Def. 10, Thm. 3 termination, Thm. 5 premises, the start.

    Def. 10 (ii), the reset condition and ``q̂(0) ⊇ q̄o`` are re-run with
    ``Estimator.validate``; (i) is the threshold bound of the module docstring. Thm. 5's
    premises come from ``hmhs.assumptions.check_equivalence`` when that module is installed
    (``assumptions=False`` skips them: they take about a second).
    """
    from hmhs.capture import termination_check

    rows: list[tuple[str, str, str]] = []
    spec = model.spec
    transitions = model.system.transitions
    model.estimator.validate(model.system)
    n_tr = len(model.estimator.transitions)
    rows.append(("Def. 10 (ii) R-hat(q, y) within Reach(q)", "ok", f"{n_tr} transitions"))
    rows.append(("Def. 10 reset event / initial estimate contains q0", "ok", ""))
    bounds = []
    for (src, ev), dst in model.estimator.transitions.items():
        for q in sorted(src - dst):
            lb = _accel_lower_bound(spec, transitions, q)
            bounds.append(f"{ev}: {spec.estimator.rule.thresholds[ev]!r} <= LB({q}) = {lb!r}")
    rows.append(("Def. 10 (i) detection thresholds", "ok", "; ".join(dict.fromkeys(bounds))))
    verdict = termination_check(model.estimator)
    kernels = len(verdict.maximal) + (0 if verdict.offending is None else 1)
    if verdict.terminates:
        rows.append(("Thm. 3 Alg. 1 terminates", "ok", f"every kernel set has a maximal element "
                                                      f"({kernels} kernel sets)"))
    else:
        rows.append(("Thm. 3 Alg. 1 terminates", "not guaranteed",
                     f"kernel set {sorted(map(_fmt, verdict.offending))} has no maximal element; "
                     "capture sets use Lemma 1 / the abstraction (Thm. 4)"))
    if assumptions:
        rows.extend(_theorem5_rows(model))
    cap = model.capture_sets()
    x0 = np.array(spec.run.initial_state)
    start = model.estimator.initial
    inside = bool(cap[start].contains(x0[None, :])[0])
    rows.append((f"run.initial_state in C-hat_{_fmt(start)}", "info",
                 "yes: no input can guarantee safety from it" if inside else "no: a safe start"))
    return CheckReport(tuple(rows))


def _theorem5_rows(model: ScenarioModel, samples: int = 8) -> list[tuple[str, str, str]]:
    """Thm. 5 premises via ``hmhs.assumptions.check_equivalence`` (Prop. 19 (i), chain test).

    Assumption 1 is tested by Prop. 19 (i) on states sampled in the conflict intervals with
    speeds between the bounds (agent 2's axes are ``(p2, v2)``); Assumption 2 by the chain test
    ``|β_i − β_j| > d̄`` (agent 2 is a double integrator between its speed bounds, Sec. VII-A).
    """
    topic = "Thm. 5 premises (Assumptions 1, 2)"
    try:
        from hmhs.assumptions import check_equivalence
    except ImportError:
        return [(topic, "unavailable", "hmhs.assumptions is not installed")]
    c, u = model.spec.agents.controlled, model.spec.agents.uncontrolled
    rng = np.random.default_rng(0)
    with np.errstate(over="ignore", invalid="ignore"):
        points = np.column_stack([
            rng.uniform(*c.conflict, samples), rng.uniform(c.vmin, c.vmax, samples),
            rng.uniform(*u.conflict, samples), rng.uniform(u.vmin, u.vmax, samples),
        ])
    if not np.all(np.isfinite(points)):
        return [(topic, "unavailable", "the file's ranges are too wide to sample states")]
    try:
        report = check_equivalence(
            model.system, model.estimator, agent2_axes=(2, 3), points=points,
            betas=model.beta, d_bar=model.d_bar,
        )
    except HmhsError as exc:
        return [(topic, "unavailable", " ".join(str(exc).split()))]
    rows = []
    for v in [*report.assumption1.values(), *report.assumption2.values(), report.theorem5]:
        verdict = {True: "ok", False: "fails", None: "not established"}[v.holds]
        rows.append((v.name, verdict, " ".join(v.reason.split())))
    return rows


# --- shipped examples and the template ------------------------------------------------------------


def example_path(name: str) -> Path:
    """Path of a shipped scenario ``hmhs/examples/<name>.toml``."""
    path = Path(__file__).parent / "examples" / f"{name}.toml"
    if not isinstance(name, str) or "/" in name or not path.is_file():
        raise _err("example", f"must be one of {example_names()}", name)
    return path


def example_names() -> list[str]:
    """Names of the shipped scenario files."""
    return sorted(p.stem for p in (Path(__file__).parent / "examples").glob("*.toml"))


def template() -> str:
    """The commented template ``hmhs init`` writes (the paper's intersection, Sec. VIII)."""
    return example_path("intersection").read_text(encoding="utf-8")
