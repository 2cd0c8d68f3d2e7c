"""Multi-source pretraining: `membot combine` pads several datasets into one and records each source; a policy trained
on it gives each source its own normalizer, adapter and decoder output; a new source joins a frozen belief."""

from pathlib import Path

import numpy as np
import pytest
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.utils.constants import ACTION, OBS_STATE
from safetensors.torch import load_file
from synthetic_sources import synthetic_source

from membot.checkpoints import act, load_pretrained
from membot.data.combine import SOURCES_META, CombineConfig, combine
from membot.training.train import main as membot_train

ROBOT_DIMS = (19, 7)  # a robosuite-sized source: Lift's low-dim state and OSC action


@pytest.fixture(scope="module")
def combined(small_dataset, tmp_path_factory) -> tuple[Path, Path, Path]:
    """(combined root, MetaWorld root, robot root): reach + drawer-close (39/4) and 'stack' (19/7)."""
    _, mw = small_dataset
    robot = synthetic_source(tmp_path_factory.mktemp("robot") / "robot", "stack", ROBOT_DIMS)
    root = tmp_path_factory.mktemp("mix") / "mix"
    combine(CombineConfig(sources={"metaworld": str(mw), "robot": str(robot)}, repo_id="local/mix", root=str(root),
                          progress=False))
    return root, mw, robot


def train_here(out: Path, *args: str) -> Path:
    return membot_train(["--policy.device=cpu", "--policy.push_to_hub=false", "--steps=3", "--batch_size=8",
                         "--save_freq=3", "--num_workers=0", f"--output_dir={out}", *args], progress=False)


@pytest.fixture(scope="module")
def multi(combined, tmp_path_factory) -> Path:
    root = combined[0]
    return train_here(tmp_path_factory.mktemp("multi") / "run", "--dataset.repo_id=local/mix",
                      f"--dataset.root={root}", "--policy.type=membot", "--policy.history=partial",
                      "--policy.history_steps=4")


def test_combine_pads_each_source_and_records_its_statistics(combined):
    root, mw, robot = combined
    import json

    meta = json.loads((root / SOURCES_META).read_text())
    assert meta["state_width"] == 39 and meta["action_width"] == 7
    assert {n: (s["state_dim"], s["action_dim"], s["tasks"]) for n, s in meta["sources"].items()} == {
        "metaworld": (39, 4, ["drawer-close-v3", "reach-v3"]), "robot": (19, 7, ["stack"])}
    out = LeRobotDataset("local/mix", root=root)
    states = np.asarray(out.hf_dataset.with_format("numpy")[OBS_STATE])
    actions = np.asarray(out.hf_dataset.with_format("numpy")[ACTION])
    src = LeRobotDataset("local/robot", root=robot).hf_dataset.with_format("numpy")
    mw_frames = LeRobotDataset("local/mw_small", root=mw).num_frames
    rs, ra = np.asarray(src[OBS_STATE]), np.asarray(src[ACTION])
    # the robot frames follow the MetaWorld ones, padded with zeros
    np.testing.assert_array_equal(states[mw_frames:, :19], rs)
    np.testing.assert_array_equal(states[mw_frames:, 19:], 0)
    np.testing.assert_array_equal(actions[mw_frames:], ra)
    np.testing.assert_array_equal(actions[:mw_frames, 4:], 0)
    np.testing.assert_allclose(meta["sources"]["robot"]["stats"]["mean"], rs.mean(0), rtol=1e-5)
    np.testing.assert_allclose(meta["sources"]["robot"]["stats"]["std"], rs.std(0), rtol=1e-5)


def test_combine_keeps_the_first_episodes_of_each_task(small_dataset, tmp_path):
    _, mw = small_dataset
    root = combine(CombineConfig(sources={"metaworld": str(mw)}, repo_id="local/one", root=str(tmp_path / "one"),
                                 episodes_per_task=1, progress=False))
    out = LeRobotDataset("local/one", root=root)
    assert out.meta.total_episodes == 2 and sorted(out.meta.tasks.index) == ["drawer-close-v3", "reach-v3"]


