"""The paper's claims, judged on our tables with their seed intervals (:mod:`mjx_dlo.evaluate.stats`).

Each claim gets a verdict: ``reproduced`` when the intervals say so, ``not reproduced`` when they say the
opposite, ``inconclusive`` when the intervals overlap (or straddle the paper's number), and ``not measured``
when a table it needs was not made or has fewer than 2 seeds for an agent it compares.
"""

from __future__ import annotations

import numpy as np

from mjx_dlo.evaluate import metrics, stats, tables
from mjx_dlo.evaluate.tables import Table, _markdown

SETS = ("unseen", "large")


def _iv(rows: list[dict], **match) -> dict | None:
    """The interval of our row matching ``match`` (None if none, or a single seed)."""
    for r in rows:
        if r.get("source") == "ours" and all(str(r.get(k)) == str(v) for k, v in match.items()):
            if r.get("seeds", 1) >= 2 and r.get("sr_lo") is not None:
                return {"mean": float(r["sr"]), "lo": float(r["sr_lo"]), "hi": float(r["sr_hi"])}
            return None
    return None


def _fmt(iv: dict | None) -> str:
    return "-" if iv is None else f"{iv['mean']:.2f} [{iv['lo']:.2f}, {iv['hi']:.2f}]"


def _order(a: dict | None, b: dict | None) -> str:
    if a is None or b is None:
        return "not measured"
    return {"higher": "reproduced", "lower": "not reproduced", "inconclusive": "inconclusive"}[stats.verdict(a, b)]


def _combine(verdicts: list[str]) -> str:
    if not verdicts or "not measured" in verdicts:
        return "not measured"
    if all(v == "reproduced" for v in verdicts):
        return "reproduced"
    if any(v == "not reproduced" for v in verdicts):
        return "not reproduced"
    return "inconclusive"


def judge(tables: dict[str, Table], deltas_cm=(5.0, 3.0)) -> list[dict]:
    """The claims' rows: claim, where, ours (intervals), verdict."""
    out = []
    compare = tables.get("compare")
    rows = compare.rows if compare else []
    for d in deltas_cm:
        for s in SETS:
            m, a6, a3 = (_iv(rows, agent=a, set=s, delta_cm=d, backend="jax") for a in ("multiac6", "ac6", "ac3"))
            out.append({"claim": "MultiAC6 > AC6", "where": f"{s}, {d:g} cm", "ours": f"{_fmt(m)} vs {_fmt(a6)}",
                        "verdict": _order(m, a6)})
            out.append({"claim": "AC6 > AC3", "where": f"{s}, {d:g} cm", "ours": f"{_fmt(a6)} vs {_fmt(a3)}",
                        "verdict": _order(a6, a3)})
    rewards = tables.get("rewards")
    rrows = rewards.rows if rewards else []
    for d in deltas_cm:
        for s in ("seen", "unseen", "large"):
            mx, mn, sm = (_iv(rrows, reward=r, set=s, delta_cm=d) for r in ("max", "mean", "sum"))
            out.append({"claim": "reward max > mean > sum (the paper's DTW)", "where": f"{s}, {d:g} cm",
                        "ours": f"{_fmt(mx)} > {_fmt(mn)} > {_fmt(sm)}",
                        "verdict": _combine([_order(mx, mn), _order(mn, sm)])})
    orient = tables.get("orientation")
    for s in ("seen", "unseen", "large"):
        r = next((x for x in (orient.rows if orient else []) if x["source"] == "ours" and x["set"] == s), None)
        iv = None
        if r is not None and r.get("seeds", 1) >= 2:
            iv = {"mean": r["sr_1step_3deg"], "lo": r["sr_1step_3deg_lo"], "hi": r["sr_1step_3deg_hi"]}
        verdict = "not measured" if iv is None else {"yes": "reproduced", "no": "not reproduced",
                                                     "inconclusive": "inconclusive"}[stats.at_least(iv, 0.97)]
        out.append({"claim": "Agent_o (one-shot) >= 0.97 within 3 degrees after 1 step", "where": s,
                    "ours": _fmt(iv), "verdict": verdict})
    robust = tables.get("robustness")
    bars = [r for r in (robust.rows if robust else []) if r.get("paper_sr") is not None]
    if bars and all(r.get("seeds", 1) >= 2 for r in bars):
        ivs = [{"mean": r["sr"], "lo": r["sr_lo"], "hi": r["sr_hi"]} for r in bars]
        each = [stats.at_least(iv, 0.95) for iv in ivs]
        verdict = ("reproduced" if all(e == "yes" for e in each) else "not reproduced" if any(e == "no" for e in each)
                   else "inconclusive")
        ours = ", ".join(f"{r['name']} {_fmt(iv)}" for r, iv in zip(bars, ivs, strict=True))
    else:
        verdict, ours = "not measured", "-"
    out.append({"claim": "MultiAC6 >= 0.95 on each of the paper's 7 bars (the paper: 95 % over real bars)",
                "where": "robustness", "ours": ours, "verdict": verdict})
    return out


