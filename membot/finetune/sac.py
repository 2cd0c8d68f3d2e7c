"""Online recurrent SAC finetuning of a pretrained MEMBOT policy under observation dropout.

Read top to bottom: config, replay buffer of whole episodes, the belief pass over sequence windows, the
critic / actor / temperature / BC updates, the loop, checkpoints. ``membot finetune --policy.path=CKPT
--env.task=push-v3 --obs_prob=0.5`` runs it (``make finetune``).

Design (why it is built this way). The figures quoted below come from one-seed diagnostic runs (3-10k env
steps, 20 evaluation episodes) made while building this; they are not committed under ``results/``.

* Belief. The actor is the pretrained policy itself: MLP encoder -> memory observer -> belief b_t ->
  the task's tanh-Gaussian head. The critics read the *same* belief, detached: Q_k(sg(b_t), a_t). TD
  targets are noisy early in finetuning; letting them reshape the belief would wreck what pretraining
  learned. The belief is trained by the actor loss (the paper's joint encoder-policy update: gradients
  of alpha log pi(a|b) - min Q(sg(b), a) flow through a = pi(b) into observer and encoder), by the BC
  updates, and by the reconstruction term (weight 0.1 online). The critic's input stays detached in the
  actor loss too: attached, the encoder can raise Q by moving the belief instead of the action; in one run
  each, drawer-close fell to 20% at 8.1k env steps (p=0.5) and 75% at 10k (p=1.0) attached, against 80%
  and 100% detached. ``joint_encoder=False`` freezes encoder and observer (the transfer setting): then
  only the heads move.
* Recurrent replay. Episodes are stored whole, and by default a sample *is* a whole episode
  (``whole_episodes``): the belief at every step is recomputed from the episode start with the current
  weights, exactly the belief the policy has when it acts, so no hidden states are stored and none go
  stale. A burn-in window from the zero state (``whole_episodes=False``: ``burn_in + seq_len`` steps
  ending at a random step, losses past the burn-in) is close to that when every frame arrives and far from
  it under dropout; measured on plate-slide at p=0.5, the actor trained on those beliefs took success from
  95% to 70-75% in 3k env steps where whole episodes held 95%. Samples are drawn with priorities
  0.9 max + 0.1 mean |TD error| over their steps (R2D2), corrected by importance weights.
* Critics. An ensemble of ``num_critics`` Q-networks; the target is the ``n_step`` return within the
  window plus gamma^n (1 - terminal) (min over a random subset of ``critic_subset`` target critics of
  Q(b', a') - alpha log pi(a'|b')), a' from the current policy (REDQ/RLPD when num_critics >
  critic_subset), b' the belief n steps on. Targets are Polyak averages. n-step targets (as in R2D2)
  and rewards scaled by ``reward_scale`` (0.01 for MetaWorld) because the critic must be near the returns
  by the time the actor starts: one-step targets on raw rewards had Q at 23 after 1,250 updates against
  returns near 700 (plate-slide), a critic that only sees a few steps ahead.
* Episodes. Training episodes run to the horizon and are cut by the time limit (bootstrapped), not ended
  at success: an end at success forfeits the dense reward still to come, which teaches SAC to postpone it.
* Temperature. alpha = exp(log_alpha), tuned by the dual loss toward ``target_entropy`` (default -|A|).
* BC. Every ``bc_every`` gradient steps, one behaviour-cloning + reconstruction step on the demos with
  the policy's own pretraining loss (``MembotPolicy.forward``), masks on.
* Anchor (``actor_bc_weight``, 2 by default). Between those BC steps the actor follows Q alone, and a
  critic that is still flat in the action moves it anyway: Adam scales even a tiny gradient up to a
  full-lr step. Without the anchor, SAC ended below its own BC steps alone on drawer-close and plate-slide
  (results/finetune/). TD3+BC's fix puts the demos in the actor's own step: (alpha log pi - Q) / mean|Q| +
  weight x the deterministic action's squared error on a demo batch. The error, not the demos' NLL: with
  the head's small std the NLL's gradient was 250-5,000x the Q term's, which left Q no say. Weight 2 over
  TD3+BC's 0.4 (weak start, seed 1, p=0.5): at 0.4 drawer-close was at 10% after 6k env steps and
  plate-slide at 45% after 4k, against 100% and 90% at 2 and 60% and 95% for BC only.

Resume is exact: a checkpoint is written only between episodes and holds weights, optimizers, replay
buffer, priorities, every RNG state and the env's episode counter.
"""

