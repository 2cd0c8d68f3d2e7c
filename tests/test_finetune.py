"""Recurrent SAC finetuning: ensemble target, temperature, encoder gradients, exact resume, bad input,
and a short run that improves a weak policy (slow)."""

import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from lerobot.utils.constants import ACTION, OBS_STATE
from lerobot_policy_membot import MembotConfig

from membot.checkpoints import load_pretrained
from membot.dropout import DropoutConfig
from membot.finetune import (
    EpisodeReplay,
    FinetuneConfig,
    FinetuneEnv,
    PolicySource,
    RecurrentSAC,
    ensemble_target,
    evaluate,
    finetune,
    make_env,
    n_step_returns,
)
from membot.hub import open_dataset
from membot.paths import model_dir
from membot.training.pretrain import PretrainConfig, pretrain
from membot.training.windows import EpisodeWindows

SMALL = dict(encoder_dims=[32, 32], observer_dim=32, belief_dim=32, head_dims=[32], decoder_dims=[32])


@pytest.fixture(scope="module")
def weak_policy(small_dataset, tmp_path_factory):
    cfg_ds, root = small_dataset
    out = tmp_path_factory.mktemp("weak")
    return pretrain(PretrainConfig(repo_id=cfg_ds.repo_id, root=str(root), output_dir=str(out),
                                   policy=MembotConfig(observer="gru", **SMALL), steps=20, batch_size=8,
                                   save_freq=20, progress=False))


def small_cfg(ckpt, tmp_path, small_dataset, **kw) -> FinetuneConfig:
    cfg_ds, root = small_dataset
    args = dict(policy=PolicySource(str(ckpt)), env=FinetuneEnv(task="reach-v3", dropout=DropoutConfig(p=0.7)),
                output_dir=str(tmp_path / "ft"), demo_repo_id=cfg_ds.repo_id, demo_root=str(root),
                total_env_steps=120, learning_starts=40, batch_size=8, seq_len=4, burn_in=2, buffer_steps=2000,
                critic_dims=[32, 32], eval_every=0, save_every=0, progress=False, seed=3, actor_starts=0)
    args.update(kw)
    return FinetuneConfig(**args)


def filled(sac: RecurrentSAC, episodes: int = 4, steps: int = 30, seed: int = 0) -> EpisodeReplay:
    rng = np.random.default_rng(seed)
    replay = EpisodeReplay(1000, 39, 4)
    for _ in range(episodes):
        obs = rng.normal(size=(steps, 39)).astype(np.float32)
        obs[rng.random(steps) < 0.3] = 0.0  # outages, as the env reports them
        replay.add_episode(obs, np.roll(obs, -1, 0), rng.uniform(-1, 1, (steps, 4)).astype(np.float32),
                           rng.normal(size=steps).astype(np.float32), np.zeros(steps, np.float32))
    return replay


def test_ensemble_target_is_the_min_over_the_chosen_critics():
    q = torch.tensor([[1.0, 5.0, 3.0], [2.0, 1.0, 9.0], [0.5, 7.0, 4.0], [3.0, 0.0, 8.0], [4.0, 6.0, 2.0]])
    g1, g2 = torch.Generator().manual_seed(7), torch.Generator().manual_seed(7)
    chosen = torch.randperm(5, generator=g2)[:2]
    torch.testing.assert_close(ensemble_target(q, 2, g1), q[chosen].min(0).values)
    torch.testing.assert_close(ensemble_target(q, 5), q.min(0).values)


