"""Interval estimates over training seeds, with ``rliable`` (Agarwal et al., 2021: the field's standard for
few-seed results).

A score matrix is (seeds, tasks): one trained agent per row, and as tasks the gripper orientations of a goal
set (8 for the MultiAC6 sets, 1 for the zeta = 0 sets), each cell the success rate of that seed's episodes on
that orientation's goals. Every orientation has the same number of goals, so the mean over a row is the
seed's success rate on the whole set. Intervals are rliable's stratified bootstrap (seeds resampled within
each task) at 95 %, from a fixed seed so that a table is the same each time it is made. rliable's
``StratifiedBootstrap`` draws its resamples from NumPy's global generator (``np.random.choice``), not from the
``random_state`` it is given, so :func:`intervals` seeds that generator for each matrix and restores its state
afterwards.

A difference between two agents is a finding only when their intervals do not overlap (:func:`verdict`);
otherwise it is inconclusive at the interval's width.
"""

from __future__ import annotations

import warnings

import numpy as np

#: Bootstrap resamples and confidence of every interval.
REPS = 2000
CONFIDENCE = 0.95


def task_scores(success: np.ndarray, task: np.ndarray) -> np.ndarray:
    """(tasks,) success rate per task of one seed: ``success`` (N,) bool, ``task`` (N,) int task of each episode
    (tasks are ``0 .. task.max()``; a task without episodes is NaN)."""
    success = np.asarray(success, np.float64)
    task = np.asarray(task, np.int64)
    n = int(task.max()) + 1 if task.size else 0
    count = np.bincount(task, minlength=n)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.bincount(task, weights=success, minlength=n) / count


def mean_and_iqm(x: np.ndarray) -> np.ndarray:
    """(2,) rliable's ``aggregate_mean`` and ``aggregate_iqm`` (the 25 % trimmed mean, as ``scipy.stats.trim_mean``
    cuts it) of a (seeds, tasks) matrix, in one sort: the bootstrap calls it :data:`REPS` times an interval,
    and most of the time of rliable's pair is SciPy's argument handling."""
    x = np.asarray(x, np.float64)
    flat = np.sort(x, axis=None)
    cut = int(0.25 * flat.size)
    return np.array([np.mean(np.mean(x, axis=0)), np.mean(flat[cut:flat.size - cut])])


def intervals(scores: dict[str, np.ndarray], seed: int = 0) -> dict[str, dict[str, float]]:
    """name -> {mean, lo, hi, iqm, iqm_lo, iqm_hi, seeds}: the mean and interquartile mean over seeds x tasks
    of each (seeds, tasks) matrix in ``scores``, with 95 % stratified-bootstrap intervals. Each matrix's
    resamples come from ``seed`` alone (not from the other matrices in ``scores``), and NumPy's global
    generator is left as it was."""
    from rliable import library as rly

    clean = {k: np.asarray(v, np.float64)[:, ~np.any(np.isnan(np.asarray(v, np.float64)), axis=0)]
             for k, v in scores.items()}
    out = {}
    saved = np.random.get_state()  # noqa: NPY002  (rliable draws from the legacy global generator)
    try:
        for k, x in clean.items():
            np.random.seed(seed)  # noqa: NPY002  (the generator StratifiedBootstrap.update_indices uses)
            with warnings.catch_warnings():  # arch warns that rliable passes its generator as random_state
                warnings.simplefilter("ignore", FutureWarning)
                point, ci = rly.get_interval_estimates({k: x}, mean_and_iqm, reps=REPS,
                                                       confidence_interval_size=CONFIDENCE,
                                                       random_state=np.random.RandomState(seed))
            out[k] = {"mean": float(point[k][0]), "lo": float(ci[k][0, 0]), "hi": float(ci[k][1, 0]),
                      "iqm": float(point[k][1]), "iqm_lo": float(ci[k][0, 1]), "iqm_hi": float(ci[k][1, 1]),
                      "seeds": int(x.shape[0])}
    finally:
        np.random.set_state(saved)  # noqa: NPY002
    return out


def verdict(a: dict, b: dict) -> str:
    """Whether ``a`` (an :func:`intervals` entry) is above, below or inconclusive against ``b``: ``higher`` /
    ``lower`` only when the intervals do not overlap."""
    if a["lo"] > b["hi"]:
        return "higher"
    if a["hi"] < b["lo"]:
        return "lower"
    return "inconclusive"


def at_least(a: dict, value: float) -> str:
    """Whether ``a``'s interval lies at or above ``value`` (``yes``), below it (``no``) or straddles it."""
    if a["lo"] >= value:
        return "yes"
    if a["hi"] < value:
        return "no"
    return "inconclusive"
