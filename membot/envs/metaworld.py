"""MetaWorld v3 MT1 state environments (39-dim float32 observations), single and vectorized.

Why not ``gymnasium.make('Meta-World/MT1')``: it draws a random position set at every reset, so which
goal an episode gets depends on reset order. Here episode k of an env is pinned to position set
``tasks[(offset + k * stride) % 50]`` of ``metaworld.MT1(task, seed=position_seed)``; a vector env of N
sub-envs gives sub-env i the offset i and stride N, so N envs together run episodes 0, 1, 2, ... exactly
once each, whatever order they finish in. The same episode index seeds the dropout mask.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field

import gymnasium as gym
import metaworld
import numpy as np
from metaworld.env_dict import ALL_V3_ENVIRONMENTS
from metaworld.wrappers import AutoTerminateOnSuccessWrapper

from membot.dropout import SENSOR_GROUPS, DropoutConfig, ObservationDropout

TASK_NAMES: tuple[str, ...] = tuple(sorted(ALL_V3_ENVIRONMENTS))
OBS_DIM = 39
ACTION_DIM = 4
# which entries of the 39-dim frame a pixel dataset keeps as observation.state: all of them, or proprioception only
# (hand position and gripper opening, now and one frame before), so that objects and goals are seen by the cameras
STATE_DIMS: dict[str, tuple[int, ...]] = {"full": tuple(range(OBS_DIM)), "proprio": (0, 1, 2, 3, 18, 19, 20, 21)}


def validate_task(name: str) -> str:
    if name not in ALL_V3_ENVIRONMENTS:
        raise ValueError(
            f"unknown MetaWorld task {name!r}. Valid MT1 task names ({len(TASK_NAMES)}): {', '.join(TASK_NAMES)}"
        )
    return name


@functools.lru_cache(maxsize=64)
def mt1_position_sets(task: str, position_seed: int) -> tuple:
    """The 50 pre-sampled object/goal position sets of ``metaworld.MT1(task, seed=position_seed)``."""
    return tuple(metaworld.MT1(validate_task(task), seed=position_seed).train_tasks)


def control_fps(env: gym.Env | str) -> int:
    """Control frequency from the simulator's control period (timestep * frame_skip), not a guess."""
    if isinstance(env, str):
        env = ALL_V3_ENVIRONMENTS[validate_task(env)]()
    fps = 1.0 / env.unwrapped.dt
    if abs(fps - round(fps)) > 1e-6:
        raise ValueError(f"control period {env.unwrapped.dt}s is not a whole number of frames per second")
    return int(round(fps))


@dataclass
class MetaWorldEnvConfig:
    task: str = "reach-v3"
    position_seed: int = 0
    max_steps: int = 150
    terminate_on_success: bool = True
    dropout: DropoutConfig = field(default_factory=DropoutConfig)
    mask_seed: int = 0
    expose_mask: bool = False
    # pixel env: these cameras rendered at image_size into {'agent_pos': state, 'pixels': {camera: (H, W, 3)}},
    # LeRobot's layout for camera envs; empty: the flat 39-dim state
    cameras: list[str] = field(default_factory=list)
    image_size: int = 84
    state: str = "full"  # full | proprio (STATE_DIMS; pixel envs only)
    dropout_group: str = "all"  # all | cameras (pixel envs: each camera drops on its own, the state stays)

    def __post_init__(self) -> None:
        validate_task(self.task)
        if self.max_steps < 1:
            raise ValueError(f"max_steps={self.max_steps} must be >= 1")
        if self.state not in STATE_DIMS:
            raise ValueError(f"state={self.state!r} must be one of {sorted(STATE_DIMS)}")
        if not self.cameras and (self.state != "full" or self.dropout_group != "all"):
            raise ValueError(f"state={self.state!r} and dropout_group={self.dropout_group!r} need cameras "
                             "(a pixel env)")
        if self.dropout_group not in SENSOR_GROUPS:
            raise ValueError(f"dropout_group={self.dropout_group!r} must be one of {SENSOR_GROUPS}")


