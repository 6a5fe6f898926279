"""The evaluation with MuJoCo's C engine stepping the bar (sim-to-sim transfer of JAX-trained policies).

The episode is the environment's own: the observation (:meth:`mjx_dlo.env.Env.observe`), the command an action
makes (:meth:`mjx_dlo.env.Env.command`), the success metric and errors (:meth:`mjx_dlo.env.Env.errors`) are
the methods the environment's own step uses; only the control step is MuJoCo's
(:meth:`mjx_dlo.mujoco_backend.MujocoBackend.move_tcp_batch`: the arm follows the joint path, the bar settles
dynamically until still). Episode starts are made on MuJoCo too: the arm at home, the gripper turned to the
start angles (the goal's zeta, or Agent_o's output), the bar settled.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mjx_dlo import boxes, robot, scene, sim
from mjx_dlo import env as env_lib
from mjx_dlo.evaluate.episodes import Episodes, _batches, cached, reset_program, zeta_norm


def _helpers(env) -> dict:
    """Jitted, vmapped pieces of the environment's step over a batch (cached per environment)."""
    return cached(env, "mujoco", lambda: _make_helpers(env))


def _make_helpers(env) -> dict:
    model = env.model
    return {
        "features": jax.jit(jax.vmap(lambda x: scene.feature_points(model, x))),
        "tcp": jax.jit(jax.vmap(lambda q: robot.tcp_pose(model.arm, q)[0])),
        "observe": jax.jit(jax.vmap(env.observe)),
        "errors": jax.jit(jax.vmap(env.errors)),
        "command": jax.jit(jax.vmap(lambda p, th, a, si: env.command(p, th, env_lib.clean_action(a), si))),
        "quat": jax.jit(jax.vmap(boxes.tcp_quat)),
    }


def start_states(ref, theta: np.ndarray) -> list:
    """MuJoCo episode starts for start angles theta (n, 3) rad: home, gripper turned, settled (equal angles
    share one settle)."""
    home = ref.init()
    pos = np.asarray(sim.init(ref.model).tcp_pos)
    key = np.round(np.asarray(theta, np.float64), 9)
    uniq, inv = np.unique(key, axis=0, return_inverse=True)
    quats = np.asarray(jax.vmap(boxes.tcp_quat)(jnp.asarray(uniq)))
    made = ref.move_tcp_batch([home] * len(uniq), np.repeat(pos[None], len(uniq), 0), quats)
    return [made[i] for i in np.asarray(inv).reshape(-1)]


def run_episodes_mujoco(
    env,
    ref,
    act,
    params,
    indices,
    *,
    steps: int = 30,
    stop: float = 0.0,
    theta: np.ndarray | None = None,
    batch: int = 64,
    progress: bool = False,
    desc: str = "episodes (MuJoCo)",
) -> Episodes:
    """:func:`mjx_dlo.evaluate.episodes.run_episodes` with MuJoCo's C engine doing the control steps.

    Args:
      env: a ``position``, ``ac3`` or ``ac6`` environment (its goals, pose boxes, reward, observation).
      ref: a :class:`mjx_dlo.mujoco_backend.MujocoBackend` on ``env.model``.
      act, params, indices, steps, stop, theta, batch: as :func:`~mjx_dlo.evaluate.episodes.run_episodes`;
        a batch's episodes are stepped on ``ref``'s threads, each until it stops.
    """
    from tqdm import tqdm

    if not env.physical:
        raise ValueError("the orientation agent has no bar physics: evaluate it with the JAX backend")
    h = _helpers(env)
    actj = jax.jit(act)
    indices = np.asarray(indices, np.int32).reshape(-1)
    n = len(indices)
    reset = reset_program(env, False)
    out: dict = {k: [] for k in ("metric", "max_error", "theta", "rejected", "diverged")}
    with tqdm(total=n, desc=desc, unit="ep", disable=not progress, dynamic_ncols=True) as bar:
        for rows, take in _batches(n, batch):
            rows = rows[:take]
            info = jax.device_get(reset(jnp.asarray(indices[rows])).info)
            th = np.array(theta[rows] if theta is not None else info["theta"], np.float64)  # a writable copy
            zeta, goal, si = info["zeta"], info["goal"], info["start_index"]
            states = start_states(ref, th)
            rec = {"metric": np.full((take, steps + 1), np.nan, np.float32),
                   "max_error": np.full((take, steps + 1), np.nan, np.float32),
                   "theta": np.zeros((take, steps + 1, 3)), "rejected": np.zeros(take, np.float32),
                   "diverged": np.zeros(take, np.float32)}

            def observe(states, tcp, prev_tcp, th, prev_th):
                x = jnp.asarray(np.stack([ref.positions(s) for s in states]))
                f = h["features"](x)
                m, e, _ = h["errors"](jnp.asarray(th), zeta, f, goal)  # noqa: B023
                return np.asarray(h["observe"](tcp, prev_tcp, jnp.asarray(th), jnp.asarray(prev_th), zeta, f,  # noqa: B023
                                               goal)), np.asarray(m), np.asarray(e)  # noqa: B023

            tcp = np.asarray(h["tcp"](jnp.asarray(np.stack([ref.arm_q(s) for s in states]))))
            obs, m, e = observe(states, tcp, tcp, th, th)
            rec["metric"][:, 0], rec["max_error"][:, 0], rec["theta"][:, 0] = m, e, th
            active = np.ones(take, bool)
            for t in range(1, steps + 1):
                a = actj(params, jnp.asarray(obs))
                target, th_new = (np.asarray(v) for v in h["command"](jnp.asarray(tcp), jnp.asarray(th), a,
                                                                       jnp.asarray(si)))
                quat = np.asarray(h["quat"](jnp.asarray(th_new)))
                live = np.flatnonzero(active)
                moved = ref.move_tcp_batch([states[i] for i in live], target[live], quat[live])
                prev_tcp, prev_th = tcp.copy(), th.copy()
                for i, s in zip(live, moved, strict=True):
                    states[i] = s
                    rejected = bool(s.rejected)
                    rec["rejected"][i] += rejected and s.reason != len(robot.REASONS)
                    rec["diverged"][i] += rejected and s.reason == len(robot.REASONS)
                    if not rejected:
                        th[i] = th_new[i]
                tcp = np.asarray(h["tcp"](jnp.asarray(np.stack([ref.arm_q(s) for s in states]))))
                obs, m, e = observe(states, tcp, prev_tcp, th, prev_th)
                rec["metric"][live, t], rec["max_error"][live, t], rec["theta"][live, t] = m[live], e[live], th[live]
                active[live] = ~((m[live] < stop) & (e[live] < stop))
                if not active.any():
                    break
            for k in out:
                out[k].append(rec[k])
            bar.update(take)
    cat = {k: np.concatenate(v) for k, v in out.items()}
    zeta_all = np.asarray(env.goals.zeta)[indices]
    return Episodes(goal_index=indices, metric=cat["metric"], max_error=cat["max_error"], theta=cat["theta"],
                    rejected=cat["rejected"], diverged=cat["diverged"], zeta_error=zeta_norm(cat["theta"][:, 0],
                                                                                             zeta_all))
