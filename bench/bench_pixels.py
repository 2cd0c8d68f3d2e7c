"""What pixels cost: pretraining samples/s and evaluation env steps/s with a camera, against states only, in one run.

    python bench/bench_pixels.py [--size 64] [--steps 20] [--episodes 4]      (make bench-pixels)

Both sides use the pixel run's settings (``make results-pixels``: MetaWorld plate-slide-v3, the corner camera,
conv channels [16, 16, 16], batch 32, one thread per process as the sweep's workers have). training: MEMBOT
LSTM (Partial-10) and the memoryless encoder policy, one optimizer step on a batch of windows drawn from the
in-memory windows, on the pixel dataset (proprioception + camera) and on the state dataset (the 39-dim frame);
a sample is one window. evaluation: ``run_episodes`` of a just-initialised checkpoint (it fails, so every episode
runs the whole horizon) in the pixel env (rendering every step) and in the state env, the raw rate. Needs an
offscreen context: MUJOCO_GL=egl on a headless machine (the Makefile sets it).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

import torch  # noqa: E402
from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: E402

from membot.checkpoints import load_pretrained  # noqa: E402
from membot.data.metaworld import CollectMetaWorldConfig, collect_metaworld  # noqa: E402
from membot.dropout import DropoutConfig  # noqa: E402
from membot.evaluation.rollout import CheckpointPolicy, EnvCache, eval_options, run_episodes  # noqa: E402
from membot.protocols import get_protocol  # noqa: E402
from membot.results import machine, write_result  # noqa: E402
from membot.training.train import main as membot_train  # noqa: E402
from membot.training.windows import EpisodeWindows, window_deltas  # noqa: E402

TASK = "plate-slide-v3"
CAMERA = "corner"
BATCH = 32
METHODS = {"membot_lstm_partial10": ["--policy.history=partial", "--policy.history_steps=10",
                                     "--policy.observer_input_prev_action=true"],
           "memoryless_encoder": ["--policy.observer=none", "--policy.history=partial", "--policy.history_steps=1",
                                  "--policy.observer_input_mask=false", "--policy.observer_input_prev_action=false"]}


def checkpoint(root: Path, repo_id: str, method: str, pixels: bool, out: Path) -> Path:
    """A one-step checkpoint: the policy, processors and windows the timings use."""
    extra = ["--policy.image_channels=[16,16,16]", "--policy.sensor_masks=true",
             "--policy.recon_target=environment_state"] \
        if pixels else []
    return membot_train([f"--dataset.repo_id={repo_id}", f"--dataset.root={root}", "--policy.type=membot",
                         *METHODS[method], *extra, "--policy.device=cpu", "--policy.push_to_hub=false", "--steps=1",
                         f"--batch_size={BATCH}", "--save_freq=1", "--num_workers=0", f"--output_dir={out}"],
                        progress=False)


def train_samples_per_s(ckpt: Path, root: Path, repo_id: str, steps: int) -> float:
    policy, pre, _ = load_pretrained(ckpt)
    windows = EpisodeWindows(LeRobotDataset(repo_id, root=root), window_deltas(policy))
    optimizer = torch.optim.Adam(policy.parameters(), lr=3e-4)
    rng = np.random.default_rng(0)
    policy.train()

    def step() -> None:
        loss = policy.bc_losses(pre(windows.sample(BATCH, rng)))["loss"]
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    step()  # first-call allocations are not timed
    start = time.perf_counter()
    for _ in range(steps):
        step()
    return steps * BATCH / (time.perf_counter() - start)


def env_steps_per_s(ckpt: Path, episodes: int, pixel_env: dict) -> tuple[float, int]:
    policy = CheckpointPolicy.load(str(ckpt), TASK)
    envs = EnvCache(get_protocol("standard").eval_max_steps, **pixel_env).get(TASK, episodes)
    options = eval_options(get_protocol("standard"), 0, DropoutConfig("iid", 0.5))
    run_episodes(policy, envs[:1], [0], options)  # builds the scene's GPU buffers: not timed
    start = time.perf_counter()
    records = run_episodes(policy, envs, list(range(episodes)), options)
    steps = sum(r.length for r in records)
    return steps / (time.perf_counter() - start), steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--size", type=int, default=64, help="camera image size, pixels a side")
    parser.add_argument("--steps", type=int, default=20, help="timed training steps per method and input")
    parser.add_argument("--episodes", type=int, default=4, help="evaluation episodes per env (stepped together)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    pixel_env = {"cameras": [CAMERA], "image_size": args.size, "state": "proprio", "dropout_group": "cameras"}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        data = {
            "pixels": collect_metaworld(CollectMetaWorldConfig(
                tasks=[TASK], episodes=4, cameras=[CAMERA], image_size=args.size, state="proprio",
                repo_id="local/bench_pixels", root=str(tmp / "pixels"), progress=False)),
            "states": collect_metaworld(CollectMetaWorldConfig(
                tasks=[TASK], episodes=4, repo_id="local/bench_states", root=str(tmp / "states"), progress=False)),
        }
        repo = {"pixels": "local/bench_pixels", "states": "local/bench_states"}
        rows, ckpts = [], {}
        for method in METHODS:
            rate = {}
            for kind in ("states", "pixels"):
                ckpts[method, kind] = checkpoint(data[kind], repo[kind], method, kind == "pixels",
                                                 tmp / f"{method}_{kind}")
                rate[kind] = train_samples_per_s(ckpts[method, kind], data[kind], repo[kind], args.steps)
            rows.append({"method": method, "state_samples_per_s": round(rate["states"], 1),
                         "pixel_samples_per_s": round(rate["pixels"], 1),
                         "ratio": round(rate["pixels"] / rate["states"], 3)})
        ckpt_pix, ckpt_state = ckpts["membot_lstm_partial10", "pixels"], ckpts["membot_lstm_partial10", "states"]
        state_rate, state_steps = env_steps_per_s(ckpt_state, args.episodes, {})
        pixel_rate, pixel_steps = env_steps_per_s(ckpt_pix, args.episodes, pixel_env)
    payload = {
        "benchmark": "pixels",
        "command": f"python bench/bench_pixels.py --size {args.size} --steps {args.steps} --episodes {args.episodes}",
        "task": TASK, "camera": CAMERA, "image_size": args.size, "batch_size": BATCH, "threads": 1,
        "training": rows, "eval_state_steps_per_s": round(state_rate, 1),
        "eval_pixel_steps_per_s": round(pixel_rate, 1),
        "eval_steps": {"states": state_steps, "pixels": pixel_steps}, "mujoco_gl": os.environ.get("MUJOCO_GL"),
        "machine": machine(),
    }
    table = "\n".join(f"| {r['method']} | {r['state_samples_per_s']:.0f} | {r['pixel_samples_per_s']:.0f} | "
                      f"{r['ratio']:.2f} |" for r in rows)
    md = f"""# What pixels cost (`make bench-pixels`)

Command: `{payload['command']}`. MetaWorld {TASK}; pixels: the {CAMERA} camera at {args.size}x{args.size} with
proprioception (8 entries), conv channels [16, 16, 16], a mask per sensor, the environment state
reconstructed; states: the 39-dim frame.
One thread per process, as the sweep's workers. Machine: {payload['machine']['cpu']}, {payload['machine']['cores']}
cores.

Pretraining, samples (windows) per second, batch {BATCH}:

| method | states | pixels | pixels / states |
|---|---|---|---|
{table}

Evaluation (`run_episodes`, MEMBOT LSTM (Partial-10), {args.episodes} envs stepped together, p = 0.5):

| env | env steps/s | vs states |
|---|---|---|
| states (the raw rate) | {state_rate:.0f} | 1.00 |
| pixels (rendering {CAMERA} every step) | {pixel_rate:.0f} | {pixel_rate / state_rate:.2f} |
"""
    write_result("bench_pixels", payload, md)


if __name__ == "__main__":
    main()
