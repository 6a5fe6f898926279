"""The agents of the paper's tables on our goal sets: AC3, AC6, MultiAC6 (Agent_o then Agent_p) and MultiAC6*.

    suite = Suite(sim.load(), n_per_zeta=125)                       # the test sets of one scene
    eps = run_agent("multiac6", trained, suite, ("seen", "unseen", "large"))   # set -> Episodes

- ``multiac6``: the paper's Agent_o (angular velocity) is stepped from the goal's observation until done (3
  degrees) or its episode length; ``multiac6-oneshot``: the authors' one-shot Agent_o (zeta_out = a) is queried
  once. The gripper is turned at home to R_x(pi) R_euler(theta_o), the bar settles,
  then Agent_p runs up to 30 steps keeping that orientation.
- ``multiac6*``: Agent_p started at the goal's exact zeta (the ``position`` environment's own start).
- ``ac3`` / ``ac6``: one agent, gripper starting pointing down, on the same three test sets as MultiAC6 (the
  paper's protocol) or on the zeta = 0 sets (``*_flat``, the authors' code), ``ac_sets``.
- ``jacobian``: no learning: the damped-least-squares servo on the simulator's exact Jacobian
  (:class:`mjx_dlo.baselines.JacobianController`), started like MultiAC6* at the goal's zeta.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from mjx_dlo import envs as env_lib
from mjx_dlo.ddpg.checkpoint import Policy
from mjx_dlo.envs import goals as goals_lib
from mjx_dlo.evaluate import metrics
from mjx_dlo.evaluate.episodes import Episodes, concat_goals, release, run_episodes, subsample
from mjx_dlo.sim.scene import SceneModel

AGENTS = ("ac3", "ac6", "multiac6", "multiac6-oneshot", "multiac6*", "jacobian")
#: Other spellings accepted on the command line: ``multiac6-oracle`` needs no quoting in a shell (zsh expands an
#: unquoted ``multiac6*`` as a file pattern and fails with "no matches found").
ALIASES = {"multiac6-oracle": "multiac6*"}
#: The trained policies (run "slots") each agent needs: position:<reward> is Agent_p trained with that reward;
#: orientation the paper's stepped Agent_o, orientation:one_shot the authors' one-shot one.
NEEDS = {"ac3": ("ac3",), "ac6": ("ac6",), "multiac6": ("position:max", "orientation"),
         "multiac6-oneshot": ("position:max", "orientation:one_shot"), "multiac6*": ("position:max",),
         "jacobian": ()}
SET_NAMES = ("seen", "unseen", "large")
BACKENDS = ("jax", "mujoco")


@dataclasses.dataclass(frozen=True)
class Trained:
    """A trained policy: its slot (``position:max``, ``orientation``, ``ac3``, ``ac6``), run folder and actor."""

    slot: str
    path: Path
    policy: Policy

    @property
    def config(self) -> dict:
        return self.policy.meta.get("config", {})

    @property
    def reward(self) -> str:
        return str(self.config.get("reward", "max"))

    def describe(self) -> str:
        """One line: where it is and how it was trained."""
        c, m = self.config, self.policy.meta
        extra = " one-shot" if c.get("one_shot") else ""
        return (f"{self.slot}: {self.path} ({m.get('env', {}).get('mode')}{extra}, reward {c.get('reward')}, "
                f"{c.get('num_envs')} envs x {m.get('episodes', c.get('episodes'))} episodes x "
                f"{m.get('env', {}).get('episode_length')} steps, {m.get('updates')} updates, "
                f"hidden {c.get('hidden')})")


class Suite:
    """The test goal sets of one scene (generated and cached on first use) and the environments on them.

    The three sets of one kind (``zeta``: seen / unseen / large; ``flat``: their zeta = 0 versions) are
    concatenated into one goal set per kind, so that one environment, and one compiled program, serves them all.

    Args:
      model: the scene.  n_per_zeta: goals per orientation when a set is generated (the paper: 125, 1000 a set).
      goals_per_set: evaluate this many goals of each set, spread evenly (None: all).
      seed, folder, procedure: goal generation (:func:`mjx_dlo.envs.goals.load_or_generate`).
      sets: the test sets to load (default all three).
    """

    def __init__(self, model: SceneModel, *, n_per_zeta: int = 125, goals_per_set: int | None = None, seed: int = 0,
                 folder: str | Path | None = None, procedure: str = "paths", sets=SET_NAMES, progress: bool = True):
        for s in sets:
            self.file_set(s, "zeta")
        self.model, self.sets = model, tuple(sets)
        self.n_per_zeta, self.goals_per_set, self.seed = int(n_per_zeta), goals_per_set, int(seed)
        self.folder, self.procedure, self.progress = folder, procedure, progress
        self._goals: dict = {}
        self._envs: dict = {}
        self._refs: dict = {}

    @staticmethod
    def file_set(name: str, kind: str) -> str:
        """The goal-set file name of table set ``name`` for ``kind`` (``seen`` -> ``seen`` or ``seen_flat``)."""
        if name not in SET_NAMES:
            raise ValueError(f"unknown test set {name!r}; choose from {SET_NAMES}")
        return name if kind == "zeta" else f"{name}_flat"

    def goals(self, kind: str) -> tuple[goals_lib.GoalSet, dict[str, np.ndarray]]:
        """(the three sets of ``kind`` concatenated, set name -> the goal indices evaluated in it)."""
        if kind not in ("zeta", "flat"):
            raise ValueError(f"unknown goal-set kind {kind!r}: 'zeta' or 'flat'")
        if kind not in self._goals:
            parts, index, offset = [], {}, 0
            for name in self.sets:
                g = goals_lib.load_or_generate(self.model, self.file_set(name, kind), seed=self.seed,
                                               n_per_zeta=self.n_per_zeta, procedure=self.procedure,
                                               folder=self.folder, progress=self.progress)
                parts.append(g)
                index[name] = offset + subsample(len(g), self.goals_per_set)
                offset += len(g)
            self._goals[kind] = (concat_goals(parts), index)
        return self._goals[kind]

    def env(self, mode: str, reward: str = "max", *, one_shot: bool = False, kind: str = "zeta") -> env_lib.Env:
        """The environment of ``mode`` on the concatenated goal sets of ``kind`` (cached)."""
        key = (mode, reward, bool(one_shot), kind)
        if key not in self._envs:
            gs, _ = self.goals(kind)
            self._envs[key] = env_lib.make(mode, reward=reward, goals=gs, model=self.model, one_shot=one_shot,
                                           progress=self.progress)
        return self._envs[key]

    def mujoco(self, timestep: float):
        """MuJoCo's C engine on this scene (:class:`mjx_dlo.sim.mujoco.MujocoBackend`, cached)."""
        from mjx_dlo.sim.mujoco import MujocoBackend

        if timestep not in self._refs:
            self._refs[timestep] = MujocoBackend(self.model, timestep=timestep)
        return self._refs[timestep]

    def release(self) -> None:
        """Free the compiled programs of this suite's environments (:func:`mjx_dlo.evaluate.episodes.release`);
        the environments stay and compile again when next used."""
        release(self._envs.values())

    def on_mujoco(self, env: env_lib.Env, timestep: float) -> env_lib.Env:
        """``env`` with MuJoCo's C engine (timestep ``timestep``) settling its bars (``env.on``, kept with ``env``)."""
        return env.compiled(("on mujoco", timestep), lambda: env.on(self.mujoco(timestep)))


