"""MEMBOT with cameras: conv encoders beside the state encoder, trained through in-memory image windows."""

from pathlib import Path

import numpy as np
import pytest
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.utils.constants import ACTION, OBS_STATE

from membot.checkpoints import load_pretrained
from membot.data.metaworld import CollectMetaWorldConfig, collect_metaworld
from membot.training.train import main as membot_train
from membot.training.windows import EpisodeWindows

CAM = "observation.images.corner2"
SIZE = 16


@pytest.fixture(scope="module")
def pixels(tmp_path_factory) -> Path:
    return collect_metaworld(CollectMetaWorldConfig(tasks=["reach-v3"], episodes=2, cameras=["corner2"],
                                                    image_size=SIZE, repo_id="local/pix",
                                                    root=str(tmp_path_factory.mktemp("pix") / "pix"), progress=False))


@pytest.fixture(scope="module")
def pixel_policy(pixels, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("pixrun") / "run"
    return membot_train(["--dataset.repo_id=local/pix", f"--dataset.root={pixels}", "--policy.type=membot",
                         "--policy.history=partial", "--policy.history_steps=4", "--policy.device=cpu",
                         "--policy.push_to_hub=false", "--policy.image_channels=[8,8]",
                         "--policy.image_embedding_dim=16", "--steps=3", "--batch_size=4", "--save_freq=3",
                         "--num_workers=0", f"--output_dir={out}"], progress=False)


def test_image_windows_equal_lerobot_windows(pixels):
    deltas = {OBS_STATE: [-3, -2, -1, 0], ACTION: [-4, -3, -2, -1, 0], CAM: [-3, -2, -1, 0]}
    ds = LeRobotDataset("local/pix", root=pixels, delta_timestamps={k: [d / 80 for d in v] for k, v in deltas.items()})
    windows = EpisodeWindows(LeRobotDataset("local/pix", root=pixels), deltas)
    rows = np.random.default_rng(0).choice(len(ds), size=8, replace=False)
    batch = windows.batch(rows)
    assert batch[CAM].shape == (8, 4, 3, SIZE, SIZE) and batch[CAM].dtype == torch.float32
    for i, row in enumerate(rows):
        item = ds[int(row)]
        for key in (CAM, f"{CAM}_is_pad", OBS_STATE):
            torch.testing.assert_close(item[key], batch[key][i], atol=0, rtol=0)


def test_each_camera_has_its_encoder_and_the_checkpoint_acts_on_images(pixel_policy):
    policy, pre, _ = load_pretrained(pixel_policy)
    assert policy.image_keys == [CAM] and set(policy.image_encoders) == {"corner2"}
    assert policy.config.normalization_mapping["VISUAL"].value == "IDENTITY"  # images stay in [0, 1]
    gen = torch.Generator().manual_seed(0)
    state, image = torch.randn(2, 39, generator=gen), torch.rand(2, 3, SIZE, SIZE, generator=gen)
    a = policy.select_action(pre({OBS_STATE: state, CAM: image, "task": ["reach-v3"] * 2}))
    policy.reset()
    b = policy.select_action(pre({OBS_STATE: state, CAM: 1 - image, "task": ["reach-v3"] * 2}))
    assert a.shape == (2, 4) and not torch.equal(a, b)  # the camera reaches the action
    policy.reset()
    with pytest.raises(ValueError, match=r"camera 'observation.images.corner2' gives images of shape \(2, 3, 8, 8\)"):
        policy.select_action(pre({OBS_STATE: state, CAM: torch.rand(2, 3, 8, 8), "task": ["reach-v3"] * 2}))
    policy.reset()
    with pytest.raises(ValueError, match="reads camera 'observation.images.corner2'; the batch has"):
        policy.select_action(pre({OBS_STATE: state, "task": ["reach-v3"] * 2}))


def test_step_by_step_equals_the_sequence_pass_with_cameras(pixel_policy):
    policy, pre, _ = load_pretrained(pixel_policy)
    gen = torch.Generator().manual_seed(1)
    steps_n = 7
    obs = torch.randn(2, steps_n, 39, generator=gen)
    images = torch.rand(2, steps_n, 3, SIZE, SIZE, generator=gen)
    available = (torch.rand(2, steps_n, generator=gen) > 0.3).float()
    obs = obs * available[..., None]
    policy.reset()
    steps = torch.stack([policy.select_action(pre({OBS_STATE: obs[:, t], CAM: images[:, t], "task": ["reach-v3"] * 2}))
                         for t in range(steps_n)], 1)
    prev = torch.cat([torch.zeros_like(steps[:, :1]), steps[:, :-1]], 1)
    normalized = pre({OBS_STATE: obs.reshape(-1, 39), "task": ["reach-v3"] * 2 * steps_n})[OBS_STATE]
    seq = policy.predict_sequence(normalized.reshape(2, steps_n, 39), available, prev, torch.zeros(2, dtype=torch.long),
                                  images={CAM: images})
    torch.testing.assert_close(seq, steps, atol=1e-5, rtol=1e-5)
    # a missing frame hides the camera too: its image does not change the action
    policy.reset()
    dark = images.clone()
    dark[available < 0.5] = 0.7
    seq2 = policy.predict_sequence(normalized.reshape(2, steps_n, 39), available, prev,
                                   torch.zeros(2, dtype=torch.long), images={CAM: dark})
    torch.testing.assert_close(seq2, seq)


def test_a_dataset_with_other_image_sizes_is_a_clear_error(pixel_policy, tmp_path):
    other = collect_metaworld(CollectMetaWorldConfig(tasks=["reach-v3"], episodes=1, cameras=["corner2"],
                                                     image_size=12, repo_id="local/pix12",
                                                     root=str(tmp_path / "pix12"), progress=False))
    with pytest.raises(ValueError, match=r"camera 'observation.images.corner2' gives images of shape .*12, 12"):
        membot_train([f"--policy.path={pixel_policy}", "--dataset.repo_id=local/pix12", f"--dataset.root={other}",
                      "--policy.device=cpu", "--steps=1", "--batch_size=2", "--num_workers=0",
                      f"--output_dir={tmp_path / 'o'}"], progress=False)


def test_random_shift_moves_each_window_by_one_offset_and_only_in_training(pixels, pixel_policy):
    import itertools

    from lerobot_policy_membot.vision import random_shift

    x = torch.rand(3, 4, 3, 8, 8, generator=torch.Generator().manual_seed(0))
    y = random_shift(x, 2, torch.Generator().manual_seed(1))
    padded = torch.nn.functional.pad(x.reshape(3, 12, 8, 8), (2, 2, 2, 2), mode="replicate").reshape(3, 4, 3, 12, 12)
    for b in range(3):  # every frame and channel of a window moved by the same (dy, dx)
        found = [(dy, dx) for dy, dx in itertools.product(range(5), range(5))
                 if torch.equal(padded[b, :, :, dy:dy + 8, dx:dx + 8], y[b])]
        assert len(found) == 1
    policy, pre, _ = load_pretrained(pixel_policy)
    windows = EpisodeWindows(LeRobotDataset("local/pix", root=pixels),
                             {OBS_STATE: policy.config.observation_delta_indices,
                              ACTION: policy.config.action_delta_indices, CAM: policy.config.observation_delta_indices})
    batch = pre(windows.sample(8, np.random.default_rng(0)))

    policy.config.p_mask_max = 0.0  # every frame kept: only the shift can differ between the calls below

    def loss(shift: int, training: bool) -> float:
        policy.config.image_shift = shift
        policy.train(training)
        torch.manual_seed(0)
        return policy.bc_losses(batch)["loss"].item()

    assert loss(2, training=False) == loss(0, training=False)  # evaluation never shifts
    assert loss(0, training=True) == loss(0, training=True)  # no other randomness left
    assert loss(2, training=True) != loss(0, training=True)
