"""Campaign statistics: binomial bounds for rates, paired comparisons of supervisors.

- Clopper–Pearson (exact) bounds for collision rates, the safety claim;
- Wilson intervals for descriptive shares (episodes with an override);
- paired bootstrap intervals for differences of per-episode metrics between supervisors, which
  run on the same episodes, and the verdict of an ordering claim (``holds``, ``equivalent``,
  ``contradicted``, ``not significant`` at the sample size) with a margin of practical
  equivalence: a difference smaller than the margin is no evidence against a claim.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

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


def wilson_interval(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Two-sided Wilson score interval for a binomial proportion ``k / n``.

    Narrower than Clopper–Pearson and with close to nominal (not guaranteed) coverage; used for
    shares that are descriptive (e.g. the share of episodes with an override), while collision
    rates, a safety claim, keep the exact Clopper–Pearson bounds.

    Examples
    --------
    >>> lo, hi = wilson_interval(0, 10)
    >>> lo, round(hi, 4)
    (0.0, 0.2775)
    >>> [round(v, 4) for v in wilson_interval(5, 10)]
    [0.2366, 0.7634]
    >>> wilson_interval(0, 200)[0], wilson_interval(200, 200)[1]   # exact ends, no 1.7e-18
    (0.0, 1.0)
    """
    from scipy.stats import norm

    _check(k, n, confidence)
    z = float(norm.ppf(0.5 + confidence / 2.0))
    p = k / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1.0 - p) / n + z * z / (4 * n * n)) / denom
    # the exact ends at k = 0 and k = n (centre − half is 0 there, up to rounding: 1.7e-18)
    lo = 0.0 if k == 0 else max(0.0, centre - half)
    hi = 1.0 if k == n else min(1.0, centre + half)
    return lo, hi


#: Outcomes of an ordering check (a claimed inequality between two supervisors' metrics).
HOLDS, CONTRADICTED, NOT_SIGNIFICANT = "holds", "contradicted", "not significant"
#: The two are practically equal: the whole interval lies within ``±margin``.
EQUIVALENT = "equivalent"

#: Margin of practical equivalence of the campaigns' ordering checks, relative to the reference
#: supervisor's mean: a difference of mean |u − u_d| below 5 % of the reference's own mean is
#: treated as no practical difference. The paper's orderings (oracle ⊆ estimator ⊆ mode-unaware
#: capture sets, Thm. 2 with Def. 10) hold per state; per episode the closed loops take different
#: paths, so a less restrictive supervisor can meet more conflicts later and the per-episode
#: metric may differ by a little in either direction without contradicting them.
RELATIVE_MARGIN = 0.05