@dataclasses.dataclass(frozen=True)
class Options:
    """How episodes are run. steps: control steps per episode (the paper's test: 30). stop: stop stepping an
    episode once below this (m; the smallest threshold reported). backend: ``jax`` or ``mujoco``.
    mujoco_timestep: the C engine's timestep, s. ac_sets: ``paper`` (the MultiAC6 test sets) or ``flat``.
    batch: episodes per jitted call (MuJoCo: per round of threads). chunk: bars settled at once
    (``env.step_batch``). progress: tqdm bars."""

    steps: int = 30
    stop: float = 0.03
    backend: str = "jax"
    mujoco_timestep: float = 0.5
    ac_sets: str = "paper"
    batch: int = 256
    chunk: int = 64
    progress: bool = True

    def __post_init__(self):
        if self.backend not in BACKENDS:
            raise ValueError(f"unknown backend {self.backend!r}; choose from {BACKENDS}")
        if self.ac_sets not in ("paper", "flat"):
            raise ValueError(f"ac_sets must be 'paper' or 'flat', got {self.ac_sets!r}")
        if self.steps < 1:
            raise ValueError(f"steps must be positive, got {self.steps}")


def agent_o_angles(env_o: env_lib.Env, policy: Policy, indices, opts: Options) -> tuple[np.ndarray, np.ndarray]:
    """Agent_o's gripper angles for goals ``indices`` (N,): (theta (N, 3) rad, its RMSE to zeta (N,) rad).

    One query for a one-shot agent; otherwise the agent is stepped until done or its episode length."""
    steps = 1 if env_o.one_shot else env_o.episode_length
    ep = run_episodes(env_o, policy.networks.act, policy.params, indices, steps=steps, stop=env_o.delta,
                      batch=opts.batch, progress=opts.progress and steps > 1, desc="Agent_o")
    k = metrics.stop_index(ep.metric, env_o.delta)
    rows = np.arange(len(k))
    return ep.theta[rows, k], ep.metric[rows, k].astype(np.float64)