class PositionSchedule(gym.Wrapper):
    """Pins episode k to a fixed MT1 position set and reports ``episode_index`` / ``position_index``.

    ``reset(options=...)`` may name the episode (``episode_index``) and, for that episode, another
    ``position_seed`` (the evaluation seeds' MT1(task, seed=1000 + s)) than the one the env was built with.
    """

    def __init__(self, env: gym.Env, task: str, position_seed: int, offset: int = 0, stride: int = 1):
        super().__init__(env)
        self.task = task
        self.position_seed = position_seed
        self.offset = offset
        self.stride = stride
        self.episodes_started = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        episode = self.offset + self.episodes_started * self.stride
        if options and "episode_index" in options:
            episode = int(options["episode_index"])
        self.episodes_started += 1
        positions = mt1_position_sets(self.task, (options or {}).get("position_seed", self.position_seed))
        position = episode % len(positions)
        self.env.unwrapped.set_task(positions[position])
        obs, info = self.env.reset(seed=seed, options=options)
        return obs, {**info, "episode_index": episode, "position_index": position}


class Float32Observation(gym.ObservationWrapper):
    """LeRobot stores float32; MetaWorld emits float64."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        space = env.observation_space
        self.observation_space = gym.spaces.Box(
            space.low.astype(np.float32), space.high.astype(np.float32), space.shape, np.float32
        )

    def observation(self, observation: np.ndarray) -> np.ndarray:
        return observation.astype(np.float32)


class PixelObservation(gym.ObservationWrapper):
    """Camera frames of the simulator beside the state: ``{'agent_pos': state[dims], 'pixels': {camera: image}}``,
    rendered from the state the observation reports (as the collector renders its demos)."""

    def __init__(self, env: gym.Env, cameras: list[str], image_size: int, dims: tuple[int, ...], where: str):
        from membot.envs.cameras import CameraRenderer

        super().__init__(env)
        self.renderer = CameraRenderer(env.unwrapped.model, list(cameras), image_size, where=where)
        self.dims = np.asarray(dims, dtype=np.int64)
        state = env.observation_space
        image = gym.spaces.Box(0, 255, (image_size, image_size, 3), np.uint8)
        self.observation_space = gym.spaces.Dict({
            "agent_pos": gym.spaces.Box(state.low[self.dims], state.high[self.dims], (len(dims),), np.float32),
            "pixels": gym.spaces.Dict({c: image for c in cameras})})

    def observation(self, observation: np.ndarray) -> dict:
        return {"agent_pos": observation[self.dims], "pixels": self.renderer.render(self.env.unwrapped.data)}

    def close(self) -> None:
        self.renderer.close()
        super().close()


def make_metaworld_env(cfg: MetaWorldEnvConfig, offset: int = 0, stride: int = 1) -> gym.Env:
    """One MT1 env: time limit, optional termination at success, float32 obs, cameras when named, dropout
    outermost."""
    env = ALL_V3_ENVIRONMENTS[cfg.task]()
    env.seed(cfg.position_seed)
    env.max_path_length = max(env.max_path_length, cfg.max_steps)
    env = gym.wrappers.TimeLimit(env, cfg.max_steps)
    env = AutoTerminateOnSuccessWrapper(env)
    env.toggle_terminate_on_success(cfg.terminate_on_success)
    env = PositionSchedule(env, cfg.task, cfg.position_seed, offset, stride)
    env = Float32Observation(env)
    if cfg.cameras:
        env = PixelObservation(env, cfg.cameras, cfg.image_size, STATE_DIMS[cfg.state], f"MetaWorld {cfg.task}")
    return ObservationDropout(env, cfg.dropout, seed=cfg.mask_seed, expose_mask=cfg.expose_mask,
                              group=cfg.dropout_group)


def make_metaworld_vec_env(
    cfg: MetaWorldEnvConfig,
    num_envs: int,
    asynchronous: bool = False,
    autoreset_mode: gym.vector.AutoresetMode = gym.vector.AutoresetMode.NEXT_STEP,
) -> gym.vector.VectorEnv:
    """N envs that together run episodes 0, 1, 2, ... (sub-env i runs i, i + N, ...)."""
    if num_envs < 1:
        raise ValueError(f"num_envs={num_envs} must be >= 1")
    fns: list[Callable[[], gym.Env]] = [
        functools.partial(make_metaworld_env, cfg, i, num_envs) for i in range(num_envs)
    ]
    vec_cls = gym.vector.AsyncVectorEnv if asynchronous else gym.vector.SyncVectorEnv
    return vec_cls(fns, autoreset_mode=autoreset_mode)
