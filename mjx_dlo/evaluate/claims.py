"""The paper's claims, judged on our tables with their seed intervals (:mod:`mjx_dlo.evaluate.stats`).

Each claim gets a verdict: ``reproduced`` when the intervals say so, ``not reproduced`` when they say the
opposite, ``inconclusive`` when the intervals overlap (or straddle the paper's number), and ``not measured``
when a table it needs was not made or has fewer than 2 seeds for an agent it compares.
"""

from __future__ import annotations

from mjx_dlo.evaluate import stats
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
