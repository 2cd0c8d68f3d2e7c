"""``membot train``: ``lerobot-train``'s config and checkpoint layout, fed by in-memory windows.

It takes the same ``TrainPipelineConfig`` (``membot train --config_path=train.yaml`` works as ``lerobot-train
--config_path=train.yaml`` does) and writes the same ``checkpoints/<step>/{pretrained_model,training_state}`` folders
with LeRobot's own ``save_checkpoint``, so ``--policy.path``, ``lerobot-eval`` and ``--resume=true`` read them. The
difference is the data path: state windows come from ``EpisodeWindows`` (the same batches, tested key by key), which on
a CPU is thousands of times faster to draw than LeRobot's loader. Batches come from one generator seeded by ``seed``
whose state is saved beside LeRobot's training state (which restores the optimizer and the torch RNG), so a resumed
run continues exactly. ``membot eval-dropout`` trains its methods through this same command.

Several processes (``accelerate launch --multi_gpu --num_processes=N $(which membot) train ...``: GPUs, or CPU
processes over gloo with ``--policy.device=cpu``) train one policy with DDP as ``lerobot-train`` does: every rank
draws the same global batch of ``N x batch_size`` windows from the shared generator and trains on its own slice, so
the run sees the windows of a one-process run with batch ``N x batch_size``. Ranks other than 0 draw their own frame
masks (torch seeded from seed, rank and the starting step). Only the main process logs and writes checkpoints.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from lerobot.common.train_utils import (
    get_step_checkpoint_dir,
    load_training_state,
    save_checkpoint,
    should_save_checkpoint,
    update_last_checkpoint,
)
from lerobot.configs.train import TrainPipelineConfig
from lerobot.optim.factory import make_optimizer_and_scheduler
from lerobot.policies.factory import make_policy, make_pre_post_processors
from lerobot.utils.constants import (
    CHECKPOINTS_DIR,
    LAST_CHECKPOINT_LINK,
    TRAINING_STATE_DIR,
    TRAINING_STEP,
)
from lerobot.utils.device_utils import get_safe_torch_device
from lerobot.utils.random_utils import set_seed
from tqdm.auto import tqdm

from membot.hub import open_dataset
from membot.paths import MODEL_DIR, last_model
from membot.training.windows import EpisodeWindows, fit_input_maps, window_deltas

log = logging.getLogger(__name__)
BATCH_RNG = "batch_rng.json"  # in training_state/: the state of the generator that draws the windows


def last_step(output_dir: str | Path) -> int:
    """The step of a run's newest checkpoint, 0 when it saved none."""
    path = Path(output_dir) / CHECKPOINTS_DIR / LAST_CHECKPOINT_LINK / TRAINING_STATE_DIR / TRAINING_STEP
    return int(json.loads(path.read_text())["step"]) if path.is_file() else 0


