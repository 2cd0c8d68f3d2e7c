"""eval-dropout on robosuite tasks: trained per converted robomimic dataset, evaluated in the env rebuilt from its
env_args on seeded placements, deterministic, and bad input refused before anything is written."""

import json
import shutil

import pandas as pd
import pytest

from membot.data.robomimic import ConvertRobomimicConfig, RecordRobomimicConfig, convert_robomimic, record_robomimic
from membot.evaluation.sweep import EvalDropoutConfig, checkpoint_dir, run_eval_dropout


@pytest.fixture(scope="module")
def lift_root(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("rs")
    record_robomimic(RecordRobomimicConfig(env_name="Lift", episodes=2, output=str(tmp / "lift.hdf5"), progress=False,
                                           valid_fraction=0.0))
    return convert_robomimic(ConvertRobomimicConfig(file=str(tmp / "lift.hdf5"), root=str(tmp / "lift"),
                                                    repo_id="local/lift", progress=False))


def sweep(lift_root, tmp_path, name: str, methods=("membot_lstm_partial10", "memoryless"), **kw) -> EvalDropoutConfig:
    return EvalDropoutConfig(
        preset="small", methods=list(methods), robomimic={"Lift": str(lift_root)},
        modes=["iid"], obs_probs=[0.5, 1.0], seeds=[0], episodes=2, train_steps=4, batch_size=8, workers=1,
        num_envs=2, robosuite_horizon=12, output_dir=str(tmp_path / name / "out"),
        work_dir=str(tmp_path / name / "work"), progress=False, **kw)


def test_robosuite_tasks_train_per_dataset_and_evaluate_deterministically(lift_root, tmp_path):
    cfg = sweep(lift_root, tmp_path, "a")
    assert cfg.tasks == ["Lift"] and cfg.metaworld_tasks == []
    out = run_eval_dropout(cfg)
    episodes = pd.read_csv(out / "episodes.csv")
    assert len(episodes) == 2 * 2 * 2 and set(episodes["task"]) == {"Lift"}
    assert (episodes["length"] <= 12).all()
    seen = episodes.groupby("p")["available_fraction"].mean()
    assert seen.loc[1.0] == 1.0 and 0.2 < seen.loc[0.5] < 0.8  # the mask reached the robosuite env
    for method in cfg.methods:
        config = json.loads((checkpoint_dir(cfg, method, "Lift") / "config.json").read_text())
        assert config["task_names"] == ["Lift"] and config["input_features"]["observation.state"]["shape"] == [19]
        assert config["bc_likelihood"] == "bounded_mean"  # the gripper sits at +-1 in robomimic data
    assert "Lift" in (out / "table_intervals.md").read_text()
    again = run_eval_dropout(sweep(lift_root, tmp_path, "b"))  # a fresh work dir: retrained, re-evaluated
    pd.testing.assert_frame_equal(episodes, pd.read_csv(again / "episodes.csv"))


def test_bad_robosuite_input_is_refused_naming_it(lift_root, tmp_path):
    with pytest.raises(ValueError, match="'Lift' looks like a robosuite env: name its dataset with --robomimic"):
        EvalDropoutConfig(tasks=["Lift"], output_dir=str(tmp_path / "o"))
    with pytest.raises(FileNotFoundError, match="robomimic.json not found"):
        EvalDropoutConfig(robomimic={"Lift": str(tmp_path / "nowhere")}, output_dir=str(tmp_path / "o"))
    broken = tmp_path / "broken"
    shutil.copytree(lift_root, broken)
    meta = json.loads((broken / "meta" / "robomimic.json").read_text())
    (broken / "meta" / "robomimic.json").write_text(json.dumps({**meta, "env_args": {}}))
    with pytest.raises(ValueError, match="has no env_args.env_name"):
        EvalDropoutConfig(robomimic={"Lift": str(broken)}, output_dir=str(tmp_path / "o"))
    meta["env_args"]["env_name"] = "Juggle"
    (broken / "meta" / "robomimic.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="robosuite has no env 'Juggle'"):
        EvalDropoutConfig(robomimic={"Juggle": str(broken)}, output_dir=str(tmp_path / "o"))
    with pytest.raises(ValueError, match="robomimic.PickPlaceCan points at .*, a dataset of 'Lift'"):
        EvalDropoutConfig(robomimic={"PickPlaceCan": str(lift_root)}, output_dir=str(tmp_path / "o"))
    assert not (tmp_path / "o").exists()


def test_a_checkpoint_of_another_observation_layout_is_refused(lift_root, small_dataset, tmp_path):
    from lerobot_policy_membot import MembotConfig

    from membot.evaluation.rollout import RobosuiteEnvCache, check_observation_size
    from membot.training.pretrain import PretrainConfig, pretrain

    cfg_ds, root = small_dataset
    ckpt = pretrain(PretrainConfig(repo_id=cfg_ds.repo_id, root=str(root), output_dir=str(tmp_path / "mw"),
                                   policy=MembotConfig(history="partial", history_steps=2), steps=1, batch_size=2,
                                   progress=False))
    from membot.checkpoints import load_pretrained

    env = RobosuiteEnvCache({"Lift": str(lift_root)}, horizon=5).get("Lift", 1)[0]
    assert env.observation_space.shape == (19,)  # the dataset's layout
    with pytest.raises(ValueError, match=r"takes observation.state of shape \(39,\), but the Lift env gives \(19,\)"):
        check_observation_size(load_pretrained(ckpt)[0], env, str(ckpt), "Lift")


def test_the_harness_with_the_scripted_lift_expert(lift_root, tmp_path):
    """The expert reads its positions from the frame it is given: it lifts the cube with every frame and fails when
    half of them are zeros, so the sweep's robosuite path delivers the masks it claims to."""
    cfg = EvalDropoutConfig(preset="small", methods=["expert"], robomimic={"Lift": str(lift_root)}, modes=["iid"],
                            obs_probs=[0.5, 1.0], seeds=[0], episodes=10, workers=2, num_envs=5, robosuite_horizon=150,
                            output_dir=str(tmp_path / "out"), work_dir=str(tmp_path / "work"), progress=False)
    success = pd.read_csv(run_eval_dropout(cfg) / "episodes.csv").groupby("p")["success"].mean()
    assert success.loc[1.0] >= 0.9
    assert success.loc[0.5] <= success.loc[1.0] - 0.5


def test_lerobot_eval_on_robosuite_gives_the_sweeps_episodes(lift_root, tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    import numpy as np
    from lerobot_env_membot import MembotRobosuiteEnv
    from lerobot_policy_membot import MembotConfig

    from membot.dropout import DropoutConfig
    from membot.evaluation.rollout import CheckpointPolicy, RobosuiteEnvCache, eval_options, run_episodes
    from membot.protocols import get_protocol
    from membot.training.pretrain import PretrainConfig, pretrain

    ckpt = pretrain(PretrainConfig(repo_id="local/lift", root=str(lift_root), output_dir=str(tmp_path / "train"),
                                   policy=MembotConfig(observer="gru", history="partial", history_steps=4,
                                                       bc_likelihood="bounded_mean", head_init_scale=0.01),
                                   steps=4, batch_size=4, save_freq=4, progress=False))
    assert MembotRobosuiteEnv(dataset=str(lift_root)).features["agent_pos"].shape == (19,)
    with pytest.raises(ValueError, match="--env.task='PickPlaceCan' but .* holds 'Lift'"):
        MembotRobosuiteEnv(dataset=str(lift_root), task="PickPlaceCan")
    out = tmp_path / "eval"
    proc = subprocess.run(
        [str(Path(sys.executable).with_name("lerobot-eval")), f"--policy.path={ckpt}", "--env.type=membot_robosuite",
         f"--env.dataset={lift_root}", "--env.dropout.p=0.5", "--env.episode_length=12", "--eval.n_episodes=2",
         "--eval.batch_size=2", "--eval.use_async_envs=false", "--policy.device=cpu", f"--output_dir={out}"],
        capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    metrics = json.loads((out / "eval_info.json").read_text())["per_task"][0]["metrics"]
    policy = CheckpointPolicy.load(str(ckpt), "Lift")
    envs = RobosuiteEnvCache({"Lift": str(lift_root)}, horizon=12).get("Lift", 2)
    ours = run_episodes(policy, envs, [0, 1], eval_options(get_protocol("standard"), 0, DropoutConfig("iid", 0.5),
                                                           robosuite=True))
    np.testing.assert_allclose([r.episode_return for r in ours], metrics["sum_rewards"], rtol=1e-5)
    assert [r.success for r in ours] == metrics["successes"]


FLAT_OSC = {"type": "OSC_POSE", "input_max": 1, "input_min": -1, "output_max": [0.05] * 3 + [0.5] * 3,
            "output_min": [-0.05] * 3 + [-0.5] * 3, "kp": 150, "damping_ratio": 1, "impedance_mode": "fixed",
            "control_delta": True, "interpolation": None, "uncouple_pos_ori": True}  # as robomimic v1.4 files have


@pytest.mark.parametrize("env_name, robots, configuration", [
    ("ToolHang", ["Panda"], None), ("TwoArmTransport", ["Panda", "Panda"], "opposed")])
def test_the_sweep_runs_unchanged_on_the_hub_only_tasks(env_name, robots, configuration, tmp_path):
    """Tool Hang and Transport files come only from the Hub: a short synthetic file with their layouts and env_args
    trains and evaluates through the same sweep."""
    import h5py
    from test_robomimic import LAYOUTS, synthetic_file

    dims, action_dim, state_dim = LAYOUTS[env_name]
    path = synthetic_file(tmp_path / "f.hdf5", env_name, dims, action_dim, steps=6)
    env_kwargs = {"robots": robots, "controller_configs": FLAT_OSC,
                  **({"env_configuration": configuration} if configuration else {})}
    with h5py.File(path, "a") as f:
        f["data"].attrs["env_args"] = json.dumps({"env_name": env_name, "type": 1, "env_kwargs": env_kwargs})
    root = convert_robomimic(ConvertRobomimicConfig(file=str(path), root=str(tmp_path / "ds"), progress=False))
    cfg = EvalDropoutConfig(preset="small", methods=["memoryless"], robomimic={env_name: str(root)}, modes=["iid"],
                            obs_probs=[0.5, 1.0], seeds=[0], episodes=1, train_steps=2, batch_size=4, workers=1,
                            num_envs=1, robosuite_horizon=4, output_dir=str(tmp_path / "out"),
                            work_dir=str(tmp_path / "work"), progress=False)
    episodes = pd.read_csv(run_eval_dropout(cfg) / "episodes.csv")
    assert len(episodes) == 2 and (episodes["length"] == 4).all()
    config = json.loads((checkpoint_dir(cfg, "memoryless", env_name) / "config.json").read_text())
    assert config["input_features"]["observation.state"]["shape"] == [state_dim]
    assert config["output_features"]["action"]["shape"] == [action_dim]


def test_object_state_dropout_hides_one_group_with_its_own_bit(lift_root, tmp_path):
    """Per-group dropout: the object state (robomimic's object key, entries 9-18 of Lift's 19) drops while
    proprioception stays, in the env, in the policy's availability bit and in its training masks."""
    import numpy as np
    import torch
    from lerobot.utils.constants import OBS_STATE

    from membot.checkpoints import load_pretrained
    from membot.dropout import DropoutConfig
    from membot.envs.robosuite import env_from_dataset

    env = env_from_dataset(lift_root, "Lift", dropout_group="object", dropout=DropoutConfig(p=0.5), horizon=30)
    obs, info = env.reset(options={"episode_index": 0})
    frames, bits = [obs], [info["obs_available"]]
    for _ in range(29):
        obs, _, _, _, info = env.step(np.zeros(7, dtype=np.float32))
        frames.append(obs)
        bits.append(info["obs_available"])
    frames, bits = np.stack(frames), np.array(bits)
    assert 0 < bits.sum() < len(bits)
    assert (frames[~bits, 9:] == 0).all() and (frames[~bits, :9] != 0).any(axis=1).all()  # proprioception stays
    assert (frames[bits, 9:] != 0).any(axis=1).all()
    cfg = sweep(lift_root, tmp_path, "g", robosuite_dropout="object", methods=["membot_lstm_partial10"])
    out = run_eval_dropout(cfg)
    assert json.loads((out / "summary.json").read_text())["scale"]["robosuite_dropout"] == "object"
    # a cell names its group, so a given checkpoint evaluated under two groups in one work folder keeps both apart
    from membot.evaluation.sweep import _cell_key, read_cells

    logged = read_cells(tmp_path / "g" / "work" / "cells.jsonl")
    assert {c["robosuite_dropout"] for c in logged} == {"object"}
    half = next(c for c in logged if c["p"] == 0.5)
    assert _cell_key(half) != _cell_key({**half, "robosuite_dropout": "all"})
    whole = next(c for c in logged if c["p"] == 1.0)
    assert _cell_key(whole) == _cell_key({**whole, "robosuite_dropout": "all"})  # nothing drops at p = 1.0
    policy, pre, _ = load_pretrained(checkpoint_dir(cfg, "membot_lstm_partial10", "Lift"))
    assert policy.config.mask_dims == list(range(9, 19))
    batch = pre({OBS_STATE: torch.as_tensor(frames[:2], dtype=torch.float32), "task": ["Lift", "Lift"]})
    assert batch["observation.available"].tolist() == [float(b) for b in bits[:2]]
    with pytest.raises(ValueError, match="robosuite_dropout='camera' must be one of"):
        EvalDropoutConfig(robomimic={"Lift": str(lift_root)}, robosuite_dropout="camera")


def test_tune_dropout_on_a_robosuite_task_chooses_on_validation_and_tests_each_training_seed(lift_root, tmp_path):
    """tune-dropout on robomimic datasets: candidates scored on validation placements, the chosen settings trained
    per task and training seed, and the test sweep acting with those per-task checkpoints."""
    from membot.evaluation.sweep import read_cells
    from membot.evaluation.tuning import Candidate, TuneDropoutConfig, tune_dropout

    cfg = TuneDropoutConfig(
        methods=["membot_lstm_partial10", "memoryless_encoder"], robomimic={"Lift": str(lift_root)},
        grid={"a": Candidate(4, 1e-3), "b": Candidate(6, 1e-3, {"p_mask_max": 0.7})}, validation_episodes=2,
        test_seeds=[0], test_episodes=2, train_seeds=[1000, 1001], batch_size=8, robosuite_horizon=12,
        output_dir=str(tmp_path / "out"), work_dir=str(tmp_path / "work"), workers=1, num_envs=2, progress=False)
    assert cfg.tasks == ["Lift"]
    out = tune_dropout(cfg)
    selection = json.loads((out / "selection.json").read_text())
    summary = json.loads((out / "summary.json").read_text())
    for name in ("a", "b"):
        assert {c["split"] for c in read_cells(tmp_path / "work" / name / "cells.jsonl")} == {"validation"}
    for k, sub in ((1000, ""), (1001, "train_seed_1001/")):
        for method, name in selection["chosen"].items():
            run = tmp_path / "work" / name / f"checkpoints/{sub}robomimic/Lift/{method}"
            assert summary["test_checkpoints"][str(k)][f"{method}@Lift"] == str(
                run / "checkpoints/last/pretrained_model")
            assert json.loads((run / "checkpoints/last/pretrained_model/train_config.json").read_text())["seed"] == k
    episodes = pd.read_csv(out / "episodes.csv")
    assert set(episodes["task"]) == {"Lift"} and sorted(episodes["train_seed"].unique()) == [1000, 1001]
    assert (episodes["length"] <= 12).all() and len(episodes) == 2 * 2 * 4 * 2
    assert "| Lift |" in (out / "targets.md").read_text()
    with pytest.raises(ValueError, match="'memoryless@Can' names 'Can', which is not a robomimic task"):
        EvalDropoutConfig(robomimic={"Lift": str(lift_root)}, checkpoints={"memoryless@Can": str(lift_root)})
