"""Exact binomial confidence bounds for campaign rates (Clopper–Pearson)."""

from __future__ import annotations

from hmhs.errors import ConfigError, field_error


def _check(k: int, n: int, confidence: float) -> None:
    if isinstance(n, bool) or int(n) != n or n < 1:
        raise field_error(ConfigError, "n", "must be a positive integer", n)
    if isinstance(k, bool) or int(k) != k or not 0 <= k <= n:
        raise field_error(ConfigError, "k", f"must be an integer in [0, n = {n}]", k)
    if not 0.0 < confidence < 1.0:
        raise field_error(ConfigError, "confidence", "must lie in (0, 1)", confidence)


def clopper_pearson_upper(k: int, n: int, confidence: float = 0.95) -> float:
    """One-sided Clopper–Pearson upper bound on a binomial probability.

    The smallest p with P[Binomial(n, p) <= k] <= 1 − confidence, i.e. the
    ``confidence`` quantile of Beta(k + 1, n − k); 1 when k = n. With k = 0 it is
    1 − (1 − confidence)^(1/n) (about 3/n at 95 %, the "rule of three").

    Parameters
    ----------
    k : int
        Observed events (e.g. collisions), ``0 <= k <= n``.
    n : int
        Trials (episodes), ``>= 1``.
    confidence : float
        One-sided confidence level in (0, 1).
    """
    from scipy.stats import beta

    _check(k, n, confidence)
    if k == n:
        return 1.0
    return float(beta.ppf(confidence, k + 1, n - k))


def clopper_pearson_interval(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Two-sided Clopper–Pearson interval (equal tails of (1 − confidence) / 2)."""
    from scipy.stats import beta

    _check(k, n, confidence)
    a = (1.0 - confidence) / 2.0
    lo = 0.0 if k == 0 else float(beta.ppf(a, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(1.0 - a, k + 1, n - k))
    return lo, hi
