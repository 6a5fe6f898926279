"""The paper's evaluation on our simulator: SR / AE / ME, MultiAC6 chaining, comparison tables, robustness.

Modules, one concern each:

- :mod:`~mjx_dlo.evaluate.metrics`: SR, AE, sigma, ME from final errors and success flags (numpy); break on done.
- :mod:`~mjx_dlo.evaluate.episodes`: run a deterministic agent once on every goal of a set, one rollout loop
  for either engine (``env.on(MujocoBackend(...))``: MuJoCo's C engine stepping the bar).
- :mod:`~mjx_dlo.evaluate.agents`: AC3, AC6, MultiAC6 (Agent_o then Agent_p) and MultiAC6* on the test sets.
- :mod:`~mjx_dlo.evaluate.robustness`: the paper's foam bars as scene variants.
- :mod:`~mjx_dlo.evaluate.runs`: finding trained runs, and the ``train.py`` commands for missing ones.
- :mod:`~mjx_dlo.evaluate.paper`: the published numbers.  :mod:`~mjx_dlo.evaluate.tables`: tables, CSV, figures.
- :mod:`~mjx_dlo.evaluate.report`: ``docs/RESULTS.md``.  :mod:`~mjx_dlo.evaluate.cli`: ``python eval.py``.

    from mjx_dlo import evaluate
    ep = evaluate.run_episodes(env, policy.networks.act, policy.params, indices, steps=30, stop=0.03)
    evaluate.metrics.summarize(*ep.outcome(0.05)[:2])         # {'sr', 'ae', 'sigma', 'me' (cm), 'n'}
"""

from mjx_dlo.evaluate import metrics
from mjx_dlo.evaluate.episodes import Episodes, run_episodes

__all__ = ["metrics", "Episodes", "run_episodes"]
