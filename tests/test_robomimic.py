"""robomimic HDF5 -> LeRobot: scripted robosuite demos in robomimic's schema, exact conversion, the env
rebuilt from the dataset alone, replay, key layouts of the other tasks, and every bad-input case."""

import json
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from membot.data.robomimic import (
    ConvertRobomimicConfig,
    DownloadRobomimicConfig,
    RecordRobomimicConfig,
    RobomimicFormatError,
    convert_robomimic,
    download_robomimic,
    record_robomimic,
)
from membot.envs.robosuite import read_robomimic_meta
from membot.rotations import replace_quaternions

MEMBOT = str(Path(sys.executable).with_name("membot"))


@pytest.fixture(scope="module")
def lift_file(tmp_path_factory):
    out = tmp_path_factory.mktemp("rm") / "lift.hdf5"
    stats = record_robomimic(RecordRobomimicConfig(env_name="Lift", episodes=3, output=str(out), progress=False,
                                                   valid_fraction=0.34))
    assert stats["success_rate"] == 1.0  # the scripted expert lifts the cube
    return out


def table(root):
    return LeRobotDataset("local/x", root=root, video_backend="pyav").hf_dataset.with_format("numpy")


def test_recorded_file_has_robomimics_schema(lift_file):
    with h5py.File(lift_file) as f:
        data = f["data"]
        env_args = json.loads(data.attrs["env_args"])
        assert env_args["env_name"] == "Lift" and "controller_configs" in env_args["env_kwargs"]
        demos = sorted(data)
        assert demos == ["demo_0", "demo_1", "demo_2"]
        assert data.attrs["total"] == sum(data[d].attrs["num_samples"] for d in demos)
        d = data["demo_0"]
        n = d.attrs["num_samples"]
        assert "<mujoco" in d.attrs["model_file"]
        assert d["actions"].shape == (n, 7) and d["states"].shape[0] == n and d["rewards"].shape == (n,)
        assert d["dones"][-1] == 1 and d["rewards"][-1] == 1.0
        for key in ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object"):
            assert d["obs"][key].shape[0] == n and d["next_obs"][key].shape[0] == n
        np.testing.assert_array_equal(d["obs"]["object"][1:], d["next_obs"]["object"][:-1])
        assert [x.decode() for x in f["mask/valid"][()]] == ["demo_2"]
        assert [x.decode() for x in f["mask/train"][()]] == ["demo_0", "demo_1"]


def test_recording_in_two_processes_writes_the_same_file(lift_file, tmp_path):
    out = tmp_path / "lift_2.hdf5"
    record_robomimic(RecordRobomimicConfig(env_name="Lift", episodes=3, output=str(out), progress=False,
                                           valid_fraction=0.34, workers=2))

    def contents(path):
        items = {}
        with h5py.File(path) as f:
            f.visititems(lambda name, x: items.__setitem__(name, x[()] if isinstance(x, h5py.Dataset) else None))
            for name in ("data", *(f"data/{d}" for d in f["data"])):
                items[f"{name}@attrs"] = dict(f[name].attrs)
        return items

    one, two = contents(lift_file), contents(out)
    assert one.keys() == two.keys() and len(one) > 20
    for key, value in one.items():
        if isinstance(value, np.ndarray):
            np.testing.assert_array_equal(two[key], value, err_msg=key)
        else:
            assert two[key] == value, key
    with pytest.raises(ValueError, match="workers=0"):
        record_robomimic(RecordRobomimicConfig(env_name="Lift", episodes=1, output=str(tmp_path / "x.hdf5"),
                                               progress=False, workers=0))
    assert not (tmp_path / "x.hdf5").exists()


