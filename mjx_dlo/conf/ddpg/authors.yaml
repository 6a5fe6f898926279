# @package _global_
# The authors' MPI scheme: 32 workers, each with one environment and a 50,000-transition buffer, draw 128
# transitions each; their gradients are all-reduced by SUM and every worker takes the same Adam step.
# Here: 32 environments in 32 groups; each group samples from its own buffer columns (32 x 50,000 in all).
num_envs: 32
workers: 32
batch_size: 128
grad_reduce: sum
buffer_size: 1600000
updates_per_step: 1
