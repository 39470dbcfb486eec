"""Curation scores: out-of-fold, calibrated false-success probabilities for every episode; what a cut buys.

Eval's test-split predictions score 150 of 500 episodes; a curator filtering a training set needs a
score for every episode, each from a detector that never saw it. :func:`cross_fit` gives that by
K-fold cross-fitting over the whole dataset (default 5 folds, stratified, fixed by the seed): each
fold is scored by detectors fit on the other folds only.

The paper's detectors are class-balanced boosted trees, whose scores rank well but are not
probabilities (balancing moves them toward 0.5 on the minority class, and boosting pushes them to the
ends). So each score is calibrated, and the calibration, too, is fit inside the training folds only:
the training folds are split again, 3:1 and stratified (``inner_folds=4``, one of the four parts
held out); the detector is fit on the larger part and Platt-scaled (a logistic map of the score's
logit, with Platt's smoothed targets) on the smaller, and that calibrated detector scores the held-out
fold. Platt rather than isotonic: the calibration part holds 100 episodes here, too few for isotonic
regression's steps. One calibrated detector per fold rather than an ensemble over every inner split
(scikit-learn's ``CalibratedClassifierCV(ensemble=True)``): on the seed-42 insertion dataset the
ensemble of two halves cost 8.6 s of CPU for the five detectors against 5.0 s, with out-of-fold
AUROC, ECE and Brier score no better (fused: 0.955 / 0.046 / 0.073 against 0.961 / 0.041 / 0.066).

:func:`reliability` measures how well the scores are calibrated (expected calibration error over
equal-width bins, Brier score), and :func:`operating_points` what a cut at a drop fraction or a
threshold does to the training pool, with bootstrap intervals over episodes.
"""

from __future__ import annotations

import math

import numpy as np

from .metrics import CONFIDENCE, N_RESAMPLES, THRESHOLD, decide, percentile_interval

DEFAULT_FOLDS = 5
DEFAULT_INNER_FOLDS = 4
# Inner splits that each fit and calibrate a detector for a fold (their mean is the fold's score).
DEFAULT_CALIBRATORS = 1
# Drop fractions of the curation table, and the default operating point: drop an episode when its
# calibrated probability of being a false success exceeds one half (the decision rule's threshold),
# i.e. when it is more likely a false success than a true one.
DROP_FRACTIONS = (0.1, 0.2, 0.3, 0.4)
DEFAULT_THRESHOLD = THRESHOLD
RELIABILITY_BINS = 10
# Scores are clipped this far from 0 and 1 before their logit is taken (trees can output exact 0/1).
_EPS = 1e-6


def fold_assignment(y: np.ndarray, n_folds: int, seed: int) -> np.ndarray:
    """The fold of each episode: stratified by label, shuffled by ``seed``.

    Args:
        y: (n,) labels, 1 for a false success.
        n_folds: Folds wanted; fewer are used when a class has fewer episodes (at least 2, or plain
            K-fold when a class has fewer than 2).
        seed: Seed of the shuffle.

    Returns:
        (n,) int fold of each episode, in ``0 .. n_folds' - 1``.

    Raises:
        ValueError: With fewer than 2 episodes.
    """
    from sklearn.model_selection import KFold, StratifiedKFold

    y = np.asarray(y).astype(int)
    if y.size < 2:
        raise ValueError(f"cross-fitting needs at least 2 episodes, got {y.size}")
    smallest = int(np.bincount(y, minlength=2).min())
    k = min(n_folds, smallest) if smallest >= 2 else min(n_folds, y.size)
    splitter = (
        StratifiedKFold(k, shuffle=True, random_state=seed)
        if smallest >= 2
        else KFold(k, shuffle=True, random_state=seed)
    )
    fold = np.empty(y.size, dtype=np.int64)
    for i, (_, held_out) in enumerate(splitter.split(np.zeros(y.size), y)):
        fold[held_out] = i
    return fold


def _logit(score: np.ndarray) -> np.ndarray:
    p = np.clip(np.asarray(score, dtype=float), _EPS, 1 - _EPS)
    return np.log(p) - np.log1p(-p)


