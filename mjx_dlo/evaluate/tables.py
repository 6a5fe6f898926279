"""The paper's tables from evaluated episodes: long-form rows (CSV), wide Markdown in the paper's layout, and
success-rate bar charts (matplotlib, Agg canvas). Every table puts the published numbers
(:mod:`mjx_dlo.evaluate.paper`) in rows beside ours (``source`` = ``paper``). Errors in cm (Agent_o: rad x 100).
"""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path

import numpy as np

from mjx_dlo.evaluate import metrics, paper, stats
from mjx_dlo.evaluate.episodes import Episodes, concat

SET_TITLES = {"seen": "Seen", "unseen": "Unseen", "large": "Large unseen"}
AGENT_TITLES = {"ac3": "AC3", "ac6": "AC6", "multiac6": "MultiAC6", "multiac6-oneshot": "MultiAC6 (one-shot Agent_o)",
                "multiac6*": "MultiAC6*", "jacobian": "Jacobian servo (no learning)"}
REWARD_TITLES = {"max": "Maximum error", "mean": "Mean error", "sum": "Sum (the paper's DTW)", "dtw": "DTW (real)"}


@dataclasses.dataclass
class Table:
    """One result: ``rows`` (long form, one dict per CSV line), its Markdown, notes, and files once written."""

    name: str
    title: str
    rows: list[dict]
    markdown: str
    notes: list[str] = dataclasses.field(default_factory=list)
    files: dict = dataclasses.field(default_factory=dict)

    def text(self) -> str:
        """Title, Markdown table and notes, as printed and as put in the report."""
        notes = "".join(f"\n- {n}" for n in self.notes)
        return f"### {self.title}\n\n{self.markdown}\n{notes}\n"

    def write(self, folder: str | Path, figure=None) -> dict:
        """Write ``<name>.csv``, ``<name>.md`` and, given a ``figure(path)`` function, ``<name>.png``."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        self.files["csv"] = write_csv(self.rows, folder / f"{self.name}.csv")
        (folder / f"{self.name}.md").write_text(self.text())
        self.files["md"] = folder / f"{self.name}.md"
        if figure is not None:
            self.files["png"] = figure(folder / f"{self.name}.png")
        return self.files


def write_csv(rows: list[dict], path: Path) -> Path:
    fields = list(dict.fromkeys(k for r in rows for k in r))
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        w.writerows(rows)
    return path


def _num(x, fmt: str = ".2f") -> str:
    return "-" if x is None or (isinstance(x, float) and not np.isfinite(x)) else format(x, fmt)


def _sr_cell(r: dict, key: str = "sr") -> str:
    """``0.96 [0.94, 0.97]``: the mean over seeds with its 95 % interval when there are several seeds."""
    if r.get(f"{key}_lo") is None or r.get("seeds", 1) < 2:
        return _num(r.get(key))
    return f"{_num(r[key])} [{_num(r[f'{key}_lo'])}, {_num(r[f'{key}_hi'])}]"


def _cells(r: dict | None) -> list[str]:
    if r is None:
        return ["-", "-", "-"]
    return [_sr_cell(r), f"{_num(r['ae'])} ± {_num(r['sigma'])}", _num(r["me"])]


def seeds_of(eps) -> list[Episodes]:
    """The episodes of each seed: a list as given, or one Episodes as a list of one."""
    return list(eps) if isinstance(eps, (list, tuple)) else [eps]


def seed_summary(eps, delta_cm: float, success: str) -> dict:
    """SR over seeds and the pooled errors at ``delta_cm``: ``sr`` the mean of the seeds' success rates, with
    ``sr_lo`` / ``sr_hi`` its 95 % stratified-bootstrap interval (tasks: the goals' orientations;
    :mod:`mjx_dlo.evaluate.stats`) and ``sr_iqm``; ``sr_seeds`` each seed's rate; AE, sigma, ME over all the
    seeds' episodes; ``n`` episodes per seed; ``seeds``."""
    runs = seeds_of(eps)
    delta = delta_cm / metrics.TO_CM
    pooled = concat(runs).summary(delta, success)
    per_seed = [ep.summary(delta, success)["sr"] for ep in runs]
    scores = np.stack([stats.task_scores(ep.outcome(delta, success)[1], ep.tasks()) for ep in runs])
    iv = stats.intervals({"x": scores})["x"]
    return {**pooled, "n": len(runs[0]), "seeds": len(runs), "sr": float(np.mean(per_seed)), "sr_lo": iv["lo"],
            "sr_hi": iv["hi"], "sr_iqm": iv["iqm"], "sr_seeds": "/".join(f"{v:.3f}" for v in per_seed)}


