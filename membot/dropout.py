"""Observation dropout in simulators: per-episode availability masks m_t (numpy) and the env wrapper that applies them.

One process definition serves pretraining, online finetuning and evaluation: the iid and burst (Gilbert-Elliott)
chains and their feasibility rule live in ``lerobot_policy_membot.masks`` (the torch masks for training batches);
this module draws the same chains step by step for envs, so every stage sees the same outage statistics.
Protocol: ``docs/protocol.md``; ``p`` is always the probability that a frame is observed.

Reproducibility: the mask of an episode depends only on (seed, episode index), never on what the
policy did, so two methods evaluated with the same seed meet identical outages.
"""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from lerobot_policy_membot.masks import MASK_MODES, burst_transition_probs

__all__ = ["GROUPS_INFO_KEY", "INFO_KEY", "MASK_MODES", "SENSOR_GROUPS", "DropoutConfig", "MaskStream",
           "ObservationDropout", "burst_transition_probs", "episode_rng", "group_rng", "sample_mask",
           "take_deprecated_dropout_fields"]
INFO_KEY = "obs_available"
GROUPS_INFO_KEY = "obs_available_groups"  # {sensor: bool} of a pixel env, one entry per camera and the state
# what an outage hides in a pixel env ({'agent_pos', 'pixels': {camera: image}}): all (every sensor together, one
# mask) | cameras (each camera its own mask; the state, proprioception, always stays)
SENSOR_GROUPS = ("all", "cameras")


@dataclass(frozen=True)
class DropoutConfig:
    """How observations go missing. ``p`` is the stationary probability that a frame is observed."""

    mode: str = "iid"
    p: float = 1.0
    mean_outage: float = 5.0  # L, in frames; burst mode only

    def __post_init__(self) -> None:
        if self.mode not in MASK_MODES:
            raise ValueError(f"dropout mode {self.mode!r} is not one of {MASK_MODES}")
        if not 0.0 <= self.p <= 1.0:
            raise ValueError(f"dropout p={self.p} is outside [0, 1]")
        if self.mode == "burst":
            burst_transition_probs(self.p, self.mean_outage)  # validates L against p


# the flat spellings of earlier releases -> the DropoutConfig field they set
DEPRECATED_DROPOUT_FIELDS = {"obs_prob": "p", "dropout_mode": "mode", "mean_outage": "mean_outage"}


def take_deprecated_dropout_fields(cfg: Any, prefix: str) -> None:
    """Move values given under the old flat names (``--env.obs_prob``, ``--env.dropout_mode``,
    ``--env.mean_outage``) into ``cfg.dropout``, with a warning naming the new flag; the old fields go back to None.
    Kept for one release."""
    given = {new: getattr(cfg, old) for old, new in DEPRECATED_DROPOUT_FIELDS.items() if getattr(cfg, old) is not None}
    if not given:
        return
    for old, new in DEPRECATED_DROPOUT_FIELDS.items():
        if getattr(cfg, old) is not None:
            warnings.warn(f"--{prefix}.{old} is deprecated: use --{prefix}.dropout.{new}", FutureWarning, stacklevel=3)
            setattr(cfg, old, None)
    cfg.dropout = dataclasses.replace(cfg.dropout, **given)


def episode_rng(seed: int, episode_index: int) -> np.random.Generator:
    """The generator for one episode's mask: a function of (seed, episode) only."""
    return np.random.default_rng([int(seed), int(episode_index)])


def group_rng(seed: int, episode_index: int, group: int) -> np.random.Generator:
    """The mask generator of camera ``group`` >= 1 in one episode, independent of the others. Camera 0 draws the
    episode's own mask (``episode_rng``), so a camera alone drops exactly when the whole frame would."""
    return np.random.default_rng([int(seed), int(episode_index), int(group)])


class MaskStream:
    """Draws m_t one step at a time; consumes exactly one uniform per step in both modes."""

    def __init__(self, cfg: DropoutConfig, rng: np.random.Generator):
        self.cfg = cfg
        self.rng = rng
        self._available: bool | None = None
        if cfg.mode == "burst":
            self._drop, self._recover = burst_transition_probs(cfg.p, cfg.mean_outage)

    def next(self) -> bool:
        u = self.rng.random()
        if self.cfg.mode == "iid" or self._available is None:
            # iid steps, and the chain's first state, come from the stationary distribution
            self._available = bool(u < self.cfg.p)
        elif self._available:
            self._available = bool(u >= self._drop)
        else:
            self._available = bool(u < self._recover)
        return self._available


def sample_mask(cfg: DropoutConfig, length: int, rng: np.random.Generator) -> np.ndarray:
    """A (length,) bool mask; identical to ``length`` calls of :meth:`MaskStream.next` on the same rng."""
    if cfg.mode == "iid":
        return rng.random(length) < cfg.p
    stream = MaskStream(cfg, rng)
    return np.fromiter((stream.next() for _ in range(length)), dtype=bool, count=length)


def _space_with_zero(space: gym.Space) -> gym.Space:
    """The same space, widened so that the all-zero observation of an outage lies inside it."""
    if isinstance(space, gym.spaces.Box):
        low, high = np.minimum(space.low, 0).astype(space.dtype), np.maximum(space.high, 0).astype(space.dtype)
        return gym.spaces.Box(low, high, space.shape, space.dtype)
    if isinstance(space, gym.spaces.Dict):
        return gym.spaces.Dict({k: _space_with_zero(v) for k, v in space.spaces.items()})
    return space