from __future__ import annotations

import copy
import csv
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from lerobot.utils.constants import ACTION, OBS_STATE
from lerobot_policy_membot.modeling_membot import mlp, tanh_gaussian_sample
from torch import Tensor, nn
from tqdm.auto import tqdm

from membot.dropout import DropoutConfig
from membot.envs.metaworld import MetaWorldEnvConfig, make_metaworld_env, validate_task
from membot.protocols import get_protocol

log = logging.getLogger(__name__)
STATE_FILE = "finetune_state.pt"


# ------------------------------------------------------------------------------------------ config
@dataclass
class FinetuneEnv:
    task: str = "reach-v3"
    protocol: str = "standard"  # horizon (standard 150, paper 50)
    obs_prob: float = 0.5  # p during finetuning
    obs_prob_max: float | None = None  # with it, each episode draws p ~ U[obs_prob, obs_prob_max]
    dropout_mode: str = "iid"
    mean_outage: float = 5.0
    position_seed: int = 0  # training positions: MT1(task, seed=0), the demo positions; eval uses 1000 + s
    # Training episodes run to the horizon. Ending them at success forfeits the dense reward of the steps left
    # (MetaWorld pays up to 10 a step at the goal), so SAC learns to put success off: on plate-slide, 3k steps
    # raised the return from 126 to 163 while success fell from 100% to 80% (50 eval episodes). Evaluation
    # still ends at success, as in the sweep.
    terminate_on_success: bool = False
    horizon: int | None = None  # training episode length; None: the protocol's (MetaWorld) or the task's (robosuite)
    # robosuite instead of MetaWorld: a dataset converted by `membot convert robomimic`; its env_args rebuild
    # the env and `task` must be its env name (e.g. Lift)
    robosuite_dataset: str | None = None


@dataclass
class PolicySource:
    path: str = ""  # pretrained membot checkpoint: a pretrained_model folder or a Hub repo id