def _markdown(header: list[str], body: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(row) + " |" for row in body])


def episode_rows(fields: dict, eps: dict, deltas_cm, success: str) -> list[dict]:
    """Our rows: ``fields`` plus set, delta_cm, source ``ours`` and :func:`seed_summary` (sr with its interval,
    ae, sigma, me in cm, n, seeds), rejected and diverged (per seed). ``eps``: set -> episodes, or a list of
    episodes per seed."""
    rows = []
    for s, ep in eps.items():
        runs = seeds_of(ep)
        for d in deltas_cm:
            rows.append({**fields, "set": s, "delta_cm": d, "source": "ours", **seed_summary(runs, d, success),
                         "rejected": float(np.mean([np.sum(e.rejected) for e in runs])),
                         "diverged": float(np.mean([np.sum(e.diverged) for e in runs]))})
    return rows


def paper_rows(fields: dict, lookup, sets, deltas_cm) -> list[dict]:
    """The paper's rows: ``lookup(delta_cm, set) -> (SR, AE, sigma, ME) or None``."""
    rows = []
    for s in sets:
        for d in deltas_cm:
            v = lookup(d, s)
            if v is not None:
                rows.append({**fields, "set": s, "delta_cm": d, "source": "paper",
                             **dict(zip(("sr", "ae", "sigma", "me"), v, strict=True)), "n": None})
    return rows


def _wide(rows: list[dict], label, sets) -> str:
    """Rows grouped by (label(row), delta, source), one cell triple (SR, AE ± sigma, ME) per set."""
    groups: dict = {}
    for r in rows:
        groups.setdefault((label(r), r["delta_cm"], r["source"]), {})[r["set"]] = r
    header = ["Method", "δ (cm)", "source", "n x seeds"]
    for s in sets:
        header += [f"{SET_TITLES[s]} SR", f"{SET_TITLES[s]} AE ± σ", f"{SET_TITLES[s]} ME"]
    body = []
    for (lab, d, src), by_set in groups.items():
        ns = sorted({r["n"] for r in by_set.values() if r["n"] is not None})
        seeds = max((r.get("seeds") or 1) for r in by_set.values())
        n = "/".join(str(n) for n in ns) or "1000"
        row = [lab, _num(d, "g"), src, n + (f" x {seeds}" if src == "ours" else "")]
        for s in sets:
            row += _cells(by_set.get(s))
        body.append(row)
    return _markdown(header, body)


def _sort_paper_after_ours(rows: list[dict], key) -> list[dict]:
    return sorted(rows, key=lambda r: (*key(r), -r["delta_cm"], r["source"] != "ours"))


def agent_label(r: dict) -> str:
    """``MultiAC6 (jax)`` for our rows, ``MultiAC6 (paper)`` for the paper's."""
    return f"{AGENT_TITLES[r['agent']]} ({r['backend'] if r['source'] == 'ours' else 'paper'})"


def reward_label(r: dict) -> str:
    return f"{REWARD_TITLES.get(r['reward'], r['reward'])} ({r['source']})"


