"""The finetuning loop, top to bottom: build the env, collect an episode with the current policy, update after every
env step, evaluate and checkpoint between episodes. ``membot finetune --policy.path=CKPT --env.task=push-v3
--env.dropout.p=0.5`` runs it (``make finetune``).

Resume is exact: a checkpoint is written only between episodes and holds weights, optimizers, replay buffer,
priorities, every RNG state and the env's episode counter. The episodes a killed run logged after its last checkpoint
run again on resume, so the log keeps its rows up to the checkpoint only.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import logging
import math
import time
from pathlib import Path
from typing import TYPE_CHECKING

import gymnasium as gym
import numpy as np
import torch
from tqdm.auto import tqdm

from membot.envs.metaworld import MetaWorldEnvConfig, make_metaworld_env
from membot.finetune.config import FinetuneConfig
from membot.finetune.learner import RecurrentSAC
from membot.finetune.replay import EpisodeReplay
from membot.paths import FINETUNE_STATE, model_dir
from membot.protocols import get_protocol

if TYPE_CHECKING:
    from membot.parallel import StepCounts

log = logging.getLogger(__name__)
LOG_FIELDS = ["env_steps", "episode", "episode_return", "success", "p", "critic_loss", "actor_loss", "alpha", "q_mean",
              "entropy", "bc_loss", "eval_success", "eval_return", "seconds"]


def make_env(cfg: FinetuneConfig, evaluation: bool = False) -> gym.Env:
    """The finetuning env: MetaWorld MT1, or robosuite rebuilt from a converted robomimic dataset. Built with the
    training settings; evaluation envs keep the task's default horizon and end at success, as in the sweep, and
    get their positions and masks per episode through ``reset(options=...)``."""
    protocol = get_protocol(cfg.env.protocol)
    mask_seed = protocol.finetune_mask_seed(cfg.seed)
    terminate_on_success = evaluation or cfg.env.terminate_on_success
    horizon = None if evaluation else cfg.env.horizon
    if cfg.robosuite:
        from membot.envs.robosuite import env_from_dataset

        return env_from_dataset(cfg.env.robosuite_dataset, task=cfg.env.task, dropout=cfg.env.dropout,
                                mask_seed=mask_seed, horizon=horizon, terminate_on_success=terminate_on_success,
                                seed_base=protocol.robosuite_train_placement_seed_base)
    return make_metaworld_env(MetaWorldEnvConfig(task=cfg.env.task, position_seed=cfg.env.position_seed,
                                                 max_steps=horizon or protocol.eval_max_steps, dropout=cfg.env.dropout,
                                                 mask_seed=mask_seed, terminate_on_success=terminate_on_success))


def evaluate(sac: RecurrentSAC, cfg: FinetuneConfig, episodes: int, p: float, seed: int = 0,
             split: str | None = None) -> dict[str, float]:
    """Deterministic success and return under dropout p on evaluation seed ``seed``'s positions and masks of
    ``split`` (default ``cfg.eval_split``), with the sweep's harness and reset options."""
    from membot.evaluation.rollout import CheckpointPolicy, EnvCache, eval_options, run_episodes

    protocol = get_protocol(cfg.env.protocol)
    options = eval_options(protocol, seed, dataclasses.replace(cfg.env.dropout, p=p), robosuite=cfg.robosuite,
                           split=split or cfg.eval_split)
    if cfg.robosuite:
        envs = [make_env(cfg, evaluation=True) for _ in range(min(2, episodes))]
    else:
        envs = EnvCache(protocol.eval_max_steps).get(cfg.env.task, min(10, episodes))
    sac.policy.eval()
    records = run_episodes(CheckpointPolicy(sac.policy, sac.pre, sac.post, sac.task), envs, list(range(episodes)),
                           options)
    return {"success": float(np.mean([r.success for r in records])),
            "return": float(np.mean([r.episode_return for r in records]))}


