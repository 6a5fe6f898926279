# @package _global_
# One shared actor and critic: every vector step adds num_envs transitions, then updates_per_step Adam steps
# on batch_size transitions drawn uniformly from the shared buffer (the paper's hyper-parameters).
workers: 1
grad_reduce: mean
actor_lr: 1.0e-4
critic_lr: 1.0e-3
gamma: 0.99
tau: 0.01
ou_theta: 0.15
ou_sigma: 0.3
