"""In-memory windows (``EpisodeWindows``) give exactly the batches of LeRobot's own windowed dataset."""

import numpy as np
import pytest
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.utils.constants import ACTION, OBS_STATE

from membot.training.windows import EpisodeWindows


@pytest.mark.parametrize("window", [1, 10, 150])
def test_windows_equal_lerobot_windows_key_by_key(small_dataset, window):
    cfg, root = small_dataset
    deltas = {OBS_STATE: list(range(1 - window, 1)), ACTION: list(range(-window, 1))}
    fps = 80
    ds = LeRobotDataset(cfg.repo_id, root=root, video_backend="pyav",
                        delta_timestamps={k: [d / fps for d in v] for k, v in deltas.items()})
    windows = EpisodeWindows(LeRobotDataset(cfg.repo_id, root=root, video_backend="pyav"), deltas)
    assert len(windows) == len(ds)
    rows = np.random.default_rng(0).choice(len(ds), size=40, replace=False)
    batch = windows.batch(rows)
    for i, row in enumerate(rows):
        item = ds[int(row)]
        for key in (OBS_STATE, ACTION, f"{OBS_STATE}_is_pad", f"{ACTION}_is_pad", "task_index", "index",
                    "episode_index"):
            assert torch.equal(item[key], batch[key][i]), (key, row)
        assert item["task"] == batch["task"][i]
    # windows that reach before the episode start are padded there, and only there
    assert batch[f"{OBS_STATE}_is_pad"].any() == (window > 1)


def test_unknown_window_key_is_named(small_dataset):
    cfg, root = small_dataset
    with pytest.raises(KeyError, match="observation.images.top"):
        EpisodeWindows(LeRobotDataset(cfg.repo_id, root=root, video_backend="pyav"),
                       {"observation.images.top": [0]})
