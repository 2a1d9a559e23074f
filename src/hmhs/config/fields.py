"""Value types, size limits, one-line errors and small checks shared by the file formats.

Every number of a file goes through :func:`real` (finite, magnitude at most :data:`MAX_MAGNITUDE`);
a pydantic ``ValidationError`` becomes one :class:`hmhs.errors.ConfigError` naming the dotted field
path (:func:`from_validation`, with "did you mean" on a typo). These names are shared by
``hmhs.config``'s modules and are not part of the public API (use ``hmhs.config``).
"""

from __future__ import annotations

import difflib
import math
import types
import typing
from collections.abc import Sequence
from typing import Annotated, Any

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError
from pydantic_core import PydanticCustomError

from hmhs.errors import ConfigError, field_error

# --- value types ------------------------------------------------------------------------------


def fail(constraint: str) -> PydanticCustomError:
    # the message template is the constraint itself; braces would be read as placeholders
    return PydanticCustomError("hmhs", constraint.replace("{", "(").replace("}", ")"))


#: Largest magnitude of a number in a scenario file: keeps products in the closed-form motion
#: (k1 u, k2 v², v² + 2 c Δp) far from overflow. 1e12 m, m/s, s: far beyond any physical scenario.
MAX_MAGNITUDE: float = 1e12
#: Most sampling steps in a run, a campaign episode or an estimator window (memory and time).
MAX_STEPS: int = 10_000_000
#: Largest scenario file read (bytes); the shipped files are a few KiB.
MAX_FILE_BYTES: int = 4 << 20


def real(value: Any) -> float:
    """A finite real number (TOML integer or float; no bool, no string), |x| <= MAX_MAGNITUDE."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise fail("must be a real number")
    try:
        x = float(value)
    except OverflowError:  # a TOML integer beyond the float range
        raise fail(f"must have magnitude <= {MAX_MAGNITUDE:g}") from None
    if not math.isfinite(x):
        raise fail("must be finite")
    if abs(x) > MAX_MAGNITUDE:
        raise fail(f"must have magnitude <= {MAX_MAGNITUDE:g}")
    return x


def _time(value: Any) -> float:
    """A real number or ``inf`` (never), not NaN; finite values as in :func:`real`."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise fail("must be a real number (inf = never)")
    try:
        x = float(value)
    except OverflowError:
        raise fail(f"must have magnitude <= {MAX_MAGNITUDE:g} (or be inf = never)") from None
    if math.isnan(x):
        raise fail("must not be NaN")
    if math.isfinite(x) and abs(x) > MAX_MAGNITUDE:
        raise fail(f"must have magnitude <= {MAX_MAGNITUDE:g} (or be inf = never)")
    return x


def _pair(value: Any) -> tuple[float, float]:
    if not isinstance(value, list | tuple) or len(value) != 2:
        raise fail("must be an array [lo, hi] of two real numbers")
    out = []
    for v in value:
        try:
            out.append(real(v))
        except PydanticCustomError as exc:
            raise fail(f"[lo, hi] entries {exc.message()}") from None
    return (out[0], out[1])


def _state(value: Any) -> tuple[float, float, float, float]:
    if not isinstance(value, list | tuple) or len(value) != 4:
        what = f"{len(value)} entries" if isinstance(value, list | tuple) else "a " + type(value).__name__
        raise fail(f"must be an array [p1, v1, p2, v2] of 4 real numbers, not {what}")
    out = []
    for v in value:
        try:
            out.append(real(v))
        except PydanticCustomError as exc:
            raise fail(f"entries {exc.message()}") from None
    return (out[0], out[1], out[2], out[3])


def _disturbance(value: Any) -> str | float:
    if isinstance(value, str):
        if value not in ("uniform", "bang-bang"):
            raise fail("must be 'uniform', 'bang-bang' or a number in [-d_bar, d_bar]")
        return value
    try:
        return real(value)
    except PydanticCustomError:
        raise fail("must be 'uniform', 'bang-bang' or a finite number in [-d_bar, d_bar]") from None


