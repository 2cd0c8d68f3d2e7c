"""Recurrent replay: whole episodes in flat arrays, sampled as sequence windows with priorities (R2D2).

No hidden states are stored: the learner recomputes every belief from a window's first step with the current
weights, so none go stale. By default a window *is* a whole episode, so each belief is exactly the one the policy
had when it acted.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from lerobot_policy_membot import right_align
from torch import Tensor


@dataclass
class Windows:
    """A batch of B windows of up to L steps, valid steps first (the layout ``MembotPolicy.beliefs`` takes).

    ``obs``, ``prev_action`` and ``seq_valid`` have L + 1 steps: position ``lengths`` holds the observation after
    the window's last step, so one belief pass gives b_t and b_{t+1}.
    """

    ends: np.ndarray  # (B,) replay index of each window's last step (where priorities are written back)
    obs: Tensor  # (B, L + 1, D) raw observations as the agent saw them (zeros in an outage)
    prev_action: Tensor  # (B, L + 1, A) a_{t-1}; zeros at an episode's first step
    seq_valid: Tensor  # (B, L + 1)
    action: Tensor  # (B, L, A)
    reward: Tensor  # (B, L) raw rewards
    terminal: Tensor  # (B, L) 1 at a true termination (success), 0 at a time limit
    lengths: Tensor  # (B,) valid steps per window
    loss_mask: Tensor  # (B, L) valid and past the burn-in (unless the window starts its episode)
    weights: Tensor  # (B,) importance weights of the prioritized draw


class EpisodeReplay:
    """Whole episodes in flat arrays (oldest dropped first), windows sampled with priorities."""

    def __init__(self, capacity: int, obs_dim: int, action_dim: int):
        self.capacity = capacity
        self.obs = np.zeros((capacity, obs_dim), np.float32)  # what the agent saw (zeros in an outage)
        self.next_obs = np.zeros((capacity, obs_dim), np.float32)
        self.action = np.zeros((capacity, action_dim), np.float32)
        self.reward = np.zeros(capacity, np.float32)
        self.terminal = np.zeros(capacity, np.float32)  # 1 at success (true termination), not at time limit
        self.episode = np.full(capacity, -1, np.int64)
        self.step = np.zeros(capacity, np.int64)  # index within the episode
        self.priority = np.zeros(capacity, np.float64)
        self.last = np.zeros(capacity, bool)  # the episode's final step: where a whole-episode window ends
        self.size = self.cursor = 0
        self.episodes_added = 0

    def add_episode(self, obs, next_obs, action, reward, terminal) -> None:
        n = len(action)
        idx = (self.cursor + np.arange(n)) % self.capacity
        # drop the whole episodes that the new one overwrites, so no window spans two episodes
        stale = np.isin(self.episode, np.unique(self.episode[idx][self.episode[idx] >= 0]))
        self.episode[stale] = -1
        self.priority[stale] = 0.0
        self.obs[idx], self.next_obs[idx], self.action[idx] = obs, next_obs, action
        self.reward[idx], self.terminal[idx] = reward, terminal
        self.episode[idx], self.step[idx] = self.episodes_added, np.arange(n)
        self.last[idx] = np.arange(n) == n - 1
        self.priority[idx] = self.priority.max() if self.size else 1.0
        self.episodes_added += 1
        self.cursor = (self.cursor + n) % self.capacity
        self.size = min(self.capacity, self.size + n)

    def longest_episode(self) -> int:
        return int(self.step[self.episode >= 0].max()) + 1 if self.size else 0

    def sample(self, batch: int, length: int, rng: np.random.Generator, alpha: float, beta: float,
               whole_episodes: bool = False):
        """Window end indices by priority^alpha, (B, length) indices ending there, validity, IS weights.
        With ``whole_episodes`` windows end only at episode ends (pass length >= the longest episode)."""
        valid_end = (self.episode >= 0) & (self.last if whole_episodes else True)
        p = np.where(valid_end, self.priority, 0.0) ** alpha
        p = p / p.sum()
        ends = rng.choice(self.capacity, size=batch, p=p)
        back = np.arange(length - 1, -1, -1)
        steps_back = np.minimum(back[None], self.step[ends][:, None])  # cut at the episode start
        index = (ends[:, None] - steps_back) % self.capacity
        valid = back[None] <= self.step[ends][:, None]
        weights = (len(np.flatnonzero(valid_end)) * p[ends]) ** (-beta)
        return ends, index, valid, (weights / weights.max()).astype(np.float32)

    def windows(self, batch: int, rng: np.random.Generator, alpha: float, beta: float, whole_episodes: bool,
                seq_len: int, burn_in: int) -> Windows:
        """A prioritized batch of windows: whole episodes, or ``burn_in + seq_len`` steps ending at random steps."""
        length = self.longest_episode() if whole_episodes else burn_in + seq_len
        ends, index, valid_np, weights = self.sample(batch, length, rng, alpha, beta, whole_episodes)
        # windows cut at the episode start are padded at their front: move their valid steps first
        align, lengths = right_align(torch.from_numpy(valid_np))
        index = np.take_along_axis(index, align.numpy(), 1)
        valid = torch.arange(length)[None] < lengths[:, None]
        rows = torch.arange(batch)
        last = index[np.arange(batch), lengths.numpy() - 1]
        obs = torch.from_numpy(self.obs[index])
        seq_obs = torch.cat([obs, torch.zeros_like(obs[:, :1])], 1)
        seq_obs[rows, lengths] = torch.from_numpy(self.next_obs[last])
        action = torch.from_numpy(self.action[index])
        step0 = self.step[index[:, 0]] == 0  # the window starts its episode: zero prev action there
        prev = torch.cat([torch.zeros_like(action[:, :1]), action], 1)
        if not step0.all():
            before = (index[:, 0] - 1) % self.capacity
            prev[~torch.from_numpy(step0), 0] = torch.from_numpy(self.action[before[~step0]])
        seq_valid = torch.cat([valid, torch.zeros_like(valid[:, :1])], 1)
        seq_valid[rows, lengths] = True
        loss_mask = valid & (torch.from_numpy(step0)[:, None] | (torch.arange(length)[None] >= burn_in))
        return Windows(ends=ends, obs=seq_obs, prev_action=prev, seq_valid=seq_valid, action=action,
                       reward=torch.from_numpy(self.reward[index]), terminal=torch.from_numpy(self.terminal[index]),
                       lengths=lengths, loss_mask=loss_mask, weights=torch.from_numpy(weights))

    def update_priorities(self, ends: np.ndarray, priorities: np.ndarray) -> None:
        self.priority[ends] = np.maximum(priorities, 1e-6)

    def state_dict(self) -> dict:
        return {k: v for k, v in vars(self).items()}

    def load_state_dict(self, state: dict) -> None:
        vars(self).update(state)
