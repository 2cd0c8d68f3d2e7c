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
                                                    image_size=SIZE, repo_id="local/pix", workers=0,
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


def test_collecting_images_prints_no_bar_per_episode_and_leaves_datasets_bars_as_they_were(tmp_path, capfd):
    """LeRobot embeds each saved episode's images through a ``datasets.map``, whose bar would print once per episode
    over the collector's own."""
    import datasets

    from membot.data.writing import episode_writes

    features = {"observation.images.corner2": {"dtype": "image"}}
    collect_metaworld(CollectMetaWorldConfig(tasks=["reach-v3"], episodes=2, cameras=["corner2"], image_size=SIZE,
                                             repo_id="local/pix_quiet", root=str(tmp_path / "q"), progress=False))
    assert "Map" not in capfd.readouterr().err
    assert datasets.is_progress_bar_enabled()
    datasets.disable_progress_bars()  # off before the block: still off after it
    try:
        with episode_writes(features):
            assert not datasets.is_progress_bar_enabled()
        assert not datasets.is_progress_bar_enabled()
    finally:
        datasets.enable_progress_bars()
    with episode_writes(features):
        datasets.Dataset.from_dict({"x": [1, 2]}).map(lambda row: row)
    assert "Map" not in capfd.readouterr().err
    datasets.Dataset.from_dict({"x": [1, 2]}).map(lambda row: row)  # outside the block, bars show as before
    assert "Map" in capfd.readouterr().err


def test_a_dataset_with_other_image_sizes_is_a_clear_error(pixel_policy, tmp_path):
    other = collect_metaworld(CollectMetaWorldConfig(tasks=["reach-v3"], episodes=1, cameras=["corner2"],
                                                     image_size=12, repo_id="local/pix12",
                                                     root=str(tmp_path / "pix12"), workers=0, progress=False))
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


