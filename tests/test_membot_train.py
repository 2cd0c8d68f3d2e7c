"""`membot train`: lerobot-train's config and checkpoint layout through in-memory windows, resuming exactly."""

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from membot.checkpoints import act, load_pretrained

BIN = Path(sys.executable).parent
ROOT = Path(__file__).resolve().parent.parent


def membot_train(small_dataset, out: Path, *extra: str) -> subprocess.CompletedProcess:
    cfg, root = small_dataset
    return subprocess.run(
        [BIN / "membot", "train", f"--config_path={ROOT / 'train.yaml'}", f"--dataset.repo_id={cfg.repo_id}",
         f"--dataset.root={root}", "--policy.history=partial", "--policy.history_steps=4", "--batch_size=4",
         "--log_freq=1", "--save_freq=2", f"--output_dir={out}", *extra], capture_output=True, text=True)


def test_resumes_exactly_and_writes_lerobot_trains_layout(small_dataset, tmp_path):
    straight = membot_train(small_dataset, tmp_path / "a", "--steps=4")
    assert straight.returncode == 0, straight.stderr[-2000:]
    checkpoints = tmp_path / "a/checkpoints"
    a = load_file(checkpoints / "000004/pretrained_model/model.safetensors")
    # as if the run had been killed after its step-2 checkpoint: the later one gone, `last` pointing back
    shutil.rmtree(checkpoints / "000004")
    (checkpoints / "last").unlink()
    (checkpoints / "last").symlink_to("000002")
    resumed = subprocess.run(
        [BIN / "membot", "train", f"--config_path={checkpoints / 'last/pretrained_model/train_config.json'}",
         "--resume=true", "--steps=4", "--save_freq=2"], capture_output=True, text=True)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert "resumed" in resumed.stderr and "at step 2" in resumed.stderr, resumed.stderr[-2000:]
    b = load_file(checkpoints / "000004/pretrained_model/model.safetensors")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert not all(torch.equal(a[k], load_file(checkpoints / "000002/pretrained_model/model.safetensors")[k])
                   for k in a)  # the steps after the resume point trained
    # the layout lerobot-train writes (and lerobot-eval / --policy.path read)
    ckpt = tmp_path / "a/checkpoints/000004"
    for name in ("pretrained_model/config.json", "pretrained_model/model.safetensors",
                 "pretrained_model/train_config.json", "pretrained_model/policy_preprocessor.json",
                 "training_state/optimizer_state.safetensors", "training_state/rng_state.safetensors",
                 "training_state/training_step.json"):
        assert (ckpt / name).is_file(), name
    assert (tmp_path / "a/checkpoints/last").resolve() == ckpt.resolve()
    policy, pre, post = load_pretrained(ckpt / "pretrained_model")
    assert act(policy, pre, post, np.zeros((2, 39), np.float32), "reach-v3").shape == (2, 4)
    assert "train membot lstm" in straight.stderr and "step/s" in straight.stderr  # a per-step progress bar


@pytest.mark.parametrize("extra, match", [
    (["--steps=2", "--policy.observer=xx"], "policy.observer='xx' is unknown"),
    (["--steps=2", "--policy.history_steps=0"], "policy.history_steps=0 (K) must be >= 1"),
    (["--steps=2", "--dataset.root=/nonexistent/membot-ds"],
     "dataset local/mw_small: no LeRobot dataset at /nonexistent/membot-ds (no meta/info.json), and the Hub could not "
     "be asked for it"),
])
def test_bad_config_is_an_error_naming_the_field(small_dataset, tmp_path, extra, match, membot_cli):
    cfg, root = small_dataset
    code, stderr = membot_cli(["train", f"--config_path={ROOT / 'train.yaml'}", f"--dataset.repo_id={cfg.repo_id}",
                               f"--dataset.root={root}", f"--output_dir={tmp_path / 'o'}", *extra])
    assert code == 2 and match in stderr, stderr[-2000:]
    assert not (tmp_path / "o").exists()


def test_other_policy_types_are_sent_to_lerobot_train(small_dataset, tmp_path):
    cfg, root = small_dataset
    proc = subprocess.run([BIN / "membot", "train", f"--dataset.repo_id={cfg.repo_id}", f"--dataset.root={root}",
                           "--policy.type=act", f"--output_dir={tmp_path / 'o'}"], capture_output=True, text=True)
    assert proc.returncode == 2 and "use lerobot-train for others" in proc.stderr
