"""`membot train` against `lerobot-train`: the same config (train.yaml, overridden below), the same machine, one run.

    python bench/bench_membot_train.py [--steps N] [--batch-size B] [--window full|partial]   (make bench-membot-train)

Each command trains for 1 step and for N steps as a whole process; steps/s = (N - 1) / (time(N) - time(1)), which
cancels start-up (imports, dataset open, policy build) and leaves the training loop: LeRobot's loader plus the model
step against the in-memory windows plus the same model step.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from membot.data.metaworld import CollectMetaWorldConfig, collect_metaworld
from membot.data.writing import default_root, holds_dataset
from membot.protocols import METAWORLD_TASKS
from membot.results import machine, write_result

BIN = Path(sys.executable).parent
REPO_ID = "local/membot_bench_train"


def run(command: str, root: Path, out: Path, steps: int, args: list[str]) -> float:
    shutil.rmtree(out, ignore_errors=True)
    t = time.perf_counter()
    subprocess.run([str(BIN / command), *([] if command == "lerobot-train" else ["train"]), "--config_path=train.yaml",
                    f"--dataset.repo_id={REPO_ID}", f"--dataset.root={root}", f"--steps={steps}",
                    f"--save_freq={steps}", f"--log_freq={steps}", f"--output_dir={out}", *args],
                   check=True, capture_output=True)
    return time.perf_counter() - t


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=8)
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--window", choices=["full", "partial"], default="full", help="full: 150 steps; partial: 10")
    args = parser.parse_args()
    root = default_root(REPO_ID)
    if not holds_dataset(root):
        collect_metaworld(CollectMetaWorldConfig(tasks=list(METAWORLD_TASKS), episodes=10, repo_id=REPO_ID))
    # a_{t-1} into the observer, as train.yaml trained when the committed timing ran (the policy's default since
    # leaves it out)
    extra = [f"--batch_size={args.batch_size}", "--num_workers=2", "--policy.observer_input_prev_action=true"]
    if args.window == "partial":
        extra += ["--policy.history=partial", "--policy.history_steps=10"]
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        for command in ("lerobot-train", "membot"):
            one = run(command, root, Path(tmp) / "one", 1, extra)
            many = run(command, root, Path(tmp) / "many", args.steps, extra)
            rows[command] = {"seconds_1_step": round(one, 2), f"seconds_{args.steps}_steps": round(many, 2),
                             "steps_per_s": (args.steps - 1) / (many - one)}
    ratio = rows["membot"]["steps_per_s"] / rows["lerobot-train"]["steps_per_s"]
    command = f"python bench/bench_membot_train.py --steps {args.steps} --batch-size {args.batch_size} " \
              f"--window {args.window}"
    m = machine()
    payload = {"benchmark": "membot_train", "command": command, "window": args.window, "batch_size": args.batch_size,
               "steps": args.steps, "dataset": f"{REPO_ID} (5 tasks x 10 episodes)", "runs": rows,
               "speedup": round(ratio, 2), "machine": m}
    md = f"""# `membot train` vs `lerobot-train` (`make bench-membot-train`)

Command: `{command}`. Machine: {m['cpu']}, {m['cores']} cores, torch {m['torch']}. Config: train.yaml (MEMBOT-LSTM,
{args.window} history), batch {args.batch_size}, `--num_workers=2` for LeRobot's loader. Steps/s = (N - 1) /
(time of N steps - time of 1 step), whole processes, so start-up cancels.

| command | 1 step (s) | {args.steps} steps (s) | steps/s |
|---|---|---|---|
""" + "\n".join(f"| `{k}{' train' if k == 'membot' else ''}` | {v['seconds_1_step']} | "
                f"{v[f'seconds_{args.steps}_steps']} | {v['steps_per_s']:.2f} |" for k, v in rows.items()) + f"""

`membot train` is **{ratio:.1f}x** `lerobot-train` here.
"""
    write_result("bench_membot_train", payload, md)


if __name__ == "__main__":
    main()