def test_combine_names_a_missing_source_where_it_looked(tmp_path):
    missing = tmp_path / "nothing"
    with pytest.raises(FileNotFoundError, match=rf"no meta/info.json at {missing}$"):  # a path: one place
        combine(CombineConfig(sources={"a": str(missing)}, root=str(tmp_path / "out"), progress=False))
    with pytest.raises(FileNotFoundError, match=r"no meta/info.json at local/nothing or .*/local/nothing$"):
        combine(CombineConfig(sources={"a": "local/nothing"}, root=str(tmp_path / "out"), progress=False))
    assert not (tmp_path / "out").exists()


def test_combine_rejects_a_task_in_two_sources_and_writes_nothing(small_dataset, tmp_path):
    _, mw = small_dataset
    with pytest.raises(ValueError, match="reach-v3.*'a' and 'b'"):
        combine(CombineConfig(sources={"a": str(mw), "b": str(mw)}, repo_id="local/bad", root=str(tmp_path / "bad")))
    assert not (tmp_path / "bad").exists()
    with pytest.raises(FileNotFoundError, match="nowhere"):
        combine(CombineConfig(sources={"a": str(tmp_path / "nowhere")}, root=str(tmp_path / "bad")))


def test_each_source_has_its_own_adapter_normalizer_and_decoder_output(combined, multi):
    root = combined[0]
    weights = load_file(multi / "model.safetensors")
    assert weights["adapters.metaworld.weight"].shape == (256, 39)
    assert weights["adapters.robot.weight"].shape == (256, 19)
    assert weights["decoder_outputs.metaworld.weight"].shape == (39, 256)
    assert weights["decoder_outputs.robot.weight"].shape == (19, 256)
    policy, pre, post = load_pretrained(multi)
    assert policy.config.sources == {"metaworld": [39, 4], "robot": [19, 7]}
    assert policy.config.task_sources == {"drawer-close-v3": "metaworld", "reach-v3": "metaworld", "stack": "robot"}
    assert policy.config.normalization_mapping["STATE"].value == "IDENTITY"  # the policy normalizes each source
    import json

    stats = json.loads((root / SOURCES_META).read_text())["sources"]["robot"]["stats"]
    x = torch.randn(5, 19)
    expected = (x - torch.tensor(stats["mean"])) / (torch.tensor(stats["std"]) + 1e-8)
    got = policy.map_inputs(x, policy.task_index("stack"))
    torch.testing.assert_close(got[:, :19], expected)
    assert torch.equal(got[:, 19:], torch.zeros(5, 20))
    # each task acts in its own source's sizes
    rng = np.random.default_rng(0)
    assert act(policy, pre, post, rng.normal(size=(2, 39)).astype(np.float32), "reach-v3").shape == (2, 4)
    policy.reset()
    assert act(policy, pre, post, rng.normal(size=(2, 19)).astype(np.float32), "stack").shape == (2, 7)
    policy.reset()
    with pytest.raises(ValueError, match="12 dims, but source 'robot'.*has 19"):
        act(policy, pre, post, rng.normal(size=(2, 12)).astype(np.float32), "stack")


@pytest.mark.parametrize("task,dims", [("reach-v3", (39, 4)), ("stack", ROBOT_DIMS)])
def test_step_by_step_equals_the_sequence_pass_for_each_source(multi, task, dims):
    policy, pre, _ = load_pretrained(multi)
    gen = torch.Generator().manual_seed(3)
    obs = torch.randn(3, 9, dims[0], generator=gen)
    available = (torch.rand(3, 9, generator=gen) > 0.3).float()
    obs = obs * available[..., None]  # an outage is an all-zero raw state
    policy.reset()
    steps = torch.stack([policy.select_action(pre({OBS_STATE: obs[:, t], "task": [task] * 3})) for t in range(9)], 1)
    assert steps.shape == (3, 9, dims[1])
    prev = torch.cat([torch.zeros_like(steps[:, :1]), steps[:, :-1]], 1)
    seq = policy.predict_sequence(obs, available, prev, torch.full((3,), policy.task_index(task)))
    torch.testing.assert_close(seq[..., :dims[1]], steps, atol=1e-5, rtol=1e-5)
    assert torch.equal(seq[..., dims[1]:], torch.zeros(3, 9, 8 - dims[1]))