@dataclass
class FinetuneConfig:
    policy: PolicySource = field(default_factory=PolicySource)
    env: FinetuneEnv = field(default_factory=FinetuneEnv)
    output_dir: str = "outputs/finetune"
    demo_repo_id: str | None = None  # BC data; None: the checkpoint's training data is unknown -> no BC
    demo_root: str | None = None
    total_env_steps: int = 100_000  # paper: 100,000
    learning_starts: int = 1_000  # env steps collected (by the pretrained policy itself) before the first update
    actor_starts: int = 1_000  # gradient updates of the critics alone before the actor and alpha move
    utd: float = 1.0  # gradient updates per env step
    batch_size: int = 8  # sequence windows per update: 8 whole episodes ~ 1,200 steps (the paper's 256 were steps)
    seq_len: int = 16  # steps of each window that carry losses
    burn_in: int = 8  # steps that only warm the belief up
    # Windows are whole episodes (batch_size episodes an update; seq_len and burn_in unused): every belief is
    # then the one the policy has when it acts, computed from the episode start. A burn-in from the zero state
    # is close to that with every frame seen, far from it under dropout, where the actor then learns on
    # beliefs it never meets when acting.
    # Measured on plate-slide at p=0.5 (3k env steps, 20 eval episodes): burn-in windows 95% -> 70-75%, whole
    # episodes 95% -> 95%, and faster (whole episodes batch the LSTM over 8 long rows instead of 64 short ones).
    whole_episodes: bool = True
    buffer_steps: int = 100_000
    gamma: float = 0.99
    # n-step TD inside each window (R2D2): Polyak targets carry value back about one step per 1 / tau updates,
    # n steps at a time with n-step targets
    n_step: int = 8
    # Rewards are multiplied by this in the TD targets (logs keep raw returns). Adam moves each critic weight by
    # about lr a step, so a critic output climbs roughly 0.02 an update: at MetaWorld's scale (up to 10 a
    # step, returns near 1,000) it would need tens of thousands of updates to reach the returns.
    # None: 0.1 / the env's largest per-step reward (MetaWorld 10 -> 0.01, robosuite 1 -> 0.1).
    reward_scale: float | None = None
    tau: float = 0.005
    lr: float = 1e-4  # critics, temperature and BC steps (paper: 1e-4)
    # 10x below the critics': at lr 1e-4 the actor's Adam steps, following a critic still far from the true
    # returns, took the pretrained drawer-close policy from 100% to 0% in 1,500 env steps; at 1e-5 it held
    actor_lr: float | None = 1e-5  # None: lr
    num_critics: int = 2
    critic_subset: int = 2  # min over this many randomly chosen critics
    critic_dims: list[int] = field(default_factory=lambda: [256, 256])
    init_alpha: float = 1e-3  # small: a BC-pretrained policy is nearly deterministic; a large entropy bonus erases it
    target_entropy: float | None = None  # None: -action_dim
    joint_encoder: bool = True  # actor gradients reach encoder + observer
    bc_every: int = 2  # a BC step every this many gradient steps (0: never)
    bc_batch_size: int = 64
    # TD3+BC's anchor in the actor's own loss, on the same optimizer step: (alpha log pi - Q) / mean|Q| +
    # actor_bc_weight x the squared error of the deterministic action on a demo batch (TD3+BC's alpha = 2.5 is
    # weight 0.4). The Q term is then scale-free and the demos pull back every step. 0: off, the actor follows
    # Q alone between the separate BC steps. Costs one demo forward pass per actor update.
    actor_bc_weight: float = 2.0
    recon_weight: float = 0.1  # lambda online
    priority_eta: float = 0.9
    priority_alpha: float = 0.6
    priority_beta: float = 0.4
    eval_every: int = 5_000  # env steps; 0: no periodic eval
    eval_episodes: int = 20
    save_every: int = 5_000  # env steps (at the next episode end)
    seed: int = 0
    resume: bool = False
    progress: bool = True
    wandb: bool = False

    def __post_init__(self) -> None:
        if not self.policy.path:
            raise ValueError("--policy.path (a pretrained membot checkpoint) is required")
        if self.env.robosuite_dataset is None:
            validate_task(self.env.task)
        get_protocol(self.env.protocol)
        for p in (self.env.obs_prob, self.env.obs_prob_max):
            if p is not None and not 0.0 < p <= 1.0:
                raise ValueError(f"observation probability {p} is outside (0, 1]")
        if self.env.horizon is not None and self.env.horizon < 1:
            raise ValueError(f"env.horizon={self.env.horizon} must be >= 1")
        if self.critic_subset < 1 or self.critic_subset > self.num_critics:
            raise ValueError(f"critic_subset={self.critic_subset} must be in [1, num_critics={self.num_critics}]")
        for name in ("total_env_steps", "batch_size", "seq_len", "buffer_steps", "n_step"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}={getattr(self, name)} must be >= 1")


# ------------------------------------------------------------------------------------------ replay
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

    def update_priorities(self, ends: np.ndarray, priorities: np.ndarray) -> None:
        self.priority[ends] = np.maximum(priorities, 1e-6)

    def state_dict(self) -> dict:
        return {k: v for k, v in vars(self).items()}

    def load_state_dict(self, state: dict) -> None:
        vars(self).update(state)


# ------------------------------------------------------------------------------------------ networks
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


