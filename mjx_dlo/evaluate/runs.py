"""Which trained runs the evaluation uses: given ones (``--runs slot=PATH``), the newest in a folder of runs
(``--outputs``), or the shipped agents (:mod:`mjx_dlo.artifacts`, the default of ``eval.py``).

A slot is a trained policy an agent needs (:data:`mjx_dlo.evaluate.agents.NEEDS`): ``position:<reward>``
(Agent_p trained with that reward; ``position`` means ``position:max``), ``orientation`` (the paper's Agent_o,
angular velocity stepped), ``orientation:one_shot`` (the authors' one-shot Agent_o), ``ac3``, ``ac6``. In a
folder of runs a slot gets the newest run folder ``<root>/<mode>/*`` holding a checkpoint whose saved config
matches it (mode; reward for ``position:<reward>``, one_shot for Agent_o; ``ac3`` / ``ac6`` take the reward
``max`` too, as the paper trained them). A missing one raises :class:`MissingRun` naming the
``python train.py`` command that makes it; :func:`train_missing` runs that command.
"""

from __future__ import annotations

import datetime
import shlex
import subprocess
import sys
from pathlib import Path

from mjx_dlo.ddpg import checkpoint as ckpt
from mjx_dlo.envs import rewards

TRAIN_MODES = ("position", "orientation", "ac3", "ac6")


class MissingRun(LookupError):
    """No trained run for some slots; the message names the commands that make them."""

    def __init__(self, slots: list[str], root: Path, train_args: list[str]):
        self.slots = slots
        lines = [f"no trained run for {', '.join(slots)} under {root}/ (a run folder with a checkpoint whose config "
                 f"matches). Train {'it' if len(slots) == 1 else 'them'} with:"]
        lines += [f"  {shlex.join(train_command(s, train_args))}" for s in slots]
        lines.append("or pass --runs SLOT=PATH, or add --train-missing to run these commands now.")
        super().__init__("\n".join(lines))


def check_slot(slot: str) -> str:
    """The canonical slot name (``position`` -> ``position:max``); ValueError for an unknown one."""
    mode, _, reward = slot.partition(":")
    if mode == "orientation" and reward in ("", "one_shot"):
        return slot
    if mode not in TRAIN_MODES or (reward and mode != "position"):
        raise ValueError(f"unknown run slot {slot!r}; choose from position[:<reward>] ({', '.join(rewards.NAMES)}), "
                         f"orientation, orientation:one_shot, ac3, ac6")
    if mode == "position":
        reward = reward or "max"
        rewards.check(reward)
        return f"position:{reward}"
    return mode


def slot_mode(slot: str) -> tuple[str, str | None]:
    """(training mode, required reward or None) of a slot."""
    mode, _, reward = check_slot(slot).partition(":")
    if mode == "orientation":
        return mode, None
    return mode, (reward or ("max" if mode in ("ac3", "ac6") else None))


def one_shot(slot: str) -> bool:
    """Whether the slot is the authors' one-shot Agent_o."""
    return check_slot(slot) == "orientation:one_shot"


def train_command(slot: str, extra: list[str] = ()) -> list[str]:
    """The ``python train.py`` command line that trains the policy of ``slot`` (plus ``extra`` overrides)."""
    mode, reward = slot_mode(slot)
    cmd = ["python", "train.py", f"agent={mode}"]
    if reward not in (None, "max"):
        cmd.append(f"reward={reward}")
    if one_shot(slot):
        cmd.append("one_shot=true")  # the authors' Agent_o, queried once when chaining MultiAC6
    return cmd + list(extra)


def parse_runs(items: list[str] | None) -> dict[str, Path]:
    """``["position=PATH", "position:mean=PATH", ...]`` -> {canonical slot: Path}; ValueError on bad items."""
    out = {}
    for item in items or []:
        slot, sep, path = item.partition("=")
        if not sep or not path:
            raise ValueError(f"--runs takes SLOT=PATH, got {item!r}")
        slot = check_slot(slot)
        p = Path(path)
        if not p.exists():
            raise FileNotFoundError(f"--runs {item}: {p} does not exist")
        out[slot] = p
    return out


