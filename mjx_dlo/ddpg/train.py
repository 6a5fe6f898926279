"""The batched DDPG training program: ``num_envs`` environments share one actor and one critic.

    cfg = TrainConfig(mode="orientation", num_envs=32, episodes=10)
    state, summary = train(cfg, out="outputs/orientation/run")       # checkpoints, resume=True continues
    act = mjx_dlo.ddpg.load_policy("outputs/orientation/run")

One jitted program (:func:`make_train_step`'s ``epoch``) runs a chunk of vector steps with ``jax.lax.scan``:
each step draws the actions mu(s) + OU noise (clipped to [-1, 1]), steps every environment, writes their
``num_envs`` transitions (obs, action, reward, next_obs, done) into the replay buffer, resets the environments
whose episode was truncated (a fresh goal, their OU noise back to zero), then makes ``updates_per_step``
gradient updates once the buffer holds ``start_after`` transitions. ``done`` (goal reached) masks
bootstrapping; the time limit does not (bootstrapping goes through it). The Python loop around it only
reports progress, checkpoints and handles Ctrl-C.

The paper's 32 MPI workers are ``num_envs`` batched environments. ``workers=32, grad_reduce="sum"`` (with
``num_envs=32`` and ``buffer_size=32 * 50_000``) is the authors' scheme: each worker samples ``batch_size``
transitions from its own environments' share of the buffer and the workers' gradients are summed.

With several devices (``devices``), the environments, their buffer columns and the update batch are sharded
across them with ``jax.sharding`` (one mesh axis ``data``); the parameters are replicated. The same seed gives
the same numbers on one device or several, up to the order of floating-point sums. ``epoch`` is pure, so
``jax.jit(jax.vmap(epoch))`` trains several seeds at once.
"""

from __future__ import annotations

import dataclasses
import json
import math
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from mjx_dlo.ddpg import checkpoint as ckpt
from mjx_dlo.ddpg import noise as ou
from mjx_dlo.ddpg import replay
from mjx_dlo.ddpg.losses import REDUCE, LearnerState, init_learner, make_update
from mjx_dlo.ddpg.networks import HIDDEN, Networks, make_networks
from mjx_dlo.version import SIM_VERSION

