"""membot eval-offline replays a dataset's recorded episodes with frames dropped: every episode keeps its own belief
when they are replayed together, every checkpoint meets the same masks, the error is normalized so that acting the
mean action scores 1, and bad input is an error that names it before anything is written."""

import dataclasses
import json

import numpy as np
import pandas as pd
import pytest
from lerobot_policy_membot import MembotConfig

from membot.checkpoints import act, load_pretrained
from membot.dropout import DropoutConfig, episode_rng, sample_mask
from membot.evaluation.offline import EvalOfflineConfig, episode_errors, read_episodes, replay, run_eval_offline
from membot.training.pretrain import PretrainConfig, pretrain


@pytest.fixture(scope="module")
def checkpoints(small_dataset, tmp_path_factory):
    cfg, root = small_dataset
    small = {"encoder_dims": [32, 32], "observer_dim": 32, "belief_dim": 32, "head_dims": [32], "decoder_dims": [32]}
    out = {}
    for name, policy in (("membot", MembotConfig(observer="lstm", history="full", **small)),
                         ("memoryless", MembotConfig(observer="none", history="partial", history_steps=1,
                                                     observer_input_mask=False, observer_input_prev_action=False,
                                                     **small))):
        out[name] = str(pretrain(PretrainConfig(
            repo_id=cfg.repo_id, root=str(root), output_dir=str(tmp_path_factory.mktemp(name)), policy=policy,
            steps=20, batch_size=8, save_freq=20, progress=False)))
    return out


def config(small_dataset, checkpoints, tmp_path, **kwargs) -> EvalOfflineConfig:
    cfg, root = small_dataset
    return EvalOfflineConfig(**{"checkpoints": checkpoints, "dataset_repo_id": cfg.repo_id, "dataset_root": str(root),
                                "output_dir": str(tmp_path / "off"), "progress": False, **kwargs})


def test_episodes_replayed_together_act_as_each_replayed_alone_with_its_own_belief(small_dataset, checkpoints,
                                                                                   tmp_path):
    episodes = read_episodes(config(small_dataset, checkpoints, tmp_path))
    assert len(episodes.index) == 6 and set(episodes.task) == {"reach-v3", "drawer-close-v3"}
    masks = np.stack([np.arange(episodes.states.shape[1]) % 3 != 1] * len(episodes.index))  # every third frame drops
    policy, pre, post = load_pretrained(checkpoints["membot"])
    together = replay(policy, pre, post, episodes, masks)
    for i in (0, 4):  # a reach episode and a drawer-close one, step by step as on a robot
        policy.reset()
        alone = [act(policy, pre, post, episodes.states[i, t] * masks[i, t], episodes.task[i])[0]
                 for t in range(episodes.length[i])]
        np.testing.assert_allclose(together[i, :episodes.length[i]], np.stack(alone), atol=1e-5)


def test_every_checkpoint_meets_the_masks_of_the_sweep_and_the_table_holds_each_p(small_dataset, checkpoints,
                                                                                   tmp_path):
    cfg = config(small_dataset, checkpoints, tmp_path, obs_probs=[0.0, 0.5, 1.0], mask_seed=7)
    out = run_eval_offline(cfg)
    rows = pd.read_csv(out / "episodes.csv")
    assert len(rows) == 2 * 3 * 6
    episodes = read_episodes(cfg)
    for (name, p), g in rows.groupby(["checkpoint", "p"]):
        want = [int((~sample_mask(DropoutConfig(p=p), int(n), episode_rng(7, e))).sum())
                for e, n in zip(episodes.index, episodes.length, strict=True)]
        assert g.sort_values("episode").dropped.tolist() == want, (name, p)
    at = {p: g for p, g in rows.groupby("p")}
    assert (at[1.0].dropped == 0).all() and at[1.0].nmse_dropped.isna().all()
    assert (at[0.0].dropped == at[0.0].steps).all() and np.allclose(at[0.0].nmse, at[0.0].nmse_dropped)
    summary = json.loads((out / "summary.json").read_text())
    assert {(s["checkpoint"], s["p"]) for s in summary["summary"]} == {(n, p) for n in checkpoints
                                                                        for p in (0.0, 0.5, 1.0)}
    membot_p05 = rows[(rows.checkpoint == "membot") & (rows.p == 0.5)].nmse
    cell = next(s for s in summary["summary"] if s["checkpoint"] == "membot" and s["p"] == 0.5)
    assert cell["nmse"] == pytest.approx(membot_p05.mean()) and cell["nmse_std"] == pytest.approx(membot_p05.std())
    assert "| membot | " in (out / "summary.md").read_text()
    assert (out / "fig_action_error.png").read_bytes()[:4] == b"\x89PNG"


