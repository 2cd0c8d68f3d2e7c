import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from membot.data.metaworld import CollectMetaWorldConfig, collect_metaworld, run_expert_episode
from membot.data.summary import load_local_dataset
from membot.data.writing import default_root, read_membot_meta
from membot.experts.metaworld import MetaWorldExpert
from membot.protocols import METAWORLD_TASKS

MEMBOT = str(Path(sys.executable).with_name("membot"))


def episode_arrays(ds):
    """Per-episode numpy arrays of every stored column, read through LeRobotDataset's HF table."""
    table = ds.hf_dataset.with_format("numpy")[:]
    out = []
    for ep in range(ds.num_episodes):
        sel = table["episode_index"] == ep
        out.append({k: np.asarray(v)[sel] for k, v in table.items()})
    return out


def test_reloads_with_shapes_dtypes_boundaries_and_tasks(small_dataset):
    cfg, root = small_dataset
    ds = load_local_dataset(cfg.repo_id, root)
    assert ds.num_episodes == 6 and ds.fps == 80
    assert ds.meta.info["codebase_version"] == "v3.0"
    item = ds[0]
    assert item["observation.state"].shape == (39,) and item["observation.state"].dtype == torch.float32
    assert item["action"].shape == (4,) and item["action"].dtype == torch.float32
    assert item["next.success"].dtype == torch.bool and item["next.done"].dtype == torch.bool
    assert item["next.reward"].dtype == torch.float32
    tasks = list(ds.meta.tasks.index)
    assert tasks == ["reach-v3", "drawer-close-v3"]
    for ep, arr in enumerate(episode_arrays(ds)):
        n = len(arr["frame_index"])
        np.testing.assert_array_equal(arr["frame_index"], np.arange(n))
        done = arr["next.done"].reshape(-1)
        assert done[-1] and not done[:-1].any()
        # standard protocol: an episode ends at its first success
        success = arr["next.success"].reshape(-1)
        assert success[-1] and not success[:-1].any()
        first = int(ds.meta.episodes["dataset_from_index"][ep])
        assert ds[first]["task"] == tasks[ep // 3] and ds[first]["frame_index"] == 0


def test_stats_match_the_stored_arrays(small_dataset):
    cfg, root = small_dataset
    ds = load_local_dataset(cfg.repo_id, root)
    obs = np.concatenate([a["observation.state"] for a in episode_arrays(ds)])
    np.testing.assert_allclose(ds.meta.stats["observation.state"]["mean"], obs.mean(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(ds.meta.stats["observation.state"]["max"], obs.max(0), rtol=1e-6)
    assert int(np.asarray(ds.meta.stats["action"]["count"]).reshape(-1)[0]) == len(obs)


def test_actions_are_the_experts_and_match_a_fresh_rollout(small_dataset):
    cfg, root = small_dataset
    ds = load_local_dataset(cfg.repo_id, root)
    arrays = episode_arrays(ds)
    for ep, arr in enumerate(arrays):
        task = cfg.tasks[ep // 3]
        expert = MetaWorldExpert(task)
        np.testing.assert_array_equal(arr["action"], expert.act(arr["observation.state"]))
        fresh = run_expert_episode(task, "standard", ep % 3)
        np.testing.assert_array_equal(arr["observation.state"], fresh.observations)
        np.testing.assert_array_equal(arr["next.reward"].reshape(-1), fresh.rewards)


def test_metadata_and_card_record_protocol_seeds_and_success(small_dataset):
    cfg, root = small_dataset
    meta = read_membot_meta(root)
    assert meta["protocol"]["name"] == "standard" and meta["position_seed"] == 0
    assert meta["episodes_per_task"] == 3 and meta["total_episodes"] == 6
    assert meta["expert_success_rate"] == {"reach-v3": 1.0, "drawer-close-v3": 1.0}
    card = (root / "README.md").read_text()
    assert "`standard`" in card and "MT1(task, seed=0)" in card and "| drawer-close-v3 | 3 |" in card


def test_same_arguments_give_identical_arrays_with_any_worker_count(small_dataset, tmp_path):
    cfg, root = small_dataset
    again = CollectMetaWorldConfig(tasks=cfg.tasks, episodes=3, repo_id=cfg.repo_id, root=str(tmp_path / "b"),
                                   workers=0, progress=False)
    a = episode_arrays(load_local_dataset(cfg.repo_id, root))
    b = episode_arrays(load_local_dataset(cfg.repo_id, collect_metaworld(again)))
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        for key in ("observation.state", "action", "next.reward", "next.success", "next.done", "task_index"):
            np.testing.assert_array_equal(x[key], y[key])


def test_paper_protocol_is_fixed_length_without_success_filter(tmp_path):
    cfg = CollectMetaWorldConfig(tasks=["drawer-close-v3"], protocol="paper", episodes=2,
                                 root=str(tmp_path / "p"), progress=False)
    ds = load_local_dataset(cfg.repo_id, collect_metaworld(cfg))
    assert list(ds.meta.episodes["length"]) == [40, 40]
    # the drawer-close expert needs ~78 steps, so 40-step demos never succeed (field notes)
    assert read_membot_meta(cfg.resolved_root)["expert_success_rate"]["drawer-close-v3"] == 0.0


def test_standard_protocol_expert_succeeds_on_every_default_task(tmp_path):
    cfg = CollectMetaWorldConfig(episodes=4, root=str(tmp_path / "all"), progress=False)
    meta = read_membot_meta(collect_metaworld(cfg))
    assert meta["tasks"] == list(METAWORLD_TASKS)
    for task, rate in meta["expert_success_rate"].items():
        assert rate >= 0.9, task
        assert meta["mean_episode_length"][task] < 150


def test_default_root_is_lerobots_cache_and_loads_by_repo_id_alone():
    cfg = CollectMetaWorldConfig(tasks=["reach-v3"], episodes=1, repo_id="local/default_root_check",
                                 overwrite=True, progress=False)
    root = collect_metaworld(cfg)
    assert root == default_root("local/default_root_check").resolve()
    assert str(root).startswith(os.environ["HF_LEROBOT_HOME"])
    from lerobot.datasets import LeRobotDataset

    assert LeRobotDataset("local/default_root_check", video_backend="pyav").num_episodes == 1


def test_a_start_method_is_fork_or_spawn_and_renderers_are_never_forked():
    with pytest.raises(ValueError, match="start_method='forkserver' must be fork, spawn or unset"):
        CollectMetaWorldConfig(tasks=["reach-v3"], start_method="forkserver")
    with pytest.raises(ValueError, match="start_method='fork' with cameras"):
        CollectMetaWorldConfig(tasks=["reach-v3"], cameras=["corner2"], start_method="fork")
    assert CollectMetaWorldConfig(tasks=["reach-v3"], cameras=["corner2"], start_method="spawn").start_method


def test_bad_task_name_lists_valid_names():
    with pytest.raises(ValueError, match="Valid MT1 task names.*plate-slide-v3"):
        CollectMetaWorldConfig(tasks=["plate-slide-v2"])
    out = subprocess.run([MEMBOT, "collect", "metaworld", "--tasks=[nope-v3]"], capture_output=True, text=True)
    assert out.returncode == 2 and "Valid MT1 task names (50)" in out.stderr


def test_existing_root_is_refused_unless_overwrite(small_dataset, tmp_path):
    root = tmp_path / "exists"
    root.mkdir()
    (root / "keep.txt").write_text("mine")
    cfg = CollectMetaWorldConfig(tasks=["reach-v3"], episodes=1, root=str(root), progress=False)
    with pytest.raises(FileExistsError, match="--overwrite"):
        collect_metaworld(cfg)
    assert (root / "keep.txt").read_text() == "mine"
    cfg.overwrite = True
    collect_metaworld(cfg)
    assert not (root / "keep.txt").exists() and load_local_dataset(cfg.repo_id, root).num_episodes == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["exists"]  # no staging folders left


def test_crash_mid_collection_leaves_nothing(tmp_path, monkeypatch):
    import membot.data.metaworld as mw

    calls = {"n": 0}
    real_add = mw.add_episode

    def add_then_crash(dataset, ep, *args):
        calls["n"] += 1
        if calls["n"] == 3:
            raise RuntimeError("simulated crash while writing episode 3")
        real_add(dataset, ep, *args)

    monkeypatch.setattr(mw, "add_episode", add_then_crash)
    cfg = CollectMetaWorldConfig(tasks=["reach-v3"], episodes=5, root=str(tmp_path / "crash"), progress=False)
    with pytest.raises(RuntimeError, match="simulated crash"):
        collect_metaworld(cfg)
    assert list(tmp_path.iterdir()) == []


def test_ctrl_c_leaves_nothing_at_the_root(tmp_path):
    root = tmp_path / "interrupted"
    proc = subprocess.Popen([MEMBOT, "collect", "metaworld", "--episodes=500", f"--root={root}",
                             "--progress=false"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while time.time() < deadline and not any((tmp_path).glob(".interrupted.tmp-*/interrupted/data")):
        time.sleep(0.2)
    assert proc.poll() is None, proc.communicate()
    time.sleep(1.0)  # some episodes written
    assert proc.poll() is None  # 2,500 episodes: far from done (a loaded machine cannot finish in time)
    proc.send_signal(signal.SIGINT)
    proc.communicate(timeout=60)
    assert proc.returncode != 0
    assert list(tmp_path.iterdir()) == []


def test_cli_collects_and_prints_a_summary(tmp_path):
    root = tmp_path / "cli"
    out = subprocess.run([MEMBOT, "collect", "metaworld", "--tasks=[handle-press-v3]", "--episodes=2",
                          f"--root={root}", "--progress=false", "--repo_id=local/cli"],
                         capture_output=True, text=True, check=True)
    assert "handle-press-v3" in out.stdout and "2 episodes" in out.stdout
    assert json.loads((root / "meta/membot.json").read_text())["tasks"] == ["handle-press-v3"]


def test_a_killed_collection_leaves_litter_that_the_next_run_removes(tmp_path):
    root = tmp_path / "killed"
    proc = subprocess.Popen([MEMBOT, "collect", "metaworld", "--tasks=[reach-v3]", "--episodes=500", f"--root={root}",
                             "--progress=false"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while time.time() < deadline and not any(tmp_path.glob(".killed.tmp-*/killed/data")):
        time.sleep(0.2)
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(signal.SIGKILL)  # no cleanup runs: the staging folder stays behind
    proc.communicate(timeout=60)
    (litter,) = tmp_path.glob(".killed.tmp-*")
    assert str(proc.pid) in litter.name and not root.exists()
    # a live run's staging folder beside it is left alone
    live = tmp_path / f".killed.tmp-{os.uname().nodename}-{os.getpid()}-abc"
    live.mkdir()
    collect_metaworld(CollectMetaWorldConfig(tasks=["reach-v3"], episodes=1, root=str(root), progress=False))
    assert not litter.exists() and live.is_dir() and (root / "meta" / "info.json").is_file()


def test_atomic_path_keeps_the_old_file_when_writing_fails(tmp_path):
    from membot.data.writing import atomic_path, write_text_atomic

    target = tmp_path / "results" / "summary.md"
    write_text_atomic(target, "old\n")
    with pytest.raises(RuntimeError, match="stopped"), atomic_path(target) as tmp:
        tmp.write_text("half of a new")
        raise RuntimeError("stopped")
    assert target.read_text() == "old\n"
    assert sorted(p.name for p in target.parent.iterdir()) == ["summary.md"]
    with atomic_path(target) as tmp:
        tmp.write_text("new\n")
    assert target.read_text() == "new\n" and not tmp.exists()