def compare_table(results: dict[tuple[str, str], dict[str, Episodes]], deltas_cm, success: str, ac_sets: str,
                  notes=()) -> Table:
    """Table II: (agent, backend) -> set -> episodes; the paper's numbers (MultiAC6* from Table I) beside."""
    agents = list(dict.fromkeys(a for a, _ in results))
    order = {a: i for i, a in enumerate(agents)}
    rows = []
    for (agent, backend), eps in results.items():
        rows += episode_rows({"agent": agent, "backend": backend}, eps, deltas_cm, success)
    sets = list(dict.fromkeys(r["set"] for r in rows))
    for agent in agents:
        rows += paper_rows({"agent": agent, "backend": "PyBullet"},
                           lambda d, s, a=agent: paper.table_ii(a, d, s), sets, deltas_cm)
    rows = _sort_paper_after_ours(rows, lambda r: (order[r["agent"]],))

    ac = "the zeta = 0 sets (*_flat, the authors' code)" if ac_sets == "flat" else "the MultiAC6 sets (the paper)"
    n = [f"AC3 / AC6 test sets: {ac}; they start with the gripper pointing down."] if {"ac3", "ac6"} & set(
        agents) else []
    n += ["Paper: Table II (agents_comparison_simulation); MultiAC6* from Table I (max reward, 100 episodes).", *notes]
    return Table("compare", "Table II: AC3, AC6 and MultiAC6 on the test sets", rows, _wide(rows, agent_label, sets), n)


def rewards_table(results: dict[str, dict[str, Episodes]], deltas_cm, success: str, notes=()) -> Table:
    """Table I: reward -> set -> MultiAC6* episodes; the paper's numbers after 100 training episodes beside."""
    rows = []
    order = {r: i for i, r in enumerate(results)}
    for reward, eps in results.items():
        rows += episode_rows({"reward": reward}, eps, deltas_cm, success)
    sets = list(dict.fromkeys(r["set"] for r in rows))
    for reward in results:
        rows += paper_rows({"reward": reward}, lambda d, s, w=reward: paper.table_i(w, d, s, 100), sets, deltas_cm)
    rows = _sort_paper_after_ours(rows, lambda r: (order[r["reward"]],))
    n = ["Paper: Table I (reward_comparison), 100 training episodes. Its DTW reward is the sum of the 4 distances "
         "(our `sum`); our `dtw` is a real dynamic time warping, shown against the same numbers.", *notes]
    return Table("rewards", "Table I: MultiAC6* (Agent_p alone) per reward", rows,
                 _wide(rows, lambda r: REWARD_TITLES.get(r["reward"], r["reward"]), sets), n)


def orientation_rows(eps: dict, degrees=paper.ORIENTATION_DEGREES, steps=paper.ORIENTATION_STEPS,
                     with_paper: bool = True) -> list[dict]:
    """Agent_o alone: success at each threshold (degrees) after each number of steps (break on done), the mean
    over seeds with its 95 % interval (``<key>_lo`` / ``<key>_hi``), and the RMSE after one step (AE, sigma, ME
    over all seeds' episodes), radians x 100. ``eps``: set -> episodes, or a list of episodes per seed."""
    rows = []
    for s, ep in eps.items():
        runs = seeds_of(ep)
        r = {"set": s, "source": "ours", "n": len(runs[0]), "seeds": len(runs)}
        for k in steps:
            for d in degrees:
                key = f"sr_{k}step_{d:g}deg"
                oks = []
                for e in runs:
                    c = e.metric[:, : k + 1]
                    oks.append(metrics.final_errors(c, c, float(np.deg2rad(d)))[1])
                iv = stats.intervals({"x": np.stack([stats.task_scores(o, e.tasks()) for o, e in
                                                     zip(oks, runs, strict=True)])})["x"]
                r.update({key: float(np.mean([metrics.sr(o) for o in oks])), f"{key}_lo": iv["lo"],
                          f"{key}_hi": iv["hi"]})
        e1 = np.concatenate([e.metric[:, 1] for e in runs])
        r.update(ae=metrics.ae(e1) * 100, sigma=metrics.sigma(e1) * 100, me=metrics.me(e1) * 100)
        rows.append(r)
        p = paper.TABLE_III.get(s) if with_paper else None
        if p is not None:
            pr = {"set": s, "source": "paper", "n": 1000}
            for k, key in zip(steps, ("sr1", "sr3"), strict=False):
                for d, v in zip(degrees, p[key], strict=True):
                    pr[f"sr_{k}step_{d:g}deg"] = v
            pr.update(ae=p["ae"][0], sigma=p["ae"][1], me=p["me"])
            rows.append(pr)
    return rows