def claims_table(tables: dict[str, Table]) -> Table:
    """The claims with their verdicts, as a report table."""
    rows = judge(tables)
    body = [[r["claim"], r["where"], r["ours"], r["verdict"]] for r in rows]
    notes = ["Ours: mean success rate over seeds [95 % stratified-bootstrap interval] (rliable; tasks: the goals' "
             "orientations). A difference is a finding only when the intervals do not overlap; otherwise it is "
             "inconclusive at this interval's width.",
             "Not measured: a table it needs was not made, or an agent it compares has fewer than 2 seeds."]
    return Table("claims", "The paper's claims on our simulator", rows,
                 _markdown(["Claim", "Where", "Ours", "Verdict"], body), notes)


#: The learned agents the Jacobian servo is set against, when they were evaluated with it.
LEARNED = ("multiac6*", "multiac6")


def baseline_table(results: dict, deltas_cm, success: str) -> Table | None:
    """What learning adds: each learned agent of :data:`LEARNED` against the Jacobian servo (the model-based
    baseline, :mod:`mjx_dlo.baselines`), per set and threshold, on the same goals. ``results``: (agent,
    backend) -> set -> episodes per seed, as :meth:`mjx_dlo.evaluate.cli.Run.compare` collects them; None
    without a ``jacobian`` and a learned agent on the JAX engine.

    The servo is deterministic, so its success rate is a point; a learned agent's interval is over its seeds
    (:func:`mjx_dlo.evaluate.tables.seed_summary`), and the verdict is ``DDPG wins`` / ``servo wins`` only when
    the point lies outside it. ``only DDPG`` / ``only servo``: the share of goals one solves and the other does
    not (the learned agent's averaged over its seeds), which says where each wins."""
    servo = results.get(("jacobian", "jax"))
    learned = [a for a in LEARNED if (a, "jax") in results]
    if servo is None or not learned:
        return None
    rows, body = [], []
    for agent in learned:
        for s, runs in results[(agent, "jax")].items():
            jac = tables.seeds_of(servo[s])[0]
            for d in deltas_cm:
                ours = tables.seed_summary(runs, d, success)
                point = tables.seed_summary([jac], d, success)["sr"]
                ok_j = jac.outcome(d / metrics.TO_CM, success)[1]
                ok_a = np.stack([ep.outcome(d / metrics.TO_CM, success)[1] for ep in tables.seeds_of(runs)])
                verdict = ("DDPG wins" if ours["sr_lo"] > point else "servo wins" if ours["sr_hi"] < point
                           else "inconclusive")
                row = {"agent": agent, "set": s, "delta_cm": d, "sr": ours["sr"], "sr_lo": ours["sr_lo"],
                       "sr_hi": ours["sr_hi"], "seeds": ours["seeds"], "sr_jacobian": point,
                       "only_ddpg": float(np.mean(ok_a & ~ok_j)), "only_jacobian": float(np.mean(~ok_a & ok_j)),
                       "verdict": verdict, "n": len(jac)}
                rows.append(row)
                body.append([tables.AGENT_TITLES[agent], tables.SET_TITLES.get(s, s), f"{d:g}",
                             _fmt({"mean": row["sr"], "lo": row["sr_lo"], "hi": row["sr_hi"]}), f"{point:.2f}",
                             f"{row['only_ddpg']:.3f}", f"{row['only_jacobian']:.3f}", verdict])
    notes = ["Jacobian servo: damped least squares on the simulator's exact Jacobian (mjx_dlo.baselines), the same "
             "starts, pose box, 4.5 cm step limit and 30 steps as MultiAC6*; deterministic, so one run.",
             "DDPG: mean success rate over seeds [95 % stratified-bootstrap interval]; a winner only when the "
             "servo's rate lies outside the interval.",
             "Only DDPG / only servo: share of the goals one agent solves and the other does not (DDPG's averaged "
             "over its seeds)."]
    return Table("baseline", "What learning adds: DDPG against the Jacobian servo", rows,
                 _markdown(["Agent", "Set", "delta (cm)", "DDPG SR", "Servo SR", "Only DDPG", "Only servo",
                            "Verdict"], body), notes)
