# @package _global_
# AC6: single agent, 6-D action (translation and gripper rotation), 36-D observation, zeta = 0 goal sets.
mode: ac6
episodes: 100
episode_length: 300
env_chunk: 64            # step the bars 64 at a time (1.3x faster on a CPU at 256 envs; ignored across devices)