def orientation_table(eps: dict, one_shot: bool, notes=(), steps=paper.ORIENTATION_STEPS) -> Table:
    """Table III: Agent_o alone, success after each number of ``steps`` (``orientation`` for the one-shot
    Agent_o, ``orientation-stepped`` for the paper's)."""
    rows = orientation_rows(eps, steps=steps, with_paper=one_shot)
    degrees = paper.ORIENTATION_DEGREES
    header = ["Set", "source", "n x seeds"] + [f"SR {k} step{'s' * (k > 1)} {d:g}°" for k in steps for d in degrees] + [
        "AE ± σ (1 step)", "ME"]
    body = [[SET_TITLES[r["set"]], r["source"], str(r["n"]) + (f" x {r['seeds']}" if r["source"] == "ours" else "")]
            + [_sr_cell(r, f"sr_{k}step_{d:g}deg") for k in steps for d in degrees]
            + [f"{_num(r['ae'])} ± {_num(r['sigma'])}", _num(r["me"])] for r in rows]
    kind = "one-shot (the authors: zeta_out = action)" if one_shot else "stepped (the paper: angular velocity)"
    n = [f"Agent_o {kind}; error = RMSE between the gripper angles and zeta, radians x 100; success at 1, 2, 3 "
         "degrees.",
         "Paper: the authors' additional results (REFERENCE.md, 'Table III'), measured on their one-shot Agent_o."
         if one_shot else "The paper gives no table for its stepped Agent_o (0.045 rad per step and axis).", *notes]
    name, title = ("orientation", "Table III: Agent_o alone (one-shot)") if one_shot else (
        "orientation-stepped", "Table III: Agent_o alone (stepped, the paper's)")
    return Table(name, title, rows, _markdown(header, body), n)


def robustness_table(results: list[tuple[dict, list[Episodes]]], delta_cm: float, success: str, notes=()) -> Table:
    """MultiAC6 on bar variants without retraining: (variant fields, episodes) per variant; the paper's real-bar
    success rates (17 goals each) beside."""
    rows = []
    for v, ep in results:
        runs = seeds_of(ep)
        r = {**v, "delta_cm": delta_cm, **seed_summary(runs, delta_cm, success),
             "rejected": float(np.mean([np.sum(e.rejected) for e in runs])),
             "diverged": float(np.mean([np.sum(e.diverged) for e in runs]))}
        rows.append(r)
    header = ["Bar", "YM (MPa)", "Length (m)", "Section (simulated)", "n", "SR", "AE ± σ", "ME", "paper SR (real bar)"]
    body = [[r["name"], _num(r["young_mpa"], "g"), _num(r["length"]), r["section"], f"{r['n']} x {r['seeds']}",
             _sr_cell(r),
             f"{_num(r['ae'])} ± {_num(r['sigma'])}", _num(r["me"]),
             "-" if r.get("paper_sr") is None else f"{r['paper_sr']:.2f} ({r['paper_successes']}/{r['paper_n']})"]
            for r in rows]
    n = [f"MultiAC6 (Agent_o then Agent_p, trained on the 2.5 MPa, 1.03 m bar), δ = {delta_cm:g} cm, without "
         "retraining. Goals generated on each variant.",
         "Paper: Table DLO_comparison (real foam bars, 17 reachable goals each; 95% overall).", *notes]
    return Table("robustness", "Robustness: MultiAC6 on other bars", rows, _markdown(header, body), n)


