"""Functional environments of the paper's agents: ``position`` (Agent_p), ``orientation`` (Agent_o), ``ac3``, ``ac6``.

    env = mjx_dlo.make("position", reward="max", goals="seen")
    s = env.reset(key)              # pure; jax.vmap(env.reset)(keys) for a batch
    s = env.step(s, action)         # action in [-1, 1]^3 (or ^6 for ac6)
    s.obs, s.reward, s.done, s.metrics["max_error"]

The environment object holds only static things (the scene, the goals, the start states); an
:class:`EnvState` holds everything that changes. ``done`` is the paper's: the goal metric fell below
``delta``; it masks bootstrapping but does not end the episode (``truncated`` marks the episode length).
A command outside the episode's pose box is clipped to it; a command the arm cannot follow is skipped and
counted (``metrics["rejected"]``); a diverged bar is flagged (``metrics["diverged"]``) and the episode's
start state restored, so no NaN ever leaves ``step``. Observations and rewards are float32.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mjx_dlo import boxes, rewards, sim
from mjx_dlo import goals as goals_lib
from mjx_dlo.goals import ACTION_SCALE, GoalSet
from mjx_dlo.scene import SceneModel

MODES = ("position", "orientation", "ac3", "ac6")
#: Gripper angle bound about each TCP axis, rad (the authors' roll / pitch / yaw clip around pointing down).
THETA_LIMIT = 0.5
#: Orientation success threshold, rad (3 degrees).
ORIENTATION_DELTA = float(np.deg2rad(3.0))


@struct.dataclass
class EnvState:
    """Everything that changes in one environment.

    Attributes:
      sim: the simulator state (:class:`mjx_dlo.sim.SimState`; untouched in ``orientation`` mode).
      obs: (obs_size,) float32 observation.  reward: () float32.  done: () bool (goal reached).
      truncated: () bool, the episode length was reached.
      metrics: max_error, mean_error (m), success, rejected, diverged (float32 scalars).
      info: goal (4, 3) m, zeta (3,) rad, theta (3,) gripper angles rad, prev_tcp (3,) m, prev_theta (3,),
        goal_index () int32, start_index () int32.
      steps: () int32 control steps taken in this episode.
    """

    sim: sim.SimState
    obs: jax.Array
    reward: jax.Array
    done: jax.Array
    truncated: jax.Array
    metrics: dict
    info: dict
    steps: jax.Array


@dataclasses.dataclass(frozen=True, eq=False)
class Env:
    """One of the paper's environments. Build it with :func:`make`.

    Attributes:
      mode: ``position``, ``orientation``, ``ac3`` or ``ac6``.  reward: metric name (:mod:`mjx_dlo.rewards`).
      delta: success threshold of the metric, m (or rad in orientation mode).
      episode_length: control steps per episode.  one_shot: orientation mode, the authors' zeta_out = action.
      model: the scene.  goals: the goal set.  starts: the episode start states, one per orientation.
    """

    mode: str
    reward: str
    delta: float
    episode_length: int
    one_shot: bool
    model: SceneModel
    goals: GoalSet
    starts: sim.SimState
    start_index: np.ndarray
    start_zetas: np.ndarray

    @property
    def action_size(self) -> int:
        return 6 if self.mode == "ac6" else 3

    @property
    def observation_size(self) -> int:
        return {"position": 30, "ac3": 30, "ac6": 36, "orientation": 18}[self.mode]

    # ------------------------------------------------------------------ reset
    def reset(self, key: jax.Array) -> EnvState:
        """A new episode: a goal drawn uniformly from the set, the gripper at the episode's start."""
        idx = jax.random.randint(key, (), 0, len(self.goals))
        return self.reset_to(idx)

    def reset_to(self, goal_index: jax.Array) -> EnvState:
        """A new episode on goal ``goal_index`` (evaluation runs every goal once)."""
        g = jax.tree.map(lambda a: a[goal_index], self.goals)
        si = jnp.asarray(self.start_index)[goal_index]
        s = jax.tree.map(lambda a: a[si], self.starts)
        zeta = jnp.concatenate([g.zeta, jnp.zeros(1)])
        theta = jnp.zeros(3) if self.mode == "orientation" else self._start_theta(zeta)
        info = {"goal": g.points, "zeta": zeta, "theta": theta, "prev_tcp": s.tcp_pos,
                "prev_theta": theta, "goal_index": jnp.asarray(goal_index, jnp.int32),
                "start_index": jnp.asarray(si, jnp.int32)}
        return self._finish(s, info, jnp.int32(0), rejected=jnp.zeros((), bool), diverged=jnp.zeros((), bool))

    def _start_theta(self, zeta: jax.Array) -> jax.Array:
        return jnp.zeros(3) if self.mode in ("ac3", "ac6") else zeta

    # ------------------------------------------------------------------ step
    def step(self, state: EnvState, action: jax.Array) -> EnvState:
        """One control step. ``action`` (action_size,) in [-1, 1] (clipped); non-finite actions raise
        when checked with :func:`check_action` and are treated as zero inside jit."""
        action = jnp.asarray(action, jnp.float64)
        action = jnp.clip(jnp.where(jnp.isfinite(action), action, 0.0), -1.0, 1.0)
        info = dict(state.info)
        info["prev_tcp"], info["prev_theta"] = state.sim.tcp_pos, info["theta"]
        if self.mode == "orientation":
            # one-shot (the authors' code): the angles are the action, in [-1, 1] rad.
            theta = action if self.one_shot else jnp.clip(info["theta"] + ACTION_SCALE * action,
                                                          -THETA_LIMIT, THETA_LIMIT)
            info["theta"] = theta
            no = jnp.zeros((), bool)
            return self._finish(state.sim, info, state.steps + 1, rejected=no, diverged=no)
        box = jnp.asarray(boxes.pose_boxes(self.start_zetas))[state.info["start_index"]]
        target = jnp.clip(state.sim.tcp_pos + ACTION_SCALE * action[:3], box[0], box[1])
        if self.mode == "ac6":
            info["theta"] = jnp.clip(info["theta"] + ACTION_SCALE * action[3:], -THETA_LIMIT, THETA_LIMIT)
        new = sim.move_tcp(self.model, state.sim, target, boxes.tcp_quat(info["theta"]))
        rejected = new.rejected & ~new.diverged
        info["theta"] = jnp.where(rejected, info["prev_theta"], info["theta"])
        start = jax.tree.map(lambda a: a[state.info["start_index"]], self.starts)
        new = jax.tree.map(lambda a, b: jnp.where(new.diverged, a, b), start, new)
        info["theta"] = jnp.where(new.diverged, self._start_theta(info["zeta"]), info["theta"])
        return self._finish(new, info, state.steps + 1, rejected=rejected, diverged=new.diverged)

    # ------------------------------------------------------------------ observation, reward
    def _finish(self, s: sim.SimState, info: dict, steps, *, rejected, diverged) -> EnvState:
        goal = info["goal"]
        if self.mode == "orientation":
            err = jnp.sqrt(jnp.mean((info["theta"] - info["zeta"]) ** 2))
            obs = jnp.concatenate([info["theta"], info["zeta"], goal.reshape(-1)])
            metric, max_e, mean_e = err, err, err
        else:
            f = sim.features(self.model, s)
            metric = rewards.metric(self.reward, f, goal)
            d = jnp.linalg.norm(f - goal, axis=-1)
            max_e, mean_e = jnp.max(d), jnp.mean(d)
            vel = s.tcp_pos - info["prev_tcp"]
            parts = [s.tcp_pos, vel, f.reshape(-1), goal.reshape(-1)]
            if self.mode == "ac6":
                parts = [s.tcp_pos, info["theta"], vel, info["theta"] - info["prev_theta"],
                         f.reshape(-1), goal.reshape(-1)]
            obs = jnp.concatenate(parts)
        done = metric < self.delta
        f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
        metrics = {"max_error": f32(max_e), "mean_error": f32(mean_e), "success": f32(done),
                   "rejected": f32(rejected), "diverged": f32(diverged)}
        return EnvState(sim=s, obs=f32(obs), reward=f32(-metric), done=done,
                        truncated=steps >= self.episode_length, metrics=metrics, info=info,
                        steps=jnp.asarray(steps, jnp.int32))


