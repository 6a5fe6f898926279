# @package _global_
# AC3: single agent, 3-D translation, gripper pointing down, the zeta = 0 goal sets (seen_flat).
mode: ac3
episodes: 100
episode_length: 300
env_chunk: 64            # settle the bars in packed chunks of 64 (Env.step_batch: 1.5x at 256 envs on a CPU; not across devices)
