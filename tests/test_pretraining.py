"""Pretraining on real LeRobot windows: BC overfits, and the belief reconstructs masked frames."""

import pytest
import torch
from lerobot.policies.factory import make_policy, make_pre_post_processors
from lerobot_policy_membot import MembotConfig

from membot.data.metaworld import CollectMetaWorldConfig, collect_metaworld
from membot.data.summary import load_local_dataset


def test_overfitting_a_tiny_dataset(tmp_path):
    cfg = CollectMetaWorldConfig(tasks=["reach-v3"], episodes=2, root=str(tmp_path / "tiny"), progress=False)
    collect_metaworld(cfg)
    # a_{t-1} in, as the bounds below were set: without it the observer must infer each action from masked frames,
    # and 500 steps take the action error to about a third of its start, not a tenth (0.044 of 0.133)
    policy_cfg = MembotConfig(device="cpu", observer="lstm", history="partial", history_steps=10,
                              p_mask_min=0.3, p_mask_max=0.3, mask_mode="iid", observer_input_prev_action=True)
    meta = load_local_dataset(cfg.repo_id, cfg.resolved_root).meta
    fps = meta.fps
    delta = {"observation.state": [i / fps for i in policy_cfg.observation_delta_indices],
             "action": [i / fps for i in policy_cfg.action_delta_indices]}
    ds = load_local_dataset(cfg.repo_id, cfg.resolved_root, delta_timestamps=delta)
    torch.manual_seed(0)
    policy = make_policy(policy_cfg, ds_meta=ds.meta)
    pre, _ = make_pre_post_processors(policy_cfg, dataset_stats=ds.meta.stats)
    loader = torch.utils.data.DataLoader(ds, batch_size=len(ds), shuffle=False)
    batch = pre(next(iter(loader)))  # every window of the dataset in one batch
    optim = torch.optim.Adam(policy.parameters(), lr=1e-3)

    def evaluate():
        torch.manual_seed(123)  # the same masks before and after training
        with torch.no_grad():
            return policy.forward(batch)[1]

    policy.train()
    start = evaluate()
    for _ in range(500):  # seeds 0 and 1 end at 0.34 and 0.42 of the 0.52 bound (250 steps: 0.53)
        loss, _ = policy.forward(batch)
        optim.zero_grad()
        loss.backward()
        optim.step()
    end = evaluate()
    assert end["bc_nll"] < start["bc_nll"] - 5.0, (start, end)
    assert end["action_mse"] < 0.1 * start["action_mse"]
    # predicting the dataset mean is 0 in normalized space: its error is the mean square of the target
    obs = batch["observation.state"]
    valid = ~batch["observation.state_is_pad"]
    mean_baseline = obs[valid].pow(2).mean().item()
    assert end["masked_fraction"] > 0.2
    assert end["recon_mse_masked"] < 0.25 * mean_baseline, (end, mean_baseline)


def test_the_bounded_likelihood_fits_metaworld_actions_as_well_as_the_papers(small_dataset):
    """The robomimic-safe losses (bounded_mean + small head init; the Gaussian mixture) lose no accuracy on MetaWorld
    demos: after the same steps on the same batches, the action each acts with (without a draw) is as close to the
    expert's as the paper's tanh-Gaussian's."""
    import numpy as np
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_policy, make_pre_post_processors
    from lerobot.utils.constants import ACTION, OBS_STATE
    from lerobot_policy_membot import MembotConfig

    from membot.training.windows import EpisodeWindows

    cfg_ds, root = small_dataset
    dataset = LeRobotDataset(cfg_ds.repo_id, root=root)
    mse = {}
    for name, kw in {"paper": {}, "bounded": dict(bc_likelihood="bounded_mean", head_init_scale=0.01),
                     "gmm": dict(bc_likelihood="gmm")}.items():
        torch.manual_seed(0)
        policy = make_policy(MembotConfig(device="cpu", history="partial", history_steps=4, encoder_dims=[64, 64],
                                          head_dims=[64], decoder_dims=[64], observer_dim=64, optimizer_lr=1e-3, **kw),
                             ds_meta=dataset.meta)
        pre, _ = make_pre_post_processors(policy.config, dataset_stats=dataset.meta.stats)
        windows = EpisodeWindows(dataset, {OBS_STATE: policy.config.observation_delta_indices,
                                           ACTION: policy.config.action_delta_indices})
        optimizer = torch.optim.Adam(policy.parameters(), lr=1e-3)
        rng = np.random.default_rng(0)
        for _ in range(300):
            loss, _ = policy.train().forward(pre(windows.sample(32, rng)))
            optimizer.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(policy.parameters(), 10.0)
            optimizer.step()
        with torch.no_grad():
            mse[name] = policy.eval().forward(pre(windows.sample(512, np.random.default_rng(1))))[1]["action_mse"]
    assert mse["paper"] < 0.1  # both learned the demos
    assert mse["bounded"] <= 1.1 * mse["paper"] + 0.005, mse
    assert mse["gmm"] <= 1.1 * mse["paper"] + 0.005, mse


def test_resuming_into_a_folder_that_is_not_a_run_removes_nothing(small_dataset, tmp_path):
    from lerobot_policy_membot import MembotConfig

    from membot.training.pretrain import PretrainConfig, pretrain

    cfg_ds, root = small_dataset
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "keep.txt").write_text("a dataset, say")
    with pytest.raises(FileExistsError, match="is not a training run"):
        pretrain(PretrainConfig(repo_id=cfg_ds.repo_id, root=str(root), output_dir=str(tmp_path / "data"),
                                policy=MembotConfig(history="partial", history_steps=2), steps=1, batch_size=2,
                                progress=False), resume=True)
    assert (tmp_path / "data" / "keep.txt").is_file()
