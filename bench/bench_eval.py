"""Eval throughput of the dropout sweep against raw ``env.step``, same processes, measured in the same run.

    python bench/bench_eval.py [--checkpoint DIR] [--episodes N] [--workers W]      (make bench-eval)
    python bench/bench_eval.py --robomimic ROOT [--checkpoint DIR]                  (make bench-eval-robosuite)

sweep: each of W processes runs ``run_episodes`` (the sweep's own rollout: batched policy call per step,
waves of --num-envs envs, dropout) over the 5 MetaWorld tasks at p = 0.5 and 1.0, recording its actions.
raw: the same processes replay exactly those actions open loop through the same envs (dropout wrapper
and resets included) with no policy, so both loops step the same trajectories. The two loops take turns wave by
wave (a wave of the sweep, then its replay), so a change in the machine's speed falls on both alike, and every env
is reset once before either is timed (on MetaWorld the first reset at a position seed builds that task's MT1
position sets, about half a second once per process, which would otherwise fall on the sweep alone). Env steps per
second are summed over processes.
With --robomimic, the cells are that converted dataset's robosuite task at p = 0.5 and 1.0 (envs rebuilt from its
env_args, robomimic's horizon, seeded placements) and the result is ``results/bench_eval_robosuite``.
Target (issues 4 and 17): sweep >= 0.8 x raw.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import time
from pathlib import Path

import numpy as np

from membot.dropout import DropoutConfig
from membot.evaluation.rollout import CheckpointPolicy, EnvCache, RobosuiteEnvCache, eval_options, run_episodes
from membot.protocols import METAWORLD_TASKS, get_protocol
from membot.results import benchmark_checkpoint, machine, write_result


class Recording:
    """Wraps a policy and keeps every batch of actions it returns, wave by wave."""

    def __init__(self, policy):
        self.policy, self.waves = policy, []

    def reset(self) -> None:
        self.policy.reset()
        self.waves.append([])

    def act(self, obs: np.ndarray) -> np.ndarray:
        actions = self.policy.act(obs)
        self.waves[-1].append(actions)
        return actions


def replay(envs, episodes: list[int], waves: list[list[np.ndarray]], options: dict) -> int:
    """Step the envs with recorded actions exactly as run_episodes did; returns env steps taken."""
    steps = 0
    for w, start in enumerate(range(0, len(episodes), len(envs))):
        wave = episodes[start : start + len(envs)]
        active = envs[: len(wave)]
        for env, k in zip(active, wave, strict=True):
            env.reset(options={**options, "episode_index": k})
        done = np.zeros(len(wave), dtype=bool)
        for actions in waves[w]:
            for i in np.flatnonzero(~done):
                _, _, terminated, truncated, _ = active[i].step(actions[i])
                steps += 1
                done[i] = terminated or truncated
    return steps


def worker(args) -> dict:
    import torch

    checkpoint, seed, episodes, num_envs, robomimic = args
    torch.set_num_threads(1)
    if robomimic:
        from membot.envs.robosuite import read_robomimic_meta

        task = read_robomimic_meta(robomimic)["env_args"]["env_name"]
        cache, tasks = RobosuiteEnvCache({task: robomimic}), [task]
    else:
        cache, tasks = EnvCache(max_steps=150), list(METAWORLD_TASKS)
    cells = [(task, p) for task in tasks for p in (0.5, 1.0)]
    protocol = get_protocol("standard")
    options = {p: eval_options(protocol, seed, DropoutConfig("iid", p), robosuite=bool(robomimic)) for p in (0.5, 1.0)}
    for task, _ in cells:  # build envs and load policies outside the timed loops
        for env in cache.get(task, num_envs):  # the first reset builds the task's positions (MetaWorld): not timed
            env.reset(options={**options[1.0], "episode_index": 0})
    policies = {task: CheckpointPolicy.load(checkpoint, task) for task, _ in cells}
    sweep_s, sweep_steps, raw_s, raw_steps = 0.0, 0, 0.0, 0
    for task, p in cells:
        envs = cache.get(task, num_envs)
        for start in range(0, episodes, num_envs):  # one wave of the sweep, then the same wave replayed
            wave = list(range(start, min(start + num_envs, episodes)))
            rec = Recording(policies[task])
            t = time.perf_counter()
            records = run_episodes(rec, envs, wave, options[p])
            sweep_s += time.perf_counter() - t
            sweep_steps += sum(r.length for r in records)
            t = time.perf_counter()
            raw_steps += replay(envs, wave, rec.waves, options[p])
            raw_s += time.perf_counter() - t
    if raw_steps != sweep_steps:  # the replay must step the sweep's trajectories, or the two rates compare nothing
        raise RuntimeError(f"the replay took {raw_steps} env steps where the sweep took {sweep_steps}")
    return {"sweep_steps": sweep_steps, "sweep_s": sweep_s, "raw_steps": raw_steps, "raw_s": raw_s}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--checkpoint", type=Path, default=None)
    parser.add_argument("--episodes", type=int, default=20, help="episodes per (task, p) cell and process")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--num-envs", type=int, default=20, help="envs per process (the sweep's --num_envs)")
    parser.add_argument("--robomimic", type=Path, default=None, help="a converted robomimic dataset (its task)")
    parser.add_argument("--repeats", type=int, default=1,
                        help="measure this many times; the figures are the repeat with the median ratio")
    parser.add_argument("--history-steps", type=int, default=10,
                        help="the robosuite checkpoint's partial window: its LSTM reruns this many frames a step")
    parser.add_argument("--name", default=None, help="results/<name>.{json,md} (default bench_eval[_robosuite], "
                        "bench_eval_robosuite_partial<K> for another --history-steps)")
    args = parser.parse_args()
    if args.history_steps != 10 and (args.robomimic is None or args.checkpoint is not None):
        raise SystemExit(f"--history-steps {args.history_steps}: sets the window of the checkpoint trained on "
                         "--robomimic's dataset; with --checkpoint, or on MetaWorld, the checkpoint's own is used")
    if args.repeats < 1:
        raise SystemExit(f"--repeats {args.repeats}: give at least one")
    ckpt = (benchmark_checkpoint(args.checkpoint) if args.robomimic is None
            else args.checkpoint or robosuite_checkpoint(args.robomimic, args.history_steps))
    jobs = [(str(ckpt), seed, args.episodes, args.num_envs, str(args.robomimic or "")) for seed in range(args.workers)]
    runs = []  # (sweep, raw) env steps/s of each repeat, every repeat on the same episodes
    for _ in range(args.repeats):
        with mp.get_context("fork").Pool(args.workers) as pool:
            results = pool.map(worker, jobs)
        runs.append((sum(r["sweep_steps"] for r in results) / max(r["sweep_s"] for r in results),
                     sum(r["raw_steps"] for r in results) / max(r["raw_s"] for r in results)))
    ratios = [round(sw / rw, 3) for sw, rw in runs]
    sweep, raw = runs[sorted(range(len(runs)), key=ratios.__getitem__)[len(runs) // 2]]  # the median-ratio repeat
    met = sweep / raw >= 0.8
    # the figures as the JSON keeps them, so that its markdown and the README's table print the same digits
    sweep, raw = round(sweep), round(raw)
    ratio = round(sweep / raw, 2)
    payload = {
        "benchmark": "eval",
        "command": f"python bench/bench_eval.py --episodes {args.episodes} --workers {args.workers} "
                   f"--num-envs {args.num_envs}" + (f" --robomimic {args.robomimic}" if args.robomimic else "")
                   + (f" --history-steps {args.history_steps}" if args.history_steps != 10 else "")
                   + (f" --repeats {args.repeats}" if args.repeats > 1 else ""),
        "checkpoint": str(ckpt), "history_steps": args.history_steps, "workers": args.workers,
        "envs_per_worker": args.num_envs,
        "timing": "sweep and raw loops take turns, one wave of envs at a time; envs reset once before timing",
        "cells": (f"robosuite dataset {args.robomimic.name} x p in (0.5, 1.0), iid, robomimic's horizon"
                  if args.robomimic else "5 tasks x p in (0.5, 1.0), iid, 150-step limit"),
        "env_steps": sum(r["sweep_steps"] for r in results),
        "sweep_steps_per_s": sweep, "raw_steps_per_s": raw,
        "ratio_sweep_over_raw": ratio, "ratios_of_repeats": ratios,
        "target_ratio": 0.8, "met": met,
        "machine": machine(),
    }
    window = f"_partial{args.history_steps}" if args.history_steps != 10 else ""
    name = args.name or (f"bench_eval_robosuite{window}" if args.robomimic else "bench_eval")
    md = f"""# Eval throughput (`make {name.replace('_', '-')}`)