@pytest.mark.parametrize("n", [1, 3, 8])
def test_n_step_returns_match_a_direct_sum(n):
    rng = np.random.default_rng(n)
    bsz, length, gamma = 6, 10, 0.9
    reward = torch.from_numpy(rng.normal(size=(bsz, length)).astype(np.float32))
    terminal = torch.from_numpy((rng.random((bsz, length)) < 0.1).astype(np.float32))
    lengths = torch.from_numpy(rng.integers(1, length + 1, bsz))
    ret, discount, boot = n_step_returns(reward, terminal, lengths, n, gamma)
    for i in range(bsz):
        for t in range(int(lengths[i])):
            g, d, j = 0.0, 1.0, t
            while j < min(t + n, int(lengths[i])):
                g += d * float(reward[i, j])
                d *= gamma
                j += 1
                if terminal[i, j - 1] > 0:
                    d = 0.0
                    break
            assert ret[i, t].item() == pytest.approx(g, abs=1e-5)
            assert discount[i, t].item() == pytest.approx(d, abs=1e-6)
            assert boot[i, t].item() == j
    if n == 1:  # the one-step target: r_t + gamma (1 - terminal_t) Q(b_{t+1})
        valid = torch.arange(length)[None] < lengths[:, None]
        torch.testing.assert_close(ret[valid], reward[valid])
        torch.testing.assert_close(discount[valid], (gamma * (1 - terminal))[valid])


@pytest.mark.parametrize("joint", [True, False])
def test_actor_gradients_reach_the_belief_encoder_only_when_joint(weak_policy, tmp_path, small_dataset, joint):
    policy, pre, post = load_pretrained(weak_policy)
    cfg = small_cfg(weak_policy, tmp_path, small_dataset, joint_encoder=joint, bc_every=0)
    sac = RecurrentSAC(cfg, policy, pre, post, "reach-v3")
    before = {n: p.detach().clone() for n, p in policy.named_parameters()}
    sac.update(filled(sac), np.random.default_rng(0))
    moved = {n for n, p in policy.named_parameters() if not torch.equal(p, before[n])}
    encoder = {n for n in before if n.startswith(("encoder.", "observer."))}
    assert any(n.startswith("heads.") for n in moved)  # the actor step always moves the head
    if joint:
        assert encoder <= moved
    else:
        assert not (encoder & moved)
        assert all(p.grad is None for n, p in policy.named_parameters() if n in encoder)


def test_alpha_moves_toward_the_target_entropy(weak_policy, tmp_path, small_dataset):
    policy, pre, post = load_pretrained(weak_policy)
    for target, direction in ((-50.0, -1), (50.0, 1)):  # entropy far above / below the target
        cfg = small_cfg(weak_policy, tmp_path, small_dataset, target_entropy=target, bc_every=0, lr=1e-2)
        sac = RecurrentSAC(cfg, policy, pre, post, "reach-v3")
        replay, start = filled(sac), sac.alpha.item()
        rng = np.random.default_rng(0)
        for _ in range(5):
            sac.update(replay, rng)
        assert np.sign(sac.alpha.item() - start) == direction


def demo_action_mse(policy, batch) -> float:
    """Squared error of the deterministic action (tanh of the mean) on demo windows."""
    policy.eval()
    with torch.no_grad():
        return policy.forward(batch)[1]["action_mse"]


def test_actor_bc_anchor_holds_the_actor_to_the_demos_when_the_critic_is_flat(weak_policy, tmp_path, small_dataset):
    """With a Q that ignores the action, Adam still takes full-size actor steps on the entropy term's tiny
    gradient; the BC term in the same step (actor_bc_weight) points them back at the demos."""
    cfg_ds, root = small_dataset
    error_ratio = {}
    for weight in (0.0, 1.0):
        policy, pre, post = load_pretrained(weak_policy)
        cfg = small_cfg(weak_policy, tmp_path, small_dataset, actor_lr=3e-3, init_alpha=1e-6,
                        actor_bc_weight=weight, bc_batch_size=16)
        sac = RecurrentSAC(cfg, policy, pre, post, "reach-v3")
        with torch.no_grad():  # flat critics: Q(b, a) = 0 for every action
            for q in sac.critics.qs:
                q[-1].weight.zero_()
                q[-1].bias.zero_()
        demos = EpisodeWindows(open_dataset(cfg_ds.repo_id, root=str(root)),
                               {OBS_STATE: policy.config.observation_delta_indices,
                                ACTION: policy.config.action_delta_indices})
        fixed = pre(demos.sample(64, np.random.default_rng(123)))

        before, rng = demo_action_mse(policy, fixed), np.random.default_rng(0)
        belief, mask = torch.randn(8, 10, policy.observer.belief_dim), torch.ones(8, 10, dtype=torch.bool)
        for _ in range(15):
            info = sac._actor_and_alpha(belief, mask, demos, rng)
        assert ("actor_bc_loss" in info) == (weight > 0)
        error_ratio[weight] = demo_action_mse(policy, fixed) / before
    # measured: the anchored actor's error fell to 0.11 of the start's, the unanchored one's to 0.88
    assert error_ratio[1.0] < 0.4
    assert error_ratio[1.0] < error_ratio[0.0] - 0.4


