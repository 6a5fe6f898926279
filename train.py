"""Train a MultiAC6 agent: ``python train.py agent=position num_envs=256`` (the same as
``python -m mjx_dlo.train ...`` or ``mjx-dlo-train ...``: the Hydra CLI of :mod:`mjx_dlo.train`)."""

from mjx_dlo.train import main

if __name__ == "__main__":
    main()