def platt(score: np.ndarray, y: np.ndarray):
    """Fit Platt scaling: ``p = sigmoid(a * logit(score) + b)``, with Platt's smoothed targets.

    The two parameters minimize the cross-entropy to the targets ``(N+ + 1) / (N+ + 2)`` for a false
    success and ``1 / (N- + 2)`` for a true one (Platt 1999), not 1 and 0, so that a separable
    calibration set does not drive the map to a step (L-BFGS on the two parameters).

    Args:
        score: (n,) raw scores in [0, 1].
        y: (n,) labels, 1 for a false success.

    Returns:
        A function from (m,) raw scores to (m,) calibrated probabilities. With a single class in
        ``y`` it returns that class's smoothed rate ``(n_pos + 1) / (n + 2)`` everywhere.
    """
    y = np.asarray(y).astype(int)
    n_pos, n_neg = int(y.sum()), int(y.size - y.sum())
    if n_pos == 0 or n_neg == 0:
        rate = (n_pos + 1) / (y.size + 2)
        return lambda s: np.full(np.shape(s), rate)
    from scipy.optimize import minimize
    from scipy.special import expit, log_expit

    target = np.where(y == 1, (n_pos + 1) / (n_pos + 2), 1 / (n_neg + 2))
    x = _logit(score)

    def loss(theta):
        z = theta[0] * x + theta[1]
        value = -(target * log_expit(z) + (1 - target) * log_expit(-z)).sum()
        residual = expit(z) - target
        return value, np.array([residual @ x, residual.sum()])

    a, b = minimize(loss, np.array([1.0, 0.0]), jac=True, method="L-BFGS-B").x
    return lambda s: expit(a * _logit(s) + b)


def cross_fit(
    make_detector,
    inputs,
    y: np.ndarray,
    fold: np.ndarray,
    inner_folds: int,
    seed: int,
    score_fn,
    pool=None,
    n_calibrators: int | None = DEFAULT_CALIBRATORS,
):
    """Out-of-fold calibrated scores for every episode.

    Args:
        make_detector: ``() -> unfitted detector`` (a fresh one per fit, same seed).
        inputs: All episodes, or their (n, n_features) feature matrix.
        y: (n,) labels, 1 for a false success.
        fold: (n,) fold of each episode (:func:`fold_assignment`).
        inner_folds: Splits of each training set for the calibration (each split fits one detector on
            the rest of the training set and calibrates it on the split).
        seed: Seed of the inner splits.
        score_fn: ``(fitted detector, inputs) -> (m,) false-success scores``.
        pool: Where the independent fits run (:class:`eval.fitting.FitPool`); None runs them here,
            one after the other. The result does not depend on it.
        n_calibrators: How many of the ``inner_folds`` splits each fit and calibrate a detector (the
            fold's score is their mean); None for all of them.

    Returns:
        ``(calibrated, raw)``: (n,) calibrated out-of-fold probabilities, and (n,) the uncalibrated
        out-of-fold scores (mean of the same inner detectors' raw scores), for comparison.
    """
    return _collect(
        *_submit(make_detector, inputs, y, fold, inner_folds, seed, score_fn, pool, n_calibrators)
    )


def _submit(make_detector, inputs, y, fold, inner_folds, seed, score_fn, pool, n_calibrators):
    """Schedule :func:`cross_fit`'s fits; returns what :func:`_collect` needs."""
    from .fitting import Inline, take

    y = np.asarray(y).astype(int)
    tasks = []  # (held-out fold, fit positions, calibration positions, share of the fold's score)
    for k in np.unique(fold):
        held_out, train = np.flatnonzero(fold == k), np.flatnonzero(fold != k)
        if train.size < 2:  # too few training episodes to split: fit and calibrate on them all
            tasks.append((held_out, train, train, 1.0))
            continue
        inner = fold_assignment(y[train], inner_folds, seed + 1 + int(k))
        parts = np.unique(inner)
        parts = parts[: n_calibrators or parts.size]
        tasks += [(held_out, train[inner != j], train[inner == j], 1 / parts.size) for j in parts]

    pool = pool or Inline()
    jobs = [
        pool.submit(make_detector, take(inputs, fit), y[fit], take(inputs, np.r_[cal, held_out]), score_fn)
        for held_out, fit, cal, _ in tasks
    ]
    return y, tasks, jobs


def _collect(y: np.ndarray, tasks: list, jobs: list):
    """Platt-calibrate each fit's held-out scores on its calibration split and average them per fold."""
    calibrated, raw = np.zeros(y.size), np.zeros(y.size)
    for (held_out, _, cal_idx, share), job in zip(tasks, jobs, strict=True):
        scores = job.result()[0]
        cal_raw, out_raw = scores[: cal_idx.size], scores[cal_idx.size :]
        calibrated[held_out] += platt(cal_raw, y[cal_idx])(out_raw) * share
        raw[held_out] += out_raw * share
    return calibrated, raw