def test_whole_episode_windows_are_exactly_the_stored_episodes():
    replay = EpisodeReplay(100, 3, 2)
    lengths = [7, 12, 5, 30, 60]  # the last one overwrites the first two
    for e, n in enumerate(lengths):
        replay.add_episode(np.full((n, 3), e, np.float32), np.full((n, 3), e, np.float32), np.zeros((n, 2), np.float32),
                           np.arange(n, dtype=np.float32), np.zeros(n, np.float32))
    assert replay.longest_episode() == 60
    ends, index, valid, _ = replay.sample(64, 60, np.random.default_rng(0), 0.6, 0.4, whole_episodes=True)
    seen = set()
    for row, ok in zip(index, valid, strict=True):
        steps = row[ok]
        episode = replay.obs[steps, 0]
        assert len(set(episode)) == 1  # one episode per window
        e = int(episode[0])
        seen.add(e)
        np.testing.assert_array_equal(replay.reward[steps], np.arange(lengths[e]))  # from its start to its end
    assert seen == {2, 3, 4}


@pytest.fixture(scope="module")
def straight_run(weak_policy, small_dataset, tmp_path_factory) -> Path:
    """160 env steps in one go: the run folder (``ft``) that the resume tests compare against."""
    out = tmp_path_factory.mktemp("straight")
    finetune(small_cfg(weak_policy, out, small_dataset, total_env_steps=160))
    return out / "ft"


def test_resume_continues_exactly(weak_policy, tmp_path, small_dataset, straight_run):
    straight = model_dir(straight_run)
    part = small_cfg(weak_policy, tmp_path / "b", small_dataset, total_env_steps=60)
    finetune(part)  # stops at the first episode end after 60 steps, checkpoints there
    resumed = finetune(small_cfg(weak_policy, tmp_path / "b", small_dataset, total_env_steps=160, resume=True))
    from safetensors.torch import load_file

    a, b = load_file(straight / "model.safetensors"), load_file(resumed / "model.safetensors")
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0)
    sa = torch.load(straight_run / "finetune_state.pt", weights_only=False)
    sb = torch.load(tmp_path / "b" / "ft" / "finetune_state.pt", weights_only=False)
    for k, v in sa["sac"]["critics"].items():
        torch.testing.assert_close(v, sb["sac"]["critics"][k], rtol=0, atol=0)
    np.testing.assert_array_equal(sa["replay"]["obs"], sb["replay"]["obs"])
    assert sa["env_steps"] == sb["env_steps"]
    assert sb["sac"]["updates"] > 0  # the resumed part trained
    # the result loads like any checkpoint, and its log has the promised columns
    load_pretrained(resumed)
    header = (tmp_path / "b" / "ft" / "log.csv").read_text().splitlines()[0]
    for col in ("episode_return", "success", "critic_loss", "actor_loss", "alpha", "q_mean", "bc_loss"):
        assert col in header
    # wall time counts on across the resume: the log's seconds are the whole run's, not the last process's
    seconds = pd.read_csv(tmp_path / "b" / "ft" / "log.csv")["seconds"]
    assert seconds.is_monotonic_increasing and seconds.iloc[-1] > 0
    assert sb["seconds"] >= seconds.iloc[-1] - 0.05  # the state is saved after the last row (logged to 0.1 s)


