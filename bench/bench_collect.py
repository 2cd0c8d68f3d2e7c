"""Collection throughput against the raw expert + env.step loop, measured in the same run.

    python bench/bench_collect.py [--episodes N]      (make bench-collect)

raw: one process runs the scripted expert and env.step over exactly the episodes collected below,
writing nothing. collect: ``collect_metaworld`` end to end (dataset creation, expert worker process,
LeRobot writes, finalize, metadata), wall clock. Target (issue 2): collect >= 0.8 x raw.
"""

from __future__ import annotations

import argparse
import tempfile
import time

from membot.data import metaworld as mw
from membot.data.writing import read_membot_meta
from membot.protocols import METAWORLD_TASKS
from membot.results import machine, write_result


def raw_fps(tasks, episodes) -> tuple[float, int]:
    for task in tasks:  # build envs outside the timed loop, as the collector's worker does once
        mw.run_expert_episode(task, "standard", 0)
    start, frames = time.perf_counter(), 0
    for task in tasks:
        for e in range(episodes):
            frames += len(mw.run_expert_episode(task, "standard", e))
    return frames / (time.perf_counter() - start), frames


def collect_fps(tasks, episodes, workers: int) -> tuple[float, int]:
    mw._WORKER_CACHE.clear()  # forked workers must build their own envs, as in a real run
    with tempfile.TemporaryDirectory() as tmp:
        cfg = mw.CollectMetaWorldConfig(tasks=list(tasks), episodes=episodes, root=f"{tmp}/ds", workers=workers,
                                        progress=False)
        start = time.perf_counter()
        mw.collect_metaworld(cfg)
        elapsed = time.perf_counter() - start
        frames = read_membot_meta(cfg.resolved_root)["total_frames"]
    return frames / elapsed, frames


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--episodes", type=int, default=60, help="episodes per task (protocol: 60)")
    args = parser.parse_args()
    tasks = METAWORLD_TASKS
    raw, frames = raw_fps(tasks, args.episodes)
    col, col_frames = collect_fps(tasks, args.episodes, workers=1)
    inproc, _ = collect_fps(tasks, args.episodes, workers=0)
    assert col_frames == frames
    ratio = col / raw
    payload = {
        "benchmark": "collect",
        "command": f"python bench/bench_collect.py --episodes {args.episodes}",
        "tasks": list(tasks),
        "episodes_per_task": args.episodes,
        "frames": frames,
        "raw_expert_step_fps": round(raw, 1),
        "collect_fps_workers1": round(col, 1),
        "collect_fps_workers0": round(inproc, 1),
        "ratio_collect_over_raw": round(ratio, 3),
        "target_ratio": 0.8,
        "met": ratio >= 0.8,
        "machine": machine(),
    }
    md = f"""# Collection throughput (`make bench-collect`)

Command: `{payload['command']}`; {len(tasks)} tasks x {args.episodes} standard-protocol episodes = {frames} frames.
Machine: {payload['machine']['cpu']}, {payload['machine']['cores']} cores.

| loop | frames/s | vs raw |
|---|---|---|
| raw expert + env.step (one process, no writing) | {raw:.0f} | 1.00 |
| `collect_metaworld`, 1 expert worker + writer (default) | {col:.0f} | {ratio:.2f} |
| `collect_metaworld`, in-process (workers=0) | {inproc:.0f} | {inproc / raw:.2f} |

Target: collect >= 0.8 x raw: **{'met' if ratio >= 0.8 else 'missed'}**.
"""
    write_result("bench_collect", payload, md)


if __name__ == "__main__":
    main()
