"""``docs/RESULTS.md``: the evaluation's tables, figures and pictures beside the paper's numbers.

Each table is a section between ``<!-- eval:<name> -->`` and ``<!-- /eval:<name> -->`` markers, holding the
command that produced it, when and on what machine, the runs evaluated, the table (ours and the paper's rows)
and its figure. Writing the report replaces the sections this run produced and keeps the others, so results
of separate ``eval.py`` runs (``--compare``, then ``--robustness``, ...) accumulate in one file.
"""

from __future__ import annotations

import datetime
import os
import platform
import re
import shutil
from pathlib import Path

HEADER = """# Evaluation results

The paper's tables measured on this project's simulator (`python eval.py`, `mjx_dlo.evaluate`), with the
published numbers (PyBullet, the authors) in the rows marked `paper`. SR: successes / episodes; AE ± σ: mean
and standard deviation of the final error (break on done); ME: the smallest final error; errors in cm (Agent_o:
radians x 100). Each section names the command that produced it; rerun it to update that section.
"""


def machine() -> str:
    """One line on the machine and software."""
    import jax
    import mujoco

    devs = ", ".join(sorted({d.platform for d in jax.devices()}))
    return (f"{platform.machine()} {platform.processor() or ''} {os.cpu_count()} cores, Python "
            f"{platform.python_version()}, jax {jax.__version__} ({devs}), mujoco {mujoco.__version__}").replace("  ",
                                                                                                               " ")


def section(name: str, body: str, command: str, runs: list[str], figures: dict[str, Path], report: Path) -> str:
    """A report section: command, date, machine, runs, the table text and its figures (copied next to the
    report, into ``figures/eval/``)."""
    fig_dir = report.parent / "figures" / "eval"
    from mjx_dlo.version import SIM_VERSION

    lines = [f"<!-- eval:{name} -->", "", f"Command: `{command}`  ",
             f"Run: {datetime.datetime.now():%Y-%m-%d %H:%M}, {machine()}; simulator version {SIM_VERSION}.", ""]
    if runs:
        cwd = f"{Path.cwd()}/"
        lines += ["Runs evaluated:", *[f"- {r}".replace(cwd, "") for r in runs], ""]  # paths as a reader's checkout
    lines.append(body.rstrip())
    for caption, path in figures.items():
        if path is None or not Path(path).is_file():
            continue
        fig_dir.mkdir(parents=True, exist_ok=True)
        dest = fig_dir / (Path(path).name if Path(path).stem == name else f"{name}-{Path(path).name}")
        shutil.copyfile(path, dest)
        lines += ["", f"![{caption}]({dest.relative_to(report.parent).as_posix()})"]
    lines += ["", f"<!-- /eval:{name} -->"]
    return "\n".join(lines)


def update(report: str | Path, sections: dict[str, str]) -> Path:
    """Write ``sections`` (name -> text from :func:`section`) into the report, replacing same-named ones."""
    report = Path(report)
    text = report.read_text() if report.is_file() else HEADER
    for name, body in sections.items():
        pat = re.compile(rf"<!-- eval:{re.escape(name)} -->.*?<!-- /eval:{re.escape(name)} -->", re.S)
        if pat.search(text):
            text = pat.sub(lambda _m, b=body: b, text)
        else:
            text = text.rstrip() + "\n\n" + body + "\n"
    report.parent.mkdir(parents=True, exist_ok=True)
    report.write_text(text.rstrip() + "\n")
    return report
