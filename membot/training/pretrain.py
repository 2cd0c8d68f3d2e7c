"""Masked BC + reconstruction pretraining from Python: a ``membot train`` run built from a few fields.

Sweeps, the finetuning curves and tests train many small policies; this front end writes the
``TrainPipelineConfig`` they describe to a ``train_config.json`` and runs ``membot train --config_path=...`` on it
(``--resume=true`` from the newest checkpoint when asked), so every policy the project trains goes through the one
public command and lands in ``lerobot-train``'s checkpoint layout.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from lerobot.configs.default import DatasetConfig
from lerobot.configs.train import TrainPipelineConfig
from lerobot_policy_membot import MembotConfig

from membot.protocols import TRAIN_SEED
from membot.training.train import last_model, last_step, main

log = logging.getLogger(__name__)

# A run continues from its checkpoint only when it is the same run: these fields, and the policy's, equal the saved
# ones (steps may grow: there is no lr schedule over them). The policy fields below are filled from the dataset or
# say where the result is pushed, so they do not tell runs apart.
RUN_FIELDS = ("seed", "batch_size", "dataset.repo_id", "dataset.root", "dataset.episodes")
FILLED_POLICY_FIELDS = frozenset({"input_features", "output_features", "task_names", "new_tasks", "mapped_tasks",
                                  "sources", "task_sources", "device", "push_to_hub", "repo_id", "private", "tags",
                                  "license"})
# policy settings that say only how a trained policy acts, never read by training: runs that differ in these alone
# train the same weights, so one run's checkpoints can stand for the other's (``copy_run``)
ACTING_FIELDS = ("action_selection",)
# how long a run goes and how often it saves and logs: with no lr schedule over the steps, a run's checkpoint at step
# N is the N-step run of its other settings, whatever these say (tested), so one run's checkpoint can stand for that
LENGTH_FIELDS = ("steps", "save_freq", "log_freq")


@dataclass
class PretrainConfig:
    repo_id: str
    root: str | None = None  # None: $HF_LEROBOT_HOME/<repo_id>
    episodes: list[int] | None = None  # train on these episodes only (LeRobot's dataset.episodes); None: all
    output_dir: str = "outputs/pretrain"
    policy: MembotConfig = field(default_factory=MembotConfig)
    steps: int = 10_000
    batch_size: int = 256
    seed: int = TRAIN_SEED
    save_freq: int = 1000
    log_freq: int = 100
    progress: bool = True

    def __post_init__(self) -> None:
        for name in ("steps", "batch_size", "save_freq", "log_freq"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}={getattr(self, name)} must be >= 1")

    def train_config(self) -> TrainPipelineConfig:
        """The ``lerobot-train`` / ``membot train`` config of this run."""
        policy = dataclasses.replace(self.policy, push_to_hub=False)  # its device: None picks CUDA when present
        return TrainPipelineConfig(
            dataset=DatasetConfig(repo_id=self.repo_id, root=self.root, episodes=self.episodes), policy=policy,
            output_dir=Path(self.output_dir), steps=self.steps, batch_size=self.batch_size, seed=self.seed,
            save_freq=self.save_freq, log_freq=self.log_freq, num_workers=0)


def pretrain(cfg: PretrainConfig, resume: bool = False, on_step: Callable[[int], None] | None = None) -> Path:
    """Train through ``membot train``, checkpoint every ``save_freq`` steps, return the newest ``pretrained_model``
    folder. With ``resume``, a run that reached a checkpoint continues from it (a run stopped before its first
    checkpoint starts again). ``on_step`` hears each finished step's number, for progress shown elsewhere."""
    out = Path(cfg.output_dir)
    reached = last_step(out) if resume else 0
    if reached > 0:
        check_same_run(cfg)
        if reached >= cfg.steps:
            return last_model(out)
        args = [f"--config_path={last_model(out) / 'train_config.json'}", "--resume=true", f"--steps={cfg.steps}"]
        return main(args, progress=cfg.progress, on_step=on_step)
    if resume and out.is_dir() and any(out.iterdir()):
        if not (out / "checkpoints").is_dir():
            raise FileExistsError(f"{out} exists and is not a training run (no checkpoints/): pick another "
                                  "output_dir; nothing was removed")
        log.info("%s holds no checkpoint yet: training it from the start", out)
        shutil.rmtree(out)
    elif out.is_dir() and not any(out.iterdir()):
        out.rmdir()  # an empty folder made for the run (LeRobot refuses any existing output_dir)
    with tempfile.TemporaryDirectory() as tmp:
        cfg.train_config()._save_pretrained(Path(tmp))
        return main([f"--config_path={Path(tmp) / 'train_config.json'}"], progress=cfg.progress, on_step=on_step)


def _saved_config(cfg: PretrainConfig) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        cfg.train_config()._save_pretrained(Path(tmp))
        return json.loads((Path(tmp) / "train_config.json").read_text())


def training_key(cfg: PretrainConfig, length: bool = True) -> str:
    """What a run's weights depend on: its saved settings less its output folder and the ``ACTING_FIELDS``. Seeded
    training on one machine gives runs with the same key byte-identical weights. With ``length=False`` the
    ``LENGTH_FIELDS`` are left out too: runs with that key differ only in how far they go, so the shorter one is
    the longer one's checkpoint at its steps."""
    saved = _saved_config(cfg)
    saved.pop("output_dir", None)
    for name in ACTING_FIELDS:
        saved["policy"].pop(name, None)
    if not length:
        for name in LENGTH_FIELDS:
            saved.pop(name, None)
    return json.dumps(saved, sort_keys=True)


