"""The recurrent SAC update on a pretrained MEMBOT policy: critics, actor (with TD3+BC's anchor), temperature, BC.

The actor is the pretrained policy itself (encoder -> observer -> belief -> the task's tanh-Gaussian head); the
critics read the same belief, detached, so noisy TD targets cannot reshape what pretraining learned. The belief is
trained by the actor loss through the action, by the BC steps and by reconstruction. The policy is reached only
through its public API (``beliefs``, ``action_distribution``, ``param_groups``, ``bc_losses``, ``select_action``).
Design notes and the runs behind them: ``docs/finetuning.md``.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import torch
from lerobot.utils.constants import OBS_STATE
from lerobot_policy_membot import OBS_AVAILABLE, tanh_gaussian_sample
from torch import Tensor

from membot.finetune.config import FinetuneConfig
from membot.finetune.critics import CriticEnsemble, ensemble_target, n_step_returns
from membot.finetune.replay import EpisodeReplay


class RecurrentSAC:
    def __init__(self, cfg: FinetuneConfig, policy, pre, post, task: str):
        self.cfg, self.policy, self.pre, self.post, self.task = cfg, policy, pre, post, task
        self.task_index = policy.task_index(task)
        self.action_dim = policy.action_dim
        self.critics = CriticEnsemble(cfg.num_critics, policy.belief_dim, self.action_dim, cfg.critic_dims)
        self.targets = copy.deepcopy(self.critics).requires_grad_(False)
        self.log_alpha = torch.tensor(math.log(cfg.init_alpha), requires_grad=True)
        self.target_entropy = cfg.target_entropy if cfg.target_entropy is not None else -float(self.action_dim)
        groups = policy.param_groups()
        belief_params = groups["encoder"] + groups["observer"]
        actor_params = groups["heads"] + (belief_params if cfg.joint_encoder else [])
        if not cfg.joint_encoder:  # the transfer setting: only the heads move
            for p in belief_params:
                p.requires_grad_(False)
        self.actor_opt = torch.optim.Adam(actor_params, lr=cfg.actor_lr if cfg.actor_lr is not None else cfg.lr)
        self.critic_opt = torch.optim.Adam(self.critics.parameters(), lr=cfg.lr)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=cfg.lr)
        self.bc_opt = torch.optim.Adam([p for p in policy.parameters() if p.requires_grad], lr=cfg.lr)
        self.generator = torch.Generator().manual_seed(cfg.seed)
        self.updates = 0
        # 0.1 / the env's largest per-step reward: MetaWorld pays up to 10, robosuite 1
        self.reward_scale = cfg.reward_scale if cfg.reward_scale is not None else (0.1 if cfg.robosuite else 0.01)

    @property
    def alpha(self) -> Tensor:
        return self.log_alpha.exp()

    def beliefs(self, obs: Tensor, prev_action: Tensor, valid: Tensor) -> Tensor:
        """Beliefs (B, T, D) for raw observation windows, valid steps first (the policy's own sequence pass)."""
        b, t = obs.shape[:2]
        processed = self.pre({OBS_STATE: obs.reshape(b * t, -1), "task": [self.task] * (b * t)})
        norm = processed[OBS_STATE].reshape(b, t, -1)
        return self.policy.beliefs(norm, processed[OBS_AVAILABLE].reshape(b, t), prev_action, valid, self.task_index)

    def head(self, belief: Tensor) -> tuple[Tensor, Tensor]:
        return self.policy.action_distribution(belief, self.task_index)

    def update(self, replay: EpisodeReplay, rng: np.random.Generator, demos=None) -> dict[str, float]:
        cfg = self.cfg
        w = replay.windows(cfg.batch_size, rng, cfg.priority_alpha, cfg.priority_beta, cfg.whole_episodes,
                           cfg.seq_len, cfg.burn_in)
        belief_all = self.beliefs(w.obs, w.prev_action, w.seq_valid)  # (B, L + 1, D)
        b, m = belief_all[:, :-1], w.loss_mask

        # --- critics: TD to the n-step return + gamma^n (1 - terminal) (min_subset Q_target(b', a') - alpha log pi)
        ret, discount, boot = n_step_returns(w.reward * self.reward_scale, w.terminal, w.lengths, cfg.n_step,
                                             cfg.gamma)
        with torch.no_grad():
            b_boot = belief_all[torch.arange(len(w.ends))[:, None], boot][m]
            mean, log_std = self.head(b_boot)
            a_next, logp_next = tanh_gaussian_sample(mean, log_std)
            q_next = ensemble_target(self.targets(b_boot, a_next), cfg.critic_subset, self.generator)
            target = ret[m] + discount[m] * (q_next - self.alpha * logp_next)
        q = self.critics(b[m].detach(), w.action[m])
        td = q - target[None]
        weights = w.weights[:, None].expand_as(m)[m]
        critic_loss = (weights[None] * td.pow(2)).mean()
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()

        self.updates += 1
        info = {"critic_loss": critic_loss.item(), "q_mean": q.mean().item()}
        if self.updates > cfg.actor_starts:
            info.update(self._actor_and_alpha(b, m, demos, rng))
        self._targets_and_priorities(replay, w.ends, td, m)
        if demos is not None and cfg.bc_every and self.updates % cfg.bc_every == 0:
            info["bc_loss"] = self.bc_step(demos, rng)
        return info

    def _actor_and_alpha(self, b: Tensor, m: Tensor, demos=None, rng: np.random.Generator | None = None
                         ) -> dict[str, float]:
        # --- actor: alpha log pi - min Q(sg(b), a(b)): gradients reach the belief (when joint) only through the
        # action; through Q's input the encoder could raise Q by moving b instead of the action
        self.critics.requires_grad_(False)
        mean, log_std = self.head(b[m])
        a_pi, logp = tanh_gaussian_sample(mean, log_std)
        q_pi = self.critics(b[m].detach(), a_pi).min(dim=0).values
        actor_loss = (self.alpha.detach() * logp - q_pi).mean()
        info = {}
        if demos is not None and self.cfg.actor_bc_weight > 0:  # TD3+BC's anchor on the same step
            self.policy.train()
            anchor = self.policy.bc_losses(self.pre(demos.sample(self.cfg.bc_batch_size, rng)),
                                           self.cfg.recon_weight)["action_mse"]
            actor_loss = actor_loss / q_pi.abs().mean().detach().clamp(min=1e-3) + self.cfg.actor_bc_weight * anchor
            info["actor_bc_loss"] = anchor.item()
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_opt.step()
        self.critics.requires_grad_(True)

        # --- temperature: the dual loss toward target_entropy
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
        """One behaviour-cloning + reconstruction step on demo windows, masks on (the pretraining loss)."""
        self.policy.train()
        loss = self.policy.bc_losses(self.pre(demos.sample(self.cfg.bc_batch_size, rng)), self.cfg.recon_weight)["loss"]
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