def test_noisy_recording_labels_the_experts_clean_command(lift_file, tmp_path):
    """DART-style demos: the env runs the command plus noise, so the path leaves the noiseless one, while every
    recorded action is still the expert's own command at the recorded state (Lift's approach: 10 x the error)."""
    out = tmp_path / "noisy.hdf5"
    record_robomimic(RecordRobomimicConfig(env_name="Lift", episodes=1, output=str(out), progress=False,
                                           max_steps=4, keep_failures=True, action_noise=0.1))
    with h5py.File(out) as f, h5py.File(lift_file) as clean:
        assert f["data"].attrs["action_noise"] == 0.1
        d, c = f["data/demo_0"], clean["data/demo_0"]
        eef, cube, actions = d["obs/robot0_eef_pos"][()], d["obs/object"][:, :3], d["actions"][()]
        np.testing.assert_allclose(actions[:, :3], np.clip((cube + [0, 0, 0.10] - eef) * 10.0, -1, 1), atol=1e-5)
        np.testing.assert_array_equal(actions[:, 3:], np.tile([0, 0, 0, -1.0], (4, 1)))  # no tilt, turn, or grip
        np.testing.assert_array_equal(d["obs/robot0_eef_pos"][0], c["obs/robot0_eef_pos"][0])  # same start
        assert np.abs(d["next_obs/robot0_eef_pos"][()] - c["next_obs/robot0_eef_pos"][:4]).max() > 1e-3
    # the converted dataset says its demos were recorded with noise
    root = convert_robomimic(ConvertRobomimicConfig(file=str(out), root=str(tmp_path / "ds"), progress=False))
    assert read_robomimic_meta(root)["action_noise"] == 0.1
    with pytest.raises(ValueError, match="action_noise=1.5"):
        record_robomimic(RecordRobomimicConfig(env_name="Lift", episodes=1, output=str(tmp_path / "x.hdf5"),
                                               progress=False, action_noise=1.5))
    assert not (tmp_path / "x.hdf5").exists()


def test_conversion_is_exact_and_keeps_env_args(lift_file, tmp_path):
    root = convert_robomimic(ConvertRobomimicConfig(file=str(lift_file), root=str(tmp_path / "ds"), progress=False))
    t = table(root)
    state, action, ep = (np.asarray(t[k]) for k in ("observation.state", "action", "episode_index"))
    with h5py.File(lift_file) as f:
        for e, name in enumerate(["demo_0", "demo_1", "demo_2"]):
            d = f["data"][name]
            want = np.concatenate([d["obs"][k][()] for k in ("robot0_eef_pos", "robot0_eef_quat",
                                                               "robot0_gripper_qpos", "object")], axis=1)
            np.testing.assert_array_equal(state[ep == e], want.astype(np.float32))
            np.testing.assert_array_equal(action[ep == e], d["actions"][()].astype(np.float32))
            np.testing.assert_array_equal(np.asarray(t["next.reward"])[ep == e].ravel(),
                                          d["rewards"][()].astype(np.float32))
            np.testing.assert_array_equal(np.asarray(t["next.done"])[ep == e].ravel(), d["dones"][()] > 0)
        meta = read_robomimic_meta(root)
        assert meta["env_args"] == json.loads(f["data"].attrs["env_args"])
        assert meta["model_files"]["1"] == f["data/demo_1"].attrs["model_file"]
        assert meta["action_noise"] == 0.0  # recorded without noise
    assert state.shape[1] == 19 and set(np.asarray(t["task_index"])) == {0}
    assert meta["layout"][-1] == {"key": "object", "start": 9, "end": 19}
    # a filter key selects episodes
    valid = convert_robomimic(ConvertRobomimicConfig(file=str(lift_file), root=str(tmp_path / "valid"),
                                                     filter_key="valid", progress=False))
    assert read_robomimic_meta(valid)["demos"] == ["demo_2"]
    np.testing.assert_array_equal(np.asarray(table(valid)["observation.state"]), state[ep == 2])


def test_env_rebuilt_from_the_dataset_replays_its_demo(lift_file, tmp_path):
    from membot.dropout import DropoutConfig
    from membot.envs.robosuite import env_from_dataset

    root = convert_robomimic(ConvertRobomimicConfig(file=str(lift_file), root=str(tmp_path / "ds"), progress=False))
    env = env_from_dataset(root, dropout=DropoutConfig("iid", 0.5))
    t = table(root)
    assert env.observation_space.shape == (np.asarray(t["observation.state"]).shape[1],)
    inner = env.unwrapped
    ep = np.asarray(t["episode_index"]) == 1
    recorded = np.asarray(t["observation.state"])[ep]
    with h5py.File(lift_file) as f:
        d = f["data/demo_1"]
        first = inner.reset_to(d["states"][0], d.attrs["model_file"])
        np.testing.assert_allclose(first, recorded[0], atol=1e-5)
        worst = 0.0
        for k, a in enumerate(d["actions"][()]):
            obs, _, terminated, _, info = inner.step(a)
            if k + 1 < len(recorded):
                worst = max(worst, float(np.abs(obs - recorded[k + 1]).max()))
    assert worst < 0.02 and info["success"] and terminated
    # through the dropout wrapper, outages zero the whole vector
    obs, info = env.reset(options={"episode_index": 0})
    seen = [info["obs_available"]]
    for _ in range(20):
        obs, *_, info = env.step(np.zeros(7, dtype=np.float32))
        seen.append(info["obs_available"])
        assert info["obs_available"] or not obs.any()
    assert 0 < sum(seen) < len(seen)
    env.close()