def test_a_source_pads_its_actions_and_the_padding_is_not_in_the_loss(combined, multi):
    policy, pre, _ = load_pretrained(multi)
    policy.train()
    rng = np.random.default_rng(0)
    obs = torch.as_tensor(rng.normal(size=(4, 4, 39)), dtype=torch.float32)
    actions = torch.as_tensor(rng.uniform(-0.9, 0.9, size=(4, 5, 7)), dtype=torch.float32)
    batch = {OBS_STATE: obs, ACTION: actions, "task": ["reach-v3"] * 4}

    def loss(a: torch.Tensor) -> float:
        torch.manual_seed(0)  # the same training masks each call
        return policy.bc_losses(pre({**batch, ACTION: a}))["bc_nll"].item()

    base = loss(actions)
    padded = actions.clone()
    padded[..., 4:] = 0.5  # entries past MetaWorld's 4 action dims
    changed = actions.clone()
    changed[..., 1:, 0] = -0.5  # a real target (not the a_{t-1} of the first step)
    assert loss(padded) == base
    assert loss(changed) != base


def test_a_new_source_joins_a_frozen_belief_and_the_old_tasks_act_the_same(multi, tmp_path):
    new = synthetic_source(tmp_path / "arm", "pour", (12, 3), seed=5)
    adapted = train_here(tmp_path / "adapted", f"--policy.path={multi}", "--dataset.repo_id=local/arm",
                         f"--dataset.root={new}", '--policy.new_tasks=["pour"]', "--policy.new_task_source=arm",
                         "--policy.freeze_belief=true")
    before, after = load_file(multi / "model.safetensors"), load_file(adapted / "model.safetensors")
    kept = [k for k in before if k != "train_steps"]
    assert all(torch.equal(before[k], after[k]) for k in kept)  # every pretrained weight and statistic kept
    added = set(after) - set(before)
    assert {k.split(".")[0] + "." + k.split(".")[1] for k in added if not k.startswith("heads.")} == {
        "adapters.arm", "decoder_outputs.arm", "source_norms.arm"}
    assert after["adapters.arm.weight"].shape == (256, 12) and after["decoder_outputs.arm.weight"].shape == (12, 256)
    policy, pre, post = load_pretrained(adapted)
    assert policy.config.sources["arm"] == [12, 3] and policy.config.task_sources["pour"] == "arm"
    assert policy.config.mapped_tasks == []  # the new adapter learns the new source's inputs: no input map
    stats = LeRobotDataset("local/arm", root=new).meta.stats[OBS_STATE]
    torch.testing.assert_close(policy.source_norms["arm"].scale, torch.as_tensor(1 / (stats["std"] + 1e-8)).float())
    old, *_ = load_pretrained(multi)
    obs = np.random.default_rng(2).normal(size=(3, 2, 39)).astype(np.float32)
    for model in (old, policy):
        model.reset()
    pre_old, post_old = load_pretrained(multi)[1:]
    for o in obs:
        np.testing.assert_array_equal(act(old, pre_old, post_old, o, "reach-v3"), act(policy, pre, post, o, "reach-v3"))
    policy.reset()
    assert act(policy, pre, post, np.ones((2, 12), np.float32), "pour").shape == (2, 3)


