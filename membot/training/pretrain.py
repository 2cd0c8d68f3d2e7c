"""Masked BC + reconstruction pretraining from Python: a ``membot train`` run built from a few fields.

Sweeps, the finetuning curves and tests train many small policies; this front end writes the
``TrainPipelineConfig`` they describe to a ``train_config.json`` and runs ``membot train --config_path=...`` on it
(``--resume=true`` from the newest checkpoint when asked), so every policy the project trains goes through the one
public command and lands in ``lerobot-train``'s checkpoint layout.
"""

from __future__ import annotations

import dataclasses
import logging
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from lerobot.configs.default import DatasetConfig
from lerobot.configs.train import TrainPipelineConfig
from lerobot_policy_membot import MembotConfig

from membot.training.train import last_model, last_step, main

log = logging.getLogger(__name__)


@dataclass
class PretrainConfig:
    repo_id: str
    root: str | None = None  # None: $HF_LEROBOT_HOME/<repo_id>
    episodes: list[int] | None = None  # train on these episodes only (LeRobot's dataset.episodes); None: all
    output_dir: str = "outputs/pretrain"
    policy: MembotConfig = field(default_factory=MembotConfig)
    steps: int = 10_000
    batch_size: int = 256
    seed: int = 1000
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

