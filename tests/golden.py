"""The simulator's golden regression: fixed TCP paths and the settled feature points they reach.

``tests/data/golden.npz`` holds, for a few gripper orientations, a path of control steps from an episode's
start (:func:`mjx_dlo.envs.goals.start_states`) and the 4 feature points after each step, with the
:data:`mjx_dlo.version.SIM_VERSION` that made them. ``tests/test_golden.py`` reruns the paths: a change that
moves a settled point by more than :data:`TOL` must bump ``SIM_VERSION`` and rewrite the file with
``python -m tests.golden``. The paths bend the bar sideways and shorten it by at most 2 cm, well before it
buckles (about 3.3 cm for the default mesh), so that the equilibrium reached is unique and round-off cannot
put the bar on another branch.
"""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mjx_dlo import sim
from mjx_dlo.envs import goals, workspace
from mjx_dlo.sim.scene import SceneModel
from mjx_dlo.version import SIM_VERSION

GOLDEN = Path(__file__).parent / "data" / "golden.npz"
#: Largest allowed move of a settled feature point, m, before SIM_VERSION must change.
TOL = 1e-9
#: Gripper orientations (rad) of the paths.
ZETAS = np.array([[0.0, 0.0], [0.5, 0.0], [0.0, -0.5], [-0.5, 0.5]])
#: TCP offsets (m) from each start's TCP position, one row per control step (each at most 4.5 cm per axis).
OFFSETS = np.array([
    [[0.00, 0.04, -0.01], [0.00, 0.08, -0.02], [-0.03, 0.10, -0.02], [-0.05, 0.06, -0.01]],
    [[0.02, -0.04, 0.00], [0.03, -0.08, -0.01], [0.00, -0.10, -0.02], [-0.03, -0.07, -0.02]],
    [[-0.04, 0.00, -0.01], [-0.08, 0.03, -0.01], [-0.10, 0.06, -0.02], [-0.07, 0.09, -0.02]],
    [[0.03, 0.03, 0.00], [0.06, 0.06, -0.01], [0.04, 0.10, -0.02], [0.01, 0.12, -0.02]],
])


def settle_paths(model: SceneModel, move=sim.move_tcp_batch) -> np.ndarray:
    """The feature points (n_paths, n_steps, 4, 3), m, after each control step of the golden paths."""
    states = goals.start_states(model, ZETAS)
    quats = jax.vmap(workspace.tcp_quat)(jnp.asarray(ZETAS))
    start = np.asarray(states.tcp_pos)
    points = []
    for k in range(OFFSETS.shape[1]):
        states = move(model, states, jnp.asarray(start + OFFSETS[:, k]), quats)
        if bool(np.any(np.asarray(states.rejected))):
            raise RuntimeError(f"a golden path's control step {k} was refused: {np.asarray(states.reason)}")
        points.append(np.asarray(jax.vmap(lambda s: sim.features(model, s))(states)))
    return np.stack(points, axis=1)


def read(path: Path = GOLDEN) -> tuple[int, np.ndarray]:
    """(the SIM_VERSION that made the golden file, its points (n_paths, n_steps, 4, 3))."""
    with np.load(path, allow_pickle=False) as f:
        return int(f["sim_version"]), f["points"]


def write(path: Path = GOLDEN) -> np.ndarray:
    """Settle the golden paths with this simulator and store their points under the current SIM_VERSION."""
    pts = settle_paths(sim.load())
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, sim_version=SIM_VERSION, points=pts, zetas=ZETAS, offsets=OFFSETS)
    return pts


if __name__ == "__main__":
    pts = write()
    print(f"wrote {GOLDEN} (SIM_VERSION {SIM_VERSION}, {pts.shape[0]} paths x {pts.shape[1]} steps)", file=sys.stderr)