MODES = ("position", "orientation", "ac3", "ac6")
#: Config fields that may change between a checkpoint and its resumed run (they do not change the numbers).
RESUMABLE = ("episodes", "log_every", "checkpoint_every", "keep_checkpoints", "eval", "devices", "goal_folder",
             "minutes")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Everything that defines a training run (the Hydra CLI's schema; defaults are the paper's)."""

    mode: str = "position"  # environment / agent: position (Agent_p), orientation (Agent_o), ac3, ac6
    reward: str = "max"  # reward metric: max, mean, sum, dtw (mjx_dlo.envs.rewards)
    mesh: str = "paper"  # the bar's mesh (sim.load(mesh=...)): paper, fine, converged, authors, or NxL
    attachment: str = "top"  # how the gripper holds the bar: top (its top layer) or authors (their three nodes)
    goals: str | None = None  # goal set name or .npz path; None: seen
    box: str | None = None  # pose-box rule (mjx_dlo.envs.workspace.BOX_RULES); None: the mode's default (mjx_dlo.make)
    n_per_zeta: int = 125  # goal-set size per orientation when the set is generated (8 orientations)
    goal_folder: str | None = None  # where goal sets are cached; None: $MJX_DLO_CACHE/goals
    delta: float | None = None  # success threshold; None: 0.05 m (3 degrees in orientation mode)
    one_shot: bool = False  # orientation mode: the authors' variant (gripper angles = action)
    episode_length: int | None = None  # control steps per episode; None: 300 (100 in orientation mode)
    episodes: int = 100  # episodes per environment (the paper: 100 for Agent_p, 60 for Agent_o, per worker)
    num_envs: int = 32  # batched environments sharing one actor and critic (the paper: 32 MPI workers)
    seed: int = 0  # root seed of networks, exploration, replay sampling and goal draws
    hidden: tuple[int, ...] = HIDDEN  # hidden layer widths of actor and critic
    actor_lr: float = 1e-4  # Adam learning rate of the actor
    critic_lr: float = 1e-3  # Adam learning rate of the critic
    gamma: float = 0.99  # discount
    tau: float = 0.01  # soft target update rate, every gradient update
    batch_size: int = 128  # transitions per gradient update (per worker)
    buffer_size: int = 50_000  # replay capacity in transitions (rounded down to a multiple of num_envs)
    updates_per_step: int = 1  # gradient updates per vector step (one vector step = num_envs transitions)
    workers: int = 1  # update batch = workers groups of batch_size, each from its own environments' buffer
    grad_reduce: str = "mean"  # combine the workers' losses: mean, or sum (the authors' MPI all-reduce)
    start_after: int | None = None  # transitions stored before updates start; None: batch_size * workers
    ou_theta: float = 0.15  # Ornstein-Uhlenbeck mean reversion
    ou_sigma: float = 0.3  # Ornstein-Uhlenbeck diffusion
    ou_dt: float = 1.0  # Ornstein-Uhlenbeck time step (1: the authors' code)
    log_every: int = 10  # vector steps per jitted chunk and progress report (a divisor of episode_length is used)
    checkpoint_every: int = 10  # episodes between checkpoints (0: only at the end)
    keep_checkpoints: int = 3  # newest checkpoints kept (0: all)
    env_chunk: int | None = None  # settle the envs' bars in packed chunks of this many (Env.step_batch; one
    #                               device); None: one vmap over all. Same numbers, faster on a CPU.
    devices: int | None = None  # devices to shard across; None: all local devices
    eval: bool = False  # after training, run the deterministic policy once on every goal
    minutes: float | None = None  # wall-clock budget of the training loop (compiling excluded): when it is spent
    #                               this invocation saves a checkpoint and stops (resume=true continues)

    def __post_init__(self):
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        positive = ("n_per_zeta", "episodes", "num_envs", "batch_size", "buffer_size", "updates_per_step",
                    "workers", "log_every")
        for name in positive:
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if self.grad_reduce not in REDUCE:
            raise ValueError(f"grad_reduce must be one of {REDUCE}, got {self.grad_reduce!r}")
        if self.num_envs % self.workers:
            raise ValueError(f"num_envs ({self.num_envs}) must be a multiple of workers ({self.workers})")
        if not 0.0 < self.tau <= 1.0 or not 0.0 <= self.gamma <= 1.0:
            raise ValueError(f"need 0 < tau <= 1 and 0 <= gamma <= 1, got tau {self.tau}, gamma {self.gamma}")
        from mjx_dlo.sim.scene import ATTACHMENTS, mesh_overrides

        mesh_overrides(self.mesh)  # a ValueError naming the meshes
        if self.attachment not in ATTACHMENTS:
            raise ValueError(f"attachment must be one of {ATTACHMENTS}, got {self.attachment!r}")

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["hidden"] = list(self.hidden)
        return d


@struct.dataclass
class TrainingState:
    """Everything that changes during training (a pytree; checkpointed whole).

    Attributes:
      learner: networks, targets, Adam states, update counter (:class:`mjx_dlo.ddpg.LearnerState`).
      buffer: the replay buffer (:class:`mjx_dlo.ddpg.replay.ReplayState`).
      noise: (num_envs, action_size) float32 OU processes.  env_state: the batched environment state.
      key: the root PRNG key, split at every step.  steps: () int32 vector steps taken.
      episodes: () int32 episodes finished, over all environments.
      ep_return: (num_envs,) float32 return so far of each running episode.
      ep_reached: (num_envs,) bool whether each running episode has reached its goal (done) yet.
    """

    learner: LearnerState
    buffer: replay.ReplayState
    noise: jax.Array
    env_state: Any
    key: jax.Array
    steps: jax.Array
    episodes: jax.Array
    ep_return: jax.Array
    ep_reached: jax.Array


def make_env(cfg: TrainConfig, model=None, progress: bool = True):
    """The environment of ``cfg`` (:func:`mjx_dlo.make`) on ``model`` (default the scene of ``cfg.mesh`` and
    ``cfg.attachment``)."""
    from mjx_dlo import sim
    from mjx_dlo.envs import make

    if cfg.mode not in MODES:
        raise ValueError(f"unknown agent {cfg.mode!r}; choose from {MODES}")
    if model is None:
        model = sim.load(mesh=cfg.mesh, attachment=cfg.attachment)
    return make(cfg.mode, reward=cfg.reward, goals=cfg.goals, delta=cfg.delta, episode_length=cfg.episode_length,
                one_shot=cfg.one_shot, model=model, n_per_zeta=cfg.n_per_zeta, goal_folder=cfg.goal_folder,
                progress=progress, box=cfg.box)


def chunk_length(episode_length: int, log_every: int) -> int:
    """Vector steps per jitted chunk: the largest divisor of ``episode_length`` not above ``log_every``, so
    that episodes (and checkpoints) end on chunk boundaries and one program is compiled."""
    return max(d for d in range(1, min(log_every, episode_length) + 1) if episode_length % d == 0)


def _mean(x) -> jax.Array:
    return jnp.mean(jnp.asarray(x, jnp.float32))


@dataclasses.dataclass(frozen=True)
class Program:
    """The pure functions of a training run. ``init(key) -> TrainingState``; ``epoch(state) -> (state,
    metrics)`` runs ``chunk`` vector steps; ``shardings(mesh, state)`` is the state's placement on a device mesh
    (environments, their buffer columns and OU noise split along axis ``data``, the rest replicated).
    ``jax.jit(jax.vmap(epoch))`` on ``jax.vmap(init)(keys)`` trains one run per key."""

    networks: Networks
    init: Callable
    epoch: Callable
    chunk: int
    shardings: Callable


def make_train_step(env, cfg: TrainConfig, chunk: int | None = None, mesh: Mesh | None = None) -> Program:
    """Build the training program of ``cfg`` on ``env`` (anything with ``reset(key)``, ``step(state, action)``,
    ``observation_size``, ``action_size``, ``episode_length``; states with ``obs``, ``reward``, ``done``,
    ``truncated`` and a ``metrics`` dict of scalars). ``chunk``: vector steps per ``epoch`` (default
    :func:`chunk_length`). ``mesh``: a 1-D device mesh with axis ``data`` to shard the update batch over."""
    E, A = cfg.num_envs, env.action_size
    chunk = chunk or chunk_length(env.episode_length, cfg.log_every)
    nets = make_networks(env.observation_size, A, cfg.hidden)
    actor_opt, critic_opt = optax.adam(cfg.actor_lr), optax.adam(cfg.critic_lr)
    update = make_update(nets, actor_opt, critic_opt, gamma=cfg.gamma, tau=cfg.tau, reduce=cfg.grad_reduce)
    oup = ou.OUParams(theta=cfg.ou_theta, sigma=cfg.ou_sigma, dt=cfg.ou_dt)
    start_after = cfg.start_after if cfg.start_after is not None else cfg.batch_size * cfg.workers
    start_after = min(int(start_after), 2**31 - 1)  # compared with an int32 count (a larger value: never)
    vreset, vstep = jax.vmap(env.reset), jax.vmap(env.step)
    if cfg.env_chunk is not None and hasattr(env, "step_batch"):
        # The settling environments' Newton iterations are packed into chunks (env.step_batch), on each device
        # for its own share of the environments.
        many = mesh if mesh is not None and mesh.size > 1 else None

        def vstep(states, actions):
            return env.step_batch(states, actions, chunk=cfg.env_chunk, mesh=many)
    f32 = jnp.float32
    batch_sharding = None
    if mesh is not None and cfg.batch_size % mesh.size == 0:
        batch_sharding = NamedSharding(mesh, P(None, "data"))

    def init(key: jax.Array) -> TrainingState:
        k_net, k_env, key = jax.random.split(key, 3)
        env_state = vreset(jax.random.split(k_env, E))
        example = {"obs": jnp.zeros(env.observation_size, f32), "action": jnp.zeros(A, f32),
                   "reward": jnp.zeros((), f32), "next_obs": jnp.zeros(env.observation_size, f32),
                   "done": jnp.zeros((), f32)}
        return TrainingState(
            learner=init_learner(nets, k_net, actor_opt, critic_opt),
            buffer=replay.init(cfg.buffer_size, E, example),
            noise=ou.init((E, A), oup),
            env_state=env_state,
            key=key,
            steps=jnp.int32(0),
            episodes=jnp.int32(0),
            ep_return=jnp.zeros(E, f32),
            ep_reached=jnp.zeros(E, bool),
        )

    def updates(learner: LearnerState, buffer: replay.ReplayState, key: jax.Array):
        def one(learner, k):
            batch = replay.sample(buffer, k, cfg.batch_size, cfg.workers)
            if batch_sharding is not None:
                batch = jax.lax.with_sharding_constraint(batch, jax.tree.map(lambda _: batch_sharding, batch))
            return update(learner, batch)

        learner, m = jax.lax.scan(one, learner, jax.random.split(key, cfg.updates_per_step))
        return learner, jax.tree.map(jnp.mean, m)

    def no_updates(learner, buffer, key):
        return learner, {"critic_loss": f32(0), "actor_loss": f32(0), "q": f32(0)}

    def step(ts: TrainingState, _):
        key, k_noise, k_reset, k_update = jax.random.split(ts.key, 4)
        obs = ts.env_state.obs
        noise = ou.step(k_noise, ts.noise, oup)
        action = jnp.clip(nets.act(ts.learner.actor, obs) + noise, -1.0, 1.0)
        nxt = vstep(ts.env_state, action)
        reward = jnp.asarray(nxt.reward, f32)
        buffer = replay.insert(ts.buffer, {"obs": obs, "action": action, "reward": reward,
                                           "next_obs": jnp.asarray(nxt.obs, f32), "done": nxt.done.astype(f32)})
        ep_return, reached, trunc = ts.ep_return + reward, ts.ep_reached | nxt.done, nxt.truncated
        fresh = jax.lax.cond(jnp.any(trunc), lambda: vreset(jax.random.split(k_reset, E)), lambda: nxt)
        env_state = jax.tree.map(lambda f, s: jnp.where(jnp.reshape(trunc, (E,) + (1,) * (s.ndim - 1)), f, s),
                                 fresh, nxt)
        can = buffer.size() >= start_after
        learner, um = jax.lax.cond(can, updates, no_updates, ts.learner, buffer, k_update)
        n_done = jnp.sum(trunc.astype(f32))
        metrics = {
            "reward": _mean(reward),
            **{k: _mean(v) for k, v in nxt.metrics.items()},
            **{k: v * can for k, v in um.items()},
            "updating": can.astype(f32),
            # sums over the episodes that ended at this step
            "ep_count": n_done,
            "ep_return_sum": jnp.sum(jnp.where(trunc, ep_return, 0.0)),
            "ep_success_sum": jnp.sum((trunc & reached).astype(f32)),
            "ep_final_error_sum": jnp.sum(jnp.where(trunc, nxt.metrics["max_error"], 0.0))
            if "max_error" in nxt.metrics else f32(0),
        }
        new = TrainingState(learner=learner, buffer=buffer, noise=ou.reset(noise, trunc, oup), env_state=env_state,
                            key=key, steps=ts.steps + 1, episodes=ts.episodes + jnp.sum(trunc, dtype=jnp.int32),
                            ep_return=jnp.where(trunc, 0.0, ep_return), ep_reached=reached & ~trunc)
        return new, metrics

    def epoch(ts: TrainingState):
        ts, m = jax.lax.scan(step, ts, None, length=chunk)
        n_upd = jnp.sum(m["updating"])
        out = {k: jnp.mean(v) for k, v in m.items() if not k.startswith("ep_") and k not in ("critic_loss",
                                                                                              "actor_loss", "q")}
        for k in ("critic_loss", "actor_loss", "q"):
            out[k] = jnp.sum(m[k]) / jnp.maximum(n_upd, 1.0)
        n_ep = jnp.sum(m["ep_count"])
        out["episodes_ended"] = n_ep
        out["episode_return"] = jnp.sum(m["ep_return_sum"]) / jnp.maximum(n_ep, 1.0)
        out["episode_success"] = jnp.sum(m["ep_success_sum"]) / jnp.maximum(n_ep, 1.0)
        out["episode_final_error"] = jnp.sum(m["ep_final_error_sum"]) / jnp.maximum(n_ep, 1.0)
        return ts, out

    def shardings(mesh: Mesh, state: TrainingState) -> TrainingState:
        rep, by_env = NamedSharding(mesh, P()), NamedSharding(mesh, P("data"))
        buf = NamedSharding(mesh, P(None, "data"))
        return TrainingState(
            learner=jax.tree.map(lambda _: rep, state.learner),
            buffer=replay.ReplayState(data=jax.tree.map(lambda _: buf, state.buffer.data), insert=rep, rows=rep),
            noise=by_env, env_state=jax.tree.map(lambda _: by_env, state.env_state), key=rep, steps=rep,
            episodes=rep, ep_return=by_env, ep_reached=by_env)

    return Program(networks=nets, init=init, epoch=epoch, chunk=chunk, shardings=shardings)


# --------------------------------------------------------------------------- evaluation


def evaluate(env, act: Callable, *, steps: int | None = None, batch: int = 1024) -> dict:
    """Run the deterministic policy ``act(obs)`` once on every goal of ``env`` (``env.reset_to``) for
    ``steps`` control steps (default the episode length), stopping each episode at the first step after which
    it is ``done`` (the paper's test; :func:`mjx_dlo.evaluate.run_episodes`). Returns success_rate, mean_error
    and std_error (``max_error`` at the stop), min_error, n."""
    from mjx_dlo.evaluate import episodes, metrics

    ep = episodes.run_episodes(env, lambda _, obs: act(obs), None, np.arange(len(env.goals)),
                               steps=int(steps or env.episode_length), stop=env.delta, batch=batch)
    final, success, _ = ep.outcome(env.delta, "reward")
    s = metrics.summarize(final, success, scale=1.0)
    return {"success_rate": s["sr"], "mean_error": s["ae"], "std_error": s["sigma"], "min_error": s["me"],
            "n": s["n"]}


# --------------------------------------------------------------------------- the loop


def _env_meta(env) -> dict:
    return {"mode": getattr(env, "mode", type(env).__name__), "obs_size": int(env.observation_size),
            "action_size": int(env.action_size), "episode_length": int(env.episode_length)}


def _sim_meta(env) -> dict:
    """The simulator a run's environment steps: its version, scene and control-step options (none for an
    environment without a scene model)."""
    model = getattr(env, "model", None)
    if model is None:
        return {}
    return {"sim": {"version": SIM_VERSION, "scene_hash": model.scene_hash, "options": model.opt.asdict()}}


def check_resumable(meta: dict, cfg: TrainConfig, env) -> None:
    """Raise CheckpointError if checkpoint ``meta`` was made for another environment or training setup."""
    where = meta.get("path", "the checkpoint")
    mine = _env_meta(env)
    theirs = meta.get("env", {})
    for k, v in mine.items():
        if theirs.get(k) != v:
            raise ckpt.CheckpointError(f"{where} was made for {k} = {theirs.get(k)!r}, this run has {v!r}")
    old = meta.get("config", {})
    new = json.loads(json.dumps(cfg.to_dict()))
    diff = [k for k in new if k not in RESUMABLE and old.get(k) != new[k]]
    if diff:
        changes = ", ".join(f"{k}: {old.get(k)!r} -> {new[k]!r}" for k in diff)
        raise ckpt.CheckpointError(f"{where} was made with another config ({changes}); resume with the same "
                                   f"settings or start a new run in another folder")


class _Interrupt:
    """Ctrl-C sets a flag (the loop saves a checkpoint and stops after the running chunk); a second Ctrl-C
    raises KeyboardInterrupt at once."""

    def __init__(self):
        self.flag = False
        self._old = None

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGINT, self._handle)
        return self

    def _handle(self, signum, frame):
        if self.flag:
            raise KeyboardInterrupt
        self.flag = True

    def __exit__(self, *exc):
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)


def make_mesh(devices: int | None, num_envs: int) -> Mesh:
    """A 1-D mesh (axis ``data``) over the first ``devices`` local devices (default all)."""
    avail = jax.local_devices()
    n = len(avail) if devices is None else int(devices)
    if not 1 <= n <= len(avail):
        raise ValueError(f"devices = {n}, but {len(avail)} local devices are available")
    if num_envs % n:
        raise ValueError(f"num_envs ({num_envs}) must be a multiple of the number of devices ({n})")
    return Mesh(np.asarray(avail[:n]), ("data",))


def train(
    cfg: TrainConfig,
    env=None,
    *,
    out: str | Path | None = None,
    resume: bool = False,
    progress_fn: Callable[[int, dict], None] | None = None,
    log: Callable[[str], None] = print,
) -> tuple[TrainingState, dict]:
    """Train ``cfg`` (on ``env``, default :func:`make_env`) for ``cfg.episodes`` episodes per environment.

    Args:
      out: run folder: checkpoints go to ``out/checkpoints`` every ``checkpoint_every`` episodes, at the end
        and on Ctrl-C (None: no checkpoints).
      resume: continue from the newest checkpoint in ``out`` (same result as an uninterrupted run).
      progress_fn: called after every chunk with (vector steps done, metrics dict of floats).
      log: where one-line messages go.
    Returns (final state, summary dict: steps, episodes, seconds, compile_s, interrupted, checkpoint, eval).
    """
    folder = Path(out) / "checkpoints" if out is not None else None
    if resume and folder is None:
        raise ValueError("resume needs the run folder (out)")
    if not resume and folder is not None and ckpt.checkpoints(folder):
        raise ckpt.CheckpointError(f"{folder} already holds checkpoints: pass resume=true to continue that run, "
                                   f"or choose another output folder")
    env = env if env is not None else make_env(cfg)
    length = int(env.episode_length)
    total = cfg.episodes * length
    mesh = make_mesh(cfg.devices, cfg.num_envs)
    prog = make_train_step(env, cfg, mesh=mesh)
    key = jax.random.PRNGKey(cfg.seed)
    sh = prog.shardings(mesh, jax.eval_shape(prog.init, key))
    state = jax.jit(prog.init, out_shardings=sh)(key)
    meta_base = {"env": _env_meta(env), **_sim_meta(env), "networks": {"hidden": list(cfg.hidden)},
                 "config": cfg.to_dict()}

    if resume:
        found = ckpt.checkpoints(folder)
        if found:
            meta = ckpt.read_meta(found[-1])
            check_resumable({**meta, "path": str(found[-1])}, cfg, env)
            restored, meta = ckpt.restore(found[-1], state)
            state = jax.device_put(restored, sh)
            log(f"resumed from {found[-1]} (step {int(state.steps)} of {total})")
        else:
            log(f"no checkpoint in {folder}: starting from scratch")

    t0 = time.perf_counter()
    epoch = jax.jit(prog.epoch, in_shardings=(sh,),
                    out_shardings=(sh, NamedSharding(mesh, P())), donate_argnums=0)
    compiled = epoch.lower(state).compile()
    compile_s = time.perf_counter() - t0
    log(f"compiled the training program ({prog.chunk} steps x {cfg.num_envs} envs per call) in {compile_s:.1f} s")

    def save(st) -> Path | None:
        if folder is None:
            return None
        meta = {**meta_base, "steps": int(st.steps), "episodes": int(st.steps) // length,
                "updates": int(st.learner.updates)}
        return ckpt.save(folder, int(st.steps), st, st.learner.actor, meta, keep=cfg.keep_checkpoints)

    last_ckpt, interrupted, timed_out = None, False, False
    steps = int(state.steps)
    t_start = time.perf_counter()
    with _Interrupt() as stop:
        while steps < total:
            t = time.perf_counter()
            state, m = compiled(state)
            m = {k: float(v) for k, v in jax.device_get(m).items()}
            dt = time.perf_counter() - t
            steps += prog.chunk
            m.update(episode=steps / length, transitions=steps * cfg.num_envs, updates=int(state.learner.updates),
                     sps=prog.chunk * cfg.num_envs / dt, seconds=time.perf_counter() - t_start)
            if progress_fn is not None:
                progress_fn(steps, m)
            if not (math.isfinite(m["critic_loss"]) and math.isfinite(m["actor_loss"])):
                raise FloatingPointError(f"training diverged at step {steps}: critic loss {m['critic_loss']}, actor "
                                         f"loss {m['actor_loss']} (last checkpoint: {last_ckpt})")
            ep_every = cfg.checkpoint_every * length
            if cfg.minutes is not None and m["seconds"] >= 60.0 * cfg.minutes and steps < total:
                timed_out = True
                last_ckpt = save(state)
                log(f"time budget of {cfg.minutes:g} min spent at step {steps} of {total}: "
                    + (f"checkpoint {last_ckpt}" if last_ckpt else "no out folder"))
                break
            if stop.flag:
                interrupted = True
                last_ckpt = save(state)
                log(f"interrupted at step {steps}: " + (f"checkpoint {last_ckpt}" if last_ckpt else "no out folder"))
                break
            if cfg.checkpoint_every > 0 and steps % ep_every == 0 and steps < total:
                last_ckpt = save(state)
        else:
            last_ckpt = save(state) or last_ckpt
    summary = {"steps": steps, "episodes": steps / length, "seconds": time.perf_counter() - t_start,
               "compile_s": compile_s, "interrupted": interrupted, "timed_out": timed_out,
               "checkpoint": str(last_ckpt) if last_ckpt else None}
    if cfg.eval and not interrupted and hasattr(env, "reset_to"):
        params = state.learner.actor
        summary["eval"] = evaluate(env, lambda o: prog.networks.act(params, o))
    return state, summary


def run_steps(prog: Program, state: TrainingState, n_chunks: int) -> TrainingState:
    """Run ``n_chunks`` epochs without checkpoints or logs (tests, benchmarks)."""
    epoch = jax.jit(prog.epoch)
    for _ in range(n_chunks):
        state, _ = epoch(state)
    return state


def describe(cfg: TrainConfig, env) -> str:
    """One line on the run's size."""
    per = cfg.num_envs * cfg.episodes * env.episode_length
    ratio = cfg.updates_per_step * cfg.batch_size * cfg.workers / cfg.num_envs
    return (f"{getattr(env, 'mode', '?')}: {cfg.num_envs} envs x {cfg.episodes} episodes x {env.episode_length} "
            f"steps = {per:,} transitions; {cfg.updates_per_step} update(s) of {cfg.workers} x {cfg.batch_size} per "
            f"vector step ({ratio:.2f} samples drawn per transition); replay {cfg.buffer_size:,}")