def zeta_error_table(sweep: list[tuple[float, Episodes]], chained: list[Episodes], delta_cm: float, success: str,
                     bins_deg=(0, 1, 2, 3, 5, 10, 20, 60), notes=()) -> Table:
    """Success rate against the error of zeta: Agent_p started at zeta moved by a set angle (sweep), and the
    MultiAC6 episodes binned by Agent_o's own error."""
    rows = []
    for err, ep in sweep:
        sm = seed_summary(ep, delta_cm, success)
        rows.append({"kind": "sweep", "zeta_error_deg": err, "bin_deg": "", "delta_cm": delta_cm, **sm})
    if chained:
        ze = np.degrees(np.concatenate([ep.zeta_error for ep in chained]))
        ok = np.concatenate([ep.outcome(delta_cm / metrics.TO_CM, success)[1] for ep in chained])
        fin = np.concatenate([ep.outcome(delta_cm / metrics.TO_CM, success)[0] for ep in chained])
        for lo, hi in zip(bins_deg[:-1], bins_deg[1:], strict=True):
            m = (ze >= lo) & (ze < hi)
            if m.any():
                sm = metrics.summarize(fin[m], ok[m])
                rows.append({"kind": "Agent_o", "zeta_error_deg": float(np.mean(ze[m])), "bin_deg": f"[{lo}, {hi})",
                             "delta_cm": delta_cm, **sm})
    header = ["zeta error", "mean error (°)", "n", "SR", "AE ± σ", "ME"]
    body = [["sweep" if r["kind"] == "sweep" else f"Agent_o {r['bin_deg']}°", _num(r["zeta_error_deg"]), str(r["n"]),
             _sr_cell(r), f"{_num(r['ae'])} ± {_num(r['sigma'])}", _num(r["me"])] for r in rows]
    n = [f"δ = {delta_cm:g} cm. Sweep: MultiAC6* with each goal's zeta moved by the given angle in a random direction "
         "of the gripper's x-y angle plane. Agent_o: MultiAC6 episodes binned by ||theta_o - zeta||.",
         "Paper: the last figure (zeta_error), plotted without numbers.", *notes]
    return Table("zeta_error", "Success rate against the error of zeta", rows, _markdown(header, body), n)


# --------------------------------------------------------------------------- figures


def _figure(width: float, height: float):
    from matplotlib.figure import Figure

    return Figure(figsize=(width, height), dpi=110)


def sr_bars(rows: list[dict], label, group, path: Path, title: str, deltas_cm=paper.DELTAS_CM) -> Path:
    """Grouped bar chart of SR per set, one panel per threshold, one bar per ``label(row)``: a colour per
    ``group(row)`` (agent or reward), ours solid and the paper's hatched."""
    sets = list(dict.fromkeys(r["set"] for r in rows))
    series = list(dict.fromkeys((label(r), group(r), r["source"]) for r in rows))
    colors = {g: f"C{i}" for i, g in enumerate(dict.fromkeys(g for _, g, _ in series))}
    deltas = [d for d in deltas_cm if any(r["delta_cm"] == d for r in rows)]
    fig = _figure((2.0 + 0.18 * len(sets) * len(series)) * len(deltas), 3.6)
    width = 0.8 / max(1, len(series))
    for j, d in enumerate(deltas):
        ax = fig.add_subplot(1, len(deltas), j + 1)
        for i, (lab, g, src) in enumerate(series):
            by = {r["set"]: r["sr"] for r in rows if r["delta_cm"] == d and label(r) == lab and r["source"] == src}
            x = np.arange(len(sets)) + (i - (len(series) - 1) / 2) * width
            ax.bar(x, [by.get(s, np.nan) for s in sets], width, color=colors[g], alpha=1.0 if src == "ours" else 0.45,
                   hatch=None if src == "ours" else "//", label=lab)
        ax.set_xticks(np.arange(len(sets)), [SET_TITLES.get(s, s) for s in sets])
        ax.set_ylim(0, 1.05)
        ax.set_ylabel("success rate")
        ax.set_title(f"δ = {d:g} cm")
        ax.grid(axis="y", alpha=0.3)
    fig.axes[-1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, bbox_inches="tight")
    return path


