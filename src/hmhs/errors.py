"""Typed errors of hmhs.

Every error raised for bad input names the offending field and the violated constraint, in one
line, so the CLI can print it as is and exit with status 2.
"""

from __future__ import annotations

from collections.abc import Iterable


class HmhsError(Exception):
    """Base class of every error hmhs raises on purpose."""


class ModelError(HmhsError, ValueError):
    """A hidden mode hybrid system (Def. 1-4) or its parameters are ill-formed."""


class SetError(HmhsError, ValueError):
    """A set is ill-formed, or two sets cannot be combined (dimension or grid mismatch)."""


class EstimatorError(HmhsError, ValueError):
    """An estimator violates Def. 10; the message names the offending (estimate, event)."""


class NonTerminationError(HmhsError, RuntimeError):
    """Alg. 1 did not reach its fixed point within the iteration bound (see Thm. 3, Thm. 4)."""


class ConfigError(HmhsError, ValueError):
    """A scenario file or a command-line option is invalid; the message names the field path."""


class StateError(HmhsError, ValueError):
    """An array of states, inputs or observations has the wrong shape or non-finite entries."""


class StoreError(HmhsError, OSError):
    """An output folder cannot be written or read (full disk, permissions, a foreign folder)."""


def field_error(cls: type[HmhsError], field: str, constraint: str, value: object = None) -> HmhsError:
    """Build ``cls`` with the house message format ``"<field>: <constraint> (got <value>)"``."""
    got = "" if value is None else f" (got {value!r})"
    return cls(f"{field}: {constraint}{got}")


def did_you_mean(value: object, allowed: Iterable[str]) -> str:
    """``"; did you mean 'x'?"`` for the closest of ``allowed`` to a mistyped ``value``, else ``""``.

    Examples
    --------
    >>> did_you_mean("estimatr", ["none", "unaware", "estimator", "oracle"])
    "; did you mean 'estimator'?"
    >>> did_you_mean("zzz", ["none", "oracle"])
    ''
    """
    import difflib

    close = difflib.get_close_matches(str(value), list(allowed), n=1)
    return f"; did you mean {close[0]!r}?" if close else ""
