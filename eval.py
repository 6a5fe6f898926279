"""Measure the paper's tables on our simulator: ``python eval.py --compare ac3 ac6 multiac6`` (the same as
``python -m mjx_dlo.eval ...`` or ``mjx-dlo-eval ...``; the CLI is :mod:`mjx_dlo.evaluate.cli`)."""

import sys

from mjx_dlo.eval import main

if __name__ == "__main__":
    sys.exit(main())
