"""The actor and the critic: fully connected networks in flax, float32 whatever JAX's x64 switch says.

    nets = make_networks(obs_size=30, action_size=3)          # hidden (256, 256, 256), ReLU, as the paper
    actor_params, critic_params = nets.init(key)
    a = nets.act(actor_params, obs)                           # (..., action_size) in [-1, 1] (tanh)
    q = nets.q(critic_params, obs, a)                         # (...,) one Q value (the paper's critic)

Weights and biases start as PyTorch's ``nn.Linear`` default (uniform in +-1/sqrt(fan_in)), the authors'
framework. The authors' code uses two hidden layers and a critic with ``action_size`` outputs averaged in the
loss; the paper (and the default here) three hidden layers and one Q value.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import jax
import jax.numpy as jnp
from flax import linen as nn

#: The paper's hidden layers.
HIDDEN = (256, 256, 256)


def _torch_uniform(fan_in: int):
    """PyTorch's nn.Linear default init for a layer with ``fan_in`` inputs: U(-1/sqrt(fan_in), 1/sqrt(fan_in))."""
    bound = 1.0 / float(fan_in) ** 0.5

    def init(key, shape, dtype=jnp.float32):
        return jax.random.uniform(key, shape, dtype, -bound, bound)

    return init


class MLP(nn.Module):
    """Dense layers of ``features`` with ReLU between them (none after the last); float32 throughout."""

    in_size: int
    features: Sequence[int]

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        x = jnp.asarray(x, jnp.float32)
        fan_in = self.in_size
        for i, f in enumerate(self.features):
            x = nn.Dense(f, dtype=jnp.float32, param_dtype=jnp.float32, kernel_init=_torch_uniform(fan_in),
                         bias_init=_torch_uniform(fan_in), name=f"dense_{i}")(x)
            if i < len(self.features) - 1:
                x = nn.relu(x)
            fan_in = f
        return x


@dataclasses.dataclass(frozen=True)
class Networks:
    """The actor mu(s) and the critic Q(s, a) of one agent (static: shapes and modules, no parameters).

    Attributes:
      obs_size, action_size: input and output sizes.  hidden: hidden layer widths of both networks.
      actor: obs (obs_size,) -> pre-tanh action (action_size,).  critic: concat(obs, action) -> (1,).
    """

    obs_size: int
    action_size: int
    hidden: tuple[int, ...]
    actor: nn.Module
    critic: nn.Module

    def init(self, key: jax.Array) -> tuple[dict, dict]:
        """Fresh (actor_params, critic_params), float32."""
        ka, kc = jax.random.split(key)
        actor = self.actor.init(ka, jnp.zeros((1, self.obs_size), jnp.float32))
        critic = self.critic.init(kc, jnp.zeros((1, self.obs_size + self.action_size), jnp.float32))
        return actor, critic

    def act(self, actor_params, obs: jax.Array) -> jax.Array:
        """Deterministic action mu(obs): (..., obs_size) -> (..., action_size) float32 in [-1, 1]."""
        return jnp.tanh(self.actor.apply(actor_params, obs))

    def q(self, critic_params, obs: jax.Array, action: jax.Array) -> jax.Array:
        """Q(obs, action): (..., obs_size), (..., action_size) -> (...,) float32."""
        x = jnp.concatenate([jnp.asarray(obs, jnp.float32), jnp.asarray(action, jnp.float32)], axis=-1)
        return self.critic.apply(critic_params, x)[..., 0]


def make_networks(obs_size: int, action_size: int, hidden: Sequence[int] = HIDDEN) -> Networks:
    """The paper's actor (hidden ReLU layers, tanh output) and critic (one Q value) for the given sizes."""
    hidden = tuple(int(h) for h in hidden)
    if obs_size < 1 or action_size < 1 or not hidden or min(hidden) < 1:
        raise ValueError(f"bad network sizes: obs {obs_size}, action {action_size}, hidden {hidden}")
    return Networks(
        obs_size=int(obs_size),
        action_size=int(action_size),
        hidden=hidden,
        actor=MLP(in_size=int(obs_size), features=(*hidden, int(action_size))),
        critic=MLP(in_size=int(obs_size + action_size), features=(*hidden, 1)),
    )
