"""Recurrent SAC speed on this CPU: env steps/s of acting, gradient updates/s per batch setting.

    python bench/bench_finetune.py [--checkpoint DIR]      (make bench-finetune)

acting: one MetaWorld env (reach-v3, p = 0.5) stepped by the stochastic finetuning policy (``sac.act``),
no updates; episodes run to the 150-step horizon as in finetuning. updates: ``RecurrentSAC.update`` (critics,
actor, temperature, targets, priorities; BC excluded) on a replay of those episodes, for the default batch
(8 whole episodes) and for burn-in windows (8 + 16 steps) at the paper's batch of 256 and at 64; the default
batch with the TD3+BC anchor on (``actor_bc_weight``: a demo forward pass in every actor step); and one BC
step alone.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from membot.checkpoints import load_pretrained
from membot.dropout import DropoutConfig
from membot.envs.metaworld import MetaWorldEnvConfig, make_metaworld_env
from membot.finetune import EpisodeReplay, FinetuneConfig, FinetuneEnv, PolicySource, RecurrentSAC
from membot.hub import open_dataset
from membot.paths import default_repo_id
from membot.results import benchmark_checkpoint, machine, write_result
from membot.training.windows import EpisodeWindows, window_deltas


def hours(row: dict) -> str:
    return f"{100_000 / row['updates_per_s'] / 3600:.1f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--checkpoint", type=Path, default=None)
    parser.add_argument("--steps", type=int, default=1500, help="env steps for the acting measurement")
    args = parser.parse_args()
    torch.set_num_threads(1)
    ckpt = benchmark_checkpoint(args.checkpoint)
    policy, pre, post = load_pretrained(ckpt)
    cfg = FinetuneConfig(policy=PolicySource(str(ckpt)), env=FinetuneEnv(task="reach-v3", dropout=DropoutConfig(p=0.5)),
                         seq_len=16, burn_in=8, actor_starts=0)
    sac = RecurrentSAC(cfg, policy, pre, post, "reach-v3")
    env = make_metaworld_env(MetaWorldEnvConfig(task="reach-v3", dropout=DropoutConfig("iid", 0.5),
                                                terminate_on_success=False))
    replay = EpisodeReplay(20_000, 39, 4)
    steps, t = 0, time.perf_counter()
    while steps < args.steps:
        obs, _ = env.reset()
        policy.reset()
        rec = {k: [] for k in ("obs", "next_obs", "action", "reward", "terminal")}
        done = False
        while not done:
            a = sac.act(obs, deterministic=False)
            nxt, r, term, trunc, _ = env.step(a)
            for k, v in zip(rec, (obs, nxt, a, r, float(term)), strict=True):
                rec[k].append(v)
            obs, done, steps = nxt, term or trunc, steps + 1
        replay.add_episode(*(np.asarray(rec[k], dtype=np.float32) for k in rec))
    act_rate = steps / (time.perf_counter() - t)
    rng = np.random.default_rng(0)
    rows = []
    settings = [("8 whole episodes, no anchor", True, 8, 15), ("256 windows x (8 + 16) steps", False, 256, 5),
                ("64 windows x (8 + 16) steps", False, 64, 15)]
    for label, whole, batch, n in settings:
        sac.cfg.whole_episodes, sac.cfg.batch_size = whole, batch
        sac.update(replay, rng)
        t = time.perf_counter()
        for _ in range(n):
            sac.update(replay, rng)
        rows.append({"batch": label, "whole_episodes": whole, "batch_size": batch,
                     "updates_per_s": n / (time.perf_counter() - t)})

    demos = None
    try:
        demos = EpisodeWindows(open_dataset(default_repo_id()), window_deltas(policy))
    except FileNotFoundError:
        pass
    bc_rate = None
    if demos is not None:
        sac.cfg.whole_episodes, sac.cfg.batch_size = True, 8
        sac.cfg.bc_every = 0  # the default anchor alone; BC steps are timed below
        sac.update(replay, rng, demos)
        t = time.perf_counter()
        for _ in range(15):
            sac.update(replay, rng, demos)
        rows.append({"batch": "8 whole episodes + BC anchor, demo batch 64 (default)", "whole_episodes": True,
                     "batch_size": 8, "actor_bc_weight": sac.cfg.actor_bc_weight,
                     "updates_per_s": 15 / (time.perf_counter() - t)})
        sac.bc_step(demos, rng)
        t = time.perf_counter()
        for _ in range(10):
            sac.bc_step(demos, rng)
        bc_rate = 10 / (time.perf_counter() - t)
    m = machine()
    payload = {"benchmark": "finetune", "command": "python bench/bench_finetune.py", "checkpoint": str(ckpt),
               "acting_env_steps_per_s": round(act_rate, 1), "updates": rows,
               "bc_steps_per_s_batch64": None if bc_rate is None else round(bc_rate, 2), "machine": m}
    default = next((r for r in rows if r.get("actor_bc_weight")), rows[0])  # no demos here: no anchor row
    upd = "\n".join(f"| SAC update, batch {r['batch']} | {r['updates_per_s']:.2f} /s |" for r in rows)
    md = f"""# Recurrent SAC speed (`make bench-finetune`)

Command: `{payload['command']}`; checkpoint `{ckpt}` ({policy.config.observer}, history {policy.config.history}).
Machine: {m['cpu']}, {m['cores']} cores, 1 torch thread.

| what | rate |
|---|---|
| acting: stochastic policy + env.step (reach-v3, p = 0.5) | {act_rate:.0f} env steps/s |
{upd}
| BC step (batch 64 demo windows) | {'-' if bc_rate is None else f'{bc_rate:.2f} /s'} |

At UTD 1 the update, not the simulator, sets the pace: the paper's 100,000 env steps would take
{hours(default)} h of updates with the defaults on this CPU ({hours(rows[0])} h without the anchor,
{hours(rows[1])} h at 256 burn-in windows), plus the BC steps.
"""
    write_result("bench_finetune", payload, md)


if __name__ == "__main__":
    main()
