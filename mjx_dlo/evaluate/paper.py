"""The published numbers this evaluation is compared with (centimetres; Agent_o in radians x 100).

Sources: ``paper/multiac6.tex`` (Table ``reward_comparison``: "Table I", Table ``agents_comparison_simulation``:
"Table II", Table ``DLO_comparison``: the robustness table) and, for Agent_o alone, the authors' additional
results quoted in ``REFERENCE.md`` ("Table III"). Each entry is (SR, AE, sigma, ME); sets ``seen``, ``unseen``
and ``large`` are the paper's "test seen", "test unseen" and "test large unseen"; thresholds delta_p in cm.
"""

from __future__ import annotations

SETS = ("seen", "unseen", "large")
DELTAS_CM = (5.0, 3.0)


def _by_set(seen, unseen, large) -> dict:
    return {"seen": seen, "unseen": unseen, "large": large}


#: Table II (agents_comparison_simulation): AC3, AC6 and MultiAC6, 1000 test goals per set.
TABLE_II = {
    "ac3": {
        5.0: _by_set((0.64, 4.83, 1.22, 1.78), (0.59, 9.04, 8.60, 1.34), (0.49, 12.17, 11.37, 1.66)),
        3.0: _by_set((0.26, 4.45, 1.57, 1.55), (0.33, 8.56, 8.90, 1.08), (0.30, 11.75, 11.68, 1.12)),
    },
    "ac6": {
        5.0: _by_set((1.0, 4.40, 0.44, 2.08), (0.60, 9.50, 7.76, 2.04), (0.47, 12.39, 10.12, 1.48)),
        3.0: _by_set((1.0, 2.61, 0.36, 1.26), (0.54, 8.55, 8.40, 1.47), (0.39, 11.76, 10.63, 1.20)),
    },
    "multiac6": {
        5.0: _by_set((1.0, 3.02, 1.07, 0.98), (1.0, 3.23, 1.02, 1.34), (0.96, 3.99, 3.86, 0.99)),
        3.0: _by_set((0.99, 2.01, 0.62, 0.62), (0.97, 2.09, 0.71, 0.52), (0.89, 2.95, 3.98, 0.47)),
    },
}

#: Table I (reward_comparison): MultiAC6* (Agent_p alone, gripper at the goal's zeta) per reward and training
#: episodes. The paper's "DTW" reward r3 is the plain sum of the 4 distances (its equation and the authors'
#: code): our ``sum``; our ``dtw`` (a real dynamic time warping) is compared with the same numbers.
TABLE_I = {
    "max": {
        80: {
            5.0: _by_set((1.0, 3.38, 0.96, 1.09), (0.99, 3.61, 0.90, 0.78), (0.88, 4.62, 3.79, 0.79)),
            3.0: _by_set((0.98, 2.34, 0.57, 0.40), (0.89, 2.55, 0.78, 0.23), (0.59, 3.91, 3.98, 0.79))},
        100: {
            5.0: _by_set((1.0, 3.04, 1.09, 1.01), (1.0, 3.23, 1.03, 0.47), (0.96, 3.99, 3.87, 0.97)),
            3.0: _by_set((0.99, 2.01, 0.64, 0.67), (0.97, 2.10, 0.73, 0.49), (0.89, 2.96, 3.98, 0.44))},
    },
    "mean": {
        80: {
            5.0: _by_set((0.93, 4.11, 1.32, 0.94), (0.89, 4.32, 1.31, 1.51), (0.70, 5.36, 2.42, 1.36)),
            3.0: _by_set((0.52, 3.54, 1.63, 0.66), (0.47, 3.83, 1.68, 0.69), (0.31, 5.05, 2.71, 0.34))},
        100: {
            5.0: _by_set((1.0, 3.40, 0.99, 0.66), (1.0, 3.54, 0.95, 1.14), (0.94, 4.03, 0.22, 0.54)),
            3.0: _by_set((1.0, 2.04, 0.61, 0.20), (0.97, 2.21, 0.67, 0.34), (0.79, 3.08, 2.43, 0.54))},
    },
    "sum": {
        80: {
            5.0: _by_set((0.86, 4.44, 1.49, 1.04), (0.85, 4.51, 1.68, 1.11), (0.62, 7.11, 9.59, 1.25)),
            3.0: _by_set((0.52, 3.91, 1.77, 1.02), (0.44, 4.22, 1.97, 1.16), (0.25, 7.00, 9.66, 1.13))},
        100: {
            5.0: _by_set((0.94, 3.86, 1.20, 1.22), (0.92, 4.13, 1.60, 0.93), (0.73, 6.63, 9.18, 1.13)),
            3.0: _by_set((0.76, 3.10, 1.32, 0.99), (0.65, 3.52, 1.85, 0.97), (0.33, 6.41, 9.31, 1.05))},
    },
}
TABLE_I["dtw"] = TABLE_I["sum"]
#: MultiAC6* in the comparison table: Table I, maximum-error reward, 100 training episodes.
TABLE_II["multiac6*"] = TABLE_I["max"][100]

#: "Table III" (REFERENCE.md, the authors' additional results): Agent_o alone, radians x 100. Success rates at
#: 1, 2, 3 degrees after 1 and after 3 steps; AE (sigma) after 1 step; ME.
TABLE_III = {
    "seen": {"sr1": (0.57, 0.90, 0.99), "sr3": (0.66, 0.90, 0.93), "ae": (1.88, 1.04), "me": 0.13},
    "unseen": {"sr1": (0.51, 0.92, 0.98), "sr3": (0.63, 0.93, 0.98), "ae": (1.92, 1.04), "me": 0.19},
    "large": {"sr1": (0.40, 0.88, 0.97), "sr3": (0.48, 0.89, 0.97), "ae": (2.26, 1.24), "me": 0.33},
}
ORIENTATION_DEGREES = (1.0, 2.0, 3.0)
ORIENTATION_STEPS = (1, 3)

#: Robustness (DLO_comparison): real foam bars, the same MultiAC6 model without retraining, 17 reachable goals
#: each. (name, Young's modulus MPa, stiffness N/mm, length m, section, successes, goals). M1-M4: square 5 x 5 cm
#: sections; M5: a cylinder of 6.5 cm diameter.
ROBUSTNESS = (
    ("M1", 0.10, 4.8, 0.8, "square 5 cm", 15, 17),
    ("M1", 0.10, 4.8, 1.0, "square 5 cm", 17, 17),
    ("M1", 0.10, 4.8, 1.2, "square 5 cm", 17, 17),
    ("M2", 0.07, 3.6, 0.8, "square 5 cm", 17, 17),
    ("M3", 0.16, 7.5, 1.0, "square 5 cm", 14, 17),
    ("M4", 0.05, 2.8, 1.0, "square 5 cm", 17, 17),
    ("M5", 0.59, 38.6, 1.2, "cylinder 6.5 cm", 16, 17),
)
#: Real-world success over all seven bars.
ROBUSTNESS_OVERALL = 0.95


def table_ii(agent: str, delta_cm: float, set_name: str) -> tuple[float, float, float, float] | None:
    """(SR, AE, sigma, ME) of Table II (MultiAC6* from Table I) or None if the paper has no such entry."""
    return TABLE_II.get(agent, {}).get(float(delta_cm), {}).get(set_name)


def table_i(reward: str, delta_cm: float, set_name: str, episodes: int = 100):
    """(SR, AE, sigma, ME) of Table I for a reward after ``episodes`` (80 or 100) training episodes, or None."""
    return TABLE_I.get(reward, {}).get(episodes, {}).get(float(delta_cm), {}).get(set_name)
