"""Masked BC + reconstruction pretraining on in-memory LeRobot windows (what sweeps use to train many methods).

It builds the policy and its processors with LeRobot's own factories (``make_policy``,
``make_pre_post_processors`` with the dataset stats), runs the loss of ``MembotPolicy.forward`` with Adam
and gradient clipping as ``lerobot-train`` does, and saves the same ``pretrained_model`` folder
(config, safetensors weights, processors), so ``--policy.path``, ``lerobot-eval`` and ``make eval-dropout``
load either. The difference is the data path: ``EpisodeWindows`` instead of ``LeRobotDataset`` windows.

Checkpoints are written to a temporary folder and moved into place; ``resume`` continues from the last one
with the same optimizer and RNG state.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.policies.factory import make_policy, make_pre_post_processors
from lerobot.utils.constants import ACTION, OBS_STATE
from lerobot_policy_membot import MembotConfig
from tqdm.auto import tqdm

from membot.checkpoints import save_checkpoint
from membot.paths import TRAINING_STATE, model_dir
from membot.training.windows import EpisodeWindows

log = logging.getLogger(__name__)


@dataclass
class PretrainConfig:
    repo_id: str
    root: str | None = None  # None: $HF_LEROBOT_HOME/<repo_id>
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


def _save(output_dir: Path, policy, pre, post, optimizer, step: int, rng: np.random.Generator, log_rows) -> None:
    state = {"step": step, "optimizer": optimizer.state_dict(), "numpy_rng": rng.bit_generator.state,
             "torch_rng": torch.get_rng_state(), "log": log_rows}
    save_checkpoint(output_dir, policy, pre, post, state, TRAINING_STATE)


def pretrain(cfg: PretrainConfig, resume: bool = False, on_step: Callable[[int], None] | None = None) -> Path:
    """Train, checkpoint every ``save_freq`` steps, return the final ``pretrained_model`` folder. ``on_step`` hears
    each finished step's number (and a resumed run's starting step), for progress shown elsewhere."""
    out = Path(cfg.output_dir)
    dataset = LeRobotDataset(cfg.repo_id, root=cfg.root, video_backend="pyav")
    policy_cfg = dataclasses.replace(cfg.policy)
    policy_cfg.device = "cpu"
    policy_cfg.push_to_hub = False
    state = None
    if resume and (out / TRAINING_STATE).is_file():
        from membot.checkpoints import load_pretrained

        policy, pre, post = load_pretrained(model_dir(out))
        state = torch.load(out / TRAINING_STATE, weights_only=False)
    else:
        torch.manual_seed(cfg.seed)
        policy = make_policy(policy_cfg, ds_meta=dataset.meta)
        pre, post = make_pre_post_processors(policy.config, dataset_stats=dataset.meta.stats)
    policy.train()
    windows = EpisodeWindows(dataset, {OBS_STATE: policy.config.observation_delta_indices,
                                       ACTION: policy.config.action_delta_indices})
    optimizer = torch.optim.Adam(policy.parameters(), lr=policy.config.optimizer_lr)
    rng = np.random.default_rng(cfg.seed)
    step, rows = 0, []
    if state is not None:
        optimizer.load_state_dict(state["optimizer"])
        rng.bit_generator.state = state["numpy_rng"]
        torch.set_rng_state(state["torch_rng"])
        step, rows = state["step"], state["log"]
        log.info("resumed %s at step %d", out, step)

    bar = tqdm(total=cfg.steps, initial=step, disable=not cfg.progress, desc=f"pretrain {policy.config.observer}")
    if on_step is not None:
        on_step(step)
    t0 = time.perf_counter()
    while step < cfg.steps:
        batch = pre(windows.sample(cfg.batch_size, rng))
        loss, info = policy.forward(batch)
        if not torch.isfinite(loss):
            raise FloatingPointError(f"loss became {loss.item()} at step {step}; last good checkpoint in {out}")
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), policy.config.optimizer_grad_clip_norm)
        optimizer.step()
        step += 1
        bar.update(1)
        if on_step is not None:
            on_step(step)
        if step % cfg.log_freq == 0 or step == cfg.steps:
            rows.append({"step": step, "loss": loss.item(), **info, "seconds": time.perf_counter() - t0})
            bar.set_postfix(loss=f"{loss.item():.3f}", bc=f"{info['bc_nll']:.3f}", rec=f"{info['recon_mse']:.3f}")
        if step % cfg.save_freq == 0 or step == cfg.steps:
            _save(out, policy, pre, post, optimizer, step, rng, rows)
    bar.close()
    return model_dir(out)
