"""A human-readable summary of a dataset on disk, read back through ``LeRobotDataset`` itself."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from lerobot.datasets import LeRobotDataset

from membot.data.writing import MEMBOT_META, read_membot_meta, require_dataset


def load_local_dataset(repo_id: str, root: Path | str, **kwargs) -> LeRobotDataset:
    """Open a dataset from a local root; state-only, so no video decoder is needed (pyav, quietly)."""
    return LeRobotDataset(repo_id, root=root, video_backend="pyav", **kwargs)


def describe_dataset(repo_id: str, root: Path | str) -> str:
    """``membot info``: the dataset's format, features and, per task, its episodes, frames and expert success."""
    ds = load_local_dataset(repo_id, require_dataset(root))
    meta = read_membot_meta(root) if (Path(root) / MEMBOT_META).is_file() else {}
    lines = [
        f"dataset {repo_id} at {Path(root).resolve()}",
        f"  format v{ds.meta.info['codebase_version'].lstrip('v')}, {ds.num_episodes} episodes, "
        f"{ds.num_frames} frames, {ds.fps} fps",
        "  features: " + ", ".join(f"{k} {v['dtype']}{tuple(v['shape'])}" for k, v in ds.meta.features.items()
                                   if not k.endswith("index") and k != "timestamp"),
    ]
    if meta:
        lines.append(f"  protocol: {meta['protocol']['name']}, positions from MT1(task, seed={meta['position_seed']})")
    episodes = ds.meta.episodes
    lengths = np.asarray(episodes["length"])
    tasks = [t[0] for t in episodes["tasks"]]
    lines.append(f"  {'task':<22}{'episodes':>9}{'frames':>8}{'mean len':>9}{'expert success':>16}")
    for task in dict.fromkeys(tasks):
        sel = np.array([t == task for t in tasks])
        rate = meta.get("expert_success_rate", {}).get(task)
        rate_s = f"{rate:.2f}" if rate is not None else "-"
        lines.append(f"  {task:<22}{sel.sum():>9}{lengths[sel].sum():>8}{lengths[sel].mean():>9.1f}{rate_s:>16}")
    return "\n".join(lines)
