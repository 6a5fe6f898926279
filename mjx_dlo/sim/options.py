"""How a control step follows its path and settles the bar: :class:`Options`, a static field of the scene model.

As MuJoCo keeps its solver settings in ``mjModel.opt``, the simulator keeps these on the model
(``model.opt``), so ``sim.move_tcp(model, state, pos, quat)`` needs nothing else, every program that steps the
bar (the environments, goal generation, evaluation) settles it the same way, and another choice is one
``model.replace(opt=...)``. The options are a static part of the model's pytree, hashed by value: a jitted
program compiles once per distinct options, not once per call.
"""

from __future__ import annotations

import dataclasses
import math

#: Longest TCP move (m) and turn (rad) between two sub-steps along a commanded path (the JAX engine's
#: defaults; MuJoCo's C engine follows the path in steps of its own, ``mjx_dlo.sim.mujoco.MAX_SUBSTEP``).
MAX_SUBSTEP = 0.01
MAX_SUBROT = 0.075


@dataclasses.dataclass(frozen=True)
class Options:
    """The path and Newton options of a control step (``sim.move_tcp``, ``sim.move_tcp_batch``).

    The defaults take one Newton or chord step per intermediate sub-step on a fine path, one factorisation
    serving up to three sub-steps; :data:`CONVERGED_PATH` converges every intermediate equilibrium instead.
    Both end in equilibrium to ``xtol`` and ``ftol``.

    Attributes:
      max_substep: longest TCP move between two equilibria along the path, m.
      max_subrot: longest TCP turn between two equilibria along the path, rad.
      max_substeps: cap on the number of sub-steps (longer paths take longer sub-steps).
      xtol: Newton tolerance of the final sub-step (largest vertex step), m.
      ftol: the final equilibrium's tolerance on the net force (largest on a free vertex, N) where its last
        Newton step started.
      xtol_path: Newton tolerance of the intermediate sub-steps, m (1 m: one successful step each, a
        predictor-corrector path).
      max_iter: Newton iteration budget per sub-step.
      chord: extra Newton steps per Hessian factorisation (:func:`mjx_dlo.sim.statics.newton_step`).
      carry: share of the gripper's first sub-step carried to the bar's top layers by the predictor (0 at the
        clamp; the held vertices always go with the gripper).
      chord_path: the chord steps go on along the path (each judged on its own), rather than all at one
        sub-step's pose.
    """

    max_substep: float = MAX_SUBSTEP
    max_subrot: float = MAX_SUBROT
    max_substeps: int = 64
    xtol: float = 1e-8
    ftol: float = 1e-6
    xtol_path: float = 1.0
    max_iter: int = 40
    chord: int = 2
    carry: float = 0.75
    chord_path: bool = True

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            kind = {"int": int, "bool": bool}.get(f.type, float)
            if kind is bool:
                ok = isinstance(v, bool)
            elif kind is int:
                ok = isinstance(v, int) and not isinstance(v, bool)
            else:
                ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                if ok:
                    object.__setattr__(self, f.name, float(v))  # 1 and 1.0 are one option value, one hash
            if not ok:
                raise ValueError(f"sim.Options.{f.name} must be a finite {kind.__name__}, got {v!r}")
        checks = {
            "max_substep": self.max_substep > 0, "max_subrot": self.max_subrot > 0,
            "max_substeps": self.max_substeps >= 1, "xtol": self.xtol > 0, "ftol": self.ftol > 0,
            "xtol_path": self.xtol_path > 0, "max_iter": self.max_iter >= 1, "chord": self.chord >= 0,
            "carry": 0.0 <= self.carry <= 1.0,
        }
        bad = [f"{k}={getattr(self, k)!r}" for k, ok in checks.items() if not ok]
        if bad:
            raise ValueError(f"invalid sim.Options: {', '.join(bad)}")

    def replace(self, **changes) -> Options:
        """These options with some fields changed (unknown names are an error)."""
        unknown = sorted(set(changes) - {f.name for f in dataclasses.fields(self)})
        if unknown:
            raise TypeError(f"sim.Options has no field {', '.join(unknown)} (fields: "
                            f"{', '.join(f.name for f in dataclasses.fields(self))})")
        return dataclasses.replace(self, **changes)

    def changes(self, base: Options | None = None) -> dict:
        """The fields whose values differ from ``base`` (default: the defaults), with these options' values."""
        ref = (base if base is not None else Options()).asdict()
        return {k: v for k, v in self.asdict().items() if v != ref[k]}

    def asdict(self) -> dict:
        """The options as a JSON-able dict (what goal sets and checkpoints record)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> Options:
        """The options a goal set or checkpoint recorded (missing fields take the defaults)."""
        return cls().replace(**d)


#: The reference path: every intermediate equilibrium converged to 1e-5 m, sub-steps of 1.5 cm, the gripper's
#: motion carried down the bar in full, two steps per factorisation at the same pose. The default path is
#: checked against it: the statics tests run both against MuJoCo C, and the benchmarks compare their speed and
#: branches (``--settle converged``). From the same 1,536 starts (``python -m benchmarks.branches``, seeds 0 and
#: 1) the defaults take 3.7 Newton iterations (factorisations) per control step against 7.9, and end on the
#: other branch than MuJoCo C's converged dynamics in 41 control steps against 44 (MuJoCo C at h = 2 s, the
#: timestep the speed benchmarks compare against: 144; ``benchmarks/RESULTS.md``, "Branches: which equilibrium a
#: control step reaches").
CONVERGED_PATH = Options(xtol_path=1e-5, max_substep=0.015, carry=1.0, chord=1, chord_path=False)

__all__ = ["Options", "CONVERGED_PATH", "MAX_SUBSTEP", "MAX_SUBROT"]