def _run(env, act, params, indices, opts: Options, suite: Suite, theta, keep, desc, on_state=False) -> Episodes:
    if opts.backend == "mujoco":
        env = suite.on_mujoco(env, opts.mujoco_timestep)
    return run_episodes(env, act, params, indices, steps=opts.steps, stop=opts.stop, theta=theta, batch=opts.batch,
                        chunk=opts.chunk, keep=keep, on_state=on_state, progress=opts.progress, desc=desc)


def run_agent(agent: str, trained: dict[str, Trained], suite: Suite, sets=None, opts: Options = Options(), *,
              position_slot: str = "position:max", keep_first: bool = False, theta_fn=None) -> dict[str, Episodes]:
    """Run ``agent`` (:data:`AGENTS`) once on every evaluated goal of each set in ``sets`` (default the suite's).

    Args:
      trained: slot -> :class:`Trained` (see :data:`NEEDS`).
      position_slot: the Agent_p to use (``position:<reward>``: Table I compares Agent_p per training reward).
      keep_first: keep the simulator states of the first goal of the first set (for pictures).
      theta_fn: MultiAC6* only: ``theta_fn(zeta (N, 2)) -> (N, 3)`` start angles instead of the exact zeta
        (the zeta-error sweep).
    Returns set name -> :class:`Episodes` (MultiAC6: ``zeta_error`` is Agent_o's error ||theta - zeta||).
    """
    if agent not in AGENTS:
        raise ValueError(f"unknown agent {agent!r}; choose from {', '.join(AGENTS)}")
    sets = tuple(sets or suite.sets)
    need = [position_slot if n == "position:max" else n for n in NEEDS[agent]]
    missing = [s for s in need if s not in trained]
    if missing:
        raise KeyError(f"{agent} needs the trained policies {missing}")
    ac = agent in ("ac3", "ac6")
    kind = "flat" if ac and opts.ac_sets == "flat" else "zeta"
    _, index = suite.goals(kind)
    idx = np.concatenate([index[s] for s in sets])
    keep = [int(idx[0])] if keep_first else []
    theta, on_state = None, False
    if agent == "jacobian":
        from mjx_dlo.baselines import JacobianController

        env = suite.env("position")
        ctrl = JacobianController(env)
        act, params, on_state = ctrl.act, ctrl.params(), True
    elif ac:
        t = trained[agent]
        env = suite.env(agent, t.reward, kind=kind)
    else:
        t = trained[position_slot]
        env = suite.env("position", t.reward)
        if agent in ("multiac6", "multiac6-oneshot"):
            o = trained[need[1]]
            env_o = suite.env("orientation", one_shot=bool(o.config.get("one_shot", False)))
            theta, _ = agent_o_angles(env_o, o.policy, idx, opts)
        elif theta_fn is not None:
            theta = np.asarray(theta_fn(np.asarray(env.goals.zeta)[idx]), np.float64)
    if agent != "jacobian":
        act, params = t.policy.networks.act, t.policy.params
    ep = _run(env, act, params, idx, opts, suite, theta, keep, f"{agent} ({opts.backend})", on_state)
    ep = dataclasses.replace(ep, task=zeta_tasks(np.asarray(env.goals.zeta)[idx]))
    out, start = {}, 0
    for s in sets:
        n = len(index[s])
        out[s] = ep.take(np.arange(start, start + n))
        start += n
    return out


def zeta_tasks(zeta: np.ndarray) -> np.ndarray:
    """(N,) int the orientation of each goal, ``zeta`` (N, 2) rad, as an index into :data:`mjx_dlo.envs.workspace.ZETAS`
    (zeta = 0: 0), the tasks of the seed statistics."""
    from mjx_dlo.envs import workspace

    z = np.round(np.asarray(zeta, np.float64), 6)
    known = np.round(workspace.ZETAS, 6)
    hit = np.all(z[:, None, :] == known[None], axis=-1)
    return np.where(hit.any(axis=1), hit.argmax(axis=1), 0).astype(np.int64)


def perturbed_zeta(error_rad: float, seed: int = 0):
    """``theta_fn`` for :func:`run_agent`: each goal's zeta moved by ``error_rad`` in a random direction of the
    TCP's x-y angle plane (||theta - zeta|| = error_rad), the same directions for every error size."""

    def fn(zeta: np.ndarray) -> np.ndarray:
        phi = np.random.default_rng(seed).uniform(0.0, 2.0 * np.pi, len(zeta))
        d = np.stack([np.cos(phi), np.sin(phi), np.zeros_like(phi)], axis=1)
        return np.concatenate([zeta, np.zeros((len(zeta), 1))], axis=1) + error_rad * d

    return fn