# ------------------------------------------------------------------------------------------ the learner
class RecurrentSAC:
    def __init__(self, cfg: FinetuneConfig, policy, pre, post, task: str):
        self.cfg, self.policy, self.pre, self.post, self.task = cfg, policy, pre, post, task
        self.task_index = policy.config.task_names.index(task) if task in policy.config.task_names else 0
        policy.config.recon_weight = cfg.recon_weight
        belief_dim = policy.observer.belief_dim
        self.action_dim = policy.action_dim
        self.critics = CriticEnsemble(cfg.num_critics, belief_dim, self.action_dim, cfg.critic_dims)
        self.targets = copy.deepcopy(self.critics).requires_grad_(False)
        self.log_alpha = torch.tensor(math.log(cfg.init_alpha), requires_grad=True)
        self.target_entropy = cfg.target_entropy if cfg.target_entropy is not None else -float(self.action_dim)
        belief_params = list(policy.encoder.parameters()) + list(policy.observer.parameters())
        head_params = list(policy.heads.parameters())
        actor_params = head_params + (belief_params if cfg.joint_encoder else [])
        if not cfg.joint_encoder:
            for p in belief_params:
                p.requires_grad_(False)
        self.actor_opt = torch.optim.Adam(actor_params, lr=cfg.actor_lr if cfg.actor_lr is not None else cfg.lr)
        self.critic_opt = torch.optim.Adam(self.critics.parameters(), lr=cfg.lr)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=cfg.lr)
        self.bc_opt = torch.optim.Adam([p for p in policy.parameters() if p.requires_grad], lr=cfg.lr)
        self.generator = torch.Generator().manual_seed(cfg.seed)
        self.updates = 0
        if cfg.reward_scale is not None:
            self.reward_scale = cfg.reward_scale
        else:
            self.reward_scale = 0.1 if cfg.env.robosuite_dataset is not None else 0.01

    @property
    def alpha(self) -> Tensor:
        return self.log_alpha.exp()

    def beliefs(self, obs: Tensor, prev_action: Tensor, valid: Tensor) -> Tensor:
        """Beliefs (B, T, D) for raw observation windows, valid steps first (the policy's own sequence pass)."""
        b, t = obs.shape[:2]
        processed = self.pre({OBS_STATE: obs.reshape(b * t, -1), "task": [self.task] * (b * t)})
        norm = processed[OBS_STATE].reshape(b, t, -1)
        available = processed["observation.available"].reshape(b, t)
        inputs = self.policy.observer_input(norm, available, prev_action, valid)
        return self.policy._sequence_beliefs(inputs, valid.sum(1))

    def head(self, belief: Tensor) -> tuple[Tensor, Tensor]:
        task = torch.full(belief.shape[:1], self.task_index, dtype=torch.long)
        return self.policy.heads(belief, task)

    def update(self, replay: EpisodeReplay, rng: np.random.Generator, demos=None) -> dict[str, float]:
        cfg = self.cfg
        length = replay.longest_episode() if cfg.whole_episodes else cfg.burn_in + cfg.seq_len
        ends, index, valid_np, weights_np = replay.sample(cfg.batch_size, length, rng, cfg.priority_alpha,
                                                          cfg.priority_beta, cfg.whole_episodes)
        # right-align: valid steps first (windows cut at the episode start are padded at their front)
        order = np.argsort(~valid_np, axis=1, kind="stable")
        index = np.take_along_axis(index, order, 1)
        valid = torch.from_numpy(np.take_along_axis(valid_np, order, 1))
        lengths = valid.sum(1)
        obs = torch.from_numpy(replay.obs[index])
        last = index[np.arange(len(index)), lengths.numpy() - 1]
        # o_0 .. o_{n-1} and the final next observation: one pass gives b_t and b_{t+1}
        seq_obs = torch.cat([obs, torch.zeros_like(obs[:, :1])], 1)
        seq_obs[torch.arange(len(index)), lengths] = torch.from_numpy(replay.next_obs[last])
        action = torch.from_numpy(replay.action[index])
        step0 = replay.step[index[:, 0]] == 0  # the window starts its episode: zero prev action there
        prev = torch.cat([torch.zeros_like(action[:, :1]), action], 1)
        if not step0.all():
            before = (index[:, 0] - 1) % replay.capacity
            prev[~torch.from_numpy(step0), 0] = torch.from_numpy(replay.action[before[~step0]])
        seq_valid = torch.cat([valid, torch.zeros_like(valid[:, :1])], 1)
        seq_valid[torch.arange(len(index)), lengths] = True
        reward = torch.from_numpy(replay.reward[index]) * self.reward_scale
        terminal = torch.from_numpy(replay.terminal[index])
        # loss mask: valid, and past the burn-in unless the window starts at the episode start
        pos = torch.arange(length)[None]
        starts_episode = torch.from_numpy(step0)[:, None]
        loss_mask = valid & (starts_episode | (pos >= cfg.burn_in))
        weights = torch.from_numpy(weights_np)

        belief_all = self.beliefs(seq_obs, prev, seq_valid)  # (B, L + 1, D)
        b = belief_all[:, :-1]
        m = loss_mask

        # --- critics: TD to the n-step return + gamma^n (1 - terminal) (min_subset Q_target(b', a') - alpha log pi)
        ret, discount, boot = n_step_returns(reward, terminal, lengths, cfg.n_step, cfg.gamma)
        with torch.no_grad():
            b_boot = belief_all[torch.arange(len(index))[:, None], boot][m]
            mean, log_std = self.head(b_boot)
            a_next, logp_next = tanh_gaussian_sample(mean, log_std)
            q_next = ensemble_target(self.targets(b_boot, a_next), cfg.critic_subset, self.generator)
            target = ret[m] + discount[m] * (q_next - self.alpha * logp_next)
        q = self.critics(b[m].detach(), action[m])
        td = q - target[None]
        w = weights[:, None].expand_as(m)[m]
        critic_loss = (w[None] * td.pow(2)).mean()
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()

        self.updates += 1
        info = {"critic_loss": critic_loss.item(), "q_mean": q.mean().item()}
        if self.updates > cfg.actor_starts:  # a fresh critic's gradients would steer the pretrained actor anywhere
            info.update(self._actor_and_alpha(b, m, demos, rng))
        self._targets_and_priorities(replay, ends, td, m)
        if demos is not None and cfg.bc_every and self.updates % cfg.bc_every == 0:
            info["bc_loss"] = self.bc_step(demos, rng)
        return info

    def _actor_and_alpha(self, b: Tensor, m: Tensor, demos=None, rng: np.random.Generator | None = None
                         ) -> dict[str, float]:
        # --- actor: alpha log pi - min Q(sg(b), a(b)): gradients reach the belief (when joint) only through the
        # action. Through Q's input the encoder could raise Q by moving b, not the action, off the critic's data.
        self.critics.requires_grad_(False)
        mean, log_std = self.head(b[m])
        a_pi, logp = tanh_gaussian_sample(mean, log_std)
        q_pi = self.critics(b[m].detach(), a_pi).min(dim=0).values
        actor_loss = (self.alpha.detach() * logp - q_pi).mean()
        info = {}
        if demos is not None and self.cfg.actor_bc_weight > 0:  # TD3+BC's anchor on the same step
            self.policy.train()
            anchor = self.policy.losses(self.pre(demos.sample(self.cfg.bc_batch_size, rng)))["action_mse"]
            actor_loss = actor_loss / q_pi.abs().mean().detach().clamp(min=1e-3) + self.cfg.actor_bc_weight * anchor
            info["actor_bc_loss"] = anchor.item()
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_opt.step()
        self.critics.requires_grad_(True)

        # --- temperature
        alpha_loss = -(self.log_alpha * (logp.detach() + self.target_entropy)).mean()
        self.alpha_opt.zero_grad(set_to_none=True)
        alpha_loss.backward()
        self.alpha_opt.step()
        return {"actor_loss": actor_loss.item(), "alpha": self.alpha.item(), "entropy": -logp.mean().item(), **info}

    def _targets_and_priorities(self, replay: EpisodeReplay, ends: np.ndarray, td: Tensor, m: Tensor) -> None:
        cfg = self.cfg
        with torch.no_grad():
            for p, tp in zip(self.critics.parameters(), self.targets.parameters(), strict=True):
                tp.mul_(1 - cfg.tau).add_(cfg.tau * p)
            err = torch.zeros(m.shape)
            err[m] = td.abs().mean(0)
            counts = m.sum(1).clamp(min=1)
            prio = cfg.priority_eta * err.max(1).values + (1 - cfg.priority_eta) * err.sum(1) / counts
        replay.update_priorities(ends, prio.numpy().astype(np.float64))

    def bc_step(self, demos, rng: np.random.Generator) -> float:
        self.policy.train()
        batch = self.pre(demos.sample(self.cfg.bc_batch_size, rng))
        loss, _ = self.policy.forward(batch)
        self.bc_opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.policy.parameters(), self.policy.config.optimizer_grad_clip_norm)
        self.bc_opt.step()
        return loss.item()

    @torch.no_grad()
    def act(self, obs: np.ndarray, deterministic: bool) -> np.ndarray:
        """One step of the stateful policy (batch of 1), sampling unless deterministic."""
        batch = self.pre({OBS_STATE: torch.as_tensor(obs[None], dtype=torch.float32), "task": [self.task]})
        return self.post(self.policy.select_action(batch, sample=not deterministic)).numpy()[0]

    # --- state for exact resume
    def state_dict(self) -> dict:
        return {"critics": self.critics.state_dict(), "targets": self.targets.state_dict(),
                "log_alpha": self.log_alpha.detach().clone(), "actor_opt": self.actor_opt.state_dict(),
                "critic_opt": self.critic_opt.state_dict(), "alpha_opt": self.alpha_opt.state_dict(),
                "bc_opt": self.bc_opt.state_dict(), "generator": self.generator.get_state(), "updates": self.updates}

    def load_state_dict(self, s: dict) -> None:
        self.critics.load_state_dict(s["critics"])
        self.targets.load_state_dict(s["targets"])
        with torch.no_grad():
            self.log_alpha.copy_(s["log_alpha"])
        for name in ("actor_opt", "critic_opt", "alpha_opt", "bc_opt"):
            getattr(self, name).load_state_dict(s[name])
        self.generator.set_state(s["generator"])
        self.updates = s["updates"]


