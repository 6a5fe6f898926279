"""DDPG in pure JAX: networks (flax), losses and Adam (optax), OU noise and a replay buffer in JAX arrays.

    from mjx_dlo import ddpg
    nets = ddpg.make_networks(obs_size, action_size)             # the paper's 3 x 256 ReLU actor and critic
    learner = ddpg.init_learner(nets, key, actor_opt, critic_opt)
    update = ddpg.make_update(nets, actor_opt, critic_opt, gamma=0.99, tau=0.01)
    act = ddpg.load_policy("outputs/position/run")             # a saved actor as a jitted act(obs)

Modules: :mod:`~mjx_dlo.ddpg.networks`, :mod:`~mjx_dlo.ddpg.losses`, :mod:`~mjx_dlo.ddpg.replay`,
:mod:`~mjx_dlo.ddpg.noise`, :mod:`~mjx_dlo.ddpg.checkpoint`; the batched training program,
:mod:`~mjx_dlo.ddpg.train` (its Hydra CLI: :mod:`mjx_dlo.train`).
"""

from mjx_dlo.ddpg import checkpoint, losses, networks, noise, replay
from mjx_dlo.ddpg.checkpoint import CheckpointError, Policy, load_policy
from mjx_dlo.ddpg.losses import LearnerState, init_learner, make_losses, make_update, soft_update
from mjx_dlo.ddpg.networks import HIDDEN, Networks, make_networks
from mjx_dlo.ddpg.noise import OUParams

__all__ = ["checkpoint", "losses", "networks", "noise", "replay", "CheckpointError", "Policy", "load_policy",
           "LearnerState", "init_learner", "make_losses", "make_update", "soft_update", "HIDDEN", "Networks",
           "make_networks", "OUParams"]