def test_bad_sources_are_clear_errors(small_dataset, combined, multi, tmp_path):
    cfg, mw = small_dataset
    new = synthetic_source(tmp_path / "arm", "pour", (12, 3), seed=5)
    with pytest.raises(ValueError, match="needs policy.new_task_source"):
        train_here(tmp_path / "a", f"--policy.path={multi}", "--dataset.repo_id=local/arm", f"--dataset.root={new}",
                   '--policy.new_tasks=["pour"]')
    # a known source whose states are wider than the dataset's
    with pytest.raises(ValueError, match="12 dims; task 'pour' belongs to source 'robot', whose states have 19"):
        train_here(tmp_path / "b", f"--policy.path={multi}", "--dataset.repo_id=local/arm", f"--dataset.root={new}",
                   '--policy.new_tasks=["pour"]', "--policy.new_task_source=robot")
    single = train_here(tmp_path / "single", f"--dataset.repo_id={cfg.repo_id}", f"--dataset.root={mw}",
                        "--policy.type=membot", "--policy.history=partial", "--policy.history_steps=4")
    with pytest.raises(ValueError, match="needs a multi-source checkpoint"):
        train_here(tmp_path / "c", f"--policy.path={single}", "--dataset.repo_id=local/arm", f"--dataset.root={new}",
                   '--policy.new_tasks=["pour"]', "--policy.new_task_source=arm")
    with pytest.raises(ValueError, match="is a `membot combine` dataset of sources.*single source"):
        train_here(tmp_path / "e", f"--policy.path={single}", "--dataset.repo_id=local/mix",
                   f"--dataset.root={combined[0]}")
    with pytest.raises(ValueError, match="12 dims; this policy was trained on 39"):
        train_here(tmp_path / "d", f"--policy.path={single}", "--dataset.repo_id=local/arm", f"--dataset.root={new}",
                   '--policy.new_tasks=["pour"]')


def test_lerobot_train_trains_a_multi_source_policy_on_a_combined_dataset(combined, tmp_path):
    import subprocess
    import sys

    out = tmp_path / "lt"
    proc = subprocess.run([Path(sys.executable).parent / "lerobot-train", "--dataset.repo_id=local/mix",
                           f"--dataset.root={combined[0]}", "--policy.type=membot", "--policy.history=partial",
                           "--policy.history_steps=4", "--policy.device=cpu", "--policy.push_to_hub=false",
                           "--steps=2", "--batch_size=4", "--save_freq=2", "--num_workers=0", f"--output_dir={out}"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-3000:]
    policy, pre, post = load_pretrained(out / "checkpoints/last/pretrained_model")
    assert policy.config.sources == {"metaworld": [39, 4], "robot": [19, 7]}
    assert act(policy, pre, post, np.ones((1, 19), np.float32), "stack").shape == (1, 7)


def test_loading_with_a_new_source_logs_its_weights_as_new_and_still_warns_of_others(multi, tmp_path, caplog):
    """The weights a new task and source add are absent from the checkpoint by design: no missing-key warning for
    them. A pretrained weight missing from the file is still reported, by name."""
    import logging

    from lerobot.configs.policies import PreTrainedConfig
    from lerobot_policy_membot import MembotPolicy
    from safetensors.torch import save_file

    def adapting(path: Path):
        config = PreTrainedConfig.from_pretrained(path)
        config.new_tasks, config.new_task_source = ["pour"], "arm"
        return MembotPolicy.from_pretrained(path, config=config, dataset_meta=meta)

    new = synthetic_source(tmp_path / "arm", "pour", (12, 3), seed=5)
    meta = LeRobotDataset("local/arm", root=new).meta
    with caplog.at_level(logging.INFO):
        policy = adapting(multi)
    assert policy.config.task_names[-1] == "pour"
    assert not [r for r in caplog.records if "Missing key" in r.getMessage()]
    added = [r.getMessage() for r in caplog.records if "start untrained" in r.getMessage()]
    assert len(added) == 1 and "['pour']" in added[0] and "['arm']" in added[0]
    assert set(policy.new_weight_prefixes()) >= {"adapters.arm.", "source_norms.arm.", "decoder_outputs.arm."}

    # the same load from a file that lacks one pretrained weight: that key is still warned about
    broken = tmp_path / "broken"
    broken.mkdir()
    for f in multi.iterdir():
        if f.is_file() and f.name != "model.safetensors":
            (broken / f.name).write_bytes(f.read_bytes())
    weights = load_file(multi / "model.safetensors")
    dropped = next(k for k in weights if k.startswith("encoder."))
    save_file({k: v for k, v in weights.items() if k != dropped}, broken / "model.safetensors")
    caplog.clear()
    with caplog.at_level(logging.INFO):
        adapting(broken)
    warned = [r.getMessage() for r in caplog.records if "Missing key" in r.getMessage()]
    assert len(warned) == 1 and dropped in warned[0] and "adapters.arm" not in warned[0]
