"""The paper's evaluation metrics from final errors and success flags (pure numpy).

An episode runs up to ``T`` control steps and stops at the first step after which it succeeded ("break on
done"): its *final error* is the error at that step, or at step ``T``. Over a test set of episodes:

- ``SR`` (:func:`sr`): successes / episodes, a fraction in [0, 1];
- ``AE`` (:func:`ae`): mean final error, and ``sigma`` (:func:`sigma`) its standard deviation (population,
  ``ddof=0``, as ``numpy.std``);
- ``ME`` (:func:`me`): the smallest final error (the best episode).

Errors are in whatever unit they come in (the environments give metres and radians); :func:`summarize`
scales them for the tables (x100: centimetres, or radians x 100 as the authors' Agent_o table).

Because a deterministic episode does not depend on whether it is stopped later, one rollout of ``T`` steps
gives the final errors for every threshold: :func:`stop_index` finds the first step whose error is below
``delta`` in a recorded error trajectory.
"""

from __future__ import annotations

import numpy as np

#: Metres (or radians) to the tables' centimetres (or radians x 100).
TO_CM = 100.0


def sr(success) -> float:
    """Success rate: the fraction of episodes (N,) that succeeded."""
    s = np.asarray(success, bool)
    return float(np.mean(s)) if s.size else float("nan")


def ae(final_error) -> float:
    """Average final error over the episodes (N,), in their unit."""
    e = np.asarray(final_error, np.float64)
    return float(np.mean(e)) if e.size else float("nan")


def sigma(final_error) -> float:
    """Standard deviation (ddof 0) of the final errors (N,), in their unit."""
    e = np.asarray(final_error, np.float64)
    return float(np.std(e)) if e.size else float("nan")


def me(final_error) -> float:
    """Minimum final error (the best episode) of (N,), in their unit."""
    e = np.asarray(final_error, np.float64)
    return float(np.min(e)) if e.size else float("nan")


def stop_index(criterion, delta: float) -> np.ndarray:
    """(N,) int: the step at which each episode stops, from its criterion trajectory (N, T+1).

    ``criterion[:, t]`` is the success metric after step ``t`` (``t = 0``: at reset, never checked, as the
    paper's loop checks ``done`` only after a step; NaN: not recorded, the episode had stopped). The stop is the
    first ``t >= 1`` with ``criterion[:, t] < delta``, else the last recorded step.
    """
    c = np.asarray(criterion, np.float64)
    if c.ndim != 2 or c.shape[1] < 2:
        raise ValueError(f"criterion must have shape (N, T+1) with T >= 1, got {c.shape}")
    below = np.nan_to_num(c[:, 1:], nan=np.inf) < delta
    recorded = np.isfinite(c)
    last = c.shape[1] - 1 - np.argmax(recorded[:, ::-1], axis=1)
    first = 1 + np.argmax(below, axis=1)
    return np.where(below.any(axis=1), first, last).astype(np.int64)


def final_errors(criterion, error, delta: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Break-on-done outcome at threshold ``delta``: (final error (N,), success (N,) bool, steps (N,) int).

    ``criterion`` (N, T+1): the success metric after each step (see :func:`stop_index`); ``error`` (N, T+1):
    the reported error after each step (the same array when the success metric is the reported error).
    """
    k = stop_index(criterion, delta)
    rows = np.arange(len(k))
    c = np.asarray(criterion, np.float64)[rows, k]
    return np.asarray(error, np.float64)[rows, k], c < delta, k


def summarize(final_error, success, scale: float = TO_CM) -> dict:
    """SR, AE, sigma, ME (errors times ``scale``: metres to cm by default) and n of a set of episodes."""
    e = np.asarray(final_error, np.float64) * scale
    return {"sr": sr(success), "ae": ae(e), "sigma": sigma(e), "me": me(e), "n": int(np.size(e))}
