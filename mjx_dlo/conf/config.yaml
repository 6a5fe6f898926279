# python train.py agent=position num_envs=256        (any field below can be overridden: key=value)
# Field meanings: mjx_dlo/ddpg/train.py (TrainConfig) and mjx_dlo/train.py (RunConfig). The agent group sets the
# environment mode and its episode budget; the ddpg group the update scheme (paper / authors).
defaults:
  - run_schema
  - _self_
  - agent: position
  - ddpg: paper
  - budget: paper        # budget=fast: the same 0.96 M transitions in 240 environments (mjx_dlo/conf/budget/fast.yaml)
  - override hydra/job_logging: none
  - override hydra/hydra_logging: none

# environment
reward: max              # max, mean, sum, dtw
mesh: paper              # the bar's mesh: paper, fine, converged, authors, or NxL (sim.load(mesh=...))
attachment: top          # how the gripper holds the bar: top (its top layer) or authors (their three nodes)
goals: null              # goal set (seen, unseen, large, val, *_flat) or an .npz file; null: seen
box: null                # pose box: zeta, flat, union; null: the goal's zeta box (ac3 / ac6: union, flat on *_flat)
n_per_zeta: 125          # goal-set size per orientation (x 8); generated and cached on first use
delta: null              # success threshold, m (rad for orientation); null: 0.05 m / 3 degrees
episode_length: null     # control steps per episode; null: 300 (100 for orientation)
# run
num_envs: 32             # batched environments sharing one actor and one critic
episodes: 100            # episodes per environment
minutes: null            # wall-clock budget of the training loop; when spent: checkpoint and stop (resume=true goes on)
seed: 0
# DDPG
batch_size: 128
updates_per_step: 1      # gradient updates per vector step (num_envs transitions)
buffer_size: 50000       # replay capacity, transitions
# bookkeeping
log_every: 10            # vector steps per jitted chunk / progress update
checkpoint_every: 10     # episodes between checkpoints (and one at the end)
out: null                # run folder; null: outputs/<agent>/<date-time>-s<seed> (resume: the newest one)
resume: false            # continue the run in `out` (or the newest of outputs/<agent>) from its last checkpoint

hydra:
  job:
    chdir: false         # keep the working directory; outputs go to `out`
  run:
    dir: .
  output_subdir: null    # the run folder gets config.yaml from train.py instead of .hydra/
