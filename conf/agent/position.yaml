# @package _global_
# Agent_p (MultiAC6's position agent): 3-D TCP translation, gripper pre-oriented to the goal's zeta,
# 30-D observation, 300-step episodes; the paper: 100 episodes per worker.
mode: position
episodes: 100
episode_length: 300
env_chunk: 64            # step the bars 64 at a time (1.3x faster on a CPU at 256 envs; ignored across devices)
