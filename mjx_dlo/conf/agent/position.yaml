# @package _global_
# Agent_p (MultiAC6's position agent): 3-D TCP translation, gripper pre-oriented to the goal's zeta,
# 30-D observation, 300-step episodes; the paper: 100 episodes per worker.
mode: position
episodes: 100
episode_length: 300
env_chunk: 64            # settle the bars in packed chunks of 64 (Env.step_batch: 1.5x at 256 envs on a CPU; not across devices)