def check_action(env: Env, action) -> np.ndarray:
    """Validate an action at the API boundary (outside jit): shape (..., action_size) and finite."""
    a = np.asarray(action, np.float64)
    if a.ndim < 1 or a.shape[-1] != env.action_size:
        raise ValueError(f"{env.mode} actions have shape (..., {env.action_size}), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError("the action contains NaN or inf")
    return a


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
) -> Env:
    """Build an environment.

    Args:
      mode: ``position`` (Agent_p: gripper oriented to the goal's zeta at reset, MultiAC6*), ``orientation``
        (Agent_o, no bar physics), ``ac3``, ``ac6`` (start pointing down).
      reward: ``max`` (default), ``mean``, ``sum`` or ``dtw`` (:mod:`mjx_dlo.rewards`).
      goals: a set name (default ``seen``, ``seen_flat`` for ac3 / ac6), a file path, or a :class:`GoalSet`.
      delta: success threshold (default 0.05 m; 3 degrees in orientation mode).
      episode_length: control steps per episode (default 300; 100 in orientation mode).
      one_shot: orientation mode only: the authors' variant, gripper angles = action (rad).
      model: the scene (default ``sim.load()``).
      seed, n_per_zeta, goal_folder: goal generation settings when ``goals`` is a set name.
    """
    if mode not in MODES:
        raise ValueError(f"unknown mode {mode!r}; choose from {MODES}")
    rewards.check(reward)
    model = model if model is not None else sim.load()
    if goals is None:
        goals = "seen_flat" if mode in ("ac3", "ac6") else "seen"
    if isinstance(goals, str) and goals in goals_lib.SETS:
        gs = goals_lib.load_or_generate(model, goals, seed=seed, n_per_zeta=n_per_zeta, folder=goal_folder,
                                        progress=progress)
    elif isinstance(goals, (str, Path)):
        if isinstance(goals, str) and not goals.endswith(".npz") and not Path(goals).exists():
            raise ValueError(f"unknown goal set {goals!r}: not a set name ({sorted(goals_lib.SETS)}) nor a file")
        gs = goals_lib.load(goals, model)
    elif isinstance(goals, GoalSet):
        gs = goals
    else:
        raise TypeError(f"goals must be a set name, a path or a GoalSet, got {type(goals).__name__}")
    zetas = np.asarray(gs.zeta)
    if mode in ("ac3", "ac6"):
        zetas = np.zeros_like(zetas)
    uniq, start_index = np.unique(np.round(zetas, 6), axis=0, return_inverse=True)
    for z in uniq:
        boxes.pose_box(z)  # raises for an orientation without a workspace box
    if mode == "orientation":
        starts = jax.vmap(lambda _: sim.init(model))(jnp.arange(len(uniq)))
    else:
        starts = goals_lib.start_states(model, uniq)
        if bool(jnp.any(starts.rejected)):
            raise ValueError(f"the arm cannot turn the gripper to zeta = {uniq[np.asarray(starts.rejected)]}")
    return Env(
        mode=mode,
        reward=reward,
        delta=float(delta if delta is not None else (ORIENTATION_DELTA if mode == "orientation" else 0.05)),
        episode_length=int(episode_length or (100 if mode == "orientation" else 300)),
        one_shot=bool(one_shot),
        model=model,
        goals=gs,
        starts=starts,
        start_index=np.asarray(start_index, np.int32).reshape(-1),
        start_zetas=np.asarray(uniq),
    )
