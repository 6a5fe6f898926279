# @package _global_
# Agent_o: no bar physics. Observation 18 = [gripper angles 3, goal zeta 3, goal points 12]; the action turns
# the gripper (0.045 rad per step and axis), success within 3 degrees. Trains in seconds once the goal set is
# cached (the first run generates the 1000-goal seen set, shared with agent=position).
mode: orientation
episodes: 60             # the paper's 60 episodes of 100 steps per worker (32 x 60 x 100 = 192,000 transitions)
episode_length: 100
num_envs: 32
eval: true               # at the end, the deterministic policy on every goal once
