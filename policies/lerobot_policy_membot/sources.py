"""Sources of a multi-source policy: what a `membot combine` dataset says about each, and how a policy learns them.

A source is one simulator's (or robot's) state and action layout. The policy keeps each source's sizes and task
names in its config and each source's state statistics in its weights; this module fills the config, at first
construction from the dataset's ``meta/sources.json`` or when a pretrained policy gains a source.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from lerobot.utils.constants import ACTION, OBS_STATE
from torch import Tensor

from .configuration_membot import MembotConfig

SOURCES_META = "meta/sources.json"  # written by `membot combine`: each source's sizes, tasks and state statistics
STD_EPS = 1e-8  # LeRobot's normalizer: (x - mean) / (std + eps)


def read_sources(meta: Any) -> dict | None:
    """The ``membot combine`` description of a dataset (``meta/sources.json``), or None for a plain dataset."""
    root = getattr(meta, "root", None)
    path = Path(root) / SOURCES_META if root is not None else None
    return json.loads(path.read_text()) if path is not None and path.is_file() else None


def init_sources(config: MembotConfig, meta: Any, added: list[str]) -> dict[str, tuple[Tensor, Tensor]]:
    """Fill ``config.sources`` / ``task_sources`` at first construction on a combined dataset, or add the source of
    the tasks being ``added`` (``new_task_source``); returns the (mean, std) of each source it added, which the
    policy's normalizers start from. Loading a saved policy adds nothing (its statistics are in its weights)."""
    stats: dict[str, tuple[Tensor, Tensor]] = {}
    described = read_sources(meta) if meta is not None else None
    if described is not None and not config.sources and config.pretrained_path:
        raise ValueError(f"dataset {getattr(meta, 'repo_id', '?')} is a `membot combine` dataset of sources "
                         f"{sorted(described['sources'])}, and this checkpoint has a single source: train a "
                         "multi-source policy on it from scratch, or adapt this one on a dataset of its own source")
    if described is not None and not config.sources:
        for name, src in described["sources"].items():
            config.sources[name] = [int(src["state_dim"]), int(src["action_dim"])]
            config.task_sources.update(dict.fromkeys(src["tasks"], name))
            stats[name] = (torch.tensor(src["stats"]["mean"]), torch.tensor(src["stats"]["std"]))
    source, config.new_task_source = config.new_task_source, ""
    if source and not config.sources:
        raise ValueError(f"policy.new_task_source={source!r} needs a multi-source checkpoint (one trained on a "
                         "`membot combine` dataset); this one has a single source")
    if config.sources and added and not source:
        raise ValueError(f"policy.new_tasks={added} on a multi-source policy needs policy.new_task_source: one of "
                         f"{sorted(config.sources)}, or a new name for the training dataset's source")
    if source and source not in config.sources:
        if meta is None:
            raise ValueError(f"policy.new_task_source={source!r} is new: its sizes and statistics come from the "
                             "training dataset, and none was given")
        feats, state_stats = meta.features, meta.stats[OBS_STATE]
        config.sources[source] = [int(feats[OBS_STATE]["shape"][0]), int(feats[ACTION]["shape"][0])]
        stats[source] = (torch.as_tensor(state_stats["mean"]).float(), torch.as_tensor(state_stats["std"]).float())
    config.task_sources.update(dict.fromkeys(added if source else [], source))
    missing = [t for t in (*config.task_names, *added) if config.sources and t not in config.task_sources]
    if missing:
        raise ValueError(f"tasks {missing} have no source (policy.task_sources knows {config.task_sources})")
    return stats
