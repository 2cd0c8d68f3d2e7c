"""Availability masks m_t for training batches, and the one definition of the burst (Gilbert-Elliott) chain.

Two mask processes, both with ``p`` = the stationary probability that a frame is observed:

* ``iid``   -- m_t ~ Bernoulli(p) at every step, the first one included (the paper's setting).
* ``burst`` -- a two-state Markov chain with availability p and mean outage length L. From "available" it drops
  with probability q = (1 - p) / (p L); from "outage" it recovers with probability r = 1 / L. Then
  P(available) = r / (q + r) = p and outages are geometric with mean L. q <= 1 needs L >= (1 - p) / p; iid dropout
  is the special case L = 1 / p.

The numpy side (per-episode masks for simulators, the gymnasium wrapper) lives in ``membot.dropout`` and uses the
same two functions below, so training and evaluation masks follow one formula.
"""

from __future__ import annotations

import torch

MASK_MODES = ("iid", "burst")


def min_mean_outage(p):
    """The shortest mean outage L a burst chain with availability p can have: (1 - p) / p (floats or tensors)."""
    return (1 - p) / p


def burst_drop_probability(p, mean_outage):
    """q = (1 - p) / (p L): the chance an available frame is followed by an outage (floats or tensors)."""
    return (1 - p) / (p * mean_outage)


def burst_transition_probs(p: float, mean_outage: float) -> tuple[float, float]:
    """(drop, recover) probabilities of the chain with availability p and mean outage L; a clear error if none."""
    if mean_outage < 1.0:
        raise ValueError(f"burst mean_outage={mean_outage} must be >= 1 frame")
    recover = 1.0 / mean_outage
    if p == 0.0:
        return 1.0, 0.0
    drop = burst_drop_probability(p, mean_outage)
    if drop > 1.0:
        raise ValueError(
            f"burst dropout with p={p} needs mean_outage >= (1 - p) / p = {min_mean_outage(p):.3f}, got {mean_outage}"
        )
    return drop, recover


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
    drop = burst_drop_probability(p_row.clamp_min(1e-12), length_row)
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
