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

import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from hmhs.config.check import CheckReport, check
from hmhs.config.fields import MAX_FILE_BYTES, MAX_MAGNITUDE, MAX_STEPS, from_validation, invalid
from hmhs.config.scenario import ScenarioModel, build
from hmhs.config.scene import SceneModel, build_scene, parse_scene
from hmhs.config.schema import ScenarioFile, SceneFile
from hmhs.detection import MovingAverageThresholdRule

__all__ = [
    "FileModel",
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
    "SceneFile",
    "SceneModel",
    "build_scene",
    "parse_scene",
    "MAX_MAGNITUDE",
    "MAX_STEPS",
    "MAX_FILE_BYTES",
]


#: Another name of :class:`SceneModel`: the model :func:`load` returns for every file.
FileModel = SceneModel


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
        raise invalid("<file>", "must be a table of sections", type(data).__name__)
    if isinstance(data.get("agents"), list):
        return parse_scene(data)
    try:
        return ScenarioFile.model_validate(dict(data))
    except ValidationError as exc:
        raise from_validation(exc, ScenarioFile) from None
    except RecursionError:
        raise invalid("<file>", "is nested too deeply") from None


def _toml(text: str, source: str) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        msg = str(exc)
        if msg.endswith("(at end of document)"):
            # Python 3.11's tomllib gives no position there; the end is a line and column too
            lines = text.split("\n")
            msg = msg[: -len(")")] + f", line {len(lines)}, column {len(lines[-1]) + 1})"
        raise invalid(source, f"TOML syntax error: {msg}") from None
    except ValueError as exc:  # tomllib lets some conversions through (an integer of > 4300 digits)
        raise invalid(source, f"TOML value error: {' '.join(str(exc).split())[:120]}") from None
    except RecursionError:
        raise invalid(source, "TOML syntax error: nested too deeply") from None


def from_dict(data: Mapping[str, Any], source: str | None = None) -> SceneModel:
    """Validate a scenario given as a mapping (the parsed TOML) and build its :class:`SceneModel`.

    A file whose ``agents`` is an array of tables (``[[agents]]``) is a scene file of N agents
    (:class:`SceneFile`); otherwise it is the two-agent format (:class:`ScenarioFile`), a scene of
    one agent built into the subclass :class:`ScenarioModel` with the paper's objects.

    Examples
    --------
    >>> import tomllib
    >>> text = example_path("crossing").read_text(encoding="utf-8")
    >>> model = from_dict(tomllib.loads(text))
    >>> model.name, model.scene.n_agents, model.source
    ('crossing', 1, None)
    """
    spec = parse(data)
    if isinstance(spec, SceneFile):
        return build_scene(spec, source=source)
    return build(spec, source=source)


def loads(text: str, source: str = "<string>") -> SceneModel:
    """Parse, validate and build a scenario from TOML text (see :func:`load`).

    Examples
    --------
    >>> model = loads(example_path("four-way").read_text(encoding="utf-8"))
    >>> model.scene.n_agents, model.source
    (3, '<string>')
    """
    if not isinstance(text, str):
        raise invalid(source, "must be TOML text (str)", type(text).__name__)
    return from_dict(_toml(text, source), source=source)


def load(path: str | Path) -> SceneModel:
    """Read, validate and build a scenario file: its :class:`SceneModel`, for every file.

    A two-agent file gives the subclass :class:`ScenarioModel`, a scene of one agent that also
    holds the paper's objects (game, hidden mode system, estimator, supervisor).

    Raises
    ------
    ConfigError
        Unreadable file, invalid UTF-8, a TOML syntax error (with line and column), or any
        violated constraint (dotted field path + constraint, one line).

    Examples
    --------
    >>> model = load(example_path("intersection"))
    >>> isinstance(model, SceneModel), isinstance(model, ScenarioModel), model.scene.n_agents
    (True, True, 1)
    >>> type(load(example_path("four-way"))).__name__
    'SceneModel'
    """
    from hmhs.safeio import read_regular

    p = Path(path)
    # a regular file (a FIFO or device would block or never end), of a sane size
    raw = read_regular(p, limit=MAX_FILE_BYTES, field=str(p), follow=True, what="the file")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise invalid(str(p), f"is not UTF-8 text (byte {exc.start})") from None
    return loads(text.removeprefix("\ufeff"), source=str(p))  # a UTF-8 byte order mark: allowed


# --- shipped examples and the template ------------------------------------------------------------


def example_path(name: str) -> Path:
    """Path of a shipped scenario ``hmhs/examples/<name>.toml``."""
    path = Path(__file__).parent.parent / "examples" / f"{name}.toml"
    if not isinstance(name, str) or "/" in name or not path.is_file():
        raise invalid("example", f"must be one of {example_names()}", name)
    return path


def example_names() -> list[str]:
    """Names of the shipped scenario files."""
    return sorted(p.stem for p in (Path(__file__).parent.parent / "examples").glob("*.toml"))


def template() -> str:
    """The commented template ``hmhs init`` writes (the paper's intersection, Sec. VIII)."""
    return example_path("intersection").read_text(encoding="utf-8")
