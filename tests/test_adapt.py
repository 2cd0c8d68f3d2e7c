"""Adapting a pretrained belief to a new task: `--policy.new_tasks` adds heads, `--policy.freeze_belief` keeps the
encoder and observer, `--dataset.episodes` picks the N demos; old tasks act bit-identically; bad input is clear."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from membot.checkpoints import act, load_pretrained
from membot.data.metaworld import CollectMetaWorldConfig, collect_metaworld

BIN = Path(sys.executable).parent
ROOT = Path(__file__).resolve().parent.parent
BELIEF = ("encoder.", "observer.")


def membot_train(*args: str, ok: bool = True) -> subprocess.CompletedProcess:
    proc = subprocess.run([BIN / "membot", "train", *map(str, args)], capture_output=True, text=True)
    if ok:
        assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


@pytest.fixture(scope="module")
def pretrained(small_dataset, tmp_path_factory) -> Path:
    """A 2-task (reach, drawer-close) MEMBOT-LSTM trained for 4 steps."""
    cfg, root = small_dataset
    out = tmp_path_factory.mktemp("pre") / "run"
    membot_train(f"--config_path={ROOT / 'train.yaml'}", f"--dataset.repo_id={cfg.repo_id}", f"--dataset.root={root}",
                 "--policy.device=cpu", "--policy.history=partial", "--policy.history_steps=4", "--steps=4",
                 "--batch_size=8", "--save_freq=4", f"--output_dir={out}")
    return out / "checkpoints/last/pretrained_model"


@pytest.fixture(scope="module")
def push_demos(tmp_path_factory) -> tuple[str, Path]:
    root = tmp_path_factory.mktemp("push") / "push"
    collect_metaworld(CollectMetaWorldConfig(tasks=["push-v3"], episodes=3, repo_id="local/push", root=str(root),
                                             progress=False))
    return "local/push", root


def adapt(pretrained: Path, demos: tuple[str, Path], out: Path, *extra: str) -> subprocess.CompletedProcess:
    return membot_train(f"--policy.path={pretrained}", f"--dataset.repo_id={demos[0]}", f"--dataset.root={demos[1]}",
                        "--policy.device=cpu", "--steps=3", "--batch_size=8", "--save_freq=3", "--num_workers=0",
                        f"--output_dir={out}", *extra)


def adapt_here(pretrained: Path, demos: tuple[str, Path], out: Path, *extra: str) -> Path:
    """``membot train`` with adapt()'s arguments, run in this process (no interpreter start: for the error cases)."""
    from membot.training.train import main

    return main([f"--policy.path={pretrained}", f"--dataset.repo_id={demos[0]}", f"--dataset.root={demos[1]}",
                 "--policy.device=cpu", "--steps=1", "--batch_size=4", "--num_workers=0", f"--output_dir={out}",
                 *extra], progress=False)


def test_a_new_head_on_a_frozen_belief_leaves_the_old_tasks_bit_identical(pretrained, push_demos, tmp_path):
    out = tmp_path / "adapted"
    adapt(pretrained, push_demos, out, '--policy.new_tasks=["push-v3"]', "--policy.freeze_belief=true",
          "--dataset.episodes=[0]")
    adapted = out / "checkpoints/last/pretrained_model"
    before, after = load_file(pretrained / "model.safetensors"), load_file(adapted / "model.safetensors")
    old = [k for k in before if k.startswith(BELIEF) or k.startswith(("heads.heads.0.", "heads.heads.1."))]
    assert old and all(torch.equal(before[k], after[k]) for k in old)  # belief and old heads untouched
    new_head = [k for k in after if k.startswith("heads.heads.2.")]
    assert new_head and set(after) - set(before) == {*new_head, "input_maps.maps.0.scale", "input_maps.maps.0.shift"}
    policy, pre, post = load_pretrained(adapted)
    assert policy.config.task_names == ["reach-v3", "drawer-close-v3", "push-v3"] and policy.config.new_tasks == []
    assert policy.config.mapped_tasks == ["push-v3"]
    # the map was fitted on the chosen demos (episode 0), in the checkpoint's normalized space, and it loads back
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.utils.constants import OBS_STATE
    from lerobot_policy_membot.modeling_membot import InputMaps

    demo = LeRobotDataset(push_demos[0], root=push_demos[1], episodes=[0])
    states = torch.from_numpy(np.stack(demo.hf_dataset.with_format("numpy")[OBS_STATE]))
    expected = InputMaps(["push-v3"], 39)
    expected.fit("push-v3", pre({OBS_STATE: states, "task": ["push-v3"] * len(states)})[OBS_STATE],
                 policy.config.input_map_range)
    torch.testing.assert_close(policy.input_maps.state_dict(), expected.state_dict(), rtol=0, atol=1e-6)
    obs = np.random.default_rng(0).normal(size=(5, 3, 39)).astype(np.float32)

    def actions(path: Path, task: str) -> np.ndarray:
        p, pr, po = load_pretrained(path)
        p.reset()
        return np.stack([act(p, pr, po, o, task) for o in obs])

    for task in ("reach-v3", "drawer-close-v3"):
        np.testing.assert_array_equal(actions(pretrained, task), actions(adapted, task))
    assert np.isfinite(actions(adapted, "push-v3")).all()
    # lerobot-train adapts the same way (the options live in the policy config)
    lt = tmp_path / "lerobot"
    proc = subprocess.run([
        BIN / "lerobot-train", f"--policy.path={pretrained}", f"--dataset.repo_id={push_demos[0]}",
        f"--dataset.root={push_demos[1]}", "--dataset.video_backend=pyav", "--policy.device=cpu",
        '--policy.new_tasks=["push-v3"]', "--policy.freeze_belief=true", "--policy.push_to_hub=false", "--steps=2",
        "--batch_size=4", "--save_freq=2", "--num_workers=0", "--wandb.enable=false", f"--output_dir={lt}"],
        capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-3000:]
    by_lerobot = load_file(lt / "checkpoints/last/pretrained_model/model.safetensors")
    assert all(torch.equal(before[k], by_lerobot[k]) for k in old)
    assert set(by_lerobot) == set(after)  # the new head, saved
    # without freezing, the belief trains too (and the old tasks may move)
    free = tmp_path / "free"
    adapt(pretrained, push_demos, free, '--policy.new_tasks=["push-v3"]')
    moved = load_file(free / "checkpoints/last/pretrained_model/model.safetensors")
    assert not all(torch.equal(before[k], moved[k]) for k in before if k.startswith(BELIEF))