LAYOUTS = {  # env, low-dim obs dims in the file, action dim, expected state dim
    "NutAssemblySquare": ({"robot0_eef_pos": 3, "robot0_eef_quat": 4, "robot0_gripper_qpos": 2, "object": 14}, 7, 23),
    "ToolHang": ({"robot0_eef_pos": 3, "robot0_eef_quat": 4, "robot0_gripper_qpos": 2, "object": 44}, 7, 53),
    "TwoArmTransport": ({"robot0_eef_pos": 3, "robot0_eef_quat": 4, "robot0_gripper_qpos": 2, "robot1_eef_pos": 3,
                         "robot1_eef_quat": 4, "robot1_gripper_qpos": 2, "object": 41}, 14, 59),
}


def synthetic_file(path: Path, env_name: str, dims: dict, action_dim: int, demos: int = 2, steps: int = 5,
                   **corrupt) -> Path:
    rng = np.random.default_rng(0)
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["env_args"] = json.dumps({"env_name": env_name, "type": 1, "env_kwargs": {}})
        for i in range(demos):
            g = data.create_group(f"demo_{i}")
            g.create_dataset("actions", data=rng.uniform(-1, 1, (steps, action_dim)))
            g.create_dataset("rewards", data=np.zeros(steps))
            g.create_dataset("dones", data=np.zeros(steps, dtype=np.int64))
            obs = g.create_group("obs")
            for k, d in dims.items():
                obs.create_dataset(k, data=rng.normal(size=(steps, d)))
            obs.create_dataset("robot0_joint_pos", data=rng.normal(size=(steps, 7)))  # extra keys are ignored
        data.attrs["total"] = demos * steps
    if corrupt:
        with h5py.File(path, "a") as f:
            for where, value in corrupt.items():
                target = where.replace("__", "/")
                if value is None:
                    del f[target]
                else:
                    del f[target]
                    f.create_dataset(target, data=value)
    return path


@pytest.mark.parametrize("env_name", list(LAYOUTS))
def test_key_layouts_of_square_toolhang_transport(env_name, tmp_path):
    dims, action_dim, state_dim = LAYOUTS[env_name]
    path = synthetic_file(tmp_path / "f.hdf5", env_name, dims, action_dim)
    root = convert_robomimic(ConvertRobomimicConfig(file=str(path), root=str(tmp_path / "ds"), progress=False))
    meta = read_robomimic_meta(root)
    assert [x["key"] for x in meta["layout"]] == list(dims)  # robomimic's default order, robot1_* for two arms
    t = table(root)
    assert np.asarray(t["observation.state"]).shape == (10, state_dim)
    assert np.asarray(t["action"]).shape == (10, action_dim)
    with h5py.File(path) as f:
        np.testing.assert_array_equal(np.asarray(t["observation.state"])[:5],
                                      np.concatenate([f["data/demo_0/obs"][k][()] for k in dims], 1).astype(np.float32))


@pytest.mark.parametrize("env_name, robots, config, state_dim, action_dim", [
    ("PickPlaceCan", ["Panda"], None, 23, 7),
    ("NutAssemblySquare", ["Panda"], None, 23, 7),
    ("ToolHang", ["Panda"], None, 53, 7),
    ("TwoArmTransport", ["Panda", "Panda"], "opposed", 59, 14),
])
def test_robosuite_envs_give_the_converters_layout(env_name, robots, config, state_dim, action_dim):
    from membot.data.robomimic import default_obs_keys
    from membot.envs.robosuite import RobosuiteLowDim

    kwargs = {"robots": robots, "controller_configs": {"type": "OSC_POSE", "input_max": 1, "input_min": -1,
                                                       "output_max": [0.05] * 3 + [0.5] * 3,
                                                       "output_min": [-0.05] * 3 + [-0.5] * 3, "kp": 150,
                                                       "damping_ratio": 1, "impedance_mode": "fixed",
                                                       "control_delta": True, "interpolation": None,
                                                       "uncouple_pos_ori": True}}  # a v1.4-era flat config
    if config:
        kwargs["env_configuration"] = config
    keys = default_obs_keys({"robot1_eef_pos"} if len(robots) == 2 else set())
    env = RobosuiteLowDim({"env_name": env_name, "env_kwargs": kwargs}, keys)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (state_dim,) and env.action_space.shape == (action_dim,)
    env.close()


