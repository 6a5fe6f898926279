# @package _global_
# AC3: single agent, 3-D translation; starts pointing down. Trained on the seen set
# (the MultiAC6 goals) in the union of the pose boxes (box: union); goals=seen_flat gives the authors' zeta = 0
# protocol (box: flat).
mode: ac3
episodes: 100
episode_length: 300
env_chunk: 64            # settle the bars in packed chunks of 64 (Env.step_batch: 1.5x at 256 envs on a CPU; not across devices)