Command: `{payload['command']}`; checkpoint `{ckpt}`. {args.workers} processes, {args.num_envs} envs each,
{payload['cells']}, {args.episodes} episodes per cell and process ({payload['env_steps']} env steps per loop).
The loops take turns wave by wave ({args.num_envs} episodes a wave): a wave of the sweep, then its replay; every env
was reset once before either was timed.
Machine: {payload['machine']['cpu']}, {payload['machine']['cores']} cores.

| loop | env steps/s (all processes) | vs raw |
|---|---|---|
| raw `env.step`, replaying the sweep's actions (no policy) | {raw:.0f} | 1.00 |
| sweep rollout (`run_episodes`: policy + processors + dropout, batched per step) | {sweep:.0f} | {ratio:.2f} |

Target: sweep >= 0.8 x raw: **{'met' if met else 'missed'}**.
""" + (f"""
{args.repeats} repeats on the same episodes, sweep / raw: {', '.join(f'{r:.2f}' for r in ratios)}; the table is the
median one. Repeats differ because this machine's speed does.
""" if args.repeats > 1 else "")
    write_result(name, payload, md)


def robosuite_checkpoint(root: Path, history_steps: int = 10) -> Path:
    """A MEMBOT-LSTM (Partial-K, K = ``history_steps``) trained briefly on the dataset (episode lengths, and so
    timings, follow it)."""
    from lerobot_policy_membot import MembotConfig

    from membot.evaluation.methods import BOUNDED_LIKELIHOOD, PREV_ACTION
    from membot.training.pretrain import PretrainConfig, pretrain

    return pretrain(PretrainConfig(
        repo_id=f"local/{root.name}", root=str(root), output_dir=f"outputs/bench_eval_robosuite/train_{root.name}"
        + (f"_partial{history_steps}" if history_steps != 10 else ""),
        policy=MembotConfig(observer="lstm", history="partial", history_steps=history_steps, optimizer_lr=1e-3,
                            **BOUNDED_LIKELIHOOD, **PREV_ACTION),
        steps=500, batch_size=64, save_freq=500), resume=True)


if __name__ == "__main__":
    main()
