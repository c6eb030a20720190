"""Small statistics of the scores: rates and percentiles that are None on no data, and a
one-sided Clopper-Pearson bound for a rate of rare events.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

#: Confidence of the one-sided upper bound printed for the false-reliable rate.
CONFIDENCE = 0.95


def binomial_cdf(k: int, n: int, p: float) -> float:
    """``P(X <= k)`` for ``X ~ Binomial(n, p)``, summed exactly in log space.

    Parameters
    ----------
    k : int
        Events, at least 0.
    n : int
        Trials.
    p : float
        Probability of an event per trial.

    Returns
    -------
    float
        In [0, 1].
    """
    if p <= 0.0 or k >= n:
        return 1.0
    if p >= 1.0:
        return 0.0
    return _binomial_cdf(_log_binomial_coefficients(k, n), n, p)


def _log_binomial_coefficients(k: int, n: int) -> np.ndarray:
    """``log C(n, i)`` for ``i = 0..k``."""
    lgamma_n = math.lgamma(n + 1)
    return np.array([lgamma_n - math.lgamma(i + 1) - math.lgamma(n - i + 1)
                     for i in range(k + 1)])


def _binomial_cdf(log_coefficients: np.ndarray, n: int, p: float) -> float:
    i = np.arange(len(log_coefficients), dtype=np.float64)
    log_terms = log_coefficients + i * math.log(p) + (n - i) * math.log1p(-p)
    return float(min(1.0, np.exp(log_terms).sum()))


def clopper_pearson_upper(k: int, n: int, confidence: float = CONFIDENCE) -> float:
    """One-sided Clopper-Pearson upper confidence bound of a binomial rate.

    The largest ``p`` still consistent with ``k`` or fewer events in ``n``
    trials: ``P(X <= k | n, p) = 1 - confidence``. For ``k = 0`` that is
    ``1 - (1 - confidence) ** (1 / n)``, about ``3 / n`` at 95 % (the rule of
    three); otherwise it is found by bisection on :func:`binomial_cdf`.

    Parameters
    ----------
    k : int
        Events, ``0 <= k <= n``.
    n : int
        Trials, at least 1.
    confidence : float
        In (0, 1).

    Returns
    -------
    float
        The bound, in [k / n, 1].
    """
    if n < 1 or not 0 <= k <= n:
        raise ValueError(f"expected 0 <= k <= n and n >= 1, got k={k}, n={n}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")
    alpha = 1.0 - confidence
    if k == n:
        return 1.0
    if k == 0:
        return 1.0 - alpha ** (1.0 / n)
    log_coefficients = _log_binomial_coefficients(k, n)
    low, high = k / n, 1.0  # cdf(low) > alpha >= cdf(high); the cdf falls with p
    for _ in range(60):
        middle = (low + high) / 2
        if _binomial_cdf(log_coefficients, n, middle) > alpha:
            low = middle
        else:
            high = middle
    return high


def rate(flags: Sequence[bool]) -> float | None:
    """The fraction of true flags.

    Parameters
    ----------
    flags : sequence of bool

    Returns
    -------
    float or None
        In [0, 1]; None for no flags.
    """
    return float(np.mean(flags)) if len(flags) else None


def percentile(values: Sequence[float], q: float) -> float | None:
    """The ``q``-th percentile of ``values`` (numpy's linear interpolation).

    Parameters
    ----------
    values : sequence or 1-D array of float
    q : float
        In [0, 100].

    Returns
    -------
    float or None
        In the unit of ``values``; None for no values.
    """
    return float(np.percentile(values, q)) if len(values) else None


@dataclass(frozen=True)
class Gap:
    """A run of consecutive false flags in a time series.

    Attributes
    ----------
    start_s : float
        Time of its first frame, s.
    end_s : float
        Time of the next true frame, or of the last frame when none came, s.
    ended : bool
        A true frame came after it.
    """

    start_s: float
    end_s: float
    ended: bool

    @property
    def duration_s(self) -> float:
        return self.end_s - self.start_s


def gaps(times_s: np.ndarray, flags: np.ndarray) -> list[Gap]:
    """Every run of false flags (an untracked stretch, for tracked flags), in order.

    Parameters
    ----------
    times_s : (N,) float array
        Frame times, s, increasing.
    flags : (N,) bool array

    Returns
    -------
    list of Gap
    """
    flags = np.asarray(flags, bool)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], (~flags).astype(np.int8), [0]])))
    out = []
    for first, end in zip(edges[::2], edges[1::2]):
        ended = bool(end < len(times_s))
        out.append(Gap(float(times_s[first]), float(times_s[end] if ended else times_s[-1]), ended))
    return out
