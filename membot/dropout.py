"""Observation dropout: availability masks m_t and the env wrapper that applies them.

One module serves pretraining (torch masks over batches of windows), online finetuning and evaluation
(the gymnasium wrapper), so every stage sees the same outage statistics. Protocol: ``shared/protocol.md``.

Two mask processes:

* ``iid``   -- m_t ~ Bernoulli(p) at every step, the first one included (the paper's setting).
* ``burst`` -- a two-state Markov chain (Gilbert-Elliott) with stationary availability p and mean outage
  length L.  From "available" the chain drops with probability q = (1 - p) / (p L); from "outage" it
  recovers with probability r = 1 / L.  Then P(available) = r / (q + r) = p and outages are geometric
  with mean L.  iid dropout is the special case L = 1 / p (q = 1 - p, r = p).

Reproducibility: the mask of an episode depends only on (seed, episode index), never on what the
policy did, so two methods evaluated with the same seed meet identical outages.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch

MASK_MODES = ("iid", "burst")
INFO_KEY = "obs_available"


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


def burst_transition_probs(p: float, mean_outage: float) -> tuple[float, float]:
    """(drop, recover) probabilities of the Gilbert-Elliott chain with availability p and mean outage L."""
    if mean_outage < 1.0:
        raise ValueError(f"burst mean_outage={mean_outage} must be >= 1 frame")
    recover = 1.0 / mean_outage
    if p == 0.0:
        return 1.0, 0.0
    drop = (1.0 - p) / (p * mean_outage)
    if drop > 1.0:
        raise ValueError(
            f"burst dropout with p={p} needs mean_outage >= (1 - p) / p = {(1 - p) / p:.3f}, got {mean_outage}"
        )
    return drop, recover


def episode_rng(seed: int, episode_index: int) -> np.random.Generator:
    """The generator for one episode's mask: a function of (seed, episode) only."""
    return np.random.default_rng([int(seed), int(episode_index)])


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


def sample_mask_torch(
    mode: str,
    p: float | torch.Tensor,
    shape: tuple[int, int],
    generator: torch.Generator | None = None,
    mean_outage: float | torch.Tensor = 5.0,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """A (B, T) bool mask for training batches; ``p`` and ``mean_outage`` may be scalars or per-row (B,)."""
    if mode not in MASK_MODES:
        raise ValueError(f"dropout mode {mode!r} is not one of {MASK_MODES}")
    batch, length = shape
    p_row = torch.as_tensor(p, dtype=torch.float32, device=device).expand(batch).reshape(batch, 1)
    if bool(((p_row < 0) | (p_row > 1)).any()):
        raise ValueError(f"dropout p must lie in [0, 1], got {p_row.flatten().tolist()}")
    u = torch.rand((batch, length), generator=generator, device=device)
    if mode == "iid":
        return u < p_row
    length_row = torch.as_tensor(mean_outage, dtype=torch.float32, device=device).expand(batch).reshape(batch, 1)
    if bool((length_row < 1.0).any()):
        raise ValueError(f"burst mean_outage={mean_outage} must be >= 1 frame")
    never = p_row == 0  # p = 0: the chain starts in outage and never recovers
    recover = torch.where(never, torch.zeros_like(p_row), 1.0 / length_row)
    drop = (1.0 - p_row) / (p_row.clamp_min(1e-12) * length_row)
    if bool((drop[~never] > 1.0).any()):
        raise ValueError(f"burst dropout needs mean_outage >= (1 - p) / p for every p, got L={mean_outage}")
    drop = drop.clamp(max=1.0)
    out = torch.empty((batch, length), dtype=torch.bool, device=device)
    state = u[:, :1] < p_row
    out[:, :1] = state
    for t in range(1, length):
        ut = u[:, t : t + 1]
        state = torch.where(state, ut >= drop, ut < recover)
        out[:, t : t + 1] = state
    return out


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
    """Zeroes the whole observation when m_t = 0 and reports m_t in ``info['obs_available']``.

    The episode index that seeds the mask is read from ``info['episode_index']`` when the inner env
    publishes one (our MetaWorld schedule does, so sub-envs of a vector env stay aligned with the
    episodes they run); otherwise the wrapper counts its own resets. With ``expose_mask`` the
    observation becomes a dict ``{'state': obs, 'available': [m_t]}`` for policies that take the bit.
    """

    def __init__(self, env: gym.Env, cfg: DropoutConfig, seed: int = 0, expose_mask: bool = False):
        super().__init__(env)
        self.cfg = cfg
        self.mask_seed = seed
        self.expose_mask = expose_mask
        self._resets = 0
        self._stream: MaskStream | None = None
        inner = _space_with_zero(env.observation_space)
        self.observation_space = inner
        if expose_mask:
            available = gym.spaces.Box(0.0, 1.0, shape=(1,), dtype=np.float32)
            if isinstance(inner, gym.spaces.Dict):
                self.observation_space = gym.spaces.Dict({**inner.spaces, "available": available})
            else:
                self.observation_space = gym.spaces.Dict({"state": inner, "available": available})

    def configure(self, cfg: DropoutConfig, seed: int) -> None:
        """New dropout settings from the next reset on (lets an evaluator reuse a built env)."""
        self.cfg, self.mask_seed, self._stream = cfg, seed, None

    def _apply(self, obs: Any, info: dict) -> tuple[Any, dict]:
        assert self._stream is not None, "reset() must be called before step()"
        available = self._stream.next()
        if not available:
            obs = _zero_like(obs)
        info = {**info, INFO_KEY: available}
        if self.expose_mask:
            bit = np.array([float(available)], dtype=np.float32)
            obs = {**obs, "available": bit} if isinstance(obs, dict) else {"state": obs, "available": bit}
        return obs, info

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        episode = info.get("episode_index", self._resets)
        self._resets += 1
        self._stream = MaskStream(self.cfg, episode_rng(self.mask_seed, episode))
        return self._apply(obs, info)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        obs, info = self._apply(obs, info)
        return obs, reward, terminated, truncated, info
