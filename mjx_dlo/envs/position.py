"""Agent_p, MultiAC6's position agent: :class:`PositionEnv`."""

from __future__ import annotations

import dataclasses
from typing import ClassVar

from mjx_dlo.envs.base import Env


@dataclasses.dataclass(frozen=True, eq=False)
class PositionEnv(Env):
    """Agent_p (MultiAC6's position agent): moves the TCP, the gripper held at the goal's orientation zeta, which
    every episode starts in (MultiAC6*; MultiAC6 starts it at Agent_o's angles, ``reset_to(theta=...)``)."""

    MODE: ClassVar[str] = "position"