def _int(value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise fail("must be an integer")
    return value


Real = Annotated[float, BeforeValidator(real)]
Time = Annotated[float, BeforeValidator(_time)]
Pair = Annotated[tuple[float, float], BeforeValidator(_pair)]
State = Annotated[tuple[float, float, float, float], BeforeValidator(_state)]
Disturbance = Annotated[str | float, BeforeValidator(_disturbance)]
Int = Annotated[int, BeforeValidator(_int)]
Name = Annotated[str, Field(strict=True)]


class StrictModel(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=False)



def error_bounds(value: Any) -> float | tuple[float, ...]:
    """One error bound for every vehicle, or an array (controlled vehicle first)."""
    if isinstance(value, list | tuple):
        return tuple(real(v) for v in value)
    return real(value)


def supervisor_names(value: Any) -> str | tuple[str, ...]:
    if isinstance(value, str):
        return value
    if isinstance(value, list | tuple) and value and all(isinstance(v, str) for v in value):
        return tuple(value)
    raise fail("must be \"all\" or a non-empty array of supervisor names")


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


class Short:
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


def _allowed_keys(loc: Sequence[Any], root: type[BaseModel]) -> list[str]:
    """Keys allowed in the table at ``loc`` (for 'did you mean' on a typo)."""
    current: list[type[BaseModel]] = [root]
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


def from_validation(exc: ValidationError, root: type[BaseModel]) -> ConfigError:
    """The first error of ``exc`` as one ``ConfigError`` (``root``: the file's model, for
    the keys a typo could have meant)."""
    errors = exc.errors(include_url=False)
    # a typo shows up twice (unknown key + missing key): name the typo, with its suggestion
    first = next((e for e in errors if e["type"] == "extra_forbidden"), errors[0])
    loc = tuple(first["loc"])
    kind = first["type"]
    value: object = Short(first.get("input"))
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


def invalid(path: str, constraint: str, value: object = None) -> ConfigError:
    err = field_error(ConfigError, path, constraint, None if value is None else Short(value))
    assert isinstance(err, ConfigError)
    return err



# --- small checks shared by the two file formats ------------------------------------------------


def check_interval(path: str, pair: tuple[float, float], what: str = "lo < hi") -> None:
    if not pair[0] < pair[1]:
        raise invalid(path, f"must satisfy {what} (an interval [lo, hi] with lo < hi)", list(pair))


def fmt_modes(modes: Sequence[str] | frozenset[str]) -> str:
    return "{" + ",".join(modes if not isinstance(modes, frozenset) else sorted(modes)) + "}"


def as_tuples(value: Any) -> Any:
    """TOML arrays -> tuples (the campaign dataclasses take tuples), recursively."""
    if isinstance(value, list | tuple):
        return tuple(as_tuples(v) for v in value)
    if isinstance(value, dict):
        return {k: as_tuples(v) for k, v in value.items()}
    return value


def real_option(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise invalid(name, "must be a finite number", value)
    return float(value)


def run_overrides(duration: Any, seed: Any, dt: float, dt_field: str, max_steps: int | None = None) -> None:
    """Check the ``duration`` and ``seed`` overrides of a file's run (None: the file's own).

    ``duration`` must be a finite number of at least ``dt`` (the file's field ``dt_field``) and,
    with ``max_steps``, span at most that many steps; ``seed`` a nonnegative integer.

    Raises
    ------
    ConfigError
        Naming ``duration`` or ``seed``.

    Examples
    --------
    >>> run_overrides(2.0, 7, 0.1, "scene.dt")
    >>> run_overrides(0.05, None, 0.1, "scene.dt")
    Traceback (most recent call last):
    ...
    hmhs.errors.ConfigError: duration: must be >= scene.dt = 0.1 (got 0.05)
    """
    if duration is not None:
        d = real_option("duration", duration)
        if d < dt:
            raise invalid("duration", f"must be >= {dt_field} = {dt!r}", d)
        if max_steps is not None and d / dt > max_steps:
            raise invalid("duration", f"must span at most {max_steps} steps of {dt_field}", d)
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
        raise invalid("seed", "must be a nonnegative integer", seed)


def error_setting(m: Any, seed: int, dt: float) -> Any:
    """A ``[measurement]`` table as an ``hmhs.measurement.ErrorSetting`` (None if absent; errors
    name ``measurement.<field>``)."""
    if m is None:
        return None
    from hmhs.measurement import setting_from_options

    return setting_from_options(
        m.position_error, m.speed_error, m.measurement_delay, m.actuation_delay, m.error_policy,
        m.ignore_errors, envelope=m.envelope, seed=seed, dt=dt, prefix="measurement.",
    )