def reliability(y: np.ndarray, score: np.ndarray, n_bins: int = RELIABILITY_BINS) -> dict:
    """How well scores are calibrated.

    Args:
        y: (n,) labels, 1 for a false success.
        score: (n,) probabilities of a false success.
        n_bins: Equal-width bins over [0, 1].

    Returns:
        ``{"ece", "brier", "bins"}``: the expected calibration error (bin-size-weighted mean of
        ``|mean score - false-success rate|``), the Brier score (mean squared error of the probability),
        and per non-empty bin its bounds, ``n``, ``mean_score`` and ``fs_rate``.
    """
    y, score = np.asarray(y, float), np.asarray(score, float)
    which = np.minimum((score * n_bins).astype(int), n_bins - 1)
    bins, ece = [], 0.0
    for b in range(n_bins):
        inside = which == b
        if not inside.any():
            continue
        mean_score, rate = float(score[inside].mean()), float(y[inside].mean())
        ece += inside.sum() / y.size * abs(mean_score - rate)
        bins.append(
            {
                "lo": b / n_bins,
                "hi": (b + 1) / n_bins,
                "n": int(inside.sum()),
                "mean_score": mean_score,
                "fs_rate": rate,
            }
        )
    return {"ece": float(ece), "brier": float(np.mean((score - y) ** 2)), "bins": bins}


