"""mjx_dlo: MultiAC6 deformable-linear-object manipulation in JAX on MuJoCo flex.

``mjx_dlo.sim`` is the simulator (a pure-JAX flex engine equal to MuJoCo's C engine, and MuJoCo's C engine
itself as a second backend). Importing the package enables JAX's float64 mode, which the flex solve needs;
networks and observations elsewhere in the package are kept float32 explicitly.
"""

import jax

jax.config.update("jax_enable_x64", True)

from mjx_dlo import ddpg, envs, sim  # noqa: E402
from mjx_dlo.envs import ACEnv, Env, EnvState, OrientationEnv, PositionEnv, make  # noqa: E402
from mjx_dlo.envs.goals import GoalSet, goal_set  # noqa: E402
from mjx_dlo.envs.gym import register as _register_gymnasium_ids  # noqa: E402

_register_gymnasium_ids()  # gymnasium.make("mjx_dlo/Position-v0", ...): mjx_dlo.envs.gym.IDS

__version__ = "0.1.0"
__all__ = ["ddpg", "envs", "sim", "make", "Env", "PositionEnv", "OrientationEnv", "ACEnv", "EnvState",
           "GoalSet", "goal_set", "__version__"]