# ------------------------------------------------------------------------------------------ the loop
def _check_compatible(policy, env, path: str) -> None:
    obs_dim = policy.config.input_features[OBS_STATE].shape[0]
    act_dim = policy.config.output_features[ACTION].shape[0]
    if env.observation_space.shape != (obs_dim,) or env.action_space.shape != (act_dim,):
        raise ValueError(f"checkpoint {path} takes observations {(obs_dim,)} and actions {(act_dim,)}; the env gives "
                         f"{env.observation_space.shape} and {env.action_space.shape}")


def make_env(cfg: FinetuneConfig, dropout: DropoutConfig | None = None, mask_seed: int | None = None,
             seed_base: int = 0, evaluation: bool = False):
    """The finetuning env: MetaWorld MT1, or robosuite rebuilt from a converted robomimic dataset. Evaluation
    envs keep the default horizon and end at success, as in the eval-dropout sweep."""
    mask_seed = 500 + cfg.seed if mask_seed is None else mask_seed
    dropout = dropout or DropoutConfig(cfg.env.dropout_mode, cfg.env.obs_prob, cfg.env.mean_outage)
    terminate_on_success = evaluation or cfg.env.terminate_on_success
    horizon = None if evaluation else cfg.env.horizon
    if cfg.env.robosuite_dataset is not None:
        from membot.data.robomimic import read_robomimic_meta
        from membot.envs.robosuite import make_robosuite_env

        meta = read_robomimic_meta(cfg.env.robosuite_dataset)
        if meta["env_args"]["env_name"] != cfg.env.task:
            raise ValueError(f"--env.task={cfg.env.task!r} but {cfg.env.robosuite_dataset} holds "
                             f"{meta['env_args']['env_name']!r}")
        return make_robosuite_env(meta["env_args"], meta["obs_keys"], dropout, mask_seed, horizon=horizon,
                                  seed_base=seed_base, terminate_on_success=terminate_on_success)
    protocol = get_protocol(cfg.env.protocol)
    return make_metaworld_env(MetaWorldEnvConfig(task=cfg.env.task, position_seed=cfg.env.position_seed,
                                                 max_steps=horizon or protocol.eval_max_steps, dropout=dropout,
                                                 mask_seed=mask_seed, terminate_on_success=terminate_on_success))


