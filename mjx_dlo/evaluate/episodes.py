"""Run a deterministic agent once on every goal of a set, up to ``T`` control steps, on the environment's engine
(JAX's, or MuJoCo's C engine for an environment ``env.on(MujocoBackend(...))``): one rollout loop for both.

    ep = run_episodes(env, policy.networks.act, policy.params, np.arange(len(env.goals)), steps=30, stop=0.03)
    final, success, steps = ep.outcome(0.05)         # break on done at 5 cm (metrics.final_errors)

One rollout serves every threshold: the episode's success metric and errors are recorded after each step, and
:mod:`mjx_dlo.evaluate.metrics` finds where an episode with threshold ``delta`` would have stopped. A batch
stops stepping once all its episodes are below ``stop`` (pass the smallest threshold of interest).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from mjx_dlo.envs import goals as goals_lib
from mjx_dlo.envs.goals import GoalSet, goal_set
from mjx_dlo.evaluate import metrics

#: Success criteria: ``max`` the paper's (largest feature-point distance below delta), ``reward`` the authors'
#: code (the agent's reward metric below delta, the environment's ``done``).
CRITERIA = ("max", "reward")


@dataclasses.dataclass(frozen=True)
class Episodes:
    """Recorded episodes (numpy), one row per goal.

    Attributes:
      goal_index: (N,) goal of each episode in its environment's goal set.
      metric: (N, T+1) float32 the environment's success metric (-reward) after each step (column 0: at
        reset), m (rad in orientation mode); NaN after the episode stopped.
      max_error: (N, T+1) float32 largest feature-point distance, m (the RMSE of the angles, rad, in
        orientation mode); NaN after the episode stopped.
      theta: (N, T+1, 3) gripper angles after each step, rad.
      rejected: (N,) commands the arm refused.  diverged: (N,) steps whose bar diverged (and was reset).
      states: goal index -> its episode's simulator states (a :class:`mjx_dlo.sim.SimState` with a leading
        time axis, up to the stop), for the episodes asked for with ``keep``.
      zeta_error: (N,) ||start angles - the goal's zeta||, rad (MultiAC6: Agent_o's error); None in orientation
        mode.
      task: (N,) int the orientation of each goal (an index into its set's distinct zetas): the tasks of the
        seed statistics (:mod:`mjx_dlo.evaluate.stats`); None when unknown (one task).
    """

    goal_index: np.ndarray
    metric: np.ndarray
    max_error: np.ndarray
    theta: np.ndarray
    rejected: np.ndarray
    diverged: np.ndarray
    states: dict = dataclasses.field(default_factory=dict)
    zeta_error: np.ndarray | None = None
    task: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.goal_index)

    @property
    def steps(self) -> int:
        return self.metric.shape[1] - 1

    def criterion(self, success: str = "max") -> np.ndarray:
        """(N, T+1) the trajectory success is judged on (:data:`CRITERIA`)."""
        if success not in CRITERIA:
            raise ValueError(f"unknown success criterion {success!r}; choose from {CRITERIA}")
        return self.max_error if success == "max" else self.metric

    def outcome(self, delta: float, success: str = "max") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Break on done at ``delta``: (final max error (N,), success (N,) bool, stop step (N,) int)."""
        return metrics.final_errors(self.criterion(success), self.max_error, delta)

    def summary(self, delta: float, success: str = "max", scale: float = metrics.TO_CM) -> dict:
        """SR, AE, sigma, ME (x ``scale``) and n at threshold ``delta`` (:func:`metrics.summarize`)."""
        final, ok, _ = self.outcome(delta, success)
        return metrics.summarize(final, ok, scale)

    def take(self, rows) -> Episodes:
        """The episodes of ``rows`` (indices into this record)."""
        rows = np.asarray(rows)
        mine = set(self.goal_index[rows].tolist())
        keep = {int(g): s for g, s in self.states.items() if int(g) in mine}
        ze = None if self.zeta_error is None else self.zeta_error[rows]
        task = None if self.task is None else self.task[rows]
        return Episodes(self.goal_index[rows], self.metric[rows], self.max_error[rows], self.theta[rows],
                        self.rejected[rows], self.diverged[rows], keep, ze, task)

    def tasks(self) -> np.ndarray:
        """(N,) int the task of each episode (all 0 when :attr:`task` is unknown)."""
        return np.zeros(len(self), np.int64) if self.task is None else np.asarray(self.task, np.int64)


def concat(parts: list[Episodes]) -> Episodes:
    """One record of several (same T)."""
    ze = [p.zeta_error for p in parts]
    task = [p.task for p in parts]
    return Episodes(*(np.concatenate([getattr(p, f) for p in parts]) for f in
                      ("goal_index", "metric", "max_error", "theta", "rejected", "diverged")),
                    states={k: v for p in parts for k, v in p.states.items()},
                    zeta_error=None if any(z is None for z in ze) else np.concatenate(ze),
                    task=None if any(t is None for t in task) else np.concatenate(task))


def concat_goals(sets: list[GoalSet]) -> GoalSet:
    """Goal sets one after the other (recorded paths padded by repeating their last step)."""
    length = max(int(g.path.shape[1]) for g in sets)

    def pad(p):
        p = np.asarray(p)
        return np.concatenate([p, np.repeat(p[:, -1:], length - p.shape[1], 1)], 1)

    cat = lambda f: np.concatenate([np.asarray(getattr(g, f)) for g in sets])  # noqa: E731
    return goal_set(cat("points"), cat("zeta"), cat("tcp_pos"), cat("tcp_quat"),
                    np.concatenate([pad(g.path) for g in sets]), cat("path_len"))


def subsample(n: int, k: int | None) -> np.ndarray:
    """``k`` indices of ``range(n)`` spread evenly (all if k is None or >= n): every orientation block of a
    goal set is represented."""
    if k is None or k >= n:
        return np.arange(n)
    if k < 1:
        raise ValueError(f"the number of goals per set must be positive, got {k}")
    return np.unique(np.round(np.linspace(0, n - 1, k)).astype(int))


# --------------------------------------------------------------------------- jitted programs

def cached(env, key, make):
    """The program ``make()`` built once per ``key`` for ``env``: kept on the environment (``env.compiled``)
    until :func:`release`; rebuilt on every call for an environment without that cache."""
    return env.compiled(key, make) if hasattr(env, "compiled") else make()


def release(envs) -> None:
    """Free the compiled programs of ``envs`` and JAX's caches of compiled executables.

    Each rollout program is one CPU executable of about 1,500 memory mappings: a run that keeps every table's
    programs alive (a few dozen) passes Linux's default ``vm.max_map_count`` (65,530) and LLVM then fails with
    "Cannot allocate memory". The tables call this once they are done with their environments."""
    import gc

    for env in envs:
        getattr(env, "programs", {}).clear()
    jax.clear_caches()
    gc.collect()


def act_key(act):
    """What identifies the function ``act`` for the program cache: a bound method by (function, owner value), so
    ``networks.act`` of equal :class:`mjx_dlo.ddpg.Networks` (every seed of one architecture) shares one program."""
    owner = getattr(act, "__self__", None)
    if owner is not None:
        try:
            hash(owner)
        except TypeError:
            return act
        return (act.__func__, owner)
    return act


def reset_program(env, with_theta: bool):
    """jit(vmap(env.reset_to)) over goal indices (B,) and, ``with_theta``, start angles (B, 3) with their start
    states (a batched SimState, :func:`start_states`)."""
    if with_theta:
        return cached(env, ("reset", True), lambda: jax.jit(jax.vmap(
            lambda i, th, s: env.reset_to(i, theta=th, start=s))))
    return cached(env, ("reset", False), lambda: jax.jit(jax.vmap(env.reset_to)))


def start_states(env, theta: np.ndarray):
    """Episode starts (a batched SimState, n) for start angles theta (n, 3) rad: the arm at home with the gripper
    turned to theta, settled (:func:`mjx_dlo.envs.goals.start_state`). Run by the program that made the
    environment's own starts (:func:`mjx_dlo.envs.goals.start_states`), in batches of its size
    (:func:`mjx_dlo.envs.goals.start_batch` of the orientations), so nothing new is compiled."""
    theta = np.asarray(theta, np.float64).reshape(-1, 3)
    if not env.physical:
        return jax.tree.map(lambda a: jnp.repeat(a[:1], len(theta), 0), env.starts)
    if env.backend is not None:  # MuJoCo's C engine: its own settle, on its threads
        return env.settled_starts(theta)
    size = goals_lib.start_batch(len(env.start_zetas))
    parts = []
    for rows, take in _batches(len(theta), size):
        pad = np.concatenate([rows, np.full(size - len(rows), rows[-1])]) if len(rows) < size else rows
        s = goals_lib.start_states(env.model, theta[pad])
        parts.append(jax.tree.map(lambda a: a[:take], s))  # noqa: B023
    return jax.tree.map(lambda *a: jnp.concatenate(a), *parts)


def rollout_program(env, act, steps: int, chunk: int = 64, on_state: bool = False):
    """The jitted batch of episodes: ``run(params, start states (B,), stop) -> dict`` of trajectories.

    Every episode steps ``act(params, obs (B, obs_size)) -> (B, action_size)`` (``on_state``: ``act(params,
    states)`` on the batched :class:`mjx_dlo.envs.EnvState`, a controller such as
    :class:`mjx_dlo.baselines.JacobianController`) until step ``steps`` or until,
    after a step, both its success metric and its max error are below ``stop``; a stopped episode is frozen
    (and commanded to stay where it is, which costs its bar next to nothing to settle). The bars settle with
    ``env.step_batch`` (Newton iterations packed into chunks of ``chunk``, :func:`mjx_dlo.sim.move_tcp_batch`).
    What is recorded is described in :class:`Episodes`; ``stop`` (B,) is the step each episode stopped at.
    """
    batched = hasattr(env, "step_batch")

    def step_all(states, actions):
        return env.step_batch(states, actions, chunk=chunk) if batched else jax.vmap(env.step)(states, actions)

    def run(params, s0, stop):
        b = s0.reward.shape[0]
        nan = jnp.full((b, steps + 1), jnp.nan, jnp.float32)
        tr = {"metric": nan.at[:, 0].set(-s0.reward), "max_error": nan.at[:, 0].set(s0.metrics["max_error"]),
              "theta": jnp.zeros((b, steps + 1, 3)).at[:, 0].set(s0.info["theta"]),
              "sim": jax.tree.map(lambda a: jnp.zeros((b, steps + 1, *a.shape[1:]), a.dtype).at[:, 0].set(a), s0.sim)}
        zero = jnp.zeros(b, jnp.float32)
        init = (jnp.int32(0), s0, tr, jnp.ones(b, bool), jnp.full(b, steps, jnp.int32), zero, zero)

        def cond(c):
            return (c[0] < steps) & jnp.any(c[3])

        def body(c):
            t, s, tr, active, stopped_at, rej, div = c
            on = lambda a: jnp.reshape(active, (b,) + (1,) * (a.ndim - 1))  # noqa: E731
            action = jnp.where(active[:, None], act(params, s if on_state else s.obs), 0.0)
            new = step_all(s, action)
            s = jax.tree.map(lambda n, o: jnp.where(on(n), n, o), new, s)
            t = t + 1
            m, e = -new.reward, new.metrics["max_error"]
            tr = {"metric": tr["metric"].at[:, t].set(jnp.where(active, m, jnp.nan)),
                  "max_error": tr["max_error"].at[:, t].set(jnp.where(active, e, jnp.nan)),
                  "theta": tr["theta"].at[:, t].set(s.info["theta"]),
                  "sim": jax.tree.map(lambda a, x: a.at[:, t].set(x), tr["sim"], s.sim)}
            rej = rej + jnp.where(active, new.metrics["rejected"], 0.0)
            div = div + jnp.where(active, new.metrics["diverged"], 0.0)
            reached = active & (m < stop) & (e < stop)
            return t, s, tr, active & ~reached, jnp.where(reached, t, stopped_at), rej, div

        _, _, tr, _, stopped_at, rej, div = jax.lax.while_loop(cond, body, init)
        return {**tr, "stop": stopped_at, "rejected": rej, "diverged": div}

    return cached(env, ("rollout", act_key(act), int(steps), int(chunk), bool(on_state)), lambda: jax.jit(run))


def _batches(n: int, batch: int):
    """(padded row indices (B,), rows taken) over range(n) in batches of ``batch`` (the last one padded, so one
    compiled program serves all)."""
    batch = max(1, min(int(batch), n))
    for i in range(0, n, batch):
        yield np.minimum(np.arange(i, i + batch), n - 1), min(batch, n - i)


def zeta_norm(theta: np.ndarray, zeta: np.ndarray) -> np.ndarray:
    """(N,) norm ||theta - zeta||, rad, between gripper angles (N, 3) and the goals' zeta (N, 2) (z angle 0): the
    "zeta error" of an episode's start (Agent_o's error when chaining MultiAC6)."""
    z = np.concatenate([np.asarray(zeta, np.float64), np.zeros((len(zeta), 1))], axis=1)
    return np.linalg.norm(np.asarray(theta, np.float64) - z, axis=1)


def run_episodes(
    env,
    act,
    params,
    indices,
    *,
    steps: int = 30,
    stop: float = 0.0,
    theta: np.ndarray | None = None,
    batch: int = 256,
    chunk: int = 64,
    keep=(),
    on_state: bool = False,
    progress: bool = False,
    desc: str = "episodes",
) -> Episodes:
    """Run ``act(params, obs)`` (deterministic) once on each goal ``indices`` (N,) of ``env`` for up to ``steps``.

    Args:
      env: an :class:`mjx_dlo.envs.Env` (``reset_to``, ``step``, ``step_batch``).
      act: ``act(params, obs (B, obs_size)) -> (B, action_size)``, e.g. ``policy.networks.act``; params: its
        parameters.
      stop: an episode stops stepping once its success metric and max error are both below this (m; rad in
        orientation mode); 0 runs every episode ``steps`` steps.
      theta: (N, 3) start angles, rad (MultiAC6 chaining: ``env.reset_to(i, theta=..., start=...)`` with the bar
        settled with the gripper turned to them, :func:`start_states`); None: the mode's own start.
      batch: episodes per jitted call.  chunk: bars settled at once (``env.step_batch``).
      keep: goal indices whose simulator states to return.
      on_state: ``act(params, states)`` reads the batched environment states instead of the observations.
      progress: show a tqdm bar.
    """
    from tqdm import tqdm

    indices = np.asarray(indices, np.int32).reshape(-1)
    n = len(indices)
    if n == 0:
        raise ValueError("no goals to run")
    run = rollout_program(env, act, int(steps), int(chunk), on_state)
    reset = reset_program(env, theta is not None)
    keep = {int(k) for k in keep}
    out: dict = {k: [] for k in ("metric", "max_error", "theta", "rejected", "diverged")}
    states = {}
    with tqdm(total=n, desc=desc, unit="ep", disable=not progress, dynamic_ncols=True) as bar:
        for rows, take in _batches(n, batch):
            idx = jnp.asarray(indices[rows])
            if theta is not None:
                th = jnp.asarray(theta[rows], jnp.float64)
                s0 = reset(idx, th, start_states(env, theta[rows]))
            else:
                s0 = reset(idx)
            r = jax.device_get(run(params, s0, jnp.float32(stop)))
            for k in out:
                out[k].append(np.asarray(r[k])[:take])
            for j in range(take):
                g = int(indices[rows[j]])
                if g in keep:
                    t = int(r["stop"][j])
                    states[g] = jax.tree.map(lambda a: np.asarray(a[j, : t + 1]), r["sim"])  # noqa: B023
            bar.update(take)
    cat = {k: np.concatenate(v) for k, v in out.items()}
    zeta = np.asarray(env.goals.zeta)[indices]
    ze = zeta_norm(cat["theta"][:, 0], zeta) if env.physical else None
    return Episodes(goal_index=indices, metric=cat["metric"], max_error=cat["max_error"], theta=cat["theta"],
                    rejected=cat["rejected"], diverged=cat["diverged"],
                    states=states, zeta_error=ze)
