"""Statistics for the sweep report: IQM, bootstrap confidence intervals, probability of improvement.

Follows Agarwal et al. (2021, rliable): the interquartile mean as the point estimate and
percentile bootstrap intervals over runs (stratified by group when several groups are pooled).
Cross-checked against rliable 1.2.0 on the committed 75 runs of ``results/mujoco-v5``: every
point estimate equal and every CI within Monte-Carlo noise, in a fifth of a second where
rliable (which needs pandas < 3) took minutes; the exact and stratified rank tests here are
ones rliable does not offer.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from scipy import stats as sps

MIN_RUNS = 3  # fewer runs per group: no interval (a bootstrap of 1-2 values means nothing)
SPLITS = 20_000  # random within-task splits drawn by stratified_rank_test


def _interval(values: np.ndarray, confidence: float) -> tuple[float, float]:
    alpha = (1 - confidence) / 2
    return float(np.quantile(values, alpha)), float(np.quantile(values, 1 - alpha))


def iqm(x: Sequence[float], axis: int | None = None):
    """Interquartile mean: the mean of the middle 50 % (``scipy.stats.trim_mean(x, 0.25)``).

    With ``axis``, computed along it for every other index at once (the bootstrap's rows).
    """
    x = np.asarray(x, dtype=float)
    if x.size == 0:
        return float("nan")
    if axis is None:
        return float(sps.trim_mean(x, 0.25))
    return sps.trim_mean(x, 0.25, axis=axis)


def bootstrap_ci(
    x: Sequence[float],
    statistic: Callable[..., np.ndarray] = iqm,
    *,
    confidence: float = 0.95,
    resamples: int = 5000,
    seed: int = 0,
) -> tuple[float, float]:
    """Percentile bootstrap interval of ``statistic`` over the runs in ``x``.

    ``statistic(array, axis=1)`` must reduce each row of a ``[resamples, n]`` array
    (``iqm`` and ``np.mean`` do)."""
    x = np.asarray(x, dtype=float)
    if x.size < MIN_RUNS:
        return (float("nan"), float("nan"))
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, x.size, size=(resamples, x.size))
    values = statistic(x[idx], axis=1)  # one statistic per resample, vectorised
    return _interval(values, confidence)


def difference_ci(
    x: Sequence[float],
    y: Sequence[float],
    statistic: Callable[..., np.ndarray] = iqm,
    *,
    confidence: float = 0.95,
    resamples: int = 5000,
    seed: int = 0,
) -> tuple[float, float, float]:
    """``statistic(x) - statistic(y)`` with a bootstrap interval, resampling each group
    on its own (stratified). Returns (estimate, low, high)."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    estimate = statistic(x) - statistic(y)
    if x.size < MIN_RUNS or y.size < MIN_RUNS:
        return estimate, float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    ix = rng.integers(0, x.size, size=(resamples, x.size))
    iy = rng.integers(0, y.size, size=(resamples, y.size))
    values = statistic(x[ix], axis=1) - statistic(y[iy], axis=1)
    return (estimate, *_interval(values, confidence))


def _improvement(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """P(X > Y) + P(X = Y) / 2 over all pairs of runs along the last axis: ``x`` ``[..., n]``
    against ``y`` ``[..., m]`` gives ``[...]``."""
    x, y = x[..., :, None], y[..., None, :]
    return ((x > y) + 0.5 * (x == y)).mean(axis=(-2, -1))


def probability_of_improvement(x: Sequence[float], y: Sequence[float]) -> float:
    """P(X > Y) + P(X = Y) / 2 over all pairs of runs (the Mann-Whitney U statistic / (n m))."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if x.size == 0 or y.size == 0:
        return float("nan")
    return float(_improvement(x, y))


def probability_of_improvement_ci(
    x: Sequence[float],
    y: Sequence[float],
    *,
    confidence: float = 0.95,
    resamples: int = 5000,
    seed: int = 0,
) -> tuple[float, float, float]:
    """Probability of improvement with a stratified bootstrap interval: (estimate, low, high)."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    estimate = probability_of_improvement(x, y)
    if x.size < MIN_RUNS or y.size < MIN_RUNS:
        return estimate, float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    ix = rng.integers(0, x.size, size=(resamples, x.size))
    iy = rng.integers(0, y.size, size=(resamples, y.size))
    values = _improvement(x[ix], y[iy])  # [resamples, n] against [resamples, m]
    return (estimate, *_interval(values, confidence))


def rank_test(x: Sequence[float], y: Sequence[float]) -> float:
    """Two-sided p-value of the exact permutation test of P(X > Y) = 1/2 (the Mann-Whitney
    test, ties counted half): the share of the C(n + m, n) splits of the pooled runs whose
    probability of improvement lies at least as far from 1/2 as the observed one.

    The bootstrap interval of a probability of improvement shrinks to a point when the runs do
    not overlap, however few they are; this test says how likely that is under no effect
    (3 runs against 3 with no overlap: p = 2 / 20).

    >>> round(rank_test([1, 2, 3], [4, 5, 6]), 4)
    0.1
    >>> round(rank_test(range(5), range(10, 15)), 4)
    0.0079
    """
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if x.size == 0 or y.size == 0:
        return float("nan")

    def statistic(a: np.ndarray, b: np.ndarray, axis: int) -> np.ndarray:
        return _improvement(np.moveaxis(a, axis, -1), np.moveaxis(b, axis, -1)) - 0.5

    result = sps.permutation_test(
        (x, y), statistic, permutation_type="independent", vectorized=True, n_resamples=np.inf
    )
    return float(result.pvalue)


def _resample(rng: np.random.Generator, x: np.ndarray, resamples: int) -> np.ndarray:
    """``[resamples, len(x)]``: the runs of one task drawn with replacement, row by row."""
    return x[rng.integers(0, x.size, size=(resamples, x.size))]


def aggregate_ci(
    tasks: Sequence[Sequence[float]],
    statistic: Callable[..., np.ndarray] = iqm,
    *,
    confidence: float = 0.95,
    resamples: int = 5000,
    seed: int = 0,
) -> tuple[float, float, float]:
    """``statistic`` of the (normalised) scores of all runs on all tasks, with rliable's
    stratified bootstrap: each resample draws every task's runs from that task alone.
    Returns (estimate, low, high); no interval when a task has fewer than MIN_RUNS runs."""
    tasks = [np.asarray(t, dtype=float) for t in tasks]
    estimate = float(statistic(np.concatenate(tasks))) if tasks else float("nan")
    if not tasks or min(t.size for t in tasks) < MIN_RUNS:
        return estimate, float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    values = statistic(np.hstack([_resample(rng, t, resamples) for t in tasks]), axis=1)
    return (estimate, *_interval(values, confidence))


def performance_profile(
    tasks: Sequence[Sequence[float]],
    thresholds: Sequence[float],
    *,
    confidence: float = 0.95,
    resamples: int = 2000,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The fraction of runs whose score exceeds each threshold (rliable's run-score
    distribution: the per-task fractions averaged over tasks, so every task weighs the same),
    with a stratified-bootstrap band. Returns (fraction, low, high), one value per threshold."""
    tasks = [np.asarray(t, dtype=float) for t in tasks]
    tau = np.asarray(thresholds, dtype=float)

    def profile(scores: list[np.ndarray]) -> np.ndarray:  # each [..., n_task] -> [..., len(tau)]
        return np.mean([(s[..., None] > tau).mean(axis=-2) for s in scores], axis=0)

    fraction = profile(tasks)
    if min(t.size for t in tasks) < MIN_RUNS:
        return fraction, fraction.copy(), fraction.copy()
    rng = np.random.default_rng(seed)
    boot = profile([_resample(rng, t, resamples) for t in tasks])  # [resamples, len(tau)]
    alpha = (1 - confidence) / 2
    return fraction, np.quantile(boot, alpha, axis=0), np.quantile(boot, 1 - alpha, axis=0)


def average_probability_of_improvement_ci(
    xs: Sequence[Sequence[float]],
    ys: Sequence[Sequence[float]],
    *,
    confidence: float = 0.95,
    resamples: int = 5000,
    seed: int = 0,
) -> tuple[float, float, float]:
    """rliable's average probability of improvement: the mean over tasks of P(X_m > Y_m),
    task by task, with a stratified bootstrap (each task's X and Y runs resampled on their own).
    ``xs[m]`` and ``ys[m]`` are the scores of the two algorithms on task m."""
    xs = [np.asarray(x, dtype=float) for x in xs]
    ys = [np.asarray(y, dtype=float) for y in ys]
    estimate = float(np.mean([probability_of_improvement(x, y) for x, y in zip(xs, ys)]))
    if min(a.size for a in xs + ys) < MIN_RUNS:
        return estimate, float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    per_task = []
    for x, y in zip(xs, ys):
        per_task.append(_improvement(_resample(rng, x, resamples), _resample(rng, y, resamples)))
    return (estimate, *_interval(np.mean(per_task, axis=0), confidence))


def stratified_rank_test(
    xs: Sequence[Sequence[float]],
    ys: Sequence[Sequence[float]],
    *,
    resamples: int = SPLITS,
    seed: int = 0,
) -> float:
    """Two-sided p-value of the stratified permutation test of average P(improvement) = 1/2:
    the test ``rank_test`` makes per task, for the mean over tasks of P(X_m > Y_m).

    Under no effect the runs of each task are exchangeable between the two algorithms, so each
    resample splits every task's pooled runs at random into ``len(xs[m])`` and ``len(ys[m])``,
    task by task (runs never move between tasks). The product of the tasks' C(n + m, n) splits
    is too large to list, so ``resamples`` random ones are drawn; the p-value counts the
    observed split among them, (1 + hits) / (1 + resamples), and so is never 0 and never
    below the test's size.

    >>> round(stratified_rank_test([[1, 2, 3]], [[4, 5, 6]], resamples=4000), 1)
    0.1
    >>> round(stratified_rank_test([range(5)] * 4, [range(10, 15)] * 4, resamples=1999), 6)
    0.0005
    """
    xs = [np.asarray(x, dtype=float) for x in xs]
    ys = [np.asarray(y, dtype=float) for y in ys]
    if not xs or len(xs) != len(ys) or min(a.size for a in xs + ys) == 0:
        return float("nan")
    observed = abs(np.mean([probability_of_improvement(x, y) for x, y in zip(xs, ys)]) - 0.5)
    rng = np.random.default_rng(seed)
    per_task = []
    for x, y in zip(xs, ys):
        pooled = rng.permuted(np.tile(np.concatenate([x, y]), (resamples, 1)), axis=1)
        per_task.append(_improvement(pooled[:, : x.size], pooled[:, x.size :]))
    null = np.abs(np.mean(per_task, axis=0) - 0.5)  # [resamples]
    hits = int(np.sum(null >= observed - 1e-12))  # ties with the observed value count
    return (1 + hits) / (1 + resamples)


def verdict_improvement(low: float, high: float, p: float | None = None) -> str:
    """From the interval of a probability of improvement: helps when it lies above 1/2,
    hurts when below, otherwise undecided. Given the rank test's ``p`` (``rank_test``, or
    ``stratified_rank_test`` over tasks), a verdict also needs p < 0.05."""
    if np.isnan(low):
        return "undecided (too few runs)"
    if p is not None and p >= 0.05 and (low > 0.5 or high < 0.5):
        return f"undecided at 95 % (rank test p = {p:.2f})"
    if low > 0.5:
        return "helps"
    if high < 0.5:
        return "hurts"
    return "undecided at 95 %"


def mean_band(
    curves: np.ndarray, *, confidence: float = 0.95, resamples: int = 2000, seed: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean over runs (rows) at each point (column) with a bootstrap band over runs."""
    curves = np.asarray(curves, dtype=float)
    mean = np.nanmean(curves, axis=0)
    if curves.shape[0] < MIN_RUNS:
        return mean, mean.copy(), mean.copy()
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, curves.shape[0], size=(resamples, curves.shape[0]))
    boot = np.nanmean(curves[idx], axis=1)  # [resamples, points]
    alpha = (1 - confidence) / 2
    return mean, np.nanquantile(boot, alpha, axis=0), np.nanquantile(boot, 1 - alpha, axis=0)


def verdict_at_least(low: float, high: float) -> str:
    """For a claim A >= B from the interval of A - B."""
    if np.isnan(low):
        return "undecided (too few runs)"
    if low > 0:
        return "holds"
    if high < 0:
        return "does not hold"
    return "undecided at 95 %"


def verdict_about_equal(low: float, high: float, margin: float) -> str:
    """For a claim A ≈ B: holds if the interval of A - B lies within ±margin."""
    if np.isnan(low):
        return "undecided (too few runs)"
    if -margin <= low and high <= margin:
        return "holds"
    if low > margin or high < -margin:
        return "does not hold"
    return "undecided at 95 %"
