"""Batched evaluation rollouts under observation dropout.

A cell is (policy, task, dropout mode, p, evaluation seed) run for a list of episode indices. Episode k of
seed s always gets MT1(task, seed=1000 + s) position set k % 50 and the mask seeded by (1000 + s, k), so
every method faces the same goals and the same outages. Episodes run in waves of ``len(envs)`` envs with
one batched policy call per step; an env that finished waits for the wave (its policy row is ignored).
Built envs are reused across cells: each reset names its episode, position seed and dropout (``reset(options=...)``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol as Interface

import gymnasium as gym
import numpy as np

from membot.checkpoints import act, load_pretrained
from membot.dropout import INFO_KEY, DropoutConfig
from membot.envs.metaworld import MetaWorldEnvConfig, make_metaworld_env
from membot.experts.metaworld import MetaWorldExpert
from membot.protocols import Protocol


class EvalPolicy(Interface):
    def reset(self) -> None: ...

    def act(self, obs: np.ndarray) -> np.ndarray:
        """(N, D) observations as the env gives them (zeros in an outage) -> (N, A) actions."""


class ExpertPolicy:
    """The scripted expert acting on what it is given: memoryless, so an outage hands it a zero vector."""

    def __init__(self, task: str):
        self.expert = MetaWorldExpert(task)

    def reset(self) -> None:
        pass

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.expert.act(obs)


class CheckpointPolicy:
    """A trained policy with its processors, acting deterministically on one task."""

    def __init__(self, policy, pre, post, task: str, source: str = "policy"):
        names = getattr(policy.config, "task_names", None)
        if names and task not in names and len(names) > 1:
            raise ValueError(f"checkpoint {source} has no head for task {task!r}; it was trained on {names}")
        self.policy, self.pre, self.post, self.task = policy, pre, post, task

    @classmethod
    def load(cls, path: str, task: str) -> CheckpointPolicy:
        """From a ``pretrained_model`` folder (or Hub repo id), with its saved processors."""
        return cls(*load_pretrained(path), task, source=str(path))

    def reset(self) -> None:
        self.policy.reset()

    def act(self, obs: np.ndarray) -> np.ndarray:
        return act(self.policy, self.pre, self.post, obs, self.task)


class EnvCache:
    """Built MetaWorld eval envs per task (building one costs about 0.25 s), reused across cells: each episode's
    positions and dropout come in through ``reset(options=...)`` (see ``eval_options``)."""

    def __init__(self, max_steps: int):
        self.max_steps = max_steps
        self.envs: dict[str, list[gym.Env]] = {}

    def get(self, task: str, n: int) -> list[gym.Env]:
        envs = self.envs.setdefault(task, [])
        while len(envs) < n:
            envs.append(make_metaworld_env(MetaWorldEnvConfig(task=task, max_steps=self.max_steps)))
        return envs[:n]


def eval_options(protocol: Protocol, eval_seed: int, dropout: DropoutConfig, robosuite: bool = False,
                 split: str = "test") -> dict:
    """The reset options of evaluation seed s: positions MT1(task, seed=1000 + s) (robosuite: placements seeded
    from the same number), masks seeded by (1000 + s, episode); 2000 + s on the validation split."""
    position_seed = protocol.eval_position_seed(eval_seed, split)
    where = ({"placement_seed_base": protocol.robosuite_eval_placement_seed_base(eval_seed, split)} if robosuite
             else {"position_seed": position_seed})
    return {**where, "dropout": dropout, "mask_seed": position_seed}


@dataclass
class EpisodeRecord:
    episode: int
    success: bool
    episode_return: float
    length: int
    available_fraction: float


def run_episodes(policy: EvalPolicy, envs: list[gym.Env], episodes: list[int],
                 options: dict | None = None) -> list[EpisodeRecord]:
    """Run the given episode indices in waves, each env reset with ``options`` and the episode's index;
    success = ``info['success']`` at any step."""
    records: list[EpisodeRecord] = []
    for start in range(0, len(episodes), len(envs)):
        wave = episodes[start : start + len(envs)]
        active = envs[: len(wave)]
        n = len(wave)
        obs = np.stack([env.reset(options={**(options or {}), "episode_index": k})[0]
                        for env, k in zip(active, wave, strict=True)])
        policy.reset()
        done = np.zeros(n, dtype=bool)
        success = np.zeros(n, dtype=bool)
        ret = np.zeros(n)
        length = np.zeros(n, dtype=np.int64)
        seen = np.zeros(n)
        while not done.all():
            actions = policy.act(obs)
            for i in np.flatnonzero(~done):
                o, r, terminated, truncated, info = active[i].step(actions[i])
                obs[i] = o
                ret[i] += float(r)
                length[i] += 1
                seen[i] += float(info[INFO_KEY])
                success[i] |= bool(info.get("success", 0.0) >= 1.0)
                done[i] = terminated or truncated
        records += [EpisodeRecord(int(k), bool(success[i]), float(ret[i]), int(length[i]),
                                  float(seen[i] / length[i])) for i, k in enumerate(wave)]
    return records