def saved_steps(output_dir: str | Path) -> list[int]:
    """The steps of the checkpoints a run folder holds (LeRobot's ``checkpoints/<step>/`` folders)."""
    folder = Path(output_dir) / "checkpoints"
    return sorted(int(p.name) for p in folder.iterdir() if p.name.isdigit()) if folder.is_dir() else []


def step_folder(output_dir: str | Path, step: int) -> Path:
    """The checkpoint folder of ``step`` in a run folder (LeRobot pads the step's digits); a step the run did not
    save is an error naming those it did."""
    folder = Path(output_dir) / "checkpoints"
    if step not in saved_steps(output_dir):
        raise ValueError(f"{folder} holds no checkpoint of step {step}; it has {saved_steps(output_dir)}")
    return next(p for p in folder.iterdir() if p.name.isdigit() and int(p.name) == step)


def copy_run(source: str | Path, cfg: PretrainConfig) -> Path:
    """Make the run at ``source`` (same ``training_key`` less the acting fields, and either the same steps or a
    longer run that saved a checkpoint at ``cfg.steps``) into ``cfg``'s run without training: its checkpoints up to
    ``cfg.steps`` are copied to ``cfg.output_dir``, ``last`` points at step ``cfg.steps``, and their saved configs
    take ``cfg``'s acting settings, length fields and folder. Anything at ``cfg.output_dir`` (an unfinished run) is
    replaced; returns the newest ``pretrained_model``."""
    from membot.data.writing import write_json_atomic

    source, out = Path(source), Path(cfg.output_dir)
    reached = last_step(source)
    if reached != cfg.steps and (reached < cfg.steps or cfg.steps not in saved_steps(source)):
        raise ValueError(f"{source} reached step {reached} with checkpoints at {saved_steps(source)}, not the "
                         f"{cfg.steps} steps of {out}")
    acting = {name: getattr(cfg.policy, name) for name in ACTING_FIELDS}
    length = {name: getattr(cfg, name) for name in LENGTH_FIELDS}
    staging = out.with_name(out.name + ".copying")
    shutil.rmtree(staging, ignore_errors=True)

    def left_out(folder: str, names: list[str]) -> set[str]:
        # the model card an evaluation wrote beside the weights describes the source's results, not this run's;
        # checkpoints past cfg.steps are the longer run's own
        later = ({n for n in names if n.isdigit() and int(n) > cfg.steps}
                 if Path(folder) == source / "checkpoints" else set())
        return later | {n for n in names if n == "eval_dropout.md"}

    shutil.copytree(source, staging, symlinks=True, ignore=left_out)
    if reached != cfg.steps:  # `last` names the newest step folder, relative as LeRobot writes it
        last = staging / "checkpoints" / "last"
        last.unlink()
        last.symlink_to(step_folder(staging, cfg.steps).name)
    for model in (staging / "checkpoints").glob("*/pretrained_model"):
        if model.parent.is_symlink():
            continue  # `last` points at a step folder, rewritten on its own
        policy = json.loads((model / "config.json").read_text())
        write_json_atomic(model / "config.json", {**policy, **acting})
        train = json.loads((model / "train_config.json").read_text())
        write_json_atomic(model / "train_config.json",
                          {**train, **length, "output_dir": str(out), "policy": {**train["policy"], **acting}})
    try:  # the copy must read as cfg's own run before it replaces anything
        check_same_run(dataclasses.replace(cfg, output_dir=str(staging)))
    except ValueError:
        shutil.rmtree(staging)
        raise
    if out.exists():
        shutil.rmtree(out)
    staging.rename(out)
    log.info("%s: copied from %s, which trained the same weights%s", out, source,
             f" (its checkpoint at step {cfg.steps})" if reached != cfg.steps else "")
    return last_model(out)


def _get(config: dict, dotted: str) -> object:
    for part in dotted.split("."):
        config = config.get(part) if isinstance(config, dict) else None
    return config


def check_same_run(cfg: PretrainConfig) -> None:
    """Refuse to reuse or continue a run in ``cfg.output_dir`` that was trained with other settings, or further than
    ``cfg.steps``: its checkpoints would stand for settings they were not trained with."""
    out = Path(cfg.output_dir)
    reached = last_step(out)
    if reached == 0:
        return
    saved_path = last_model(out) / "train_config.json"
    saved, fresh = json.loads(saved_path.read_text()), _saved_config(cfg)
    differ = [(f, _get(saved, f), _get(fresh, f)) for f in RUN_FIELDS if _get(saved, f) != _get(fresh, f)]
    defaults = None
    for name, value in fresh["policy"].items():
        if name not in saved["policy"]:  # a setting added since that run was saved: it ran with the default
            defaults = defaults or _saved_config(PretrainConfig(repo_id=cfg.repo_id))["policy"]
            old = defaults.get(name)
        else:
            old = saved["policy"][name]
        if name == "normalization_mapping":  # the saved one also names the feature types the data brought
            old = {k: v for k, v in (old or {}).items() if k in value}
        if name == "pretrained_path" and old and Path(old).resolve().is_relative_to(out.resolve()):
            continue  # a resumed run saves its own checkpoint as its start
        if name not in FILLED_POLICY_FIELDS and old != value:
            differ.append((f"policy.{name}", old, value))
    if differ:
        shown = "; ".join(f"{name}: trained with {old!r}, asked {new!r}" for name, old, new in differ[:6])
        raise ValueError(f"{out} holds a run with other settings ({saved_path}): {shown}"
                         f"{f' (and {len(differ) - 6} more)' if len(differ) > 6 else ''}. Use another output or "
                         "work folder, or remove that run")
    if reached > cfg.steps:
        raise ValueError(f"{out} holds a run trained to step {reached}, past the {cfg.steps} steps asked: use "
                         "another output or work folder, or ask for its steps")
