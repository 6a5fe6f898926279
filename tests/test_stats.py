"""The seed intervals of every table (mjx_dlo.evaluate.stats) against rliable's metrics, the exact bootstrap
distribution of small matrices, and their definitions."""

from __future__ import annotations

import numpy as np
import pytest
from rliable import metrics as rly_metrics

from mjx_dlo.evaluate import stats


@pytest.mark.parametrize("shape", [(3, 8), (3, 1), (5, 7), (1, 4), (2, 3)])
def test_mean_and_iqm_are_rliables(shape):
    """The one-sort pair equals rliable's ``aggregate_mean`` and ``aggregate_iqm`` (SciPy's trimmed mean),
    ties and odd sizes included."""
    rng = np.random.default_rng(sum(shape))
    for x in (rng.random(shape), rng.integers(0, 3, shape) / 2.0):
        np.testing.assert_allclose(stats.mean_and_iqm(x),
                                   [rly_metrics.aggregate_mean(x), rly_metrics.aggregate_iqm(x)], rtol=1e-13)


def test_intervals_are_reproducible_and_leave_numpy_alone():
    """The same matrix gives the same interval in every call and beside any other matrix, and the caller's
    global NumPy generator draws on as if no interval had been made."""
    rng = np.random.default_rng(1)
    a, b = rng.random((3, 8)), rng.random((3, 8))
    # the legacy global generator is the one under test
    np.random.seed(7)  # noqa: NPY002
    expected = np.random.random(3)  # noqa: NPY002
    np.random.seed(7)  # noqa: NPY002
    first = stats.intervals({"a": a})["a"]
    assert np.array_equal(np.random.random(3), expected)  # noqa: NPY002
    both = stats.intervals({"b": b, "a": a})
    assert both["a"] == first and stats.intervals({"a": a}) == {"a": first}
    assert both["b"] != first
    assert stats.intervals({"a": a}, seed=1)["a"]["lo"] != first["lo"]  # the seed does pick the resamples
    assert first["lo"] < first["mean"] < first["hi"] and first["seeds"] == 3


def test_the_bootstrap_resamples_seeds_within_each_task():
    """Two seeds, two tasks, scores [[1, 0], [0, 1]]: resampling the seeds of each task independently makes the
    mean 0, 1/4, 1/2, 3/4 or 1 with probabilities 1, 4, 6, 4, 1 in 16, so the 95 % percentile interval is
    [0, 1]; resampling whole seeds (rows) would give [1/2, 1/2]. One task of scores (0, 0, 1): the mean of 3
    draws is 1 with probability 1/27 > 2.5 %, 0 with 8/27, so the interval is again [0, 1]."""
    iv = stats.intervals({"x": np.array([[1.0, 0.0], [0.0, 1.0]]), "y": np.array([[0.0], [0.0], [1.0]])})
    for k, mean in (("x", 0.5), ("y", 1 / 3)):
        assert iv[k]["mean"] == pytest.approx(mean, abs=1e-15)
        assert (iv[k]["lo"], iv[k]["hi"]) == (0.0, 1.0), iv[k]
    # a constant matrix has no spread to resample
    flat = stats.intervals({"c": np.full((3, 8), 0.75)})["c"]
    assert flat["lo"] == flat["hi"] == flat["mean"] == flat["iqm"] == 0.75


def test_tasks_without_episodes_are_dropped():
    """A NaN task (an orientation with no episodes, :func:`stats.task_scores`) is left out of every seed."""
    task = np.array([0, 0, 2, 2])
    scores = np.stack([stats.task_scores(np.array([1, 0, 1, 1], bool), task),
                       stats.task_scores(np.array([0, 0, 1, 0], bool), task)])
    np.testing.assert_array_equal(scores[:, 1], [np.nan, np.nan])
    iv = stats.intervals({"x": scores})["x"]
    assert iv["mean"] == pytest.approx(np.mean([0.5, 1.0, 0.0, 0.5]))


def test_verdicts_follow_the_intervals():
    """Higher / lower only without overlap; at_least compares the whole interval with the value."""
    a, b, c = {"lo": 0.9, "hi": 0.95}, {"lo": 0.8, "hi": 0.89}, {"lo": 0.85, "hi": 0.92}
    assert (stats.verdict(a, b), stats.verdict(b, a), stats.verdict(a, c)) == ("higher", "lower", "inconclusive")
    assert [stats.at_least(a, v) for v in (0.9, 0.96, 0.93)] == ["yes", "no", "inconclusive"]
