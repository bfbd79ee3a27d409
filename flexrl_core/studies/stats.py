"""Statistics of learning curves as plain functions of arrays (STYLE.md #14), after
Agarwal et al. 2021, "Deep RL at the edge of the statistical precipice" (rliable).

Scores come in shaped ``(seeds, points)`` (a learning curve per seed, or ``(runs, tasks)``
for the aggregate estimates) and go out as :class:`Interval` (point estimate, CI low, CI
high). Nothing here reads files or draws: ``analysis.py`` feeds it from the store,
``report.py`` draws what it returns, and the tests check it against direct computations.

**Which interval, and why** (issue 25 item 7; ``STATS_VERSION`` 2). The studies run 5
seeds (3 at the reduced scales, 15 at the thesis's). At that n a percentile bootstrap of a
mean under-covers: drawing normal data, its 95% interval held the true mean in 83% of
trials at 5 seeds, 89% at 10 and 91% at 15 (it is the normal interval with the sample's
*biased* spread, and no t quantile). So every interval of a **mean** or a **difference of
means** here is a t-interval, which is exact for normal data at every n, needs no
resampling, and is what a reader can check by hand. (BCa and bootstrap-t were not chosen:
they resample five values, and in a simulation bootstrap-t did no better than Welch on
skewed groups, 90% against 92% for a lognormal minus twice one.)

- a mean over seeds (final return, AUC, a component, a gain or drop, each point of a
  curve band): Student's t, ``mean ± t(n-1) · s/√n`` (:func:`mean_ci`); a drop or gain is
  a mean of per-seed differences, so that is the paired t-interval;
- a difference of two variants' means (the ``greater``, ``similar`` and ``faster``
  verdicts, ``final_difference``): Welch's t with Welch–Satterthwaite degrees of freedom
  (:func:`welch_ci`), the two groups' variances not assumed equal;
- an IQM (interquartile mean) of one sample: the Tukey–McLaughlin trimmed-mean
  t-interval (25% trimming, winsorized variance, ``n - 2g - 1`` degrees of freedom;
  Wilcox's ``trimci``) (:func:`trimmed_mean_ci`). rliable's stratified percentile
  bootstrap of an IQM over ``(runs, tasks)`` is kept where n allows it: every task with at
  least ``MIN_BOOTSTRAP_RUNS`` = 10 runs (simulated on normal data its 95% interval held
  the IQM in 90% of trials at 5 runs and 94% at 10 and more); with fewer runs it raises
  rather than report an interval that does not keep its promise. The bootstrap is
  ``scipy.stats.bootstrap``, which resamples each sample it is given on its own: rliable's
  stratified bootstrap when each task's runs are one sample, without the arch, statsmodels,
  pandas, matplotlib and seaborn that rliable pulls in.
- ``episodes_to_threshold_ratio`` (a ratio of two mean curves' first crossings) has no
  t-form: it keeps a percentile bootstrap (:func:`episodes_to_threshold_ratio` says how it
  resamples), and no verdict depends on it. Its coverage at 5 seeds is not established:
  read it as a rough range.

Measured by ``tests/test_stats_coverage.py`` at n = 5 (40,000 simulated samples, seeded;
``pytest -s`` prints them): on normal data Student's t of a mean covers 95.1%, Welch's
difference 95.7% (94.8% with standard deviations 2 and 6), the paired gain 95.1%, the IQM's
interval 94.8%, where the percentile bootstrap of a mean covered 84.6%. On lognormal
(σ = 1) returns, the intervals the verdicts use: Welch's difference of two variants
(one shifted from the other) 98.1%, a paired gain 97.5%. What no interval keeps at n = 5,
a skewed *mean*: the t-interval of a lognormal (σ = 1) mean covers 81.8%; and Welch's
difference of two groups skewed differently under-covers too (a lognormal minus a normal
group of equal mean 91.5%, an exponential minus three times one 90.2%).

History: ``STATS_VERSION`` 1 (summaries without a ``stats_version``): percentile-bootstrap
intervals (``scipy.stats.bootstrap``, 5000 resamples) for every statistic. 2: the
t-intervals above. 3: ``component_not_learned`` is reproduced only where another
component was learned (``verdicts.py``); the intervals are version 2's.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import numpy as np

# Bumped whenever a rule's meaning changes (an interval's method, a verdict's rule): every
# summary carries the version that made it, and tests/test_committed_summaries.py fails on
# a committed summary made under another one.
STATS_VERSION = 3
CONFIDENCE = 0.95
N_RESAMPLES = 5000
SEED = 0  # the bootstrap's own generator: a report's CIs are reproducible
MIN_BOOTSTRAP_RUNS = 10  # fewer runs per task: no percentile bootstrap (module docstring)
IQM_TRIM = 0.25  # the interquartile mean trims a quarter from each end


class Interval(NamedTuple):
    point: float
    low: float
    high: float

    def excludes_zero(self) -> bool:
        return self.low > 0 or self.high < 0

    def to_dict(self) -> dict[str, float]:
        return {"point": self.point, "low": self.low, "high": self.high}


def _sps() -> Any:
    """``scipy.stats``, imported on first use: importing it costs about 1.5 s of CPU (it
    parses its docstrings), which every server start and every CLI call that imports the
    studies would pay without computing a single interval."""
    from scipy import stats

    return stats


def iqm(scores: np.ndarray) -> float:
    """Interquartile mean: the mean of the middle 50% of all scores (25% trimmed from each
    end; rliable's ``aggregate_iqm``)."""
    return float(_sps().trim_mean(np.asarray(scores, dtype=float).ravel(), IQM_TRIM))


def mean(scores: np.ndarray) -> float:
    return float(np.mean(scores))


# -- t-intervals, vectorised: the seeds along ``axis``, any other axes are separate samples
Bounds = tuple[np.ndarray, np.ndarray, np.ndarray]  # (point, low, high), each an array


def _t_bounds(
    point: np.ndarray,
    variances: Sequence[np.ndarray],
    dfs: Sequence[float],
    confidence: float,
) -> Bounds:
    """``point ± t(df) · se`` where ``se²`` is the sum of independent parts' ``variances``
    (of their means) and ``df`` their Welch–Satterthwaite degrees of freedom (one part:
    its own). A zero ``se`` (every seed equal) gives the point itself."""
    parts = [np.asarray(v, dtype=float) for v in variances]
    se2 = sum(parts, np.zeros_like(parts[0]))
    spread = sum((v**2 / d for v, d in zip(parts, dfs, strict=True)), np.zeros_like(se2))
    with np.errstate(invalid="ignore", divide="ignore"):  # se2 = 0: the point, below
        half = _sps().t.ppf(0.5 + confidence / 2, se2**2 / spread) * np.sqrt(se2)
    half = np.where(se2 > 0, half, 0.0)
    p = np.asarray(point, dtype=float)
    return p, p - half, p + half


def mean_ci(x: np.ndarray, *, axis: int = -1, confidence: float = CONFIDENCE) -> Bounds:
    """Student's t-interval of the mean of the seeds along ``axis``: ``mean ± t(n-1) ·
    s/√n`` (n >= 2)."""
    x = np.asarray(x, dtype=float)
    n = x.shape[axis]
    return _t_bounds(x.mean(axis=axis), [x.var(axis=axis, ddof=1) / n], [n - 1], confidence)


def welch_ci(
    a: np.ndarray, b: np.ndarray, *, axis: int = -1, confidence: float = CONFIDENCE
) -> Bounds:
    """Welch's t-interval of ``mean(a) - mean(b)`` for two independent groups of seeds
    (along ``axis``; n >= 2 each), variances not assumed equal."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    na, nb = a.shape[axis], b.shape[axis]
    va, vb = a.var(axis=axis, ddof=1) / na, b.var(axis=axis, ddof=1) / nb
    return _t_bounds(a.mean(axis=axis) - b.mean(axis=axis), [va, vb], [na - 1, nb - 1], confidence)


def trimmed_mean_ci(
    x: np.ndarray, *, axis: int = -1, trim: float = IQM_TRIM, confidence: float = CONFIDENCE
) -> Bounds:
    """The Tukey–McLaughlin t-interval of the ``trim``-trimmed mean (IQM at 0.25) of the
    seeds along ``axis`` (Wilcox's ``trimci``): g = floor(trim·n) trimmed from each end
    (as ``scipy.stats.trim_mean``), se = winsorized s / ((1 - 2·trim)·√n), n - 2g - 1
    degrees of freedom."""
    x = np.moveaxis(np.asarray(x, dtype=float), axis, -1)
    n = x.shape[-1]
    g = int(trim * n)
    s = np.sort(x, axis=-1)
    winsorized = np.clip(x, s[..., g : g + 1], s[..., n - g - 1 : n - g])
    se = winsorized.std(axis=-1, ddof=1) / ((1 - 2 * trim) * np.sqrt(n))
    point = np.asarray(_sps().trim_mean(x, trim, axis=-1))
    return _t_bounds(point, [se**2], [n - 2 * g - 1], confidence)


# -- the percentile bootstrap, where it is kept ------------------------------------------
# The bootstrap hands its statistic every resample at once, as ``(..., runs)``; these are the
# known aggregates along that last axis (one call instead of ``n_resamples`` Python calls:
# 98 s -> about 1 s for fig7's medium summary). Any other aggregate goes row by row.
_ALONG_LAST_AXIS: dict[Callable[[np.ndarray], float], Callable[[np.ndarray], np.ndarray]] = {
    iqm: lambda x: np.asarray(_sps().trim_mean(x, IQM_TRIM, axis=-1)),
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
    res = _sps().bootstrap(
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


def _bootstrap_allowed(runs: int, what: str) -> None:
    if runs < MIN_BOOTSTRAP_RUNS:
        raise ValueError(
            f"{what}: {runs} runs per task; a percentile bootstrap under-covers below "
            f"{MIN_BOOTSTRAP_RUNS} (stats.py), and this aggregate has no t-interval here"
        )


def interval_estimate(
    scores: np.ndarray,
    aggregate: Callable[[np.ndarray], float],
    *,
    confidence: float = CONFIDENCE,
    n_resamples: int = N_RESAMPLES,
    seed: int = SEED,
) -> Interval:
    """``aggregate`` of a ``(runs, tasks)`` score matrix with its 95% CI; a 1-D array is
    one task. With one run, or every run equal, the CI is the point.

    ``mean``: a t-interval, stratified by task (the mean of the task means, each task's
    variance of its mean summed, Welch–Satterthwaite degrees of freedom; one task: Student's
    t). ``iqm`` of one task: the Tukey–McLaughlin trimmed-mean interval. Otherwise (an IQM
    over several tasks, any other aggregate): rliable's stratified percentile bootstrap
    (``get_interval_estimates``: each task's runs resampled on their own), only with at
    least ``MIN_BOOTSTRAP_RUNS`` runs per task; fewer raise ``ValueError``."""
    x = np.asarray(scores, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    point = aggregate(x)
    runs, tasks = x.shape
    if runs < 2 or np.all(x == x[0]):
        return Interval(point, point, point)
    if aggregate is mean:
        variances = [x[:, t].var(ddof=1) / runs / tasks**2 for t in range(tasks)]
        _, lo, hi = _t_bounds(np.asarray(point), variances, [runs - 1] * tasks, confidence)
        return Interval(point, float(lo), float(hi))
    if aggregate is iqm and tasks == 1:
        _, lo, hi = trimmed_mean_ci(x[:, 0], confidence=confidence)
        return Interval(point, float(lo), float(hi))
    _bootstrap_allowed(runs, "interval_estimate")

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
    curves: np.ndarray, *, confidence: float = CONFIDENCE
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean over seeds of ``(seeds, points)`` curves with a Student's t-interval at every
    point (a pointwise band, not a simultaneous one): (mean, low, high), each
    ``(points,)``."""
    x = np.asarray(curves, dtype=float)
    m = x.mean(axis=0)
    if x.shape[0] < 2:
        return m, m.copy(), m.copy()
    _, low, high = mean_ci(x, axis=0, confidence=confidence)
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
    """``aggregate(a) - aggregate(b)`` of two independent groups of seeds with its 95% CI:
    Welch's t-interval for ``mean`` (what the verdicts use); for another aggregate a
    percentile bootstrap that resamples each group on its own, only with at least
    ``MIN_BOOTSTRAP_RUNS`` seeds in each (fewer raise ``ValueError``)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    point = aggregate(a) - aggregate(b)
    if min(len(a), len(b)) < 2:
        return Interval(point, point, point)
    if aggregate is mean:
        _, lo, hi = welch_ci(a, b, confidence=confidence)
        return Interval(point, float(lo), float(hi))
    _bootstrap_allowed(min(len(a), len(b)), "difference_ci")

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
    the episode span: the mean return over training, per seed ``(seeds,)``. A per-seed
    scalar like a final return: its mean and differences take the same t-intervals."""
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

    def reference_learned(self, reference_episodes: np.ndarray) -> bool:
        """False where the reference stood at the threshold from its first evaluation
        (``reference_episodes[0]``, 0-based): it did not learn, and the ratio says nothing
        about learning speed."""
        return bool(self.reference_episodes > float(reference_episodes[0]) + 1.0)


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
    seeds independently (stratified by group): each resample recomputes the threshold from
    the resampled reference, both mean curves and both crossing episodes. It is kept at
    every n, also at 5 seeds where a percentile bootstrap of a mean under-covers: a ratio of
    two first-crossing episodes of mean curves, on the evaluation grid, has no t-form (the
    module docstring). No verdict depends on it; read its CI as a rough range.
    ``curves is reference`` (the reference against itself) gives 1 with no spread: both
    sides are the same seeds, not independent groups.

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
    drop: Interval  # mean over seeds of (before - after), with its paired t-interval
    recovery_episodes: int | None  # from the switch until the mean regains `before`


def switch_effect(
    curves: np.ndarray,
    episodes: np.ndarray,
    switch: int,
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
    drop = interval_estimate(x[:, i] - x[:, j], mean)  # the same seeds: a paired t-interval
    level = x[:, i].mean()
    m = x.mean(axis=0)
    back = [k for k in after if m[k] >= level]
    recovery = int(ep[back[0]] - switch + 1) if back else None
    return SwitchEffect(int(switch), int(ep[i]), int(ep[j]), drop, recovery)


__all__ = [
    "CONFIDENCE",
    "MIN_BOOTSTRAP_RUNS",
    "N_RESAMPLES",
    "STATS_VERSION",
    "Bounds",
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
    "mean_ci",
    "switch_effect",
    "trimmed_mean_ci",
    "welch_ci",
]
