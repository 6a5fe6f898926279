"""The training CLI: ``python train.py agent=position num_envs=256`` (or ``python -m mjx_dlo.train ...``).

Agents: ``agent=position`` (Agent_p), ``orientation`` (Agent_o, no bar physics: seconds), ``ac3``, ``ac6``.
Any field of ``mjx_dlo/conf/config.yaml`` can be overridden, e.g. ``reward=mean goals=unseen episodes=50
episode_length=100 seed=3 delta=0.03 out=runs/p1``; ``ddpg=authors`` selects the authors' 32-worker scheme
(gradients summed). ``resume=true`` continues a run from its last checkpoint (``out=...``, or the newest run
of that agent under ``outputs/``) and gives the same result as an uninterrupted run; Ctrl-C saves a checkpoint
before exiting.

A run folder holds ``config.yaml``, ``metrics.csv`` (one row per progress update), TensorBoard logs in
``tb/`` and ``checkpoints/step-*``; ``mjx_dlo.ddpg.load_policy(folder)`` loads the trained actor.
"""

from __future__ import annotations

import csv
import dataclasses
import datetime
import sys
import typing
from pathlib import Path

import hydra
from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf

from mjx_dlo.ddpg.train import TrainConfig


@dataclasses.dataclass(frozen=True)
class RunConfig(TrainConfig):
    """The CLI's config: a TrainConfig plus where the run lives."""

    out: str | None = None  # run folder; None: outputs/<mode>/<date-time>-s<seed> (resume: the newest one)
    resume: bool = False  # continue from the run folder's last checkpoint
    progress: bool = True  # show a progress bar
    tensorboard: bool = True  # write TensorBoard logs to <out>/tb


def _schema() -> type:
    """RunConfig as a mutable dataclass: Hydra's structured-config schema (type-checks every override; a frozen
    dataclass would make the composed config read-only)."""
    hints = typing.get_type_hints(RunConfig)
    return dataclasses.make_dataclass("RunSchema", [(f.name, hints[f.name], dataclasses.field(default=f.default))
                                                    for f in dataclasses.fields(RunConfig)])


ConfigStore.instance().store(name="run_schema", node=_schema())

#: Scalars shown in the progress bar: (metric, label, format). ``success``: fraction of environment steps within
#: delta of the goal in the last chunk; ``episode_success``: fraction of the last finished episodes that got there.
BAR = (("success", "succ", ".2f"), ("episode_success", "ep_succ", ".2f"), ("reward", "rew", ".3f"),
       ("sps", "tr/s", ".0f"))
#: Per-episode scalars: logged only when episodes ended in the chunk (blank in the CSV otherwise).
EPISODE_KEYS = ("episode_return", "episode_success", "episode_final_error")


def run_folder(cfg: RunConfig) -> Path:
    """The run folder: ``out``; for a new run by default a fresh ``outputs/<mode>/<date-time>-s<seed>``; with
    ``resume`` by default the newest run of this mode that holds a checkpoint."""
    if cfg.out is not None:
        return Path(cfg.out)
    base = Path("outputs") / cfg.mode
    if cfg.resume:
        runs = sorted((p for p in base.glob("*") if (p / "checkpoints").is_dir()), key=lambda p: p.stat().st_mtime)
        if not runs:
            raise FileNotFoundError(f"resume=true: no run with checkpoints under {base}; pass out=<run folder>")
        return runs[-1]
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    folder, i = base / f"{stamp}-s{cfg.seed}", 1
    while folder.exists():
        folder, i = base / f"{stamp}-s{cfg.seed}-{i}", i + 1
    return folder