def robustness_bars(rows: list[dict], path: Path) -> Path:
    """SR per bar variant: ours and the paper's real bars."""
    fig = _figure(7.0, 3.4)
    ax = fig.add_subplot(1, 1, 1)
    labels = [f"{r['name']}\n{r['length']:g} m" for r in rows]
    x = np.arange(len(rows))
    ax.bar(x - 0.2, [r["sr"] for r in rows], 0.4, label="ours (simulated)")
    ax.bar(x + 0.2, [np.nan if r.get("paper_sr") is None else r["paper_sr"] for r in rows], 0.4, alpha=0.45,
           hatch="//", label="paper (real bar)")
    ax.set_xticks(x, labels, fontsize=8)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success rate")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, bbox_inches="tight")
    return path


def zeta_error_plot(rows: list[dict], path: Path) -> Path:
    """SR against the zeta error (degrees): the sweep as a line, Agent_o's bins as points sized by count."""
    fig = _figure(5.0, 3.4)
    ax = fig.add_subplot(1, 1, 1)
    sw = [r for r in rows if r["kind"] == "sweep"]
    if sw:
        ax.plot([r["zeta_error_deg"] for r in sw], [r["sr"] for r in sw], "o-", label="zeta moved by a set angle")
    ao = [r for r in rows if r["kind"] == "Agent_o"]
    if ao:
        most = max(r["n"] for r in ao)
        ax.scatter([r["zeta_error_deg"] for r in ao], [r["sr"] for r in ao], s=[20 + 200 * r["n"] / most for r in ao],
                   color="C3", alpha=0.7, label="MultiAC6, binned by Agent_o's error")
    ax.set_xlabel("zeta error ||theta - zeta|| (degrees)")
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.03, 1.05)
    ax.set_xlim(left=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    fig.savefig(path, bbox_inches="tight")
    return path


def orientation_bars(rows: list[dict], path: Path, steps=paper.ORIENTATION_STEPS) -> Path:
    """Agent_o's success at 1, 2, 3 degrees after each number of ``steps`` per set, ours and the paper's."""
    fig = _figure(4.0 * len(steps), 3.2)
    degrees = paper.ORIENTATION_DEGREES
    for j, k in enumerate(steps):
        ax = fig.add_subplot(1, len(steps), j + 1)
        sets = list(dict.fromkeys(r["set"] for r in rows))
        for i, d in enumerate(degrees):
            for m, src in enumerate(("ours", "paper")):
                v = {r["set"]: r.get(f"sr_{k}step_{d:g}deg") for r in rows if r["source"] == src}
                x = np.arange(len(sets)) + (2 * i + m - 2.5) * 0.13
                ax.bar(x, [np.nan if v.get(s) is None else v[s] for s in sets], 0.13, color=f"C{i}",
                       alpha=1.0 if m == 0 else 0.45, hatch=None if m == 0 else "//", label=f"{d:g}° ({src})")
        ax.set_xticks(np.arange(len(sets)), [SET_TITLES.get(s, s) for s in sets])
        ax.set_ylim(0, 1.05)
        ax.set_title(f"after {k} step{'s' * (k > 1)}")
        ax.grid(axis="y", alpha=0.3)
    fig.axes[0].set_ylabel("success rate")
    fig.axes[-1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    fig.savefig(path, bbox_inches="tight")
    return path
