"""Interval statistics for leaderboards: Wilson intervals per cell, seed-bootstrap intervals for averages.

Every success rate in a leaderboard is a proportion of episodes. Two intervals are used (docs/report.md):

* a cell pooled over seeds is ``k`` successes out of ``n`` episodes: the 95% **Wilson score interval**
  (Wilson 1927; no continuity correction: what ``scipy.stats.binomtest(k, n).proportion_ci(method="wilson")``
  gives, to the last digit, written out here because importing scipy.stats costs every process two seconds)

      centre = (k + z²/2) / (n + z²),   half = z / (n + z²) · sqrt(k (n − k) / n + z²/4),   z = Φ⁻¹(0.975);

* an average over cells (the "Avg." column of the paper's Table 2) is a mean of per-cell rates whose spread
  comes mostly from training seeds, not episodes, so its interval is a **seed bootstrap**: resample the seeds
  with replacement (``numpy.random.default_rng(BOOTSTRAP_SEED)``, ``BOOTSTRAP_RESAMPLES`` resamples), recompute
  the statistic on each resample, and take the 2.5% / 97.5% percentiles (numpy's default linear quantiles).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

CONFIDENCE = 0.95
BOOTSTRAP_RESAMPLES = 10_000
BOOTSTRAP_SEED = 0


@dataclass(frozen=True)
class Estimate:
    """A point estimate with its interval; ``low``/``high`` are ``None`` where no interval is defined."""

    value: float
    low: float | None
    high: float | None
    method: str

    def as_dict(self) -> dict:
        return {"value": self.value, "low": self.low, "high": self.high, "interval": self.method}


def wilson_interval(successes: int, episodes: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """The Wilson score interval of ``successes`` out of ``episodes`` (see the module docstring)."""
    if episodes <= 0:
        raise ValueError("a Wilson interval needs at least one episode")
    if not 0 <= successes <= episodes:
        raise ValueError(f"successes {successes} outside [0, {episodes}]")
    from scipy.special import ndtri  # the normal quantile scipy.stats uses; a third of scipy.stats' import time

    # Newcombe (1998)'s arrangement of the formula, as scipy computes it (the same floats, last digit included)
    k, n = int(successes), int(episodes)
    p, z = k / n, float(ndtri(0.5 + 0.5 * confidence))
    denom = 2 * (n + z**2)
    centre = (2 * n * p + z**2) / denom
    delta = z / denom * math.sqrt(4 * n * p * (1 - p) + z**2)
    return (0.0 if k == 0 else centre - delta), (1.0 if k == n else centre + delta)


def pooled_rate(successes: int, episodes: int, confidence: float = CONFIDENCE) -> Estimate:
    """Success rate ``k / n`` of a cell pooled over seeds, with its Wilson interval."""
    low, high = wilson_interval(successes, episodes, confidence)
    return Estimate(successes / episodes, low, high, f"wilson {confidence:.0%}")


def _mean_of_group_means(successes: Sequence[np.ndarray], episodes: Sequence[np.ndarray]) -> np.ndarray:
    """Mean over groups of (mean over cells of pooled rate); leading axes are resamples."""
    per_group = [(s.sum(axis=-2) / e.sum(axis=-2)).mean(axis=-1) for s, e in zip(successes, episodes, strict=True)]
    return np.mean(per_group, axis=0)


def seed_bootstrap_mean(
    successes: Sequence[np.ndarray] | np.ndarray,
    episodes: Sequence[np.ndarray] | np.ndarray,
    resamples: int = BOOTSTRAP_RESAMPLES,
    seed: int = BOOTSTRAP_SEED,
    confidence: float = CONFIDENCE,
) -> Estimate:
    """Average success over cells (and over groups) with a seed-bootstrap percentile interval.

    ``successes[g]`` and ``episodes[g]`` are ``[seeds, cells]`` count matrices of group ``g`` (a single matrix
    pair means one group). The statistic is the mean over groups of the mean over cells of the rate pooled over
    the seeds of that group: for one group with equal episodes per run this is the paper's "Avg." over the
    held-out cells. Each resample draws, for each group independently, as many seeds as it has, with
    replacement; the percentile interval of the resampled statistic is returned. With fewer than two seeds in
    every group no resampling is possible and the interval is ``None``.
    """
    if isinstance(successes, np.ndarray):
        successes, episodes = [successes], [episodes]
    s_list = [np.asarray(s, dtype=np.int64) for s in successes]
    e_list = [np.asarray(e, dtype=np.int64) for e in episodes]
    for s, e in zip(s_list, e_list, strict=True):
        if s.ndim != 2 or s.shape != e.shape or s.shape[0] == 0 or s.shape[1] == 0:
            raise ValueError(f"expected matching non-empty [seeds, cells] matrices, got {s.shape} and {e.shape}")
        if (e <= 0).any() or (s < 0).any() or (s > e).any():
            raise ValueError("every run needs 0 <= successes <= episodes and episodes > 0 in every cell")
    point = float(_mean_of_group_means(s_list, e_list))
    if all(s.shape[0] < 2 for s in s_list):
        return Estimate(point, None, None, "none (one seed)")
    rng = np.random.default_rng(seed)
    s_res, e_res = [], []
    for s, e in zip(s_list, e_list, strict=True):
        idx = rng.integers(0, s.shape[0], size=(resamples, s.shape[0]))
        s_res.append(s[idx])  # [resamples, seeds, cells]
        e_res.append(e[idx])
    stat = _mean_of_group_means(s_res, e_res)
    alpha = 1.0 - confidence
    low, high = np.quantile(stat, [alpha / 2, 1 - alpha / 2])
    return Estimate(point, float(low), float(high), f"seed bootstrap {confidence:.0%} ({resamples} resamples)")


def run_bootstrap_mean(
    values: Sequence[float],
    resamples: int = BOOTSTRAP_RESAMPLES,
    seed: int = BOOTSTRAP_SEED,
    confidence: float = CONFIDENCE,
) -> Estimate:
    """The mean of one value per run (a run's held-out average, or a paired difference of two methods' runs) with
    a percentile interval from resampling the runs with replacement; ``None`` with fewer than two runs."""
    x = np.asarray(values, dtype=np.float64)
    if x.ndim != 1 or x.size == 0:
        raise ValueError(f"expected a non-empty list of values, got shape {x.shape}")
    point = float(x.mean())
    if x.size < 2:
        return Estimate(point, None, None, "none (one run)")
    rng = np.random.default_rng(seed)
    stat = x[rng.integers(0, x.size, size=(resamples, x.size))].mean(axis=1)
    alpha = 1.0 - confidence
    low, high = np.quantile(stat, [alpha / 2, 1 - alpha / 2])
    return Estimate(point, float(low), float(high), f"run bootstrap {confidence:.0%} ({resamples} resamples)")


#: The power at which :func:`paired_resolution` states what a board can detect.
POWER = 0.8
#: :func:`paired_resolution` stops counting the pairs a margin needs here.
MAX_PAIRS = 1000


def paired_resolution(
    diffs: Sequence[float], margin: float | None = None, confidence: float = CONFIDENCE, power: float = POWER
) -> dict | None:
    """What a paired difference over ``n`` runs can resolve, from the spread ``sd`` (ddof 1) of its pairs: the
    paired t interval of the mean, ``mean ± t(1 − α/2, n − 1) · sd / √n``; the smallest true difference a two-sided
    paired t-test at level α = 1 − ``confidence`` detects with ``power``, ``(t(1 − α/2, n − 1) + t(power, n − 1)) ·
    sd / √n``; and the fewest pairs that make ``margin`` detectable by the same formula (``None`` beyond
    :data:`MAX_PAIRS`). ``None`` with fewer than two pairs."""
    x = np.asarray(diffs, dtype=np.float64)
    if x.size < 2:
        return None
    from scipy.stats import t  # imported here: it costs seconds, and only the paired tables need it

    alpha = 1.0 - confidence
    sd = float(x.std(ddof=1))

    def detectable(n: int) -> float:
        return float((t.ppf(1 - alpha / 2, n - 1) + t.ppf(power, n - 1)) * sd / math.sqrt(n))

    half = float(t.ppf(1 - alpha / 2, x.size - 1) * sd / math.sqrt(x.size))
    mean = float(x.mean())
    out: dict = {"sd": sd, "t_low": mean - half, "t_high": mean + half, "power": power}
    out["detectable"] = detectable(x.size)
    if margin is not None:
        out["margin"] = margin
        out["pairs_needed"] = next((n for n in range(2, MAX_PAIRS + 1) if detectable(n) <= abs(margin)), None)
    return out
