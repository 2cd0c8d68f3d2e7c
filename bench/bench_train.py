"""Training throughput per observer, diag_ssm scan vs loop, and select_action latency (make bench-train).

    python bench/bench_train.py [--iters N]

1. Train step (forward + backward + Adam) of MembotPolicy on batches of 256 windows of length 10 and 150,
   shaped like LeRobot's (observation window W, action window W + 1), random masks on. Reported as
   steps/s and samples/s (windows per second). Model compute only.
2. Data loading for the same batches: LeRobotDataset windows via a DataLoader (num_workers=0), and
   membot's in-memory EpisodeWindows (the same batches) beside it.
3. diag_ssm: its blocked parallel scan (hand-written backward) against its own sequential loop (autograd
   through every step), observer forward + backward at length 150.
4. select_action latency for a batch of 10 envs (preprocessed batch; median of many calls).
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import torch
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.utils.constants import ACTION, OBS_STATE
from lerobot_policy_membot import MembotConfig, MembotPolicy
from lerobot_policy_membot.observers import make_observer
from lerobot_policy_membot.processor_membot import OBS_AVAILABLE

from membot.evaluation.methods import PREV_ACTION
from membot.results import machine, write_result

OBSERVERS = ["lstm", "gru", "ssm", "diag_ssm", "none"]
BATCH = 256


def build(observer: str, window: int, history: str = "partial", **kw) -> MembotPolicy:
    cfg = MembotConfig(device="cpu", observer=observer, history=history, history_steps=window,
                       task_names=[f"t{i}" for i in range(5)], **{**PREV_ACTION, **kw})
    cfg.input_features = {OBS_STATE: PolicyFeature(FeatureType.STATE, (39,))}
    cfg.output_features = {ACTION: PolicyFeature(FeatureType.ACTION, (4,))}
    return MembotPolicy(cfg)


def timed(fn, iters: int, warmup: int = 2) -> float:
    for _ in range(warmup):
        fn()
    start = time.perf_counter()
    for _ in range(iters):
        fn()
    return (time.perf_counter() - start) / iters


def train_step_time(observer: str, window: int, iters: int) -> float:
    torch.manual_seed(0)
    policy = build(observer, window).train()
    optim = torch.optim.Adam(policy.parameters(), lr=1e-4)
    batch = {OBS_STATE: torch.randn(BATCH, window, 39), ACTION: torch.rand(BATCH, window + 1, 4) * 2 - 1,
             "task_index": torch.randint(0, 5, (BATCH,))}

    def step():
        loss, _ = policy.forward(batch)
        optim.zero_grad()
        loss.backward()
        optim.step()

    return timed(step, iters)


def data_time(window: int, iters: int, root: Path) -> float:
    from membot.data.summary import load_local_dataset

    delta = [i / 80 for i in range(1 - window, 1)]
    ds = load_local_dataset("local/bench", root, delta_timestamps={OBS_STATE: delta,
                                                                   ACTION: [-window / 80, *delta]})
    loader = iter(torch.utils.data.DataLoader(ds, batch_size=BATCH, shuffle=True, num_workers=0))
    return timed(lambda: next(loader), iters, warmup=1)


def fast_data_time(window: int, iters: int, root: Path) -> float:
    """The same batches from membot's in-memory windows (what ``membot.training.pretrain`` uses)."""
    import numpy as np

    from membot.data.summary import load_local_dataset
    from membot.training.windows import EpisodeWindows

    windows = EpisodeWindows(load_local_dataset("local/bench", root),
                             {OBS_STATE: list(range(1 - window, 1)), ACTION: list(range(-window, 1))})
    rng = np.random.default_rng(0)
    return timed(lambda: windows.sample(BATCH, rng), max(iters, 20), warmup=1)


def scan_times(batch: int, iters: int) -> tuple[float, float]:
    torch.manual_seed(0)
    obs = make_observer("diag_ssm", 133, 128, 128)
    x = torch.randn(batch, 150, 133)

    def run(parallel: bool):
        obs.parallel = parallel
        obs.forward_sequence(x).sum().backward()

    return timed(lambda: run(True), iters), timed(lambda: run(False), iters)


def recurrence_times(batch: int, iters: int) -> tuple[float, float]:
    """The recurrence alone: h from (a, b) of shape (batch, 150, 128), forward + backward."""
    from lerobot_policy_membot.observers import linear_scan

    torch.manual_seed(0)
    a0, b0 = torch.sigmoid(torch.randn(batch, 150, 128) + 2), torch.randn(batch, 150, 128)

    def loop(a, b):
        h, hs = torch.zeros(batch, 128), []
        for t in range(a.shape[1]):
            h = a[:, t] * h + b[:, t]
            hs.append(h)
        return torch.stack(hs, 1)

    def run(fn):
        a, b = a0.clone().requires_grad_(), b0.clone().requires_grad_()
        fn(a, b).sum().backward()

    return timed(lambda: run(linear_scan), iters), timed(lambda: run(loop), iters)