@dataclass(frozen=True)
class PairedDifference:
    """Mean of paired per-episode differences ``a_i − b_i`` with a bootstrap confidence interval.

    Attributes
    ----------
    mean : float
        Mean difference (equals ``mean(a) − mean(b)``).
    low, high : float
        Percentile-bootstrap confidence interval of the mean difference.
    episodes : int
        Number of pairs.
    identical : bool
        Every pair is equal (the interval is the point 0).
    confidence, resamples, seed
        How the interval was computed (reproducible: the resamples use ``seed``).
    """

    mean: float
    low: float
    high: float
    episodes: int
    identical: bool
    confidence: float
    resamples: int
    seed: int

    def status(self, strict: bool, margin: float = 0.0) -> str:
        """Verdict on the claim ``a < b`` (``strict``) or ``a <= b``, with a margin of practical
        equivalence ``margin >= 0`` (in the metric's units).

        - ``holds``: ``a < b``: the whole interval is below 0; ``a <= b``: the whole interval is
          at most ``margin`` (``a`` exceeds ``b`` by no more than the margin), or every pair is
          equal;
        - ``contradicted``: the whole interval is above ``margin`` (``a`` exceeds ``b`` by more
          than the margin, at this confidence);
        - ``equivalent``: ``a < b`` only: the whole interval lies within ``[-margin, margin]``
          (no practical difference; the strict claim is not established);
        - ``not significant``: anything else (at this sample size and confidence).

        Examples
        --------
        >>> d = PairedDifference(3e-4, 3.4e-5, 7.4e-4, 200, False, 0.95, 2000, 0)
        >>> d.status(strict=False), d.status(strict=False, margin=1.6e-3)
        ('contradicted', 'holds')
        >>> d.status(strict=True, margin=1.6e-3)
        'equivalent'
        """
        if not (margin >= 0.0 and math.isfinite(margin)):
            raise field_error(ConfigError, "margin", "must be finite and >= 0", margin)
        if self.high < 0.0 or (not strict and (self.identical or self.high <= margin)):
            return HOLDS
        if self.low > margin:
            return CONTRADICTED
        if strict and -margin <= self.low and self.high <= margin:
            return EQUIVALENT
        return NOT_SIGNIFICANT

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready fields."""
        return {
            "mean_difference": self.mean, "ci": [self.low, self.high], "episodes": self.episodes,
            "identical": self.identical, "confidence": self.confidence,
            "method": f"paired percentile bootstrap, {self.resamples} resamples, seed {self.seed}",
        }


def paired_difference(
    a: np.ndarray, b: np.ndarray, confidence: float = 0.95, resamples: int = 2000, seed: int = 0
) -> PairedDifference:
    """Paired comparison of two per-episode metrics measured on the same episodes.

    The supervisors of a campaign run on the same episodes, so their per-episode values are
    paired: the interval is that of the mean of ``a − b`` (percentile bootstrap over episodes,
    ``resamples`` resamples drawn with ``numpy.random.default_rng(seed)``), much tighter than
    two independent intervals when the episodes dominate the variance.

    Parameters
    ----------
    a, b : array_like, shape (n,)
        Finite per-episode values, pair ``i`` from episode ``i``.
    confidence : float
        Two-sided confidence level in (0, 1).
    resamples : int
        Bootstrap resamples (>= 100).
    seed : int
        Seed of the resampling.

    Examples
    --------
    >>> rng = np.random.default_rng(1)
    >>> base = rng.exponential(1.0, 400)              # per-episode variation shared by both
    >>> d = paired_difference(base, base + 0.05 + rng.normal(0, 0.01, 400))
    >>> round(d.mean, 2), d.status(strict=True)       # a < b although the two means' spreads overlap
    (-0.05, 'holds')
    >>> paired_difference(base, base).status(strict=False)
    'holds'
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if a.ndim != 1 or a.shape != b.shape or a.size < 2:
        raise field_error(ConfigError, "a", "must be 1-D, of the shape of b, with >= 2 pairs",
                          (a.shape, b.shape))
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise field_error(ConfigError, "a", "must hold finite values only (and b)", "non-finite")
    if not 0.0 < confidence < 1.0:
        raise field_error(ConfigError, "confidence", "must lie in (0, 1)", confidence)
    if int(resamples) != resamples or resamples < 100:
        raise field_error(ConfigError, "resamples", "must be an integer >= 100", resamples)
    d = a - b
    n = d.size
    mean = float(np.mean(d))
    if np.all(d == d[0]):
        return PairedDifference(mean, mean, mean, n, bool(d[0] == 0.0), confidence, int(resamples), seed)
    rng = np.random.default_rng(seed)
    means = np.empty(int(resamples))
    # batches keep the index array near 4e6 entries however many episodes there are
    per = max(1, 4_000_000 // n)
    for s in range(0, int(resamples), per):
        m = min(per, int(resamples) - s)
        means[s:s + m] = d[rng.integers(0, n, size=(m, n))].mean(axis=1)
    tail = (1.0 - confidence) / 2.0
    lo, hi = np.quantile(means, [tail, 1.0 - tail])
    return PairedDifference(mean, float(lo), float(hi), n, False, confidence, int(resamples), seed)


def ordering_check(a: np.ndarray, b: np.ndarray, strict: bool, *,
                   relative_margin: float = 0.0, **kwargs: Any) -> dict[str, Any]:
    """The claim ``mean(a) < mean(b)`` (``strict``) or ``<=`` checked on paired episodes.

    ``relative_margin`` sets the margin of practical equivalence as a share of ``mean(b)`` (the
    reference; :data:`RELATIVE_MARGIN` in the campaigns). Returns the JSON-ready
    :class:`PairedDifference` fields plus ``margin``, ``status`` (:meth:`PairedDifference.status`)
    and ``holds`` (True only when the claim is established; ``equivalent`` and
    ``not significant`` are not a pass).

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> base = rng.exponential(0.03, 400)
    >>> c = ordering_check(base + 3e-4, base, strict=False, relative_margin=0.05)
    >>> c["status"], round(c["margin"], 5)
    ('holds', 0.00169)
    >>> ordering_check(base + 3e-4, base, strict=False)["status"]   # no margin: 3e-4 is "worse"
    'contradicted'
    """
    if not (relative_margin >= 0.0 and math.isfinite(relative_margin)):
        raise field_error(ConfigError, "relative_margin", "must be finite and >= 0", relative_margin)
    diff = paired_difference(a, b, **kwargs)
    margin = float(relative_margin * abs(np.mean(np.asarray(b, dtype=float))))
    status = diff.status(strict, margin)
    return {"status": status, "holds": status == HOLDS, "margin": margin, **diff.to_dict()}


def restrictiveness(
    per_episode: dict[str, np.ndarray], order: list[str], **kwargs: Any
) -> list[dict[str, Any]]:
    """Paired comparisons of neighbours in an ascending ``order`` of supervisors.

    For each adjacent pair ``(s, t)`` of ``order`` (sorted by the mean of ``per_episode``), the
    claim ``s < t`` checked by :func:`ordering_check`; ``status`` ``not significant`` means the
    sample cannot tell the two apart.
    """
    return [
        {"lower": s, "higher": t, **ordering_check(per_episode[s], per_episode[t], strict=True, **kwargs)}
        for s, t in zip(order, order[1:], strict=False)
    ]