def test_acting_the_recorded_action_scores_0_and_the_mean_action_scores_1(small_dataset, checkpoints, tmp_path):
    episodes = read_episodes(config(small_dataset, checkpoints, tmp_path))
    masks = np.ones(episodes.states.shape[:2], dtype=bool)
    assert all(r["nmse"] == 0 for r in episode_errors(episodes.actions.copy(), episodes, masks))
    real = np.concatenate([episodes.actions[i, :n] for i, n in enumerate(episodes.length)])
    rows = episode_errors(np.broadcast_to(real.mean(axis=0), episodes.actions.shape).copy(), episodes, masks)
    # over every step of the dataset, the mean action's squared error is the action variance itself
    assert sum(r["nmse"] * r["steps"] for r in rows) / sum(r["steps"] for r in rows) == pytest.approx(1.0, rel=1e-5)


def test_bad_input_names_what_is_wrong_and_writes_nothing(small_dataset, checkpoints, tmp_path, membot_cli):
    with pytest.raises(ValueError, match=r"no episode\(s\) \[99\]"):
        run_eval_offline(config(small_dataset, checkpoints, tmp_path, episodes=[0, 99]))
    with pytest.raises(FileNotFoundError, match="nowhere"):
        run_eval_offline(config(small_dataset, {**checkpoints, "other": str(tmp_path / "nowhere")}, tmp_path))
    with pytest.raises(ValueError, match="p=1.5 is outside"):
        config(small_dataset, checkpoints, tmp_path, obs_probs=[0.5, 1.5])
    assert not (tmp_path / "off").exists()
    cfg, root = small_dataset
    code, stderr = membot_cli(["eval-offline", "--checkpoints={}", f"--dataset_repo_id={cfg.repo_id}"])
    assert code == 2 and "checkpoints is empty" in stderr


def test_the_command_line_replays_the_episodes_it_names(small_dataset, checkpoints, tmp_path, membot_cli):
    cfg, root = small_dataset
    code, _ = membot_cli(["eval-offline", f"--checkpoints={json.dumps({'membot': checkpoints['membot']})}",
                          f"--dataset_repo_id={cfg.repo_id}", f"--dataset_root={root}", "--obs_probs=[0.5]",
                          "--episodes=[0,3]", f"--output_dir={tmp_path / 'cli'}", "--progress=false"])
    assert code == 0
    summary = json.loads((tmp_path / "cli" / "summary.json").read_text())
    assert summary["episodes"] == 2 and summary["config"]["episodes"] == [0, 3]


