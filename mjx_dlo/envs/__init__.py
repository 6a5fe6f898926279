"""Functional environments of the paper's agents, one class per task over a shared base:
:class:`PositionEnv` (Agent_p), :class:`OrientationEnv` (Agent_o), :class:`ACEnv` (AC3; ``rotate=True``: AC6).

    gs = mjx_dlo.envs.goals.load_or_generate(model, "seen")     # the caller makes or loads the goal set
    env = mjx_dlo.PositionEnv.build(gs, model, reward="max")
    env = mjx_dlo.make("position", reward="max", goals="seen")   # the same, by name (the registry)
    s = env.reset(key)              # pure; jax.vmap(env.reset)(keys) for a batch
    s = env.step(s, action)         # action in [-1, 1]^3 (or ^6 for AC6)
    s.obs, s.reward, s.done, s.metrics["max_error"]

The environment object holds only static things (the scene, the goals, the start states); an
:class:`EnvState` holds everything that changes. ``done`` is the paper's: the goal metric fell below
``delta``; it masks bootstrapping but does not end the episode (``truncated`` marks the episode length).
A command outside the episode's pose box is clipped to it; a command the arm cannot follow is skipped and
counted (``metrics["rejected"]``); a diverged bar is flagged (``metrics["diverged"]``) and the episode's
start state restored, so no NaN ever leaves ``step``. Observations and rewards are float32.
"""

from __future__ import annotations

from pathlib import Path

from mjx_dlo import sim
from mjx_dlo.envs import goals as goals_lib
from mjx_dlo.envs import rewards
from mjx_dlo.envs.ac import ACEnv
from mjx_dlo.envs.base import MODES, ORIENTATION_DELTA, THETA_LIMIT, Env, EnvState, check_action, clean_action
from mjx_dlo.envs.goals import GoalSet
from mjx_dlo.envs.orientation import OrientationEnv
from mjx_dlo.envs.position import PositionEnv
from mjx_dlo.sim.scene import SceneModel

#: The task classes by name (what :func:`make` and the checkpoints call them).
TASKS = {"position": PositionEnv, "orientation": OrientationEnv, "ac3": ACEnv, "ac6": ACEnv}


def make(
    mode: str = "position",
    *,
    reward: str = "max",
    goals: str | Path | GoalSet | None = None,
    delta: float | None = None,
    episode_length: int | None = None,
    one_shot: bool = False,
    model: SceneModel | None = None,
    seed: int = 0,
    n_per_zeta: int = 125,
    goal_folder: str | Path | None = None,
    progress: bool = True,
    box: str | None = None,
) -> Env:
    """An environment by name (the registry face of the task classes, :data:`TASKS`).

    Args:
      mode: ``position`` (:class:`PositionEnv`), ``orientation`` (:class:`OrientationEnv`), ``ac3`` or ``ac6``
        (:class:`ACEnv`, ``rotate`` for ac6).
      reward, delta, episode_length, box: as :meth:`Env.build`.
      goals: a set name (default ``seen``), a file path, or a :class:`GoalSet` (:func:`mjx_dlo.envs.goals.resolve`).
      one_shot: orientation only: the authors' variant, gripper angles = action (rad).
      model: the scene (default ``sim.load()``).
      seed, n_per_zeta, goal_folder, progress: goal generation settings when ``goals`` is a set name.
    """
    if mode not in TASKS:
        raise ValueError(f"unknown mode {mode!r}; choose from {MODES}")
    if one_shot and mode != "orientation":
        raise ValueError(f"one_shot is an option of the orientation agent, not of {mode!r}")
    rewards.check(reward)
    model = model if model is not None else sim.load()
    gs = goals_lib.resolve(model, goals, seed=seed, n_per_zeta=n_per_zeta, folder=goal_folder, progress=progress)
    task = {"one_shot": bool(one_shot)} if mode == "orientation" else {"rotate": True} if mode == "ac6" else {}
    return TASKS[mode].build(gs, model, reward=reward, delta=delta, episode_length=episode_length, box=box, **task)


__all__ = ["MODES", "THETA_LIMIT", "ORIENTATION_DELTA", "TASKS", "Env", "EnvState", "PositionEnv", "ACEnv",
           "OrientationEnv", "make", "clean_action", "check_action"]
