"""What every task's environment shares: :class:`EnvState` and the base :class:`Env` (reset, the physical
control step, observation, reward), and the action checks."""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mjx_dlo import sim
from mjx_dlo.envs import goals as goals_lib
from mjx_dlo.envs import rewards, workspace
from mjx_dlo.envs.goals import ACTION_SCALE, GoalSet
from mjx_dlo.sim.scene import SceneModel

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
    """What every task shares: the scene, the goals and their episode starts and pose boxes; reset, the physical
    control step, the observation and the reward. Build a task's environment with its ``build`` (from a
    :class:`GoalSet`) or :func:`make` (by name).

    Attributes:
      reward: metric name (:mod:`mjx_dlo.envs.rewards`).  delta: success threshold of the metric, m (rad for
      orientation).  episode_length: control steps per episode.
      model: the scene.  goals: the goal set.  starts: the episode start states, one per orientation.
      start_index: (N,) each goal's start state.  start_zetas: (S, 2) the start states' orientations, rad.
      box: the pose-box rule (:data:`mjx_dlo.envs.workspace.BOX_RULES`).  pose_box: (S, 2, 3) each start's pose box, m.
      backend: the engine that settles the bar: None for the JAX engine, or MuJoCo's C engine
        (:meth:`on` a :class:`mjx_dlo.sim.mujoco.MujocoBackend`).
    """

    #: The task's name (:data:`MODES`), its action and observation sizes, and whether the bar moves.
    MODE: ClassVar[str] = ""
    ACTION_SIZE: ClassVar[int] = 3
    OBSERVATION_SIZE: ClassVar[int] = 30
    PHYSICAL: ClassVar[bool] = True
    #: Defaults of :meth:`build`: the success threshold (m or rad) and the episode length (control steps).
    DELTA: ClassVar[float] = 0.05
    EPISODE_LENGTH: ClassVar[int] = 300

    reward: str
    delta: float
    episode_length: int
    model: SceneModel
    goals: GoalSet
    starts: sim.SimState
    start_index: np.ndarray
    start_zetas: np.ndarray
    box: str
    pose_box: np.ndarray
    backend: object = None
    #: Compiled programs of this environment (eager :meth:`reset` / :meth:`step`, the evaluation's rollouts),
    #: built on first use and freed with it.
    programs: dict = dataclasses.field(default_factory=dict, init=False, repr=False, compare=False)

    @classmethod
    def build(cls, goals: GoalSet, model: SceneModel | None = None, *, reward: str = "max",
              delta: float | None = None, episode_length: int | None = None, box: str | None = None, **task):
        """The task's environment on the goal set ``goals`` (made or loaded by the caller: :mod:`mjx_dlo.envs.goals`).

        Args:
          goals: the goals, each with its orientation zeta.  model: the scene (default ``sim.load()``); the goal
            set must have been made on it.
          reward: ``max`` (default), ``mean``, ``sum`` or ``dtw`` (:mod:`mjx_dlo.envs.rewards`).
          delta: success threshold (default :attr:`DELTA`).  episode_length: default :attr:`EPISODE_LENGTH`.
          box: where commands are clipped (:data:`mjx_dlo.envs.workspace.BOX_RULES`; default :meth:`default_box`).
          task: the task's own fields (``one_shot`` of :class:`OrientationEnv`, ``rotate`` of :class:`ACEnv`).
        """
        if not isinstance(goals, GoalSet):
            raise TypeError(f"goals must be a GoalSet (mjx_dlo.envs.goals.load_or_generate makes one), got "
                            f"{type(goals).__name__}")
        rewards.check(reward)
        model = model if model is not None else sim.load()
        zetas = np.asarray(goals.zeta)
        for z in np.unique(np.round(zetas, 6), axis=0):
            workspace.pose_box(z)  # raises for an orientation without a workspace box
        box = box if box is not None else cls.default_box(zetas)
        if box not in workspace.BOX_RULES:
            raise ValueError(f"unknown pose-box rule {box!r}; choose from {workspace.BOX_RULES}")
        uniq, start_index = np.unique(np.round(cls.start_zetas_of(zetas), 6), axis=0, return_inverse=True)
        if box == "zeta":
            pose_box = workspace.pose_boxes(uniq)
        else:
            rule = workspace.UNION_POSE_BOX if box == "union" else workspace.FLAT_POSE_BOX
            pose_box = np.repeat(rule[None], len(uniq), 0)
        return cls(
            reward=reward,
            delta=float(delta if delta is not None else cls.DELTA),
            episode_length=int(episode_length or cls.EPISODE_LENGTH),
            model=model,
            goals=goals,
            starts=cls.start_states_of(model, uniq),
            start_index=np.asarray(start_index, np.int32).reshape(-1),
            start_zetas=np.asarray(uniq),
            box=box,
            pose_box=np.asarray(pose_box, np.float64),
            **task,
        )

    @classmethod
    def default_box(cls, zetas: np.ndarray) -> str:
        """The pose-box rule when none is given: each goal's orientation's box (``zeta``)."""
        return "zeta"

    @classmethod
    def start_zetas_of(cls, zetas: np.ndarray) -> np.ndarray:
        """(N, 2) rad: the gripper orientation each goal's episode starts in (the goal's own)."""
        return zetas

    @classmethod
    def start_states_of(cls, model: SceneModel, zetas: np.ndarray) -> sim.SimState:
        """The settled episode starts (batched) for the distinct start orientations ``zetas`` (S, 2) rad."""
        starts = goals_lib.start_states(model, zetas)
        if bool(jnp.any(starts.rejected)):
            raise ValueError(f"the arm cannot turn the gripper to zeta = {zetas[np.asarray(starts.rejected)]}")
        return starts

    def on(self, backend) -> Env:
        """This environment with its bars settled by ``backend`` (a :class:`mjx_dlo.sim.mujoco.MujocoBackend`
        on the same scene; None: the JAX engine): the same episodes, observations, rewards and rollouts, only the
        control step's engine differs (its :meth:`~mjx_dlo.sim.mujoco.MujocoBackend.step_states`). The
        episode starts are made on that engine too."""
        if not self.physical:
            raise ValueError(f"the {self.mode} agent has no bar physics: it has no engine to choose")
        if backend is not None and backend.model.scene_hash != self.model.scene_hash:
            raise ValueError("the backend steps another scene than this environment's")
        env = dataclasses.replace(self, backend=backend)
        zetas = np.concatenate([self.start_zetas, np.zeros((len(self.start_zetas), 1))], axis=1)
        theta = np.asarray(jax.vmap(env.start_theta)(jnp.asarray(zetas)))
        return dataclasses.replace(env, starts=env.settled_starts(theta))

    def settled_starts(self, theta: np.ndarray) -> sim.SimState:
        """Episode starts (batched, n) for gripper angles ``theta`` (n, 3) rad: the arm at home with the gripper
        turned to them, settled on this environment's engine (equal angles settle once)."""
        theta = np.asarray(theta, np.float64).reshape(-1, 3)
        if self.backend is None:
            return goals_lib.start_states(self.model, theta)
        uniq, inv = np.unique(np.round(theta, 9), axis=0, return_inverse=True)
        home = jax.vmap(lambda _: sim.init(self.model))(jnp.arange(len(uniq)))
        quats = jax.vmap(workspace.tcp_quat)(jnp.asarray(uniq))
        made = self.compiled(("starts",), lambda: jax.jit(self.backend.step_states))(home, home.tcp_pos, quats)
        return jax.tree.map(lambda a: a[np.asarray(inv).reshape(-1)], made)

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
    def mode(self) -> str:
        """The task's name: ``position``, ``orientation``, ``ac3`` or ``ac6``."""
        return self.MODE

    @property
    def action_size(self) -> int:
        return self.ACTION_SIZE

    @property
    def observation_size(self) -> int:
        return self.OBSERVATION_SIZE

    @property
    def physical(self) -> bool:
        """Whether an action moves the bar (not for Agent_o, which only chooses the gripper's angles)."""
        return self.PHYSICAL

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
          theta: (3,) gripper angles, rad, to start with instead of the task's default (:meth:`start_theta`),
            e.g. Agent_o's output when chaining MultiAC6. Unless ``start`` is given, the bar then starts settled
            with the gripper at home turned to ``theta`` (:func:`mjx_dlo.envs.goals.start_state`, one control step
            inside). The pose box stays the goal's.
          start: the simulator state to start from (default: the episode start of the goal's orientation, or
            the one made for ``theta``). Ignored without bar physics (:class:`OrientationEnv`).
        A diverged bar is restored to the goal's default start, whatever the episode started from.
        """
        g = jax.tree.map(lambda a: a[goal_index], self.goals)
        si = jnp.asarray(self.start_index)[goal_index]
        zeta = jnp.concatenate([g.zeta, jnp.zeros(1)])
        if start is not None and self.physical:
            s = start
        elif theta is not None and self.physical:
            home = sim.init(self.model)  # the gripper turned to theta at home (goals.start_state)
            s = self._move(home, home.tcp_pos, workspace.tcp_quat(jnp.asarray(theta, jnp.float64).reshape(3)))
        else:
            s = jax.tree.map(lambda a: a[si], self.starts)
        theta = self.start_theta(zeta) if theta is None else theta
        theta = jnp.asarray(theta, jnp.float64).reshape(3)
        info = {"goal": g.points, "zeta": zeta, "theta": theta, "prev_tcp": s.tcp_pos,
                "prev_theta": theta, "goal_index": jnp.asarray(goal_index, jnp.int32),
                "start_index": jnp.asarray(si, jnp.int32)}
        return self._finish(s, info, jnp.int32(0), rejected=jnp.zeros((), bool), diverged=jnp.zeros((), bool))

    def start_theta(self, zeta: jax.Array) -> jax.Array:
        """(3,) rad: the gripper angles an episode on a goal of orientation ``zeta`` (3,) starts with."""
        return zeta

    # ------------------------------------------------------------------ step
    def step(self, state: EnvState, action: jax.Array) -> EnvState:
        """One control step. ``action`` (action_size,) in [-1, 1] (clipped); non-finite actions raise
        when checked with :func:`check_action` and are treated as zero inside jit."""
        return self._eager("step", self._step, state, action)

    def _step(self, state: EnvState, action: jax.Array) -> EnvState:
        info, target, quat = self._command_of(state, action)
        return self._settled(state, info, self._move(state.sim, target, quat))

    def _move(self, s: sim.SimState, target: jax.Array, quat: jax.Array) -> sim.SimState:
        """One control step of one bar on this environment's engine."""
        if self.backend is None:
            return sim.move_tcp(self.model, s, target, quat)
        one = lambda a: a[None]  # noqa: E731
        return jax.tree.map(lambda a: a[0], self.backend.step_states(jax.tree.map(one, s), one(target), one(quat)))

    def step_batch(self, states: EnvState, actions: jax.Array, chunk: int = 64, mesh=None) -> EnvState:
        """:meth:`step` for a batch (leading axis of ``states``, ``actions`` (n, action_size)).

        Equal to ``jax.vmap(env.step)``, but the bars settle in :func:`mjx_dlo.sim.move_tcp_batch`, which
        packs the Newton iterations of the environments still settling into chunks of ``chunk``: on a CPU
        the batch then costs about its total iterations instead of its size times its slowest member's.
        ``mesh``: a 1-D device mesh to split the settles over (each device packs its own share). With a
        MuJoCo :attr:`backend`, its threads settle the batch instead (``chunk`` and ``mesh`` unused).
        """
        infos, targets, quats = jax.vmap(self._command_of)(states, actions)
        if self.backend is None:
            new = sim.move_tcp_batch(self.model, states.sim, targets, quats, chunk=chunk, mesh=mesh)
        else:
            new = self.backend.step_states(states.sim, targets, quats)
        return jax.vmap(self._settled)(states, infos, new)

    def _command_of(self, state: EnvState, action: jax.Array) -> tuple[dict, jax.Array, jax.Array]:
        """A physical step's command: (info, TCP target (3,) m, TCP quaternion (4,) wxyz)."""
        action, info = self._begin(state, action)
        target, info["theta"] = self.command(state.sim.tcp_pos, info["theta"], action, state.info["start_index"])
        return info, target, workspace.tcp_quat(info["theta"])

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
        info["theta"] = jnp.where(new.diverged, self.start_theta(info["zeta"]), info["theta"])
        return self._finish(new, info, state.steps + 1, rejected=rejected, diverged=new.diverged)

    def command(self, tcp_pos: jax.Array, theta: jax.Array, action: jax.Array,
                start_index: jax.Array) -> tuple[jax.Array, jax.Array]:
        """What an action commands: (TCP target (3,) m, gripper angles (3,) rad).

        ``tcp_pos`` (3,) m, ``theta`` (3,) rad: the current TCP position and gripper angles; ``action``
        (action_size,) in [-1, 1] (see :func:`clean_action`); ``start_index`` () the episode's orientation.
        The target moves ``ACTION_SCALE * action[:3]`` and is clipped to the episode's pose box; the angles
        stay (:class:`ACEnv` with ``rotate`` turns them too).
        """
        box = jnp.asarray(self.pose_box)[start_index]
        return jnp.clip(tcp_pos + ACTION_SCALE * action[:3], box[0], box[1]), theta

    # ------------------------------------------------------------------ observation, reward
    def observe(self, tcp_pos: jax.Array, prev_tcp: jax.Array, theta: jax.Array, prev_theta: jax.Array,
                zeta: jax.Array, features: jax.Array | None, goal: jax.Array) -> jax.Array:
        """The observation (observation_size,) float32.

        Args:
          tcp_pos, prev_tcp: (3,) TCP position now and before the last step, m (their difference is the velocity).
          theta, prev_theta: (3,) gripper angles now and before the last step, rad.  zeta: (3,) the goal's, rad.
          features: (4, 3) the bar's feature points, m (None without bar physics).  goal: (4, 3) the goal's, m.
        Here (Agent_p, AC3) (30,): [tcp, tcp velocity, features, goal].
        """
        return f32_concat(tcp_pos, tcp_pos - prev_tcp, features.reshape(-1), goal.reshape(-1))

    def errors(self, theta: jax.Array, zeta: jax.Array, features: jax.Array | None,
               goal: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        """(metric, max error, mean error) (), the success metric (``-reward``) and the errors of a state: the
        reward's metric (:mod:`mjx_dlo.envs.rewards`) and the largest / mean distance between features (4, 3) and
        goal (4, 3), m."""
        d = rewards.distances(features, goal)
        return rewards.metric(self.reward, features, goal), jnp.max(d), jnp.mean(d)

    def _finish(self, s: sim.SimState, info: dict, steps, *, rejected, diverged) -> EnvState:
        goal = info["goal"]
        f = sim.features(self.model, s) if self.physical else None
        metric, max_e, mean_e = self.errors(info["theta"], info["zeta"], f, goal)
        obs = self.observe(s.tcp_pos, info["prev_tcp"], info["theta"], info["prev_theta"], info["zeta"], f, goal)
        done = metric < self.delta
        f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
        metrics = {"max_error": f32(max_e), "mean_error": f32(mean_e), "success": f32(done),
                   "rejected": f32(rejected), "diverged": f32(diverged)}
        return EnvState(sim=s, obs=obs, reward=f32(-metric), done=done,
                        truncated=steps >= self.episode_length, metrics=metrics, info=info,
                        steps=jnp.asarray(steps, jnp.int32))


def f32_concat(*parts) -> jax.Array:
    return jnp.asarray(jnp.concatenate([jnp.asarray(p, jnp.float64) for p in parts]), jnp.float32)


def clean_action(action: jax.Array) -> jax.Array:
    """An action as the environments apply it: float64, non-finite entries zeroed, clipped to [-1, 1]."""
    action = jnp.asarray(action, jnp.float64)
    return jnp.clip(jnp.where(jnp.isfinite(action), action, 0.0), -1.0, 1.0)


def check_action(env: Env, action) -> np.ndarray:
    """Validate an action at the API boundary (outside jit): shape (..., action_size) and finite."""
    a = np.asarray(action, np.float64)
    if a.ndim < 1 or a.shape[-1] != env.action_size:
        raise ValueError(f"{env.mode} actions have shape (..., {env.action_size}), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError("the action contains NaN or inf")
    return a
