"""``python -m mjx_dlo.eval``: the evaluation CLI (:mod:`mjx_dlo.evaluate.cli`), from any folder.

``--compare`` (Table II: AC3, AC6, MultiAC6, MultiAC6*), ``--rewards`` (Table I: Agent_p per training reward),
``--orientation`` (Table III: Agent_o alone), ``--robustness`` (MultiAC6 on the paper's bar variants);
``--backend mujoco`` steps the bar with MuJoCo's C engine. The shipped agents are used unless ``--runs`` or
``--outputs`` name your own; ``python -m mjx_dlo.eval --help`` lists all options.
"""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    from mjx_dlo.envs import goals
    from mjx_dlo.evaluate import cli

    goals.enable_compile_cache()
    return cli.main(argv)


if __name__ == "__main__":
    sys.exit(main())
