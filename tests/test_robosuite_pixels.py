"""robosuite pixel envs: a converted camera dataset's cameras rendered at its size in evaluation, exactly as they
were recorded, with per-camera dropout, in the sweep and in lerobot-eval."""

import json
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pandas as pd
import pytest
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from membot.data.robomimic import ConvertRobomimicConfig, RecordRobomimicConfig, convert_robomimic, record_robomimic
from membot.dropout import GROUPS_INFO_KEY, DropoutConfig
from membot.envs.robosuite import RobosuiteLowDim, dataset_cameras, env_from_dataset, read_robomimic_meta
from membot.evaluation.sweep import EvalDropoutConfig, checkpoint_dir, run_eval_dropout

CAMERAS = ["agentview", "robot0_eye_in_hand"]
SIZE = 16
PROPRIO = ["robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos"]  # the cube is seen by the cameras only


@pytest.fixture(scope="module")
def pixel_lift(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("rs_pixels")
    record_robomimic(RecordRobomimicConfig(env_name="Lift", episodes=2, output=str(tmp / "lift.hdf5"), progress=False,
                                           valid_fraction=0.0, cameras=CAMERAS, image_size=SIZE))
    root = convert_robomimic(ConvertRobomimicConfig(file=str(tmp / "lift.hdf5"), root=str(tmp / "lift"),
                                                    repo_id="local/lift_pixels", obs_keys=PROPRIO, progress=False))
    return tmp / "lift.hdf5", root


def test_the_env_renders_the_datasets_cameras_exactly_as_recorded(pixel_lift):
    file, root = pixel_lift
    assert dataset_cameras(root) == (CAMERAS, SIZE)
    env = env_from_dataset(root, "Lift")
    space = env.observation_space
    assert space["agent_pos"].shape == (9,)
    assert {c: s.shape for c, s in space["pixels"].spaces.items()} == {c: (SIZE, SIZE, 3) for c in CAMERAS}
    ds = LeRobotDataset("local/lift_pixels", root=root)

    def stored(t: int, camera: str) -> np.ndarray:
        return (ds[t][f"observation.images.{camera}"] * 255).round().to(torch.uint8).permute(1, 2, 0).numpy()

    with h5py.File(file) as f:
        demo = f["data/demo_0"]
        obs = env.unwrapped.reset_to(demo["states"][0], demo.attrs["model_file"])
        actions = demo["actions"][()]
    np.testing.assert_allclose(obs["agent_pos"], ds[0]["observation.state"].numpy(), atol=1e-5)
    for camera in CAMERAS:  # the same state renders the recorded image, pixel for pixel
        np.testing.assert_array_equal(obs["pixels"][camera], stored(0, camera))
    for t in range(1, 11):  # replaying the demo's actions (a reset restores no controller state: nearly the same)
        obs, *_ = env.unwrapped.step(actions[t - 1])
        assert np.abs(obs["agent_pos"] - ds[t]["observation.state"].numpy()).max() < 0.02
        for camera in CAMERAS:
            assert np.abs(obs["pixels"][camera].astype(int) - stored(t, camera)).mean() < 3


def test_same_placement_same_images(pixel_lift):
    env = env_from_dataset(pixel_lift[1], "Lift", seed_base=5000)
    first, _ = env.reset(options={"episode_index": 3})
    env.step(np.zeros(7, dtype=np.float32))
    again, _ = env.reset(options={"episode_index": 3})
    for camera in CAMERAS:
        np.testing.assert_array_equal(first["pixels"][camera], again["pixels"][camera])
    other, _ = env.reset(options={"episode_index": 4})
    assert not np.array_equal(first["pixels"]["agentview"], other["pixels"]["agentview"])  # the cube moved


def test_each_camera_drops_on_its_own_mask_and_the_state_stays(pixel_lift):
    env = env_from_dataset(pixel_lift[1], "Lift", dropout_group="cameras", dropout=DropoutConfig("iid", 0.5),
                           mask_seed=7, horizon=40)
    obs, info = env.reset(options={"episode_index": 0})
    bits = {c: [] for c in CAMERAS}
    for _ in range(40):
        obs, _, _, _, info = env.step(np.zeros(7, dtype=np.float32))
        assert obs["agent_pos"].any()  # proprioception never drops
        for camera in CAMERAS:
            seen = bool(info[GROUPS_INFO_KEY][camera])
            bits[camera].append(seen)
            assert obs["pixels"][camera].any() == seen
    for camera in CAMERAS:
        assert 0.2 < np.mean(bits[camera]) < 0.8
    assert bits[CAMERAS[0]] != bits[CAMERAS[1]]


def test_bad_pixel_input_is_refused_naming_it(pixel_lift, tmp_path):
    file, root = pixel_lift
    with pytest.raises(ValueError, match=r"Lift has no camera\(s\) \['frontview_nope'\].*its cameras are .*agentview"):
        RobosuiteLowDim(read_robomimic_meta(root)["env_args"], PROPRIO, cameras=["frontview_nope"], image_size=SIZE)
    with pytest.raises(ValueError, match=r"Lift has no camera\(s\) \['frontview_nope'\]"):  # the recorder too
        record_robomimic(RecordRobomimicConfig(env_name="Lift", episodes=1, output=str(tmp_path / "bad.hdf5"),
                                               progress=False, cameras=["frontview_nope"], image_size=SIZE))
    assert not list(tmp_path.iterdir())  # nothing written
    state_root = convert_robomimic(ConvertRobomimicConfig(file=str(file), root=str(tmp_path / "state"),
                                                          image_keys=[], progress=False))
    with pytest.raises(ValueError, match="dropout group 'cameras': .* has no camera images"):
        env_from_dataset(state_root, "Lift", dropout_group="cameras")
    common = dict(preset="small", robomimic={"Lift": str(root)}, work_dir=str(tmp_path / "w"), progress=False)
    with pytest.raises(ValueError, match=r"robosuite_dropout='object' drops part of the state; .* has cameras"):
        EvalDropoutConfig(**common, robosuite_dropout="object")
    with pytest.raises(ValueError, match="method 'expert' reads poses from the state"):
        EvalDropoutConfig(**common, methods=["expert"])
    with pytest.raises(ValueError, match="robosuite_dropout='cameras': robomimic.Lift .* has no camera images"):
        EvalDropoutConfig(**{**common, "robomimic": {"Lift": str(state_root)}}, robosuite_dropout="cameras")


def test_the_sweep_and_lerobot_eval_run_pixel_policies_in_the_same_episodes(pixel_lift, tmp_path):
    from lerobot_env_membot import MembotRobosuiteEnv

    root = pixel_lift[1]
    cfg = EvalDropoutConfig(
        preset="small", methods=["membot_lstm_partial10"], robomimic={"Lift": str(root)}, modes=["iid"],
        obs_probs=[0.0, 0.5, 1.0], seeds=[0], episodes=2, train_steps=3, batch_size=4, workers=1, num_envs=2,
        robosuite_horizon=10, robosuite_dropout="cameras", policy_overrides={"image_channels": [8, 8]},
        output_dir=str(tmp_path / "out"), work_dir=str(tmp_path / "work"), progress=False)
    out = run_eval_dropout(cfg)
    ckpt = checkpoint_dir(cfg, "membot_lstm_partial10", "Lift")
    config = json.loads((ckpt / "config.json").read_text())
    assert config["sensor_masks"] and set(config["input_features"]) == {
        "observation.state", *(f"observation.images.{c}" for c in CAMERAS)}
    episodes = pd.read_csv(out / "episodes.csv")
    assert len(episodes) == 6 and (episodes["length"] <= 10).all()
    seen = episodes.groupby("p")["available_fraction"].mean()  # the camera's share of frames; the state never drops
    assert seen.loc[0.0] == 0.0 and 0.0 < seen.loc[0.5] < 1.0 and seen.loc[1.0] == 1.0
    assert "Pixels (robosuite): Lift cameras ['agentview', 'robot0_eye_in_hand'] at 16x16" in (
        out / "table_intervals.md").read_text()

    env_cfg = MembotRobosuiteEnv(dataset=str(root), dropout_group="cameras")
    assert env_cfg.features[f"pixels/{CAMERAS[0]}"].shape == (SIZE, SIZE, 3)
    assert env_cfg.features_map[f"pixels/{CAMERAS[1]}"] == f"observation.images.{CAMERAS[1]}"
    proc = subprocess.run(
        [str(Path(sys.executable).with_name("lerobot-eval")), f"--policy.path={ckpt}", "--env.type=membot_robosuite",
         f"--env.dataset={root}", "--env.dropout.p=0.5", "--env.dropout_group=cameras", "--env.episode_length=10",
         "--eval.n_episodes=2", "--eval.batch_size=2", "--eval.use_async_envs=false", "--policy.device=cpu",
         f"--output_dir={tmp_path / 'eval'}"],
        capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    metrics = json.loads((tmp_path / "eval" / "eval_info.json").read_text())["per_task"][0]["metrics"]
    sweep = episodes[episodes["p"] == 0.5].sort_values("episode")
    np.testing.assert_allclose(sweep["episode_return"], metrics["sum_rewards"], rtol=1e-5)
    assert list(sweep["success"]) == metrics["successes"]