def test_a_run_killed_after_its_checkpoint_logs_the_replayed_episodes_once(weak_policy, tmp_path, small_dataset,
                                                                          straight_run):
    """Episodes logged after the last checkpoint (a kill before the next one) run again on resume, from the
    checkpoint's exact state: the log then holds each of them once, as the uninterrupted run's does."""
    import shutil

    run = tmp_path / "b" / "ft"
    finetune(small_cfg(weak_policy, tmp_path / "b", small_dataset, total_env_steps=60))
    shutil.copytree(run, tmp_path / "checkpoint_at_60")
    finetune(small_cfg(weak_policy, tmp_path / "b", small_dataset, total_env_steps=160, resume=True))
    for name in ("finetune_state.pt", "pretrained_model"):  # killed after logging on, before checkpointing again
        shutil.rmtree(run / name) if (run / name).is_dir() else (run / name).unlink()
        moved = tmp_path / "checkpoint_at_60" / name
        shutil.copytree(moved, run / name) if moved.is_dir() else shutil.copy(moved, run / name)
    logged_past = pd.read_csv(run / "log.csv").env_steps.max()
    assert logged_past > torch.load(run / "finetune_state.pt", weights_only=False)["env_steps"]
    finetune(small_cfg(weak_policy, tmp_path / "b", small_dataset, total_env_steps=160, resume=True))
    straight, resumed = (pd.read_csv(d / "log.csv").drop(columns="seconds") for d in (straight_run, run))
    assert resumed.env_steps.is_unique
    pd.testing.assert_frame_equal(resumed, straight)


def test_bad_input_is_a_clear_error(weak_policy, tmp_path, membot_cli):
    for i, (args, match) in enumerate((
        ([f"--policy.path={tmp_path / 'nothing'}"], "not found"),
        ([f"--policy.path={weak_policy}", "--env.task=push-v9"], "unknown MetaWorld task"),
        ([f"--policy.path={weak_policy}", "--env.dropout.p=1.5"], "p=1.5 is outside"),
        ([f"--policy.path={weak_policy}", "--num_critics=2", "--critic_subset=3"], "critic_subset"),
        ([f"--policy.path={weak_policy}", "--env.task=reach-v3", "--demo_repo_id=local/none",
          f"--demo_root={tmp_path / 'no_demos'}", "--total_env_steps=10"],
         "dataset local/none: no LeRobot dataset at .*no_demos \\(no meta/info.json\\), and the Hub could not"),
    )):
        # the executable once, the rest in-process
        code, stderr = membot_cli(["finetune", f"--output_dir={tmp_path / 'o'}", *args], executable=i == 0)
        assert code == 2, stderr
        assert re.search(match, stderr), stderr
    assert not (tmp_path / "o").exists()


def test_non_finite_losses_stop_the_run_and_keep_the_last_good_checkpoint(weak_policy, tmp_path, small_dataset):
    # a learning rate this large blows the critics up within a few updates
    cfg = small_cfg(weak_policy, tmp_path, small_dataset, total_env_steps=400, learning_starts=60, save_every=30,
                    lr=1e12, bc_every=0)
    with pytest.raises(FloatingPointError, match="last good checkpoint: .*pretrained_model"):
        finetune(cfg)
    policy, _, _ = load_pretrained(tmp_path / "ft" / "pretrained_model")  # still loads
    assert all(torch.isfinite(p).all() for p in policy.parameters())


def test_other_policy_types_and_mismatched_envs_are_refused(weak_policy, tmp_path, small_dataset):
    import json
    import shutil

    other = tmp_path / "other"
    shutil.copytree(weak_policy, other)
    config = json.loads((other / "config.json").read_text())
    (other / "config.json").write_text(json.dumps({**config, "type": "act"}))
    with pytest.raises(ValueError, match="is a 'act' policy"):
        finetune(small_cfg(other, tmp_path, small_dataset))
    # a membot checkpoint for 19-dim robomimic Lift states cannot drive 39-dim MetaWorld
    from test_robomimic import synthetic_file

    from membot.data.robomimic import ConvertRobomimicConfig, convert_robomimic

    dims = {"robot0_eef_pos": 3, "robot0_eef_quat": 4, "robot0_gripper_qpos": 2, "object": 10}
    root = convert_robomimic(ConvertRobomimicConfig(file=str(synthetic_file(tmp_path / "l.hdf5", "Lift", dims, 7)),
                                                    root=str(tmp_path / "lift"), repo_id="local/lift",
                                                    progress=False))
    lift = pretrain(PretrainConfig(repo_id="local/lift", root=str(root), output_dir=str(tmp_path / "lp"),
                                   policy=MembotConfig(observer="gru", **SMALL), steps=2, batch_size=4,
                                   save_freq=2, progress=False))
    with pytest.raises(ValueError, match=r"takes observations \(19,\) and actions \(7,\)"):
        finetune(small_cfg(lift, tmp_path, small_dataset, demo_repo_id=None))
    # mixture heads have no reparameterized tanh-Gaussian for SAC's actor
    cfg_ds, root = small_dataset
    gmm = pretrain(PretrainConfig(repo_id=cfg_ds.repo_id, root=str(root), output_dir=str(tmp_path / "gmm"),
                                  policy=MembotConfig(observer="gru", bc_likelihood="gmm", **SMALL), steps=2,
                                  batch_size=4, save_freq=2, progress=False))
    with pytest.raises(ValueError, match="has Gaussian-mixture heads .policy.bc_likelihood=gmm.: recurrent SAC"):
        finetune(small_cfg(gmm, tmp_path, small_dataset, output_dir=str(tmp_path / "ft_gmm")))
    assert not (tmp_path / "ft_gmm").exists()


