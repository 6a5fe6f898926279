"""A model-based baseline for the shape-control task: the damped-least-squares deformation-Jacobian servo.

Each control step linearises the settled bar around its current equilibrium, with the simulator's exact
Jacobian of the feature points with respect to the TCP position (:func:`mjx_dlo.sim.feature_jacobian`, by the
implicit function theorem), and moves the TCP by the damped least-squares step toward the goal's feature points

    dp = (J^T J + lambda^2 I)^-1 J^T (F_goal - F)          J (12, 3), F (12,) m

shortened, keeping its direction, so that no axis moves more than the agents' 4.5 cm
(:data:`mjx_dlo.envs.goals.ACTION_SCALE`). It acts on the ``position`` environment, so it shares everything
else with MultiAC6*: the gripper held at the goal's zeta, the pose box, the arm's refusals, 30 test steps.

    ctrl = JacobianController(env)                          # env: mjx_dlo.make("position", ...)
    action = ctrl.act(ctrl.params(), states)                 # (B, 3) in [-1, 1], for env.step_batch(states, ...)

``python eval.py --compare jacobian multiac6*`` puts it in Table II; ``python -m mjx_dlo.baselines`` chooses
its damping on the validation goals.
"""

from __future__ import annotations

import argparse
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from mjx_dlo import sim
from mjx_dlo.envs.base import Env, EnvState
from mjx_dlo.envs.goals import ACTION_SCALE

#: The damping lambda of the least-squares step (dimensionless: J is metres of feature motion per metre of TCP
#: motion), chosen on the validation goals with ``python -m mjx_dlo.baselines`` (the highest success rate at
#: 3 cm, ties to the smaller lambda).
DAMPING = 0.1
#: The dampings ``python -m mjx_dlo.baselines`` tries.
DAMPINGS = (0.01, 0.03, 0.1, 0.3, 1.0)


@dataclasses.dataclass(frozen=True)
class JacobianController:
    """The damped-least-squares Jacobian servo on a physical environment's states (``env.mode`` position).

    ``act(params, states)`` has the shape of a policy's ``act`` but reads the environment's states (the bar's
    equilibrium, not only its observation); ``params`` is ``{"damping": lambda}`` so one compiled program serves
    every damping. Equal controllers (the same environment) share their compiled rollouts."""

    env: Env

    def __post_init__(self):
        if not self.env.physical or self.env.action_size != 3:
            raise ValueError(f"the Jacobian servo moves the TCP of a position environment, not {self.env.mode!r}")

    @staticmethod
    def params(damping: float = DAMPING) -> dict:
        if not np.isfinite(damping) or damping < 0:
            raise ValueError(f"the damping must be finite and non-negative, got {damping}")
        return {"damping": jnp.asarray(damping, jnp.float64)}

    def step_of(self, params: dict, state: EnvState) -> jax.Array:
        """(3,) the TCP displacement, m, the servo commands from one environment state."""
        model = self.env.model
        jac = sim.feature_jacobian(model, state.sim).reshape(12, 3)
        err = (state.info["goal"] - sim.features(model, state.sim)).reshape(12)
        lam2 = jnp.square(params["damping"])
        dp = jnp.linalg.solve(jac.T @ jac + lam2 * jnp.eye(3), jac.T @ err)
        dp = jnp.where(jnp.all(jnp.isfinite(dp)), dp, 0.0)
        return dp * jnp.minimum(1.0, ACTION_SCALE / jnp.maximum(jnp.max(jnp.abs(dp)), 1e-12))

    def act(self, params: dict, states: EnvState) -> jax.Array:
        """(B, 3) the actions in [-1, 1] for a batch of states (leading axis B)."""
        return jax.vmap(lambda s: self.step_of(params, s))(states) / ACTION_SCALE


def choose_damping(dampings=DAMPINGS, *, goals_per_set: int | None = None, steps: int = 30, deltas_cm=(5.0, 3.0),
                   batch: int = 256, progress: bool = True) -> list[dict]:
    """Success of the servo on the validation goals (:data:`mjx_dlo.envs.goals.SETS` ``val``) for each damping:
    rows {damping, delta_cm, sr, ae, me, n}, errors in cm. Never run on the test sets."""
    from mjx_dlo import envs
    from mjx_dlo.envs import goals as goals_lib
    from mjx_dlo.evaluate.episodes import run_episodes, subsample

    model = sim.load()
    gs = goals_lib.load_or_generate(model, "val", n_per_zeta=goals_lib.VAL_N_PER_ZETA, progress=progress)
    env = envs.make("position", goals=gs, model=model, progress=progress)
    ctrl = JacobianController(env)
    idx = subsample(len(gs), goals_per_set)
    rows = []
    for lam in dampings:
        ep = run_episodes(env, ctrl.act, ctrl.params(lam), idx, steps=steps, stop=min(deltas_cm) / 100, batch=batch,
                          on_state=True, progress=progress, desc=f"lambda {lam:g}")
        for d in deltas_cm:
            s = ep.summary(d / 100)
            rows.append({"damping": float(lam), "delta_cm": d, **s})
    return rows


def best_damping(rows: list[dict], delta_cm: float = 3.0) -> float:
    """The damping with the highest success rate at ``delta_cm`` (ties: the smallest)."""
    at = [r for r in rows if r["delta_cm"] == delta_cm]
    top = max(r["sr"] for r in at)
    return min(r["damping"] for r in at if r["sr"] == top)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m mjx_dlo.baselines",
                                 description="Choose the Jacobian servo's damping on the validation goals.")
    ap.add_argument("--dampings", nargs="+", type=float, default=list(DAMPINGS))
    ap.add_argument("--goals", type=int, help="evaluate this many validation goals (default all 256)")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    if any(not np.isfinite(d) or d < 0 for d in args.dampings):
        ap.error("--dampings must be finite and non-negative")
    rows = choose_damping(args.dampings, goals_per_set=args.goals, progress=not args.no_progress)
    print("| lambda | SR 5 cm | SR 3 cm | AE 3 cm (cm) | ME 3 cm (cm) |\n|---|---|---|---|---|")
    for lam in args.dampings:
        r5, r3 = (next(r for r in rows if r["damping"] == lam and r["delta_cm"] == d) for d in (5.0, 3.0))
        print(f"| {lam:g} | {r5['sr']:.3f} | {r3['sr']:.3f} | {r3['ae']:.2f} | {r3['me']:.2f} |")
    print(f"best on val (SR at 3 cm, ties to the smaller): lambda = {best_damping(rows):g} "
          f"(the default, DAMPING, is {DAMPING:g})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
