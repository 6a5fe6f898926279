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
      start_index: (N,) each goal's start state.  start_zetas: (S, 2) the start states' orientations, rad.
      box: the pose-box rule (:data:`mjx_dlo.boxes.BOX_RULES`).  pose_box: (S, 2, 3) each start's pose box, m.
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
    box: str
    pose_box: np.ndarray
    #: Compiled programs of this environment (eager :meth:`reset` / :meth:`step`, the evaluation's rollouts),
    #: built on first use and freed with it.
    programs: dict = dataclasses.field(default_factory=dict, init=False, repr=False, compare=False)

    def compiled(self, key, make):
        """The program ``make()`` built once per ``key`` for this environment."""
        if key not in self.programs:
            self.programs[key] = make()
        return self.programs[key]

    def _eager(self, name: str, fn, *args):
        """``fn(*args)``: traced as it is inside a caller's jit / vmap, through one jit per method when called
        eagerly (so a Python loop of ``env.step`` compiles once)."""
        if any(isinstance(a, jax.core.Tracer) for a in jax.tree.leaves(args)):
            return fn(*args)
        return self.compiled(("eager", name), lambda: jax.jit(fn))(*args)

    @property
    def action_size(self) -> int:
        return 6 if self.mode == "ac6" else 3

    @property
    def observation_size(self) -> int:
        return {"position": 30, "ac3": 30, "ac6": 36, "orientation": 18}[self.mode]

    # ------------------------------------------------------------------ reset
    def reset(self, key: jax.Array) -> EnvState:
        """A new episode: a goal drawn uniformly from the set, the gripper at the episode's start."""
        return self._eager("reset", self._reset, key)

    def _reset(self, key: jax.Array) -> EnvState:
        return self.reset_to(jax.random.randint(key, (), 0, len(self.goals)))

    def reset_to(self, goal_index: jax.Array, theta: jax.Array | None = None,
                 start: sim.SimState | None = None) -> EnvState:
        """A new episode on goal ``goal_index`` (evaluation runs every goal once).

        Args:
          theta: (3,) gripper angles, rad, to start with instead of the mode's default (the goal's zeta in
            ``position`` mode, 0 otherwise), e.g. Agent_o's output when chaining MultiAC6. Unless ``start`` is
            given, the bar then starts settled with the gripper at home turned to ``theta``
            (:func:`mjx_dlo.goals.start_state`, one control step inside). The pose box stays the goal's.
          start: the simulator state to start from (default: the episode start of the goal's orientation, or
            the one made for ``theta``). Ignored in ``orientation`` mode (no bar physics).
        A diverged bar is restored to the goal's default start, whatever the episode started from.
        """
        g = jax.tree.map(lambda a: a[goal_index], self.goals)
        si = jnp.asarray(self.start_index)[goal_index]
        zeta = jnp.concatenate([g.zeta, jnp.zeros(1)])
        if start is not None and self.mode != "orientation":
            s = start
        elif theta is not None and self.mode != "orientation":
            s = goals_lib.start_state(self.model, jnp.asarray(theta, jnp.float64).reshape(3))
        else:
            s = jax.tree.map(lambda a: a[si], self.starts)
        if theta is None:
            theta = jnp.zeros(3) if self.mode == "orientation" else self._start_theta(zeta)
        theta = jnp.asarray(theta, jnp.float64).reshape(3)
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
        return self._eager("step", self._step, state, action)

    def _step(self, state: EnvState, action: jax.Array) -> EnvState:
        action, info = self._begin(state, action)
        if self.mode == "orientation":
            # one-shot (the authors' code): the angles are the action, in [-1, 1] rad.
            theta = action if self.one_shot else jnp.clip(info["theta"] + ACTION_SCALE * action,
                                                          -THETA_LIMIT, THETA_LIMIT)
            info["theta"] = theta
            no = jnp.zeros((), bool)
            return self._finish(state.sim, info, state.steps + 1, rejected=no, diverged=no)
        target, info["theta"] = self.command(state.sim.tcp_pos, info["theta"], action, state.info["start_index"])
        new = sim.move_tcp(self.model, state.sim, target, boxes.tcp_quat(info["theta"]))
        return self._settled(state, info, new)

    def step_batch(self, states: EnvState, actions: jax.Array, chunk: int = 64, mesh=None) -> EnvState:
        """:meth:`step` for a batch (leading axis of ``states``, ``actions`` (n, action_size)).

        Equal to ``jax.vmap(env.step)``, but the bars settle in :func:`mjx_dlo.sim.move_tcp_batch`, which
        packs the Newton iterations of the environments still settling into chunks of ``chunk``: on a CPU
        the batch then costs about its total iterations instead of its size times its slowest member's.
        ``mesh``: a 1-D device mesh to split the settles over (each device packs its own share).
        """
        if self.mode == "orientation":
            return jax.vmap(self.step)(states, actions)

        def command(state, action):
            action, info = self._begin(state, action)
            target, info["theta"] = self.command(state.sim.tcp_pos, info["theta"], action,
                                                 state.info["start_index"])
            return info, target, boxes.tcp_quat(info["theta"])

        infos, targets, quats = jax.vmap(command)(states, actions)
        new = sim.move_tcp_batch(self.model, states.sim, targets, quats, chunk=chunk, mesh=mesh)
        return jax.vmap(self._settled)(states, infos, new)

    def _begin(self, state: EnvState, action: jax.Array) -> tuple[jax.Array, dict]:
        """A step's start: the cleaned action and the info dict with the state before the step recorded."""
        info = dict(state.info)
        info["prev_tcp"], info["prev_theta"] = state.sim.tcp_pos, info["theta"]
        return clean_action(action), info

    def _settled(self, state: EnvState, info: dict, new: sim.SimState) -> EnvState:
        """The step's outcome once the bar has settled: a refused command keeps the gripper angles, a diverged
        bar is restored to the episode's start."""
        rejected = new.rejected & ~new.diverged
        info["theta"] = jnp.where(rejected, info["prev_theta"], info["theta"])
        start = jax.tree.map(lambda a: a[state.info["start_index"]], self.starts)
        new = jax.tree.map(lambda a, b: jnp.where(new.diverged, a, b), start, new)
        info["theta"] = jnp.where(new.diverged, self._start_theta(info["zeta"]), info["theta"])
        return self._finish(new, info, state.steps + 1, rejected=rejected, diverged=new.diverged)

    def command(self, tcp_pos: jax.Array, theta: jax.Array, action: jax.Array,
                start_index: jax.Array) -> tuple[jax.Array, jax.Array]:
        """What an action commands (``position``, ``ac3``, ``ac6``): (TCP target (3,) m, gripper angles (3,) rad).

        ``tcp_pos`` (3,) m, ``theta`` (3,) rad: the current TCP position and gripper angles; ``action``
        (action_size,) in [-1, 1] (see :func:`clean_action`); ``start_index`` () the episode's orientation.
        The target moves ``ACTION_SCALE * action[:3]`` and is clipped to the episode's pose box; in ``ac6`` mode
        the angles turn by ``ACTION_SCALE * action[3:]``, clipped to +-``THETA_LIMIT``. Shared by :meth:`step`
        and the MuJoCo-backend evaluation (:mod:`mjx_dlo.evaluate.mujoco`).
        """
        box = jnp.asarray(self.pose_box)[start_index]
        target = jnp.clip(tcp_pos + ACTION_SCALE * action[:3], box[0], box[1])
        if self.mode == "ac6":
            theta = jnp.clip(theta + ACTION_SCALE * action[3:], -THETA_LIMIT, THETA_LIMIT)
        return target, theta

    # ------------------------------------------------------------------ observation, reward
    def _finish(self, s: sim.SimState, info: dict, steps, *, rejected, diverged) -> EnvState:
        goal = info["goal"]
        f = None if self.mode == "orientation" else sim.features(self.model, s)
        metric, max_e, mean_e = goal_errors(self.mode, self.reward, info["theta"], info["zeta"], f, goal)
        obs = observation(self.mode, s.tcp_pos, info["prev_tcp"], info["theta"], info["prev_theta"], info["zeta"],
                          f, goal)
        done = metric < self.delta
        f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
        metrics = {"max_error": f32(max_e), "mean_error": f32(mean_e), "success": f32(done),
                   "rejected": f32(rejected), "diverged": f32(diverged)}
        return EnvState(sim=s, obs=obs, reward=f32(-metric), done=done,
                        truncated=steps >= self.episode_length, metrics=metrics, info=info,
                        steps=jnp.asarray(steps, jnp.int32))


