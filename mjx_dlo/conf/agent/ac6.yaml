# @package _global_
# AC6: single agent, 6-D action (translation and gripper rotation), 36-D observation; starts pointing down. Trained on the seen set
# (the MultiAC6 goals) in the union of the pose boxes (box: union); goals=seen_flat gives the authors' zeta = 0
# protocol (box: flat).
mode: ac6
episodes: 100
episode_length: 300
env_chunk: 64            # settle the bars in packed chunks of 64 (Env.step_batch: 1.5x at 256 envs on a CPU; not across devices)
