"""Scripted robosuite experts' success rates, and robomimic -> LeRobot conversion throughput.

    python bench/bench_robomimic.py [--episodes 50] [--demos 200]      (make bench-robomimic)

experts: ``record_robomimic`` runs the Lift, PickPlaceCan and NutAssemblySquare experts for --episodes episodes each
(seed 0), writing genuine robomimic files under outputs/robomimic/. Targets: Lift >= 0.9, Can >= 0.8 (issue 5),
Square >= 0.8 (issue 17).
conversion: a file the size of a robomimic PH dataset (--demos demos) is built by repeating the recorded
Lift demos (every array copied, so the converter reads and checks all of it), then converted end to end
(validation, LeRobot writes, finalize, metadata); frames per second of wall clock.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import h5py

from membot.data.robomimic import (
    ConvertRobomimicConfig,
    RecordRobomimicConfig,
    convert_robomimic,
    record_robomimic,
)
from membot.results import machine, write_result

TARGETS = {"Lift": 0.9, "PickPlaceCan": 0.8, "NutAssemblySquare": 0.8}


def big_file(source: Path, out: Path, demos: int) -> int:
    """``demos`` demos cycled from ``source``; returns the frame count."""
    frames = 0
    with h5py.File(source) as src, h5py.File(out, "w") as dst:
        names = sorted(src["data"], key=lambda n: int(n.split("_")[1]))
        data = dst.create_group("data")
        for k, v in src["data"].attrs.items():
            data.attrs[k] = v
        for i in range(demos):
            src.copy(src["data"][names[i % len(names)]], data, name=f"demo_{i}")
            frames += int(data[f"demo_{i}"].attrs["num_samples"])
        data.attrs["total"] = frames
    return frames


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--demos", type=int, default=200)
    args = parser.parse_args()
    experts = {}
    for env_name in TARGETS:
        out = Path("outputs/robomimic") / f"{env_name.lower()}_scripted.hdf5"
        t = time.perf_counter()
        stats = record_robomimic(RecordRobomimicConfig(env_name=env_name, episodes=args.episodes, output=str(out)))
        stats["seconds"] = round(time.perf_counter() - t, 1)
        experts[env_name] = stats
    with tempfile.TemporaryDirectory() as tmp:
        big = Path(tmp) / "lift_200.hdf5"
        frames = big_file(Path(experts["Lift"]["file"]), big, args.demos)
        t = time.perf_counter()
        convert_robomimic(ConvertRobomimicConfig(file=str(big), root=f"{tmp}/ds", progress=False))
        fps = frames / (time.perf_counter() - t)
    payload = {
        "benchmark": "robomimic",
        "command": f"python bench/bench_robomimic.py --episodes {args.episodes} --demos {args.demos}",
        "experts": {k: {**v, "target": TARGETS[k], "met": v["success_rate"] >= TARGETS[k]} for k, v in experts.items()},
        "conversion": {"demos": args.demos, "frames": frames, "frames_per_s": round(fps, 1)},
        "machine": machine(),
    }
    rows = "\n".join(f"| {k} | {v['successes']}/{v['episodes']} = {v['success_rate']:.2f} | {TARGETS[k]:.2f} | "
                     f"{'met' if v['success_rate'] >= TARGETS[k] else 'missed'} | {v['mean_length']:.0f} |"
                     for k, v in experts.items())
    md = f"""# robomimic benchmarks (`make bench-robomimic`)

Command: `{payload['command']}`. Machine: {payload['machine']['cpu']}, {payload['machine']['cores']} cores.

Scripted experts (Panda, OSC_POSE, seed 0), written as robomimic files under `outputs/robomimic/`:

| env | success | target | | mean steps |
|---|---|---|---|---|
{rows}

Conversion of a {args.demos}-demo Lift file ({frames} frames, low-dim + states + next_obs) to LeRobot v3.0:
**{fps:.0f} frames/s** (validation, writes, finalize, metadata; wall clock).
"""
    write_result("bench_robomimic", payload, md)


if __name__ == "__main__":
    main()