def test_training_episodes_run_past_success_to_the_horizon_and_evaluation_stops_there(weak_policy, tmp_path):
    """Ending a training episode at success would forfeit the dense reward of the steps left."""
    from membot.experts.metaworld import MetaWorldExpert

    cfg = FinetuneConfig(policy=PolicySource(str(weak_policy)),
                         env=FinetuneEnv(task="reach-v3", dropout=DropoutConfig(p=1.0)))
    expert = MetaWorldExpert("reach-v3")
    lengths = {}
    for evaluation in (False, True):
        env = make_env(cfg, evaluation=evaluation)
        obs, _ = env.reset(options={"episode_index": 0})
        first_success = steps = None
        for t in range(1, 1000):
            obs, _, terminated, truncated, info = env.step(expert.act(obs))
            if info["success"] >= 1.0 and first_success is None:
                first_success = t
            if terminated or truncated:
                steps = t
                break
        lengths[evaluation] = (first_success, steps, terminated)
    first, steps, terminated = lengths[False]
    assert first is not None and first < 150 and steps == 150 and not terminated  # time limit, bootstrapped
    assert lengths[True] == (first, first, True)


@pytest.mark.slow
def test_short_finetune_improves_a_weak_policy_under_dropout(weak_policy, tmp_path, small_dataset):
    cfg = small_cfg(weak_policy, tmp_path, small_dataset, total_env_steps=1500, learning_starts=150, bc_every=1,
                    batch_size=16, seq_len=8, burn_in=4, lr=3e-4)
    policy, pre, post = load_pretrained(weak_policy)
    before = evaluate(RecurrentSAC(cfg, policy, pre, post, "reach-v3"), cfg, 20, 0.7)
    out = finetune(cfg)
    policy, pre, post = load_pretrained(out)
    after = evaluate(RecurrentSAC(cfg, policy, pre, post, "reach-v3"), cfg, 20, 0.7)
    assert after["success"] > before["success"], (before, after)


def test_finetunes_a_robosuite_task_from_a_converted_robomimic_dataset(tmp_path):
    from membot.data.robomimic import (
        ConvertRobomimicConfig,
        RecordRobomimicConfig,
        convert_robomimic,
        record_robomimic,
    )

    hdf5 = tmp_path / "lift.hdf5"
    record_robomimic(RecordRobomimicConfig(env_name="Lift", episodes=2, output=str(hdf5), progress=False))
    root = convert_robomimic(ConvertRobomimicConfig(file=str(hdf5), root=str(tmp_path / "lift"),
                                                    repo_id="local/lift", progress=False))
    ckpt = pretrain(PretrainConfig(repo_id="local/lift", root=str(root), output_dir=str(tmp_path / "pre"),
                                   policy=MembotConfig(observer="gru", **SMALL), steps=5, batch_size=4,
                                   save_freq=5, progress=False))
    cfg = FinetuneConfig(policy=PolicySource(str(ckpt)),
                         env=FinetuneEnv(task="Lift", dropout=DropoutConfig(p=0.8), robosuite_dataset=str(root),
                                         horizon=30),
                         output_dir=str(tmp_path / "ft"), demo_repo_id="local/lift", demo_root=str(root),
                         total_env_steps=70, learning_starts=20, actor_starts=0, batch_size=4, seq_len=4, burn_in=2,
                         critic_dims=[16], eval_every=0, save_every=0, progress=False)
    out = finetune(cfg)
    policy, pre, post = load_pretrained(out)
    assert policy.config.input_features["observation.state"].shape == (19,)
    import pandas as pd

    log = pd.read_csv(tmp_path / "ft" / "log.csv")
    assert list(log.env_steps) == [30, 60, 90]  # training episodes of the given horizon, past any success
    assert log.critic_loss.notna().sum() == 2 and np.isfinite(log.critic_loss.dropna()).all()
    with pytest.raises(ValueError, match="holds 'Lift'"):
        finetune(FinetuneConfig(policy=PolicySource(str(ckpt)),
                                env=FinetuneEnv(task="PickPlaceCan", robosuite_dataset=str(root)),
                                output_dir=str(tmp_path / "x")))