def _check_compatible(policy, env: gym.Env, path: str) -> None:
    if policy.config.sources:
        raise ValueError(f"checkpoint {path} is multi-source ({sorted(policy.config.sources)}); online finetuning "
                         "takes single-source checkpoints for now (its replay and critics use one state and action "
                         "size)")
    if getattr(policy, "image_keys", None):
        raise ValueError(f"checkpoint {path} reads cameras {policy.image_keys}; online finetuning takes state "
                         "policies for now (its replay stores state vectors, its envs render nothing)")
    obs_dim, act_dim = policy.obs_dim, policy.action_dim
    if env.observation_space.shape != (obs_dim,) or env.action_space.shape != (act_dim,):
        raise ValueError(f"checkpoint {path} takes observations {(obs_dim,)} and actions {(act_dim,)}; the env gives "
                         f"{env.observation_space.shape} and {env.action_space.shape}")


def _save(out: Path, sac: RecurrentSAC, replay: EpisodeReplay, env_steps: int, episodes: int,
          rng: np.random.Generator, seconds: float) -> None:
    from membot.checkpoints import save_checkpoint

    save_checkpoint(out, sac.policy, sac.pre, sac.post,
                    {"sac": sac.state_dict(), "replay": replay.state_dict(), "env_steps": env_steps,
                     "episodes": episodes, "numpy_rng": rng.bit_generator.state, "torch_rng": torch.get_rng_state(),
                     "seconds": seconds}, FINETUNE_STATE)


def _demos(cfg: FinetuneConfig, policy):
    """In-memory windows over the demo dataset for the BC steps and the anchor, or None without demos."""
    if not (cfg.demo_repo_id and cfg.bc_every):
        return None
    from membot.hub import open_dataset
    from membot.training.windows import EpisodeWindows, window_deltas

    dataset = open_dataset(cfg.demo_repo_id, root=cfg.demo_root)
    if cfg.demo_episodes is not None:
        # checked first: LeRobot only warns about episodes it lacks, then looks for them on the Hub
        outside = sorted(set(cfg.demo_episodes) - set(range(dataset.meta.total_episodes)))
        if outside or not cfg.demo_episodes:
            raise ValueError(f"demo_episodes={cfg.demo_episodes}: {cfg.demo_repo_id} has episodes 0-"
                             f"{dataset.meta.total_episodes - 1}, not {outside}")
        dataset = open_dataset(cfg.demo_repo_id, root=dataset.root, episodes=cfg.demo_episodes)
    return EpisodeWindows(dataset, window_deltas(policy))


def _forget_rows_after(log_path: Path, env_steps: int) -> None:
    """Keep the log's rows up to a resumed checkpoint's ``env_steps``: a run killed after it logged the episodes that
    the resumed run takes again from that checkpoint, and each belongs in the log once."""
    import io

    from membot.data.writing import write_text_atomic

    with open(log_path, newline="") as f:
        rows = list(csv.DictReader(f))
    kept = [r for r in rows if int(r["env_steps"]) <= env_steps]
    if len(kept) == len(rows):
        return
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=LOG_FIELDS, extrasaction="ignore", lineterminator="\r\n")
    writer.writeheader()
    writer.writerows(kept)
    write_text_atomic(log_path, text.getvalue())
    log.info("%s: %d rows logged after the checkpoint at env step %d are taken again", log_path, len(rows) - len(kept),
             env_steps)


