"""LeRobot windows from arrays held in memory: the same batches as ``LeRobotDataset`` + ``DataLoader``.

Why: for state-only data, LeRobot 0.6.1 builds each window with one Arrow query per key and frame
(``DatasetReader._query_hf_dataset``), which costs more than the model step itself (``make bench-train``).
A MetaWorld dataset is a few MB, so this reads it once through ``LeRobotDataset`` and cuts windows by
index arithmetic. The rules are LeRobot's: indices outside the episode are clamped to its edge frame
and flagged in ``<key>_is_pad``; a test checks the batches equal LeRobot's own, key by key.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_STATE


class EpisodeWindows:
    """Random batches of windows (``delta_indices`` per key) over the frames of a LeRobot dataset."""

    def __init__(self, dataset: LeRobotDataset, delta_indices: dict[str, list[int]]):
        missing = sorted(set(delta_indices) - set(dataset.features))
        if missing:
            raise KeyError(f"dataset {dataset.repo_id} has no feature(s) {missing}; it has {sorted(dataset.features)}")
        table = dataset.hf_dataset.with_format(None).with_format("numpy")
        columns = set(delta_indices) | {"episode_index", "index", "task_index"}
        # camera frames are decoded once, kept as uint8 (N, 3, H, W), and given as LeRobot gives them: floats in [0, 1]
        self.images = {k for k in columns if dataset.features[k]["dtype"] in ("image", "video")}
        if any(dataset.features[k]["dtype"] == "video" for k in self.images):
            raise ValueError(f"dataset {dataset.repo_id} stores cameras as video; in-memory windows read image "
                             "features (collect with image features, or train with lerobot-train)")
        self.arrays = {key: np.stack([np.asarray(x) for x in table[key]]).transpose(0, 3, 1, 2)
                       if key in self.images else np.asarray(table[key]) for key in columns}
        self.deltas = {key: np.asarray(d, dtype=np.int64) for key, d in delta_indices.items()}
        episodes = dataset.meta.episodes
        ep_from = np.asarray(episodes["dataset_from_index"], dtype=np.int64)
        ep_to = np.asarray(episodes["dataset_to_index"], dtype=np.int64)
        order = np.asarray(episodes["episode_index"], dtype=np.int64)
        self.first = np.zeros(order.max() + 1, dtype=np.int64)
        self.last = np.zeros(order.max() + 1, dtype=np.int64)
        self.first[order], self.last[order] = ep_from, ep_to - 1
        # absolute frame index -> row; rows are stored in index order for a dataset written by LeRobot
        index = self.arrays["index"].astype(np.int64)
        self.row_of = np.full(index.max() + 1, -1, dtype=np.int64)
        self.row_of[index] = np.arange(len(index))
        self.tasks = dataset.meta.tasks
        self.repo_id = dataset.repo_id
        self.task_of_index = {int(i): t for t, i in zip(self.tasks.index, self.tasks["task_index"], strict=True)}

    def __len__(self) -> int:
        return len(self.arrays["index"])

    def batch(self, rows: np.ndarray) -> dict[str, Any]:
        """The collated batch of the windows that end at ``rows`` (what a DataLoader over LeRobot gives)."""
        rows = np.asarray(rows, dtype=np.int64)
        abs_idx = self.arrays["index"][rows].astype(np.int64)
        ep = self.arrays["episode_index"][rows].astype(np.int64)
        first, last = self.first[ep][:, None], self.last[ep][:, None]
        out: dict[str, Any] = {}
        for key, delta in self.deltas.items():
            want = abs_idx[:, None] + delta[None]
            out[key] = torch.from_numpy(self.arrays[key][self.row_of[np.clip(want, first, last)]])
            if key in self.images:
                out[key] = out[key].float() / 255
            out[f"{key}_is_pad"] = torch.from_numpy((want < first) | (want > last))
        task_index = self.arrays["task_index"][rows].astype(np.int64)
        out["task_index"] = torch.from_numpy(task_index)
        out["task"] = [self.task_of_index[int(i)] for i in task_index]
        out["index"] = torch.from_numpy(abs_idx)
        out["episode_index"] = torch.from_numpy(ep)
        return out

    def task_frames(self, task: str, key: str = OBS_STATE) -> np.ndarray:
        """Every frame of ``key`` whose task is ``task``; a clear error when the data has none."""
        if task not in self.tasks.index:
            raise ValueError(f"dataset {self.repo_id} has no demos of task {task!r}; its tasks are "
                             f"{list(self.tasks.index)}")
        rows = np.flatnonzero(self.arrays["task_index"] == int(self.tasks.loc[task, "task_index"]))
        return self.arrays[key][rows]

    def sample(self, batch_size: int, generator: np.random.Generator) -> dict[str, Any]:
        """Frames drawn uniformly with replacement, as LeRobot's shuffled sampler does over an epoch."""
        return self.batch(generator.integers(0, len(self), size=batch_size))


def window_deltas(policy: Any) -> dict[str, list[int]]:
    """The keys a membot policy trains on and their delta indices: its state, cameras and, when the decoder
    reconstructs it, the environment state at the observation window; actions one step further back."""
    config = policy.config
    keys = [OBS_STATE, *getattr(policy, "image_keys", [])]
    if getattr(config, "recon_target", "state") == "environment_state":
        keys.append(OBS_ENV_STATE)
    return {**dict.fromkeys(keys, config.observation_delta_indices), ACTION: config.action_delta_indices}


def fit_input_maps(policy: Any, pre: Any, windows: EpisodeWindows) -> None:
    """Fit the input map of each task a pretrained policy gains (``policy.added_tasks``, when it maps them) from all
    of that task's frames in ``windows``, normalized by the checkpoint's own preprocessor (the space its belief was
    trained in)."""
    frames = {}
    for name in (t for t in policy.added_tasks if t in policy.config.mapped_tasks):
        states = torch.from_numpy(windows.task_frames(name))
        frames[name] = pre({OBS_STATE: states, "task": [name] * len(states)})[OBS_STATE].cpu()
    policy.fit_input_maps(frames)