def test_old_dropout_spellings_are_accepted_with_a_warning(weak_policy, tmp_path):
    with pytest.warns(FutureWarning, match="--env.obs_prob is deprecated: use --env.dropout.p"):
        env = FinetuneEnv(obs_prob=0.6, dropout_mode="burst", mean_outage=3.0, obs_prob_max=0.9)
    assert env.dropout == DropoutConfig("burst", 0.6, 3.0) and env.p_max == 0.9
    assert env.obs_prob is None and env.obs_prob_max is None
    from membot.cli.main import FINETUNE_FLAG_ALIASES, _parse, _renamed

    with pytest.warns(FutureWarning, match="--obs-prob is deprecated: use --env.dropout.p"):
        args = _renamed([f"--policy.path={weak_policy}", "--obs-prob=0.7", "--env.dropout.mode=burst"],
                        FINETUNE_FLAG_ALIASES)
    cfg = _parse(FinetuneConfig, args)
    assert cfg.env.dropout == DropoutConfig("burst", 0.7, 5.0)


def test_online_adaptation_adds_a_head_for_a_new_task_and_keeps_the_belief(weak_policy, tmp_path, small_dataset):
    from safetensors.torch import load_file

    from membot.data.metaworld import CollectMetaWorldConfig, collect_metaworld

    with pytest.raises(ValueError, match="policy.new_tasks names reach-v3, which this policy already has a head"):
        finetune(small_cfg(weak_policy, tmp_path, small_dataset, policy=PolicySource(str(weak_policy), new_task=True)))
    root = collect_metaworld(CollectMetaWorldConfig(tasks=["push-v3"], episodes=2, repo_id="local/push_ft",
                                                    root=str(tmp_path / "push"), progress=False))
    final = finetune(small_cfg(weak_policy, tmp_path, small_dataset, joint_encoder=False,
                               policy=PolicySource(str(weak_policy), new_task=True),
                               env=FinetuneEnv(task="push-v3", dropout=DropoutConfig(p=0.7)),
                               demo_repo_id="local/push_ft", demo_root=str(root)))
    policy, _, _ = load_pretrained(final)
    assert policy.config.task_names == ["reach-v3", "drawer-close-v3", "push-v3"]
    assert policy.config.mapped_tasks == ["push-v3"] and not torch.equal(policy.input_maps.maps[0].shift,
                                                                         torch.zeros(39))  # fitted on the demos
    before, after = load_file(weak_policy / "model.safetensors"), load_file(final / "model.safetensors")
    kept = [k for k in before if k.startswith(("encoder.", "observer.", "heads.heads.0.", "heads.heads.1."))]
    assert kept and all(torch.equal(before[k], after[k]) for k in kept)  # the belief and the old heads
    assert {k for k in after if k.startswith("heads.heads.2.")}  # the new head, saved
    assert len(pd.read_csv(tmp_path / "ft" / "log.csv")) >= 1


