"""``membot combine``: several LeRobot datasets, one per source (MetaWorld, each robomimic task), as one dataset for
multi-source pretraining.

LeRobot 0.6.1 trains on one dataset with one state size, and its multi-dataset class keeps only the features the
datasets share. So states and actions are zero-padded to the widest source, as pi0 pads to its maximum state and
action sizes, and ``meta/sources.json`` records each source's sizes, tasks and state statistics. A MEMBOT policy
trained on the result reads that file and gives each source its own normalizer, input adapter and decoder output.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from lerobot.utils.constants import ACTION, OBS_STATE
from lerobot_policy_membot.sources import SOURCES_META

from membot.data.writing import (
    default_root,
    episode_writes,
    holds_dataset,
    interrupt_between_episodes,
    staged_root,
    write_json_atomic,
)

log = logging.getLogger(__name__)
# per-frame features kept when every source has them (the others are dropped, as LeRobot's multi-dataset does)
EXTRA_FEATURES = ("next.reward", "next.success", "next.done")


@dataclass
class CombineConfig:
    """``membot combine``: ``--sources='{metaworld: local/metaworld_standard, lift: outputs/robomimic/data/Lift}'``."""

    # {source name: dataset root folder, or a repo id under $HF_LEROBOT_HOME}; a source's tasks keep their names,
    # which must not collide across sources
    sources: dict[str, str] = field(default_factory=dict)
    repo_id: str = "local/membot_combined"
    root: str | None = None  # None = $HF_LEROBOT_HOME/<repo_id>
    episodes_per_task: int = 0  # > 0: the first this many episodes of each task (0: all)
    overwrite: bool = False
    progress: bool = True


def _open(spec: str):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    path = Path(spec).expanduser()
    if holds_dataset(path):
        return LeRobotDataset(f"local/{path.name}", root=path, video_backend="pyav")
    if holds_dataset(default_root(spec)):
        return LeRobotDataset(spec, root=default_root(spec), video_backend="pyav")
    places = dict.fromkeys([str(path), str(default_root(spec))])  # an absolute path is both
    raise FileNotFoundError(f"source dataset {spec!r}: no meta/info.json at {' or '.join(places)}")


def _check(name: str, ds: Any) -> None:
    if not name or "." in name:
        raise ValueError(f"source name {name!r} must be non-empty and without '.'")
    for key in (OBS_STATE, ACTION):
        if key not in ds.features or len(ds.features[key]["shape"]) != 1:
            raise ValueError(f"source {name!r} ({ds.root}): needs a flat {key!r} feature; it has "
                             f"{ {k: ds.features[k]['shape'] for k in ds.features if k in (OBS_STATE, ACTION)} }")
    images = [k for k, ft in ds.features.items() if ft["dtype"] in ("image", "video")]
    if images:
        raise ValueError(f"source {name!r} has camera features {images}; membot combine takes state datasets")


def _episodes(episode: np.ndarray, task: np.ndarray, per_task: int) -> list[int]:
    """The episodes to keep, in order: all, or the first ``per_task`` of each task."""
    first_task = dict(zip(episode.tolist(), task.tolist(), strict=True))  # an episode's task (its frames share it)
    kept, count = [], dict.fromkeys(set(first_task.values()), 0)
    for e in sorted(first_task):
        if per_task <= 0 or count[first_task[e]] < per_task:
            kept.append(e)
            count[first_task[e]] += 1
    return kept


def combine(cfg: CombineConfig) -> Path:
    """Write the combined dataset; returns its root. Nothing appears at the root unless every source was written."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from tqdm.auto import tqdm

    if len(cfg.sources) < 1:
        raise ValueError("--sources needs at least one {name: dataset} entry")
    opened = {}
    for name, spec in cfg.sources.items():
        opened[name] = ds = _open(spec)
        _check(name, ds)
    owner: dict[str, str] = {}
    for name, ds in opened.items():
        for task in ds.meta.tasks.index:
            if task in owner:
                raise ValueError(f"task {task!r} is in sources {owner[task]!r} and {name!r}: task names must be "
                                 "unique across sources (each task has its own head)")
            owner[task] = name
    width = max(ds.features[OBS_STATE]["shape"][0] for ds in opened.values())
    act_width = max(ds.features[ACTION]["shape"][0] for ds in opened.values())
    extras = [k for k in EXTRA_FEATURES if all(k in ds.features for ds in opened.values())]
    first = next(iter(opened.values()))
    feats = {OBS_STATE: {"dtype": "float32", "shape": (width,), "names": None},
             ACTION: {"dtype": "float32", "shape": (act_width,), "names": None},
             **{k: {"dtype": first.features[k]["dtype"], "shape": tuple(first.features[k]["shape"]), "names": None}
                for k in extras}}
    root = Path(cfg.root).expanduser() if cfg.root else default_root(cfg.repo_id)
    described: dict[str, Any] = {}
    with staged_root(root, overwrite=cfg.overwrite) as build, episode_writes(feats), \
            interrupt_between_episodes() as interrupted:
        out = LeRobotDataset.create(repo_id=cfg.repo_id, root=build, fps=int(first.fps), features=feats,
                                    use_videos=False, robot_type="mixed")
        try:
            for name, ds in opened.items():
                table = ds.hf_dataset.with_format(None).with_format("numpy")
                columns = {k: np.asarray(table[k]) for k in (OBS_STATE, ACTION, "episode_index", "task_index",
                                                             *extras)}
                tasks = {int(i): t for t, i in zip(ds.meta.tasks.index, ds.meta.tasks["task_index"], strict=True)}
                episodes = _episodes(columns["episode_index"], columns["task_index"], cfg.episodes_per_task)
                dim, adim = ds.features[OBS_STATE]["shape"][0], ds.features[ACTION]["shape"][0]
                used = np.isin(columns["episode_index"], episodes)
                states = columns[OBS_STATE][used]
                for e in tqdm(episodes, desc=f"combine {name}", disable=not cfg.progress, unit="episode"):
                    rows = np.flatnonzero(columns["episode_index"] == e)
                    for r in rows:
                        frame = {OBS_STATE: np.pad(columns[OBS_STATE][r], (0, width - dim)).astype(np.float32),
                                 ACTION: np.pad(columns[ACTION][r], (0, act_width - adim)).astype(np.float32),
                                 "task": tasks[int(columns["task_index"][r])],
                                 **{k: np.atleast_1d(columns[k][r]) for k in extras}}
                        out.add_frame(frame)
                    out.save_episode()
                    if interrupted.is_set():
                        raise KeyboardInterrupt("combine interrupted")
                described[name] = {
                    "dataset": str(ds.root), "state_dim": int(dim), "action_dim": int(adim),
                    "tasks": sorted({tasks[int(i)] for i in columns["task_index"][used]}), "episodes": len(episodes),
                    "frames": int(used.sum()),
                    # the statistics of the frames used, as LeRobot computes a dataset's (population std)
                    "stats": {"mean": states.mean(0).tolist(), "std": states.std(0).tolist()}}
        finally:
            out.finalize()
        write_json_atomic(build / SOURCES_META, {"state_width": int(width), "action_width": int(act_width),
                                                 "sources": described})
    log.info("combined %d sources into %s", len(described), root)
    return root