def evaluate(sac: RecurrentSAC, cfg: FinetuneConfig, episodes: int, p: float, seed: int = 0) -> dict[str, float]:
    """Deterministic success and return under dropout p on the evaluation positions (the sweep's harness)."""
    from membot.evaluation.rollout import CheckpointPolicy, EnvCache, run_episodes

    protocol = get_protocol(cfg.env.protocol)
    position_seed = protocol.eval_position_seed(seed)
    dropout = DropoutConfig(cfg.env.dropout_mode, p, cfg.env.mean_outage)
    if cfg.env.robosuite_dataset is not None:  # placements from numpy seeds 1000 + s + episode
        envs = [make_env(cfg, dropout, mask_seed=position_seed, seed_base=position_seed * 1000, evaluation=True)
                for _ in range(min(2, episodes))]
    else:
        envs = EnvCache(protocol.eval_max_steps).get(cfg.env.task, min(10, episodes), position_seed, dropout,
                                                     position_seed)
    sac.policy.eval()
    records = run_episodes(CheckpointPolicy(sac.policy, sac.pre, sac.post, sac.task), envs, list(range(episodes)))
    return {"success": float(np.mean([r.success for r in records])),
            "return": float(np.mean([r.episode_return for r in records]))}


def _save(out: Path, sac: RecurrentSAC, replay: EpisodeReplay, env_steps: int, episodes: int,
          rng: np.random.Generator, seconds: float) -> None:
    from membot.checkpoints import save_checkpoint

    save_checkpoint(out, sac.policy, sac.pre, sac.post,
                    {"sac": sac.state_dict(), "replay": replay.state_dict(), "env_steps": env_steps,
                     "episodes": episodes, "numpy_rng": rng.bit_generator.state, "torch_rng": torch.get_rng_state(),
                     "seconds": seconds}, STATE_FILE)