def _script():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).parents[1] / "scripts" / "offline_vs_sim.py"
    spec = importlib.util.spec_from_file_location("offline_vs_sim", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_make_results_offline_replays_each_tasks_later_demos_and_reads_agreement_per_p(small_dataset):
    script = _script()
    cfg, root = small_dataset
    later = script.held_out_episodes(cfg.repo_id, root, start=1)  # 3 demos of each of 2 tasks: the last 2 of each
    episodes = read_episodes(EvalOfflineConfig(checkpoints={"x": "unused"}, dataset_repo_id=cfg.repo_id,
                                               dataset_root=str(root), episodes=later))
    assert len(later) == 4 and sorted(episodes.task) == ["drawer-close-v3"] * 2 + ["reach-v3"] * 2
    sim = pd.DataFrame([{"method": "a", "p": 0.5, "episodes": 20, "success": 90.0, "low": 70, "high": 97},
                        {"method": "b", "p": 0.5, "episodes": 20, "success": 40.0, "low": 22, "high": 61},
                        {"method": "a", "p": 1.0, "episodes": 20, "success": 95.0, "low": 76, "high": 99},
                        {"method": "b", "p": 1.0, "episodes": 20, "success": 100.0, "low": 84, "high": 100}])
    offline = [{"checkpoint": m, "p": p, "nmse": e, "nmse_low": e, "nmse_high": e, "nmse_dropped": e,
                "nmse_dropped_low": e, "nmse_dropped_high": e}
               for m, p, e in (("a", 0.5, 0.1), ("b", 0.5, 1.2), ("a", 1.0, 0.02), ("b", 1.0, 0.05))]
    meta = {"command": "c", "sweep_command": "s", "sweep_episodes": 20, "tasks": ["t"], "replayed": 4,
            "machine": {"cpu": "cpu", "cores": 2}, "wall_time_s": 60.0}
    text = script.beside(sim, offline, meta)
    assert "- p = 0.5: highest success a (50 points ahead), lowest error a: agree" in text
    assert ("- p = 1.0: highest success b (5 points ahead (their Wilson intervals overlap: no difference in the "
            "simulator)), lowest error a: disagree") in text
    sim.loc[3, "success"] = 95.0
    assert "- p = 1.0: the same success in the simulator, lowest error a: no ranking to agree with" in script.beside(
        sim, offline, meta)


def test_with_more_methods_every_pair_the_simulator_separates_is_checked_against_the_error():
    script = _script()
    sim = pd.DataFrame([{"method": m, "p": 0.5, "episodes": 40, "success": s, "low": lo, "high": hi}
                        for m, s, lo, hi in (("a", 80.0, 65, 90), ("b", 40.0, 26, 55), ("c", 78.0, 63, 88),
                                             ("d", 10.0, 4, 23))])
    errors = {"a": 0.1, "b": 0.5, "c": 0.05, "d": 0.3}  # d is far behind in the simulator but errs less than b
    offline = [{"checkpoint": m, "p": 0.5, "nmse": e, "nmse_low": e, "nmse_high": e, "nmse_dropped": e,
                "nmse_dropped_low": e, "nmse_dropped_high": e} for m, e in errors.items()]
    pairs = script.pair_agreement(sim, offline)
    # a-c overlap in the simulator: not a pair; the other five are
    assert {(r["ahead"], r["behind"]): r["agree"] for r in pairs} == {
        ("a", "b"): True, ("a", "d"): True, ("c", "b"): True, ("c", "d"): True, ("b", "d"): False}
    rho = script.rank_correlation(sim, offline)[0.5]
    assert rho == pytest.approx(0.6)  # success ranks a4 b2 c3 d1, minus error ranks a3 b1 c4 d2: sum d^2 = 4
    meta = {"command": "c", "sweep_command": "s", "sweep_episodes": 40, "tasks": ["t"], "replayed": 4,
            "machine": {"cpu": "cpu", "cores": 2}, "wall_time_s": 60.0}
    text = script.beside(sim, offline, meta)
    assert "| 0.5 | 5 | 4 of 5 | +0.60 |" in text and "Agreement per p" not in text  # best against worst says little
    assert "Pairs the error orders the other way: p = 0.5: b ahead of d by 30 points." in text
    sim.success = 100.0
    assert script.rank_correlation(sim, offline)[0.5] is None  # every method at 100%: nothing to rank


def test_a_pixel_policy_replays_its_cameras_and_a_camera_of_another_size_is_refused(tmp_path):
    from membot.data.metaworld import CollectMetaWorldConfig, collect_metaworld

    common = {"tasks": ["reach-v3"], "episodes": 2, "cameras": ["corner2"], "state": "proprio", "progress": False}
    root = collect_metaworld(CollectMetaWorldConfig(**common, image_size=16, repo_id="local/px",
                                                    root=str(tmp_path / "px")))
    ckpt = str(pretrain(PretrainConfig(
        repo_id="local/px", root=str(root), output_dir=str(tmp_path / "run"), steps=4, batch_size=4, save_freq=4,
        progress=False, policy=MembotConfig(observer="lstm", history="partial", history_steps=4, encoder_dims=[16],
                                            observer_dim=16, belief_dim=16, head_dims=[16], decoder_dims=[16],
                                            image_channels=[8], image_embedding_dim=8))))
    cfg = EvalOfflineConfig(checkpoints={"px": ckpt}, dataset_repo_id="local/px", dataset_root=str(root),
                            progress=False, output_dir=str(tmp_path / "off"))
    episodes = read_episodes(cfg, ("observation.images.corner2",))
    frames = episodes.images["observation.images.corner2"]
    assert frames.shape[2:] == (16, 16, 3) and frames.dtype == np.uint8 and frames[0, 0].any()
    masks = np.stack([np.arange(episodes.states.shape[1]) % 2 == 0] * 2)
    policy, pre, post = load_pretrained(ckpt)
    together = replay(policy, pre, post, episodes, masks)
    policy.reset()
    alone = [act(policy, pre, post, {"agent_pos": episodes.states[1:2, t] * masks[1, t],
                                     "pixels": {"corner2": frames[1:2, t] * masks[1, t]}}, "reach-v3")[0]
             for t in range(episodes.length[1])]
    np.testing.assert_allclose(together[1, :episodes.length[1]], np.stack(alone), atol=1e-5)
    # --dropout_group=cameras: the camera drops on its own mask, and the state stays
    own = {"observation.images.corner2": ~masks}
    camera_only = replay(policy, pre, post, episodes, masks, camera_masks=own)
    policy.reset()
    alone = [act(policy, pre, post, {"agent_pos": episodes.states[1:2, t],
                                     "pixels": {"corner2": frames[1:2, t] * (not masks[1, t])}}, "reach-v3")[0]
             for t in range(episodes.length[1])]
    np.testing.assert_allclose(camera_only[1, :episodes.length[1]], np.stack(alone), atol=1e-5)
    # --dropout_dims: only those state entries drop, and the camera stays
    part = replay(policy, pre, post, episodes, masks, state_dims=[0, 1, 2])
    policy.reset()
    hand = np.array([0.0, 0.0, 0.0] + [1.0] * (episodes.states.shape[-1] - 3), dtype=np.float32)
    alone = [act(policy, pre, post, {"agent_pos": episodes.states[1:2, t] * (hand if not masks[1, t] else 1.0),
                                     "pixels": {"corner2": frames[1:2, t]}}, "reach-v3")[0]
             for t in range(episodes.length[1])]
    np.testing.assert_allclose(part[1, :episodes.length[1]], np.stack(alone), atol=1e-5)
    black = {**episodes.images, "observation.images.corner2": np.zeros_like(frames)}
    unseen = replay(policy, pre, post, dataclasses.replace(episodes, images=black), masks)
    assert not np.allclose(unseen[1, :episodes.length[1]], together[1, :episodes.length[1]])  # the camera is read
    larger = collect_metaworld(CollectMetaWorldConfig(**common, image_size=24, repo_id="local/px24",
                                                      root=str(tmp_path / "px24")))
    with pytest.raises(ValueError, match=r"takes observation.images.corner2 of shape \(3, 16, 16\)"):
        run_eval_offline(dataclasses.replace(cfg, dataset_repo_id="local/px24", dataset_root=str(larger)))
    assert not (tmp_path / "off").exists()


def test_camera_frames_stored_as_video_are_decoded_for_the_replay(tmp_path):
    """LeRobot's own datasets store cameras as video: their frames come back as an env gives them (lossy codec)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    features = {"observation.state": {"dtype": "float32", "shape": (3,), "names": None},
                "action": {"dtype": "float32", "shape": (2,), "names": None},
                "observation.images.cam": {"dtype": "video", "shape": (32, 32, 3),
                                           "names": ["height", "width", "channels"]}}
    dataset = LeRobotDataset.create("local/video", fps=10, features=features, root=tmp_path / "video", use_videos=True)
    written = [[40 * t + 20 * e for t in range(6 - e)] for e in range(2)]  # episode 1 is a step shorter
    for levels in written:
        for level in levels:
            dataset.add_frame({"observation.state": np.zeros(3, np.float32), "action": np.zeros(2, np.float32),
                               "observation.images.cam": np.full((32, 32, 3), level, np.uint8), "task": "t"})
        dataset.save_episode()
    dataset.finalize()
    episodes = read_episodes(EvalOfflineConfig(checkpoints={"x": "unused"}, dataset_repo_id="local/video",
                                               dataset_root=str(tmp_path / "video")), ("observation.images.cam",))
    frames = episodes.images["observation.images.cam"]
    assert frames.shape == (2, 6, 32, 32, 3) and frames.dtype == np.uint8
    for e, levels in enumerate(written):
        np.testing.assert_allclose(frames[e, :len(levels)].mean(axis=(1, 2, 3)), levels, atol=3)
    assert not frames[1, 5].any()  # past its end, the shorter episode is padded with black frames


def test_camera_masks_are_drawn_as_the_pixel_envs_draw_them():
    """Camera g of the dataset's order drops on group_rng(seed, e, g), the first on the episode's own mask; the frame
    is whole when every replayed camera is seen."""
    from membot.dropout import group_rng
    from membot.evaluation.offline import Episodes, draw_masks

    n, t = 3, 40
    episodes = Episodes(index=[4, 7, 9], task=["t"] * n, length=np.array([40, 25, 33]),
                        states=np.zeros((n, t, 2)), actions=np.zeros((n, t, 1)), action_var=np.ones(1),
                        images={"cam.b": np.zeros((n, t, 8, 8, 3)), "cam.a": np.zeros((n, t, 8, 8, 3))},
                        camera_order=["cam.a", "cam.b"])
    drop = DropoutConfig(p=0.6)
    frame, cameras = draw_masks(drop, episodes, seed=3, group="cameras")
    for i, (e, steps) in enumerate(zip(episodes.index, episodes.length, strict=True)):
        np.testing.assert_array_equal(cameras["cam.a"][i, :steps], sample_mask(drop, steps, episode_rng(3, e)))
        np.testing.assert_array_equal(cameras["cam.b"][i, :steps], sample_mask(drop, steps, group_rng(3, e, 1)))
        assert not cameras["cam.a"][i, steps:].any()
    np.testing.assert_array_equal(frame, cameras["cam.a"] & cameras["cam.b"])
    whole, none = draw_masks(drop, episodes, seed=3)
    np.testing.assert_array_equal(whole, cameras["cam.a"])
    assert none == {}
    with pytest.raises(ValueError, match="no checkpoint takes a camera"):
        draw_masks(drop, dataclasses.replace(episodes, images={}), seed=3, group="cameras")
    with pytest.raises(ValueError, match="dropout_group='eyes' must be one of"):
        EvalOfflineConfig(checkpoints={"x": "y"}, dataset_repo_id="d", dropout_group="eyes")


def test_a_state_group_drops_alone_and_the_rest_of_the_state_stays(small_dataset, checkpoints, tmp_path):
    # one flaky sensor of a robot's state: entries 4-6 (MetaWorld's object position) drop, the hand's stay
    cfg = config(small_dataset, checkpoints, tmp_path, obs_probs=[0.5], dropout_dims=[4, 5, 6], mask_seed=3)
    out = run_eval_offline(cfg)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["dropout_dims"] == [4, 5, 6] and "hiding state entries 4-6 only" in (out / "summary.md").read_text()
    # neither checkpoint was trained with mask_dims: the summary says they are not told of these outages
    assert summary["unaware_of_outage"] == ["membot", "memoryless"]
    assert "trained without `--policy.mask_dims=[4, 5, 6]`" in (out / "summary.md").read_text()
    episodes = read_episodes(cfg)
    rows = pd.read_csv(out / "episodes.csv")
    want = [int((~sample_mask(DropoutConfig(p=0.5), int(n), episode_rng(3, e))).sum())
            for e, n in zip(episodes.index, episodes.length, strict=True)]
    assert rows[rows.checkpoint == "membot"].sort_values("episode").dropped.tolist() == want  # the frame's own mask
    masks = np.stack([np.arange(episodes.states.shape[1]) % 3 != 1] * len(episodes.index))
    policy, pre, post = load_pretrained(checkpoints["membot"])
    part = replay(policy, pre, post, episodes, masks, state_dims=[4, 5, 6])
    policy.reset()
    alone = []
    for t in range(episodes.length[0]):
        state = episodes.states[0, t].copy()
        if not masks[0, t]:
            state[4:7] = 0.0
        alone.append(act(policy, pre, post, state, episodes.task[0])[0])
    np.testing.assert_allclose(part[0, :episodes.length[0]], np.stack(alone), atol=1e-5)
    whole = replay(policy, pre, post, episodes, masks)
    assert not np.allclose(part, whole, atol=1e-4)  # hiding three entries is not hiding the frame


def test_a_membot_checkpoint_trained_on_the_hidden_entries_reads_their_outages(small_dataset, checkpoints, tmp_path):
    cfg, root = small_dataset
    small = {"encoder_dims": [32, 32], "observer_dim": 32, "belief_dim": 32, "head_dims": [32], "decoder_dims": [32]}
    grouped = str(pretrain(PretrainConfig(
        repo_id=cfg.repo_id, root=str(root), output_dir=str(tmp_path / "grouped"), progress=False, steps=2,
        batch_size=8, save_freq=2, policy=MembotConfig(observer="lstm", history="full", mask_dims=[6, 4, 5], **small))))
    both = {"grouped": grouped, "membot": checkpoints["membot"]}
    for dims, unaware in (([4, 5, 6], ["membot"]), ([4, 5], ["grouped", "membot"]), (None, [])):
        out = run_eval_offline(config(small_dataset, both, tmp_path / str(dims), obs_probs=[0.5], episodes=[0],
                                      dropout_dims=dims))
        assert json.loads((out / "summary.json").read_text())["unaware_of_outage"] == unaware
        assert ("not flagged to them" in (out / "summary.md").read_text()) == bool(unaware)


def test_a_state_group_that_does_not_fit_is_refused_before_any_replay(small_dataset, checkpoints, tmp_path):
    with pytest.raises(ValueError, match="dropout_dims=\\[38, 39\\] out of range: dataset .* states of 39 entries"):
        run_eval_offline(config(small_dataset, checkpoints, tmp_path, dropout_dims=[38, 39]))
    with pytest.raises(FileNotFoundError, match="not converted by `membot convert robomimic`"):
        run_eval_offline(config(small_dataset, checkpoints, tmp_path, dropout_group="object"))
    assert not (tmp_path / "off").exists()
    with pytest.raises(ValueError, match="it goes with dropout_group='all', not 'cameras'"):
        config(small_dataset, checkpoints, tmp_path, dropout_dims=[4], dropout_group="cameras")
    for bad in ([], [-1], [4, 4]):
        with pytest.raises(ValueError, match="must be distinct state indices >= 0"):
            config(small_dataset, checkpoints, tmp_path, dropout_dims=bad)


def test_the_object_group_of_a_robomimic_dataset_is_its_layouts_object_key(tmp_path):
    from membot.data.robomimic import ConvertRobomimicConfig, RecordRobomimicConfig, convert_robomimic, record_robomimic

    record_robomimic(RecordRobomimicConfig(env_name="Lift", episodes=2, output=str(tmp_path / "lift.hdf5"),
                                           progress=False, valid_fraction=0.0))
    root = convert_robomimic(ConvertRobomimicConfig(file=str(tmp_path / "lift.hdf5"), root=str(tmp_path / "lift"),
                                                    repo_id="local/lift_off", progress=False))
    policy = MembotConfig(observer="none", history="partial", history_steps=1, observer_input_mask=False,
                          observer_input_prev_action=False, encoder_dims=[16], head_dims=[16], decoder_dims=[16])
    path = pretrain(PretrainConfig(repo_id="local/lift_off", root=str(root), output_dir=str(tmp_path / "ck"),
                                   policy=policy, steps=4, batch_size=8, save_freq=4, progress=False))
    out = run_eval_offline(EvalOfflineConfig(
        checkpoints={"memoryless": str(path)}, dataset_repo_id="local/lift_off", dataset_root=str(root),
        obs_probs=[0.5], dropout_group="object", output_dir=str(tmp_path / "off"), progress=False))
    summary = json.loads((out / "summary.json").read_text())
    assert summary["dropout_dims"] == list(range(9, 19))  # Lift's object state; proprioception (0-8) stays
    assert "hiding the object state, state entries 9-18 only" in (out / "summary.md").read_text()
