# @package _global_
# The measured 30-minute recipe for the bar agents (position, ac3, ac6) on a 2-core CPU: 256 environments,
# 100-step episodes (three times the goals of 300-step ones in the same time), 32 updates of 128 per vector
# step (16 samples per transition), stopped by the wall clock. With it Agent_p reached 0.960 / 0.916 of the
# large-unseen goals within 5 / 3 cm as MultiAC6 (benchmarks/RESULTS.md, "Training-budget sweep").
num_envs: 256
episode_length: 100
episodes: 1000
updates_per_step: 32
batch_size: 128
minutes: 30
checkpoint_every: 2