def test_demo_episodes_restrict_the_bc_data_to_those_episodes(weak_policy, tmp_path, small_dataset):
    from membot.finetune.loop import _demos

    policy, _, _ = load_pretrained(weak_policy)
    whole = _demos(small_cfg(weak_policy, tmp_path, small_dataset), policy)
    some = _demos(small_cfg(weak_policy, tmp_path, small_dataset, demo_episodes=[1, 4]), policy)
    assert set(np.unique(whole.arrays["episode_index"])) == set(range(6))
    assert set(np.unique(some.arrays["episode_index"])) == {1, 4}
    assert len(some) == int(np.isin(whole.arrays["episode_index"], [1, 4]).sum())
    batch = some.sample(16, np.random.default_rng(0))
    assert set(np.unique(batch["episode_index"].numpy())) <= {1, 4}
    with pytest.raises(ValueError, match=r"demo_episodes=\[2, 7\]: local/mw_small has episodes 0-5, not \[7\]"):
        _demos(small_cfg(weak_policy, tmp_path, small_dataset, demo_episodes=[2, 7]), policy)


def test_finetune_curve_starts_with_the_start_and_resumes_without_evaluating_it_again(weak_policy, tmp_path,
                                                                                       small_dataset):
    from membot.finetune import finetune_curve

    cfg = small_cfg(weak_policy, tmp_path, small_dataset, eval_every=60, eval_episodes=2, total_env_steps=120)
    curve, speed = finetune_curve(cfg)
    log = pd.read_csv(tmp_path / "ft" / "log.csv")
    evals = log.dropna(subset=["eval_success"])
    assert [r["env_steps"] for r in curve] == [0, *evals.env_steps.astype(int)] and len(curve) >= 2
    assert all(0.0 <= r["success"] <= 1.0 for r in curve)
    assert speed == {"env_steps": int(log.env_steps.iloc[-1]), "seconds": float(log.seconds.iloc[-1])}
    cached = tmp_path / "ft" / "pretrained_eval.json"
    cached.write_text('{"success": 0.5, "return": -1.0}\n')  # a rerun reads the start's evaluation back
    again, _ = finetune_curve(cfg)
    assert again[0] == {"env_steps": 0, "success": 0.5, "return": -1.0} and again[1:] == curve[1:]
    fresh = small_cfg(weak_policy, tmp_path, small_dataset, eval_every=60, eval_episodes=2, total_env_steps=120,
                      output_dir=str(tmp_path / "ft2"))
    assert [r["env_steps"] for r in finetune_curve(fresh, evaluate_start=False)[0]] == [r["env_steps"]
                                                                                       for r in curve[1:]]


def test_env_steps_go_to_a_runners_counts_as_they_are_taken_and_resume_where_they_stopped(weak_policy, tmp_path,
                                                                                          small_dataset):
    # what a driver's bar over many runs reads (scripts/finetune_curves.py, scripts/transfer_online.py)
    from membot.finetune import finished_env_steps
    from membot.parallel import job_runner

    with job_runner("process", 1, slots=2) as runner:
        part = small_cfg(weak_policy, tmp_path, small_dataset, total_env_steps=60, save_every=30)
        finetune(part, runner.steps, slot=1)
        stopped = int(torch.load(tmp_path / "ft" / "finetune_state.pt", weights_only=False)["env_steps"])
        assert runner.steps.total() == 60 < stopped  # the episode that ends the run steps past 60: the count stops
        # a driver counts a run its work folder already finished as done before the run's job comes up
        assert finished_env_steps(tmp_path / "ft", 60) == 60 and finished_env_steps(tmp_path / "ft", 400) == 0
        assert finished_env_steps(tmp_path / "nothing", 60) == 0
        whole = small_cfg(weak_policy, tmp_path, small_dataset, total_env_steps=400, resume=True)
        runner.steps.set(1, 0)
        seen = []
        original = runner.steps.set
        runner.steps.set = lambda slot, value: (seen.append((slot, value)), original(slot, value))
        finetune(whole, runner.steps, slot=1)
        assert seen[0] == (1, stopped)  # the resumed run starts from its checkpoint's env steps
        values = [v for _, v in seen]
        assert values == sorted(values) and set(values) == set(range(stopped, 401))  # one a step, counting up
        assert runner.steps.total() == 400 == finished_env_steps(tmp_path / "ft", 400)