def test_heads_follow_task_names_not_the_datasets_task_index(pretrained):
    """A dataset whose task 0 is another policy's task 1 trains (and acts with) the head of that name."""
    from lerobot.utils.constants import OBS_STATE

    policy, pre, _ = load_pretrained(pretrained)
    batch = pre({OBS_STATE: torch.zeros(2, 39), "task": ["drawer-close-v3", "reach-v3"]})
    batch["task_index"] = torch.tensor([0, 1])  # as a dataset ordered the other way would number them
    assert policy._task_index(batch, 2, torch.device("cpu")).tolist() == [1, 0]
    del batch["task"]  # a batch without names still uses its indices
    assert policy._task_index(batch, 2, torch.device("cpu")).tolist() == [0, 1]


def test_input_map_range_0_adds_no_map(pretrained, push_demos, tmp_path):
    out = adapt_here(pretrained, push_demos, tmp_path / "o", '--policy.new_tasks=["push-v3"]',
                     "--policy.input_map_range=0")
    policy, _, _ = load_pretrained(out)
    assert policy.config.mapped_tasks == [] and not any(k.startswith("input_maps") for k in policy.state_dict())


@pytest.mark.parametrize("extra, match", [
    (['--policy.new_tasks=["reach-v3"]'], "policy.new_tasks names reach-v3, which this policy already has a head for"),
    (['--policy.new_tasks=["window-open-v3"]'], "has no demos of policy.new_tasks ['window-open-v3']"),
    ([], """has no head for task(s) ['push-v3'] (it knows ['reach-v3', 'drawer-close-v3']); to learn them from a \
pretrained policy, add --policy.new_tasks='["push-v3"]'"""),
])
def test_bad_adaptation_input_is_a_clear_error(pretrained, push_demos, tmp_path, extra, match):
    with pytest.raises(ValueError) as error:  # in this process: the message is what the CLI prints
        adapt_here(pretrained, push_demos, tmp_path / "o", *extra)
    assert match in str(error.value)
    assert not (tmp_path / "o" / "checkpoints").exists()


def test_a_dataset_of_another_state_size_is_a_clear_error(pretrained, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset.create(repo_id="local/other", root=tmp_path / "other", fps=20, use_videos=False,
                               features={"observation.state": {"dtype": "float32", "shape": (10,), "names": None},
                                         "action": {"dtype": "float32", "shape": (4,), "names": None}})
    for _ in range(4):
        ds.add_frame({"observation.state": np.zeros(10, np.float32), "action": np.zeros(4, np.float32),
                      "task": "push-v3"})
    ds.save_episode()
    ds.finalize()
    with pytest.raises(ValueError, match="observation.state of 10 dims; this policy was trained on 39"):
        adapt_here(pretrained, ("local/other", tmp_path / "other"), tmp_path / "o", '--policy.new_tasks=["push-v3"]')
