"""The study intervals keep their 95% at 5 seeds (issue 25 item 7), checked by simulation.

Each check draws many 5-seed samples from a known distribution at once (vectorised, one
fixed seed: deterministic) and counts how often the 95% interval holds the true value.
With 40,000 samples a coverage's standard error is 0.1 percentage points, so ">= 93%"
fails an interval that under-covers as the percentile bootstrap did (83% for a mean at 5
seeds; checked below, so the test can tell the two apart). What no interval can promise
at n = 5, a skewed *mean*, is measured and printed (``pytest -s``), not asserted.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats as sps

from flexrl_core.studies import stats

N = 5  # the studies' seeds at medium scale
TRIALS = 40_000
PROMISE = 0.93  # 95% intervals, allowed 2 points of slack


def _coverage(bounds: stats.Bounds, true: float) -> float:
    _, low, high = bounds
    return float(np.mean((low <= true) & (true <= high)))


@pytest.fixture
def rng() -> np.random.Generator:
    """Each test its own fixed stream: the same draws whichever tests run."""
    return np.random.default_rng(20250)


def _check(what: str, bounds: stats.Bounds, true: float) -> None:
    covered = _coverage(bounds, true)
    print(f"\n{what}, n = {N}: {covered:.1%}")
    assert covered >= PROMISE, f"{what}: {covered:.1%} < {PROMISE:.0%}"


def test_the_vectorised_intervals_are_the_ones_the_verdicts_use(rng):
    """The simulation checks ``mean_ci`` / ``welch_ci`` on (trials, seeds) arrays; the
    summaries and verdicts call ``interval_estimate`` / ``difference_ci`` one sample at a
    time. Both are one computation, and equal scipy's t-test intervals."""
    a, b = rng.normal(size=(3, N)), rng.lognormal(size=(3, N))
    _, lo, hi = stats.mean_ci(a)
    _, dlo, dhi = stats.welch_ci(a, b)
    for k in range(3):
        assert stats.interval_estimate(a[k], stats.mean)[1:] == pytest.approx((lo[k], hi[k]))
        assert stats.difference_ci(a[k], b[k])[1:] == pytest.approx((dlo[k], dhi[k]))
        t = sps.ttest_1samp(a[k], 0.0).confidence_interval(0.95)
        w = sps.ttest_ind(a[k], b[k], equal_var=False).confidence_interval(0.95)
        assert (lo[k], hi[k]) == pytest.approx((t.low, t.high))
        assert (dlo[k], dhi[k]) == pytest.approx((w.low, w.high))


def test_normal_data_mean_and_difference_keep_95_percent_at_5_seeds(rng):
    x = rng.normal(3.0, 2.0, size=(TRIALS, N))
    _check("Student's t, normal mean", stats.mean_ci(x), 3.0)
    a, b = rng.normal(3.0, 2.0, size=(2, TRIALS, N))
    _check("Welch, normal difference", stats.welch_ci(a, b), 0.0)
    wide = rng.normal(1.0, 6.0, size=(TRIALS, N))  # unequal variances: Welch's own case
    _check("Welch, normal difference, σ 2 vs 6", stats.welch_ci(a, wide), 2.0)
    # the paired form (a gain or a drop of the same seeds) is the mean's interval on the
    # per-seed differences
    before = rng.normal(0.0, 5.0, size=(TRIALS, N))
    after = before + rng.normal(2.0, 1.0, size=(TRIALS, N))
    _check("paired t, normal gain", stats.mean_ci(after - before), 2.0)


def test_skewed_data_difference_intervals_keep_95_percent_at_5_seeds(rng):
    """The verdicts' intervals on a skewed (lognormal, σ = 1) return distribution: Welch's
    difference between two variants (greater, similar, faster), one shifted from the other,
    and the paired interval of a gain between two skewed evaluations of the same seeds."""
    a, b = rng.lognormal(0.0, 1.0, size=(2, TRIALS, N))
    _check("Welch, lognormal difference", stats.welch_ci(a + 2.0, b), 2.0)
    first, later = rng.lognormal(0.0, 1.0, size=(2, TRIALS, N))
    _check("paired t, lognormal gain", stats.mean_ci(later + 1.0 - first), 1.0)


def test_the_percentile_bootstrap_fails_the_same_check(rng):
    """What the intervals replaced (stats version 1), measured by the same rule: it must
    fail it, or the check above could not tell a good interval from a bad one."""
    x = rng.normal(size=(2_000, N))
    res = sps.bootstrap(
        (x,), np.mean, axis=-1, method="percentile", n_resamples=2_000, rng=rng, vectorized=True
    )
    low, high = res.confidence_interval.low, res.confidence_interval.high
    covered = float(np.mean((low <= 0.0) & (high >= 0.0)))
    print(f"\npercentile bootstrap of a normal mean, n = {N}: {covered:.1%}")
    assert covered < 0.88


def test_report_what_no_interval_promises_at_5_seeds(rng):
    """Measured and printed, not asserted: a skewed mean defeats every interval at n = 5;
    Welch's difference of two groups skewed differently under-covers too. The IQM's
    Tukey-McLaughlin interval on normal data, for the record."""
    mu = np.exp(0.5)
    logn = rng.lognormal(0.0, 1.0, size=(TRIALS, N))
    normal = rng.normal(mu, 1.0, size=(TRIALS, N))
    expo, expo3 = rng.exponential(1.0, size=(2, TRIALS, N))
    iqm_normal = rng.normal(0.0, 1.0, size=(TRIALS, N))
    figures = {
        "t-interval of a lognormal (σ = 1) mean": _coverage(stats.mean_ci(logn), mu),
        "Welch, lognormal (σ = 1) minus normal, equal means": _coverage(
            stats.welch_ci(logn, normal), 0.0
        ),
        "Welch, exponential minus 3 x exponential": _coverage(
            stats.welch_ci(expo, 3 * expo3), -2.0
        ),
        "Tukey-McLaughlin IQM interval, normal data": _coverage(
            stats.trimmed_mean_ci(iqm_normal), 0.0
        ),
    }
    print(f"\ncoverage of 95% intervals at n = {N} ({TRIALS} samples):")
    for what, value in figures.items():
        print(f"  {what}: {value:.1%}")
    assert all(0.0 < v <= 1.0 for v in figures.values())