def latency(observer: str, history: str, calls: int = 500) -> float:
    policy = build(observer, 10, history=history).eval()
    batch = {OBS_STATE: torch.randn(10, 39), OBS_AVAILABLE: torch.ones(10), "task_index": torch.zeros(10, dtype=int)}
    for _ in range(20):
        policy.select_action(batch)
    samples = []
    for _ in range(calls):
        t = time.perf_counter()
        policy.select_action(batch)
        samples.append(time.perf_counter() - t)
    return statistics.median(samples)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--iters", type=int, default=3)
    args = parser.parse_args()

    from membot.data.metaworld import CollectMetaWorldConfig, collect_metaworld

    rows, data_rows, scan_rows, lat_rows = [], [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "bench"
        collect_metaworld(CollectMetaWorldConfig(episodes=10, root=str(root), repo_id="local/bench", progress=False))
        for window in (10, 150):
            data_rows.append({"window": window, "batch_s": data_time(window, args.iters, root),
                              "memory_batch_s": fast_data_time(window, args.iters, root)})
    for window in (10, 150):
        for observer in OBSERVERS:
            sec = train_step_time(observer, window, args.iters)
            rows.append({"observer": observer, "window": window, "steps_per_s": 1 / sec,
                         "samples_per_s": BATCH / sec})
            print(rows[-1], flush=True)
    for batch in (1, 16, 256):
        par, seq = scan_times(batch, args.iters)
        rec_par, rec_seq = recurrence_times(batch, max(args.iters, 5))
        scan_rows.append({"batch": batch, "parallel_ms": par * 1e3, "sequential_ms": seq * 1e3, "speedup": seq / par,
                          "recurrence_parallel_ms": rec_par * 1e3, "recurrence_sequential_ms": rec_seq * 1e3,
                          "recurrence_speedup": rec_seq / rec_par})
        print(scan_rows[-1], flush=True)
    for observer in OBSERVERS:
        lat_rows.append({"observer": observer, "history": "full", "median_ms": latency(observer, "full") * 1e3})
    lat_rows.append({"observer": "lstm", "history": "partial (K=10)", "median_ms": latency("lstm", "partial") * 1e3})

    m = machine()
    payload = {"benchmark": "train", "command": f"python bench/bench_train.py --iters {args.iters}", "batch": BATCH,
               "train_step": rows, "data_loading": data_rows, "diag_ssm_scan": scan_rows,
               "select_action_latency_batch10": lat_rows, "machine": m}
    train_md = "\n".join(f"| {r['observer']} | {r['window']} | {r['steps_per_s']:.2f} | {r['samples_per_s']:.0f} |"
                         for r in rows)
    data_md = "\n".join(f"| {r['window']} | {r['batch_s']:.3f} | {r['memory_batch_s'] * 1e3:.2f} ms | "
                        f"{r['batch_s'] / r['memory_batch_s']:.0f}x |" for r in data_rows)
    scan_md = "\n".join(f"| {r['batch']} | {r['recurrence_parallel_ms']:.2f} | {r['recurrence_sequential_ms']:.1f} | "
                        f"**{r['recurrence_speedup']:.1f}x** | {r['parallel_ms']:.1f} | {r['sequential_ms']:.1f} | "
                        f"{r['speedup']:.1f}x |" for r in scan_rows)
    lat_md = "\n".join(f"| {r['observer']} | {r['history']} | {r['median_ms']:.3f} |" for r in lat_rows)
    md = f"""# Training benchmarks (`make bench-train`)

Command: `{payload['command']}`. Machine: {m['cpu']}, {m['cores']} cores, torch {m['torch']}
({m['torch_threads']} threads). Batch {BATCH} windows; MEMBOT defaults (encoder 256-256-128, observer 128,
5 task heads), iid+burst masks on.

## Train step (forward + backward + Adam), model compute only

| observer | window | steps/s | samples/s |
|---|---|---|---|
{train_md}

## Data loading for the same batches

LeRobot: `LeRobotDataset` windows through a DataLoader (num_workers=0), what `lerobot-train` uses.
In memory: `membot.training.windows.EpisodeWindows` (the same batches, tested key by key), what
`membot eval-dropout` uses to pretrain its methods.

| window | LeRobot s per batch of {BATCH} | in memory, per batch | speedup |
|---|---|---|---|
{data_md}

## diag_ssm: parallel scan vs its sequential loop (length 150, forward + backward)

The scan itself (h_t = a_t h_(t-1) + b_t over (batch, 150, 128): `linear_scan` against a Python loop with
autograd through every step), and the whole observer around it (gate and value projections, LayerNorm,
GELU and read-out, which both variants share and which bound the ratio at small batch).

| batch | scan ms | loop ms | scan speedup | observer, scan ms | observer, loop ms | observer speedup |
|---|---|---|---|---|---|---|
{scan_md}

Target: the scan >= 5x faster than its loop.

## select_action latency, batch of 10 envs (median of 500 calls)

| observer | history | median ms |
|---|---|---|
{lat_md}

Target: < 2 ms median.
"""
    write_result("bench_train", payload, md)


if __name__ == "__main__":
    main()
