"""Statistics of learning curves as plain functions of arrays (STYLE.md #14), after
Agarwal et al. 2021, "Deep RL at the edge of the statistical precipice" (rliable).

Scores come in shaped ``(seeds, points)`` (a learning curve per seed, or ``(runs, tasks)``
for the aggregate estimates) and go out as :class:`Interval` (point estimate, CI low, CI
high). Bootstrap CIs are percentile intervals from ``scipy.stats.bootstrap``. rliable
itself installs with the pinned stack but pulls in arch, statsmodels, pandas, matplotlib
and seaborn for the two functions used here; scipy is already pinned, and its bootstrap
resamples each sample it is given independently, which *is* rliable's stratified
bootstrap when each task's runs are one sample. Percentile intervals as rliable's default.

Nothing here reads files or draws: ``analysis.py`` feeds it from the store, ``report.py``
draws what it returns, and the tests check it against direct computations.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
from scipy import stats as sps

CONFIDENCE = 0.95
N_RESAMPLES = 5000
SEED = 0  # the bootstrap's own generator: a report's CIs are reproducible


class Interval(NamedTuple):
    point: float
    low: float
    high: float

    def excludes_zero(self) -> bool:
        return self.low > 0 or self.high < 0

    def to_dict(self) -> dict[str, float]:
        return {"point": self.point, "low": self.low, "high": self.high}


def iqm(scores: np.ndarray) -> float:
    """Interquartile mean: the mean of the middle 50% of all scores (25% trimmed from each
    end; rliable's ``aggregate_iqm``)."""
    return float(sps.trim_mean(np.asarray(scores, dtype=float).ravel(), 0.25))


def mean(scores: np.ndarray) -> float:
    return float(np.mean(scores))


# The bootstrap hands its statistic every resample at once, as ``(..., runs)``; these are the
# known aggregates along that last axis (one call instead of ``n_resamples`` Python calls:
# 98 s -> about 1 s for fig7's medium summary). Any other aggregate goes row by row.
_ALONG_LAST_AXIS: dict[Callable[[np.ndarray], float], Callable[[np.ndarray], np.ndarray]] = {
    iqm: lambda x: np.asarray(sps.trim_mean(x, 0.25, axis=-1)),
    mean: lambda x: np.asarray(np.mean(x, axis=-1)),
}


def _along_last_axis(aggregate: Callable[[np.ndarray], float], x: np.ndarray) -> np.ndarray:
    vectorized = _ALONG_LAST_AXIS.get(aggregate)
    if vectorized is not None:
        return vectorized(x)
    return np.asarray(np.apply_along_axis(aggregate, -1, x))


def _rng(seed: int) -> np.random.Generator:
    return np.random.default_rng(seed)


def _percentile_bootstrap(
    data: tuple[np.ndarray, ...],
    statistic: Callable[..., Any],
    *,
    confidence: float,
    n_resamples: int,
    seed: int,
    **options: Any,
) -> tuple[Any, Any]:
    """(low, high) of ``statistic``'s percentile-bootstrap CI over ``data`` (each sample
    resampled on its own; the statistic takes every resample at once). NaN bounds mean
    every resample gave the same value."""
    res = sps.bootstrap(
        data,
        statistic,
        vectorized=True,
        confidence_level=confidence,
        n_resamples=n_resamples,
        method="percentile",
        rng=_rng(seed),
        **options,
    )
    return res.confidence_interval.low, res.confidence_interval.high


def interval_estimate(
    scores: np.ndarray,
    aggregate: Callable[[np.ndarray], float],
    *,
    confidence: float = CONFIDENCE,
    n_resamples: int = N_RESAMPLES,
    seed: int = SEED,
) -> Interval:
    """``aggregate`` of a ``(runs, tasks)`` score matrix with a stratified-bootstrap CI:
    the runs of each task are resampled with replacement, independently per task (rliable's
    ``get_interval_estimates``). A 1-D array is one task. With one run the CI is the point."""
    x = np.asarray(scores, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    point = aggregate(x)
    if x.shape[0] < 2 or np.all(x == x[0]):
        return Interval(point, point, point)

    def statistic(*columns: np.ndarray, axis: int = -1) -> np.ndarray:
        # columns: one (..., runs) resample per task; stack to (..., runs, tasks)
        stacked = np.stack(columns, axis=-1)
        flat = stacked.reshape(*stacked.shape[:-2], -1)
        return _along_last_axis(aggregate, flat)

    lo, hi = _percentile_bootstrap(
        tuple(x.T),
        statistic,
        confidence=confidence,
        n_resamples=n_resamples,
        seed=seed,
        paired=False,
    )
    return Interval(point, float(lo), float(hi))


def curve_ci(
    curves: np.ndarray,
    *,
    confidence: float = CONFIDENCE,
    n_resamples: int = N_RESAMPLES,
    seed: int = SEED,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean over seeds of ``(seeds, points)`` curves with a percentile-bootstrap CI at every
    point: (mean, low, high), each ``(points,)``."""
    x = np.asarray(curves, dtype=float)
    m = x.mean(axis=0)
    if x.shape[0] < 2:
        return m, m.copy(), m.copy()
    lo, hi = _percentile_bootstrap(
        (x,), np.mean, confidence=confidence, n_resamples=n_resamples, seed=seed, axis=0
    )
    low = np.where(np.isnan(lo), m, lo)
    high = np.where(np.isnan(hi), m, hi)
    return m, low, high


def difference_ci(
    a: np.ndarray,
    b: np.ndarray,
    aggregate: Callable[[np.ndarray], float] = mean,
    *,
    confidence: float = CONFIDENCE,
    n_resamples: int = N_RESAMPLES,
    seed: int = SEED,
) -> Interval:
    """``aggregate(a) - aggregate(b)`` of two independent groups of seeds, with a bootstrap
    CI that resamples each group on its own (stratified by group)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    point = aggregate(a) - aggregate(b)
    if min(len(a), len(b)) < 2:
        return Interval(point, point, point)

    def statistic(x: np.ndarray, y: np.ndarray, axis: int = -1) -> np.ndarray:
        diff: np.ndarray = _along_last_axis(aggregate, x) - _along_last_axis(aggregate, y)
        return diff

    lo, hi = _percentile_bootstrap(
        (a, b), statistic, confidence=confidence, n_resamples=n_resamples, seed=seed
    )
    if np.isnan(lo) or np.isnan(hi):  # every resample identical
        return Interval(point, point, point)
    return Interval(point, float(lo), float(hi))


def auc(curves: np.ndarray, episodes: np.ndarray) -> np.ndarray:
    """Area under each ``(seeds, points)`` curve over ``episodes`` (trapezoids), divided by
    the episode span: the mean return over training, per seed ``(seeds,)``."""
    x = np.asarray(curves, dtype=float)
    ep = np.asarray(episodes, dtype=float)
    if len(ep) < 2:
        return x[:, 0].copy()
    mean_return: np.ndarray = np.trapezoid(x, ep, axis=1) / (ep[-1] - ep[0])
    return mean_return


def episodes_to_threshold(
    mean_curve: np.ndarray, episodes: np.ndarray, threshold: float
) -> int | None:
    """The first evaluated episode (0-based, as stored) at which the mean curve reaches
    ``threshold``; ``None`` if it never does."""
    hits = np.nonzero(np.asarray(mean_curve) >= threshold)[0]
    return int(np.asarray(episodes)[hits[0]]) if len(hits) else None


def _episodes_to_reach(
    mean_curves: np.ndarray,
    episodes: np.ndarray,
    threshold: np.ndarray,
    censor: int,
    from_episode: int = 0,
) -> np.ndarray:
    """Training episodes done (evaluated episode + 1) when each ``(R, points)`` mean curve
    first reaches its ``threshold`` (R,) at an evaluation from ``from_episode`` on;
    ``censor`` where it never does."""
    counts = np.asarray(episodes) >= from_episode  # (points,)
    hit = (mean_curves >= threshold[:, None]) & counts  # (R, points)
    first = hit.argmax(axis=1)
    done = np.asarray(episodes, dtype=float)[first] + 1.0
    return np.where(hit.any(axis=1), done, float(censor))


class ThresholdRatio(NamedTuple):
    """``episodes_to_threshold_ratio`` of a variant against a reference (issue 15)."""

    ratio: Interval  # episodes to threshold of the variant / of the reference, 95% CI
    threshold: float  # fraction x the reference's final mean return
    episodes: float  # training episodes the variant's mean curve needed (or the censor)
    reference_episodes: float  # ... the reference's
    censored: bool  # the variant's mean curve never reached it: the ratio is a lower bound


def episodes_to_threshold_ratio(
    curves: np.ndarray,
    episodes: np.ndarray,
    reference: np.ndarray,
    reference_episodes: np.ndarray,
    *,
    fraction: float = 0.8,
    censor: int | None = None,
    reference_censor: int | None = None,
    from_episode: int = 0,
    confidence: float = CONFIDENCE,
    n_resamples: int = N_RESAMPLES,
    seed: int = SEED,
) -> ThresholdRatio:
    """Episodes a variant's mean curve needs to reach ``fraction`` of the reference's final
    mean return, divided by the episodes the reference's own mean curve needs.

    ``curves`` (seeds, points) at ``episodes`` (0-based evaluated episodes, as stored);
    ``reference`` likewise. An evaluation at episode e counts e + 1 training episodes. A
    curve that never reaches the threshold counts ``censor`` episodes (default: its last
    evaluated episode + 1), so its ratio is a lower bound. The CI is a percentile bootstrap
    (``scipy.stats.bootstrap``) that resamples the variant's seeds and the reference's
    seeds independently (stratified by group, as :func:`difference_ci`): each resample
    recomputes the threshold from the resampled reference, both mean curves and both
    crossing episodes. ``curves is reference`` (the reference against itself) gives 1 with
    no spread: both sides are the same seeds, not independent groups.

    ``from_episode``: the variant's evaluations before it count only from there (its last
    stage's start): before, a curriculum evaluates a smaller task on its own reward (the
    Reacher's inner link alone scores above two links' threshold), which is not reaching
    the whole task's return. The episodes are still counted from the run's start."""
    x = np.asarray(curves, dtype=float)
    ref = np.asarray(reference, dtype=float)
    ep, ref_ep = np.asarray(episodes), np.asarray(reference_episodes)
    c_x = int(ep[-1]) + 1 if censor is None else censor
    c_ref = int(ref_ep[-1]) + 1 if reference_censor is None else reference_censor

    def ratios(ia: np.ndarray, ib: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        # ia (R, seeds), ib (R, reference seeds): seed indices of R resamples
        m_x = x[ia].mean(axis=1)  # (R, points)
        m_ref = ref[ib].mean(axis=1)
        thr = fraction * m_ref[:, -1]  # (R,)
        n_x = _episodes_to_reach(m_x, ep, thr, c_x, from_episode)
        n_ref = _episodes_to_reach(m_ref, ref_ep, thr, c_ref)
        return n_x / n_ref, n_x, n_ref

    ia0, ib0 = np.arange(x.shape[0])[None], np.arange(ref.shape[0])[None]
    r0, n_x0, n_ref0 = ratios(ia0, ib0)
    point = float(r0[0])
    thr0 = float(fraction * ref.mean(axis=0)[-1])
    reached = bool(((x.mean(axis=0) >= thr0) & (ep >= from_episode)).any())
    interval = Interval(point, point, point)
    same = curves is reference  # a variant against itself: the same seeds, exactly 1
    if min(x.shape[0], ref.shape[0]) >= 2 and not same:

        def statistic(ia: np.ndarray, ib: np.ndarray, axis: int = -1) -> np.ndarray:
            a, b = np.asarray(ia).astype(int), np.asarray(ib).astype(int)
            shape = a.shape[:-1]
            r = ratios(a.reshape(-1, a.shape[-1]), b.reshape(-1, b.shape[-1]))[0]
            return r.reshape(shape)

        lo, hi = _percentile_bootstrap(
            (np.arange(x.shape[0]), np.arange(ref.shape[0])),
            statistic,
            confidence=confidence,
            n_resamples=n_resamples,
            seed=seed,
            paired=False,
        )
        if not (np.isnan(lo) or np.isnan(hi)):  # NaN: every resample identical
            interval = Interval(point, float(lo), float(hi))
    return ThresholdRatio(interval, thr0, float(n_x0[0]), float(n_ref0[0]), not reached)


class SwitchEffect(NamedTuple):
    episode: int  # first episode of the new stage
    before_episode: int  # the last evaluation of the old stage
    after_episode: int  # the first evaluation of the new one
    drop: Interval  # mean over seeds of (before - after), with its CI
    recovery_episodes: int | None  # from the switch until the mean regains `before`


def switch_effect(
    curves: np.ndarray,
    episodes: np.ndarray,
    switch: int,
    *,
    seed: int = SEED,
    n_resamples: int = N_RESAMPLES,
) -> SwitchEffect | None:
    """The drop in return at a stage switch and the episodes until the mean curve is back at
    its pre-switch level; ``None`` when no evaluation lies on both sides of the switch."""
    ep = np.asarray(episodes)
    before = np.nonzero(ep < switch)[0]
    after = np.nonzero(ep >= switch)[0]
    if not len(before) or not len(after):
        return None
    i, j = before[-1], after[0]
    x = np.asarray(curves, dtype=float)
    drop = interval_estimate(x[:, i] - x[:, j], mean, seed=seed, n_resamples=n_resamples)
    level = x[:, i].mean()
    m = x.mean(axis=0)
    back = [k for k in after if m[k] >= level]
    recovery = int(ep[back[0]] - switch + 1) if back else None
    return SwitchEffect(int(switch), int(ep[i]), int(ep[j]), drop, recovery)


__all__ = [
    "CONFIDENCE",
    "N_RESAMPLES",
    "Interval",
    "SwitchEffect",
    "ThresholdRatio",
    "auc",
    "curve_ci",
    "difference_ci",
    "episodes_to_threshold",
    "episodes_to_threshold_ratio",
    "interval_estimate",
    "iqm",
    "mean",
    "switch_effect",
]