def _zero_like(obs: Any) -> Any:
    if isinstance(obs, dict):
        return {k: _zero_like(v) for k, v in obs.items()}
    return np.zeros_like(obs)


class ObservationDropout(gym.Wrapper):
    """Zeroes the whole observation when m_t = 0 and reports m_t in ``info['obs_available']``. With ``dims`` only
    those entries of a flat observation drop (one sensor group, e.g. robosuite's object state, while the rest stays).
    With ``group='cameras'`` (pixel envs) each camera image drops on its own mask and the state never does;
    ``info['obs_available']`` is then True when every camera is seen, and ``info['obs_available_groups']`` gives
    each sensor's bit.

    The episode index that seeds the mask is read from ``info['episode_index']`` when the inner env
    publishes one (our MetaWorld schedule does, so sub-envs of a vector env stay aligned with the
    episodes they run); otherwise the wrapper counts its own resets. With ``expose_mask`` the
    observation becomes a dict ``{'state': obs, 'available': [m_t]}`` for policies that take the bit.
    """

    def __init__(self, env: gym.Env, cfg: DropoutConfig | None = None, seed: int = 0, expose_mask: bool = False,
                 dims: list[int] | None = None, group: str = "all"):
        super().__init__(env)
        if group not in SENSOR_GROUPS:
            raise ValueError(f"dropout group {group!r} must be one of {SENSOR_GROUPS}")
        space = env.observation_space
        self.cameras = list(space["pixels"].spaces) if isinstance(space, gym.spaces.Dict) and "pixels" in space.spaces \
            else []
        if group == "cameras" and not self.cameras:
            raise ValueError("dropout group 'cameras' needs a pixel env (an observation with 'pixels'); this env's "
                             f"observation space is {space}")
        if group == "cameras" and dims is not None:
            raise ValueError("dims (a group of a flat state) and group='cameras' do not combine")
        self.group = group
        self.cfg = cfg or DropoutConfig()
        self.dims = None if dims is None else np.asarray(dims, dtype=np.int64)
        self.mask_seed = seed
        self.expose_mask = expose_mask
        self._resets = 0
        self._stream: MaskStream | None = None
        self._camera_streams: list[MaskStream] = []
        inner = _space_with_zero(env.observation_space)
        self.observation_space = inner
        if expose_mask:
            available = gym.spaces.Box(0.0, 1.0, shape=(1,), dtype=np.float32)
            if isinstance(inner, gym.spaces.Dict):
                self.observation_space = gym.spaces.Dict({**inner.spaces, "available": available})
            else:
                self.observation_space = gym.spaces.Dict({"state": inner, "available": available})

    def _apply(self, obs: Any, info: dict) -> tuple[Any, dict]:
        assert self._stream is not None, "reset() must be called before step()"
        self.observed = obs  # what the sensors saw, before this step's mask: for traces, never for the policy
        if self.group == "cameras":
            return self._apply_cameras(obs, info)
        available = self._stream.next()
        if self.cameras:
            info = {**info, GROUPS_INFO_KEY: {"state": available, **{c: available for c in self.cameras}}}
        if not available:
            if self.dims is None:
                obs = _zero_like(obs)
            else:
                obs = np.array(obs, copy=True)
                obs[..., self.dims] = 0
        info = {**info, INFO_KEY: available}
        if self.expose_mask:
            bit = np.array([float(available)], dtype=np.float32)
            obs = {**obs, "available": bit} if isinstance(obs, dict) else {"state": obs, "available": bit}
        return obs, info

    def _apply_cameras(self, obs: dict, info: dict) -> tuple[Any, dict]:
        seen = {c: stream.next() for c, stream in zip(self.cameras, self._camera_streams, strict=True)}
        pixels = {c: image if seen[c] else np.zeros_like(image) for c, image in obs["pixels"].items()}
        info = {**info, INFO_KEY: all(seen.values()), GROUPS_INFO_KEY: {"state": True, **seen}}
        obs = {**obs, "pixels": pixels}
        if self.expose_mask:
            obs["available"] = np.array([float(all(seen.values()))], dtype=np.float32)
        return obs, info

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """``options`` may set this episode's ``dropout`` (a DropoutConfig) and ``mask_seed``; without them the
        episode uses the settings the wrapper was built with."""
        obs, info = self.env.reset(seed=seed, options=options)
        episode = info.get("episode_index", self._resets)
        self._resets += 1
        options = options or {}
        cfg, mask_seed = options.get("dropout", self.cfg), options.get("mask_seed", self.mask_seed)
        self._stream = MaskStream(cfg, episode_rng(mask_seed, episode))
        if self.group == "cameras":  # the first camera drops on the frame's own mask
            self._camera_streams = [self._stream, *(MaskStream(cfg, group_rng(mask_seed, episode, g))
                                                    for g in range(1, len(self.cameras)))]
        return self._apply(obs, info)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        obs, info = self._apply(obs, info)
        return obs, reward, terminated, truncated, info
