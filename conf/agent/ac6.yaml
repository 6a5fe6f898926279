# @package _global_
# AC6: single agent, 6-D action (translation and gripper rotation), 36-D observation, zeta = 0 goal sets.
mode: ac6
episodes: 100
episode_length: 300
env_chunk: 64            # settle the bars in packed chunks of 64 (Env.step_batch: 1.5x at 256 envs on a CPU; not across devices)
