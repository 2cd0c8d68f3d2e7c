"""MembotPolicy: o~_t -> f_phi (MLP encoder) -> g_psi (memory observer) -> b_t -> pi_theta (per-task head).

Pretraining loss (``forward``): L = L_BC + lambda * L_recon over every valid step of a LeRobot window.
Frames are masked on the fly (iid / burst masks from ``masks``), masked frames are zeroed
before the encoder, and the decoder reconstructs the true observation at every step, masked ones included.

A multi-source policy (trained on a ``membot combine`` dataset: MetaWorld and robosuite tasks, say) gives each
source its own state statistics, input adapter and decoder output around the shared encoder and observer; each row
goes through the parts of its task's source.

Algorithms built on the policy (online finetuning, transfer) use its public belief/actor API: ``beliefs``,
``action_distribution`` (tanh-Gaussian heads only), ``head_action``, ``task_index``, ``param_groups`` and
``bc_losses``.

Window layout: LeRobot windows end at frame t and are padded (``*_is_pad``) before the episode start.
Each sequence is shifted so its valid steps come first and the batch is cut to its longest valid length;
the observer then runs from the zero state, so every valid step's belief is the same computation
``select_action`` performs step by step from ``reset()`` (steps after a row's end are never in the loss;
LSTM/GRU skip them with packed sequences on CUDA).
"""

from __future__ import annotations

import collections
import json
import logging
import math
from pathlib import Path
from typing import Any

import torch
from lerobot.configs import FeatureType, NormalizationMode
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_STATE
from torch import Tensor, nn
from torch.nn import functional as F

from .configuration_membot import MembotConfig
from .masks import min_mean_outage, sample_mask_torch
from .observers import make_observer
from .processor_membot import OBS_AVAILABLE
from .sources import STD_EPS, init_sources
from .vision import ConvEncoder, random_shift

log = logging.getLogger(__name__)

LOG_2PI = 1.8378770664093453


def mlp(in_dim: int, dims: list[int], out_dim: int | None = None) -> nn.Sequential:
    """Linear -> LayerNorm -> ReLU per hidden layer, then an optional plain output layer."""
    layers: list[nn.Module] = []
    for d in dims:
        layers += [nn.Linear(in_dim, d), nn.LayerNorm(d), nn.ReLU()]
        in_dim = d
    if out_dim is not None:
        layers.append(nn.Linear(in_dim, out_dim))
    return nn.Sequential(*layers)


