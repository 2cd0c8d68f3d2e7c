"""A small LeRobot dataset of another source (its own state and action sizes), for the multi-source tests."""

from pathlib import Path

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.utils.constants import ACTION, OBS_STATE


def synthetic_source(root: Path, task: str, dims: tuple[int, int], episodes: int = 3, seed: int = 0) -> Path:
    """A real LeRobot dataset of random states and actions in [-1, 1], with another state and action size."""
    rng = np.random.default_rng(seed)
    feats = {OBS_STATE: {"dtype": "float32", "shape": (dims[0],), "names": None},
             ACTION: {"dtype": "float32", "shape": (dims[1],), "names": None}}
    ds = LeRobotDataset.create(repo_id=f"local/{root.name}", root=root, fps=20, features=feats, use_videos=False)
    for _ in range(episodes):
        for _ in range(int(rng.integers(8, 14))):
            ds.add_frame({OBS_STATE: rng.normal(2.0, 3.0, dims[0]).astype(np.float32),
                          ACTION: rng.uniform(-1, 1, dims[1]).astype(np.float32), "task": task})
        ds.save_episode()
    ds.finalize()
    return root