class Logs:
    """Progress bar, CSV and TensorBoard, all fed the same scalars by ``__call__(step, metrics)``."""

    def __init__(self, folder: Path, total: int, start: int, cfg: RunConfig):
        from tqdm import tqdm

        self.csv_path = folder / "metrics.csv"
        self._trim_csv(start)
        self.writer = None
        if cfg.tensorboard:
            from tensorboardX import SummaryWriter

            self.writer = SummaryWriter(str(folder / "tb"), purge_step=start if start else None)
        self.bar = tqdm(total=total, initial=start, unit="step", desc=cfg.mode, disable=not cfg.progress,
                        dynamic_ncols=True, mininterval=0.5)
        self.fields = None
        self.last_episode: dict = {}

    def _trim_csv(self, start: int) -> None:
        """On resume, drop rows written after the checkpoint (they are computed again)."""
        if not self.csv_path.is_file():
            return
        with open(self.csv_path, newline="") as f:
            rows = list(csv.DictReader(f))
        if rows:
            fields = list(rows[0].keys())
            with open(self.csv_path, "w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=fields)
                w.writeheader()
                w.writerows(r for r in rows if int(float(r["step"])) <= start)

    def __call__(self, step: int, m: dict) -> None:
        ended = m.get("episodes_ended", 0) > 0
        if ended:
            self.last_episode = {k: m[k] for k in EPISODE_KEYS if k in m}
        row = {"step": step, **{k: ("" if k in EPISODE_KEYS and not ended else v) for k, v in m.items()}}
        if self.fields is None:
            self.fields = list(row)
            new = not self.csv_path.is_file() or self.csv_path.stat().st_size == 0
            self._f = open(self.csv_path, "a", newline="")
            self._csv = csv.DictWriter(self._f, fieldnames=self.fields, extrasaction="ignore")
            if new:
                self._csv.writeheader()
        self._csv.writerow(row)
        self._f.flush()
        if self.writer is not None:
            for k, v in m.items():
                if ended or k not in EPISODE_KEYS:
                    self.writer.add_scalar(f"train/{k}", v, step)
        shown = {**{k: v for k, v in m.items() if k not in EPISODE_KEYS}, **self.last_episode}
        self.bar.set_postfix_str(f"ep {m['episode']:.1f} " + " ".join(f"{lab} {shown[k]:{fmt}}" for k, lab, fmt in BAR
                                                                     if k in shown))
        self.bar.update(step - self.bar.n)

    def close(self) -> None:
        self.bar.close()
        if self.writer is not None:
            self.writer.close()
        if self.fields is not None:
            self._f.close()


def run(cfg: RunConfig) -> dict:
    from mjx_dlo.ddpg import checkpoint as ckpt
    from mjx_dlo.ddpg import train as train_lib
    from mjx_dlo.envs import goals

    goals.enable_compile_cache()
    folder = run_folder(cfg)
    if not cfg.resume and ckpt.checkpoints(folder / "checkpoints"):
        raise ckpt.CheckpointError(f"{folder} already holds a run: pass resume=true to continue it, or another out")
    tcfg = TrainConfig(**{f.name: getattr(cfg, f.name) for f in dataclasses.fields(TrainConfig)})
    env = train_lib.make_env(tcfg, progress=cfg.progress)
    print(train_lib.describe(tcfg, env))
    print(f"run folder: {folder}")
    found = ckpt.checkpoints(folder / "checkpoints") if cfg.resume else []
    start = 0
    if found:  # check before touching the run folder
        meta = ckpt.read_meta(found[-1])
        train_lib.check_resumable({**meta, "path": str(found[-1])}, tcfg, env)
        start = meta["step"]
    folder.mkdir(parents=True, exist_ok=True)
    OmegaConf.save(OmegaConf.structured(cfg), folder / "config.yaml")
    logs = Logs(folder, cfg.episodes * env.episode_length, start, cfg)
    try:
        state, summary = train_lib.train(tcfg, env, out=folder, resume=cfg.resume, progress_fn=logs,
                                         log=logs.bar.write if cfg.progress else print)
    finally:
        logs.close()
    line = f"{summary['episodes']:.1f} episodes in {summary['seconds']:.1f} s (+{summary['compile_s']:.1f} s compile)"
    print(line + f"; checkpoint {summary['checkpoint']}")
    if "eval" in summary:
        e = summary["eval"]
        print(f"evaluation on {e['n']} goals: success {e['success_rate']:.3f}, error {e['mean_error']:.4f} "
              f"+- {e['std_error']:.4f} (min {e['min_error']:.4f})")
    return summary


#: The Hydra configs (inside the package, so that an installed mjx_dlo trains from any folder).
CONF = Path(__file__).resolve().parent / "conf"


@hydra.main(version_base=None, config_path=str(CONF), config_name="config")
def main(dcfg: DictConfig) -> None:
    from mjx_dlo.ddpg import CheckpointError

    try:
        cfg = RunConfig(**OmegaConf.to_container(dcfg, resolve=True))
        summary = run(cfg)
    except (CheckpointError, FileNotFoundError, FloatingPointError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(2) from None
    if summary["interrupted"]:
        raise SystemExit(130)


if __name__ == "__main__":
    main()
