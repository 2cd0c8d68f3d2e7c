"""Batched evaluation rollouts under observation dropout.

A cell is (policy, task, dropout mode, p, evaluation seed) run for a list of episode indices. Episode k of
seed s always gets MT1(task, seed=1000 + s) position set k % 50 and the mask seeded by (1000 + s, k), so
every method faces the same goals and the same outages. Episodes run in waves of ``len(envs)`` envs with
one batched policy call per step; an env that finished waits for the wave (its policy row is ignored).
Built envs are reused across cells: each reset names its episode, position seed and dropout (``reset(options=...)``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any
from typing import Protocol as Interface

import gymnasium as gym
import numpy as np

from membot.checkpoints import act, load_pretrained
from membot.dropout import INFO_KEY, DropoutConfig
from membot.envs.metaworld import MetaWorldEnvConfig, make_metaworld_env
from membot.experts.metaworld import MetaWorldExpert
from membot.protocols import Protocol
from membot.rotations import MATRIX_SIZE, QUAT_SIZE, matrix6_to_quat, quat_to_matrix6


class EvalPolicy(Interface):
    def reset(self) -> None: ...

    def act(self, obs: np.ndarray) -> np.ndarray:
        """(N, D) observations as the env gives them (zeros in an outage) -> (N, A) actions."""


class ExpertPolicy:
    """The scripted expert acting on what it is given: memoryless, so an outage hands it a zero vector."""

    def __init__(self, task: str, aim: str = "hand"):
        self.expert = MetaWorldExpert(task, aim)

    def reset(self) -> None:
        pass

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.expert.act(obs)


class RobosuiteExpertPolicy:
    """robosuite's scripted expert acting on the observation it is given, as ``ExpertPolicy`` does for MetaWorld:
    its end-effector and object positions are read from the frame (a dropped frame is the zero vector), the rest of
    its plan from the simulator. A harness check: full success with every frame, less without."""

    def __init__(self, task: str, envs: list[gym.Env]):
        from membot.experts.robosuite import EXPERTS

        if task not in EXPERTS:
            raise ValueError(f"robosuite task {task!r} has no scripted expert; there are {sorted(EXPERTS)}")
        scripted = EXPERTS[task]

        class Observed(scripted):  # poses from the frame; offsets located at each reset
            frame: np.ndarray
            offsets: tuple[int, ...]
            quat_as_matrix: bool

            def eef(self) -> np.ndarray:
                return self.frame[self.offsets[0]:self.offsets[0] + 3]

            def object_pos(self) -> np.ndarray:
                return self.frame[self.offsets[1]:self.offsets[1] + 3]

            def object_quat(self) -> np.ndarray:  # Square's nut, written as a quaternion or as matrix columns
                if self.quat_as_matrix:
                    return matrix6_to_quat(self.frame[self.offsets[2]:self.offsets[2] + MATRIX_SIZE])
                return self.frame[self.offsets[2]:self.offsets[2] + QUAT_SIZE]

        self.scripted, self.envs = scripted, envs
        self.experts = [Observed(env.unwrapped.sim_env) for env in envs]
        self.action_dim = envs[0].action_space.shape[0]

    @staticmethod
    def _offset(frame: np.ndarray, value: np.ndarray, what: str) -> int:
        """Where a simulator pose sits in the flat observation (no layout is assumed: files differ)."""
        for k in range(len(frame) - len(value) + 1):
            if np.allclose(frame[k:k + len(value)], value, atol=1e-5):
                return k
        raise ValueError(f"the observation does not contain the {what} {value}")

    def reset(self) -> None:
        for expert, env in zip(self.experts, self.envs, strict=False):
            expert.reset()
            frame = env.unwrapped.observe()
            offsets = [self._offset(frame, self.scripted.eef(expert), "end-effector position"),
                       self._offset(frame, self.scripted.object_pos(expert), "object position")]
            expert.quat_as_matrix = False
            if hasattr(self.scripted, "object_quat"):
                quat = self.scripted.object_quat(expert)
                try:
                    offsets.append(self._offset(frame, quat, "object orientation"))
                except ValueError:  # a dataset converted with rotations=matrix: the quaternion's matrix columns
                    offsets.append(self._offset(frame, quat_to_matrix6(quat), "object orientation (as a quaternion "
                                                "or as rotation-matrix columns)"))
                    expert.quat_as_matrix = True
            expert.offsets = tuple(offsets)

    def act(self, obs: np.ndarray) -> np.ndarray:
        actions = np.zeros((len(obs), self.action_dim), dtype=np.float32)
        for i, frame in enumerate(obs):
            self.experts[i].frame = np.asarray(frame, dtype=np.float64)
            actions[i] = self.experts[i].act()
        return actions


class CheckpointPolicy:
    """A trained policy with its processors, acting deterministically on one task."""

    def __init__(self, policy, pre, post, task: str, source: str = "policy"):
        names = getattr(policy.config, "task_names", None)
        if names and task not in names and len(names) > 1:
            raise ValueError(f"checkpoint {source} has no head for task {task!r}; it was trained on {names}")
        self.policy, self.pre, self.post, self.task = policy, pre, post, task

    @classmethod
    def load(cls, path: str, task: str, device: str = "cpu") -> CheckpointPolicy:
        """From a ``pretrained_model`` folder (or Hub repo id), with its saved processors, acting on ``device``."""
        return cls(*load_pretrained(path, device), task, source=str(path))

    def reset(self) -> None:
        self.policy.reset()

    def act(self, obs: np.ndarray) -> np.ndarray:
        return act(self.policy, self.pre, self.post, obs, self.task)


class EnvCache:
    """Built MetaWorld eval envs per task (building one costs about 0.25 s), reused across cells: each episode's
    positions and dropout come in through ``reset(options=...)`` (see ``eval_options``). With ``cameras`` they are
    pixel envs (``MetaWorldEnvConfig``'s cameras, image_size, state and dropout_group)."""

    def __init__(self, max_steps: int, **pixels: Any):
        self.max_steps, self.pixels = max_steps, pixels
        self.envs: dict[str, list[gym.Env]] = {}

    def get(self, task: str, n: int) -> list[gym.Env]:
        envs = self.envs.setdefault(task, [])
        while len(envs) < n:
            envs.append(make_metaworld_env(MetaWorldEnvConfig(task=task, max_steps=self.max_steps, **self.pixels)))
        return envs[:n]


class RobosuiteEnvCache:
    """robosuite eval envs per task, each rebuilt from its converted dataset's ``env_args`` (building one costs about
    a second); placements and dropout come in through ``reset(options=...)``, as for MetaWorld."""

    def __init__(self, datasets: dict[str, str], horizon: int | None = None, dropout_group: str = "all"):
        self.datasets, self.horizon, self.dropout_group = dict(datasets), horizon, dropout_group
        self.envs: dict[str, list[gym.Env]] = {}

    def get(self, task: str, n: int) -> list[gym.Env]:
        from membot.envs.robosuite import env_from_dataset

        envs = self.envs.setdefault(task, [])
        while len(envs) < n:
            envs.append(env_from_dataset(self.datasets[task], task, dropout_group=self.dropout_group,
                                         horizon=self.horizon))
        return envs[:n]


def check_observation_size(policy, env: gym.Env, source: str, task: str) -> None:
    """A checkpoint trained on another observation layout would act on garbage: refuse it, naming both sizes."""
    from lerobot.utils.constants import OBS_STATE

    # a multi-source policy takes each task's source's states
    want = ((policy.state_dim(task),) if getattr(policy.config, "sources", None)
            else tuple(policy.config.input_features[OBS_STATE].shape))
    space = env.observation_space
    pixels = isinstance(space, gym.spaces.Dict)
    got = tuple((space["agent_pos"] if pixels else space).shape)
    if want != got:
        raise ValueError(f"checkpoint {source} takes observation.state of shape {want}, but the {task} env gives "
                         f"{got}: it was trained on another observation layout")
    cameras = {f"observation.images.{c}": tuple(s.shape) for c, s in space["pixels"].spaces.items()} if pixels else {}
    for key, feature in policy.config.image_features.items():  # any LeRobot policy's cameras
        c, h, w = feature.shape
        if cameras.get(key) != (h, w, c):
            raise ValueError(f"checkpoint {source} reads camera {key} at {h}x{w}, but the {task} env renders "
                             f"{cameras or 'no cameras'}: evaluate it in a pixel env with that camera and size")
    # MEMBOT keeps observation.environment_state as a training-only reconstruction target; another policy acts on
    # every input it was trained with, and these envs give the state and the cameras only
    others = sorted(set(policy.config.input_features) - {OBS_STATE, *policy.config.image_features})
    if others and policy.config.type != "membot":
        raise ValueError(f"checkpoint {source} acts on {others}, which the {task} env does not give (it gives "
                         f"{[OBS_STATE, *cameras]}): train it on a dataset without them (lerobot-edit-dataset "
                         "--operation.type=remove_feature)")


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


def stack_observations(frames: list[Any]) -> Any:
    """One batch of the envs' observations: states stacked (N, D), or a pixel env's dicts key by key."""
    if isinstance(frames[0], dict):
        return {k: stack_observations([f[k] for f in frames]) for k in frames[0]}
    return np.stack(frames)


def trace_row(episode: int, step: int, env: gym.Env, available: bool, action: np.ndarray) -> dict[str, Any]:
    """One step of a trace: whether the policy saw this frame, the true state the env's sensors gave before the mask
    (a pixel env's state part) and the action taken; ``run_episodes`` adds what followed."""
    observed = getattr(env, "observed", None)
    if isinstance(observed, dict):
        observed = observed.get("state")
    state = {} if observed is None else {f"state_{j}": float(v) for j, v in enumerate(np.ravel(observed))}
    return {"episode": episode, "step": step, "available": available, **state,
            **{f"action_{j}": float(v) for j, v in enumerate(action)}}


def run_episodes(policy: EvalPolicy, envs: list[gym.Env], episodes: list[int],
                 options: dict | None = None, trace: list[dict] | None = None) -> list[EpisodeRecord]:
    """Run the given episode indices in waves, each env reset with ``options`` and the episode's index;
    success = ``info['success']`` at any step. With ``trace`` every step is appended to it as a row: the episode,
    the step, whether the policy saw that frame, the true state, the action, the reward and success so far."""
    records: list[EpisodeRecord] = []
    for start in range(0, len(episodes), len(envs)):
        wave = episodes[start : start + len(envs)]
        active = envs[: len(wave)]
        n = len(wave)
        resets = [env.reset(options={**(options or {}), "episode_index": k})
                  for env, k in zip(active, wave, strict=True)]
        obs = [o for o, _ in resets]
        acted_on = [bool(info[INFO_KEY]) for _, info in resets]  # whether the frame each env's policy acts on was seen
        policy.reset()
        done = np.zeros(n, dtype=bool)
        success = np.zeros(n, dtype=bool)
        ret = np.zeros(n)
        length = np.zeros(n, dtype=np.int64)
        seen = np.zeros(n)
        while not done.all():
            actions = policy.act(stack_observations(obs))
            for i in np.flatnonzero(~done):
                row = None if trace is None else trace_row(wave[i], int(length[i]), active[i], acted_on[i],
                                                           actions[i])
                o, r, terminated, truncated, info = active[i].step(actions[i])
                obs[i] = o
                ret[i] += float(r)
                length[i] += 1
                seen[i] += float(info[INFO_KEY])
                success[i] |= bool(info.get("success", 0.0) >= 1.0)
                done[i] = terminated or truncated
                acted_on[i] = bool(info[INFO_KEY])
                if row is not None:
                    trace.append({**row, "reward": float(r), "success": bool(success[i])})
        records += [EpisodeRecord(int(k), bool(success[i]), float(ret[i]), int(length[i]),
                                  float(seen[i] / length[i])) for i, k in enumerate(wave)]
    return records
