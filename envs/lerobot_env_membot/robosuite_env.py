"""``MembotRobosuiteEnv``: ``--env.type=membot_robosuite``, a converted robomimic dataset's robosuite env with dropout.

The env is rebuilt from the dataset's ``env_args`` with its observation layout, as ``membot eval-dropout
--robomimic`` builds it: episode k of evaluation seed s is placed from seed (1000 + s) x 1000 + k and masked from
(1000 + s, k), so ``lerobot-eval`` episodes equal the sweep's::

    lerobot-eval --policy.path=CKPT --env.type=membot_robosuite --env.dataset=ROOT --env.dropout.p=0.5

A dataset with camera images gives a pixel env: its cameras rendered at its size as ``pixels/<camera>``
(``observation.images.<camera>``), and ``--env.dropout_group=cameras`` drops each camera on its own mask.
"""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass, field
from pathlib import Path

import gymnasium as gym
import numpy as np
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_STATE

from membot.dropout import INFO_KEY, DropoutConfig
from membot.envs.robosuite import (
    CONTROL_FPS,
    HORIZONS,
    dataset_cameras,
    dataset_env_name,
    env_from_dataset,
    group_dims,
    read_robomimic_meta,
)
from membot.protocols import SPLITS, get_protocol

FRAME = 96


class RobosuiteEnvView(gym.Wrapper):
    """Dict observation ``{'agent_pos': state}`` (a pixel env's ``{'agent_pos', 'pixels'}`` as it is),
    ``info['is_success']``, ``task`` attributes, and ``render()``: the first camera's image of a pixel env, else a
    plain frame (grey border while the observation is dropped), since state envs are built without a renderer."""

    def __init__(self, env: gym.Env, task: str, fps: int, max_steps: int):
        super().__init__(env)
        self.task = self.task_description = task
        self._max_episode_steps = max_steps  # what lerobot-eval reads (a TimeLimit's attribute on other envs)
        self.pixels = isinstance(env.observation_space, gym.spaces.Dict)
        self.observation_space = (env.observation_space if self.pixels
                                  else gym.spaces.Dict({"agent_pos": env.observation_space}))
        self.metadata = {**env.metadata, "render_fps": fps}
        self._available = True
        self._frame: np.ndarray | None = None

    def _view(self, obs, info: dict) -> tuple[dict, dict]:
        self._available = bool(info.get(INFO_KEY, True))
        if self.pixels:
            self._frame = next(iter(obs["pixels"].values()))
        return (obs if self.pixels else {"agent_pos": obs}), {**info, "is_success": bool(info.get("success", False))}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        return self._view(*self.env.reset(seed=seed, options=options))

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        obs, info = self._view(obs, info)
        return obs, reward, terminated, truncated, info

    def render(self) -> np.ndarray:
        if self._frame is not None:
            return self._frame
        img = np.full((FRAME, FRAME, 3), 255, dtype=np.uint8)
        if not self._available:
            img[:3], img[-3:], img[:, :3], img[:, -3:] = 160, 160, 160, 160
        return img


@EnvConfig.register_subclass("membot_robosuite")
@dataclass
class MembotRobosuiteEnv(EnvConfig):
    dataset: str = ""  # a `membot convert robomimic` output: the env, its layout and the feature shapes
    task: str | None = None  # the dataset's env name (checked when given)
    fps: int = CONTROL_FPS
    episode_length: int | None = None  # None: robomimic's rollout horizon for the task
    dropout: DropoutConfig = field(default_factory=DropoutConfig)  # --env.dropout.p (probability a frame is seen)
    eval_seed: int = 0
    split: str = "test"  # test: placements (1000 + s) x 1000 + k; validation: (2000 + s) x 1000 + k
    # what an outage hides: all (the frame) | object (the object state only) | cameras (camera datasets: each camera
    # on its own mask, the state stays)
    dropout_group: str = "all"
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(default_factory=lambda: {"action": ACTION, "agent_pos": OBS_STATE})

    def __post_init__(self) -> None:
        if not self.dataset:
            raise ValueError("--env.dataset=ROOT is required: a dataset written by `membot convert robomimic`")
        meta = read_robomimic_meta(self.dataset)
        env_name = dataset_env_name(meta, self.dataset)
        if self.task is not None and self.task != env_name:
            raise ValueError(f"--env.task={self.task!r} but {self.dataset} holds {env_name!r}")
        self.task = env_name
        if self.split not in SPLITS:
            raise ValueError(f"env.split={self.split!r} must be one of {SPLITS}")
        if not 0.0 < self.dropout.p <= 1.0:
            raise ValueError(f"env.dropout.p={self.dropout.p} is outside (0, 1]")
        group_dims(meta, self.dropout_group)  # an unknown group, or one the layout lacks, is refused here
        self.episode_length = self.episode_length or HORIZONS.get(env_name, 400)
        info = json.loads((Path(self.dataset) / "meta" / "info.json").read_text())["features"]
        self.features = {
            "action": PolicyFeature(type=FeatureType.ACTION, shape=tuple(info[ACTION]["shape"])),
            "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=tuple(info[OBS_STATE]["shape"])),
        }
        cameras, size = dataset_cameras(self.dataset)
        if self.dropout_group == "cameras" and not cameras:
            raise ValueError(f"env.dropout_group='cameras': {self.dataset} has no camera images")
        for camera in cameras:
            self.features[f"pixels/{camera}"] = PolicyFeature(type=FeatureType.VISUAL, shape=(size, size, 3))
            self.features_map[f"pixels/{camera}"] = f"observation.images.{camera}"

    @property
    def gym_kwargs(self) -> dict:
        return {}

    def make_one(self, index: int = 0, stride: int = 1) -> gym.Env:
        # sub-env index of stride runs episodes index, index + stride, ...: together the sweep's episodes 0, 1, 2, ...
        protocol = get_protocol("standard")
        env = env_from_dataset(
            self.dataset, self.task, dropout_group=self.dropout_group, dropout=self.dropout,
            mask_seed=protocol.eval_position_seed(self.eval_seed, self.split), horizon=self.episode_length,
            seed_base=protocol.robosuite_eval_placement_seed_base(self.eval_seed, self.split), offset=index,
            stride=stride)
        return RobosuiteEnvView(env, self.task, self.fps, self.episode_length)

    def create_envs(self, n_envs: int, use_async_envs: bool = False) -> dict[str, dict[int, gym.vector.VectorEnv]]:
        fns = [functools.partial(self.make_one, i, n_envs) for i in range(n_envs)]
        vec_cls = gym.vector.AsyncVectorEnv if use_async_envs and n_envs > 1 else gym.vector.SyncVectorEnv
        # SAME_STEP: lerobot-eval reads success from info['final_info'] of the step that ends an episode
        return {self.task: {0: vec_cls(fns, autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)}}
