"""Finetuning curves: recurrent SAC from the eval-dropout sweep's pretrained MEMBOT-LSTM, per task and p.

    python scripts/finetune_curves.py [--env-steps N] [--tasks ...] [--probs 0.5 1.0]    (make finetune-curves)

For each (task, p): evaluate the pretrained policy (step 0), finetune for N env steps at that p (UTD 0.5,
BC on the standard demos every 2 updates), evaluating every N/3 steps on the evaluation positions
(MT1 seed 1000, 10 episodes, deterministic actions, dropout p). Jobs run in 2 processes and resume from
their checkpoints. Writes results/finetune/{curves.csv, curves.md, curves.png, speed.json}.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import sys
import time
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "bench"))

from common import machine  # noqa: E402

from membot.protocols import PAPER_TASKS  # noqa: E402

CKPT = ROOT / "outputs/eval_dropout/standard/cpu/checkpoints/membot_lstm_full/pretrained_model"
OUT = ROOT / "results" / "finetune"


def job(args) -> list[dict]:
    import torch

    from membot.checkpoints import load_pretrained
    from membot.finetune.sac import FinetuneConfig, FinetuneEnv, PolicySource, RecurrentSAC, evaluate, finetune

    task, p, steps, ckpt = args
    torch.set_num_threads(1)
    out = ROOT / "outputs" / "finetune" / f"{task}_p{p:.2f}"
    cfg = FinetuneConfig(policy=PolicySource(str(ckpt)), env=FinetuneEnv(task=task, obs_prob=p),
                         output_dir=str(out), demo_repo_id="local/metaworld_standard", total_env_steps=steps,
                         learning_starts=min(500, steps // 4), actor_starts=500, utd=0.5, batch_size=64,
                         seq_len=16, burn_in=8,
                         eval_every=max(1, steps // 3), eval_episodes=10, save_every=max(1, steps // 3),
                         resume=True, progress=False)
    policy, pre, post = load_pretrained(ckpt)
    start = evaluate(RecurrentSAC(cfg, policy, pre, post, task), cfg, 10, p)
    t = time.perf_counter()
    finetune(cfg)
    seconds = time.perf_counter() - t
    log = pd.read_csv(out / "log.csv")
    rows = [{"task": task, "p": p, "env_steps": 0, "success": start["success"], "return": start["return"]}]
    for r in log.dropna(subset=["eval_success"]).itertuples():
        rows.append({"task": task, "p": p, "env_steps": int(r.env_steps), "success": r.eval_success,
                     "return": r.eval_return})
    updates = int(log["critic_loss"].notna().sum())
    return rows + [{"task": task, "p": p, "speed": True, "env_steps": int(log["env_steps"].iloc[-1]),
                    "seconds": seconds, "episodes_with_updates": updates}]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--env-steps", type=int, default=3000)
    parser.add_argument("--tasks", nargs="+", default=list(PAPER_TASKS))
    parser.add_argument("--probs", nargs="+", type=float, default=[0.5, 1.0])
    parser.add_argument("--checkpoint", type=Path, default=CKPT)
    parser.add_argument("--report-only", action="store_true", help="rewrite the tables and plot from curves.csv")
    args = parser.parse_args()
    if args.report_only:
        curves = pd.read_csv(OUT / "curves.csv")
        speed = json.loads((OUT / "speed.json").read_text())["runs"]
        report(args, curves, speed, json.loads((OUT / "speed.json").read_text())["machine"])
        return
    if not (args.checkpoint / "config.json").is_file():
        raise SystemExit(f"{args.checkpoint} missing: run `make eval-dropout PRESET=cpu` first (it trains it)")
    jobs = [(t, p, args.env_steps, args.checkpoint) for t in args.tasks for p in args.probs]
    with mp.get_context("fork").Pool(2) as pool:
        results = [r for rows in pool.map(job, jobs) for r in rows]
    curves = pd.DataFrame([r for r in results if "speed" not in r])
    speed = [r for r in results if "speed" in r]
    OUT.mkdir(parents=True, exist_ok=True)
    curves.to_csv(OUT / "curves.csv", index=False)
    m = machine()
    (OUT / "speed.json").write_text(json.dumps({"runs": speed, "machine": m}, indent=1) + "\n")
    report(args, curves, speed, m)


def report(args, curves: pd.DataFrame, speed: list[dict], m: dict) -> None:
    ckpt = args.checkpoint.resolve()
    args.checkpoint = ckpt.relative_to(ROOT) if ckpt.is_relative_to(ROOT) else ckpt

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(args.tasks), figsize=(4.2 * len(args.tasks), 3.4), squeeze=False)
    for ax, task in zip(axes[0], args.tasks, strict=True):
        for p in args.probs:
            c = curves[(curves.task == task) & (curves.p == p)].sort_values("env_steps")
            ax.plot(c.env_steps, 100 * c.success, marker="o", label=f"p={p:.2f}")
        ax.set_title(task)
        ax.set_xlabel("finetuning env steps (0 = pretrained only)")
        ax.set_ylabel("eval success (%)")
        ax.set_ylim(-5, 105)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(OUT / "curves.png", dpi=110)
    lines = ["# Finetuning curves (`make finetune-curves`)", "",
             f"Command: `python scripts/finetune_curves.py --env-steps {args.env_steps}`. Start: `{args.checkpoint}` "
             "(the cpu eval-dropout sweep's MEMBOT-LSTM full history). Recurrent SAC, UTD 0.5, batch 64 windows of "
             "8 burn-in + 16 steps, actor lr 1e-5, critic lr 1e-4, 500 critic-only updates first, BC every 2 "
             "updates on local/metaworld_standard, lambda 0.1. Eval: 10 episodes on "
             f"MT1(seed=1000) positions, deterministic. Machine: {m['cpu']}, {m['cores']} cores. The paper used "
             "100,000 env steps; this machine's budget is the number above.", "",
             "Success (%) at each evaluation (the env step it ran at: evaluations wait for the episode end).", "",
             "| task | p | pretrained | eval 1 | eval 2 | eval 3 |", "|---|---|---|---|---|---|"]
    for (task, p), c in curves.groupby(["task", "p"]):
        c = c.sort_values("env_steps")
        cells = [f"{100 * r.success:.0f}" + ("" if r.env_steps == 0 else f" (@{r.env_steps})") for r in c.itertuples()]
        lines.append(f"| {task} | {p:.2f} | " + " | ".join(cells) + " |")
    lines += ["", "| task | p | env steps | seconds | env steps/s (incl. updates) |", "|---|---|---|---|---|"]
    lines += [f"| {r['task']} | {r['p']:.2f} | {r['env_steps']} | {r['seconds']:.0f} | "
              f"{r['env_steps'] / r['seconds']:.1f} |" for r in speed]
    (OUT / "curves.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
