# @package _global_
# AC3: single agent, 3-D translation, gripper pointing down, the zeta = 0 goal sets (seen_flat).
mode: ac3
episodes: 100
episode_length: 300
env_chunk: 64            # step the bars 64 at a time (1.3x faster on a CPU at 256 envs; ignored across devices)