def _effect(y: np.ndarray, removed: np.ndarray) -> dict:
    """(..., n) labels and removed mask -> the cut's effect per row, as arrays."""
    y, removed = y.astype(bool), removed.astype(bool)
    n = y.shape[-1]
    n_false, n_true = y.sum(-1), (~y).sum(-1)
    false_removed, true_lost = (y & removed).sum(-1), (~y & removed).sum(-1)
    kept = n - removed.sum(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return {
            "dropped_share": removed.sum(-1) / n,
            "fs_rate_before": n_false / n,
            "fs_rate_after": np.where(kept > 0, (n_false - false_removed) / np.maximum(kept, 1), np.nan),
            "false_removed_share": np.where(n_false > 0, false_removed / np.maximum(n_false, 1), np.nan),
            "true_lost_share": np.where(n_true > 0, true_lost / np.maximum(n_true, 1), np.nan),
            "n_dropped": removed.sum(-1),
            "false_removed": false_removed,
            "true_lost": true_lost,
        }


# Rates of an operating point that get a bootstrap interval.
INTERVAL_KEYS = ("fs_rate_before", "fs_rate_after", "false_removed_share", "true_lost_share")


def operating_points(
    y: np.ndarray,
    score: np.ndarray,
    episode_index: np.ndarray,
    drop_fractions=DROP_FRACTIONS,
    threshold: float = DEFAULT_THRESHOLD,
    n_resamples: int = N_RESAMPLES,
    confidence: float = CONFIDENCE,
    random_state: int = 42,
) -> list[dict]:
    """What each cut does to the training pool (every scored episode), with bootstrap intervals.

    Each cut is re-applied on every bootstrap resample of the episodes (a drop fraction drops that
    share of the resample; the threshold cuts the same way), so the intervals cover the pool's
    sampling variation as a curator applying the same rule to another draw of the data would see it.

    Args:
        y: (n,) labels, 1 for a false success.
        score: (n,) curation scores.
        episode_index: (n,) episode indices (break ties of a drop fraction, lower first).
        drop_fractions: Shares of the pool to drop, highest scores first.
        threshold: The default operating point, drop where :func:`eval.metrics.decide` at it says so.
        n_resamples: Bootstrap resamples.
        confidence: Interval confidence level.
        random_state: Seed of the resampling.

    Returns:
        One dict per cut (the drop fractions, then the threshold): ``drop_fraction`` or ``threshold``,
        the counts ``n_dropped``, ``false_removed``, ``true_lost``, and for each of
        :data:`INTERVAL_KEYS` ``{"point", "ci_low", "ci_high"}``.
    """
    y, score, index = np.asarray(y).astype(int), np.asarray(score, float), np.asarray(episode_index)
    n = y.size
    # Each episode's rank by descending score (ties: lower episode index first); a drop fraction
    # removes the lowest ranks. On a resample, which may hold an episode several times, every copy of
    # an episode goes or stays together.
    rank = np.empty(n, dtype=np.int64)
    rank[np.lexsort((index, -score))] = np.arange(n)
    idx = np.random.default_rng(random_state).integers(0, n, size=(n_resamples, n))
    boot_rank, boot_y = rank[idx], y[idx]
    boot_sorted = np.sort(boot_rank, axis=1)
    cuts = [{"drop_fraction": f} for f in drop_fractions] + [{"threshold": threshold}]
    rows = []
    for cut in cuts:
        if "threshold" in cut:
            removed, boot_removed = decide(score, threshold), decide(score, threshold)[idx]
        else:
            k = int(round(cut["drop_fraction"] * n))
            removed = rank < k
            boot_removed = boot_rank <= boot_sorted[:, max(k - 1, 0), None] if k else np.zeros_like(idx, bool)
        point, boot = _effect(y[None], removed[None]), _effect(boot_y, boot_removed)
        row = {**cut, **{k: int(point[k][0]) for k in ("n_dropped", "false_removed", "true_lost")}}
        for key in INTERVAL_KEYS:
            p = float(point[key][0])
            low, high = percentile_interval(boot[key], p, confidence)
            row[key] = {"point": p, "ci_low": low, "ci_high": high}
        rows.append(row)
    return rows


def curate_dataset(
    y: np.ndarray,
    episode_index: np.ndarray,
    detectors: list[tuple],
    n_folds: int = DEFAULT_FOLDS,
    inner_folds: int = DEFAULT_INNER_FOLDS,
    n_calibrators: int | None = DEFAULT_CALIBRATORS,
    seed: int = 42,
    n_resamples: int = N_RESAMPLES,
    confidence: float = CONFIDENCE,
    pool=None,
) -> dict:
    """Curation scores and their evaluation for one dataset and every detector.

    Args:
        y: (n,) labels of every episode, 1 for a false success.
        episode_index: (n,) their episode indices.
        detectors: ``(name, make_detector, inputs, score_fn)`` per detector: its report name, a
            factory of unfitted detectors, its inputs for all ``n`` episodes, and
            ``(fitted, inputs) -> scores``.
        n_folds: Cross-fitting folds.
        inner_folds: Calibration splits within each training set.
        n_calibrators: How many of them each fit and calibrate a detector (None: all).
        seed: Seed of the folds (the detectors carry their own).
        n_resamples: Bootstrap resamples of the operating points.
        confidence: Their interval confidence level.
        pool: Where the fits run (:class:`eval.fitting.FitPool`); None runs them here, one after the
            other. The scores do not depend on it.

    Returns:
        ``{"n_folds", "inner_folds", "calibration", "default_threshold", "drop_fractions",
        "detectors": [...]}``; each detector's entry holds ``detector``, ``auroc`` (of the
        out-of-fold scores), ``reliability`` and ``reliability_raw`` (:func:`reliability` of the
        calibrated and the uncalibrated scores), ``operating_points`` and ``per_episode``
        (``{"episode_index", "score", "fold"}`` column lists).
    """
    from .metrics import auroc

    y, episode_index = np.asarray(y).astype(int), np.asarray(episode_index).astype(int)
    fold = fold_assignment(y, n_folds, seed)
    entries = []
    # Every detector's fits are scheduled before any is waited for, so the pool never runs dry.
    submitted = [
        _submit(make, inputs, y, fold, inner_folds, seed, score_fn, pool, n_calibrators)
        for _, make, inputs, score_fn in detectors
    ]
    fitted = [_collect(*jobs) for jobs in submitted]
    for (name, *_), (calibrated, raw) in zip(detectors, fitted, strict=True):
        entries.append(
            {
                "detector": name,
                "auroc": auroc(y, calibrated) if 0 < y.sum() < y.size else math.nan,
                "reliability": reliability(y, calibrated),
                "reliability_raw": reliability(y, raw),
                "operating_points": operating_points(
                    y,
                    calibrated,
                    episode_index,
                    n_resamples=n_resamples,
                    confidence=confidence,
                    random_state=seed,
                ),
                "per_episode": {
                    "episode_index": episode_index.tolist(),
                    "score": calibrated.tolist(),
                    "fold": fold.tolist(),
                },
            }
        )
    return {
        "n_folds": int(fold.max()) + 1,
        "inner_folds": inner_folds,
        "n_calibrators": n_calibrators or inner_folds,
        "calibration": "sigmoid (Platt), fit inside the training folds",
        "default_threshold": DEFAULT_THRESHOLD,
        "drop_fractions": list(DROP_FRACTIONS),
        "n_episodes": int(y.size),
        "n_false_success": int(y.sum()),
        "detectors": entries,
    }
