"""``--env.type=membot_metaworld``: the LeRobot env plugin, and lerobot-eval on a membot checkpoint."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from lerobot.envs.configs import EnvConfig
from lerobot.envs.factory import make_env
from lerobot_env_membot import MembotMetaWorldEnv
from lerobot_policy_membot import MembotConfig

from membot.dropout import DropoutConfig
from membot.evaluation.rollout import CheckpointPolicy, EnvCache, eval_options, run_episodes
from membot.protocols import get_protocol
from membot.training.pretrain import PretrainConfig, pretrain

LEROBOT_EVAL = str(Path(sys.executable).with_name("lerobot-eval"))


def test_env_type_is_registered_and_presents_lerobot_observations():
    assert EnvConfig.get_choice_class("membot_metaworld") is MembotMetaWorldEnv
    cfg = MembotMetaWorldEnv(task="reach-v3", dropout=DropoutConfig(p=0.5))
    assert cfg.episode_length == 150
    vec = make_env(cfg, n_envs=2)["reach-v3"][0]
    obs, info = vec.reset()
    assert obs["agent_pos"].shape == (2, 39) and obs["agent_pos"].dtype == np.float32
    assert list(vec.call("task_description")) == ["reach-v3", "reach-v3"]
    zeros = seen = 0
    for _ in range(60):
        obs, reward, term, trunc, info = vec.step(np.zeros((2, 4), dtype=np.float32))
        dropped = ~info["obs_available"]
        assert (obs["agent_pos"][dropped] == 0).all() and (obs["agent_pos"][~dropped] != 0).any(axis=1).all()
        zeros += int(dropped.sum())
        seen += 2
        assert "is_success" in info
    assert 0.3 < zeros / seen < 0.7
    frames = vec.call("render")
    assert frames[0].shape == (96, 96, 3) and frames[0].dtype == np.uint8 and (frames[0] != 255).any()
    vec.close()


@pytest.mark.parametrize("kwargs, match", [
    ({"dropout": DropoutConfig(p=0.0)}, "env.dropout.p"), ({"task": "push-v9"}, "unknown MetaWorld task"),
    ({"dropout_mode": "bursty"}, "dropout mode 'bursty'"),
])
def test_bad_env_settings_name_the_field(kwargs, match):
    with pytest.raises(ValueError, match=match):
        MembotMetaWorldEnv(**kwargs)


def test_old_flat_dropout_flags_still_work_with_a_warning():
    with pytest.warns(FutureWarning, match="--env.obs_prob is deprecated: use --env.dropout.p"):
        cfg = MembotMetaWorldEnv(obs_prob=0.5, dropout_mode="burst", mean_outage=3.0)
    assert cfg.dropout == DropoutConfig("burst", 0.5, 3.0) and cfg.obs_prob is None


def test_lerobot_eval_runs_a_membot_checkpoint_and_agrees_with_the_sweep_harness(small_dataset, tmp_path):
    cfg_ds, root = small_dataset
    ckpt = pretrain(PretrainConfig(repo_id=cfg_ds.repo_id, root=str(root), output_dir=str(tmp_path / "train"),
                                   policy=MembotConfig(observer="gru", history="full"), steps=20, batch_size=8,
                                   save_freq=20, progress=False))
    out = tmp_path / "eval"
    proc = subprocess.run(
        [LEROBOT_EVAL, f"--policy.path={ckpt}", "--env.type=membot_metaworld", "--env.task=reach-v3",
         "--env.dropout.p=0.5", "--env.episode_length=40", "--eval.n_episodes=2", "--eval.batch_size=2",
         "--eval.use_async_envs=false", "--policy.device=cpu", f"--output_dir={out}"],
        capture_output=True, text=True, timeout=600, env={**os.environ, "OMP_NUM_THREADS": "1"})  # as below
    assert proc.returncode == 0, proc.stderr[-3000:]
    info = json.loads((out / "eval_info.json").read_text())
    per_task = info["per_task"][0]["metrics"]
    assert len(per_task["sum_rewards"]) == 2
    assert list((out / "videos").rglob("*.mp4"))
    # the same two episodes (positions MT1(seed=1000) sets 0 and 1, masks of episodes 0 and 1) in our harness
    torch.set_num_threads(1)  # one thread on both sides, as the sweep's cells act: sums round alike
    policy = CheckpointPolicy.load(str(ckpt), "reach-v3")
    envs = EnvCache(max_steps=40).get("reach-v3", 2)
    ours = run_episodes(policy, envs, [0, 1], eval_options(get_protocol("standard"), 0, DropoutConfig("iid", 0.5)))
    np.testing.assert_allclose([r.episode_return for r in ours], per_task["sum_rewards"], rtol=1e-5)
    assert [r.success for r in ours] == per_task["successes"]


def test_lerobot_plugin_discovery_runs_once_per_process(caplog):
    """A sweep worker loads a policy for every method and task it meets; LeRobot's discovery (a scan of every
    installed distribution, a log line per plugin) runs on the first load only."""
    import logging

    from membot.checkpoints import register_plugins

    register_plugins.cache_clear()
    with caplog.at_level(logging.INFO):
        register_plugins()
        register_plugins()
    found = [r.getMessage() for r in caplog.records if "third-party plugin" in r.getMessage()]
    assert found.count("Imported third-party plugin: lerobot_policy_membot") == 1, found
    assert found.count("Imported third-party plugin: lerobot_env_membot") == 1, found