def run_matches(meta: dict, slot: str) -> bool:
    """Whether a checkpoint's meta.json was made for ``slot``."""
    mode, reward = slot_mode(slot)
    if meta.get("env", {}).get("mode") != mode:
        return False
    if mode == "orientation":
        return bool(meta.get("config", {}).get("one_shot", False)) == one_shot(slot)
    return reward is None or meta.get("config", {}).get("reward", "max") == reward


def find_run(root: str | Path, slot: str) -> Path | None:
    """The newest run folder under ``root/<mode>`` whose latest checkpoint matches ``slot`` (None if none)."""
    mode, _ = slot_mode(slot)
    found = []
    for run in Path(root, mode).glob("*"):
        cks = ckpt.checkpoints(run / "checkpoints")
        if not cks:
            continue
        try:
            meta = ckpt.read_meta(cks[-1])
        except ckpt.CheckpointError:
            continue  # a corrupt run is never picked silently; pass it with --runs to see why
        if run_matches(meta, slot):
            found.append((ckpt.saved_at(cks[-1]), run))
    return max(found)[1] if found else None


def locate(slots, given: dict[str, Path], root: str | Path, train_args: list[str] = ()) -> dict[str, Path]:
    """slot -> run path for each needed slot: ``given`` first, else the newest matching run; raises MissingRun."""
    out, missing = {}, []
    for slot in dict.fromkeys(check_slot(s) for s in slots):
        path = given.get(slot) or find_run(root, slot)
        if path is None:
            missing.append(slot)
        else:
            out[slot] = path
    if missing:
        raise MissingRun(missing, Path(root), list(train_args))
    return out


def load(slot: str, path: Path, scene_hash: str | None = None):
    """The :class:`mjx_dlo.evaluate.agents.Trained` of a run, checked against the slot and (``scene_hash`` given)
    the scene it is evaluated on (CheckpointError)."""
    from mjx_dlo.evaluate.agents import Trained

    mode, reward = slot_mode(slot)
    policy = ckpt.load_policy(path, mode=mode)
    trained_on = policy.meta.get("sim", {}).get("scene_hash")
    if scene_hash is not None and trained_on is not None and trained_on != scene_hash:
        cfg = policy.meta.get("config", {})
        raise ckpt.CheckpointError(
            f"{path} was trained on another scene ({trained_on[:12]}, mesh {cfg.get('mesh', 'paper')!r}, attachment "
            f"{cfg.get('attachment', 'top')!r}) than the one evaluated ({scene_hash[:12]}): pass its --mesh and "
            "--attachment")
    got = policy.meta.get("config", {}).get("reward", "max")
    if slot.startswith("position:") and got != reward:
        raise ckpt.CheckpointError(f"{path} was trained with reward {got!r}, not {reward!r}: pass it as "
                                   f"position:{got}=PATH")
    if mode == "orientation" and bool(policy.meta.get("config", {}).get("one_shot", False)) != one_shot(slot):
        kind = "one-shot" if one_shot(slot) else "stepped"
        raise ckpt.CheckpointError(f"{path} is not a {kind} Agent_o: pass it as "
                                   f"{'orientation' if one_shot(slot) else 'orientation:one_shot'}=PATH")
    return Trained(slot=slot, path=Path(path), policy=policy)


def train_missing(slots: list[str], root: str | Path, train_args: list[str] = (), log=print) -> dict[str, Path]:
    """Run ``python train.py`` for each slot (into ``root/<mode>/<date-time>-<reward>``); slot -> run folder."""
    out = {}
    for slot in slots:
        mode, reward = slot_mode(slot)
        stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
        folder = Path(root).resolve() / mode / (f"{stamp}-{reward}" if mode == "position" else
                                                (f"{stamp}-one_shot" if one_shot(slot) else stamp))
        cmd = train_command(slot, list(train_args)) + [f"out={folder}"]
        log(f"training {slot}: {shlex.join(cmd)}")
        r = subprocess.run([sys.executable, "-m", "mjx_dlo.train", *cmd[2:]])  # train.py's module: any folder
        if r.returncode != 0:
            raise RuntimeError(f"{shlex.join(cmd)} failed with exit status {r.returncode}")
        out[slot] = folder
    return out