def clean_action(action: jax.Array) -> jax.Array:
    """An action as the environments apply it: float64, non-finite entries zeroed, clipped to [-1, 1]."""
    action = jnp.asarray(action, jnp.float64)
    return jnp.clip(jnp.where(jnp.isfinite(action), action, 0.0), -1.0, 1.0)


def observation(mode: str, tcp_pos: jax.Array, prev_tcp: jax.Array, theta: jax.Array, prev_theta: jax.Array,
                zeta: jax.Array, features: jax.Array | None, goal: jax.Array) -> jax.Array:
    """The observation of ``mode`` (float32), the one function the environments and the MuJoCo-backend
    evaluation build it with.

    Args:
      tcp_pos, prev_tcp: (3,) TCP position now and before the last step, m (their difference is the velocity).
      theta, prev_theta: (3,) gripper angles now and before the last step, rad.  zeta: (3,) the goal's, rad.
      features: (4, 3) the bar's feature points, m (unused, may be None, in ``orientation`` mode).
      goal: (4, 3) the goal's feature points, m.
    Returns:
      ``orientation`` (18,) [theta, zeta, goal]; ``position`` / ``ac3`` (30,) [tcp, tcp velocity, features,
      goal]; ``ac6`` (36,) [tcp, theta, tcp velocity, theta velocity, features, goal].
    """
    if mode == "orientation":
        parts = [theta, zeta, goal.reshape(-1)]
    else:
        vel = tcp_pos - prev_tcp
        parts = [tcp_pos, vel, features.reshape(-1), goal.reshape(-1)]
        if mode == "ac6":
            parts = [tcp_pos, theta, vel, theta - prev_theta, features.reshape(-1), goal.reshape(-1)]
    return jnp.asarray(jnp.concatenate([jnp.asarray(p, jnp.float64) for p in parts]), jnp.float32)