class TaskHeads(nn.Module):
    """One head per task on the shared belief: a tanh-Gaussian's (mean, log_std) before the tanh, or with ``modes``
    a Gaussian mixture's (``mixture``)."""

    def __init__(self, num_tasks: int, in_dim: int, dims: list[int], action_dim: int, log_std_range: tuple,
                 modes: int = 0, min_std: float = 1e-4):
        super().__init__()
        self.out_dim = 2 * action_dim if modes == 0 else modes * (2 * action_dim + 1)
        self.heads = nn.ModuleList(mlp(in_dim, dims, self.out_dim) for _ in range(num_tasks))
        self.action_dim, self.modes, self.min_std = action_dim, modes, min_std
        self.log_std_min, self.log_std_max = log_std_range

    def raw(self, belief: Tensor, task: Tensor) -> Tensor:
        """Each row's output through its task's head."""
        present = [0] if len(self.heads) == 1 else torch.unique(task).tolist()
        if len(present) == 1:  # one task in the batch (always, in a single-task eval): no scatter
            return self.heads[present[0]](belief)
        out = belief.new_empty(belief.shape[0], self.out_dim)
        for k in present:
            rows = task == k
            out[rows] = self.heads[k](belief[rows])
        return out

    def forward(self, belief: Tensor, task: Tensor) -> tuple[Tensor, Tensor]:
        if self.modes:
            raise ValueError("a mixture head (policy.bc_likelihood=gmm) has no single (mean, log_std): use mixture()")
        mean, raw_log_std = self.raw(belief, task).chunk(2, dim=-1)
        # squash log_std smoothly into [min, max] (as in SAC implementations), keeping gradients alive
        log_std = self.log_std_min + 0.5 * (self.log_std_max - self.log_std_min) * (torch.tanh(raw_log_std) + 1)
        return mean, log_std

    def mixture(self, belief: Tensor, task: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """(means (N, K, A) in (-1, 1), stds (N, K, A) >= min_std, logits (N, K)) of a mixture head."""
        out = self.raw(belief, task)
        k, a = self.modes, self.action_dim
        means = torch.tanh(out[:, : k * a].reshape(-1, k, a))
        stds = F.softplus(out[:, k * a: 2 * k * a].reshape(-1, k, a)) + self.min_std
        return means, stds, out[:, 2 * k * a:]


class AffineMap(nn.Module):
    """x * scale + shift over the last dim; buffers (fitted from data, not trained), identity until fitted."""

    def __init__(self, dim: int):
        super().__init__()
        self.register_buffer("scale", torch.ones(dim))
        self.register_buffer("shift", torch.zeros(dim))


class InputMaps(nn.Module):
    """Per-task affine maps of the normalized state for the tasks in ``names``; every other task's states pass
    unchanged. A task added to a pretrained belief gets one, so that its states reach the frozen encoder inside the
    range the encoder was trained on. One module per task: a checkpoint gains keys as it gains tasks."""

    def __init__(self, names: list[str], dim: int):
        super().__init__()
        self.names = list(names)
        self.maps = nn.ModuleList(AffineMap(dim) for _ in names)

    def fit(self, name: str, frames: Tensor, bound: float) -> None:
        """Re-centre the entries of ``frames`` (N, D) whose mean +- 3 std leaves [-bound, bound], shrinking those wider
        than one unit to unit spread; leave the others as they are (their values keep the meaning they had)."""
        mean, std = frames.mean(0), frames.std(0, unbiased=False)
        out = mean.abs() + 3 * std > bound
        scale = torch.where(out, 1.0 / std.clamp_min(1.0), torch.ones_like(std))
        target = self.maps[self.names.index(name)]
        target.scale.copy_(scale)
        target.shift.copy_(torch.where(out, -mean * scale, torch.zeros_like(mean)))

    def table(self, task_names: list[str], like: Tensor) -> tuple[Tensor, Tensor]:
        """(scale, shift), each (len(task_names), D): identity rows for the tasks without a map."""
        scale = like.new_ones(len(task_names), like.shape[-1])
        shift = like.new_zeros(len(task_names), like.shape[-1])
        for name, m in zip(self.names, self.maps, strict=True):
            scale[task_names.index(name)], shift[task_names.index(name)] = m.scale, m.shift
        return scale, shift


def _sum_dims(x: Tensor, dims: Tensor | None) -> Tensor:
    """Sum over the last (action) dim, over the entries ``dims`` marks when given (a multi-source row's own)."""
    return (x if dims is None else x * dims).sum(-1)


def tanh_gaussian_log_prob(mean: Tensor, log_std: Tensor, action: Tensor, eps: float,
                           dims: Tensor | None = None) -> Tensor:
    """log pi(a) of a = tanh(u), u ~ N(mean, std), summed over action dims (those ``dims`` marks); a clipped to
    +-(1 - eps)."""
    a = action.clamp(-1 + eps, 1 - eps)
    u = torch.atanh(a)
    gauss = -0.5 * (((u - mean) / log_std.exp()) ** 2 + 2 * log_std + LOG_2PI)
    return _sum_dims(gauss - torch.log1p(-a.pow(2)), dims)


def bounded_mean_log_prob(mean: Tensor, log_std: Tensor, action: Tensor, dims: Tensor | None = None) -> Tensor:
    """log N(a; tanh(mean), std) summed over action dims (those ``dims`` marks), a clipped to [-1, 1]: robomimic's
    Gaussian-head likelihood. The target never passes through atanh, so a demo action at exactly +-1 costs at most
    (2 / std)^2 / 2 per dim."""
    z = (action.clamp(-1, 1) - torch.tanh(mean)) / log_std.exp()
    return _sum_dims(-0.5 * (z.pow(2) + 2 * log_std + LOG_2PI), dims)


def tanh_gaussian_sample(mean: Tensor, log_std: Tensor) -> tuple[Tensor, Tensor]:
    """Reparameterized a = tanh(u), u ~ N(mean, std), and log pi(a) summed over action dims (SAC's actor)."""
    std = log_std.exp()
    noise = torch.randn_like(mean)
    a = torch.tanh(mean + std * noise)
    gauss = -0.5 * (noise.pow(2) + LOG_2PI) - log_std
    return a, (gauss - torch.log1p(-a.pow(2) + 1e-6)).sum(-1)


def gmm_log_prob(means: Tensor, stds: Tensor, logits: Tensor, action: Tensor, dims: Tensor | None = None) -> Tensor:
    """log p(a) under the mixture sum_k w_k N(a; means_k, stds_k) (diagonal, over the action dims ``dims`` marks), a
    clipped to [-1, 1]: robomimic's GMM likelihood, which like bounded_mean never takes atanh of a demo action."""
    z = (action.clamp(-1, 1)[:, None] - means) / stds
    per_mode = _sum_dims(-0.5 * (z.pow(2) + LOG_2PI) - stds.log(), None if dims is None else dims[:, None])
    return torch.logsumexp(F.log_softmax(logits, dim=-1) + per_mode, dim=-1)


def gmm_action(means: Tensor, logits: Tensor, sample: bool) -> Tensor:
    """The mean of the most probable mode, or of a mode drawn by the mixture weights (torch's global generator).
    robomimic's evaluation draws from the mixture with every std set to 1e-4; this takes the drawn mode's mean."""
    mode = torch.multinomial(F.softmax(logits, dim=-1), 1)[:, 0] if sample else logits.argmax(-1)
    return means[torch.arange(means.shape[0], device=means.device), mode]


def _check_dataset(config: MembotConfig, meta: Any, data_tasks: list[str], obs_dim: int) -> None:
    """A dataset this policy trains on must fit it: its state size (each task's source's, for a multi-source policy),
    and demos of every new task (a frame of a task without a head is an error when it arrives:
    ``--dataset.episodes`` may leave such tasks out)."""
    shape = tuple(meta.features.get(OBS_STATE, {}).get("shape", ()))
    repo = getattr(meta, "repo_id", "?")
    if shape and config.sources:
        for task in data_tasks:
            source = config.task_sources.get(task)
            if source is not None and shape[0] < config.sources[source][0]:
                raise ValueError(f"dataset {repo} has {OBS_STATE} of {shape[0]} dims; task {task!r} belongs to "
                                 f"source {source!r}, whose states have {config.sources[source][0]}")
    elif shape and shape != (obs_dim,):
        raise ValueError(f"dataset {repo} has {OBS_STATE} of {shape[0]} dims; this policy was trained on "
                         f"{obs_dim}: a single-source checkpoint adapts only to data of its own source (a "
                         "multi-source one, trained on a `membot combine` dataset, takes a new source with "
                         "--policy.new_task_source=NAME)")
    absent = [t for t in config.new_tasks if t not in data_tasks]
    if absent:
        raise ValueError(f"dataset {getattr(meta, 'repo_id', '?')} has no demos of policy.new_tasks {absent}; "
                         f"its tasks are {data_tasks}")


def _module_name(key: str) -> str:
    """A feature key as a module name (no dots): observation.images.corner2 -> corner2."""
    return key.removeprefix("observation.images.").replace(".", "_")


def right_align(valid: Tensor) -> tuple[Tensor, Tensor]:
    """Gather indices that move each row's contiguous valid block to the front, and its lengths: the layout
    ``MembotPolicy.beliefs`` takes (use with ``take``)."""
    steps = torch.arange(valid.shape[1], device=valid.device)
    lengths = valid.sum(1)
    first = torch.where(valid, steps, valid.shape[1]).min(1).values.clamp(max=valid.shape[1] - 1)
    index = (first[:, None] + steps[None]).clamp(max=valid.shape[1] - 1)
    return index, lengths


def take(x: Tensor, index: Tensor) -> Tensor:
    """x (B, T, ...) gathered along T by index (B, T)."""
    shape = index.shape + (1,) * (x.dim() - 2)
    return torch.gather(x, 1, index.reshape(shape).expand(*index.shape, *x.shape[2:]))


class MembotPolicy(PreTrainedPolicy):
    config_class = MembotConfig
    name = "membot"

    def __init__(self, config: MembotConfig, dataset_meta: Any = None, **kwargs: Any):
        if not isinstance(config, MembotConfig):
            raise ValueError(
                f"MembotPolicy needs a MembotConfig (policy type 'membot'), got {type(config).__name__}: "
                "this checkpoint belongs to another policy type"
            )
        super().__init__(config)
        config.validate_features()
        tasks = getattr(dataset_meta, "tasks", None)
        data_tasks = list(tasks.index) if tasks is not None else []
        if not config.task_names:
            config.task_names = data_tasks or ["default"]
        self.config = config
        known = sorted(set(config.new_tasks) & set(config.task_names))
        if known:
            raise ValueError(f"policy.new_tasks names {', '.join(known)}, which this policy already has a head for "
                             f"(it knows {config.task_names})")
        # the tasks this construction adds; `membot train` fits their input maps from their frames
        self.added_tasks = list(config.new_tasks)
        had_sources = set(config.sources)
        source_stats = init_sources(config, dataset_meta, self.added_tasks)
        # the sources this construction adds to a pretrained policy: their adapters train even with freeze_belief
        self.added_sources = sorted(set(config.sources) - had_sources) if had_sources else []
        if config.sources:
            # each source's states are normalized here, by its own statistics: LeRobot's normalizer passes them
            config.normalization_mapping = {**config.normalization_mapping, "STATE": NormalizationMode.IDENTITY}
            self.obs_dim = max(d for d, _ in config.sources.values())
            self.action_dim = config.max_action_dim
        else:
            self.obs_dim = config.input_features[OBS_STATE].shape[0]
            self.action_dim = config.output_features[ACTION].shape[0]
        if dataset_meta is not None:
            _check_dataset(config, dataset_meta, data_tasks, self.obs_dim)
        new_source_tasks = {t for t in self.added_tasks if config.task_sources.get(t) in self.added_sources}
        if config.input_map_range > 0:  # a new source's adapter learns its inputs: its tasks need no map
            config.mapped_tasks = [*config.mapped_tasks, *(t for t in self.added_tasks if t not in new_source_tasks)]
        config.task_names, config.new_tasks = [*config.task_names, *config.new_tasks], []
        unknown = sorted(set(config.mapped_tasks) - set(config.task_names))
        if unknown:
            raise ValueError(f"policy.mapped_tasks names {unknown}, which are not among its tasks {config.task_names}")
        self.input_maps = InputMaps(config.mapped_tasks, self.obs_dim)  # no entries (and no weights) when empty

        self.adapters = self.source_norms = self.decoder_outputs = None
        if config.sources:
            if not config.use_encoder:
                raise ValueError("a multi-source policy needs policy.use_encoder=true: each source enters the shared "
                                 "encoder through its own adapter")
            first = config.encoder_dims[0]
            self.source_norms = nn.ModuleDict({n: AffineMap(d) for n, (d, _) in config.sources.items()})
            self.adapters = nn.ModuleDict({n: nn.Linear(d, first) for n, (d, _) in config.sources.items()})
            self.encoder = nn.Sequential(nn.LayerNorm(first), nn.ReLU(), *mlp(first, config.encoder_dims[1:]))
            enc_dim = config.encoder_dims[-1]
            with torch.no_grad():
                for name, (mean, std) in source_stats.items():
                    self._set_source_stats(name, mean, std)
        elif config.use_encoder:
            self.encoder = mlp(self.obs_dim, config.encoder_dims)
            enc_dim = config.encoder_dims[-1]
        else:
            self.encoder, enc_dim = nn.Identity(), self.obs_dim
        # cameras: one conv encoder each, its embedding beside the state's; images arrive in [0, 1] (no normalizer)
        self.image_keys = sorted(k for k, ft in config.input_features.items() if ft.type is FeatureType.VISUAL)
        self.image_encoders = None
        if self.image_keys:
            if config.sources:
                raise ValueError("a multi-source policy takes states only (cameras are not built for it yet)")
            config.normalization_mapping = {**config.normalization_mapping, "VISUAL": NormalizationMode.IDENTITY}
            self.image_encoders = nn.ModuleDict({
                _module_name(k): ConvEncoder(tuple(config.input_features[k].shape), config.image_channels,
                                             config.image_embedding_dim) for k in self.image_keys})
            enc_dim += len(self.image_keys) * config.image_embedding_dim
        # the decoder's target: the observed state, or the training-only environment state (never an input)
        self.recon_dim = self.obs_dim
        if config.recon_target == "environment_state":
            if OBS_ENV_STATE not in config.input_features or config.sources:
                raise ValueError(f"policy.recon_target=environment_state reconstructs '{OBS_ENV_STATE}': the dataset "
                                 f"gives {sorted(config.input_features)} (and a multi-source policy takes states only)")
            self.recon_dim = config.input_features[OBS_ENV_STATE].shape[0]
            config.normalization_mapping = {**config.normalization_mapping, "ENV": NormalizationMode.MEAN_STD}
        if config.sensor_masks and not self.image_keys:
            raise ValueError("policy.sensor_masks=true gives each camera its own mask: the input features "
                             f"{sorted(config.input_features)} have no camera (observation.images.*)")
        # availability bits per step: one for the frame, or the state's and each camera's
        self.sensors = ["state", *self.image_keys] if config.sensor_masks else ["frame"]
        obs_in = (enc_dim + len(self.sensors) * int(config.observer_input_mask)
                  + self.action_dim * int(config.observer_input_prev_action))
        self.observer = make_observer(config.observer, obs_in, config.observer_dim, config.belief_dim,
                                     skip=config.observer_skip)
        belief_dim = self.observer.belief_dim
        self.heads = TaskHeads(len(config.task_names), belief_dim, config.head_dims, self.action_dim,
                               (config.log_std_min, config.log_std_max),
                               config.gmm_modes if config.bc_likelihood == "gmm" else 0, config.gmm_min_std)
        if config.head_init_scale != 1.0:
            with torch.no_grad():  # in place: the modules built after the heads draw the same initial weights
                for head in self.heads.heads:
                    head[-1].weight.mul_(config.head_init_scale)
                    head[-1].bias.mul_(config.head_init_scale)
        if config.sources:  # a shared trunk, one output layer per source
            self.decoder = mlp(belief_dim, config.decoder_dims)
            trunk = config.decoder_dims[-1] if config.decoder_dims else belief_dim
            self.decoder_outputs = nn.ModuleDict({n: nn.Linear(trunk, d) for n, (d, _) in config.sources.items()})
        else:
            self.decoder = mlp(belief_dim, config.decoder_dims, self.recon_dim)
        self.register_buffer("train_steps", torch.zeros((), dtype=torch.long))
        # each task's source (index into config.sources) and the action entries its head acts in
        order = list(config.sources)
        self.register_buffer("task_source", torch.tensor(
            [order.index(config.task_sources[t]) if order else 0 for t in config.task_names]), persistent=False)
        acts = torch.ones(len(config.task_names), self.action_dim, dtype=torch.bool)
        for i, t in enumerate(config.task_names):
            if order:
                acts[i, config.sources[config.task_sources[t]][1]:] = False
        self.register_buffer("task_action_dims", acts, persistent=False)
        if config.mask_dims and max(config.mask_dims) >= self.obs_dim:
            raise ValueError(f"policy.mask_dims={config.mask_dims} index past the {self.obs_dim}-dim state")
        # the state entries a missing frame hides: all of them, or the one group of mask_dims
        group = torch.ones(self.obs_dim, dtype=torch.bool)
        if config.mask_dims:
            group[:] = False
            group[list(config.mask_dims)] = True
        self.register_buffer("group_mask", group, persistent=False)
        if config.freeze_belief:
            self._freeze(data_tasks)
        self.reset()

    def _freeze(self, data_tasks: list[str]) -> None:
        """Keep the belief (encoder, observer, the adapters of known sources), the decoder and the heads of tasks
        absent from the training data; a source added now trains its adapter and decoder output."""
        training = set(data_tasks) or set(self.config.task_names)
        for part in (self.encoder, self.observer, self.decoder, self.adapters, self.decoder_outputs,
                     self.image_encoders):
            if part is not None:
                part.requires_grad_(False)
        for name in self.added_sources:
            self.adapters[name].requires_grad_(True)
            self.decoder_outputs[name].requires_grad_(True)
        for name, head in zip(self.config.task_names, self.heads.heads, strict=True):
            head.requires_grad_(name in training)

    def _set_source_stats(self, name: str, mean: Tensor, std: Tensor) -> None:
        """A source's normalizer from its state statistics: (x - mean) / (std + eps), as LeRobot normalizes."""
        norm = self.source_norms[name]
        if mean.shape != norm.scale.shape or std.shape != norm.scale.shape:
            raise ValueError(f"source {name!r}: statistics of shape {tuple(mean.shape)} / {tuple(std.shape)} for "
                             f"{norm.scale.shape[0]}-dim states")
        norm.scale.copy_(1.0 / (std + STD_EPS))
        norm.shift.copy_(-mean * norm.scale)

    def _source_rows(self, task: Tensor):
        """(name, state_dim, rows) for each source present among the rows' tasks (``task``: any shape)."""
        src = self.task_source[task]
        for i, (name, (dim, _)) in enumerate(self.config.sources.items()):
            rows = src == i
            if rows.any():
                yield name, dim, rows

    def _normalize_sources(self, obs: Tensor, task: Tensor) -> Tensor:
        """Raw states (B, [T,] W), each row in its source's first entries, -> normalized by each row's source and
        zero-padded to ``obs_dim``."""
        out = obs.new_zeros(*obs.shape[:-1], self.obs_dim)
        for name, dim, rows in self._source_rows(task):
            if obs.shape[-1] < dim:
                raise ValueError(f"{OBS_STATE} has {obs.shape[-1]} dims, but source {name!r} (of tasks "
                                 f"{sorted(t for t, s in self.config.task_sources.items() if s == name)}) has {dim}")
            norm = self.source_norms[name]
            out[rows, ..., :dim] = obs[rows][..., :dim] * norm.scale + norm.shift
        return out

    def sensor_bits(self, available: Tensor, lead: tuple[int, ...]) -> Tensor:
        """``available`` as (*lead, S) bits, one per sensor of ``self.sensors``: a single bit per step is every
        sensor's (an env or dataset that drops whole frames)."""
        count = len(self.sensors)
        if available.numel() == math.prod(lead):
            return available.reshape(*lead, 1).expand(*lead, count)
        if available.numel() != math.prod(lead) * count:
            raise ValueError(f"observation.available has shape {tuple(available.shape)}; this policy takes one bit per "
                             f"step or one per sensor {self.sensors} for a batch of shape {lead}")
        return available.reshape(*lead, count)

    def _hide_images(self, images: dict[str, Tensor] | None, bits: Tensor) -> dict[str, Tensor] | None:
        """The policy's cameras from ``images``, zeroed where that camera is missing (``bits``: (..., S), see
        ``sensor_bits``); a missing or misshapen camera is a clear error."""
        if not self.image_keys:
            return None
        images = images or {}
        out = {}
        for i, key in enumerate(self.image_keys):
            available = bits[..., i + 1 if self.config.sensor_masks else 0]
            if key not in images:
                raise ValueError(f"this policy reads camera {key!r}; the batch has {sorted(images)}")
            x = images[key]
            want = tuple(self.config.input_features[key].shape)
            if tuple(x.shape[-3:]) != want or x.dim() != available.dim() + 3:
                raise ValueError(f"camera {key!r} gives images of shape {tuple(x.shape)}; this policy was trained on "
                                 f"{want} (C, H, W) per frame")
            gone = (available < 0.5).reshape(*available.shape, 1, 1, 1)
            out[key] = torch.where(gone, torch.zeros_like(x), x)
        return out

    def _encode(self, x: Tensor, task: Tensor | None, images: dict[str, Tensor] | None = None) -> Tensor:
        """The state encoder (each row entering through its source's adapter; ``task``: x's leading shape), and each
        camera's encoder beside it."""
        if images:
            lead = x.shape[:-1]
            views = [self.image_encoders[_module_name(k)](v.reshape(-1, *v.shape[-3:])).reshape(*lead, -1)
                     for k, v in images.items()]
            return torch.cat([self._encode(x, task), *views], dim=-1)
        if self.adapters is None:
            return self.encoder(x)
        if task is None:
            raise ValueError("a multi-source policy needs each row's task to pick its source's adapter")
        h = x.new_empty(*x.shape[:-1], self.config.encoder_dims[0])
        for name, dim, rows in self._source_rows(task):
            h[rows] = self.adapters[name](x[rows][..., :dim])
        return self.encoder(h)

    def _recon_error(self, belief: Tensor, target: Tensor, task: Tensor) -> Tensor:
        """Per-row mean squared reconstruction error of the normalized state (a source's own entries)."""
        h = self.decoder(belief)
        if self.decoder_outputs is None:
            return (h - target).pow(2).mean(-1)
        err = h.new_empty(h.shape[0])
        for name, dim, rows in self._source_rows(task):
            err[rows] = (self.decoder_outputs[name](h[rows]) - target[rows, :dim]).pow(2).mean(-1)
        return err

    def state_dim(self, task: str) -> int:
        """The state size a task's env gives: its source's, or the policy's one state size."""
        if self.config.sources:
            return self.config.sources[self.config.task_sources[self.config.task_names[self.task_index(task)]]][0]
        return self.obs_dim

    # ---------------------------------------------------------------- public belief / actor API
    @property
    def belief_dim(self) -> int:
        return self.observer.belief_dim

    def beliefs(self, obs: Tensor, available: Tensor, prev_action: Tensor, valid: Tensor | None = None,
                task: int | Tensor | None = None, images: dict[str, Tensor] | None = None) -> Tensor:
        """Beliefs (B, T, belief_dim) of sequences that start at an episode's first step, from the zero state.

        ``obs`` (B, T, D) is normalized (the preprocessor's output), ``available`` (B, T) the availability bit
        (with ``sensor_masks``, (B, T, S): one per sensor),
        ``prev_action`` (B, T, A) a_{t-1} (zeros at the first step). With ``valid`` (B, T) each row's valid steps
        must come first (``right_align``); steps after a row's end give junk beliefs. The belief at step t is
        the one ``select_action`` has after t + 1 steps from ``reset()``. ``task`` (one index, or one per row)
        applies that task's input map; None: ``obs`` is already mapped (``map_inputs``). A multi-source policy
        takes raw states and always needs ``task`` (its source normalizes them and picks the adapter). A policy with
        cameras takes their ``images`` (key -> (B, T, 3, H, W)).
        """
        if task is not None:
            task = self._rows(task, obs)
            obs = self.map_inputs(obs, task)
        lengths = valid.sum(1) if valid is not None else torch.full((obs.shape[0],), obs.shape[1], device=obs.device)
        return self._sequence_beliefs(self.observer_input(obs, available, prev_action, valid, task, images), lengths)

    @staticmethod
    def _rows(task: int | Tensor, like: Tensor) -> Tensor:
        if isinstance(task, int):
            return torch.full(like.shape[:1], task, dtype=torch.long, device=like.device)
        return task

    def action_distribution(self, belief: Tensor, task: int | Tensor) -> tuple[Tensor, Tensor]:
        """(mean, log_std) of the tanh-Gaussian over actions, before the tanh, for beliefs (N, belief_dim) and a
        task index (one int, or one per row); ``tanh_gaussian_sample`` / ``tanh_gaussian_log_prob`` use them."""
        if self.config.bc_likelihood == "gmm":
            raise ValueError("this policy's heads are Gaussian mixtures (policy.bc_likelihood=gmm): SAC finetuning "
                             "needs the tanh-Gaussian heads of bc_likelihood=tanh_gaussian or bounded_mean")
        if isinstance(task, int):
            task = torch.full(belief.shape[:1], task, dtype=torch.long, device=belief.device)
        return self.heads(belief, task)

    def map_inputs(self, obs: Tensor, task: int | Tensor) -> Tensor:
        """``obs`` (B, D) or (B, T, D), normalized, through the input map of each row's task (one index, or one per
        row); unchanged when the policy has no mapped task. A multi-source policy's raw states are normalized by
        their source first."""
        task = self._rows(task, obs)
        if self.source_norms is not None:
            obs = self._normalize_sources(obs, task)
        if not self.config.mapped_tasks:
            return obs
        scale, shift = self.input_maps.table(self.config.task_names, obs)
        scale, shift = scale[task], shift[task]
        if obs.dim() == 3:
            scale, shift = scale[:, None], shift[:, None]
        return obs * scale + shift

    def fit_input_maps(self, frames: dict[str, Tensor]) -> None:
        """Fit the input maps of the named tasks from their normalized frames, (N, D) each (``membot train`` does this
        for the tasks a pretrained policy gains)."""
        for name, x in frames.items():
            if name not in self.config.mapped_tasks:
                raise ValueError(f"task {name!r} has no input map (mapped: {self.config.mapped_tasks})")
            x = x.to(self.train_steps.device, torch.float32)
            if self.source_norms is not None and x.ndim == 2:  # raw states: normalized by their source first
                x = self._normalize_sources(x, self._rows(self.task_index(name), x))
            if x.ndim != 2 or x.shape[1] != self.obs_dim or len(x) == 0:
                raise ValueError(f"frames of {name!r} have shape {tuple(x.shape)}; expected (N > 0, {self.obs_dim})")
            self.input_maps.fit(name, x, self.config.input_map_range)

    def task_index(self, task: str) -> int:
        """The head index of a task name; a single-task policy answers 0 for any name."""
        if task in self.config.task_names:
            return self.config.task_names.index(task)
        if len(self.config.task_names) == 1:
            return 0
        raise ValueError(f"task {task!r} has no head; this policy knows {self.config.task_names}")

    def param_groups(self) -> dict[str, list[nn.Parameter]]:
        """Parameters by part: ``encoder`` (with the source adapters) and ``observer`` (the belief), ``heads`` (the
        actor), ``decoder`` (with its source outputs)."""
        groups = {name: list(getattr(self, name).parameters()) for name in ("encoder", "observer", "heads", "decoder")}
        if self.adapters is not None:
            groups["encoder"] += list(self.adapters.parameters())
            groups["decoder"] += list(self.decoder_outputs.parameters())
        if self.image_encoders is not None:
            groups["encoder"] += list(self.image_encoders.parameters())
        return groups

    def observer_input(
        self, obs: Tensor, available: Tensor, prev_action: Tensor, valid: Tensor | None = None,
        task: Tensor | None = None, images: dict[str, Tensor] | None = None,
    ) -> Tensor:
        """Zero the missing frames (normalized space; only the ``mask_dims`` group when set), encode, append m_t and
        a_{t-1} as configured. ``available`` is one bit per step, or with ``sensor_masks`` one per sensor (B, [T,] S).

        With ``valid`` (B, T) only valid steps go through the encoder; the others get zeros. ``task`` (B,) picks a
        multi-source policy's adapters; a_{t-1} is zero-padded to the policy's action size, and zeroed past each
        row's source's own action entries. ``images`` (camera key -> (B, [T,] 3, H, W) in [0, 1]) go through their
        conv encoders, black where the frame is missing.
        """
        bits = self.sensor_bits(available, tuple(obs.shape[:-1]))
        hide = (bits[..., :1] < 0.5) & self.group_mask
        x = torch.where(hide, torch.zeros_like(obs), obs)
        if task is not None and obs.dim() == 3:
            task = task[:, None].expand(obs.shape[:2])
        if valid is None or bool(valid.all()):
            encoded = self._encode(x, task, self._hide_images(images, bits))
        else:
            shown = self._hide_images(images, bits)
            rows = self._encode(x[valid], None if task is None else task[valid],
                                None if shown is None else {k: v[valid] for k, v in shown.items()})
            encoded = rows.new_zeros(*valid.shape, rows.shape[-1])
            encoded[valid] = rows
        parts = [encoded]
        if self.config.observer_input_mask:
            parts.append(bits.to(obs.dtype))
        if self.config.observer_input_prev_action:
            prev_action = F.pad(prev_action, (0, self.action_dim - prev_action.shape[-1]))
            if self.config.sources and task is not None:  # only the entries a row's source acts in
                prev_action = prev_action * self.task_action_dims[task]
            parts.append(prev_action)
        return torch.cat(parts, dim=-1)

    def _task_index(self, batch: dict[str, Any], batch_size: int, device: torch.device) -> Tensor:
        """Each row's head: by task name when the batch has names (a dataset numbers its own tasks, which need not be
        this policy's order), else by the batch's ``task_index``."""
        if len(self.config.task_names) == 1:
            return torch.zeros(batch_size, dtype=torch.long, device=device)
        if "task" not in batch and "task_index" in batch:
            return torch.as_tensor(batch["task_index"], device=device).reshape(-1).long().expand(batch_size)
        if "task" in batch:
            tasks = [batch["task"]] * batch_size if isinstance(batch["task"], str) else list(batch["task"])
            unknown = sorted(set(tasks) - set(self.config.task_names))
            if unknown:  # a batch of tasks the policy never learned (a task of another dataset, a misspelt name)
                raise ValueError(f"this policy has no head for task(s) {unknown} (it knows {self.config.task_names}); "
                                 f"to learn them from a pretrained policy, add --policy.new_tasks='"
                                 f"{json.dumps(unknown)}' (JSON, as every --policy.* value after --policy.path)")
            index = {name: i for i, name in enumerate(self.config.task_names)}
            return torch.tensor([index[t] for t in tasks], device=device)
        raise ValueError(f"multi-task policy ({self.config.task_names}) needs 'task_index' or 'task' in the batch")

    def _sequence_beliefs(self, inputs: Tensor, lengths: Tensor) -> Tensor:
        """Beliefs for right-padded sequences: the whole history, or each step's latest K steps."""
        if self.config.history == "full" or not self.observer.stateful:
            return self.observer.forward_sequence(inputs, lengths)
        k = self.config.history_steps
        batch, steps = inputs.shape[:2]
        if steps <= k:
            return self.observer.forward_sequence(inputs, lengths)
        # partial history longer than K (evaluation over an episode): window [t-K+1, t] for each t
        t = torch.arange(steps, device=inputs.device)
        start = (t - k + 1).clamp(min=0)
        index = (start[:, None] + torch.arange(k, device=inputs.device)[None]).clamp(max=steps - 1)  # (T, K)
        win_len = (t + 1).clamp(max=k)
        windows = inputs[:, index].reshape(batch * steps, k, -1)
        out = self.observer.forward_sequence(windows, win_len.repeat(batch))
        last = (win_len - 1).repeat(batch)
        return out[torch.arange(batch * steps, device=inputs.device), last].reshape(batch, steps, -1)

    @torch.no_grad()
    def predict_sequence(self, obs: Tensor, available: Tensor, prev_actions: Tensor, task: Tensor,
                         images: dict[str, Tensor] | None = None) -> Tensor:
        """Deterministic actions for whole episodes (B, T) from their start, teacher-forcing a_{t-1}."""
        beliefs = self.beliefs(obs, available, prev_actions, task=task, images=images)
        rows = task.repeat_interleave(obs.shape[1])
        action = self.head_action(beliefs.flatten(0, 1), rows, sample=False)
        return (action * self.task_action_dims[rows]).reshape(obs.shape[0], obs.shape[1], -1)

    def head_action(self, belief: Tensor, task: Tensor, sample: bool) -> Tensor:
        """The heads' action for beliefs (N, belief_dim), one task index per row: tanh of the mean, or a draw from
        the tanh-Gaussian; a mixture head's most probable mode's mean, or a drawn mode's (config.bc_likelihood)."""
        if self.config.bc_likelihood == "gmm":
            means, _, logits = self.heads.mixture(belief, task)
            return gmm_action(means, logits, sample)
        mean, log_std = self.heads(belief, task)
        return tanh_gaussian_sample(mean, log_std)[0] if sample else torch.tanh(mean)

    # ---------------------------------------------------------------- training
    def _mask_probability_max(self) -> float:
        cfg = self.config
        if cfg.p_mask_curriculum_steps <= 0:
            return cfg.p_mask_max
        frac = min(1.0, float(self.train_steps) / cfg.p_mask_curriculum_steps)
        return cfg.p_mask_min + frac * (cfg.p_mask_max - cfg.p_mask_min)

    def sample_availability(self, batch_size: int, steps: int, device: torch.device) -> Tensor:
        """Training masks (B, T), or (B, T, S) with ``sensor_masks``: each sensor its own draw from the same process,
        and in half the windows one draw shared by all sensors (whole-frame outages)."""
        if len(self.sensors) == 1:
            return self._sample_mask(batch_size, steps, device)
        masks = torch.stack([self._sample_mask(batch_size, steps, device) for _ in self.sensors], dim=-1)
        together = torch.rand(batch_size, 1, 1, device=device) < 0.5
        return torch.where(together, masks[..., :1].expand_as(masks), masks)

    def _sample_mask(self, batch_size: int, steps: int, device: torch.device) -> Tensor:
        cfg = self.config
        spread = self._mask_probability_max() - cfg.p_mask_min
        p_mask = cfg.p_mask_min + torch.rand(batch_size, device=device) * spread
        p_obs = 1.0 - p_mask
        masks = []
        if cfg.mask_mode in ("iid", "mixed"):
            masks.append(sample_mask_torch("iid", p_obs, (batch_size, steps), device=device))
        if cfg.mask_mode in ("burst", "mixed"):
            # the shortest mean outage that reaches availability p
            length = torch.maximum(torch.full_like(p_obs, cfg.mask_mean_outage), min_mean_outage(p_obs.clamp_min(1e-6)))
            masks.append(sample_mask_torch("burst", p_obs, (batch_size, steps), mean_outage=length, device=device))
        if len(masks) == 1:
            return masks[0]
        use_burst = torch.rand(batch_size, 1, device=device) < 0.5
        return torch.where(use_burst, masks[1], masks[0])

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict[str, float]]:
        """Pretraining loss: BC negative log-likelihood + recon_weight x reconstruction, on masked windows."""
        terms = self.bc_losses(batch)
        return terms["loss"], terms["info"]

    def bc_losses(self, batch: dict[str, Tensor], recon_weight: float | None = None) -> dict[str, Any]:
        """The pretraining loss terms as tensors (``loss``, ``bc_nll``, ``recon``, ``action_mse``) and their logged
        values (``info``), on a preprocessed batch of windows; frames are masked in train mode only.
        ``recon_weight`` overrides the config's lambda (finetuning uses its own)."""
        cfg = self.config
        recon_weight = cfg.recon_weight if recon_weight is None else recon_weight
        obs = batch[OBS_STATE]
        actions = batch[ACTION]
        images = {k: batch[k] for k in self.image_keys if k in batch}
        env_state = None
        if cfg.recon_target == "environment_state":
            if OBS_ENV_STATE not in batch:
                raise ValueError(f"policy.recon_target=environment_state needs '{OBS_ENV_STATE}' in the training "
                                 f"batch; it has {sorted(k for k in batch if not k.endswith('_is_pad'))}")
            env_state = batch[OBS_ENV_STATE]
        if obs.dim() == 2:  # no window configured: treat each frame as a one-step sequence
            obs, actions = obs.unsqueeze(1), actions.unsqueeze(1)
            images = {k: v.unsqueeze(1) for k, v in images.items()}
            env_state = None if env_state is None else env_state.unsqueeze(1)
        batch_size, steps = obs.shape[:2]
        device = obs.device
        obs_pad = batch.get(f"{OBS_STATE}_is_pad", torch.zeros(batch_size, steps, dtype=torch.bool, device=device))
        if actions.shape[1] == steps + 1:
            act_pad = batch.get(f"{ACTION}_is_pad", torch.zeros(batch_size, steps + 1, dtype=torch.bool, device=device))
            prev = actions[:, :-1] * (~act_pad[:, :-1]).unsqueeze(-1)
            target, target_pad = actions[:, 1:], act_pad[:, 1:]
        else:
            target, target_pad = actions, batch.get(f"{ACTION}_is_pad", torch.zeros_like(obs_pad))
            prev = torch.cat([torch.zeros_like(target[:, :1]), target[:, :-1]], dim=1)
        valid = ~obs_pad & ~target_pad
        available = batch.get(OBS_AVAILABLE, torch.ones(batch_size, steps, device=device))
        available = self.sensor_bits(available, (batch_size, steps))

        index, lengths = right_align(valid)
        # after the shift every row's valid steps come first: drop the columns that are padding in every row
        steps = max(1, int(lengths.max()))
        index = index[:, :steps]
        obs, target, prev, available = (take(x, index) for x in (obs, target, prev, available))
        images = {k: take(v, index) for k, v in images.items()}
        env_state = None if env_state is None else take(env_state, index)
        valid = torch.arange(steps, device=device)[None] < lengths[:, None]

        if self.training and cfg.image_shift > 0:
            images = {k: random_shift(v, cfg.image_shift) for k, v in images.items()}
        if self.training:
            sampled = self.sample_availability(batch_size, steps, device)
            available = available * self.sensor_bits(sampled.to(available.dtype), (batch_size, steps))
            self.train_steps += 1
        task = self._task_index(batch, batch_size, device)
        obs = self.map_inputs(obs, task)  # the belief's input space: also the reconstruction's target
        beliefs = self._sequence_beliefs(self.observer_input(obs, available, prev, valid, task, images), lengths)

        task = task[:, None].expand(batch_size, steps)[valid]
        # the state's bit: what the reconstruction of a missing frame is scored on
        b, a_true, m = beliefs[valid], target[valid], available[valid][:, 0]
        o_true = (obs if env_state is None else env_state)[valid]
        # a multi-source row acts in its source's first action entries (the data pads the rest with zeros)
        dims = self.task_action_dims[task].to(b.dtype) if self.config.sources else None
        a_true = F.pad(a_true, (0, self.action_dim - a_true.shape[-1]))
        if cfg.bc_likelihood == "gmm":
            means, stds, logits = self.heads.mixture(b, task)
            bc_nll = -gmm_log_prob(means, stds, logits, a_true, dims).mean()
            acted = gmm_action(means, logits, sample=False)
        else:
            mean, log_std = self.heads(b, task)
            if cfg.bc_likelihood == "bounded_mean":
                bc_nll = -bounded_mean_log_prob(mean, log_std, a_true, dims).mean()
            else:
                bc_nll = -tanh_gaussian_log_prob(mean, log_std, a_true, cfg.action_clip_eps, dims).mean()
            acted = torch.tanh(mean)
        recon_err = self._recon_error(b, o_true, task)
        recon = recon_err.mean()
        loss = bc_nll + recon_weight * recon
        sq = (acted - a_true).pow(2)
        action_mse = sq.mean() if dims is None else (sq * dims).sum() / dims.sum()
        missing = m < 0.5
        with torch.no_grad():
            info = {
                "bc_nll": bc_nll.item(),
                "recon_mse": recon.item(),
                "recon_mse_masked": recon_err[missing].mean().item() if missing.any() else float("nan"),
                "action_mse": action_mse.item(),
                "masked_fraction": missing.float().mean().item(),
                "valid_steps": int(valid.sum()),
            }
        return {"loss": loss, "bc_nll": bc_nll, "recon": recon, "action_mse": action_mse, "info": info}

    # ---------------------------------------------------------------- inference
    def reset(self) -> None:
        """Forget the belief of every env in the batch (call at episode start)."""
        self._state: Any = None
        self._prev_action: Tensor | None = None
        self._window: collections.deque[Tensor] = collections.deque(maxlen=self.config.history_steps)
        self._batch_size: int | None = None

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], sample: bool | None = None, **kwargs: Any) -> Tensor:
        """The head's action (``head_action``): its mean, or with ``sample`` a draw (exploration); None: as
        ``config.action_selection`` says. A draw takes torch's global generator: seed it for repeatable rollouts."""
        if sample is None:
            sample = self.config.action_selection == "sample"
        obs = batch[OBS_STATE]
        if obs.dim() == 3:  # a window was given: act on its last frame
            obs = obs[:, -1]
        batch_size, device = obs.shape[0], obs.device
        if self._batch_size != batch_size:
            self.reset()
            self._batch_size = batch_size
            self._state = self.observer.initial_state(batch_size, device)
            self._prev_action = torch.zeros(batch_size, self.action_dim, device=device)
        available = batch.get(OBS_AVAILABLE, torch.ones(batch_size, device=device))
        if available.dim() == 3 or (available.dim() == 2 and available.shape[1] != len(self.sensors)):
            available = available[:, -1]  # a window of bits: the last step's
        task = self._task_index(batch, batch_size, device)
        images = {k: batch[k][:, -1] if batch[k].dim() == 5 else batch[k] for k in self.image_keys if k in batch}
        inputs = self.observer_input(self.map_inputs(obs, task), available, self._prev_action, task=task,
                                     images=images)
        if self.config.history == "partial" and self.observer.stateful:
            self._window.append(inputs)
            belief = self.observer.forward_sequence(torch.stack(list(self._window), dim=1))[:, -1]
        else:
            belief, self._state = self.observer.step(inputs, self._state)
        action = self.head_action(belief, task, sample)
        if self.config.sources:  # the entries past a task's source's action size stay zero (as in its data)
            action = action * self.task_action_dims[task]
            widths = self.task_action_dims[task].sum(-1)
            self._prev_action = action
            return action[:, :int(widths.max())] if bool((widths == widths[0]).all()) else action
        self._prev_action = action
        return action

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs: Any) -> Tensor:
        return self.select_action(batch).unsqueeze(1)

    def new_weight_prefixes(self) -> tuple[str, ...]:
        """State-dict prefixes of the weights this construction adds to a pretrained policy: the added tasks' heads
        and input maps, and the added sources' normalizers, adapters and decoder outputs."""
        names = self.config.task_names
        prefixes = [f"heads.heads.{names.index(t)}." for t in self.added_tasks]
        prefixes += [f"input_maps.maps.{self.input_maps.names.index(t)}." for t in self.added_tasks
                     if t in self.input_maps.names]
        prefixes += [f"{part}.{s}." for s in self.added_sources
                     for part in ("source_norms", "adapters", "decoder_outputs")]
        return tuple(prefixes)

    @classmethod
    def _load_as_safetensor(cls, model: MembotPolicy, model_file: str, map_location: str,
                            strict: bool) -> MembotPolicy:
        """LeRobot's loading, except that the weights of the tasks and sources this load adds (absent from the
        checkpoint by design) are logged as starting untrained instead of warned about as missing; any other missing
        or unexpected key is reported as LeRobot reports it."""
        from lerobot.policies.pretrained import load_model_as_safetensor  # safetensors' load_model, as LeRobot calls it
        from lerobot.policies.utils import log_model_loading_keys
        from lerobot.utils.device_utils import resolve_safetensors_device

        missing, unexpected = load_model_as_safetensor(model, model_file, strict=strict,
                                                       device=resolve_safetensors_device(map_location))
        prefixes = model.new_weight_prefixes()
        new = [k for k in missing if k.startswith(prefixes)]
        if new:
            log.info("%s: %d weights of the new task(s) %s%s start untrained", model_file, len(new),
                     model.added_tasks, f" and source(s) {model.added_sources}" if model.added_sources else "")
        log_model_loading_keys([k for k in missing if k not in new], unexpected)
        return model

    def get_optim_params(self) -> dict:
        return [p for p in self.parameters() if p.requires_grad]

    def generate_model_card(self, dataset_repo_id: str, model_type: str, license: str | None,
                            tags: list[str] | None, cfg: Any = None, dataset_meta: Any = None) -> Any:
        """LeRobot's card plus what a MEMBOT user needs (``card_section``)."""
        from .hub_card import card_validation_at_endpoint

        with card_validation_at_endpoint():
            card = super().generate_model_card(dataset_repo_id, model_type, license,
                                               sorted(set(tags or []) | {"membot", "observation-dropout"}), cfg,
                                               dataset_meta)
        card.text += self.card_section(dataset_repo_id)
        return card

    def card_section(self, dataset_repo_id: str) -> str:
        """The card's MEMBOT section: the observer (and the package it needs, when another package's entry point
        gave it), the full config, the training data, and the checkpoint's eval-dropout table when one sits beside
        the weights (``eval_dropout.md``)."""
        import dataclasses
        import json

        from .observers import OBSERVERS

        config = {k: v for k, v in dataclasses.asdict(self.config).items()
                  if k not in ("input_features", "output_features", "normalization_mapping")}
        package = OBSERVERS[self.config.observer].package  # registered: the policy was built with it
        needs = (f" The observer comes from the `{package}` package (its `membot.observers` entry point "
                 f"`{self.config.observer}`): install it beside MEMBOT to load this checkpoint." if package else "")
        section = ["", "## MEMBOT", "",
                   f"Observer `{self.config.observer}`, history `{self.config.history}`, tasks "
                   f"{', '.join(f'`{t}`' for t in self.config.task_names)}. Training data: "
                   f"`{dataset_repo_id or 'unknown'}`.{needs}", "", "Config:", "", "```json",
                   json.dumps(config, indent=1, default=str), "```", ""]
        table = Path(self.config.pretrained_path or "") / "eval_dropout.md"
        if self.config.pretrained_path and table.is_file():
            section += ["## Observation-dropout evaluation", "", table.read_text(), ""]
        return "\n".join(section)
