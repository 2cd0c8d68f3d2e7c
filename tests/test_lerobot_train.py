"""`lerobot-train --policy.type=membot` end to end for every observer, then reload and act in MuJoCo."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from membot.checkpoints import act, load_pretrained
from membot.dropout import DropoutConfig
from membot.envs.metaworld import MetaWorldEnvConfig, make_metaworld_vec_env

LEROBOT_TRAIN = str(Path(sys.executable).with_name("lerobot-train"))

VARIANTS = {
    "lstm": [],
    "gru": ["--policy.observer=gru"],
    "ssm": ["--policy.observer=ssm"],
    "diag_ssm": ["--policy.observer=diag_ssm"],
    "lstm_partial10": ["--policy.history=partial", "--policy.history_steps=10"],
    "mlp_encoder_memoryless": ["--policy.observer=none"],
    "memoryless_raw": ["--policy.observer=none", "--policy.use_encoder=false",
                       "--policy.observer_input_mask=false", "--policy.observer_input_prev_action=false"],
}


def rollout(policy, pre, post, steps=30):
    cfg = MetaWorldEnvConfig("reach-v3", position_seed=1000, max_steps=steps, dropout=DropoutConfig("iid", 0.5))
    env = make_metaworld_vec_env(cfg, num_envs=2)
    obs, _ = env.reset()
    policy.reset()
    actions = []
    for _ in range(steps):
        a = act(policy, pre, post, obs, "reach-v3")
        actions.append(a)
        obs, *_ = env.step(a)
    env.close()
    return np.stack(actions)


# gru, ssm and the encoder-only memoryless row share their code path with a variant kept in make test
SLOW_VARIANTS = ("gru", "ssm", "mlp_encoder_memoryless")


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n in SLOW_VARIANTS else n
                                  for n in VARIANTS])
def test_lerobot_train_saves_a_checkpoint_that_reloads_and_acts_identically(name, small_dataset, tmp_path):
    cfg, root = small_dataset
    out = tmp_path / "run"
    cmd = [LEROBOT_TRAIN, f"--dataset.repo_id={cfg.repo_id}", f"--dataset.root={root}",
           "--dataset.video_backend=pyav", "--policy.type=membot", "--policy.device=cpu",
           "--policy.push_to_hub=false", "--policy.full_history_steps=60", "--steps=4", "--batch_size=4",
           "--num_workers=0", "--wandb.enable=false", f"--output_dir={out}", "--save_freq=4", "--log_freq=2",
           *VARIANTS[name]]
    run = subprocess.run(cmd, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr[-3000:]
    assert "bc_nll:" in run.stderr + run.stdout
    ckpt = out / "checkpoints" / "000004" / "pretrained_model"
    saved = json.loads((ckpt / "config.json").read_text())
    assert saved["type"] == "membot" and saved["task_names"] == ["reach-v3", "drawer-close-v3"]
    for flag in VARIANTS[name]:
        key, value = flag.removeprefix("--policy.").split("=")
        assert str(saved[key]).lower() == value

    policy, pre, post = load_pretrained(ckpt)
    weights = load_file(ckpt / "model.safetensors")
    for key, tensor in policy.state_dict().items():
        assert torch.equal(tensor, weights[key]), key
    first = rollout(policy, pre, post)
    again = rollout(*load_pretrained(ckpt))
    np.testing.assert_array_equal(first, again)
    assert np.abs(first).max() <= 1.0 and first.std() > 0


def test_policy_path_continues_from_a_membot_checkpoint(small_dataset, tmp_path):
    cfg, root = small_dataset
    common = [f"--dataset.repo_id={cfg.repo_id}", f"--dataset.root={root}", "--dataset.video_backend=pyav",
              "--policy.push_to_hub=false", "--batch_size=4", "--num_workers=0", "--wandb.enable=false",
              "--log_freq=1", "--policy.device=cpu"]
    first = tmp_path / "first"
    subprocess.run([LEROBOT_TRAIN, *common, "--policy.type=membot", "--policy.observer=gru",
                    "--policy.history=partial", "--steps=2", "--save_freq=2", f"--output_dir={first}"],
                   capture_output=True, text=True, check=True)
    ckpt = first / "checkpoints" / "000002" / "pretrained_model"
    second = tmp_path / "second"
    run = subprocess.run([LEROBOT_TRAIN, *common, f"--policy.path={ckpt}", "--steps=1", "--save_freq=1",
                          f"--output_dir={second}"], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr[-3000:]
    saved = json.loads((second / "checkpoints" / "000001" / "pretrained_model" / "config.json").read_text())
    assert saved["type"] == "membot" and saved["observer"] == "gru" and saved["history"] == "partial"
