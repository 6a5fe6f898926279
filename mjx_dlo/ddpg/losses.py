"""DDPG's losses and its update step, pure functions of the learner state and a batch.

    losses = make_losses(nets, gamma=0.99)
    learner = init_learner(nets, key, actor_opt, critic_opt)
    update = make_update(nets, actor_opt, critic_opt, gamma=0.99, tau=0.01)
    learner, metrics = update(learner, batch)        # batch: dict of (workers, batch_size, ...)

Critic: y = r + gamma (1 - done) Q'(s', mu'(s')) with the target networks, loss = mean (Q(s, a) - y)^2.
Actor: loss = -mean Q(s, mu(s)). Both gradients are taken at the parameters before the update (the authors'
order), each network takes one Adam step, then the targets move by tau: theta' <- tau theta + (1 - tau) theta'.
``done`` masks bootstrapping (the paper's goal reached); a time-limit truncation must not be stored as done.

A batch has a leading workers axis W. Each worker's loss is its batch mean; ``reduce="sum"`` adds the workers'
losses (the authors' MPI all-reduce SUM of gradients over 32 ranks), ``reduce="mean"`` averages them.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax
from flax import struct

from mjx_dlo.ddpg.networks import Networks

REDUCE = ("mean", "sum")


@struct.dataclass
class LearnerState:
    """Attributes:
      actor, critic: parameters.  target_actor, target_critic: their slowly tracking copies.
      actor_opt, critic_opt: optax (Adam) states.  updates: () int32 gradient updates done.
    """

    actor: dict
    critic: dict
    target_actor: dict
    target_critic: dict
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    updates: jax.Array


def init_learner(nets: Networks, key: jax.Array, actor_opt: optax.GradientTransformation,
                 critic_opt: optax.GradientTransformation) -> LearnerState:
    """Fresh networks; targets start equal to them."""
    actor, critic = nets.init(key)
    copy = lambda t: jax.tree.map(jnp.copy, t)  # noqa: E731  (distinct buffers: the state may be donated)
    return LearnerState(actor=actor, critic=critic, target_actor=copy(actor), target_critic=copy(critic),
                        actor_opt=actor_opt.init(actor), critic_opt=critic_opt.init(critic), updates=jnp.int32(0))


def make_losses(nets: Networks, gamma: float = 0.99, reduce: str = "mean"):
    """(critic_loss, actor_loss), pure closures over the networks.

    critic_loss(critic, target_actor, target_critic, batch) -> (loss, q_mean);
    actor_loss(actor, critic, batch) -> loss. ``batch``: obs, action, reward, next_obs, done; (W, B, ...).
    """
    if reduce not in REDUCE:
        raise ValueError(f"unknown gradient reduction {reduce!r}; choose from {REDUCE}")
    over_workers = jnp.sum if reduce == "sum" else jnp.mean

    def critic_loss(critic, target_actor, target_critic, batch):
        next_q = nets.q(target_critic, batch["next_obs"], nets.act(target_actor, batch["next_obs"]))
        y = batch["reward"] + gamma * (1.0 - batch["done"]) * next_q
        q = nets.q(critic, batch["obs"], batch["action"])
        per_worker = jnp.mean((q - jax.lax.stop_gradient(y)) ** 2, axis=-1)
        return over_workers(per_worker), jnp.mean(q)

    def actor_loss(actor, critic, batch):
        q = nets.q(critic, batch["obs"], nets.act(actor, batch["obs"]))
        return over_workers(-jnp.mean(q, axis=-1))

    return critic_loss, actor_loss


def soft_update(target, online, tau: float):
    """tau * online + (1 - tau) * target, leaf by leaf."""
    return jax.tree.map(lambda t, o: (tau * o + (1.0 - tau) * t).astype(t.dtype), target, online)


def make_update(nets: Networks, actor_opt: optax.GradientTransformation, critic_opt: optax.GradientTransformation,
                *, gamma: float = 0.99, tau: float = 0.01, reduce: str = "mean"):
    """update(learner, batch) -> (learner, metrics): one DDPG gradient step of both networks."""
    critic_loss, actor_loss = make_losses(nets, gamma, reduce)

    def update(s: LearnerState, batch: dict):
        (c_loss, q_mean), c_grad = jax.value_and_grad(critic_loss, has_aux=True)(
            s.critic, s.target_actor, s.target_critic, batch)
        a_loss, a_grad = jax.value_and_grad(actor_loss)(s.actor, s.critic, batch)
        c_upd, critic_opt_state = critic_opt.update(c_grad, s.critic_opt, s.critic)
        a_upd, actor_opt_state = actor_opt.update(a_grad, s.actor_opt, s.actor)
        critic = optax.apply_updates(s.critic, c_upd)
        actor = optax.apply_updates(s.actor, a_upd)
        new = LearnerState(actor=actor, critic=critic, target_actor=soft_update(s.target_actor, actor, tau),
                           target_critic=soft_update(s.target_critic, critic, tau), actor_opt=actor_opt_state,
                           critic_opt=critic_opt_state, updates=s.updates + 1)
        return new, {"critic_loss": c_loss, "actor_loss": a_loss, "q": q_mean}

    return update