def finetune(cfg: FinetuneConfig, counts: StepCounts | None = None, slot: int = 0) -> Path:
    """Run (or resume) finetuning; returns the final ``pretrained_model`` folder. With ``counts`` (a job runner's), the
    env steps done so far go to ``slot`` as they are taken, for a driver's bar over many runs."""
    from membot.checkpoints import load_pretrained, require_membot

    out = Path(cfg.output_dir)
    resume = cfg.resume and (out / FINETUNE_STATE).is_file()
    new_tasks = [cfg.env.task] if cfg.policy.new_task and not resume else None
    policy, pre, post = load_pretrained(require_membot(model_dir(out) if resume else cfg.policy.path),
                                        new_tasks=new_tasks)
    if policy.config.bc_likelihood == "gmm":
        raise ValueError(f"{cfg.policy.path} has Gaussian-mixture heads (policy.bc_likelihood=gmm): recurrent SAC "
                         "needs tanh-Gaussian ones; pretrain with bc_likelihood=bounded_mean or tanh_gaussian")
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    sac = RecurrentSAC(cfg, policy, pre, post, cfg.env.task)
    replay = EpisodeReplay(cfg.buffer_steps, policy.obs_dim, policy.action_dim)
    env = make_env(cfg)
    _check_compatible(policy, env, cfg.policy.path)
    demos = _demos(cfg, policy)
    if new_tasks and demos is not None:
        from membot.training.windows import fit_input_maps

        fit_input_maps(policy, pre, demos)
    mask_seed = get_protocol(cfg.env.protocol).finetune_mask_seed(cfg.seed)
    env_steps = episodes = 0
    seconds_before = 0.0  # wall time of a resumed run's earlier parts: the log's seconds are the whole run's
    if resume:
        state = torch.load(out / FINETUNE_STATE, weights_only=False)
        sac.load_state_dict(state["sac"])
        replay.load_state_dict(state["replay"])
        env_steps, episodes = state["env_steps"], state["episodes"]
        seconds_before = state.get("seconds", 0.0)
        rng.bit_generator.state = state["numpy_rng"]
        torch.set_rng_state(state["torch_rng"])
        log.info("resumed %s at env step %d", out, env_steps)
    log_path = out / "log.csv"
    out.mkdir(parents=True, exist_ok=True)
    if resume and log_path.is_file():
        _forget_rows_after(log_path, env_steps)
    if not resume or not log_path.is_file():
        with open(log_path, "w", newline="") as f:
            csv.writer(f).writerow(LOG_FIELDS)
    next_save = (env_steps // cfg.save_every + 1) * cfg.save_every if cfg.save_every else None
    next_eval = (env_steps // cfg.eval_every + 1) * cfg.eval_every if cfg.eval_every else None
    tracker = None
    if cfg.wandb:  # optional; off by default
        import wandb

        tracker = wandb.init(project="membot-finetune", config=dataclasses.asdict(cfg), dir=str(out),
                             resume="allow", name=out.name)
    bar = tqdm(total=cfg.total_env_steps, initial=env_steps, desc=f"finetune {cfg.env.task}", disable=not cfg.progress)

    def report() -> None:  # the episode that ends the run may step past the total: the bar stops at it
        if counts is not None:
            counts.set(slot, min(env_steps, cfg.total_env_steps))

    report()
    t0 = time.perf_counter() - seconds_before
    last_good = None
    while env_steps < cfg.total_env_steps:
        # --- collect one episode with the current (stochastic) policy, updating after every env step
        p = cfg.env.dropout.p if cfg.env.p_max is None else float(rng.uniform(cfg.env.dropout.p, cfg.env.p_max))
        obs, _ = env.reset(options={"episode_index": episodes, "dropout": dataclasses.replace(cfg.env.dropout, p=p),
                                    "mask_seed": mask_seed})
        policy.reset()
        policy.eval()
        rec: dict[str, list] = {"obs": [], "next_obs": [], "action": [], "reward": [], "terminal": []}
        info_sum: dict[str, list[float]] = {}
        done, success = False, False
        while not done:
            action = sac.act(obs, False)  # the pretrained policy collects from the start
            next_obs, reward, terminated, truncated, info = env.step(action)
            success |= bool(info.get("success", 0.0) >= 1.0)
            for k, v in (("obs", obs), ("next_obs", next_obs), ("action", action), ("reward", reward),
                         ("terminal", float(terminated))):
                rec[k].append(v)
            obs, done = next_obs, terminated or truncated
            env_steps += 1
            bar.update(1)
            report()
            if env_steps >= cfg.learning_starts and replay.size:
                for _ in range(int(cfg.utd) + (rng.random() < cfg.utd % 1)):
                    info_u = sac.update(replay, rng, demos)
                    if not all(math.isfinite(v) for v in info_u.values()):
                        raise FloatingPointError(f"non-finite loss {info_u} at env step {env_steps}; last good "
                                                 f"checkpoint: {last_good or 'none yet'}")
                    for k, v in info_u.items():
                        info_sum.setdefault(k, []).append(v)
                policy.eval()
        replay.add_episode(*(np.asarray(rec[k], dtype=np.float32) for k in
                             ("obs", "next_obs", "action", "reward", "terminal")))
        episodes += 1

        # --- log, evaluate, checkpoint: between episodes only
        row = {"env_steps": env_steps, "episode": episodes, "episode_return": float(np.sum(rec["reward"])),
               "success": int(success), "p": p, **{k: float(np.mean(v)) for k, v in info_sum.items()},
               "seconds": round(time.perf_counter() - t0, 1)}
        if next_eval is not None and env_steps >= next_eval:
            result = evaluate(sac, cfg, cfg.eval_episodes, cfg.env.dropout.p)
            row.update(eval_success=result["success"], eval_return=result["return"])
            next_eval += cfg.eval_every
        with open(log_path, "a", newline="") as f:
            csv.DictWriter(f, fieldnames=LOG_FIELDS, extrasaction="ignore").writerow(row)
        if tracker is not None:
            tracker.log(row, step=env_steps)
        bar.set_postfix(ret=f"{row['episode_return']:.0f}", succ=row["success"], alpha=f"{sac.alpha.item():.3f}")
        if next_save is not None and env_steps >= next_save:
            _save(out, sac, replay, env_steps, episodes, rng, time.perf_counter() - t0)
            last_good, next_save = str(model_dir(out)), next_save + cfg.save_every
    bar.close()
    _save(out, sac, replay, env_steps, episodes, rng, time.perf_counter() - t0)
    if tracker is not None:
        tracker.finish()
    return model_dir(out)


def finished_env_steps(output_dir: str | Path, total_env_steps: int) -> int:
    """``total_env_steps`` where a run in ``output_dir`` has already taken them (its resume file is there and its
    log reaches them), else 0: a resumed driver's bar counts such a run done before its job comes up."""
    out = Path(output_dir)
    if not (out / FINETUNE_STATE).is_file() or not (out / "log.csv").is_file():
        return 0
    with open(out / "log.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    return total_env_steps if rows and int(rows[-1]["env_steps"]) >= total_env_steps else 0


def finetune_curve(cfg: FinetuneConfig, evaluate_start: bool = True, counts: StepCounts | None = None,
                   slot: int = 0) -> tuple[list[dict], dict]:
    """Run (or resume) ``cfg`` and return its learning curve, one ``{env_steps, success, return}`` per evaluation
    (the start's own at env step 0 first, kept in the run folder so that a rerun only resumes), and its speed
    ``{env_steps, seconds}``. The curve stops at the episode that reached ``total_env_steps``: a run carried on past
    it logs on. ``evaluate_start=False`` for a start that only finetune makes (``policy.new_task``)."""
    import pandas as pd

    from membot.checkpoints import load_pretrained
    from membot.data.writing import write_json_atomic

    out = Path(cfg.output_dir)
    rows = []
    if evaluate_start:
        cached = out / "pretrained_eval.json"
        if cached.is_file():
            before = json.loads(cached.read_text())
        else:
            policy, pre, post = load_pretrained(cfg.policy.path)
            before = evaluate(RecurrentSAC(cfg, policy, pre, post, cfg.env.task), cfg, cfg.eval_episodes,
                              cfg.env.dropout.p)
            out.mkdir(parents=True, exist_ok=True)
            write_json_atomic(cached, before)  # a run killed while writing it leaves none, not half of one
        rows.append({"env_steps": 0, "success": before["success"], "return": before["return"]})
    finetune(cfg, counts, slot)
    log = pd.read_csv(out / "log.csv")
    log = log[log.env_steps.shift(fill_value=0) < cfg.total_env_steps]
    rows += [{"env_steps": int(r.env_steps), "success": r.eval_success, "return": r.eval_return}
             for r in log.dropna(subset=["eval_success"]).itertuples()]
    # the log's seconds are the run's total over resumes (finetuning only, not the start's evaluation)
    return rows, {"env_steps": int(log["env_steps"].iloc[-1]), "seconds": float(log["seconds"].iloc[-1])}