def train(cfg: TrainPipelineConfig, progress: bool = True, on_step: Callable[[int], None] | None = None) -> Path:
    """Train (or resume) a membot policy; returns the last checkpoint's ``pretrained_model`` folder. ``on_step`` hears
    each finished step's number (and a resumed run's starting step), for progress shown elsewhere."""
    _check_membot(cfg, loaded=False)
    cfg.validate()  # LeRobot's own checks; --policy.path and --resume load the saved config here
    _check_membot(cfg, loaded=True)
    accelerator = _accelerator(cfg.policy.device)
    main_process, rank, ranks = accelerator.is_main_process, accelerator.process_index, accelerator.num_processes
    set_seed(cfg.seed)
    dataset = open_dataset(cfg.dataset.repo_id, root=cfg.dataset.root, revision=cfg.dataset.revision,
                           episodes=cfg.dataset.episodes)  # state windows: no video decoder
    if cfg.dataset.episodes is not None and dataset.num_frames == 0:
        raise ValueError(f"dataset.episodes={cfg.dataset.episodes} selects no frames of {cfg.dataset.repo_id}")
    policy = make_policy(cfg=cfg.policy, ds_meta=dataset.meta)
    pre, post = make_pre_post_processors(
        policy_cfg=cfg.policy, pretrained_path=cfg.policy.pretrained_path,
        **({"preprocessor_overrides": {"device_processor": {"device": accelerator.device.type}}} if cfg.resume
           else {"dataset_stats": dataset.meta.stats}))
    config = policy.config
    windows = EpisodeWindows(dataset, window_deltas(policy))
    if not cfg.resume:
        fit_input_maps(policy, pre, windows)
    optimizer, scheduler = make_optimizer_and_scheduler(cfg, policy)
    rng = np.random.default_rng(cfg.seed)
    step = 0
    if cfg.resume:
        step, optimizer, scheduler = load_training_state(cfg.checkpoint_path, optimizer, scheduler)
        rng.bit_generator.state = json.loads((Path(cfg.checkpoint_path) / TRAINING_STATE_DIR / BATCH_RNG).read_text())
        if main_process:
            log.info("resumed %s at step %d", cfg.output_dir, step)
    if rank > 0:  # each rank masks its windows with its own draws
        torch.manual_seed(cfg.seed + rank + 7919 * step)
    policy, optimizer = accelerator.prepare(policy, optimizer)
    if main_process and ranks > 1:
        log.info("training on %d processes (%s), %d windows per process per step", ranks,
                 accelerator.distributed_type, cfg.batch_size)
    clip = cfg.optimizer.grad_clip_norm if cfg.optimizer is not None else config.optimizer_grad_clip_norm
    output_dir = Path(cfg.output_dir)
    last = None
    policy.train()
    bar = tqdm(total=cfg.steps, initial=step, desc=f"train membot {config.observer}", unit="step",
               disable=not (progress and main_process))
    if on_step is not None:
        on_step(step)
    t0 = time.perf_counter()
    while step < cfg.steps:
        batch = windows.sample(cfg.batch_size * ranks, rng)  # the global batch; this rank trains on its slice
        if ranks > 1:
            batch = {k: v[rank * cfg.batch_size:(rank + 1) * cfg.batch_size] for k, v in batch.items()}
        loss, info = policy.forward(pre(batch))
        if not torch.isfinite(loss):
            raise FloatingPointError(f"loss became {loss.item()} at step {step}; last checkpoint: {last or 'none'}")
        optimizer.zero_grad(set_to_none=True)
        accelerator.backward(loss)
        accelerator.clip_grad_norm_(policy.parameters(), clip)
        optimizer.step()
        if scheduler is not None:
            scheduler.step()
        step += 1
        bar.update(1)
        if on_step is not None:
            on_step(step)
        if main_process and (step % cfg.log_freq == 0 or step == cfg.steps):
            bar.set_postfix(loss=f"{loss.item():.3f}", bc=f"{info['bc_nll']:.3f}", rec=f"{info['recon_mse']:.3f}")
            log.info("step %d loss %.4f bc_nll %.4f recon_mse %.4f (%.1f steps/s)", step, loss.item(),
                     info["bc_nll"], info["recon_mse"], step / max(time.perf_counter() - t0, 1e-9))
        if cfg.save_checkpoint and should_save_checkpoint(step, cfg.save_freq, cfg.steps):
            checkpoint = get_step_checkpoint_dir(output_dir, cfg.steps, step)
            if main_process:
                save_checkpoint(checkpoint, step, cfg, accelerator.unwrap_model(policy), optimizer, scheduler, pre,
                                post, num_processes=ranks, batch_size=cfg.batch_size)
                (checkpoint / TRAINING_STATE_DIR / BATCH_RNG).write_text(json.dumps(rng.bit_generator.state))
                update_last_checkpoint(checkpoint)
            accelerator.wait_for_everyone()
            last = checkpoint / MODEL_DIR
    bar.close()
    # the newest checkpoint, also when this run saved none (already at cfg.steps, or save_checkpoint off)
    return last if last is not None else last_model(output_dir)


def _check_membot(cfg: TrainPipelineConfig, loaded: bool) -> None:
    """Only membot policies: a --policy.type is checked at once, a --policy.path / --resume config once loaded."""
    if cfg.policy is None and not loaded:
        return
    if cfg.policy is None or cfg.policy.type != "membot":
        kind = None if cfg.policy is None else cfg.policy.type
        raise ValueError(f"membot train trains --policy.type=membot (got {kind!r}); use lerobot-train for others")


def _accelerator(device: str | None):
    """LeRobot's Accelerator settings (DDP that tolerates unused heads, the scheduler stepped once per step), on
    the CPU when the policy asks for it; one process when not launched by ``accelerate launch``."""
    from accelerate import Accelerator
    from accelerate.utils import DistributedDataParallelKwargs

    want = get_safe_torch_device(device or "cpu")  # a device this machine lacks is a clear error
    accelerator = Accelerator(step_scheduler_with_optimizer=False, cpu=want.type == "cpu",
                              kwargs_handlers=[DistributedDataParallelKwargs(find_unused_parameters=True)])
    if accelerator.device.type != want.type:  # accelerate keeps the first device a process trained on
        raise RuntimeError(f"policy.device={device!r}, but this process already trained on "
                           f"{accelerator.device.type}: train on {want.type} in a new process")
    return accelerator


def main(args: list[str], progress: bool = True, on_step: Callable[[int], None] | None = None) -> Path:
    """``membot train ARGS``: parsed exactly as ``lerobot-train ARGS`` is (LeRobot's parser, plugins, --config_path,
    --policy.path, --resume)."""
    import sys

    from lerobot.configs import parser
    from lerobot.utils.import_utils import register_third_party_plugins

    register_third_party_plugins()
    result: dict[str, Path] = {}

    def run(cfg) -> None:
        result["path"] = train(cfg, progress=progress, on_step=on_step)

    run.__annotations__ = {"cfg": TrainPipelineConfig}  # LeRobot's parser reads the config class from here
    argv = sys.argv
    sys.argv = ["membot train", *args]
    try:
        parser.wrap()(run)()
    except SystemExit as e:
        # LeRobot's parser prints draccus' wrapper and exits; the config's own message (naming the field) is the
        # innermost cause
        cause = e.__context__
        while cause is not None and (cause.__cause__ or cause.__context__) is not None:
            cause = cause.__cause__ or cause.__context__
        if isinstance(cause, ValueError):
            raise ValueError(str(cause)) from e
        raise
    finally:
        sys.argv = argv
    return result["path"]