def goal_errors(mode: str, reward: str, theta: jax.Array, zeta: jax.Array, features: jax.Array | None,
                goal: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(metric, max error, mean error) (), the success metric (``-reward``) and the errors of an episode's state.

    Orientation mode: all three are the RMSE between theta (3,) and zeta (3,), rad. Otherwise: the reward's
    metric (:mod:`mjx_dlo.rewards`) and the largest / mean distance between features (4, 3) and goal (4, 3), m.
    """
    if mode == "orientation":
        err = jnp.sqrt(jnp.mean((theta - zeta) ** 2))
        return err, err, err
    d = rewards.distances(features, goal)
    return rewards.metric(reward, features, goal), jnp.max(d), jnp.mean(d)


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
    box: str | None = None,
) -> Env:
    """Build an environment.

    Args:
      mode: ``position`` (Agent_p: gripper oriented to the goal's zeta at reset, MultiAC6*), ``orientation``
        (Agent_o, no bar physics), ``ac3``, ``ac6`` (start pointing down).
      reward: ``max`` (default), ``mean``, ``sum`` or ``dtw`` (:mod:`mjx_dlo.rewards`).
      goals: a set name (default ``seen``), a file path, or a :class:`GoalSet`.
      delta: success threshold (default 0.05 m; 3 degrees in orientation mode).
      episode_length: control steps per episode (default 300; 100 in orientation mode).
      one_shot: orientation mode only: the authors' variant, gripper angles = action (rad).
      model: the scene (default ``sim.load()``).
      seed, n_per_zeta, goal_folder: goal generation settings when ``goals`` is a set name.
      box: where commands are clipped (:data:`mjx_dlo.boxes.BOX_RULES`). Default: the goal's orientation's box
        (``zeta``) for position and orientation; for ac3 / ac6, which start pointing down, ``union`` (the union
        of all pose boxes, which cuts no goal out: the paper compares them on the MultiAC6 goal sets), or
        ``flat`` (the authors' zeta = 0 box) when every goal has zeta = 0.
    """
    if mode not in MODES:
        raise ValueError(f"unknown mode {mode!r}; choose from {MODES}")
    rewards.check(reward)
    model = model if model is not None else sim.load()
    if goals is None:
        goals = "seen"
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
    for z in np.unique(np.round(zetas, 6), axis=0):
        boxes.pose_box(z)  # raises for an orientation without a workspace box
    ac = mode in ("ac3", "ac6")
    if box is None:
        box = ("union" if np.any(zetas != 0) else "flat") if ac else "zeta"
    if box not in boxes.BOX_RULES:
        raise ValueError(f"unknown pose-box rule {box!r}; choose from {boxes.BOX_RULES}")
    if ac:
        zetas = np.zeros_like(zetas)
    uniq, start_index = np.unique(np.round(zetas, 6), axis=0, return_inverse=True)
    if box == "zeta":
        pose_box = boxes.pose_boxes(uniq)
    else:
        pose_box = np.repeat((boxes.UNION_POSE_BOX if box == "union" else boxes.FLAT_POSE_BOX)[None], len(uniq), 0)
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
        box=box,
        pose_box=np.asarray(pose_box, np.float64),
    )