def test_image_keys_become_lerobot_image_features(tmp_path):
    dims = {"robot0_eef_pos": 3, "robot0_eef_quat": 4, "robot0_gripper_qpos": 2, "object": 10}
    path = synthetic_file(tmp_path / "img.hdf5", "Lift", dims, 7)
    frames = np.random.default_rng(1).integers(0, 256, (2, 5, 12, 16, 3), dtype=np.uint8)
    with h5py.File(path, "a") as f:
        for i in range(2):
            f[f"data/demo_{i}/obs"].create_dataset("agentview_image", data=frames[i])
    root = convert_robomimic(ConvertRobomimicConfig(file=str(path), root=str(tmp_path / "ds"), progress=False))
    assert read_robomimic_meta(root)["image_keys"] == ["agentview_image"]
    ds = LeRobotDataset("local/x", root=root, video_backend="pyav")
    assert ds.meta.features["observation.images.agentview"]["shape"] == (12, 16, 3)
    item = ds[6]  # episode 1, frame 1; LeRobot returns images as float CHW in [0, 1]
    got = (item["observation.images.agentview"].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
    np.testing.assert_array_equal(got, frames[1, 1])


BAD = {
    "not_hdf5": ("not an HDF5 file", None),
    "no_data": ("no 'data' group", None),
    "missing_key": ("data/demo_0/obs has no key 'object'", {"data__demo_0__obs__object": None}),
    "length": ("data/demo_1/rewards has 4 steps, actions have 5", {"data__demo_1__rewards": np.zeros(4)}),
    "nan": ("data/demo_0/obs/object holds NaN", {"data__demo_0__obs__object": np.full((5, 10), np.nan)}),
    "range": ("data/demo_1/actions leave [-1, 1]", {"data__demo_1__actions": np.full((5, 7), 1.5)}),
    "dtype": ("data/demo_0/actions has dtype int64", {"data__demo_0__actions": np.zeros((5, 7), dtype=np.int64)}),
    "empty": ("data/demo_0 is empty", {"data__demo_0__actions": np.zeros((0, 7))}),
    "filter": ("no filter key mask/valid", None),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_input_names_file_demo_and_key_and_writes_nothing(case, tmp_path, membot_cli):
    match, corrupt = BAD[case]
    path = tmp_path / "bad.hdf5"
    dims = {"robot0_eef_pos": 3, "robot0_eef_quat": 4, "robot0_gripper_qpos": 2, "object": 10}
    if case == "not_hdf5":
        path.write_text("this is not hdf5")
    elif case == "no_data":
        with h5py.File(path, "w") as f:
            f.create_group("something_else")
    else:
        synthetic_file(path, "Lift", dims, 7, **(corrupt or {}))
    args = ["convert", "robomimic", str(path), f"--root={tmp_path / 'out'}", "--progress=false"]
    if case == "filter":
        args.append("--filter_key=valid")
    code, stderr = membot_cli(args, executable=case == "not_hdf5")  # the executable once, the rest in-process
    assert code == 2, stderr
    assert match in stderr and str(path) in stderr, stderr
    assert not (tmp_path / "out").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["bad.hdf5"]  # no staging folder left either


def test_download_is_real_code_and_offline_says_so(tmp_path):
    with pytest.raises(FileNotFoundError, match="offline|unreachable"):
        download_robomimic(DownloadRobomimicConfig(task="lift", output_dir=str(tmp_path)))
    with pytest.raises(ValueError, match="must be one of"):
        download_robomimic(DownloadRobomimicConfig(task="kitchen"))
    assert RobomimicFormatError.__mro__[1] is ValueError


@pytest.mark.slow  # deterministic robosuite evaluation in one process stays in make test (test_eval_dropout_robosuite)
def test_seeded_robosuite_episodes_repeat_in_a_new_process():
    """Placements (and Lift's cube size) come from robosuite's own generator: seeded, an episode is the same in
    every process, and episodes differ from each other."""
    code = ("from membot.envs.robosuite import RobosuiteLowDim; import numpy as np; "
            "env = RobosuiteLowDim({'env_name': 'Lift', 'env_kwargs': {}}, ['object'], seed_base=1000); "
            "print([env.reset(options={'episode_index': k})[0][:3].round(6).tolist() for k in (0, 1)])")
    runs = [subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
            .splitlines()[-1] for _ in range(2)]
    assert runs[0] == runs[1]
    first, second = json.loads(runs[0])
    assert first != second


def test_the_scripted_square_expert_puts_the_nut_on_its_peg(tmp_path):
    """NutAssemblySquare's expert (grasp the handle, turn the nut to a quarter turn that fits, lower it onto the
    square peg, let go) succeeds on the first seeded placements and writes them as demos; make bench-robomimic
    measures its rate over 50."""
    stats = record_robomimic(RecordRobomimicConfig(env_name="NutAssemblySquare", episodes=2,
                                                   output=str(tmp_path / "sq.hdf5"), progress=False,
                                                   valid_fraction=0.0))
    assert stats["success_rate"] == 1.0 and stats["demos_written"] == 2
    with h5py.File(tmp_path / "sq.hdf5") as f:
        assert json.loads(f["data"].attrs["env_args"])["env_name"] == "NutAssemblySquare"
        assert f["data/demo_0/actions"].shape[1] == 7 and np.abs(f["data/demo_0/actions"][:, 5]).max() > 0.1  # turns
    # converted with rotations=matrix: its three quaternions (hand, nut-to-hand, nut) as matrix columns, in place
    quat = convert_robomimic(ConvertRobomimicConfig(file=str(tmp_path / "sq.hdf5"), root=str(tmp_path / "q"),
                                                    progress=False))
    root = convert_robomimic(ConvertRobomimicConfig(file=str(tmp_path / "sq.hdf5"), root=str(tmp_path / "m"),
                                                    progress=False, rotations="matrix"))
    meta = read_robomimic_meta(root)
    assert meta["rotations"] == "matrix" and meta["quaternion_starts"] == [3, 12, 19]
    assert meta["layout"][-1] == {"key": "object", "start": 11, "end": 29}
    raw, mat = np.asarray(table(quat)["observation.state"]), np.asarray(table(root)["observation.state"])
    np.testing.assert_allclose(mat, replace_quaternions(raw, [3, 12, 19]), atol=1e-6)
    # robosuite keeps the nut-to-hand quaternion's w >= 0 and the turn is near a half turn (w near 0), so its other
    # entries change sign with w's; the matrix columns move smoothly (after each demo's first frame, where
    # robosuite's relative sensors read zeros in both)
    assert (raw[1:, 15] >= 0).all() and not mat[0, 11:20].any()
    ep, step = np.asarray(table(root)["episode_index"]), np.asarray(table(root)["frame_index"])
    same = (ep[1:] == ep[:-1]) & (step[:-1] > 0)
    assert np.abs(np.diff(mat[:, 14:20], axis=0))[same].max() < 0.5
    # the env rebuilt from each dataset writes its vector: the matrix env's is the quaternion env's converted
    from membot.envs.robosuite import env_from_dataset

    env, quat_env = env_from_dataset(root), env_from_dataset(quat)
    assert env.observation_space.shape == (29,) and quat_env.observation_space.shape == (23,)
    with h5py.File(tmp_path / "sq.hdf5") as f:
        d = f["data/demo_0"]
        for k in (0, 40):
            seen = env.unwrapped.reset_to(d["states"][k], d.attrs["model_file"])
            q = quat_env.unwrapped.reset_to(d["states"][k], d.attrs["model_file"])
            np.testing.assert_allclose(seen, replace_quaternions(q, [3, 12, 19]), atol=1e-6)
        # the sweep's observed expert reads the nut's turn from either frame, and acts the same on both
        from membot.evaluation.rollout import RobosuiteExpertPolicy

        actions = {}
        for name, e in (("quat", quat_env), ("matrix", env)):
            frame = e.unwrapped.reset_to(d["states"][40], d.attrs["model_file"])
            expert = RobosuiteExpertPolicy("NutAssemblySquare", [e])
            expert.reset()
            assert expert.experts[0].quat_as_matrix == (name == "matrix")
            actions[name] = expert.act(frame[None])
    np.testing.assert_allclose(actions["matrix"], actions["quat"], atol=1e-6)
    assert np.abs(actions["quat"]).max() > 0.01
    quat_env.close()
    env.close()


def test_rotations_option_finds_lifts_quaternions_and_refuses_bad_settings(lift_file, tmp_path):
    root = convert_robomimic(ConvertRobomimicConfig(file=str(lift_file), root=str(tmp_path / "m"), progress=False,
                                                    rotations="matrix"))
    meta = read_robomimic_meta(root)  # the hand's quaternion, and the cube's inside the object key
    assert meta["quaternion_starts"] == [3, 12] and np.asarray(table(root)["observation.state"]).shape[1] == 23
    with pytest.raises(ValueError, match="rotations='euler' must be one of"):
        convert_robomimic(ConvertRobomimicConfig(file=str(lift_file), root=str(tmp_path / "a"), progress=False,
                                                 rotations="euler"))
    with pytest.raises(RobomimicFormatError, match=r"keys \['robot0_eef_pos'\] hold no quaternions"):
        convert_robomimic(ConvertRobomimicConfig(file=str(lift_file), root=str(tmp_path / "b"), progress=False,
                                                 obs_keys=["robot0_eef_pos"], rotations="matrix"))
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