@pytest.fixture(scope="module")
def sensor_policy(pixels, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("sensorrun") / "run"
    return membot_train(["--dataset.repo_id=local/pix", f"--dataset.root={pixels}", "--policy.type=membot",
                         "--policy.history=partial", "--policy.history_steps=4", "--policy.device=cpu",
                         "--policy.push_to_hub=false", "--policy.image_channels=[8,8]", "--policy.sensor_masks=true",
                         "--policy.image_embedding_dim=16", "--steps=3", "--batch_size=4", "--save_freq=3",
                         "--num_workers=0", f"--output_dir={out}"], progress=False)


def test_per_sensor_bits_step_by_step_equal_the_sequence_pass(sensor_policy):
    from lerobot_policy_membot import OBS_AVAILABLE

    policy, pre, _ = load_pretrained(sensor_policy)
    assert policy.sensors == ["state", CAM]
    gen = torch.Generator().manual_seed(2)
    n = 8
    state_seen = (torch.rand(2, n, generator=gen) > 0.4).float()
    camera_seen = (torch.rand(2, n, generator=gen) > 0.4).float()
    state_seen[0, 2], camera_seen[0, 2] = 0.0, 1.0  # the state gone, the camera seen
    camera_seen[1, 3] = 0.0
    obs = torch.randn(2, n, 39, generator=gen) * state_seen[..., None]
    images = torch.rand(2, n, 3, SIZE, SIZE, generator=gen) * camera_seen[..., None, None, None]
    bits = torch.stack([state_seen, camera_seen], -1)
    policy.reset()
    steps = []
    for t in range(n):
        batch = pre({OBS_STATE: obs[:, t], CAM: images[:, t], "task": ["reach-v3"] * 2})
        torch.testing.assert_close(batch[OBS_AVAILABLE], bits[:, t])  # zeros say which sensor is missing
        steps.append(policy.select_action(batch))
    steps = torch.stack(steps, 1)
    prev = torch.cat([torch.zeros_like(steps[:, :1]), steps[:, :-1]], 1)
    normalized = pre({OBS_STATE: obs.reshape(-1, 39), CAM: images.reshape(-1, 3, SIZE, SIZE),
                      "task": ["reach-v3"] * 2 * n})[OBS_STATE].reshape(2, n, 39)
    task = torch.zeros(2, dtype=torch.long)
    seq = policy.predict_sequence(normalized, bits, prev, task, images={CAM: images})
    torch.testing.assert_close(seq, steps, atol=1e-5, rtol=1e-5)
    # a missing camera's image never reaches the action; a seen one does, even while the state is missing
    other = images.clone()
    other[camera_seen < 0.5] = 0.7
    torch.testing.assert_close(policy.predict_sequence(normalized, bits, prev, task, images={CAM: other}), seq)
    other = images.clone()
    other[0, 2] = 1 - other[0, 2]
    assert not torch.allclose(policy.predict_sequence(normalized, bits, prev, task, images={CAM: other})[0, 2],
                              seq[0, 2])


def test_a_pixel_policy_in_an_env_without_its_camera_is_a_clear_error(sensor_policy):
    from membot.envs.metaworld import MetaWorldEnvConfig, make_metaworld_env
    from membot.evaluation.rollout import check_observation_size

    policy, _, _ = load_pretrained(sensor_policy)
    env = make_metaworld_env(MetaWorldEnvConfig(task="reach-v3"))
    with pytest.raises(ValueError, match=r"reads camera observation.images.corner2 at 16x16, but the reach-v3 env"):
        check_observation_size(policy, env, "ckpt", "reach-v3")
    env = make_metaworld_env(MetaWorldEnvConfig(task="reach-v3", cameras=["corner2"], image_size=SIZE))
    check_observation_size(policy, env, "ckpt", "reach-v3")  # the camera at its size: accepted


def test_the_sweep_runs_pixel_envs_with_camera_outages(pixels, sensor_policy, tmp_path):
    """Two settings of one pixel run share their checkpoints and keep their own cells below p = 1.0 (at p = 1.0, where
    nothing drops, one cell serves both); the camera-only setting drops the camera at p while the state stays, and
    its episodes differ from the whole-frame setting's."""
    import json

    import pandas as pd

    from membot.evaluation.sweep import EvalDropoutConfig, run_eval_dropout

    def run(setting: str) -> pd.DataFrame:
        cfg = EvalDropoutConfig(
            preset="small", tasks=["reach-v3"], methods=["membot_lstm_partial10"],
            obs_probs=[0.5, 1.0], seeds=[0], episodes=1, train_steps=2, batch_size=4, cameras=["corner2"],
            image_size=SIZE, camera_dropout=setting, dataset_repo_id="local/pix", dataset_root=str(pixels),
            work_dir=str(tmp_path / "work"), output_dir=str(tmp_path / setting), workers=1, num_envs=2,
            progress=False, policy_overrides={"image_channels": [8], "image_embedding_dim": 8})
        out = run_eval_dropout(cfg)
        meta = json.loads((out / "summary.json").read_text())
        assert meta["scale"]["cameras"] == ["corner2"] and meta["scale"]["camera_dropout"] == setting
        assert "Pixels: cameras ['corner2'] at 16x16" in (out / "table_absolute.md").read_text()
        assert not (out / "comparison_paper.md").exists()  # the paper's rows are state policies
        return pd.read_csv(out / "episodes.csv"), meta

    whole, _ = run("all")
    camera, meta = run("cameras")
    assert meta["reused_checkpoints"] == ["membot_lstm_partial10"] and meta["reused_cells"] == 1
    cells = [json.loads(line) for line in (tmp_path / "work" / "cells.jsonl").read_text().splitlines()]
    assert sorted((c["p"], c["camera_dropout"]) for c in cells) == [(0.5, "all"), (0.5, "cameras"), (1.0, "all")]
    half = camera[camera.p == 0.5]
    assert (half.available_fraction < 1).any() and (camera[camera.p == 1.0].available_fraction == 1).all()
    # the same masks (the camera's is the frame's), so the seen fraction agrees; what they hide differs
    merged = whole.merge(camera, on=["method", "task", "mode", "p", "seed", "episode"], suffixes=("_all", "_cam"))
    assert len(merged) == 2
    half = merged[merged.p == 0.5]
    np.testing.assert_array_equal(half.available_fraction_all, half.available_fraction_cam)
    assert (half.episode_return_all != half.episode_return_cam).all()
    full = merged[merged.p == 1.0]  # nothing drops: the same episode in both settings
    np.testing.assert_array_equal(full.episode_return_all, full.episode_return_cam)
    # why one p = 1.0 cell may serve both settings: with every frame seen, the two envs observe the same
    from membot.dropout import DropoutConfig
    from membot.envs.metaworld import MetaWorldEnvConfig, make_metaworld_env

    envs = [make_metaworld_env(MetaWorldEnvConfig(task="reach-v3", cameras=["corner2"], image_size=SIZE,
                                                  state="proprio", dropout_group=g, dropout=DropoutConfig("iid", 1.0)))
            for g in ("all", "cameras")]
    obs = [env.reset(options={"episode_index": 2})[0] for env in envs]
    for step in range(6):
        np.testing.assert_array_equal(obs[0]["agent_pos"], obs[1]["agent_pos"])
        np.testing.assert_array_equal(obs[0]["pixels"]["corner2"], obs[1]["pixels"]["corner2"])
        action = np.full(4, 0.3 * (-1) ** step, dtype=np.float32)
        obs = [env.step(action)[0] for env in envs]


@pytest.mark.slow  # lerobot-eval on state envs and the pixel sweep harness stay in make test
def test_lerobot_eval_runs_a_pixel_checkpoint_and_agrees_with_the_sweep_harness(sensor_policy, tmp_path):
    import json
    import subprocess
    import sys

    from membot.dropout import DropoutConfig
    from membot.evaluation.rollout import CheckpointPolicy, EnvCache, eval_options, run_episodes
    from membot.protocols import get_protocol

    out = tmp_path / "eval"
    lerobot_eval = str(Path(sys.executable).parent / "lerobot-eval")
    proc = subprocess.run(
        [lerobot_eval, f"--policy.path={sensor_policy}", "--env.type=membot_metaworld", "--env.task=reach-v3",
         "--env.cameras=[corner2]", f"--env.image_size={SIZE}", "--env.dropout.p=0.5", "--env.dropout_group=cameras",
         "--env.episode_length=30", "--eval.n_episodes=2", "--eval.batch_size=2", "--eval.use_async_envs=false",
         "--policy.device=cpu", f"--output_dir={out}"],
        capture_output=True, text=True, timeout=600,
        env={**__import__("os").environ, "MUJOCO_GL": "egl", "OMP_NUM_THREADS": "1"})  # one thread, as below
    assert proc.returncode == 0, proc.stderr[-3000:]
    per_task = json.loads((out / "eval_info.json").read_text())["per_task"][0]["metrics"]
    # the same two episodes (positions and camera masks of episodes 0 and 1) in the sweep's harness
    torch.set_num_threads(1)  # as lerobot-eval above and the sweep's cells: sums round alike
    policy = CheckpointPolicy.load(str(sensor_policy), "reach-v3")
    envs = EnvCache(30, cameras=["corner2"], image_size=SIZE, dropout_group="cameras").get("reach-v3", 2)
    ours = run_episodes(policy, envs, [0, 1], eval_options(get_protocol("standard"), 0, DropoutConfig("iid", 0.5)))
    np.testing.assert_allclose([r.episode_return for r in ours], per_task["sum_rewards"], rtol=1e-5)
    assert all(0 < r.available_fraction < 1 for r in ours)


def test_the_environment_state_is_a_training_only_reconstruction_target(tmp_path):
    """A proprioceptive pixel dataset keeps the whole frame as observation.environment_state; a policy told to
    reconstruct it scores its decoder on it (and nothing else), and acts without it."""
    from lerobot.utils.constants import OBS_ENV_STATE
    from lerobot_policy_membot import MembotConfig

    root = collect_metaworld(CollectMetaWorldConfig(tasks=["reach-v3"], episodes=2, cameras=["corner2"],
                                                    image_size=SIZE, state="proprio", repo_id="local/pp",
                                                    root=str(tmp_path / "pp"), workers=0, progress=False))
    with pytest.raises(ValueError, match="recon_target='image' must be one of"):
        MembotConfig(recon_target="image")
    common = ["--dataset.repo_id=local/pp", f"--dataset.root={root}", "--policy.type=membot", "--policy.device=cpu",
              "--policy.history=partial", "--policy.history_steps=4", "--policy.push_to_hub=false",
              "--policy.image_channels=[8]", "--policy.image_embedding_dim=8", "--policy.sensor_masks=true",
              "--steps=2", "--batch_size=4", "--save_freq=2", "--num_workers=0"]
    ckpt = membot_train([*common, "--policy.recon_target=environment_state", f"--output_dir={tmp_path / 'env'}"],
                        progress=False)
    policy, pre, _ = load_pretrained(ckpt)
    assert policy.recon_dim == 39 and policy.obs_dim == 8 and policy.config.recon_target == "environment_state"
    windows = EpisodeWindows(LeRobotDataset("local/pp", root=root),
                             {OBS_STATE: policy.config.observation_delta_indices,
                              ACTION: policy.config.action_delta_indices, CAM: policy.config.observation_delta_indices,
                              OBS_ENV_STATE: policy.config.observation_delta_indices})
    batch = pre(windows.sample(4, np.random.default_rng(0)))
    policy.eval()
    base = policy.bc_losses(batch)
    moved = policy.bc_losses({**batch, OBS_ENV_STATE: batch[OBS_ENV_STATE] + 1.0})
    assert moved["recon"].item() != base["recon"].item() and moved["bc_nll"].item() == base["bc_nll"].item()
    with pytest.raises(ValueError, match="needs 'observation.environment_state' in the training batch"):
        policy.bc_losses({k: v for k, v in batch.items() if k != OBS_ENV_STATE})
    # acting takes what an env gives: proprioception and the camera, never the environment state
    action = policy.select_action(pre({OBS_STATE: torch.randn(2, 8), CAM: torch.rand(2, 3, SIZE, SIZE),
                                       "task": ["reach-v3"] * 2}))
    assert action.shape == (2, 4)
    state_only = membot_train([*common, f"--output_dir={tmp_path / 'st'}"], progress=False)
    assert load_pretrained(state_only)[0].recon_dim == 8  # the default reconstructs the observed state


def test_online_finetuning_refuses_a_pixel_checkpoint_clearly(sensor_policy):
    from membot.envs.metaworld import MetaWorldEnvConfig, make_metaworld_env
    from membot.finetune.loop import _check_compatible

    policy, _, _ = load_pretrained(sensor_policy)
    with pytest.raises(ValueError, match=r"reads cameras \['observation.images.corner2'\]; online finetuning takes"):
        _check_compatible(policy, make_metaworld_env(MetaWorldEnvConfig(task="reach-v3")), "ckpt")
