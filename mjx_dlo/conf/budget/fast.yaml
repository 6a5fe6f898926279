# @package _global_
# The paper's transition budget on a CPU: 240 environments x 40 episodes of 100 steps = 960,000 transitions,
# the same as the paper's 32 workers x 100 episodes x 300 steps (budget=paper), with 32 updates of 128 per
# vector step (about 17 samples per stored transition). Bar agents (position, ac3, ac6) take about 25 minutes
# on a 2-core CPU. Checkpoints every 4 episodes are all kept: the validation learning curves are computed from
# them (python -m mjx_dlo.reproduce).
num_envs: 240
episode_length: 100
episodes: 40
updates_per_step: 32
batch_size: 128
checkpoint_every: 4
keep_checkpoints: 0
