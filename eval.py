"""Measure the paper's tables on our simulator: ``python eval.py --compare ac3 ac6 multiac6``.

``--compare`` (Table II: AC3, AC6, MultiAC6, MultiAC6*), ``--rewards`` (Table I: Agent_p per training reward),
``--orientation`` (Table III: Agent_o alone), ``--robustness`` (MultiAC6 on the paper's bar variants and the
success rate against the error of zeta); ``--backend mujoco`` steps the bar with MuJoCo's C engine. Trained
runs come from ``--runs SLOT=PATH`` or the newest matching run folder under ``outputs/``; each table is printed
and written as CSV, Markdown and a figure into ``--out`` (default ``outputs/eval/<date-time>``), and ``--report``
puts them, with the paper's numbers and the command, into ``docs/RESULTS.md``. ``python eval.py --help`` lists
all options; :mod:`mjx_dlo.evaluate` is the library.
"""

from __future__ import annotations

import sys

if __name__ == "__main__":
    from mjx_dlo.evaluate import cli

    cli.enable_compile_cache()
    sys.exit(cli.main())
