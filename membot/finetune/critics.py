"""The critics of recurrent SAC: an ensemble of Q(b, a) on the policy's (detached) belief, REDQ's subset minimum,
and n-step returns inside a window."""

from __future__ import annotations

import torch
from lerobot_policy_membot.modeling_membot import mlp
from torch import Tensor, nn


class CriticEnsemble(nn.Module):
    """N independent Q(b, a) MLPs evaluated in one call: (N, B) values."""

    def __init__(self, n: int, belief_dim: int, action_dim: int, dims: list[int]):
        super().__init__()
        self.qs = nn.ModuleList(mlp(belief_dim + action_dim, dims, 1) for _ in range(n))

    def forward(self, belief: Tensor, action: Tensor) -> Tensor:
        x = torch.cat([belief, action], dim=-1)
        return torch.stack([q(x).squeeze(-1) for q in self.qs])


def ensemble_target(q_next: Tensor, subset: int, generator: torch.Generator | None = None) -> Tensor:
    """min over a random subset of ``subset`` critics (rows of q_next (N, B)), as in REDQ."""
    chosen = torch.randperm(q_next.shape[0], generator=generator)[:subset]
    return q_next[chosen].min(dim=0).values


def n_step_returns(reward: Tensor, terminal: Tensor, lengths: Tensor, n: int, gamma: float):
    """Per window step t (B, L): sum_k gamma^k r_{t+k} over up to n steps, stopping at a terminal step or the
    window's last valid step; gamma^k (0 after a terminal) to weigh the bootstrap; and its index t + k into
    the (B, L + 1) beliefs, where position ``lengths`` holds the belief after the last step."""
    bsz, length = reward.shape
    t = torch.arange(length)[None].expand(bsz, length)
    ret = torch.zeros(bsz, length)
    discount = torch.ones(bsz, length)
    steps = torch.zeros(bsz, length, dtype=torch.long)
    alive = torch.ones(bsz, length, dtype=torch.bool)
    for k in range(n):
        j = t + k
        use = alive & (j < lengths[:, None])
        jc = j.clamp(max=length - 1)
        ret = ret + torch.where(use, discount * reward.gather(1, jc), 0.0)
        discount = torch.where(use, discount * gamma, discount)
        steps = steps + use.long()
        alive = alive & ~(use & (terminal.gather(1, jc) > 0))
    return ret, torch.where(alive, discount, 0.0), t + steps