def finetune(cfg: FinetuneConfig) -> Path:
    """Run (or resume) finetuning; returns the final ``pretrained_model`` folder."""
    from membot.checkpoints import load_pretrained, require_membot

    out = Path(cfg.output_dir)
    resume = cfg.resume and (out / STATE_FILE).is_file()
    policy, pre, post = load_pretrained(require_membot(out / "pretrained_model" if resume else cfg.policy.path))
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    sac = RecurrentSAC(cfg, policy, pre, post, cfg.env.task)
    replay = EpisodeReplay(cfg.buffer_steps, policy.obs_dim, policy.action_dim)
    env = make_env(cfg)
    _check_compatible(policy, env, cfg.policy.path)
    demos = None
    if cfg.demo_repo_id and cfg.bc_every:
        from membot.hub import open_dataset
        from membot.training.windows import EpisodeWindows

        ds = open_dataset(cfg.demo_repo_id, root=cfg.demo_root)
        demos = EpisodeWindows(ds, {OBS_STATE: policy.config.observation_delta_indices,
                                    ACTION: policy.config.action_delta_indices})
    env_steps = episodes = 0
    seconds_before = 0.0  # wall time of a resumed run's earlier parts: the log's seconds are the whole run's
    if resume:
        state = torch.load(out / STATE_FILE, weights_only=False)
        sac.load_state_dict(state["sac"])
        replay.load_state_dict(state["replay"])
        env_steps, episodes = state["env_steps"], state["episodes"]
        seconds_before = state.get("seconds", 0.0)
        rng.bit_generator.state = state["numpy_rng"]
        torch.set_rng_state(state["torch_rng"])
        log.info("resumed %s at env step %d", out, env_steps)
    log_path = out / "log.csv"
    out.mkdir(parents=True, exist_ok=True)
    fields = ["env_steps", "episode", "episode_return", "success", "p", "critic_loss", "actor_loss", "alpha",
              "q_mean", "entropy", "bc_loss", "eval_success", "eval_return", "seconds"]
    if not resume or not log_path.is_file():
        with open(log_path, "w", newline="") as f:
            csv.writer(f).writerow(fields)
    next_save = (env_steps // cfg.save_every + 1) * cfg.save_every if cfg.save_every else None
    next_eval = (env_steps // cfg.eval_every + 1) * cfg.eval_every if cfg.eval_every else None
    tracker = None
    if cfg.wandb:  # optional; off by default
        import dataclasses

        import wandb

        tracker = wandb.init(project="membot-finetune", config=dataclasses.asdict(cfg), dir=str(out),
                             resume="allow", name=out.name)
    bar = tqdm(total=cfg.total_env_steps, initial=env_steps, desc=f"finetune {cfg.env.task}", disable=not cfg.progress)
    t0 = time.perf_counter() - seconds_before
    last_good = None
    while env_steps < cfg.total_env_steps:
        p = cfg.env.obs_prob if cfg.env.obs_prob_max is None else float(rng.uniform(cfg.env.obs_prob,
                                                                                    cfg.env.obs_prob_max))
        env.configure(DropoutConfig(cfg.env.dropout_mode, p, cfg.env.mean_outage), 500 + cfg.seed)
        obs, _ = env.reset(options={"episode_index": episodes})
        policy.reset()
        policy.eval()
        rec: dict[str, list] = {"obs": [], "next_obs": [], "action": [], "reward": [], "terminal": []}
        info_sum: dict[str, list[float]] = {}
        done, success = False, False
        while not done:
            action = sac.act(obs, False)  # the pretrained policy collects from the start
            next_obs, reward, terminated, truncated, info = env.step(action)
            success |= bool(info.get("success", 0.0) >= 1.0)
            for k, v in (("obs", obs), ("next_obs", next_obs), ("action", action), ("reward", reward),
                         ("terminal", float(terminated))):
                rec[k].append(v)
            obs, done = next_obs, terminated or truncated
            env_steps += 1
            bar.update(1)
            if env_steps >= cfg.learning_starts and replay.size:
                for _ in range(int(cfg.utd) + (rng.random() < cfg.utd % 1)):
                    info_u = sac.update(replay, rng, demos)
                    if not all(math.isfinite(v) for v in info_u.values()):
                        raise FloatingPointError(f"non-finite loss {info_u} at env step {env_steps}; last good "
                                                 f"checkpoint: {last_good or 'none yet'}")
                    for k, v in info_u.items():
                        info_sum.setdefault(k, []).append(v)
                policy.eval()
        replay.add_episode(*(np.asarray(rec[k], dtype=np.float32) for k in
                             ("obs", "next_obs", "action", "reward", "terminal")))
        episodes += 1
        row = {"env_steps": env_steps, "episode": episodes, "episode_return": float(np.sum(rec["reward"])),
               "success": int(success), "p": p, **{k: float(np.mean(v)) for k, v in info_sum.items()},
               "seconds": round(time.perf_counter() - t0, 1)}
        if next_eval is not None and env_steps >= next_eval:
            result = evaluate(sac, cfg, cfg.eval_episodes, cfg.env.obs_prob)
            row.update(eval_success=result["success"], eval_return=result["return"])
            next_eval += cfg.eval_every
        with open(log_path, "a", newline="") as f:
            csv.DictWriter(f, fieldnames=fields, extrasaction="ignore").writerow(row)
        if tracker is not None:
            tracker.log(row, step=env_steps)
        bar.set_postfix(ret=f"{row['episode_return']:.0f}", succ=row["success"], alpha=f"{sac.alpha.item():.3f}")
        if next_save is not None and env_steps >= next_save:
            _save(out, sac, replay, env_steps, episodes, rng, time.perf_counter() - t0)
            last_good, next_save = str(out / "pretrained_model"), next_save + cfg.save_every
    bar.close()
    _save(out, sac, replay, env_steps, episodes, rng, time.perf_counter() - t0)
    if tracker is not None:
        tracker.finish()
    return out / "pretrained_model"

