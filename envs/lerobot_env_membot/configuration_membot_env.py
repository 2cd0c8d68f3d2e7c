"""``MembotMetaWorldEnv``: the draccus config behind ``--env.type=membot_metaworld``."""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import gymnasium as gym
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_STATE

from membot.dropout import DropoutConfig, take_deprecated_dropout_fields
from membot.envs.metaworld import (
    ACTION_DIM,
    OBS_DIM,
    STATE_DIMS,
    MetaWorldEnvConfig,
    make_metaworld_env,
    validate_task,
)
from membot.protocols import get_protocol

from .wrappers import LeRobotEnvView


@EnvConfig.register_subclass("membot_metaworld")
@dataclass
class MembotMetaWorldEnv(EnvConfig):
    task: str = "push-v3"
    fps: int = 80  # MetaWorld v3 control rate (timestep x frame_skip)
    protocol: str = "standard"  # horizon from docs/protocol.md: standard 150 steps, paper 50
    episode_length: int | None = None  # None: the protocol's horizon
    dropout: DropoutConfig = field(default_factory=DropoutConfig)  # --env.dropout.p (probability a frame is seen)
    eval_seed: int = 0  # positions MT1(task, seed=1000 + eval_seed), never the demo positions (seed 0)
    render_backend: str = "schematic"  # schematic (no OpenGL needed) | mujoco (needs EGL/OSMesa)
    features: dict[str, PolicyFeature] = field(default_factory=lambda: {
        "action": PolicyFeature(type=FeatureType.ACTION, shape=(ACTION_DIM,)),
        "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(OBS_DIM,)),
    })
    features_map: dict[str, str] = field(default_factory=lambda: {"action": ACTION, "agent_pos": OBS_STATE})
    # a pixel env: these cameras at image_size (observation.images.<camera>), the state reduced to `state`
    # (full | proprio), and outages hiding every sensor (dropout_group=all) or each camera alone (cameras), as the
    # sweep's --cameras, --image_size, --state and --camera_dropout
    cameras: list[str] = field(default_factory=list)
    image_size: int = 84
    state: str = "full"
    dropout_group: str = "all"
    # deprecated spellings, accepted for one release: --env.dropout.p / .mode / .mean_outage
    obs_prob: float | None = None
    dropout_mode: str | None = None
    mean_outage: float | None = None

    def __post_init__(self) -> None:
        take_deprecated_dropout_fields(self, "env")
        validate_task(self.task)
        protocol = get_protocol(self.protocol)
        if self.episode_length is None:
            self.episode_length = protocol.eval_max_steps
        if not 0.0 < self.dropout.p <= 1.0:
            raise ValueError(f"env.dropout.p={self.dropout.p} is outside (0, 1]")
        if self.render_backend not in ("schematic", "mujoco"):
            raise ValueError(f"env.render_backend={self.render_backend!r} must be schematic or mujoco")
        self.env_config()  # its checks name the pixel fields at fault
        if self.cameras:
            self.features["agent_pos"] = PolicyFeature(type=FeatureType.STATE, shape=(len(STATE_DIMS[self.state]),))
            for camera in self.cameras:
                self.features[f"pixels/{camera}"] = PolicyFeature(
                    type=FeatureType.VISUAL, shape=(self.image_size, self.image_size, 3))
                self.features_map[f"pixels/{camera}"] = f"observation.images.{camera}"

    def env_config(self) -> MetaWorldEnvConfig:
        seed = get_protocol(self.protocol).eval_position_seed(self.eval_seed)
        return MetaWorldEnvConfig(task=self.task, position_seed=seed, max_steps=self.episode_length,
                                  dropout=self.dropout, mask_seed=seed, cameras=list(self.cameras),
                                  image_size=self.image_size, state=self.state, dropout_group=self.dropout_group)

    @property
    def gym_kwargs(self) -> dict:
        return {}

    def make_one(self, index: int = 0, stride: int = 1) -> gym.Env:
        return LeRobotEnvView(make_metaworld_env(self.env_config(), index, stride), self.task, self.fps,
                              self.render_backend)

    def create_envs(self, n_envs: int, use_async_envs: bool = False) -> dict[str, dict[int, gym.vector.VectorEnv]]:
        fns = [functools.partial(self.make_one, i, n_envs) for i in range(n_envs)]
        vec_cls = gym.vector.AsyncVectorEnv if use_async_envs and n_envs > 1 else gym.vector.SyncVectorEnv
        # SAME_STEP: lerobot-eval reads success from info['final_info'] of the step that ends an episode
        vec = vec_cls(fns, autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
        return {self.task: {0: vec}}
