# @package _global_
# The paper's budget: the agent group's episodes and episode length (Agent_p: 100 x 300 steps per environment),
# one update per vector step. Nothing to override.
